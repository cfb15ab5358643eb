"""The benchmark pipeline on the micro preset, resume, statistics and argument checks."""

import json

import numpy as np
import pytest

from tirl_bench import grid as bench
from tirl_bench import presets
from tirl_bench.cli import main as cli_main
from tirl_bench.stats import iqm, iqm_with_ci, mean_std, probability_of_improvement

# the module's tests share one micro grid (``micro_run``): `make test` keeps them on one test worker
pytestmark = pytest.mark.xdist_group("micro-grid")

MICRO = presets.get("micro")
OUTPUTS = [
    "manifest.json",
    "episodes.jsonl",
    "cells.json",
    "leaderboard.md",
    "leaderboard.json",
    "by_bin.png",
    "speed_by_duration.png",
    "training_loss.png",
    "lambda_rbf_weights_place.png",
    "planned_trajectories_place.png",
]


@pytest.fixture(scope="module")
def micro_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("micro")
    records = bench.run(MICRO, out, workers=1, progress=False)
    return out, records


def test_goal_exact_cells_reuse_their_plain_twins_training_and_land_on_the_goal(micro_run):
    out, records = micro_run
    by = {r["key"]: r for r in records}
    for cost in ("rbf", "lambda-rbf"):
        plain, exact = (
            by[f"TIRL-Place-v0__{cost}__b__s0__gn-tuned"],
            by[f"TIRL-Place-v0__{cost}__b__s0__gn-tuned-goal-exact"],
        )
        assert exact["train_loss"] == plain["train_loss"]  # the same training, kept once in trained/
        assert exact["config_hash"] != plain["config_hash"]
        planned = [r["planned_distance"] for r in exact["rows"] if r["split"] == "test"]
        assert max(planned) < 1e-6
    assert len(list((out / "trained").iterdir())) == 2 * 2  # rbf and lambda-rbf under gn/tuned and paper/paper


def test_the_primitive_cell_records_its_chosen_settings(micro_run):
    _, records = micro_run
    rec = next(r for r in records if r["cost"] == "dmp")
    t = rec["training"]
    assert t["settings"]["n_weights"] in (10, 20, 30) and len(t["selection"]) == 6
    best = min(t["selection"], key=lambda r: r["loo_error"])
    assert (t["settings"]["n_weights"], t["settings"]["sample_hz"]) == (best["n_weights"], best["sample_hz"])
    assert rec["config"]["method"]["rule"] == "leave-one-demo-out"
    assert rec["test"]["final_distance_cm_mean"] < 0.1


def test_micro_pipeline_writes_every_file(micro_run):
    out, records = micro_run
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0, name
    # 2 costs x 3 variants (gn/tuned, paper/paper, gn/tuned/goal-exact), bc, the dmp, and the 2 naive movers
    assert len(records) == 10
    rows = [json.loads(l_) for l_ in (out / "episodes.jsonl").read_text().splitlines()]
    n_test = len(MICRO.durations) * len(MICRO.bins_cm) * MICRO.goals_per_bin
    assert sum(r["split"] == "test" for r in rows) == 10 * n_test
    assert {
        "env",
        "cost",
        "method",
        "variant",
        "context",
        "seed",
        "duration",
        "bin_cm",
        "goal_offset",
        "final_distance",
        "planned_distance",
        "success",
        "speed_error",
        "grasp_intact",
    } <= set(rows[0])
    lb = json.loads((out / "leaderboard.json").read_text())
    place = lb["envs"]["TIRL-Place-v0"]
    assert lb["methods"] == [
        "rbf [gn/tuned]",
        "lambda-rbf [gn/tuned]",
        "rbf [paper/paper]",
        "lambda-rbf [paper/paper]",
        "rbf [gn/tuned/goal-exact]",
        "lambda-rbf [gn/tuned/goal-exact]",
        "bc [baseline]",
        "dmp [primitive]",
        "cartesian-line [naive]",
        "joint-line [naive]",
    ]
    # the leaderboard's numbers are the means of the episodes they summarise
    for method in lb["methods"]:
        mine = [r for r in rows if r["method"] == method and r["split"] == "test"]
        assert place["test"][method][0] == pytest.approx(100 * np.mean([r["final_distance"] for r in mine]))
        assert place["test_planned_cm"][method][0] == pytest.approx(
            100 * np.mean([r["planned_distance"] for r in mine]), nan_ok=True
        )
    # the naive movers reach the goal in the model and miss it in physics (by more than Place's 2 cm radius)
    for mover in ("cartesian-line [naive]", "joint-line [naive]"):
        assert place["test_planned_cm"][mover][0] < 0.5 and place["test"][mover][0] > 2.0
    # bc is trained on the cell's demos with the preset's epochs and run closed loop (no plan)
    bc = next(r for r in records if r["cost"] == "bc")
    assert bc["training"]["settings"]["epochs"] == MICRO.bc_epochs == len(bc["training"]["train_loss"])
    assert bc["training"]["train_loss"][-1] < bc["training"]["train_loss"][0]
    assert all(np.isnan(r["planned_distance"]) for r in bc["rows"]) and "bc [baseline]" in place["by_duration"]
    # the cost cells record the rule they were trained with
    assert {r["training"]["inner_rule"] for r in records if r["training"] and "inner_rule" in r["training"]} == {
        "gn",
        "paper",
    }
    assert "lambda-rbf [gn/tuned] > rbf [gn/tuned]" in place["probability_of_improvement"]
    md = (out / "leaderboard.md").read_text()
    assert "Table I" in md and "paper" in md and "joint-line [naive]" in md


def test_resume_skips_finished_cells_and_equals_uninterrupted_run(micro_run, tmp_path, monkeypatch):
    full_dir, _ = micro_run
    part = tmp_path / "part"
    bench.run(MICRO, part, workers=1, progress=False, plots=False, max_cells=1)  # "killed" after the first cell
    first = sorted((part / "cells").glob("*.json"))
    assert len(first) == 1
    before = first[0].read_bytes()
    computed = []
    real = bench.run_cell
    monkeypatch.setattr(bench, "run_cell", lambda cell, *a, **k: computed.append(cell.key) or real(cell, *a, **k))
    bench.run(MICRO, part, workers=1, progress=False, plots=False)
    assert len(computed) == 9 and all(c not in first[0].name for c in computed)
    assert first[0].read_bytes() == before
    assert (part / "episodes.jsonl").read_text() == (full_dir / "episodes.jsonl").read_text()


def test_results_do_not_depend_on_worker_count(micro_run, tmp_path):
    full_dir, _ = micro_run
    # 6 of the micro cells (lambda-rbf under its 3 variants, the dmp, the naive movers) in 2 processes, from the CLI
    argv = ["bench", "--preset", "micro", "--costs", "lambda-rbf", "--baselines", "none", "--workers", "2"]
    assert cli_main([*argv, "--out", str(tmp_path), "--no-progress", "--no-plots"]) == 0
    mine = (tmp_path / "episodes.jsonl").read_text().splitlines()
    methods = {json.loads(line)["method"] for line in mine}
    full = [
        line for line in (full_dir / "episodes.jsonl").read_text().splitlines() if json.loads(line)["method"] in methods
    ]
    assert len(methods) == 6 and mine == full
    assert (tmp_path / "leaderboard.md").exists() and not list(tmp_path.glob("*.png"))  # --no-plots: tables only


def test_statistics_on_hand_made_numbers():
    m, s = mean_std([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and s == pytest.approx(np.sqrt(5 / 3))
    assert mean_std([7.0])[0] == 7.0 and np.isnan(mean_std([7.0])[1])  # one value has no std
    assert iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx((3 + 4 + 5 + 6) / 4)
    scores = {"a": np.array([[1.0, 2, 3, 4], [5, 6, 7, 8]]), "b": np.zeros((2, 4))}
    est = iqm_with_ci(scores, reps=200)
    assert est["a"][0] == pytest.approx(4.5) and est["a"][1] <= 4.5 <= est["a"][2]
    assert est["b"] == (0.0, 0.0, 0.0)
    assert probability_of_improvement(scores["a"], scores["b"]) == 1.0
    assert probability_of_improvement(scores["a"], scores["b"], higher_is_better=False) == 0.0


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--preset", "huge"], "invalid choice: 'huge'"),
        (["--preset", "micro", "--costs", "gp"], "expected comma-separated names from rbf, dtw-rbf"),
        (["--preset", "micro", "--envs", "CartPole-v1"], "expected comma-separated names from TIRL-Place-v0"),
        (["--preset", "micro", "--workers", "0"], "expected a whole number >= 1"),
    ],
)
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
    (tmp_path / "manifest.json").write_text(
        json.dumps({"format": "tirl-bench", "format_version": 0, "tirl_version": "0.0.1"})
    )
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
    bench.run(MICRO, work, workers=1, progress=False, plots=False)
    assert (work / "episodes.jsonl").read_text() == (full_dir / "episodes.jsonl").read_text()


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
    two = presets.override(MICRO, costs=("lambda-rbf",), baselines=(), primitives=(), naive=False)  # 3 micro cells
    bench.run(two, out, workers=2, progress=False, plots=False, executor="ray")  # a local Ray instance, shut down after
    mine, full = _cell_records(out), _cell_records(full_dir)
    assert len(mine) == 3 and all(mine[name] == full[name] for name in mine)
    # a killed run (here: one cell file removed) resumes: only that cell is recomputed
    files = sorted((out / "cells").glob("*.json"))
    victim, other = files[0], files[1].read_bytes()
    victim.unlink()
    bench.run(two, out, workers=2, progress=False, plots=False, executor="ray")
    assert victim.exists() and files[1].read_bytes() == other and _cell_records(out) == mine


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
    workers = [
        threading.Thread(target=lambda: got.append(bench.training_demos(tmp_path, "TIRL-Place-v0", "b", 0)))
        for _ in range(2)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(calls) == 1 and len(got) == 2
    np.testing.assert_array_equal(got[0][0].keypoints, got[1][0].keypoints)


def test_a_changed_scene_invalidates_cached_cells_and_demos(micro_run, monkeypatch):
    from tirl_envs import tasks

    out, records = micro_run
    place = next(c for c in bench.cells_of(MICRO) if c.env == "TIRL-Place-v0" and c.cost in ("rbf", "lambda-rbf"))
    assert bench.load_finished(out, place, bench.cell_config(place, MICRO)) is not None
    before = tasks.scene_fingerprint("TIRL-Place-v0")
    assert before != tasks.scene_fingerprint("TIRL-PegHole-v1")
    assert list((out / "demos").glob(f"TIRL-Place-v0__*__{before}.npz"))
    monkeypatch.setattr(tasks, "_BIN_WALL_TOP", 0.18)  # another Place geometry
    assert tasks.scene_fingerprint("TIRL-Place-v0") != before
    assert bench.load_finished(out, place, bench.cell_config(place, MICRO)) is None  # recomputed, never reused


def test_leaderboard_reports_peghole_v0_success_with_the_grasp_held():
    from tirl_bench import leaderboard

    def row(seed, success, held, env="TIRL-PegHole-v0", **extra):
        return {
            "env": env,
            "cost": "lambda-rbf",
            "method": "lambda-rbf [gn/tuned]",
            "variant": "gn/tuned",
            "context": "c",
            "seed": seed,
            "split": "test",
            "duration": 2.0,
            "bin_cm": 1.0,
            "final_distance": 0.01,
            "planned_distance": 0.01,
            "speed_error": 0.0,
            "success": success,
            "grasp_intact": held,
            **extra,
        }

    rows = [row(0, True, True), row(0, True, False), row(1, True, False), row(1, False, True)]
    lb = leaderboard.build(rows, [])
    e = lb["envs"]["TIRL-PegHole-v0"]
    assert e["test"]["lambda-rbf [gn/tuned]"][0] == 75.0
    assert e["test_held_success"]["lambda-rbf [gn/tuned]"][0] == 25.0  # seeds: 50% and 0% held
    assert "| lambda-rbf [gn/tuned] | 75.00 (35.36) | 25.00 (35.36) |" in leaderboard.to_markdown(lb)
    # v1's success needs the grasp: no separate held table (its success is the held number)
    v1 = leaderboard.build([row(0, True, True, env="TIRL-PegHole-v1")], [])
    assert "still held" not in leaderboard.to_markdown(v1)
    old = [{k: v for k, v in r.items() if k != "grasp_intact"} for r in rows]  # 0.x rows lacked the field
    with pytest.raises(KeyError, match="grasp_intact"):
        leaderboard.build(old, [])


def _cost_cells(preset):
    return {(c.cost, c.variant.label): c for c in bench.cells_of(preset) if c.cost in ("lambda-mlp", "lambda-rbf")}


def test_train_changes_reach_only_the_costs_they_concern_and_change_their_hash():
    preset = presets.override(presets.get("paper"), costs=("lambda-mlp", "lambda-rbf"), contexts=("c",), seeds=(0,))
    cells = _cost_cells(preset)
    mlp, rbf = cells["lambda-mlp", "gn/tuned"], cells["lambda-rbf", "gn/tuned"]
    settings = lambda cell, p: bench.cell_config(cell, p)["method"]["settings"]
    assert settings(mlp, preset)["select_epoch"] == "rotated" and settings(rbf, preset)["select_epoch"] == "last"
    assert settings(mlp, preset)["feature_scale"] == 3e-4 and "feature_scale" not in settings(rbf, preset)
    old = presets.override(preset, train_changes=(("feature_scale", 1e-3), ("select_epoch", "last")))
    assert settings(mlp, old)["feature_scale"] == 1e-3 and settings(mlp, old)["select_epoch"] == "last"
    assert bench.config_hash(bench.cell_config(mlp, old)) != bench.config_hash(bench.cell_config(mlp, preset))
    assert bench.cell_config(rbf, old) == bench.cell_config(rbf, preset)  # select_epoch was "last" already
    for bad in (0.0, -1e-3, float("nan"), True):
        with pytest.raises(ValueError, match="feature_scale must be a positive finite number"):
            presets.override(preset, train_changes=(("feature_scale", bad),))
    with pytest.raises(ValueError, match="unknown select_epoch 'best'"):
        presets.override(preset, train_changes=(("select_epoch", "best"),))
    with pytest.raises(ValueError, match="unknown training setting 'step_doublings'"):
        presets.override(preset, train_changes=(("step_doublings", 1),))


def test_a_results_version_bump_recomputes_every_cell(micro_run, tmp_path, monkeypatch):
    import shutil

    full_dir, _ = micro_run
    work = tmp_path / "r"
    shutil.copytree(full_dir, work)
    computed = []
    real = bench.run_cell
    monkeypatch.setattr(bench, "run_cell", lambda cell, *a, **k: computed.append(cell.key) or real(cell, *a, **k))
    bench.run(MICRO, work, workers=1, progress=False, plots=False)
    assert computed == []  # same code, same config: every cell reused
    monkeypatch.setattr(bench, "RESULTS_VERSION", bench.RESULTS_VERSION + 1)
    bench.run(MICRO, work, workers=1, progress=False, plots=False)
    assert len(computed) == 10
    rec = json.loads(next((work / "cells").glob("*.json")).read_text())
    assert rec["config"]["results_version"] == bench.RESULTS_VERSION


def test_cells_checkpoints_and_manifest_record_their_provenance(micro_run):
    from tirl_envs.version import RESULTS_VERSION, __version__, git_commit

    out, records = micro_run
    manifest = json.loads((out / "manifest.json").read_text())
    cost_meta = json.loads(next((out / "cells").glob("*/cost/cost.json")).read_text())
    lb = json.loads((out / "leaderboard.json").read_text())
    for what in (manifest, records[0], cost_meta, lb):
        assert what["tirl_version"] == __version__ and what["results_version"] == RESULTS_VERSION
        assert what["git_commit"] == git_commit()
    assert git_commit() is None or len(git_commit().removesuffix("+dirty")) == 40


def test_single_seed_leaderboards_show_no_std_or_interval(micro_run):
    out, _ = micro_run
    md = (out / "leaderboard.md").read_text()
    assert "(0.00)" not in md and "Robust statistics" not in md and "cell-minutes" in md
    assert "CPU-minutes" not in md


def test_an_unreachable_ray_address_is_refused_at_once_in_one_line(tmp_path, capsys):
    import socket
    import time

    with socket.socket() as s:  # a loopback port with nothing listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    argv = ["bench", "--preset", "micro", "--executor", "ray", "--address", f"127.0.0.1:{port}", "--out", str(tmp_path)]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert time.perf_counter() - t0 < 10 and len(err.splitlines()) == 1 and "cannot reach the Ray cluster" in err
    assert not (tmp_path / "cells").exists()  # refused before any cell
    with pytest.raises(ValueError, match="is not host:port"):
        bench.check_ray_address("nowhere")


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_an_open_port_where_no_ray_head_answers_is_refused(scheme):
    """Proxies accept any TCP connection (and some speak HTTP/2): a gRPC server that knows no Ray service
    stands in for one."""
    from concurrent.futures import ThreadPoolExecutor

    import grpc

    server = grpc.server(ThreadPoolExecutor(max_workers=1))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        with pytest.raises(ValueError, match="no Ray head answers .* got UNIMPLEMENTED"):
            bench.check_ray_address(f"{scheme}127.0.0.1:{port}", timeout_s=5)
    finally:
        server.stop(0)


def test_learned_cost_cells_split_their_evaluation_into_planning_and_physics(micro_run):
    out, _ = micro_run
    for p in (out / "cells").glob("*lambda-rbf*.json"):
        t = json.loads(p.read_text())["wall_time_s"]
        assert 0 < t["plan"] and 0 < t["physics"] and t["plan"] + t["physics"] <= t["eval"]


def test_a_robust_grid_runs_each_controller_under_each_perturbation_and_writes_its_table(tmp_path):
    robust = presets.override(
        MICRO,
        costs=("lambda-rbf",),
        variants=(presets.Variant("gn", "tuned", True),),
        baselines=(),
        naive=False,
        durations=(2.0,),
        perturbations=("speed-change",),
        controllers=("open-loop", "replan", "online"),
        expert=True,
    )
    records = bench.run(robust, tmp_path, workers=1, progress=False, plots=False)
    assert sorted(r["cost"] for r in records) == ["dmp", "expert", "lambda-rbf"]
    rows = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    runs = {(r["method"], r.get("controller"), r.get("perturbation")) for r in rows if r["split"] == "perturbed"}
    assert runs == {
        ("lambda-rbf [gn/tuned]", "open-loop", "speed-change"),
        ("lambda-rbf [gn/tuned]", "replan", "speed-change"),
        ("lambda-rbf [gn/tuned]", "replan", "none"),
        ("expert [scripted]", "open-loop", "speed-change"),
        ("dmp [primitive]", "open-loop", "speed-change"),
        ("dmp [primitive]", "online", "speed-change"),
        ("dmp [primitive]", "online", "none"),
    }
    md = (tmp_path / "robust.md").read_text()
    assert "| lambda-rbf [gn/tuned] | replan |" in md and "| expert [scripted] | open-loop |" in md
    assert "### speed change" in md
    with pytest.raises(ValueError, match="unknown perturbations \\['wind'\\]"):
        presets.override(MICRO, perturbations=("wind",))


def test_the_best_table_names_the_better_of_each_group_under_its_best_controller():
    from tirl_bench.robust import best_table

    def row(cost, variant, controller, p, success, seed=0):
        return {
            "env": "TIRL-PegHole-v1",
            "cost": cost,
            "method": f"{cost} [{variant}]",
            "variant": variant,
            "split": "perturbed",
            "controller": controller,
            "perturbation": p,
            "success": success,
            "final_distance": 0.0,
            "seed": seed,
        }

    rows = [
        row("lambda-rbf", "gn/tuned", "open-loop", "push", False),
        row("lambda-rbf", "gn/tuned", "replan", "push", True),
        row("lambda-mlp", "gn/tuned", "replan", "push", False),
        row("dmp", "primitive", "open-loop", "push", False),
        row("dmp", "primitive", "online", "push", False),
        row("promp", "primitive", "online", "push", False),
        row("bc", "baseline", "policy", "push", True),  # neither group
    ]
    lines = best_table(rows)
    push = next(line for line in lines if "| push |" in line)
    assert "lambda-rbf [gn/tuned] | replan | 100.0" in push and push.endswith("| λ cost |")


def test_a_preset_with_splits_runs_each_method_on_each_split_and_writes_hard_md(tmp_path):
    import dataclasses

    from tirl_bench import presets

    p = dataclasses.replace(
        presets.get("micro"),
        name="micro-hard",
        costs=("lambda-rbf",),
        baselines=(),
        durations=(2.0,),
        bins_cm=(1.0,),
        splits=("extreme-durations",),
        controllers=("open-loop", "replan", "online"),
        expert=True,
    )
    records = bench.run(p, tmp_path, workers=1, progress=False, plots=False)
    rows = [r for rec in records for r in rec["rows"]]
    by = {(r["method"], r["split"], r.get("controller")) for r in rows}
    split = "extreme-durations"
    assert ("lambda-rbf [gn/tuned]", split, "replan") in by and ("dmp [primitive]", split, "online") in by
    ceiling = [r for r in rows if r["split"] == split and r["method"] == "expert [scripted]"]
    assert len(ceiling) == 6 and all(r["success"] for r in ceiling)  # 1.5 s and 9 s x the paper's 3 bins
    assert all(np.isfinite(r["flange_jerk"]) and r["peak_contact_force"] >= 0 for r in rows)
    hard = (tmp_path / "hard.md").read_text()
    summary = hard.split("## Every measure")[0]
    first_row = next(line for line in summary.splitlines() if line.startswith("| ") and "method" not in line)
    assert first_row.startswith("| expert [scripted] |")  # the ceiling first
    assert "### extreme-durations: TIRL-Place-v0" in hard and "### paper: TIRL-Place-v0" in hard
    assert records[0]["config"]["splits"]  # the split runs are in the hashed config
