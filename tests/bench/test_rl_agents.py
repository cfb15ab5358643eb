"""Trained RL agents saved by tirl rl act again after loading, and bad files are refused."""

import json

import gymnasium as gym
import numpy as np
import pytest

ENV = "TIRL-Place-v0"


def _sac_model(features=None):
    from tirl_bench.rl import RLPreset, make_agent
    from tirl_bench.rl_demos import layer_norm_critics
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV, reward_type="dense-grasp")))  # as tirl rl trains
    model = make_agent(RLPreset(name="t", timesteps=200, features=features), env, None, 0)
    layer_norm_critics(model)  # an rlpd agent's critics differ from SB3's; only the actor is saved
    model.learn(150)  # learning starts at 100: the actor has moved from its initialisation
    return model, env


def _observations(env, n=5):
    out = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        out.append(obs)
    return out


@pytest.mark.parametrize("features", [None, "goal-error"])
def test_a_saved_sac_agent_acts_as_the_trained_one(tmp_path, features):
    from tirl_bench.rl_agents import load_agent, save_agent

    model, env = _sac_model(features)
    d = save_agent(tmp_path / "a", model=model, algo="sac", env_id=ENV, reward="env+rlpd", seed=0, features=features)
    agent = load_agent(d)
    acting = agent.make_env()
    for obs in _observations(acting):
        want = model.predict(obs, deterministic=True)[0]
        assert np.array_equal(agent.predict(obs), want)
    assert agent.plan_cost is None and agent.env_id == ENV
    acting.close(), env.close()


def test_damaged_foreign_or_incomplete_agent_files_are_refused(tmp_path):
    from tirl_bench.rl_agents import META, WEIGHTS, load_agent, save_agent

    model, env = _sac_model()
    env.close()
    d = save_agent(tmp_path / "a", model=model, algo="sac", env_id=ENV, reward="env", seed=0)
    meta = json.loads((d / META).read_text())
    with pytest.raises(ValueError, match="no agent.json"):
        load_agent(tmp_path)
    weights = (d / WEIGHTS).read_bytes()
    (d / WEIGHTS).write_bytes(weights[:-1] + bytes([weights[-1] ^ 1]))
    with pytest.raises(ValueError, match="SHA-256 differs"):
        load_agent(d)
    (d / WEIGHTS).write_bytes(weights)
    for change, match in (
        ({"algo": "td3"}, "'algo' must be one of"),
        ({"env_id": "CartPole-v1"}, "unknown env id"),
        ({"format": 7}, "not an agent file"),
        ({"residual_scale": 0}, "residual_scale"),
        ({"algo": "ppo"}, "does not fit a ppo policy"),
    ):
        (d / META).write_text(json.dumps({**meta, **change}))
        with pytest.raises(ValueError, match=match):
            load_agent(d)
    (d / META).write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_agent(d)
    with pytest.raises(ValueError, match="algo must be one of"):
        save_agent(tmp_path / "b", model=model, algo="dqn", env_id=ENV, reward="env", seed=0)
    assert not (tmp_path / "b" / META).exists()


def test_the_grasp_loss_report_replays_the_episodes_the_agent_was_scored_on(tmp_path):
    from benchmarks.studies.rl_grasp_loss.run import episodes, report
    from tirl_bench.rl_agents import load_agent, save_agent
    from tirl_bench.rl_score import evaluate_agent

    model, env = _sac_model()
    env.close()
    agent = load_agent(save_agent(tmp_path / "a", model=model, algo="sac", env_id=ENV, reward="env", seed=0))
    rows = episodes(agent, 2.0, goals=2)
    scored = evaluate_agent(ENV, agent.policy, (2.0,), 2, 0)["2.0"]
    assert scored["success_rate"] == np.mean([r["success"] for r in rows])
    assert scored["success_with_grasp_rate"] == np.mean([r["success"] and r["held"] for r in rows])
    assert all(r["horizon"] == 10 and (r["lost"] is None) == r["held"] for r in rows)
    text = report([tmp_path / "a"], [2.0], goals=2)
    assert text.count("| 2.0 s |") == 2


def test_a_rerun_reuses_the_agents_it_finished_and_retrains_what_is_missing_or_changed(tmp_path, monkeypatch):
    import tirl_bench.rl as rl

    preset = rl.RLPreset(
        name="t",
        algo="ppo",
        timesteps=64,
        eval_durations=(2.0,),
        eval_goals=1,
        costs=(),
        eval_every=256,
        curve_goals=1,
        gail=False,
        extra=("env/staged",),
    )
    first = rl.run(preset, tmp_path, workers=1)
    assert first["reused"] == 0
    trained = []
    real = rl.train_agent
    monkeypatch.setattr(rl, "train_agent", lambda p, r, s, out: trained.append(r) or real(p, r, s, out))
    again = rl.run(preset, tmp_path, workers=1)
    assert trained == [] and again["reused"] == 2 and again["agents"] == first["agents"]
    assert "2 agents reused" in (tmp_path / "results.md").read_text()
    (tmp_path / "agents" / "env-staged-s0" / "result.json").write_text("{damaged")
    resumed = rl.run(preset, tmp_path, workers=1)
    assert trained == ["env/staged"] and resumed["reused"] == 1
    assert resumed["agents"][1]["eval"] == first["agents"][1]["eval"]  # the same seed trains the same agent
    trained.clear()
    rl.run(rl.RLPreset(**{**preset.__dict__, "timesteps": 65}), tmp_path, workers=1)  # another config
    assert trained == ["env", "env/staged"]


def test_the_goal_error_features_append_the_keypoint_error_in_cm_to_sb3s_inputs():
    import torch
    from stable_baselines3.common.torch_layers import CombinedExtractor

    from tirl_bench.rl import RLPreset
    from tirl_bench.rl_agents import policy_kwargs
    from tirl_envs.wrappers import ObserveDuration

    space = ObserveDuration(gym.make(ENV)).observation_space
    extractor = policy_kwargs("goal-error")["features_extractor_class"](space)
    plain = CombinedExtractor(space)
    assert extractor.features_dim == plain.features_dim + 6
    obs = {k: torch.as_tensor(np.stack([space[k].sample() for _ in range(3)])) for k in space.spaces}
    out = extractor(obs)
    assert torch.equal(out[:, : plain.features_dim], plain(obs))
    assert torch.equal(out[:, plain.features_dim :], 100.0 * (obs["achieved_goal"] - obs["desired_goal"]))
    assert policy_kwargs(None) == {}
    with pytest.raises(ValueError, match="features must be one of"):
        RLPreset(name="t", features="goal").validate()
