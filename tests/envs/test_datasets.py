"""Minari export and import of demos (tirl_envs.datasets)."""

from __future__ import annotations

import dataclasses
import json
import os

import gymnasium as gym
import numpy as np
import pytest

minari = pytest.importorskip("minari")

from tirl_envs import datasets, demos  # noqa: E402

ENV = "TIRL-Place-v0"


@pytest.fixture(scope="module")
def context_c():
    return demos.collect(ENV, "c", 0)


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def _assert_same(a: demos.Demo, b: demos.Demo):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f.name
        else:
            assert type(x) is type(y) and x == y, (f.name, x, y)


def test_round_trip_is_bitwise(context_c, root):
    datasets.to_minari(context_c, "tirl/Place/c-s0-v0", context="c", seed=0)
    back = datasets.from_minari("tirl/Place/c-s0-v0")
    assert len(back) == len(context_c) == 12
    for a, b in zip(context_c, back):
        _assert_same(a, b)


def test_minari_reads_it_with_the_right_shapes_and_metadata(context_c, root):
    datasets.to_minari(context_c, "tirl/Place/c-s0-v0", context="c", seed=0)
    ds = minari.load_dataset("tirl/Place/c-s0-v0")
    assert ds.total_episodes == 12 and ds.total_steps == sum(d.horizon for d in context_c)
    metas = list(ds.storage.get_episode_metadata(range(12)))
    for ep, d, m in zip(ds.iterate_episodes(), context_c, metas):
        T = d.horizon
        assert ep.observations["observation"].shape == (T + 1, 21)
        assert ep.observations["achieved_goal"].shape == ep.observations["desired_goal"].shape == (T + 1, 6)
        assert ep.actions.shape == (T, 7) and len(ep.rewards) == T
        assert list(ep.truncations) == [False] * (T - 1) + [True] and not any(ep.terminations)
        assert set(ep.infos) == set(datasets.INFO_KEYS) and ep.infos["keypoints"].shape == (T + 1, 2, 3)
        assert m["seed"] == d.seed and m["options"]["duration"] == d.duration
        assert np.array_equal(m["options"]["goal_offset"], d.env_kwargs["goal_offset"])
        assert m["tirl"]["horizon"] == T
    meta = ds.storage.metadata
    assert meta["author"] and meta["code_permalink"].startswith("tirl==") and meta["requirements"]
    assert "context 'c'" in meta["description"] and "12 episodes" in meta["description"]
    env = ds.recover_environment()  # the env spec reproduces the env
    try:
        assert env.spec.id == ENV
    finally:
        env.close()


def test_observations_and_rewards_are_what_the_env_emits(context_c, root):
    """Replaying a demo's actions in the env gives bitwise the dataset's observations and rewards."""
    datasets.to_minari(context_c[:1], "tirl/Place/one-v0")
    ep = minari.load_dataset("tirl/Place/one-v0")[0]
    d = context_c[0]
    env = gym.make(ENV)
    try:
        obs, _ = env.reset(seed=d.seed, options={"duration": d.duration, "goal_offset": d.env_kwargs["goal_offset"]})
        seen, rewards = [obs], []
        for a in ep.actions:
            obs, r, *_ = env.step(a)
            seen.append(obs)
            rewards.append(r)
    finally:
        env.close()
    for key in ("observation", "achieved_goal", "desired_goal"):
        assert np.stack([o[key] for o in seen]).tobytes() == ep.observations[key].tobytes(), key
    assert np.array_equal(np.asarray(rewards), ep.rewards)


def test_refuses_existing_malformed_missing_and_mixed(context_c, root):
    datasets.to_minari(context_c[:2], "tirl/Place/x-v0")
    with pytest.raises(ValueError, match="already exists"):
        datasets.to_minari(context_c[:2], "tirl/Place/x-v0")
    for bad in ("", "../up-v0", "/abs-v0"):
        with pytest.raises(ValueError, match="Minari id"):
            datasets.to_minari(context_c[:2], bad)
    with pytest.raises(ValueError, match="no local Minari dataset"):
        datasets.from_minari("tirl/Place/missing-v0")
    stiff = dataclasses.replace(context_c[1], env_kwargs={**context_c[1].env_kwargs, "compliant": False})
    with pytest.raises(ValueError, match="one env with one set of env kwargs"):
        datasets.to_minari([context_c[0], stiff], "tirl/Place/mixed-v0")
    with pytest.raises(ValueError, match="non-empty list"):
        datasets.to_minari([], "tirl/Place/empty-v0")


def test_a_failed_export_leaves_nothing_behind(context_c, root, monkeypatch):
    import minari.utils

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(minari.utils, "create_dataset_from_buffers", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        datasets.to_minari(context_c[:1], "tirl/Place/failed-v0")
    assert sorted(os.listdir(root)) == []


def test_corrupt_and_foreign_datasets_get_clear_errors(context_c, root):
    datasets.to_minari(context_c[:1], "tirl/Place/corrupt-v0")
    data = root / "tirl" / "Place" / "corrupt-v0" / "data"
    (data / "main_data.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="corrupt"):
        datasets.from_minari("tirl/Place/corrupt-v0")
    datasets.to_minari(context_c[:1], "tirl/Place/badmeta-v0")
    (root / "tirl" / "Place" / "badmeta-v0" / "data" / "metadata.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt metadata"):
        datasets.from_minari("tirl/Place/badmeta-v0")
    # a dataset Minari wrote for another env
    from minari.data_collector import EpisodeBuffer

    obs = np.zeros((3, 4), dtype=np.float32)
    buf = EpisodeBuffer(
        observations=obs,
        actions=np.zeros(2, dtype=np.int64),
        rewards=[1.0, 1.0],
        terminations=[False, True],
        truncations=[False, False],
    )
    minari.create_dataset_from_buffers(
        "other/cartpole-v0",
        [buf],
        env="CartPole-v1",
        author="x",
        author_email="x",
        code_permalink="x",
        algorithm_name="x",
        description="x",
    )
    with pytest.raises(ValueError, match="not written by tirl"):
        datasets.from_minari("other/cartpole-v0")
    meta_path = root / "tirl" / "Place" / "ours-v0" / "data" / "metadata.json"
    datasets.to_minari(context_c[:1], "tirl/Place/ours-v0")
    meta = json.loads(meta_path.read_text())
    meta["env_spec"] = meta["env_spec"].replace("TIRL-Place-v0", "Evil-v0")
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="is for env 'Evil-v0'"):
        datasets.from_minari("tirl/Place/ours-v0")


def test_cli_writes_and_trains_from_a_dataset(root, tmp_path, capsys):
    from tirl_bench.cli import main

    assert main(["demos", "--context", "b", "--minari", "tirl/Place/cli-b-v0"]) == 0
    assert "wrote Minari dataset tirl/Place/cli-b-v0 (4 episodes" in capsys.readouterr().out
    assert main(["demos", "--context", "b", "--minari", "tirl/Place/cli-b-v0"]) == 2  # refused before physics
    assert "already exists" in capsys.readouterr().err
    out = tmp_path / "ck"
    assert main(["train", "--dataset", "tirl/Place/cli-b-v0", "--cost", "rbf", "--epochs", "2", "--out", str(out)]) == 0
    info = json.loads((out / "metrics.json").read_text())["training"]
    assert info["demos"] == {"dataset": "tirl/Place/cli-b-v0", "env_id": "TIRL-Place-v0", "context": "b", "seed": 0}
    assert (
        main(["train", "--dataset", "tirl/Place/cli-b-v0", "--env", "TIRL-PegHole-v1", "--out", str(tmp_path / "ck2")])
        == 2
    )
    assert "come from 'TIRL-Place-v0'" in capsys.readouterr().err
    # without --env, the env is the dataset's own, not the flag's default
    assert main(["demos", "--env", "TIRL-PegHole-v1", "--context", "b", "--minari", "tirl/PegHole/cli-b-v0"]) == 0
    assert (
        main(
            [
                "train",
                "--dataset",
                "tirl/PegHole/cli-b-v0",
                "--cost",
                "rbf",
                "--epochs",
                "2",
                "--out",
                str(tmp_path / "peg"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "peg" / "metrics.json").read_text())["env_id"] == "TIRL-PegHole-v1"


def test_minari_show_prints_the_dataset_card(context_c, root):
    from minari.cli import app
    from typer.testing import CliRunner

    datasets.to_minari(context_c, "tirl/Place/card-v0", context="c", seed=0)
    out = CliRunner().invoke(app, ["show", "tirl/Place/card-v0"], terminal_width=200)
    assert out.exit_code == 0, out.output
    text = " ".join(out.output.split())
    assert "TIRL-Place-v0" in text and "context 'c'" in text and "12 episodes" in text and "durations (s)" in text


def test_metadata_that_is_not_an_object_is_refused_naming_the_file(context_c, root):
    datasets.to_minari(context_c[:1], "tirl/Place/list-v0")
    meta_path = root / "tirl" / "Place" / "list-v0" / "data" / "metadata.json"
    meta_path.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"metadata\.json: Minari dataset 'tirl/Place/list-v0' has corrupt metadata"):
        datasets.from_minari("tirl/Place/list-v0")


def test_an_unwritable_datasets_root_is_refused_before_any_physics(tmp_path, monkeypatch, capsys):
    from tirl_bench.cli import main
    from tirl_envs import demos as demos_mod

    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(blocker / "minari"))  # cannot be made: its parent is a file
    collected = []
    monkeypatch.setattr(demos_mod, "collect", lambda *a, **k: collected.append(a) or [])
    assert main(["demos", "--context", "b", "--minari", "tirl/Place/ro-v0"]) == 2
    assert "is not writable" in capsys.readouterr().err and collected == []


def test_a_dataset_whose_env_spec_is_edited_to_the_other_env_is_refused(context_c, root):
    datasets.to_minari(context_c[:2], "tirl/Place/edited-v0")
    meta_path = root / "tirl" / "Place" / "edited-v0" / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["env_spec"] = (
        meta["env_spec"]
        .replace("TIRL-Place-v0", "TIRL-PegHole-v1")
        .replace("tirl_envs.envs.place:PlaceEnv", "tirl_envs.envs.peg_hole:PegHoleEnv")
    )
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="episode 0: field 'env_id' differs from the content digest written at export"):
        datasets.from_minari("tirl/Place/edited-v0")
    # a forger who also rewrites the episodes' digests through Minari's own API meets the content's evidence
    import dataclasses

    import minari

    forged = [dataclasses.replace(d, env_id="TIRL-PegHole-v1") for d in context_c[:2]]
    storage = minari.load_dataset("tirl/Place/edited-v0").storage
    storage.update_episode_metadata([{"tirl/digests": json.dumps(datasets.digests(d))} for d in forged])
    with pytest.raises(ValueError, match="episode 0: its goal keypoints .* does not come from TIRL-PegHole-v1"):
        datasets.from_minari("tirl/Place/edited-v0")


@pytest.mark.parametrize(
    "member, message",
    [
        ("infos/keypoints", "episode 0: field 'keypoints' differs from the content digest written at export"),
        ("actions", "episode 0: field 'actions' differs from the content digest written at export"),
        ("observations/achieved_goal", r"episode 0: observations\['achieved_goal'\] at step 3 disagree"),
    ],
)
def test_a_dataset_whose_data_is_changed_after_export_is_refused_naming_the_field(context_c, root, member, message):
    import h5py

    datasets.to_minari(context_c[:1], "tirl/Place/changed-v0")
    with h5py.File(root / "tirl" / "Place" / "changed-v0" / "data" / "main_data.hdf5", "r+") as f:
        data = f[f"episode_0/{member}"]
        values = data[...]
        values[3] += 0.01
        data[...] = values
    with pytest.raises(ValueError, match=message):
        datasets.from_minari("tirl/Place/changed-v0")


def test_an_edited_dataset_label_or_a_bad_episode_seed_is_refused(context_c, root):
    with pytest.raises(ValueError, match="is not one of that context's tasks"):
        datasets.to_minari(context_c, "tirl/Place/wrong-v0", context="c", seed=1)
    datasets.to_minari(context_c, "tirl/Place/label-v0", context="c", seed=0)
    meta_path = root / "tirl" / "Place" / "label-v0" / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "tirl_seed": 3}))
    with pytest.raises(ValueError, match="labelled context 'c' with seed 3"):
        datasets.from_minari("tirl/Place/label-v0")
    meta_path.write_text(json.dumps(meta))
    import minari

    storage = minari.load_dataset("tirl/Place/label-v0").storage
    storage.update_episode_metadata([{"seed": "x"}], episode_indices=[1])
    with pytest.raises(ValueError, match="'tirl/Place/label-v0' episode 1: its field 'seed' must be a whole number"):
        datasets.from_minari("tirl/Place/label-v0")
