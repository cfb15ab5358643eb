"""Learned-cost reward wrappers for Gymnasium and Stable-Baselines3."""
import gymnasium as gym
import numpy as np
import pytest
import torch

import tirl_envs  # noqa: F401
from tirl_irl import costs, load_cost, save_cost
from tirl_irl.rewards import CostRewardFn, LearnedCostReward, LearnedCostVecReward

ENV = "TIRL-Place-v0"


def make_cost(name="lambda-rbf", env_id=ENV, seed=0):
    torch.manual_seed(seed)
    c = costs.make(name, keypoint_dim=6, base_horizon=20.0)
    if "rbf" in name:
        with torch.no_grad():
            c.weights.copy_(torch.rand(c.weights.shape, generator=torch.Generator().manual_seed(seed)) * 0.05)
    c.env_id = env_id
    return c


def direct_costs(cost, keypoints_m, goal_m, horizon):
    """-C per step computed straight from the cost on a (T+1, K, 3) trajectory: steps 1..T."""
    T = len(keypoints_m) - 1
    ph = cost.phase(torch.tensor([horizon]), T).double()
    z = torch.as_tensor(keypoints_m[1:].reshape(1, T, -1) * 100)
    g = torch.as_tensor(goal_m.reshape(1, -1) * 100)
    with torch.no_grad():
        return -cost.double()(ph, z, g, torch.ones(1, T, dtype=torch.float64))[0].numpy()


def rollout(env, n=None, seed=0, options=None):
    obs, info = env.reset(seed=seed, options=options)
    rng = np.random.default_rng(seed)
    kps, rews, orig = [info["keypoints"]], [], []
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(rng.uniform(-0.05, 0.05, 7))
        kps.append(info["keypoints"]), rews.append(r), orig.append(info["original_env_rew"])
        done = term or trunc
    return np.array(kps), np.array(rews), np.array(orig), env.unwrapped.desired_keypoints


@pytest.mark.parametrize("name", ["lambda-rbf", "rbf", "lambda-mlp"])
def test_wrapper_reward_equals_negative_cost_on_the_same_trajectory(name):
    cost = make_cost(name)
    env = LearnedCostReward(gym.make(ENV, duration=2.0), cost)
    kps, rews, orig, goal = rollout(env)
    np.testing.assert_allclose(rews, direct_costs(cost, kps, goal, 10), rtol=1e-4, atol=1e-5)
    # the env's own reward is kept, and it is -distance
    assert np.all(orig < 0) and not np.allclose(orig, rews)
    env.close()


def test_duration_change_at_reset_changes_lambda_and_rewards():
    cost = make_cost("lambda-rbf")
    env = LearnedCostReward(gym.make(ENV, duration=4.0), cost)
    k4, r4, _, goal = rollout(env, seed=1)
    k2, r2, _, _ = rollout(env, seed=1, options={"duration": 2.0})
    assert len(r4) == 20 and len(r2) == 10
    np.testing.assert_allclose(r2, direct_costs(cost, k2, goal, 10), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(r4, direct_costs(cost, k4, goal, 20), rtol=1e-4, atol=1e-5)
    # the same states at the same step index get a different reward once lambda changes
    same_states = direct_costs(cost, k2, goal, 20)[:10]
    assert not np.allclose(r2, same_states, rtol=1e-3)
    env.close()


def test_saved_and_reloaded_cost_gives_the_same_rewards(tmp_path):
    cost = make_cost("lambda-mlp")
    save_cost(cost, tmp_path / "c")
    again = load_cost(tmp_path / "c")
    a = rollout(LearnedCostReward(gym.make(ENV, duration=1.0), cost), seed=2)[1]
    b = rollout(LearnedCostReward(gym.make(ENV, duration=1.0), again), seed=2)[1]
    np.testing.assert_array_equal(a, b)


def test_mismatched_cost_or_env_is_refused():
    with pytest.raises(ValueError, match="trained on 'TIRL-Place-v0'.*force=True"):
        LearnedCostReward(gym.make("TIRL-PegHole-v0"), make_cost())
    LearnedCostReward(gym.make("TIRL-PegHole-v0"), make_cost(), force=True).close()
    wrong = costs.make("rbf", keypoint_dim=3, base_horizon=10.0)
    with pytest.raises(ValueError, match="expects 3 keypoint numbers"):
        LearnedCostReward(gym.make(ENV), wrong)
    with pytest.raises(ValueError, match="Dict observation"):
        LearnedCostReward(gym.make("CartPole-v1"), make_cost())
    with pytest.raises(ValueError, match="pass horizons"):
        CostRewardFn(make_cost("rbf"))(None, None, {"achieved_goal": np.zeros((1, 6)), "desired_goal": np.zeros((1, 6)),
                                                   "observation": np.zeros((1, 21))}, None)


@pytest.mark.parametrize("vec_cls", ["dummy", "subproc"])
def test_ppo_runs_with_vec_wrapper_and_terminal_rewards_are_right(vec_cls):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    cost = make_cost("rbf")
    cls = DummyVecEnv if vec_cls == "dummy" else SubprocVecEnv
    venv = LearnedCostVecReward(make_vec_env(f"tirl_envs:{ENV}", n_envs=2, vec_env_cls=cls,
                                             env_kwargs={"duration": 1.0}), cost)
    venv.seed(0)
    venv.reset()
    actions = np.zeros((2, 7), dtype=np.float32)
    for t in range(5):  # 1 s = 5 steps: the last one auto-resets
        obs, rews, dones, infos = venv.step(actions)
    assert dones.all() and all("original_env_rew" in i for i in infos)
    # the terminal reward is the cost of the terminal state, not of the next episode's first state
    term = {k: np.stack([i["terminal_observation"][k] for i in infos]) for k in obs}
    np.testing.assert_allclose(rews, CostRewardFn(cost)(None, None, term, dones, horizons=np.array([5, 5])), rtol=1e-6)
    first = CostRewardFn(cost)(None, None, obs, dones, horizons=np.array([5, 5]))
    assert not np.allclose(rews, first)
    model = PPO("MultiInputPolicy", venv, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    _learn_and_check_buffer(model, CostRewardFn(cost), horizons=5)
    venv.close()


def test_ppo_runs_with_gym_wrapper():
    from stable_baselines3 import PPO
    env = LearnedCostReward(gym.make(ENV, duration=2.0), make_cost("lambda-mlp"))
    model = PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    _learn_and_check_buffer(model, env.reward_fn)


def _learn_and_check_buffer(model, reward_fn, horizons=None):
    """learn(256), then check that the policy changed and that PPO's last rollout stored the learned reward:
    the reward of step t is -C of the state reached, which the buffer holds as the observation of step t+1."""
    import torch
    before = [p_.detach().clone() for p_ in model.policy.parameters()]
    model.learn(256)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    buf = model.rollout_buffer
    n = buf.buffer_size
    starts = buf.episode_starts  # (n, n_envs): 1 where a new episode began
    for env_i in range(buf.n_envs):
        ts = [t for t in range(n - 1) if not starts[t + 1, env_i]]
        # after training, SB3 has flattened the observations env-major: row env_i * n + t
        nxt = {k: v[[env_i * n + t + 1 for t in ts]] for k, v in buf.observations.items()}
        h = None if horizons is None else np.full(len(ts), horizons)
        np.testing.assert_allclose(buf.rewards[ts, env_i], reward_fn(None, None, nxt, None, horizons=h), rtol=1e-5,
                                   atol=1e-6)
