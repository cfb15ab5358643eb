"""Wrappers around the TIRL envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tirl_envs.envs.base import DURATION_RANGE, MAX_GOAL_OFFSET, check_duration
from tirl_envs.tasks import goal_in_disc


class RandomTaskReset(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Each reset samples a duration uniformly in ``durations`` (s) and a goal uniformly in a disc of
    ``goal_radius`` (m), from the env's own seeded generator; explicit reset options still win.
    Trains one agent across speeds."""

    def __init__(self, env: gym.Env, *, durations: tuple[float, float] = (2.0, 6.0), goal_radius: float = 0.01):
        gym.utils.RecordConstructorArgs.__init__(self, durations=durations, goal_radius=goal_radius)
        super().__init__(env)
        lo, hi = (check_duration(d) for d in durations)
        if lo > hi:
            raise ValueError(f"durations must be (low, high) with low <= high, got {durations}")
        if not 0 <= goal_radius <= MAX_GOAL_OFFSET:
            raise ValueError(f"goal_radius must be in [0, {MAX_GOAL_OFFSET}] m, got {goal_radius}")
        self.durations, self.goal_radius = (lo, hi), goal_radius

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.env.reset(seed=seed)  # seed the generator before drawing from it
        rng = self.env.unwrapped.np_random
        offset = goal_in_disc(rng, self.goal_radius)
        drawn = {"duration": float(rng.uniform(*self.durations)), "goal_offset": tuple(float(v) for v in offset)}
        return self.env.reset(options={**drawn, **(options or {})})


class ObserveDuration(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Adds ``obs["duration"]`` (1,) float32, the commanded episode duration in seconds.

    A Markov policy that sees only the phase t/T cannot know how fast to move (at phase 0 every duration
    looks the same); with the commanded duration one agent can follow any commanded speed. The other keys,
    and so every reward's inputs, are unchanged. Put it outside ``RandomTaskReset`` or pass durations in
    ``reset(options=...)``: it reads the duration of the episode that is running."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or "duration" in space.spaces:
            raise ValueError("ObserveDuration needs a TIRL env's Dict observation without a 'duration' key")
        lo, hi = DURATION_RANGE
        self.observation_space = gym.spaces.Dict(
            {**space.spaces, "duration": gym.spaces.Box(np.float32(lo), np.float32(hi), shape=(1,), dtype=np.float32)}
        )

    def observation(self, observation: dict) -> dict:
        return {**observation, "duration": np.array([self.env.unwrapped.episode_duration], dtype=np.float32)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The wrapped env's (or reward wrapper's) ``compute_reward``: the duration is not a reward input."""
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)


class EndAtHorizon(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reports the end of an episode at its horizon as ``terminated`` rather than ``truncated``.

    The TIRL envs truncate at their horizon, Gymnasium's convention for a time limit that is not part of the
    task, and off-policy learners then bootstrap past it. Here the horizon *is* part of the task: success is
    judged at the horizon and the phase t/T is observed, so the state at the horizon is terminal and its value
    should not be bootstrapped (Pardo et al., "Time Limits in Reinforcement Learning", ICML 2018). Wrap for
    agents that see the phase; rewards, observations and ``info`` are unchanged."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if truncated and info.get("phase", 0.0) >= 1.0:
            terminated, truncated = True, False
        return obs, reward, terminated, truncated, info


class EndOnGraspLoss(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Ends an episode as ``terminated`` at the first step whose ``info["grasp_intact"]`` is False.

    In the TIRL envs a lost grasp is final: the object is then a free body and is never grasped again, and
    success with the grasp held is out of reach. Terminating there tells an off-policy learner that nothing
    follows, instead of leaving its critic to bootstrap a value for states that cannot succeed. Meant for
    rewards that are >= 0 (``reward_type="staged"``): under a reward that is negative at every step
    (``dense``, ``dense-grasp``, ``sparse``) ending early is worth more than going on, which rewards dropping
    the object. Rewards and observations are unchanged; ``info`` gains ``"ended_on_grasp_loss": True`` at the
    step it ends."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "grasp_intact" not in info:
            raise KeyError("EndOnGraspLoss needs info['grasp_intact'] from the env's step (the TIRL envs give it)")
        if not info["grasp_intact"] and not terminated:
            terminated, truncated = True, False
            info = {**info, "ended_on_grasp_loss": True}
        return obs, reward, terminated, truncated, info


class Perturbed(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Every reset gets these perturbations (``tirl_envs.perturbations`` objects or names), unless its
    options name their own; drawn from the reset's seed, so the same seed gives the same perturbation.
    ``one_of=True``: each reset gets one of them, or none, chosen uniformly (for training under a mix)."""

    def __init__(self, env: gym.Env, perturbations, *, one_of: bool = False):
        from tirl_envs.perturbations import parse

        gym.utils.RecordConstructorArgs.__init__(self, perturbations=perturbations, one_of=one_of)
        super().__init__(env)
        self.perturbations, self.one_of = parse(perturbations), bool(one_of)
        self._choice = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._choice = np.random.default_rng([seed, 17])
        chosen = self.perturbations
        if self.one_of:
            k = int(self._choice.integers(len(chosen) + 1))
            chosen = chosen[k : k + 1]  # k == len: none
        return self.env.reset(seed=seed, options={"perturbations": chosen, **(options or {})})
