"""Learned costs as rewards: r_t = -C_phi(lambda x_t, z_t, g), for Gymnasium and Stable-Baselines3.

How time and goal travel in the observation (the TIRL envs' Dict observation, metres):

* ``achieved_goal`` (K*3) is z_t, ``desired_goal`` (K*3) is g; the cost sees both in cm.
* ``observation[..., -1]`` is the phase t / T. A time-invariant cost needs only that:
  lambda * x = |tau_base| / T * t = |tau_base| * phase. The ``rbf`` and ``dtw-rbf`` baselines use the
  absolute step x = t = phase * T, so they also need the horizon T (``info["horizon"]``).

In the ``raw`` mode the reward of a transition (s_t, a_t, s_{t+1}) is the negative per-step cost of
s_{t+1}, the state the action led to (as in training, where steps 1..T are costed). The ``potential`` mode
shapes the env's own reward with Φ = −C (see ``REWARD_MODES``). Rewards are computed without gradients:
this is the predict path; the differentiable path is the cost itself (``Cost.__call__``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tirl_envs import same_task
from tirl_envs.envs.base import info_column
from tirl_irl.costs import Cost
from tirl_irl.dynamics import UNITS_PER_METRE

#: ``raw``: r = −C_φ(λx_{t+1}, z_{t+1}, g), the cost itself; unbounded, and an agent can exploit it (44% of
#: RBF weights are negative). ``potential``: r = r_task + γ Φ(s_{t+1}) − Φ(s_t) with Φ = −scale·C_φ(λx, z, g)
#: and Φ = 0 after the episode's last step, potential-based shaping (Ng et al., 1999) on top of the env's own
#: reward (its ``reward_type``): the shaped return is the task return minus Φ(s_0), so the optimal policy
#: is the task's, whatever the cost; ``potential_scale_from_demos`` puts Φ on the task reward's scale.
#: ``tracking``: r = −mean keypoint distance (m) of z_{t+1} to the cost's own plan for the episode's
#: duration and goal at step t+1 (planned at reset); bounded above by 0, largest on the plan. It needs the episode's plan, so only ``LearnedCostReward`` has it, and it cannot recompute
#: rewards for relabelled goals (use ``raw`` or ``potential`` with HER).
REWARD_MODES = ("raw", "potential", "tracking")


class CostRewardFn:
    """``(obs, action, next_obs, done, horizons=None, task_reward=None) -> rewards (N,)`` for batched Dict
    observations (leading dimension N).

    ``raw`` uses ``next_obs`` only; ``potential`` also ``obs``, ``done`` (N,) and the env's ``task_reward``
    (N,). ``horizons`` (N,) is required for costs that use the absolute step (``rbf``, ``dtw-rbf``).
    """

    def __init__(self, cost: Cost, *, mode: str = "raw", gamma: float = 0.99, potential_scale: float = 1.0) -> None:
        if mode not in REWARD_MODES:
            raise ValueError(f"reward mode must be one of {list(REWARD_MODES)}, got {mode!r}")
        if not 0 < gamma <= 1 or not potential_scale > 0:
            raise ValueError(f"gamma must be in (0, 1] and potential_scale > 0, got {gamma!r}, {potential_scale!r}")
        self.cost = cost.eval()
        self.dtype = next(cost.parameters()).dtype
        self.mode, self.gamma, self.potential_scale = mode, float(gamma), float(potential_scale)

    def time_input(self, phase: np.ndarray, horizons: np.ndarray | None) -> np.ndarray:
        if self.cost.uses_lambda:
            return self.cost.base_horizon * phase
        if horizons is None:
            raise ValueError(f"the {self.cost.name!r} cost uses the absolute step index; pass horizons (N,)")
        return np.round(phase * np.asarray(horizons, dtype=np.float64))

    def costs(self, achieved: np.ndarray, desired: np.ndarray, phase: np.ndarray, horizons=None) -> np.ndarray:
        """C_φ (N,) of keypoints (N, K*3) in metres at phases (N,), without gradients."""
        z = np.asarray(achieved, dtype=np.float64)
        g = np.asarray(desired, dtype=np.float64)
        if z.ndim != 2 or z.shape[1] != self.cost.keypoint_dim or g.shape != z.shape:
            raise ValueError(
                f"expected batched keypoints (N, {self.cost.keypoint_dim}) in achieved_goal and "
                f"desired_goal, got {z.shape} and {g.shape}"
            )
        x = self.time_input(np.asarray(phase, dtype=np.float64).reshape(len(z)), horizons)
        with torch.no_grad():
            c = self.cost(
                torch.as_tensor(x[:, None], dtype=self.dtype),
                torch.as_tensor(UNITS_PER_METRE * z[:, None], dtype=self.dtype),
                torch.as_tensor(UNITS_PER_METRE * g, dtype=self.dtype),
                torch.ones(len(z), 1, dtype=self.dtype),
            )
        return c[:, 0].double().numpy()

    def shaped(self, task_reward, c_prev, c_next, done) -> np.ndarray:
        """r_task + γ Φ(s') − Φ(s), Φ = −scale·C, Φ(s') = 0 at the end of an episode."""
        phi_next = np.where(np.asarray(done, dtype=bool), 0.0, -self.potential_scale * c_next)
        return np.asarray(task_reward, dtype=np.float64) + self.gamma * phi_next + self.potential_scale * c_prev

    def __call__(self, obs: Any, action: Any, next_obs: dict, done: Any, horizons=None, task_reward=None) -> np.ndarray:
        if self.mode == "tracking":
            raise ValueError("the tracking mode needs each episode's plan; use LearnedCostReward (one env)")
        c_next = self.costs(
            next_obs["achieved_goal"],
            next_obs["desired_goal"],
            np.asarray(next_obs["observation"], dtype=np.float64)[..., -1],
            horizons,
        )
        if self.mode == "raw":
            return -c_next
        if task_reward is None or obs is None:
            raise ValueError("the potential mode needs obs (the states before the step) and the env's task_reward")
        c_prev = self.costs(
            obs["achieved_goal"],
            obs["desired_goal"],
            np.asarray(obs["observation"], dtype=np.float64)[..., -1],
            horizons,
        )
        return self.shaped(task_reward, c_prev, c_next, done)


def potential_scale_from_demos(cost: Cost, demos) -> float:
    """A ``potential_scale`` that gives Φ = −scale·C a unit range along the training demos: 1 / the mean over
    demos of (max_t C − min_t C). The cost's units are arbitrary (cm² for ours), so this puts the shaping terms
    on the scale of a task reward of order 1, from the training demos only."""
    fn = CostRewardFn(cost)
    spans = []
    for d in demos:
        z = d.keypoints.reshape(len(d.keypoints), -1)
        steps = np.arange(len(z))
        c = fn.costs(z, np.repeat(d.goal.reshape(1, -1), len(z), 0), steps / d.horizon, np.full(len(z), d.horizon))
        spans.append(c.max() - c.min())
    if not spans or not np.isfinite(np.mean(spans)) or np.mean(spans) <= 0:
        raise ValueError("the cost is constant (or not finite) along the demos: no potential scale follows from them")
    return float(1.0 / np.mean(spans))


def check_fits(cost: Cost, observation_space: gym.spaces.Space, env_id: str | None, *, force: bool) -> None:
    """Refuse a cost whose keypoint size or env does not match (env id check skipped with force=True)."""
    if not isinstance(observation_space, gym.spaces.Dict) or "achieved_goal" not in observation_space.spaces:
        raise ValueError(
            "LearnedCostReward needs a goal-env Dict observation with 'achieved_goal', "
            "'desired_goal' and 'observation' (phase last), as the TIRL envs have"
        )
    k = observation_space["achieved_goal"].shape[0]
    if k != cost.keypoint_dim:
        raise ValueError(f"the cost expects {cost.keypoint_dim} keypoint numbers but the env's achieved_goal has {k}")
    if not force and cost.env_id is not None and env_id is not None and not same_task(cost.env_id, env_id):
        raise ValueError(
            f"the cost was trained on {cost.env_id!r} but the env is {env_id!r}; pass force=True to use it anyway"
        )


class LearnedCostReward(gym.Wrapper):
    """Replace the env's reward with a learned one (``mode``: see ``REWARD_MODES``); the env's own reward is
    kept in ``info["original_env_rew"]``.

    λ follows the wrapped env's current horizon, so it is right at any ``duration`` and after
    ``reset(options={"duration": ...})``. ``compute_reward(achieved_goal, desired_goal, info)`` gives the same
    reward for any (relabelled) goals, batched, from ``info``'s ``phase`` and ``horizon`` (and, for
    ``potential``, the ``previous_achieved_goal``/``previous_phase`` this wrapper adds to every info and the
    env's own ``compute_reward``): SB3's ``HerReplayBuffer`` calls it, so relabelled transitions get the
    learned reward too. The step reward is that function's value, exactly.
    """

    def __init__(
        self,
        env: gym.Env,
        cost: Cost,
        *,
        mode: str = "raw",
        gamma: float = 0.99,
        potential_scale: float = 1.0,
        force: bool = False,
    ) -> None:
        super().__init__(env)
        spec_id = env.spec.id if env.spec is not None else None
        check_fits(cost, env.observation_space, spec_id, force=force)
        self.reward_fn = CostRewardFn(cost, mode=mode, gamma=gamma, potential_scale=potential_scale)
        self._previous = None
        self._plan = None  # tracking: the cost's plan (T+1, K*3) m for the running episode, and its goal

    def _remember(self, obs) -> None:
        self._previous = (np.asarray(obs["achieved_goal"]).copy(), float(np.asarray(obs["observation"])[-1]))

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._remember(obs)
        if self.reward_fn.mode == "tracking":
            from tirl_irl.plan import plan

            base = self.env.unwrapped
            p = plan(
                self.reward_fn.cost,
                goal=base.desired_keypoints[None],
                duration=base.episode_duration,
                control_hz=base.control_hz,
                backend=base.backend,
            )
            self._plan = (p.keypoints[0].reshape(len(p.keypoints[0]), -1), np.asarray(obs["desired_goal"]).copy())
        return obs, info

    @property
    def episode_plan_keypoints(self) -> np.ndarray | None:
        """Tracking mode: the keypoints (T+1, K*3) in m the running episode's reward tracks."""
        return None if self._plan is None else self._plan[0].copy()

    def step(self, action):
        if self._previous is None:
            raise RuntimeError("step() called before reset()")
        obs, rew, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["original_env_rew"] = rew
        info["previous_achieved_goal"], info["previous_phase"] = self._previous
        learned = self.compute_reward(
            np.asarray(obs["achieved_goal"])[None], np.asarray(obs["desired_goal"])[None], [info]
        )[0]
        self._remember(obs)
        return obs, float(learned), terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """The learned reward (N,) for goals (N, K*3) (or one goal (K*3,), giving a scalar array)."""
        single = np.ndim(achieved_goal) == 1
        z = np.atleast_2d(np.asarray(achieved_goal, dtype=np.float64))
        g = np.atleast_2d(np.asarray(desired_goal, dtype=np.float64))
        infos = [info] if single and isinstance(info, dict) else info
        n = len(z)
        # the phase as the observation carries it (float32), so batched and per-step rewards agree
        phase = info_column(infos, "phase", n).astype(np.float32).astype(np.float64)
        horizons = info_column(infos, "horizon", n)
        if self.reward_fn.mode == "tracking":
            return self._tracking(z, g, phase, horizons, single)
        c_next = self.reward_fn.costs(z, g, phase, horizons)
        if self.reward_fn.mode == "raw":
            out = -c_next
        else:
            prev = info_column(infos, "previous_achieved_goal", n)
            prev_phase = info_column(infos, "previous_phase", n)
            c_prev = self.reward_fn.costs(prev, g, prev_phase, horizons)
            task = np.asarray(self.env.get_wrapper_attr("compute_reward")(z, g, infos), dtype=np.float64)
            out = self.reward_fn.shaped(task.reshape(n), c_prev, c_next, phase >= 1.0)
        return out[0] if single else out

    def _tracking(self, z, g, phase, horizons, single):
        from tirl_envs.tasks import keypoint_distance

        if self._plan is None:
            raise RuntimeError("the tracking reward needs reset() first (it plans the episode there)")
        keypoints, goal = self._plan
        if not np.allclose(g, goal, atol=1e-6):
            raise ValueError(
                "the tracking reward follows the plan for the episode's own goal; it cannot score "
                "relabelled goals (use mode='raw' or 'potential' with HER)"
            )
        steps = np.rint(phase * horizons).astype(int)
        if np.any(steps < 0) or np.any(steps >= len(keypoints)) or np.any(horizons != len(keypoints) - 1):
            raise ValueError("the tracking reward scores steps of the running episode only")
        out = -keypoint_distance(z, keypoints[steps])
        return out[0] if single else out


try:
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
except ImportError:  # the rl extra is not installed
    VecEnvWrapper = object  # type: ignore[misc,assignment]


class LearnedCostVecReward(VecEnvWrapper):
    """SB3 VecEnv wrapper: all sub-envs' learned rewards in one batched no-grad call (``mode``: see
    ``REWARD_MODES``).

    On auto-reset the reward is computed from ``info["terminal_observation"]`` (the state the last action
    reached), not from the first observation of the next episode. The env's rewards stay in
    ``info["original_env_rew"]``.
    """

    def __init__(
        self,
        venv: "VecEnv",
        cost: Cost,
        *,
        mode: str = "raw",
        gamma: float = 0.99,
        potential_scale: float = 1.0,
        force: bool = False,
    ) -> None:
        if VecEnvWrapper is object:
            raise ImportError("LearnedCostVecReward needs stable-baselines3 (pip install -e '.[rl]')")
        if mode == "tracking":
            raise ValueError("the tracking mode needs each episode's plan: wrap each env in LearnedCostReward")
        super().__init__(venv)
        env_ids = venv.get_attr("spec")
        check_fits(cost, venv.observation_space, env_ids[0].id if env_ids[0] is not None else None, force=force)
        self.reward_fn = CostRewardFn(cost, mode=mode, gamma=gamma, potential_scale=potential_scale)
        self._last_obs = None

    def reset(self):
        obs = self.venv.reset()
        self._last_obs = {k: np.array(v, copy=True) for k, v in obs.items()}
        return obs

    def step_wait(self):
        obs, rews, dones, infos = self.venv.step_wait()
        next_obs = {k: np.array(v, copy=True) for k, v in obs.items()}
        for i, done in enumerate(dones):
            if done and "terminal_observation" in infos[i]:
                for k in next_obs:
                    next_obs[k][i] = infos[i]["terminal_observation"][k]
        horizons = np.array([info["horizon"] for info in infos])
        learned = self.reward_fn(self._last_obs, None, next_obs, dones, horizons=horizons, task_reward=rews).astype(
            np.float32
        )
        self._last_obs = {k: np.array(v, copy=True) for k, v in obs.items()}
        for i, info in enumerate(infos):
            info["original_env_rew"] = float(rews[i])
        return obs, learned, dones, infos
