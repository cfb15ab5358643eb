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
        LearnedCostReward(gym.make("TIRL-PegHole-v1"), make_cost())
    LearnedCostReward(gym.make("TIRL-PegHole-v1"), make_cost(), force=True).close()
    wrong = costs.make("rbf", keypoint_dim=3, base_horizon=10.0)
    with pytest.raises(ValueError, match="expects 3 keypoint numbers"):
        LearnedCostReward(gym.make(ENV), wrong)
    with pytest.raises(ValueError, match="Dict observation"):
        LearnedCostReward(gym.make("CartPole-v1"), make_cost())
    with pytest.raises(ValueError, match="pass horizons"):
        CostRewardFn(make_cost("rbf"))(
            None,
            None,
            {"achieved_goal": np.zeros((1, 6)), "desired_goal": np.zeros((1, 6)), "observation": np.zeros((1, 21))},
            None,
        )


@pytest.mark.parametrize("vec_cls", ["dummy", "subproc"])
def test_ppo_runs_with_vec_wrapper_and_terminal_rewards_are_right(vec_cls):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cost = make_cost("rbf")
    cls = DummyVecEnv if vec_cls == "dummy" else SubprocVecEnv
    venv = LearnedCostVecReward(
        make_vec_env(f"tirl_envs:{ENV}", n_envs=2, vec_env_cls=cls, env_kwargs={"duration": 1.0}), cost
    )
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
        np.testing.assert_allclose(
            buf.rewards[ts, env_i], reward_fn(None, None, nxt, None, horizons=h), rtol=1e-5, atol=1e-6
        )


def _episode_with_infos(env, seed=0, duration=None):
    obs, info = env.reset(seed=seed, options=None if duration is None else {"duration": duration})
    rng = np.random.default_rng(seed)
    first, ach, des, infos, rews = obs, [], [], [], []
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(rng.uniform(-0.05, 0.05, 7))
        ach.append(obs["achieved_goal"])
        des.append(obs["desired_goal"])
        infos.append(info)
        rews.append(r)
        done = term or trunc
    return first, np.array(ach), np.array(des), infos, np.array(rews)


@pytest.mark.parametrize("mode", ["raw", "potential"])
@pytest.mark.parametrize("name", ["lambda-rbf", "rbf"])
def test_compute_reward_equals_the_step_reward_single_and_batched(mode, name):
    cost = make_cost(name)
    env = LearnedCostReward(gym.make(ENV, duration=2.0, reward_type="sparse"), cost, mode=mode)
    _, ach, des, infos, rews = _episode_with_infos(env)
    assert [float(env.compute_reward(a, d, i)) for a, d, i in zip(ach, des, infos)] == rews.tolist()
    assert env.compute_reward(ach, des, np.array(infos, dtype=object)).tolist() == rews.tolist()
    env.close()


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_potential_mode_return_is_the_task_return_plus_the_telescoped_potential(gamma):
    cost = make_cost("lambda-rbf")
    env = LearnedCostReward(
        gym.make(ENV, duration=2.0, reward_type="dense-grasp"),
        cost,
        mode="potential",
        gamma=gamma,
        potential_scale=0.01,
    )
    first, _, _, infos, rews = _episode_with_infos(env, seed=3)
    task = np.array([i["original_env_rew"] for i in infos])
    discount = gamma ** np.arange(len(rews))
    phi0 = (
        -0.01
        * env.reward_fn.costs(
            first["achieved_goal"][None], first["desired_goal"][None], first["observation"][-1:].astype(np.float64)
        )[0]
    )
    # sum_t g^t (g Phi(s_t+1) - Phi(s_t)) = g^T Phi(s_T) - Phi(s_0), and Phi(s_T) = 0 at the episode's end
    assert np.dot(discount, rews) == pytest.approx(np.dot(discount, task) - phi0, rel=1e-9, abs=1e-9)
    assert not np.allclose(rews, task)
    env.close()


def test_vec_wrapper_potential_mode_matches_the_gym_wrapper():
    from stable_baselines3.common.vec_env import DummyVecEnv

    cost = make_cost("lambda-rbf")
    venv = LearnedCostVecReward(
        DummyVecEnv([lambda: gym.make(ENV, duration=2.0, reward_type="sparse")]), cost, mode="potential"
    )
    env = LearnedCostReward(gym.make(ENV, duration=2.0, reward_type="sparse"), cost, mode="potential")
    venv.seed(0)
    venv.reset()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(12):  # crosses an auto-reset at step 10
        a = rng.uniform(-0.05, 0.05, 7)
        _, rv, done, _ = venv.step(a[None])
        _, r, term, trunc, _ = env.step(a)
        assert rv[0] == pytest.approx(r, rel=1e-5, abs=1e-6)
        if term or trunc:
            env.reset()
    venv.close()
    env.close()


def test_bad_reward_modes_are_refused():
    cost = make_cost("lambda-rbf")
    with pytest.raises(ValueError, match="reward mode must be one of"):
        LearnedCostReward(gym.make(ENV), cost, mode="shaped")
    with pytest.raises(ValueError, match="gamma must be in"):
        CostRewardFn(cost, gamma=0.0)
    with pytest.raises(ValueError, match="needs obs"):
        CostRewardFn(cost, mode="potential")(
            None,
            None,
            {"achieved_goal": np.zeros((1, 6)), "desired_goal": np.zeros((1, 6)), "observation": np.zeros((1, 21))},
            [False],
        )
    with pytest.raises(ValueError, match="trained on 'TIRL-Place-v0'"):
        LearnedCostReward(gym.make("TIRL-PegHole-v1"), cost, mode="potential")


def test_sac_with_her_relabels_with_the_learned_cost():
    from stable_baselines3 import SAC, HerReplayBuffer

    from tirl_envs.wrappers import ObserveDuration

    cost = make_cost("lambda-rbf")
    env = ObserveDuration(LearnedCostReward(gym.make(ENV, duration=2.0), cost))
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        learning_starts=100,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future", "copy_info_dict": True},
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.learn(200)
    batch = model.replay_buffer.sample(256)
    nxt = {k: v.numpy() for k, v in batch.next_observations.items()}
    fn = CostRewardFn(cost)
    learned = fn(None, None, nxt, None)
    env_reward = -np.linalg.norm((nxt["achieved_goal"] - nxt["desired_goal"]).reshape(-1, 2, 3), axis=-1).mean(-1)
    got = batch.rewards.numpy()[:, 0]
    np.testing.assert_allclose(got, learned, rtol=1e-4, atol=1e-4)  # relabelled ones too
    assert not np.allclose(got, env_reward, atol=1e-3)
    relabelled = ~np.all(np.isclose(nxt["desired_goal"], nxt["desired_goal"][:1]), axis=1)
    assert relabelled.any()  # some goals were relabelled (the true goal is the same in every episode)
    env.close()


def test_observe_duration_passes_the_checkers_and_follows_the_episode():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV)))
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    obs, _ = env.reset(seed=0, options={"duration": 3.0})
    assert obs["duration"].tolist() == [3.0] and env.observation_space.contains(obs)
    obs, _ = env.reset(seed=1)
    assert obs["duration"][0] == pytest.approx(env.unwrapped.episode_duration) and 2.0 <= obs["duration"][0] <= 6.0
    env.close()


def test_end_at_horizon_terminates_where_the_env_truncates_and_changes_nothing_else():
    from gymnasium.utils.env_checker import check_env

    from tirl_envs.wrappers import EndAtHorizon

    plain, wrapped = gym.make(ENV, duration=2.0), EndAtHorizon(gym.make(ENV, duration=2.0))
    check_env(EndAtHorizon(gym.make(ENV, duration=2.0)), skip_render_check=True)
    obs_p, _ = plain.reset(seed=3)
    obs_w, _ = wrapped.reset(seed=3)
    rng = np.random.default_rng(0)
    ends = []
    for _ in range(plain.unwrapped.horizon):
        a = rng.uniform(-1, 1, plain.action_space.shape).astype(np.float32)
        op, rp, tp, up, ip = plain.step(a)
        ow, rw, tw, uw, iw = wrapped.step(a)
        assert rp == rw and all(np.array_equal(op[k], ow[k]) for k in op) and ip["phase"] == iw["phase"]
        ends.append((tp, up, tw, uw))
    assert ends[-1] == (False, True, True, False)  # the env truncates; the wrapper terminates
    assert all(e == (False, False, False, False) for e in ends[:-1])
    plain.close(), wrapped.close()


def test_the_rl_preset_ends_training_episodes_at_the_horizon_when_asked():
    from tirl_bench.rl import RLPreset, make_env
    from tirl_envs.wrappers import EndAtHorizon

    for flag in (False, True):
        env = make_env(RLPreset(name="t", end_at_horizon=flag), "env", None, seed=0)
        wrappers, e = [], env
        while hasattr(e, "env"):
            wrappers.append(type(e))
            e = e.env
        assert (EndAtHorizon in wrappers) == flag
        env.close()


class _GraspScript(gym.Env):
    """A stand-in env whose info reports the grasp lost from step ``lose_at`` on (the TIRL envs' grasp is
    only lost by contact, which a test cannot script cheaply)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, lose_at: int, horizon: int = 6):
        self.lose_at, self.horizon, self.t = lose_at, horizon, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"grasp_intact": self.t < self.lose_at, "phase": self.t / self.horizon}
        return np.zeros(1, np.float32), float(self.t), False, self.t >= self.horizon, info


def test_end_on_grasp_loss_terminates_at_the_first_lost_step_and_changes_nothing_else():
    from tirl_envs.wrappers import EndOnGraspLoss

    env = EndOnGraspLoss(_GraspScript(lose_at=3))
    env.reset(seed=0)
    steps = [env.step(np.zeros(1, np.float32)) for _ in range(3)]
    assert [(s[2], s[3]) for s in steps] == [(False, False), (False, False), (True, False)]
    assert [s[1] for s in steps] == [1.0, 2.0, 3.0]  # the rewards are the env's
    assert steps[2][4]["ended_on_grasp_loss"] and "ended_on_grasp_loss" not in steps[1][4]
    held = EndOnGraspLoss(_GraspScript(lose_at=99))  # never lost: the env's own truncation stands
    held.reset(seed=0)
    ends = [held.step(np.zeros(1, np.float32))[2:4] for _ in range(6)]
    assert ends[-1] == (False, True) and not any(t for t, _ in ends)
    other = EndOnGraspLoss(gym.make("Pendulum-v1"))
    other.reset(seed=0)
    with pytest.raises(KeyError, match="grasp_intact"):
        other.step(np.zeros(1, np.float32))


def test_end_on_grasp_loss_passes_the_env_checker_on_a_tirl_env_and_the_expert_runs_through():
    from gymnasium.utils.env_checker import check_env

    from tirl_envs import demos
    from tirl_envs.wrappers import EndOnGraspLoss

    check_env(EndOnGraspLoss(gym.make("TIRL-PegHole-v1", duration=2.0)), skip_render_check=True)
    demo = demos.expert_demo("TIRL-PegHole-v1", 2.0, (0.0, 0.0))
    env = EndOnGraspLoss(gym.make("TIRL-PegHole-v1", duration=2.0))
    env.reset(seed=0)
    ends = [env.step(a)[2:4] for a in demo.actions]  # the expert keeps its grasp to the end
    assert ends[-1] == (False, True) and not any(t for t, _ in ends[:-1])
    env.close()


def test_the_rl_preset_ends_on_grasp_loss_only_for_staged_env_agents():
    from tirl_bench.rl import RLPreset, make_env
    from tirl_envs.wrappers import EndOnGraspLoss

    ok = RLPreset(name="t", agents=("env/staged+rlpd",), end_on_grasp_loss=True).validate()
    env = make_env(ok, "env/staged+rlpd", None, seed=0)
    wrappers, e = [], env
    while hasattr(e, "env"):
        wrappers.append(type(e))
        e = e.env
    assert EndOnGraspLoss in wrappers
    env.close()
    for agents in (("env",), ("env/staged", "env/dense"), ("env/staged", "lambda-rbf/potential")):
        with pytest.raises(ValueError, match="end_on_grasp_loss"):
            RLPreset(name="t", agents=agents, end_on_grasp_loss=True).validate()


def test_tracking_mode_rewards_the_distance_to_the_costs_own_plan():
    from tirl_envs import demos
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    cost, _ = fit("lambda-rbf", demos.collect(ENV, "b", 0), settings_for("lambda-rbf", epochs=5))
    env = LearnedCostReward(gym.make(ENV, duration=2.0), cost, mode="tracking")
    _, ach, des, infos, rews = _episode_with_infos(env, duration=3.0)
    ref = env.episode_plan_keypoints
    assert ref.shape == (16, 6)  # planned for the episode's own duration (3 s at 5 Hz)
    want = -np.linalg.norm((ach - ref[1:]).reshape(-1, 2, 3), axis=-1).mean(-1)
    np.testing.assert_allclose(rews, want, rtol=1e-6, atol=1e-7)
    assert np.all(rews <= 0)
    assert [float(env.compute_reward(a, d, i)) for a, d, i in zip(ach, des, infos)] == rews.tolist()
    with pytest.raises(ValueError, match="relabelled goals"):
        env.compute_reward(ach, ach, infos)
    from stable_baselines3.common.vec_env import DummyVecEnv

    with pytest.raises(ValueError, match="wrap each env in LearnedCostReward"):
        LearnedCostVecReward(DummyVecEnv([lambda: gym.make(ENV)]), cost, mode="tracking")
    env.close()


def test_a_zero_residual_executes_the_costs_plan_exactly():
    from tirl_envs import demos, protocol
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.residual import PlanResidual
    from tirl_irl.rules import settings_for

    cost, _ = fit("lambda-rbf", demos.collect(ENV, "b", 0), settings_for("lambda-rbf", epochs=5))
    task = protocol.Task(3.0, (0.005, 0.0), 0.5)
    env = PlanResidual(gym.make(ENV), cost)
    with_residual = protocol.execute(ENV, task, env=env, policy=lambda o: np.zeros(7))
    goal = tirl_envs.tasks.task_for(ENV).desired_keypoints(task.goal_offset)[None]
    direct = protocol.execute(ENV, task, plan(cost, goal=goal, duration=3.0).joint_positions[0])
    assert np.array_equal(with_residual.keypoints, direct.keypoints)
    assert np.array_equal(env.episode_plan, plan(cost, goal=goal, duration=3.0).joint_positions[0])
    pushed = protocol.execute(ENV, task, env=env, policy=lambda o: np.ones(7))  # clipped to [-1, 1]
    assert not np.allclose(pushed.keypoints, direct.keypoints)
    with pytest.raises(ValueError, match="scale must be in"):
        PlanResidual(gym.make(ENV), cost, scale=2.0)
    env.close()


def test_potential_scale_from_demos_gives_phi_a_unit_range_on_the_demos():
    from tirl_envs import demos
    from tirl_irl.rewards import potential_scale_from_demos

    ds = demos.collect(ENV, "b", 0)[:2]
    cost = make_cost()
    scale = potential_scale_from_demos(cost, ds)
    fn = CostRewardFn(cost, mode="potential", potential_scale=scale)
    spans = []
    for d in ds:
        z = d.keypoints.reshape(len(d.keypoints), -1)
        phi = -scale * fn.costs(
            z, np.repeat(d.goal.reshape(1, -1), len(z), 0), np.arange(len(z)) / d.horizon, np.full(len(z), d.horizon)
        )
        spans.append(phi.max() - phi.min())
    assert np.mean(spans) == pytest.approx(1.0)
    with torch.no_grad():
        cost.weights.zero_()  # a constant cost gives no scale
    with pytest.raises(ValueError, match="constant"):
        potential_scale_from_demos(cost, ds)


def test_a_warm_started_residual_agent_acts_as_the_plan():
    from tirl_bench.rl import RLPreset, make_agent
    from tirl_envs import demos
    from tirl_envs.wrappers import ObserveDuration
    from tirl_irl.fit import fit
    from tirl_irl.residual import PlanResidual
    from tirl_irl.rules import settings_for

    env = ObserveDuration(
        PlanResidual(
            gym.make(ENV), fit("lambda-rbf", demos.collect(ENV, "b", 0), settings_for("lambda-rbf", epochs=2))[0]
        )
    )
    obs, _ = env.reset(seed=0)
    for algo in ("sac", "ppo"):
        warm = make_agent(RLPreset(name="t", algo=algo), env, None, 0, residual=True)
        cold = make_agent(RLPreset(name="t", algo=algo), env, None, 0, residual=False)
        assert np.array_equal(warm.predict(obs, deterministic=True)[0], np.zeros(7, np.float32))
        assert np.abs(cold.predict(obs, deterministic=True)[0]).max() > 0
    env.close()


def test_a_residual_sacs_critic_burn_in_holds_the_actor_and_its_initial_std_is_set():
    from tirl_bench.rl import RLPreset, make_agent
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV, duration=1.0)))
    preset = RLPreset(name="t", timesteps=120, critic_burn_in=100, residual_init_std=0.1)
    model = make_agent(preset, env, None, 0, residual=True)
    assert model.critic_only_until == 160  # learning_starts (60) + the burn-in
    assert torch.allclose(
        model.actor.log_std(torch.zeros(1, model.actor.log_std.in_features)), torch.full((1, 7), float(np.log(0.1)))
    )
    actor = [q.detach().clone() for q in model.actor.parameters()]
    critic = [q.detach().clone() for q in model.critic.parameters()]
    model.learn(120)  # 60 gradient steps, all inside the burn-in
    assert all(torch.equal(a, b) for a, b in zip(actor, model.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic, model.critic.parameters()))
    model.critic_only_until = 0  # after it, the actor learns
    model.learn(20, reset_num_timesteps=False)
    assert not all(torch.equal(a, b) for a, b in zip(actor, model.actor.parameters()))
    assert make_agent(preset, env, None, 0, residual=False).critic_only_until == 0
    with pytest.raises(ValueError, match="critic_burn_in must be >= 0"):
        RLPreset(name="t", critic_burn_in=-1).validate()
    with pytest.raises(ValueError, match="residual_init_std must be a positive number"):
        RLPreset(name="t", residual_init_std=0.0).validate()
    env.close()


def test_demos_replayed_into_sacs_buffer_are_the_demos_own_transitions():
    from stable_baselines3 import SAC

    from tirl_bench.rl_demos import add_demos_to_replay
    from tirl_envs import demos
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    ds = demos.collect(ENV, "b", 0)[:2]
    env = ObserveDuration(RandomTaskReset(gym.make(ENV, reward_type="dense-grasp")))
    model = SAC("MultiInputPolicy", env, seed=0, device="cpu")
    n = add_demos_to_replay(model, env, ds, copies=2)
    assert n == model.replay_buffer.size() == 2 * sum(d.horizon for d in ds)
    buf, first = model.replay_buffer, ds[0]
    expected = demos.observations(first)
    for key in ("observation", "achieved_goal", "desired_goal"):
        assert np.allclose(buf.observations[key][0 : 2 * first.horizon : 2, 0], expected[key][:-1], atol=1e-6)
        assert np.allclose(buf.next_observations[key][0 : 2 * first.horizon : 2, 0], expected[key][1:], atol=1e-6)
    assert np.allclose(buf.observations["duration"][0, 0], first.duration)
    assert np.allclose(model.policy.unscale_action(buf.actions[0 : 2 * first.horizon : 2, 0]), first.actions, atol=1e-6)
    assert buf.timeouts[2 * first.horizon - 1, 0] and not buf.timeouts[0, 0]
    env.close()


def test_cloning_fits_sacs_actor_to_the_replayed_demos_and_bc_agents_are_named_from_scratch():
    from tirl_bench.rl import RLPreset, make_agent, parse_agent
    from tirl_bench.rl_demos import add_demos_to_replay, clone_demos
    from tirl_envs import demos
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV, reward_type="dense-grasp")))
    preset = RLPreset(name="t", timesteps=120, critic_burn_in=100, residual_init_std=0.1)
    model = make_agent(preset, env, None, 0, cloned=True)
    assert model.critic_only_until == 160  # a cloned actor is held while the critic learns, as a residual is
    n = add_demos_to_replay(model, env, demos.collect(ENV, "b", 0)[:2], copies=1)
    buf = model.replay_buffer
    obs = {k: torch.as_tensor(v[:n, 0]) for k, v in buf.observations.items()}

    def error():
        with torch.no_grad():
            return float(((model.actor(obs, deterministic=True) - torch.as_tensor(buf.actions[:n, 0])) ** 2).mean())

    before = error()
    clone_demos(model, n, steps=200, seed=0)
    assert error() < 0.1 * before
    assert parse_agent("env+bc") == parse_agent("env") and parse_agent("gail+bc") == parse_agent("gail")
    assert parse_agent("env+bcq") == parse_agent("env")
    with pytest.raises(ValueError, match="'\\+bcq' is for agents from scratch"):
        parse_agent("lambda-rbf/potential+plan+bcq")
    with pytest.raises(ValueError, match="'\\+bc' is for agents from scratch"):
        parse_agent("lambda-rbf/potential+plan+bc")
    with pytest.raises(ValueError, match="need algo='sac'"):
        RLPreset(name="t", algo="ppo", gail=False, agents=("env+bc",)).validate()
    env.close()


def test_the_filtered_cloning_term_pulls_only_where_the_critic_prefers_the_demo():
    from tirl_bench.rl_demos import filtered_bc_loss

    pi = torch.zeros(4, 2, requires_grad=True)
    demo = torch.ones(4, 2)
    q_demo, q_pi = torch.ones(4), torch.tensor([-2.0, -2.0, 2.0, 2.0])
    loss = filtered_bc_loss(pi, demo, q_demo, q_pi, alpha=2.0)  # mean |Q(s, pi)| = 2 -> weight 1
    loss.backward()
    assert float(loss.detach()) == pytest.approx(2 * 2 / 8)  # two states kept, each 2 dims of error 1, mean over 8
    assert torch.all(pi.grad[2:] == 0) and torch.all(pi.grad[:2] < 0)  # only the kept states pull toward 1
    pi.grad = None
    filtered_bc_loss(pi, demo, q_demo - 5.0, q_pi, alpha=2.0).backward()  # the critic prefers pi everywhere
    assert torch.all(pi.grad == 0)


def test_a_bcq_agent_keeps_the_cloning_term_in_every_actor_update():
    from tirl_bench.rl import RLPreset, make_agent
    from tirl_bench.rl_demos import add_demos_to_replay, demo_batch, keep_demo_bc
    from tirl_envs import demos
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV, reward_type="dense-grasp")))
    model = make_agent(RLPreset(name="t", timesteps=200), env, None, 0, cloned=True)
    n = add_demos_to_replay(model, env, demos.collect(ENV, "b", 0)[:2], copies=1)
    calls = []
    handle = keep_demo_bc(model, n, alpha=2.5, seed=0)
    model.actor.optimizer.register_step_pre_hook(lambda *a: calls.append(1))
    model.learn(160)  # learning starts at 100: 60 actor updates
    assert len(calls) == 60
    obs, actions = demo_batch(model, n)
    assert actions.shape == (n, env.action_space.shape[0]) and obs["observation"].shape[0] == n
    handle.remove()
    env.close()


def test_an_rlpd_agent_samples_half_of_every_batch_from_the_demos_through_layer_normed_critics():
    from tirl_bench.rl import RLPreset, make_agent, parse_agent
    from tirl_bench.rl_demos import add_demos_to_replay, layer_norm_critics, mix_demos_into_batches
    from tirl_envs import demos
    from tirl_envs.wrappers import ObserveDuration, RandomTaskReset

    env = ObserveDuration(RandomTaskReset(gym.make(ENV, reward_type="dense-grasp")))
    model = make_agent(RLPreset(name="t", timesteps=200), env, None, 0)
    layer_norm_critics(model)
    for critic in (model.critic, model.critic_target):
        assert sum(isinstance(m, torch.nn.LayerNorm) for m in critic.modules()) == 2 * 2  # 2 hidden layers x 2 Qs
    assert all(torch.equal(a, b) for a, b in zip(model.critic.parameters(), model.critic_target.parameters()))
    critic_params = {id(p) for p in model.critic.parameters()}
    assert {id(p) for g in model.critic.optimizer.param_groups for p in g["params"]} == critic_params
    n = add_demos_to_replay(model, env, demos.collect(ENV, "b", 0)[:2], copies=1)
    mix_demos_into_batches(model, n, fraction=0.5, seed=0)
    demo_durations = set(np.round(model.replay_buffer.observations["duration"][:n, 0, 0], 4))
    only_demos = model.replay_buffer.sample(64)  # no transitions of the agent's own yet
    assert set(np.round(only_demos.observations["duration"][:, 0].numpy(), 4)) <= demo_durations
    before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(160)  # SAC's updates run through the mixed sampler and the new critics
    assert any(not torch.equal(a, b) for a, b in zip(before, model.critic.parameters()))
    buf = model.replay_buffer
    assert buf.pos == n + 160
    marker = buf.rewards.copy()
    buf.rewards[:n] = 7.0  # tag the demos' transitions to count them in a batch
    counts = [int((model.replay_buffer.sample(100).rewards.numpy() == 7.0).sum()) for _ in range(5)]
    buf.rewards[:] = marker
    assert counts == [50] * 5
    with pytest.raises(ValueError, match="fraction must be in"):
        mix_demos_into_batches(model, n, fraction=1.0, seed=0)
    with pytest.raises(ValueError, match="demo_fraction must be in"):
        RLPreset(name="t", demo_fraction=0.0).validate()
    assert parse_agent("env+rlpd") == parse_agent("env")
    with pytest.raises(ValueError, match="need algo='sac'"):
        RLPreset(name="t", algo="ppo", gail=False, agents=("env+rlpd",)).validate()
    env.close()
