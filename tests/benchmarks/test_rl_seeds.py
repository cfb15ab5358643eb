import json

import pytest

from benchmarks.rl_seeds import load, merge, to_markdown

PRESET = {
    "name": "full",
    "env": "TIRL-Place-v0",
    "algo": "sac",
    "timesteps": 100,
    "eval_durations": [2.0, 4.0],
    "eval_goals": 2,
    "seeds": [0],
    "agents": [],
    "extra": [],
    "gail": True,
    "best_window": 10,
}


def scores(success, held=None):
    return {
        "success_rate": success,
        "success_with_grasp_rate": success if held is None else held,
        "final_distance_cm": 1.0,
        "speed_error_cm2": 2.0,
    }


def run(seeds, **preset):
    agents = [
        {
            "reward": "lambda-rbf/potential+plan",
            "seed": s,
            "eval": {"2.0": scores(s / 2), "4.0": scores(1.0, 0.5)},
            "last_policy": {"2.0": scores(1.0), "4.0": scores(0.0)},
            "plan_alone": None,
        }
        for s in seeds
    ]
    return {"preset": {**PRESET, "seeds": list(seeds), **preset}, "wall_s": 1.0, "agents": agents}


def test_merge_means_over_seeds_and_writes_a_row_per_seed():
    merged = merge([run([0]), run([1, 2], name="other", gail=False, clone_steps=5)])  # a field only one run has
    by_d = merged["rewards"]["lambda-rbf/potential+plan"]
    assert merged["seeds"] == {"lambda-rbf/potential+plan": [0, 1, 2]}
    assert by_d["2.0"]["success_rate"] == pytest.approx(0.5)  # (0 + 0.5 + 1) / 3
    assert by_d["4.0"]["success_with_grasp_rate"] == pytest.approx(0.5)
    md = to_markdown(merged, "t")
    assert md.count("| lambda-rbf/potential+plan |") == 3 and "**mean**" in md
    assert "100% (50% held)" in md and "100 / 0 %" in md  # held where it differs; the last policy's successes


def test_merge_refuses_other_settings_and_repeated_agents(tmp_path):
    with pytest.raises(ValueError, match=r"differ in preset settings \['best_window'\]"):
        merge([run([0]), run([1], best_window=20)])
    with pytest.raises(ValueError, match="seed 1 appears in more than one run"):
        merge([run([0, 1]), run([1])])
    with pytest.raises(ValueError, match="no results.json"):
        load(tmp_path)
    (tmp_path / "results.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load(tmp_path)
    (tmp_path / "results.json").write_text(json.dumps({"agents": []}))
    with pytest.raises(ValueError, match="needs 'preset' and 'agents'"):
        load(tmp_path)
