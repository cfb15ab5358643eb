"""The tirl command end to end on tiny settings."""

import json
import re

import gymnasium as gym
import numpy as np
import pytest

from tirl_bench.cli import main
from tirl_envs.wrappers import RandomTaskReset


def test_demos_train_eval_roundtrip(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--env", "TIRL-Place-v0", "--context", "b", "--seed", "0", "--out", str(demos)]) == 0
    table = capsys.readouterr().out
    assert "final dist cm" in table and table.count("True") == 4
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--env",
                "TIRL-Place-v0",
                "--cost",
                "lambda-rbf",
                "--demos",
                str(demos),
                "--epochs",
                "20",
                "--out",
                str(run),
            ]
        )
        == 0
    )
    metrics = json.loads((run / "metrics.json").read_text())
    assert len(metrics["train_loss"]) == 20 and metrics["final_train_loss"] < metrics["train_loss"][0]
    import hashlib

    # where the demos came from, as facts the file records: its digest, and the context and seed `tirl demos`
    # wrote into it (b, 0), not --context's default (c)
    assert metrics["training"]["demos"] == {
        "file": str(demos),
        "sha256": hashlib.sha256(demos.read_bytes()).hexdigest(),
        "context": "b",
        "seed": 0,
    }
    assert "context" not in metrics["training"]
    assert (run / "weights.safetensors").exists() and (run / "cost.json").exists()
    out = tmp_path / "eval.json"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run),
                "--durations",
                "2.5,7",
                "--bins",
                "2",
                "--goals-per-bin",
                "2",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rep = json.loads(out.read_text())
    assert set(rep["summary"]) >= {"final_distance_cm_mean", "success_rate", "speed_error_mean"}
    assert set(rep["by_duration"]) == {"2.5", "7"} and set(rep["by_bin"]) == {"2"}
    assert len(rep["episodes"]) == 4
    assert {"duration", "bin_cm", "goal_offset", "final_distance", "success", "speed_error"} <= set(rep["episodes"][0])
    assert "duration" in capsys.readouterr().out


def test_train_and_bench_flags_are_the_training_settings_fields():
    import dataclasses

    from tirl_bench.cli import build_parser
    from tirl_irl.settings import TrainSettings

    sub = build_parser()._subparsers._group_actions[0].choices
    for command in ("train", "bench"):
        dests = {a.dest for a in sub[command]._actions}
        for f in dataclasses.fields(TrainSettings):
            if f.name not in ("inner_rule", "profile"):
                assert f.name in dests, (command, f.name)
    with pytest.raises(SystemExit, match="2"):
        main(["train", "--cost", "mlp", "--select-epoch", "best", "--out", "x"])


def test_train_resume_continues_bit_for_bit(tmp_path, monkeypatch, capsys):
    from tirl_irl import train as train_mod

    demos = tmp_path / "d.npz"
    assert main(["demos", "--context", "b", "--out", str(demos)]) == 0
    flags = ["train", "--cost", "lambda-mlp", "--demos", str(demos), "--epochs", "30", "--snapshot-every", "10"]
    assert main(flags + ["--out", str(tmp_path / "whole")]) == 0
    real = train_mod.Snapshots.save
    saves = []

    def interrupt_after_two(self, epoch, *a):  # Ctrl-C right after the second snapshot
        real(self, epoch, *a)
        saves.append(epoch)
        if len(saves) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_mod.Snapshots, "save", interrupt_after_two)
    part = tmp_path / "part"
    assert main(flags + ["--out", str(part)]) == 130
    again = " ".join(flags[1:] + ["--out", str(part), "--resume"])
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            f"tirl train: interrupted at epoch 20 of 30; the snapshot holds epoch 20; continue with: tirl train {again}"
        )
    )
    assert saves == [10, 20] and (part / "snapshot.safetensors").is_file() and not (part / "cost.json").exists()
    monkeypatch.setattr(train_mod.Snapshots, "save", real)
    assert main(flags + ["--out", str(part), "--resume"]) == 0
    assert not (part / "snapshot.safetensors").exists()
    assert (part / "weights.safetensors").read_bytes() == (tmp_path / "whole" / "weights.safetensors").read_bytes()
    whole, resumed = (json.loads((d / "metrics.json").read_text()) for d in (tmp_path / "whole", part))
    assert whole["train_loss"] == resumed["train_loss"] and whole["validation_loss"] == resumed["validation_loss"]
    assert (
        main(["train", "--cost", "lambda-rbf", "--demos", str(demos), "--out", str(tmp_path / "none"), "--resume"]) == 2
    )
    assert "holds no snapshot.safetensors" in capsys.readouterr().err
    # a snapshot of another run (other settings) is refused, not silently continued
    assert main(flags + ["--out", str(part), "--epochs", "40"]) == 2  # a finished checkpoint is not replaced
    assert "already holds a checkpoint" in capsys.readouterr().err
    assert main(flags + ["--out", str(part), "--epochs", "40", "--force"]) == 0  # fresh: the old snapshot was removed
    monkeypatch.setattr(train_mod.Snapshots, "save", interrupt_after_two)
    saves.clear()
    assert main(flags + ["--out", str(part), "--force"]) == 130
    capsys.readouterr()
    assert main(flags + ["--out", str(part)]) == 2  # neither --resume nor --force over a snapshot
    assert "--resume continues it, --force starts again" in capsys.readouterr().err
    assert (part / "snapshot.safetensors").is_file()
    monkeypatch.setattr(train_mod.Snapshots, "save", real)
    assert main(flags[:-2] + ["--snapshot-every", "10", "--inner-lr", "2", "--out", str(part), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "belongs to another run (inner_lr: " in err and "2.0 here" in err


def test_version_and_examples_and_no_doubled_defaults(capsys):
    from tirl_bench.cli import build_parser
    from tirl_envs.version import __version__

    with pytest.raises(SystemExit, match="0"):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"tirl {__version__}"
    sub = build_parser()._subparsers._group_actions[0].choices
    for name, parser in sub.items():
        text = parser.format_help()
        assert "examples:" in text and f"tirl {name}" in text, name
        assert "(default: None)" not in text and "default: False" not in text, name


def test_train_select_epoch_flag(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--env", "TIRL-Place-v0", "--context", "b", "--out", str(demos)]) == 0
    for choice in ("rotated", "last"):
        run = tmp_path / choice
        assert (
            main(
                [
                    "train",
                    "--env",
                    "TIRL-Place-v0",
                    "--cost",
                    "lambda-mlp",
                    "--demos",
                    str(demos),
                    "--epochs",
                    "20",
                    "--select-epoch",
                    choice,
                    "--out",
                    str(run),
                ]
            )
            == 0
        )
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["training"]["select_epoch"] == choice
        if choice == "rotated":
            assert metrics["validation_epochs"] == [10, 20] and metrics["selected_epochs"] in (10, 20)
            assert metrics["training"]["selection"]["rotated_loss"] == min(metrics["validation_loss"])
            assert "kept epoch" in capsys.readouterr().out
        else:
            assert metrics["validation_loss"] == [] and "selection" not in metrics["training"]
    with pytest.raises(SystemExit, match="2"):
        main(["train", "--select-epoch", "best", "--out", str(tmp_path / "z")])


def test_backend_and_rate_flags(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--env", "TIRL-Place-v0", "--context", "b", "--backend", "mujoco", "--out", str(demos)]) == 0
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--env",
                "TIRL-Place-v0",
                "--cost",
                "lambda-rbf",
                "--demos",
                str(demos),
                "--epochs",
                "3",
                "--out",
                str(run),
            ]
        )
        == 0
    )
    assert json.loads((run / "metrics.json").read_text())["training"]["backend"] == "mujoco"
    out = tmp_path / "eval.json"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run),
                "--durations",
                "2",
                "--bins",
                "1",
                "--goals-per-bin",
                "1",
                "--backend",
                "pybullet",
                "--control-hz",
                "10",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    rep = json.loads(out.read_text())
    assert (rep["backend"], rep["control_hz"]) == ("pybullet", 10.0)
    assert np.isfinite(rep["episodes"][0]["speed_error"])  # against the expert at 10 Hz (same shape)
    capsys.readouterr()
    assert (
        main(
            [
                "train",
                "--env",
                "TIRL-Place-v0",
                "--demos",
                str(demos),
                "--backend",
                "pybullet",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "'mujoco' backend but --backend is 'pybullet'" in capsys.readouterr().err


def test_cli_bad_input(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    main(["demos", "--env", "TIRL-PegHole-v1", "--context", "b", "--out", str(demos)])
    assert main(["train", "--env", "TIRL-Place-v0", "--demos", str(demos), "--out", str(tmp_path / "x")]) == 2
    assert "come from 'TIRL-PegHole-v1'" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(tmp_path)]) == 2
    assert "holds no checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):
        main(["train", "--cost", "gp", "--out", str(tmp_path / "y")])
    assert "invalid choice: 'gp'" in capsys.readouterr().err


def test_random_task_reset_draws_from_the_seeded_generator():
    env = RandomTaskReset(gym.make("TIRL-Place-v0"), durations=(2.0, 6.0), goal_radius=0.01)
    horizons = []
    for seed in (0, 0, 1):
        obs, _ = env.reset(seed=seed)
        horizons.append((env.unwrapped.horizon, tuple(env.unwrapped.episode_goal_offset)))
    assert horizons[0] == horizons[1] and horizons[0] != horizons[2]
    assert all(10 <= h <= 30 and np.linalg.norm(g) <= 0.01 for h, g in horizons)
    env.reset(options={"duration": 1.0})
    assert env.unwrapped.horizon == 5
    with pytest.raises(ValueError, match="low <= high"):
        RandomTaskReset(gym.make("TIRL-Place-v0"), durations=(6.0, 2.0))


def test_rl_benchmark_smoke(tmp_path):
    from tirl_bench.rl import RLPreset, run

    res = run(
        RLPreset(
            name="t",
            algo="ppo",
            timesteps=64,
            cost_epochs=2,
            eval_durations=(2.0,),
            eval_goals=1,
            costs=("lambda-rbf", "rbf"),
            eval_every=32,
            curve_goals=1,
            gail=False,
            extra=("env+plan:lambda-rbf",),
        ),
        tmp_path,
        workers=1,
    )
    assert set(res["rewards"]) == {"env", "lambda-rbf/potential", "rbf/potential", "env+plan:lambda-rbf"}
    by_name = {a["reward"]: a for a in res["agents"]}
    assert by_name["env"]["plan_alone"] is None and by_name["env"]["potential_scale"] is None
    assert set(by_name["env+plan:lambda-rbf"]["plan_alone"]) == {"2.0"}
    assert by_name["lambda-rbf/potential"]["potential_scale"] > 0
    for by_duration in res["rewards"].values():
        assert set(by_duration["2.0"]) == {
            "success_rate",
            "success_with_grasp_rate",
            "final_distance_cm",
            "speed_error_cm2",
        }
        assert by_duration["2.0"]["success_with_grasp_rate"] <= by_duration["2.0"]["success_rate"]
    assert [p["steps"] for p in res["agents"][0]["learning_curve"]] == [0, 32, 64]  # the budget, not PPO's 512
    for name in ("results.md", "results.json", "learning_curves.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert any((tmp_path / "tensorboard").rglob("events.out.tfevents*"))
    from tirl_bench.rl_agents import load_agent
    from tirl_bench.rl_score import evaluate_agent

    for name, a in by_name.items():  # every scored policy is saved, and acts as it was scored
        agent = load_agent(a["agent_dir"])
        assert agent.meta["reward"] == name and (agent.plan_cost is not None) == ("+plan" in name)
    agent = load_agent(by_name["env+plan:lambda-rbf"]["agent_dir"])
    again = evaluate_agent(agent.env_id, agent.policy, (2.0,), 1, 0, agent.plan_cost, agent.meta["residual_scale"])
    assert again == by_name["env+plan:lambda-rbf"]["eval"]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["eval", "--checkpoint", "x", "--durations", ""], "at least one duration"),
        (["eval", "--checkpoint", "x", "--bins", "-1"], r"goal bins must be cm in \(0, 8\]"),
        (["train", "--out", "x", "--epochs", "0"], "whole number >= 1"),
        (["train", "--out", "x", "--outer-lr", "inf"], "finite number > 0"),
        (["train", "--out", "x", "--demos", "/nonexistent.npz"], "no such file"),
        (["train", "--out", "x", "--inner", "newton"], "invalid choice: 'newton'"),
        (["bench", "--durations", "0"], r"durations must be seconds in \[1, 10\]"),
        (["bench", "--bins", "50"], r"goal bins must be cm in \(0, 8\]"),
        (["bench", "--inner", "gn,magic"], "expected comma-separated names from gn, paper"),
        (["demos", "--seed", "-1"], "whole number >= 0"),
        (["train", "--out", "x", "--seed", "1.5"], "whole number >= 0"),
    ],
)
def test_bad_cli_arguments_are_refused_before_any_work(argv, match, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert re.search(match, capsys.readouterr().err)


def test_unusable_output_paths_are_refused_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    (tmp_path / "ck").mkdir()
    (tmp_path / "ck" / "cost.json").write_text("{}")  # a checkpoint path that passes the existence check
    for argv in (
        ["train", "--out", str(a_file)],
        ["demos", "--out", str(a_file / "d.npz")],
        ["bench", "--preset", "micro", "--out", str(a_file)],
        ["eval", "--checkpoint", str(tmp_path / "ck"), "--json", str(tmp_path)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "is an existing file" in err or "is a directory" in err or "not writable" in err, err
    assert a_file.read_text() == "x"


def test_help_is_fast_and_does_not_import_torch():
    import subprocess
    import sys

    code = "import sys, tirl_bench.cli as c; c.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
    helps = subprocess.run(
        [sys.executable, "-m", "tirl_bench.cli", "train", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "(default: gn)" in helps and "(default: 500)" in helps and "(default: None)" not in helps


def test_thread_policy_training_is_single_threaded_and_restores_the_setting():
    import torch

    from tests.irl.test_irl import kinematic_batch
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    batch = kinematic_batch(dtype=torch.float32)
    before = torch.get_num_threads()
    seen = []
    from tirl_irl.adam import Adam  # the trainer's outer optimiser

    real = Adam.step

    def spy(self, *a, **k):
        seen.append(torch.get_num_threads())
        return real(self, *a, **k)

    Adam.step = spy
    torch.set_num_threads(2)
    try:
        fit("lambda-rbf", batch, settings_for("lambda-rbf", epochs=3))
        assert torch.get_num_threads() == 2
    finally:
        Adam.step = real
        torch.set_num_threads(before)
    assert seen == [1, 1, 1]


def test_rl_refuses_unknown_agents_and_bad_seeds_before_any_work(tmp_path, capsys):
    assert main(["rl", "--agents", "lambda-rbf/potential+plan,foo", "--out", str(tmp_path / "r")]) == 2
    assert "agent 'foo'" in capsys.readouterr().err
    assert not (tmp_path / "r" / "results.json").exists()
    with pytest.raises(SystemExit):
        main(["rl", "--seeds", "0,-1"])
    assert "whole numbers >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["rl", "--seed", "0", "--seeds", "1,2"])
    assert "not allowed with" in capsys.readouterr().err


def test_rl_cli_choices_are_the_librarys_reward_types_and_modes():
    from tirl_bench.cli import build_parser
    from tirl_envs.envs.base import REWARD_TYPES
    from tirl_irl.rewards import REWARD_MODES

    rl = build_parser()._subparsers._group_actions[0].choices["rl"]
    choices = {a.dest: tuple(a.choices) for a in rl._actions if a.choices}
    assert choices["env_reward"] == REWARD_TYPES and choices["mode"] == REWARD_MODES


def test_rl_preset_refuses_demos_in_replay_without_a_replay_buffer():
    from tirl_bench.rl import RLPreset

    with pytest.raises(ValueError, match="needs algo='sac'"):
        RLPreset(name="t", algo="ppo", gail=False, demo_copies=2).validate()
    with pytest.raises(ValueError, match="demo_copies must be >= 0"):
        RLPreset(name="t", demo_copies=-1).validate()


def test_best_policy_keeps_the_policy_of_the_best_training_window():
    import torch

    from tirl_bench.rl_score import BestPolicy

    policy = torch.nn.Linear(1, 1)
    best = BestPolicy(window=2)
    outcomes = [(0, 0.0), (1, 1.0), (1, 2.0), (0, 3.0), (1, 4.0), (1, 5.0), (0, 6.0)]  # (success, weight)
    for step, (ok, w) in enumerate(outcomes):
        with torch.no_grad():
            policy.weight.fill_(w)
        best.update(policy, [{"is_success": bool(ok)}, {}], [True, False], step)  # the 2nd env is mid-episode
    # windows: [0,1] [1,1] [1,0] [0,1] [1,1] [1,0]: the last 100% window ends at step 5 (ties go later)
    assert (best.best, best.best_step) == (1.0, 5)
    assert best.restore(policy) and policy.weight.item() == 5.0
    assert not BestPolicy(window=3).restore(policy)


def test_best_policy_scores_the_worst_duration_group_and_asks_for_the_grasp():
    import torch

    from tirl_bench.rl_score import BestPolicy

    policy = torch.nn.Linear(1, 1)
    best = BestPolicy(window=1, durations=(2.0, 6.0), control_hz=10.0)

    def episode(w, horizon, ok, intact=True):
        with torch.no_grad():
            policy.weight.fill_(w)
        best.update(policy, [{"is_success": ok, "grasp_intact": intact, "horizon": horizon}], [True], int(w))

    episode(1, 60, True)  # only the slow group has an episode: nothing is kept yet
    assert best.state is None
    episode(2, 25, False)  # 2.5 s is nearest 2 s: that group fails, score 0
    assert best.best == 0.0
    episode(3, 20, True, intact=False)  # in the hole, peg dropped: still a failure
    assert best.best == 0.0 and best.best_step == 3
    episode(4, 21, True)  # both groups succeed
    assert (best.best, best.best_step) == (1.0, 4)
    episode(5, 55, False)  # the slow group fails: not kept
    assert best.restore(policy) and policy.weight.item() == 4.0
    with pytest.raises(ValueError, match="control_hz"):
        BestPolicy(window=2, durations=(2.0,))


def test_bench_cli_presets_are_the_librarys_presets():
    from tirl_bench.cli import build_parser
    from tirl_bench.presets import PRESETS

    bench = build_parser()._subparsers._group_actions[0].choices["bench"]
    choices = {a.dest: tuple(a.choices) for a in bench._actions if a.choices}
    assert set(choices["preset"]) == set(PRESETS)
    from tirl_bench.rl_presets import RL_PRESETS

    rl = build_parser()._subparsers._group_actions[0].choices["rl"]
    assert set(next(a.choices for a in rl._actions if a.dest == "preset")) == set(RL_PRESETS)


def test_rl_env_agent_names_pick_the_envs_reward_type():
    from tirl_bench.rl import RLPreset, make_env, parse_agent

    preset = RLPreset(name="t", gail=False, extra=("env/staged",)).validate()
    assert parse_agent("env") == ("env", None, None, None)
    assert parse_agent("env/staged") == ("env", None, "staged", None)
    for name, want in (("env", "dense-grasp"), ("env/staged", "staged"), ("env/sparse", "sparse")):
        env = make_env(preset, name, None, seed=0)
        assert env.unwrapped.reward_type == want, name
        env.close()
    with pytest.raises(ValueError, match="takes a reward type from"):
        RLPreset(name="t", extra=("env/shaped",)).validate()


def test_a_damaged_snapshot_is_refused_not_silently_restarted(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--context", "b", "--out", str(demos)]) == 0
    out = tmp_path / "ck"
    out.mkdir()
    (out / "snapshot.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not a header")
    argv = ["train", "--cost", "lambda-rbf", "--demos", str(demos), "--epochs", "5", "--out", str(out), "--resume"]
    assert main(argv) == 2
    assert "not a readable training snapshot" in capsys.readouterr().err
    assert not (out / "cost.json").exists()


def test_eval_replans_under_perturbations_and_writes_the_same_summary(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--context", "b", "--epochs", "20", "--out", str(run)]) == 0
    common = ["eval", "--checkpoint", str(run), "--durations", "2", "--bins", "1", "--goals-per-bin", "2"]
    for controller in ("open-loop", "replan"):
        out = tmp_path / f"{controller}.json"
        argv = [
            *common,
            "--controller",
            controller,
            "--perturb",
            "speed-change",
            "--perturb",
            "noise",
            "--json",
            str(out),
        ]
        assert main(argv) == 0
        rep = json.loads(out.read_text())
        assert rep["controller"] == controller and rep["perturbations"] == ["speed-change", "noise"]
        assert rep["summary"]["n"] == 2 and set(rep["summary"]) >= {"final_distance_cm_mean", "success_rate"}
        assert (rep["replan_every"] == 1) == (controller == "replan")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([*common, "--perturb", "wind"])
    assert e.value.code == 2 and "invalid choice: 'wind'" in capsys.readouterr().err


def test_a_primitive_trains_and_evaluates_like_any_method(tmp_path, capsys):
    from tirl_envs import demos as demos_mod

    demos = tmp_path / "d.npz"
    demos_mod.save(demos_mod.collect("TIRL-Place-v0", "b", 0), demos, context="b", seed=0)
    run = tmp_path / "dmp"
    assert main(["train", "--demos", str(demos), "--cost", "dmp", "--out", str(run)]) == 0
    assert "leave-one-demo-out" in capsys.readouterr().out
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["primitive"] == "dmp" and len(metrics["selection"]) == 6
    assert metrics["demos"]["context"] == "b"
    report = tmp_path / "e.json"
    argv = ["eval", "--checkpoint", str(run), "--durations", "3", "--goals-per-bin", "1", "--json", str(report)]
    assert main([*argv, "--controller", "online", "--perturb", "speed-change"]) == 0
    rep = json.loads(report.read_text())
    assert rep["method"] == "dmp" and rep["controller"] == "online" and rep["perturbations"] == ["speed-change"]
    assert rep["summary"]["n"] == 3 and rep["summary"]["success_rate"] == 1.0
    # flags of the other kind of method are refused, in one line, before any work
    assert main(["train", "--demos", str(demos), "--cost", "dmp", "--epochs", "5", "--out", str(tmp_path / "x")]) == 2
    assert "--epochs set the bi-level IRL training" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(run), "--controller", "replan"]) == 2
    assert "a movement primitive runs under --controller" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(run), "--steps", "3"]) == 2
    assert "--steps set a learned cost's planner" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_eval_plans_goal_exact_on_request(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--cost", "lambda-rbf", "--context", "b", "--epochs", "10", "--out", str(run)]) == 0
    out = tmp_path / "e.json"
    argv = ["eval", "--checkpoint", str(run), "--durations", "3", "--goals-per-bin", "1", "--json", str(out)]
    assert main([*argv, "--finish", "goal-exact"]) == 0
    rep = json.loads(out.read_text())
    assert rep["finish"] == "goal-exact" and rep["summary"]["planned_distance_cm_mean"] < 1e-4
    assert main(["eval", "--checkpoint", str(run), "--controller", "online"]) == 2
    assert "a learned cost runs under --controller open-loop or replan" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command", ["bench --preset micro --out {}", "train --cost dmp --out {}", "demos --out {}.npz"]
)
def test_a_name_the_file_system_refuses_gets_one_line(tmp_path, capsys, command):
    long = str(tmp_path / ("a" * 300))
    assert main(command.format(long).split()) == 2
    err = capsys.readouterr().err.strip()
    assert "File name too long" in err and len(err.splitlines()) == 1


def test_eval_refuses_flags_its_controller_does_not_use_and_says_what_it_evaluates(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--cost", "lambda-rbf", "--context", "b", "--epochs", "5", "--out", str(run)]) == 0
    capsys.readouterr()
    base = ["eval", "--checkpoint", str(run), "--durations", "3", "--goals-per-bin", "1"]
    assert main([*base, "--replan-every", "3"]) == 2
    assert "--replan-every sets the replanner; it needs --controller replan" in capsys.readouterr().err
    assert main([*base, "--controller", "replan", "--steps", "2"]) == 2
    assert "--steps and --lr set the open-loop plan" in capsys.readouterr().err
    out = tmp_path / "e.json"
    assert main([*base, "--perturb", "push", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        f"evaluating lambda-rbf from {run} on TIRL-Place-v0 (pybullet, 5 Hz), controller open-loop, "
        "perturbations: push; 3 tasks (paper)"
    )
    assert lines[-1] == f"wrote the report to {out}"


def test_demos_shows_each_demo_as_it_is_collected(tmp_path, capsys, monkeypatch):
    from tirl_envs import demos as demos_mod

    seen = []
    real = demos_mod.expert_demo
    monkeypatch.setattr(
        demos_mod, "expert_demo", lambda *a, **k: seen.append(len(capsys.readouterr().out)) or real(*a, **k)
    )
    assert main(["demos", "--context", "b", "--out", str(tmp_path / "d.npz")]) == 0
    assert len(seen) == 4 and all(n > 0 for n in seen)  # something was printed before each collection started


def test_train_and_demos_replace_nothing_without_force(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--context", "b", "--out", str(demos)]) == 0
    before = demos.read_bytes()
    assert main(["demos", "--context", "a", "--out", str(demos)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and demos.read_bytes() == before
    run = tmp_path / "run"
    assert main(["train", "--cost", "lambda-rbf", "--demos", str(demos), "--epochs", "3", "--out", str(run)]) == 0
    (run / "eval.json").write_text("{}")  # a report of these weights
    weights = (run / "weights.safetensors").read_bytes()
    assert main(["train", "--cost", "dmp", "--demos", str(demos), "--out", str(run)]) == 2
    assert "already holds a checkpoint" in capsys.readouterr().err
    assert (run / "weights.safetensors").read_bytes() == weights and (run / "eval.json").exists()
    assert main(["train", "--cost", "dmp", "--demos", str(demos), "--out", str(run), "--force"]) == 0
    assert (run / "primitive.json").exists() and not (run / "cost.json").exists()
    assert not (run / "weights.safetensors").exists() and not (run / "eval.json").exists()  # nothing stale


def _damage(path, edit):
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(path), framework="pt") as f:
        values, tensors = json.loads(f.metadata()["tirl"]), {k: f.get_tensor(k) for k in f.keys()}
    edit(tensors, values)
    save_file(tensors, str(path), metadata={"tirl": json.dumps(values)})


def _set(d, key, value):
    d[key] = value


DAMAGES = {
    "a cost tensor removed": lambda t, v: t.pop(next(k for k in t if k.startswith("cost."))),
    "a cost tensor added": lambda t, v: _set(t, "cost.extra", t[next(k for k in t if k.startswith("cost."))].clone()),
    "a cost tensor reshaped": lambda t, v: _set(
        t, (k := next(k for k in t if k.startswith("cost."))), t[k].reshape(-1)[:1]
    ),
    "a NaN in a cost tensor": lambda t, v: (
        t[next(k for k in t if k.startswith("cost."))].view(-1).__setitem__(0, float("nan"))
    ),
    "garbage history": lambda t, v: _set(v, "history", {"train_loss": "x"}),
    "garbage Adam state": lambda t, v: _set(v, "adam", {"steps": "x", "lr": None}),
    "epoch -3": lambda t, v: _set(v, "epoch", -3),
    "epoch 10**9": lambda t, v: _set(v, "epoch", 10**9),
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_but_readable_snapshot_is_refused_in_one_line(tmp_path, monkeypatch, capsys, damage):
    from tirl_irl import train as train_mod

    real = train_mod.Snapshots.save

    def interrupt(self, epoch, *a):
        real(self, epoch, *a)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod.Snapshots, "save", interrupt)
    out = tmp_path / "run"
    flags = [
        "train",
        "--cost",
        "lambda-rbf",
        "--context",
        "b",
        "--epochs",
        "20",
        "--snapshot-every",
        "10",
        "--out",
        str(out),
    ]
    assert main(flags) == 130
    monkeypatch.setattr(train_mod.Snapshots, "save", real)
    _damage(out / "snapshot.safetensors", DAMAGES[damage])
    capsys.readouterr()
    assert main([*flags, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("tirl train: error:") and "damaged training snapshot" in err, err
    assert not (out / "cost.json").exists()


@pytest.mark.parametrize(
    "argv, module, extra",
    [
        (["rl", "--preset", "quick"], "stable_baselines3", "rl"),
        (["bench", "--preset", "micro"], "torchrl", "bc"),
        (["bench", "--preset", "micro", "--baselines", "none"], "movement_primitives", "primitives"),
    ],
)
def test_a_missing_extra_is_named_before_any_work(tmp_path, capsys, monkeypatch, argv, module, extra):
    import importlib.util
    import time

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else real(name, *a))
    t0 = time.perf_counter()
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert f'pip install -e ".[{extra}]"' in err and len(err.splitlines()) == 1
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "out" / "cells").exists()


@pytest.mark.xdist_group("micro-grid")  # "auto" would find the local Ray instance a micro-grid test starts
def test_ray_auto_without_a_cluster_is_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    argv = ["bench", "--preset", "micro", "--executor", "ray", "--address", "auto", "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tirl bench: error: Ray found no cluster at 'auto'") and len(err.splitlines()) == 1


def _tiny_checkpoint(path, env_id="TIRL-Place-v0", cost="lambda-rbf"):
    from tirl_envs import demos
    from tirl_irl.checkpoint import save
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    trained, _ = fit(cost, demos.collect(env_id, "c", 0)[:2], settings_for(cost, epochs=2), seed=0)
    return save(trained, path)


def test_rl_trains_on_a_checkpoint_as_saved_and_never_fits_its_cost(tmp_path, monkeypatch):
    from tirl_bench import rl
    from tirl_irl import fit as fit_mod

    ckpt = _tiny_checkpoint(tmp_path / "ck")
    monkeypatch.setattr(fit_mod, "fit", lambda *a, **k: pytest.fail("the checkpoint's cost was fitted again"))
    preset = rl.RLPreset(
        name="t",
        algo="ppo",
        timesteps=64,
        eval_durations=(2.0,),
        eval_goals=1,
        eval_every=64,
        curve_goals=1,
        agents=("lambda-rbf/potential",),
        checkpoint=str(ckpt),
    )
    res = rl.run(preset, tmp_path / "out", workers=1)
    assert res["agents"][0]["potential_scale"] > 0
    # the config records the weights, not the path: a copy elsewhere is the same agent, other weights are not
    import shutil

    shutil.copytree(ckpt, tmp_path / "copy")
    same = rl.agent_config(rl.replace(preset, checkpoint=str(tmp_path / "copy")), "lambda-rbf/potential", 0)
    assert rl.config_hash(same) == rl.config_hash(rl.agent_config(preset, "lambda-rbf/potential", 0))
    assert rl.finished_agent(tmp_path / "out", preset, "lambda-rbf/potential", 0) is not None


def test_rl_checkpoint_sets_env_and_agents_and_refuses_mismatches_in_one_line(tmp_path, monkeypatch, capsys):
    from tirl_bench import rl

    ckpt = _tiny_checkpoint(tmp_path / "ck")
    seen = []

    def fake_run(preset, out, workers):
        seen.append(preset)
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.md").write_text("")

    monkeypatch.setattr(rl, "run", fake_run)
    assert main(["rl", "--checkpoint", str(ckpt), "--mode", "raw", "--out", str(tmp_path / "r")]) == 0
    assert seen[0].env == "TIRL-Place-v0" and seen[0].rewards == ("lambda-rbf/raw",)
    for argv, says in (
        (["--env", "TIRL-PegHole-v1"], "trained on 'TIRL-Place-v0', not 'TIRL-PegHole-v1'"),
        (["--agents", "env,rbf/potential"], "holds a lambda-rbf cost, which none of the agents"),
    ):
        assert main(["rl", "--checkpoint", str(ckpt), *argv, "--out", str(tmp_path / "r2")]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1, err
    (ckpt / "weights.safetensors").write_bytes(b"garbage")
    assert main(["rl", "--checkpoint", str(ckpt), "--out", str(tmp_path / "r3")]) == 2
    assert "do not match the checkpoint's recorded hash" in capsys.readouterr().err
    assert len(seen) == 1 and not (tmp_path / "r3" / "results.json").exists()


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["train", "--epochs", "0"],
        ["eval", "--checkpoint", "x", "--perturb", "wind"],
        ["rl", "--seed", "0", "--seeds", "1"],
    ],
)
def test_argument_errors_are_one_line_naming_the_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("tirl") and "error:" in err and "--help)" in err


def test_eval_runs_a_headroom_split_and_refuses_durations_beside_it(tmp_path, capsys):
    ckpt = _tiny_checkpoint(tmp_path / "ck")
    report = tmp_path / "far.json"
    argv = ["eval", "--checkpoint", str(ckpt), "--split", "far-goals", "--goals-per-bin", "1", "--json", str(report)]
    assert main(argv) == 0
    assert "10 tasks (far-goals)" in capsys.readouterr().out
    rep = json.loads(report.read_text())
    assert rep["split"] == "far-goals" and {e["bin_cm"] for e in rep["episodes"]} == {6.5, 8.0}
    assert all("peak_contact_force" in e and "arrival_error" in e for e in rep["episodes"])
    assert main(["eval", "--checkpoint", str(ckpt), "--split", "far-goals", "--durations", "2"]) == 2
    assert "drop --durations" in capsys.readouterr().err
