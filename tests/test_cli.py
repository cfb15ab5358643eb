"""The tirl command end to end on tiny settings."""
import json

import gymnasium as gym
import numpy as np
import pytest

from tirl_envs.wrappers import RandomTaskReset
from tirl_irl.cli import main


def test_demos_train_eval_roundtrip(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    assert main(["demos", "--env", "TIRL-Place-v0", "--context", "b", "--seed", "0", "--out", str(demos)]) == 0
    table = capsys.readouterr().out
    assert "final dist cm" in table and table.count("True") == 4
    run = tmp_path / "run"
    assert main(["train", "--env", "TIRL-Place-v0", "--cost", "lambda-rbf", "--demos", str(demos), "--epochs", "20",
                 "--out", str(run)]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert len(metrics["train_loss"]) == 20 and metrics["final_train_loss"] < metrics["train_loss"][0]
    assert (run / "weights.safetensors").exists() and (run / "cost.json").exists()
    out = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(run), "--durations", "2.5,7", "--bins", "2", "--goals-per-bin", "2",
                 "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert set(rep["summary"]) >= {"final_distance_cm_mean", "success_rate", "speed_error_mean"}
    assert set(rep["by_duration"]) == {"2.5", "7"} and set(rep["by_bin"]) == {"2"}
    assert len(rep["episodes"]) == 4
    assert {"duration", "bin_cm", "goal_offset", "final_distance", "success", "speed_error"} <= set(rep["episodes"][0])
    assert "duration" in capsys.readouterr().out


def test_cli_bad_input(tmp_path, capsys):
    demos = tmp_path / "d.npz"
    main(["demos", "--env", "TIRL-PegHole-v0", "--context", "b", "--out", str(demos)])
    assert main(["train", "--env", "TIRL-Place-v0", "--demos", str(demos), "--out", str(tmp_path / "x")]) == 2
    assert "come from 'TIRL-PegHole-v0'" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(tmp_path / "missing")]) == 2
    assert "not a tirl cost checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--cost", "gp", "--out", str(tmp_path / "y")])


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
    from benchmarks.rl import RLPreset, run
    res = run(RLPreset(name="t", algo="ppo", timesteps=64, cost_epochs=2, eval_durations=(2.0,), eval_goals=1),
              tmp_path, progress=False)
    assert set(res["rewards"]) == {"env", "lambda-rbf", "rbf"}
    for name in ("results.md", "results.json", "learning_curves.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert any((tmp_path / "tensorboard").rglob("events.out.tfevents*"))
