"""The benchmark pipeline on the micro preset, resume, statistics and argument checks."""
import json

import numpy as np
import pytest

from benchmarks import presets, run as bench
from benchmarks.stats import iqm, iqm_with_ci, mean_std, probability_of_improvement
from benchmarks.cli import main as cli_main

MICRO = presets.get("micro")
OUTPUTS = ["manifest.json", "episodes.jsonl", "cells.json", "leaderboard.md", "leaderboard.json", "by_bin.png",
           "speed_by_duration.png", "training_loss.png", "lambda_rbf_weights_place.png",
           "planned_trajectories_place.png"]


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("micro")
    records = bench.run(MICRO, out, workers=1, progress=False)
    return out, records


def test_micro_pipeline_writes_every_file(micro_run):
    out, records = micro_run
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0, name
    # 2 costs x 2 variants (gn/tuned, paper/paper), the bc baseline, and the 2 naive movers
    assert len(records) == 7
    rows = [json.loads(l_) for l_ in (out / "episodes.jsonl").read_text().splitlines()]
    n_test = len(MICRO.durations) * len(MICRO.bins_cm) * MICRO.goals_per_bin
    assert sum(r["split"] == "test" for r in rows) == 7 * n_test
    assert {"env", "cost", "method", "variant", "context", "seed", "duration", "bin_cm", "goal_offset",
            "final_distance", "planned_distance", "success", "speed_error", "grasp_intact"} <= set(rows[0])
    lb = json.loads((out / "leaderboard.json").read_text())
    place = lb["envs"]["TIRL-Place-v0"]
    assert lb["methods"] == ["rbf [gn/tuned]", "lambda-rbf [gn/tuned]", "rbf [paper/paper]", "lambda-rbf [paper/paper]",
                             "bc [baseline]", "cartesian-line [naive]", "joint-line [naive]"]
    # the leaderboard's numbers are the means of the episodes they summarise
    for method in lb["methods"]:
        mine = [r for r in rows if r["method"] == method and r["split"] == "test"]
        assert place["test"][method][0] == pytest.approx(100 * np.mean([r["final_distance"] for r in mine]))
        assert place["test_planned_cm"][method][0] == pytest.approx(100 * np.mean([r["planned_distance"] for r in mine]),
                                                                    nan_ok=True)
    # the naive movers reach the goal in the model and miss it in physics (by more than Place's 2 cm radius)
    for mover in ("cartesian-line [naive]", "joint-line [naive]"):
        assert place["test_planned_cm"][mover][0] < 0.5 and place["test"][mover][0] > 2.0
    # bc is trained on the cell's demos with the preset's epochs and run closed loop (no plan)
    bc = next(r for r in records if r["cost"] == "bc")
    assert bc["training"]["settings"]["epochs"] == MICRO.bc_epochs == len(bc["training"]["train_loss"])
    assert bc["training"]["train_loss"][-1] < bc["training"]["train_loss"][0]
    assert all(np.isnan(r["planned_distance"]) for r in bc["rows"]) and "bc [baseline]" in place["by_duration"]
    # the cost cells record the rule they were trained with
    assert {r["training"]["inner_rule"] for r in records if r["training"] and "inner_rule" in r["training"]} == \
        {"gn", "paper"}
    assert "lambda-rbf [gn/tuned] > rbf [gn/tuned]" in place["probability_of_improvement"]
    md = (out / "leaderboard.md").read_text()
    assert "Table I" in md and "paper" in md and "IQM" in md and "joint-line [naive]" in md


def test_resume_skips_finished_cells_and_equals_uninterrupted_run(micro_run, tmp_path, monkeypatch):
    full_dir, _ = micro_run
    part = tmp_path / "part"
    bench.run(MICRO, part, workers=1, progress=False, max_cells=1)  # "killed" after the first cell
    first = sorted((part / "cells").glob("*.json"))
    assert len(first) == 1
    before = first[0].read_bytes()
    computed = []
    real = bench.run_cell
    monkeypatch.setattr(bench, "run_cell", lambda cell, *a, **k: computed.append(cell.key) or real(cell, *a, **k))
    bench.run(MICRO, part, workers=1, progress=False)
    assert len(computed) == 6 and all(c not in first[0].name for c in computed)
    assert first[0].read_bytes() == before
    assert (part / "episodes.jsonl").read_text() == (full_dir / "episodes.jsonl").read_text()


def test_results_do_not_depend_on_worker_count(micro_run, tmp_path):
    full_dir, _ = micro_run
    bench.run(MICRO, tmp_path, workers=2, progress=False)
    assert (tmp_path / "episodes.jsonl").read_text() == (full_dir / "episodes.jsonl").read_text()


def test_statistics_on_hand_made_numbers():
    m, s = mean_std([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and s == pytest.approx(np.sqrt(5 / 3))
    assert mean_std([7.0]) == (7.0, 0.0)
    assert iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx((3 + 4 + 5 + 6) / 4)
    scores = {"a": np.array([[1.0, 2, 3, 4], [5, 6, 7, 8]]), "b": np.zeros((2, 4))}
    est = iqm_with_ci(scores, reps=200)
    assert est["a"][0] == pytest.approx(4.5) and est["a"][1] <= 4.5 <= est["a"][2]
    assert est["b"] == (0.0, 0.0, 0.0)
    assert probability_of_improvement(scores["a"], scores["b"]) == 1.0
    assert probability_of_improvement(scores["a"], scores["b"], higher_is_better=False) == 0.0


@pytest.mark.parametrize("argv, match", [
    (["--preset", "huge"], "invalid choice: 'huge'"),
    (["--preset", "micro", "--costs", "gp"], "expected comma-separated names from rbf, dtw-rbf"),
    (["--preset", "micro", "--envs", "CartPole-v1"], "expected comma-separated names from TIRL-Place-v0"),
    (["--preset", "micro", "--workers", "0"], "expected a whole number >= 1"),
])
def test_bad_bench_arguments(argv, match, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        cli_main(["bench", *argv, "--out", str(tmp_path / "r"), "--no-progress"])
    assert e.value.code == 2 and match in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # refused before any work


def test_bad_preset_fields_are_refused_by_the_library_too():
    with pytest.raises(ValueError, match="unknown cost 'gp'"):
        presets.override(MICRO, costs=("gp",))
    with pytest.raises(ValueError, match="duration"):
        presets.override(MICRO, durations=(0.0,))
    with pytest.raises(ValueError, match=r"goal bins must be in \(0, 8\] cm"):
        presets.override(MICRO, bins_cm=(50.0,))
    with pytest.raises(ValueError, match="workers must be >= 1"):
        bench.run(MICRO, "unused", workers=0)


def test_incompatible_results_directory_is_refused(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "tirl-bench", "format_version": 0,
                                                        "tirl_version": "0.0.1"}))
    with pytest.raises(ValueError, match="incompatible version"):
        bench.run(MICRO, tmp_path, progress=False)


def test_damaged_demo_cache_and_cell_files_are_rebuilt(micro_run, tmp_path):
    import shutil
    full_dir, _ = micro_run
    work = tmp_path / "r"
    shutil.copytree(full_dir, work)
    cache = next((work / "demos").glob("*.npz"))
    with np.load(cache) as z:
        arrays = dict(z.items())
    header = json.loads(arrays["__meta__"].tobytes().decode())
    header["demos"][0]["extra"] = 1  # a malformed cache
    arrays["__meta__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(cache, **arrays)
    cell = next(p for p in (work / "cells").glob("*gn-tuned.json"))
    cell.write_text("[]")  # parses, but is not a cell record
    bench.run(MICRO, work, workers=1, progress=False)
    assert (work / "episodes.jsonl").read_text() == (full_dir / "episodes.jsonl").read_text()


def test_perf_train_runs_and_prints_both_rules(capsys):
    from benchmarks import perf_train
    perf_train.main(["--repeats", "1"])
    out = capsys.readouterr().out
    assert "1 threads" in out
    for rule in ("gn", "paper"):
        assert f"| {rule:>5} |" in out and f"plan ({rule})" in out


def _cell_records(directory):
    """Cell files without their wall times (the only field that depends on the machine's load)."""
    out = {}
    for p in sorted((directory / "cells").glob("*.json")):
        rec = json.loads(p.read_text())
        rec.pop("wall_time_s")
        out[p.name] = rec
    return out


def test_ray_executor_matches_the_process_pool_and_resumes(micro_run, tmp_path):
    pytest.importorskip("ray")
    full_dir, _ = micro_run
    out = tmp_path / "ray"
    bench.run(MICRO, out, workers=2, progress=False, executor="ray")  # a local Ray instance, shut down after
    assert (out / "episodes.jsonl").read_bytes() == (full_dir / "episodes.jsonl").read_bytes()
    assert _cell_records(out) == _cell_records(full_dir)
    # a killed run (here: one cell file removed) resumes: only that cell is recomputed
    files = sorted((out / "cells").glob("*.json"))
    victim, others = files[0], {p.name: p.read_bytes() for p in files[1:]}
    victim.unlink()
    bench.run(MICRO, out, workers=2, progress=False, executor="ray")
    assert victim.exists() and {p.name: p.read_bytes() for p in files[1:]} == others
    assert (out / "episodes.jsonl").read_bytes() == (full_dir / "episodes.jsonl").read_bytes()


def test_executor_arguments_are_checked(tmp_path):
    with pytest.raises(ValueError, match="unknown executor 'dask'"):
        bench.run(MICRO, tmp_path, executor="dask")
    with pytest.raises(ValueError, match="needs executor='ray'"):
        bench.run(MICRO, tmp_path, address="auto")


def test_concurrent_cells_collect_each_demo_set_once(tmp_path, monkeypatch):
    """Two workers missing the demo cache at once: one collects, the other waits and loads its file."""
    import threading
    import time
    from tirl_envs import demos as demos_mod
    calls = []
    real = demos_mod.collect

    def slow_collect(*args, **kwargs):
        calls.append(args)
        time.sleep(0.5)  # long enough for the other worker to arrive while this one collects
        return real(*args, **kwargs)

    monkeypatch.setattr(demos_mod, "collect", slow_collect)
    got = []
    workers = [threading.Thread(target=lambda: got.append(bench.training_demos(tmp_path, "TIRL-Place-v0", "b", 0)))
               for _ in range(2)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(calls) == 1 and len(got) == 2
    np.testing.assert_array_equal(got[0][0].keypoints, got[1][0].keypoints)


def test_a_changed_scene_invalidates_cached_cells_and_demos(micro_run, monkeypatch):
    from tirl_envs import tasks
    out, records = micro_run
    place = next(c for c in bench.cells_of(MICRO) if c.env == "TIRL-Place-v0" and not (c.naive or c.baseline))
    assert bench.load_finished(out, place, MICRO) is not None
    before = tasks.scene_fingerprint("TIRL-Place-v0")
    assert before != tasks.scene_fingerprint("TIRL-PegHole-v0")
    assert list((out / "demos").glob(f"TIRL-Place-v0__*__{before}.npz"))
    monkeypatch.setattr(tasks, "_BIN_WALL_TOP", 0.18)  # another Place geometry
    assert tasks.scene_fingerprint("TIRL-Place-v0") != before
    assert bench.load_finished(out, place, MICRO) is None  # recomputed, never reused


def test_train_curves_choose_and_keep_only_curves_of_the_current_scene(tmp_path):
    from benchmarks import train_curves as tc
    from tirl_envs.tasks import scene_fingerprint

    def curve(env, label, final, wall, scene=None):
        return {"env": env, "cost": "rbf", "rule": "gn", "settings": {"inner_lr": label}, "label": str(label),
                "loss": [10.0] * 2 + [final], "wall_s": wall, "scene": scene or scene_fingerprint(env)}

    place, peg = "TIRL-Place-v0", "TIRL-PegHole-v0"
    curves = [curve(place, 1, 1.0, 10), curve(peg, 1, 2.0, 10), curve(place, 2, 1.1, 4), curve(peg, 2, 2.2, 4)]
    chosen = tc.choose(curves)["rbf|gn"]
    assert chosen["settings"] == {"inner_lr": 2} and chosen["epochs"] == 3  # within 20% and 2x faster
    (tmp_path / "curves.json").write_text(json.dumps({"curves": curves + [curve(peg, 3, 0.1, 1, scene="old")]}))
    kept = tc.kept_curves(tmp_path, {place})
    assert [c["label"] for c in kept] == ["1", "2"] and all(c["env"] == peg for c in kept)


def test_leaderboard_reports_peghole_success_with_the_grasp_held():
    from benchmarks import leaderboard

    def row(seed, success, held, **extra):
        return {"env": "TIRL-PegHole-v0", "cost": "lambda-rbf", "method": "lambda-rbf [gn/tuned]", "variant": "gn/tuned",
                "context": "c", "seed": seed, "split": "test", "duration": 2.0, "bin_cm": 1.0, "final_distance": 0.01,
                "planned_distance": 0.01, "speed_error": 0.0, "success": success, "grasp_intact": held, **extra}

    rows = [row(0, True, True), row(0, True, False), row(1, True, False), row(1, False, True)]
    lb = leaderboard.build(rows, [])
    e = lb["envs"]["TIRL-PegHole-v0"]
    assert e["test"]["lambda-rbf [gn/tuned]"][0] == 75.0
    assert e["test_held_success"]["lambda-rbf [gn/tuned]"][0] == 25.0  # seeds: 50% and 0% held
    assert "| lambda-rbf [gn/tuned] | 75.00 (35.36) | 25.00 (35.36) |" in leaderboard.to_markdown(lb)
    old = [{k: v for k, v in r.items() if k != "grasp_intact"} for r in rows]  # rows from before the field
    assert np.isnan(leaderboard.build(old, [])["envs"]["TIRL-PegHole-v0"]["test_held_success"]["lambda-rbf [gn/tuned]"][0])


def test_augment_variant_is_labelled_and_leaves_other_cells_config_unchanged():
    from benchmarks.presets import Variant
    assert Variant().to_dict() == {"inner": "gn", "settings": "tuned", "compliant": True}  # as before the field
    v = Variant("gn", "tuned", True, augment=True)
    assert v.label == "gn/tuned/rot" and v.to_dict()["augment"] is True
    with pytest.raises(ValueError, match="augment applies to learned costs"):
        Variant("none", "baseline", True, augment=True).validate()
    # augmented MLP cells choose their epoch between the trained angles: their config says so
    preset = presets.override(presets.get("augment"), costs=("lambda-mlp", "lambda-rbf"), seeds=(0,))
    cfg = {c.cost: bench.cell_config(c, preset)["settings"] for c in bench.cells_of(preset)}
    assert cfg["lambda-mlp"]["selection_kind"] == "rotated-between" and "selection_kind" not in cfg["lambda-rbf"]


def test_select_epoch_override_reaches_the_cell_config_and_is_checked():
    preset = presets.override(presets.get("paper"), costs=("lambda-mlp", "lambda-rbf"), contexts=("c",), seeds=(0,))
    cells = {(c.cost, c.variant.label): c for c in bench.cells_of(preset) if not (c.naive or c.baseline)}
    mlp, rbf = cells["lambda-mlp", "gn/tuned"], cells["lambda-rbf", "gn/tuned"]
    assert bench.cell_config(mlp, preset)["settings"]["select_epoch"] == "rotated"  # the settings' default
    assert "select_epoch" not in bench.cell_config(rbf, preset)["settings"]
    last = presets.override(preset, select_epoch="last")
    assert bench.cell_config(mlp, last)["settings"]["select_epoch"] == "last"
    assert bench.config_hash(bench.cell_config(mlp, last)) != bench.config_hash(bench.cell_config(mlp, preset))
    with pytest.raises(ValueError, match="unknown select_epoch 'best'"):
        presets.override(preset, select_epoch="best")


def test_lambda_mlp_inits_writes_one_row_per_run(tmp_path, monkeypatch):
    from benchmarks import lambda_mlp_inits
    real_fit = lambda_mlp_inits.fit
    monkeypatch.setattr(lambda_mlp_inits, "fit", lambda *a, **k: real_fit(*a, epochs=3, **k))
    lambda_mlp_inits.main(["--seeds", "0", "--inits", "2", "--out", str(tmp_path)])
    runs = json.loads((tmp_path / "lambda_mlp_inits.json").read_text())["runs"]
    assert [(r["seed"], r["init"]) for r in runs] == [(0, 0), (0, 1)]
    assert runs[0]["train_loss"] != runs[1]["train_loss"]  # the inits differ
    for r in runs:
        assert np.isfinite([r["train_loss"], r["rotated_loss"], r["planned_cm"]]).all()
        assert set(r["planned_cm_by_bin"]) == {"1", "3", "5"}
    text = (tmp_path / "lambda_mlp_inits.md").read_text()
    assert text.count("\n| 0 | ") == 2 and "Spearman" in text
    with pytest.raises(SystemExit):
        lambda_mlp_inits.main(["--inits", "0", "--out", str(tmp_path)])


def test_lambda_mlp_epochs_tracks_a_validation_loss_on_rotated_copies(tmp_path):
    import json
    from benchmarks.lambda_mlp_epochs import main
    assert main(["--seeds", "0", "--epochs", "12", "--workers", "1", "--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "lambda_mlp_epochs.json").read_text())["runs"][0]
    assert run["rotated_epochs"] == [0, 10, 11] and len(run["train_loss"]) == 12
    assert len(run["angles_rad"]) == 4 and 0.0 not in run["angles_rad"]  # the copies only, never the demos
    assert all(v > 0 for v in run["rotated_loss"])
    assert "| TIRL-Place-v0 | 0 |" in (tmp_path / "lambda_mlp_epochs.md").read_text()


def test_augment_choice_scores_angles_neither_run_saw_and_reads_seed_0(tmp_path, monkeypatch):
    import torch
    from benchmarks import augment_choice
    from tirl_envs.envs.base import MAX_GOAL_OFFSET
    from tirl_irl import save_cost
    from tirl_irl.augment import between_angles, rotation_angles
    from tirl_irl.fit import fit
    from tests.test_irl import kinematic_batch
    batch = kinematic_batch(dtype=torch.float32)
    angles = augment_choice.choice_angles(batch)
    seen = rotation_angles(batch, MAX_GOAL_OFFSET) + between_angles(rotation_angles(batch, MAX_GOAL_OFFSET))
    assert len(angles) == 8 and angles == sorted(angles) and angles[0] == pytest.approx(-angles[-1])
    assert min(abs(a - s) for a in angles for s in seen) > 1e-3
    # two fake results directories, one cell each, scored on the same copies
    monkeypatch.setattr(bench, "training_demos", lambda *a, **k: batch)
    monkeypatch.setattr(augment_choice, "from_demos", lambda b: b)
    rows = []
    for name, aug in (("plain", False), ("aug", True)):
        cost, _ = fit("lambda-rbf", batch, epochs=3, augment=aug)
        cell = {"key": "k", "env": batch.env_id, "cost": "lambda-rbf", "context": "c", "seed": 0,
                "test": {"final_distance_cm_mean": 1.0, "success_rate": 1.0}}
        save_cost(cost, tmp_path / name / "cells" / "k" / "cost")
        rows.append(augment_choice.score_cell(tmp_path / name, cell))
    assert [r["augmented"] for r in rows] == [False, True] and rows[0]["choice_loss"] != rows[1]["choice_loss"]
    assert all(r["choice_loss"] > 0 and r["angles_rad"] == pytest.approx(angles) for r in rows)
    fake = [{**r, "env": env, "choice_loss": loss, "seed": seed} for r, env, loss, seed in
            ((rows[0], "A", 2.0, 0), (rows[1], "A", 1.0, 0), (rows[0], "B", 1.0, 0), (rows[1], "B", 3.0, 0),
             (rows[1], "B", 0.1, 1))]  # seed 1 is shown, never read
    choice = augment_choice.choose(fake)["lambda-rbf"]
    assert choice["ratios"] == {"A": 0.5, "B": 3.0} and choice["geometric_mean"] == pytest.approx(1.5 ** 0.5)
    assert choice["augment"] is False
    assert "| lambda-rbf | A: 0.50, B: 3.00 | 1.22 | no |" in augment_choice.report(fake, {"lambda-rbf": choice}, "cmd")


def test_plan_reach_tables_every_direction_and_step_count(tmp_path, capsys):
    import torch
    from benchmarks import plan_reach
    from tirl_irl import save_cost
    from tirl_irl.fit import fit
    from tests.test_irl import kinematic_batch
    cost, _ = fit("lambda-rbf", kinematic_batch(dtype=torch.float32), epochs=2)
    save_cost(cost, tmp_path / "cost")
    plan_reach.main([str(tmp_path / "cost"), "--steps", "1,2", "--out", str(tmp_path / "reach.md")])
    text = (tmp_path / "reach.md").read_text()
    assert "| goal | 1 steps (trained) | 2 steps |" in text and text.count("\n| forward ") == 3
    table = plan_reach.reach_table(cost, [1, 2])
    assert len(table) == 12 and all(v > 0 and np.isfinite(v) for row in table.values() for v in row.values())
    assert table["forward", 5.0][1] != table["forward", 5.0][2]  # the cut-off matters
    with pytest.raises(SystemExit, match="--steps"):
        plan_reach.main([str(tmp_path / "cost"), "--steps", "0"])


def test_step_doublings_reach_only_the_cells_with_a_line_search():
    preset = presets.override(presets.get("paper"), costs=("lambda-mlp", "lambda-rbf"), contexts=("c",), seeds=(0,),
                              step_doublings=3)
    cells = {(c.cost, c.variant.label): c for c in bench.cells_of(preset) if not (c.naive or c.baseline)}
    assert bench.cell_config(cells["lambda-mlp", "gn/tuned"], preset)["settings"]["step_doublings"] == 3
    for key in (("lambda-rbf", "gn/tuned"), ("lambda-mlp", "paper/paper")):
        assert bench.doublings_for(cells[key], preset) is None
        assert "step_doublings" not in bench.cell_config(cells[key], preset)["settings"]
    plain = presets.override(presets.get("paper"), costs=("lambda-mlp",), contexts=("c",), seeds=(0,))
    assert "step_doublings" not in bench.cell_config(cells["lambda-mlp", "gn/tuned"], plain)["settings"]
    with pytest.raises(ValueError, match="step_doublings"):
        presets.override(preset, step_doublings=-1)


def test_mlp_init_override_reaches_only_the_mlp_cells():
    preset = presets.override(presets.get("paper"), costs=("lambda-mlp", "lambda-rbf"), contexts=("c",), seeds=(0,))
    cells = {(c.cost, c.variant.label): c for c in bench.cells_of(preset) if not (c.naive or c.baseline)}
    mlp, rbf = cells["lambda-mlp", "gn/tuned"], cells["lambda-rbf", "gn/tuned"]
    torch_init = presets.override(preset, mlp_init="torch")
    assert bench.cell_config(mlp, torch_init)["settings"]["mlp_init"] == "torch"
    assert bench.cell_config(rbf, torch_init) == bench.cell_config(rbf, preset)  # a structured cell keeps its hash
    assert bench.mlp_overrides(rbf, torch_init) == {} and bench.mlp_overrides(mlp, preset) == {}
    with pytest.raises(ValueError, match="unknown mlp_init 'zeros'; known: torch, attractor"):
        presets.override(preset, mlp_init="zeros")


def test_mlp_feature_scale_override_reaches_only_the_mlp_cells_and_changes_their_hash():
    preset = presets.override(presets.get("paper"), costs=("lambda-mlp", "lambda-rbf"), contexts=("c",), seeds=(0,))
    cells = {(c.cost, c.variant.label): c for c in bench.cells_of(preset) if not (c.naive or c.baseline)}
    mlp, rbf = cells["lambda-mlp", "gn/tuned"], cells["lambda-rbf", "gn/tuned"]
    assert bench.cell_config(mlp, preset)["settings"]["feature_scale"] == 3e-4  # the tuned profile's
    old = presets.override(preset, mlp_feature_scale=1e-3)
    assert bench.cell_config(mlp, old)["settings"]["feature_scale"] == 1e-3
    assert bench.config_hash(bench.cell_config(mlp, old)) != bench.config_hash(bench.cell_config(mlp, preset))
    assert bench.cell_config(rbf, old) == bench.cell_config(rbf, preset)
    assert bench.mlp_overrides(mlp, old) == {"feature_scale": 1e-3}
    for bad in (0.0, -1e-3, float("nan"), True):
        with pytest.raises(ValueError, match="feature_scale must be a positive finite number"):
            presets.override(preset, mlp_feature_scale=bad)


def test_mean_cost_is_the_members_mean_and_its_gradient_is_autograds():
    import torch
    from benchmarks.lambda_mlp_ensemble import MeanCost
    from tirl_irl.costs import make
    torch.manual_seed(0)
    members = [make("lambda-mlp", keypoint_dim=6, base_horizon=20.0).double() for _ in range(3)]
    for m in members:
        m.training_info = {"inner_rule": "gn", "inner_lr": 1.0}
    mean = MeanCost(members)
    B, T = 2, 5
    phase, goal = torch.rand(B, T, dtype=torch.float64) * 20, torch.randn(B, 6, dtype=torch.float64)
    z, mask = torch.randn(B, T, 6, dtype=torch.float64), torch.ones(B, T, dtype=torch.float64)
    want = sum(m.total(phase, z, goal, mask) for m in members) / 3
    torch.testing.assert_close(mean.total(phase, z, goal, mask), want)
    zg = z.clone().requires_grad_(True)
    (auto,) = torch.autograd.grad(mean.total(phase, zg, goal, mask).sum(), zg)
    torch.testing.assert_close(mean.total_grad(phase, z, goal, mask), auto)
    assert mean.training_info == members[0].training_info and len(list(mean.parameters())) > 0
    with pytest.raises(ValueError, match="one kind"):
        MeanCost([members[0], make("lambda-rbf", keypoint_dim=6, base_horizon=20.0).double()])


def test_lambda_mlp_ensemble_scores_members_and_their_mean(tmp_path, monkeypatch):
    from benchmarks import lambda_mlp_ensemble as ens
    real_fit, real_tasks = ens.fit, ens.test_tasks
    monkeypatch.setattr(ens, "fit", lambda *a, **k: real_fit(*a, epochs=3, **k))
    monkeypatch.setattr(ens, "test_tasks", lambda env, seed: real_tasks(env, seed)[::50])  # 3 tasks
    args = ["--envs", "TIRL-Place-v0", "--seeds", "0", "--members", "2", "--workers", "1",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path)]
    assert ens.main(args) == 0
    rows = json.loads((tmp_path / "lambda_mlp_ensemble.json").read_text())["rows"]
    assert [r["which"] for r in rows] == [0, 1, "mean"]
    assert rows[0]["train_loss"] != rows[1]["train_loss"]  # the members' inits differ
    for r in rows:
        assert np.isfinite([r["train_loss"], r["rotated_loss"], r["final_cm"], r["planned_cm"]]).all()
    assert (tmp_path / "lambda_mlp_ensemble.md").read_text().count("**mean**") == 2
    with pytest.raises(SystemExit):
        ens.main(["--members", "1", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        ens.main(["--envs", "TIRL-Nope-v0", "--out", str(tmp_path)])


def _scale_run(env, scale, train, rotated):
    return {"env": env, "feature_scale": scale, "train_loss": train, "rotated_loss": rotated}


def test_feature_scale_rule_needs_a_lower_rotated_loss_on_both_envs_and_a_bounded_training_loss():
    from benchmarks.feature_scale import rule_outcome
    place, peg = "TIRL-Place-v0", "TIRL-PegHole-v0"
    runs = [_scale_run(place, 1e-3, 0.3, 0.6), _scale_run(peg, 1e-3, 0.4, 3.0),
            _scale_run(place, 3e-4, 0.35, 0.4), _scale_run(peg, 3e-4, 0.5, 1.5),   # passes: ratios 2/3 and 1/2
            _scale_run(place, 1e-4, 0.35, 0.3), _scale_run(peg, 1e-4, 0.9, 1.0),   # rotated lower, training > 2x
            _scale_run(place, 5e-4, 0.3, 0.7), _scale_run(peg, 5e-4, 0.4, 1.0)]    # Place's rotated higher
    out = rule_outcome(runs, 1e-3, (3e-4, 1e-4, 5e-4))
    assert out["chosen"] == 3e-4 and list(out["passed"]) == ["0.0003"]
    assert out["passed"]["0.0003"] == pytest.approx((2 / 3 * 1 / 2) ** 0.5)
    assert rule_outcome(runs, 1e-3, (5e-4,))["chosen"] == 1e-3  # nothing passes: the control stays
    with pytest.raises(ValueError, match="no runs at TIRL-Place-v0 / feature scale 2e-05"):
        rule_outcome(runs, 1e-3, (2e-5,))


def test_feature_scale_script_trains_each_scale_and_writes_its_table(tmp_path, monkeypatch):
    from benchmarks import feature_scale, lambda_mlp_inits
    real_fit = lambda_mlp_inits.fit
    monkeypatch.setattr(lambda_mlp_inits, "fit", lambda *a, **k: real_fit(*a, epochs=3, **k))
    feature_scale.main(["--envs", "TIRL-Place-v0", "--seeds", "0", "--scales", "1e-3,3e-4", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "feature_scale.json").read_text())
    assert [r["feature_scale"] for r in record["runs"]] == [1e-3, 3e-4]
    assert record["runs"][0]["train_loss"] != record["runs"][1]["train_loss"]  # the scale reached the cost
    assert record["outcome"]["chosen"] in (1e-3, 3e-4)
    assert "Chosen:" in (tmp_path / "feature_scale.md").read_text()
    for bad in ("1e-3", "1e-3,1e-3", "1e-3,-1"):
        with pytest.raises(SystemExit):
            feature_scale.main(["--scales", bad, "--out", str(tmp_path)])
