"""The reproduction, speed, tuning and study scripts of benchmarks/, at tiny sizes."""

import json

import numpy as np
import pytest

from tirl_bench import presets  # noqa: F401


def test_perf_train_runs_and_prints_both_rules(capsys):
    from benchmarks import perf_train

    perf_train.main(["--repeats", "1", "--plan-epochs", "10", "--costs", "lambda-rbf"])
    out = capsys.readouterr().out
    assert "1 threads" in out
    for rule in ("gn", "paper"):
        assert f" lambda-rbf | {rule:>5} |" in out and f"plan ({rule})" in out
    assert " lambda-mlp | " not in out  # the epoch table has the costs asked for
    with pytest.raises(SystemExit):
        perf_train.main(["--costs", "gp"])


def test_train_curves_choose_and_keep_only_curves_of_the_current_scene(tmp_path):
    from benchmarks import train_curves as tc
    from tirl_envs.tasks import scene_fingerprint

    def curve(env, label, final, wall, scene=None):
        return {
            "env": env,
            "cost": "rbf",
            "rule": "gn",
            "settings": {"inner_lr": label},
            "label": str(label),
            "loss": [10.0] * 2 + [final],
            "wall_s": wall,
            "scene": scene or scene_fingerprint(env),
        }

    place, peg = "TIRL-Place-v0", "TIRL-PegHole-v0"
    curves = [curve(place, 1, 1.0, 10), curve(peg, 1, 2.0, 10), curve(place, 2, 1.1, 4), curve(peg, 2, 2.2, 4)]
    chosen = tc.choose(curves)["rbf|gn"]
    assert chosen["settings"] == {"inner_lr": 2} and chosen["epochs"] == 3  # within 20% and 2x faster
    (tmp_path / "curves.json").write_text(json.dumps({"curves": curves + [curve(peg, 3, 0.1, 1, scene="old")]}))
    kept = tc.kept_curves(tmp_path, {place})
    assert [c["label"] for c in kept] == ["1", "2"] and all(c["env"] == peg for c in kept)


def test_lambda_mlp_epochs_tracks_a_validation_loss_on_rotated_copies(tmp_path):
    import json

    from benchmarks.studies.lambda_mlp_epochs.run import main

    assert main(["--seeds", "0", "--epochs", "12", "--workers", "1", "--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "lambda_mlp_epochs.json").read_text())["runs"][0]
    assert run["rotated_epochs"] == [0, 10, 11] and len(run["train_loss"]) == 12
    assert len(run["angles_rad"]) == 4 and 0.0 not in run["angles_rad"]  # the copies only, never the demos
    assert all(v > 0 for v in run["rotated_loss"])
    assert "| TIRL-Place-v0 | 0 |" in (tmp_path / "lambda_mlp_epochs.md").read_text()


def test_plan_reach_tables_every_direction_and_step_count(tmp_path, capsys):
    import torch

    from benchmarks.studies.plan_reach import run as plan_reach
    from tests.irl.test_irl import kinematic_batch
    from tirl_irl import save_cost
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    cost, _ = fit("lambda-rbf", kinematic_batch(dtype=torch.float32), settings_for("lambda-rbf", epochs=2))
    save_cost(cost, tmp_path / "cost")
    plan_reach.main([str(tmp_path / "cost"), "--steps", "1,2", "--out", str(tmp_path / "reach.md")])
    text = (tmp_path / "reach.md").read_text()
    assert "| goal | 1 steps (trained) | 2 steps |" in text and text.count("\n| forward ") == 3
    table = plan_reach.reach_table(cost, [1, 2])
    assert len(table) == 12 and all(v > 0 and np.isfinite(v) for row in table.values() for v in row.values())
    assert table["forward", 5.0][1] != table["forward", 5.0][2]  # the cut-off matters
    with pytest.raises(SystemExit, match="--steps"):
        plan_reach.main([str(tmp_path / "cost"), "--steps", "0"])


def test_mean_cost_is_the_members_mean_and_its_gradient_is_autograds():
    import torch

    from benchmarks.studies.lambda_mlp_ensemble.run import MeanCost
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
    from benchmarks.studies.lambda_mlp_ensemble import run as ens
    from tirl_irl.rules import settings_for

    real_fit, real_tasks = ens.fit, ens.test_tasks
    monkeypatch.setattr(
        ens, "fit", lambda name, demos, *a, **k: real_fit(name, demos, settings_for(name, epochs=3), **k)
    )
    monkeypatch.setattr(ens, "test_tasks", lambda env, seed: real_tasks(env, seed)[::50])  # 3 tasks
    args = [
        "--envs",
        "TIRL-Place-v0",
        "--seeds",
        "0",
        "--members",
        "2",
        "--workers",
        "1",
        "--work",
        str(tmp_path / "work"),
        "--out",
        str(tmp_path),
    ]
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
    from benchmarks.studies.feature_scale.run import rule_outcome

    place, peg = "TIRL-Place-v0", "TIRL-PegHole-v0"
    runs = [
        _scale_run(place, 1e-3, 0.3, 0.6),
        _scale_run(peg, 1e-3, 0.4, 3.0),
        _scale_run(place, 3e-4, 0.35, 0.4),
        _scale_run(peg, 3e-4, 0.5, 1.5),  # passes: ratios 2/3 and 1/2
        _scale_run(place, 1e-4, 0.35, 0.3),
        _scale_run(peg, 1e-4, 0.9, 1.0),  # rotated lower, training > 2x
        _scale_run(place, 5e-4, 0.3, 0.7),
        _scale_run(peg, 5e-4, 0.4, 1.0),
    ]  # Place's rotated higher
    out = rule_outcome(runs, 1e-3, (3e-4, 1e-4, 5e-4))
    assert out["chosen"] == 3e-4 and list(out["passed"]) == ["0.0003"]
    assert out["passed"]["0.0003"] == pytest.approx((2 / 3 * 1 / 2) ** 0.5)
    assert rule_outcome(runs, 1e-3, (5e-4,))["chosen"] == 1e-3  # nothing passes: the control stays
    with pytest.raises(ValueError, match="no runs at TIRL-Place-v0 / feature scale 2e-05"):
        rule_outcome(runs, 1e-3, (2e-5,))


def test_feature_scale_script_trains_each_scale_and_writes_its_table(tmp_path, monkeypatch):
    from benchmarks.studies.feature_scale import run as feature_scale

    real_fit = feature_scale.fit
    monkeypatch.setattr(
        feature_scale, "fit", lambda name, demos, s, **k: real_fit(name, demos, s.replace(epochs=3), **k)
    )
    feature_scale.main(["--envs", "TIRL-Place-v0", "--seeds", "0", "--scales", "1e-3,3e-4", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "feature_scale.json").read_text())
    assert [r["feature_scale"] for r in record["runs"]] == [1e-3, 3e-4]
    assert record["runs"][0]["train_loss"] != record["runs"][1]["train_loss"]  # the scale reached the cost
    assert record["outcome"]["chosen"] in (1e-3, 3e-4)
    assert "Chosen:" in (tmp_path / "feature_scale.md").read_text()
    for bad in ("1e-3", "1e-3,1e-3", "1e-3,-1"):
        with pytest.raises(SystemExit):
            feature_scale.main(["--scales", bad, "--out", str(tmp_path)])


def test_integrity_probes_run_and_pass(capsys):
    from benchmarks import integrity_probes

    assert integrity_probes.main(["-k", "bench --bins"]) == 0
    out = capsys.readouterr().out
    assert out.count(" pass: ") == 2 and "all 2 probes passed" in out


def test_perf_cells_reports_train_plan_and_physics_shares(tmp_path, capsys):
    from benchmarks import perf_cells

    cells = tmp_path / "cells"
    cells.mkdir()
    learned = {
        "method": {"method": "learned-cost", "cost": "lambda-rbf", "settings": {"inner_rule": "gn", "profile": "tuned"}}
    }
    records = [
        {
            "cost": "lambda-rbf",
            "config": learned,
            "wall_time_s": {"demos": 1, "train": 6, "eval": 3, "plan": 1, "physics": 2},
        },
        {"cost": "bc", "config": {"method": {"method": "bc"}}, "wall_time_s": {"demos": 0, "train": 4, "eval": 6}},
    ]
    for i, r in enumerate(records):
        (cells / f"{i}.json").write_text(json.dumps(r))
    assert perf_cells.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| lambda-rbf | gn/tuned | 1 | 6.0 | 6.0 |" in out and "| bc | - | 1 | 4.0 | 4.0 |" in out
    assert "| train | 0.17 | 50.0% |" in out and "| physics | 0.03 | 10.0% |" in out and "eval, not split" in out


def _budget_run(env, factor, rotated, train, cost="mlp"):
    return {"env": env, "cost": cost, "factor": factor, "rotated_loss": rotated, "train_loss": train}


def test_mlp_budget_rule_allows_5_percent_on_both_envs_and_a_bounded_training_loss():
    from benchmarks.studies.mlp_budget.run import rule_outcome

    place, peg = "TIRL-Place-v0", "TIRL-PegHole-v0"
    runs = [
        _budget_run(place, None, 10.0, 5.0),
        _budget_run(peg, None, 20.0, 8.0),
        _budget_run(place, 4.0, 9.0, 6.0),
        _budget_run(peg, 4.0, 20.9, 15.0),  # passes: 0.9 and 1.045
        _budget_run(place, 8.0, 8.0, 5.0),
        _budget_run(peg, 8.0, 21.1, 8.0),  # PegHole 1.055x: fails
        _budget_run(place, 2.0, 9.0, 10.1),  # training loss above 2x on Place: fails
        _budget_run(peg, 2.0, 10.0, 8.0),
    ]
    out = rule_outcome(runs, "mlp", (4.0, 8.0, 2.0))
    assert list(out["passed"]) == [4.0] and out["chosen"] == 4.0
    assert out["passed"][4.0] == pytest.approx((0.9 * 1.045) ** 0.5)
    assert rule_outcome(runs, "mlp", (8.0, 2.0)) == {"passed": {}, "chosen": None}  # the control stays
    with pytest.raises(ValueError, match="no runs of mlp at factor 3.0 on TIRL-Place-v0"):
        rule_outcome(runs, "mlp", (3.0,))


def test_mlp_budget_script_trains_candidates_and_reads_the_control_from_grid_cells(tmp_path):
    from benchmarks.studies.mlp_budget import run as budget

    cells = tmp_path / "cells"
    cells.mkdir()
    for env, rotated in (("TIRL-Place-v0", 1e6), ("TIRL-PegHole-v0", 1e6)):
        selection = {"epochs_trained": 2, "epochs_run": 3, "rotated_loss": rotated}
        cell = {
            "training": {"epochs": 9000, "outer_lr": 3e-2, "selection": selection},
            "train_loss": [900.0, 800.0, 700.0],
            "wall_time_s": {"train": 100.0},
            "git_commit": "0123456789",
            "results_version": 4,
        }
        (cells / f"{env}__mlp__c__s0__gn-tuned.json").write_text(json.dumps(cell))
    args = ["--costs", "mlp", "--factors", "4", "--epochs", "3", "--seeds", "0", "--workers", "1"]
    budget.main([*args, "--control-cells", str(cells), "--out", str(tmp_path / "out")])
    record = json.loads((tmp_path / "out" / "mlp_budget.json").read_text())
    trained = [r for r in record["runs"] if r["factor"] == 4.0]
    control = [r for r in record["runs"] if r["factor"] is None]
    assert len(trained) == 2 and all(r["epochs"] == 3 and r["outer_lr"] == pytest.approx(0.12) for r in trained)
    assert all(0 < r["rotated_loss"] < 1e6 and 1 <= r["epochs_trained"] <= 3 for r in trained)
    assert [r["train_loss"] for r in control] == [800.0, 800.0]  # the loss at the kept epoch, not the last
    assert record["outcomes"]["mlp"]["chosen"] == 4.0, record  # a control of 1e6 is beaten
    assert "| mlp | TIRL-PegHole-v0 | 3 | 0.12 |" in (tmp_path / "out" / "mlp_budget.md").read_text()
    with pytest.raises(FileNotFoundError, match="no control cell"):
        budget.main([*args, "--control-cells", str(tmp_path), "--out", str(tmp_path / "out")])
    for bad in (["--costs", "rbf"], ["--factors", "0"], ["--factors", "4,4"], ["--seeds", "a"], ["--epochs", "0"]):
        with pytest.raises(SystemExit):
            budget.main([*bad, "--out", str(tmp_path / "out")])


def test_the_goal_exact_rule_passes_on_success_and_speed_and_picks_the_lowest_distance():
    from benchmarks.studies.primitives import run as study

    def cells(**by_candidate):
        out = {}
        for env in ("TIRL-Place-v0", "TIRL-PegHole-v0"):
            for cand, (final, success, speed) in by_candidate.items():
                out[f"{env}|lambda-rbf|{cand}"] = {"final_cm": final, "success_pct": success, "speed_cm2": speed}
        return out

    # progress is slower than 1.05x the plain plan's speed error; linear loses a success; final-quarter passes
    chosen, verdicts = study.choose(
        cells(
            plain=(0.3, 100, 1.0),
            progress=(0.001, 100, 1.06),
            linear=(0.001, 99, 1.0),
            **{"final-quarter": (0.002, 100, 1.05)},
        )
    )
    assert chosen == "final-quarter" and [v["passes"] for v in verdicts.values()] == [False, False, True]
    # within 0.005 cm the first in the order wins
    chosen, _ = study.choose(
        cells(
            plain=(0.3, 100, 1.0),
            progress=(0.004, 100, 1.0),
            linear=(0.001, 100, 1.0),
            **{"final-quarter": (0.0, 100, 1.0)},
        )
    )
    assert chosen == "progress"
    chosen, _ = study.choose(
        cells(
            plain=(0.3, 100, 1.0), progress=(0.0, 90, 1.0), linear=(0.0, 90, 1.0), **{"final-quarter": (0.0, 100, 2.0)}
        )
    )
    assert chosen == "plain"  # nothing passes: the planner stays plain
