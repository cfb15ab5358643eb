"""Learned costs as rewards: r_t = -C_phi(lambda x_t, z_t, g), for Gymnasium and Stable-Baselines3.

How time and goal travel in the observation (the TIRL envs' Dict observation, metres):

* ``achieved_goal`` (K*3) is z_t, ``desired_goal`` (K*3) is g; the cost sees both in cm.
* ``observation[..., -1]`` is the phase t / T. A time-invariant cost needs only that:
  lambda * x = |tau_base| / T * t = |tau_base| * phase. The ``rbf`` and ``dtw-rbf`` baselines use the
  absolute step x = t = phase * T, so they also need the horizon T (``info["horizon"]``).

The reward of a transition (s_t, a_t, s_{t+1}) is the negative per-step cost of s_{t+1}, the state the
action led to (as in training, where steps 1..T are costed). Rewards are computed without gradients.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tirl_irl.costs import Cost
from tirl_irl.dynamics import UNITS_PER_METRE


class CostRewardFn:
    """``(obs, action, next_obs, done, horizons=None) -> rewards (N,)`` for batched Dict observations.

    obs / next_obs: dicts of arrays with a leading batch dimension N; only ``next_obs`` is used.
    horizons (N,) is required for costs that use the absolute step (``rbf``, ``dtw-rbf``).
    """

    def __init__(self, cost: Cost) -> None:
        self.cost = cost.eval()
        self.dtype = next(cost.parameters()).dtype

    def time_input(self, phase: np.ndarray, horizons: np.ndarray | None) -> np.ndarray:
        if self.cost.uses_lambda:
            return self.cost.base_horizon * phase
        if horizons is None:
            raise ValueError(f"the {self.cost.name!r} cost uses the absolute step index; pass horizons (N,)")
        return np.round(phase * np.asarray(horizons, dtype=np.float64))

    def __call__(self, obs: Any, action: Any, next_obs: dict, done: Any, horizons=None) -> np.ndarray:
        z = np.asarray(next_obs["achieved_goal"], dtype=np.float64)
        g = np.asarray(next_obs["desired_goal"], dtype=np.float64)
        phase = np.asarray(next_obs["observation"], dtype=np.float64)[..., -1]
        if z.ndim != 2 or z.shape[1] != self.cost.keypoint_dim or g.shape != z.shape:
            raise ValueError(f"expected batched keypoints (N, {self.cost.keypoint_dim}) in achieved_goal and "
                             f"desired_goal, got {z.shape} and {g.shape}")
        x = self.time_input(phase, horizons)
        with torch.no_grad():
            c = self.cost(torch.as_tensor(x[:, None], dtype=self.dtype),
                          torch.as_tensor(UNITS_PER_METRE * z[:, None], dtype=self.dtype),
                          torch.as_tensor(UNITS_PER_METRE * g, dtype=self.dtype),
                          torch.ones(len(z), 1, dtype=self.dtype))
        return -c[:, 0].double().numpy()


def check_fits(cost: Cost, observation_space: gym.spaces.Space, env_id: str | None, *, force: bool) -> None:
    """Refuse a cost whose keypoint size or env does not match (env id check skipped with force=True)."""
    if not isinstance(observation_space, gym.spaces.Dict) or "achieved_goal" not in observation_space.spaces:
        raise ValueError("LearnedCostReward needs a goal-env Dict observation with 'achieved_goal', "
                         "'desired_goal' and 'observation' (phase last), as the TIRL envs have")
    k = observation_space["achieved_goal"].shape[0]
    if k != cost.keypoint_dim:
        raise ValueError(f"the cost expects {cost.keypoint_dim} keypoint numbers but the env's achieved_goal has {k}")
    if not force and cost.env_id is not None and env_id is not None and cost.env_id != env_id:
        raise ValueError(f"the cost was trained on {cost.env_id!r} but the env is {env_id!r}; "
                         "pass force=True to use it anyway")


class LearnedCostReward(gym.Wrapper):
    """Replace the env's reward with -C_phi; the env's own reward is kept in ``info["original_env_rew"]``.

    lambda follows the wrapped env's current horizon, so it is right at any ``duration`` from
    ``gym.make`` and after ``reset(options={"duration": ...})``.
    """

    def __init__(self, env: gym.Env, cost: Cost, *, force: bool = False) -> None:
        super().__init__(env)
        spec_id = env.spec.id if env.spec is not None else None
        check_fits(cost, env.observation_space, spec_id, force=force)
        self.reward_fn = CostRewardFn(cost)

    def step(self, action):
        obs, rew, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["original_env_rew"] = rew
        batched = {k: np.asarray(v)[None] for k, v in obs.items()}
        learned = self.reward_fn(None, action, batched, terminated or truncated,
                                 horizons=np.array([info["horizon"]]))[0]
        return obs, float(learned), terminated, truncated, info


try:
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
except ImportError:  # the rl extra is not installed
    VecEnvWrapper = object  # type: ignore[misc,assignment]


class LearnedCostVecReward(VecEnvWrapper):
    """SB3 VecEnv wrapper: all sub-envs' rewards in one batched no-grad call.

    On auto-reset the reward is computed from ``info["terminal_observation"]`` (the state the last action
    reached), not from the first observation of the next episode.
    """

    def __init__(self, venv: "VecEnv", cost: Cost, *, force: bool = False) -> None:
        if VecEnvWrapper is object:
            raise ImportError("LearnedCostVecReward needs stable-baselines3 (pip install 'tirl[rl]')")
        super().__init__(venv)
        env_ids = venv.get_attr("spec")
        check_fits(cost, venv.observation_space, env_ids[0].id if env_ids[0] is not None else None, force=force)
        self.reward_fn = CostRewardFn(cost)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rews, dones, infos = self.venv.step_wait()
        next_obs = {k: np.array(v, copy=True) for k, v in obs.items()}
        for i, done in enumerate(dones):
            if done and "terminal_observation" in infos[i]:
                for k in next_obs:
                    next_obs[k][i] = infos[i]["terminal_observation"][k]
        horizons = np.array([info["horizon"] for info in infos])
        learned = self.reward_fn(None, None, next_obs, dones, horizons=horizons).astype(np.float32)
        for i, info in enumerate(infos):
            info["original_env_rew"] = float(rews[i])
        return obs, learned, dones, infos
