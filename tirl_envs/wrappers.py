"""Wrappers around the TIRL envs."""
from __future__ import annotations

import gymnasium as gym

from tirl_envs.envs.base import MAX_GOAL_OFFSET, check_duration
from tirl_envs.tasks import goal_in_disc


class RandomTaskReset(gym.Wrapper):
    """Each reset samples a duration uniformly in ``durations`` (s) and a goal uniformly in a disc of
    ``goal_radius`` (m), from the env's own seeded generator; explicit reset options still win.
    Trains one agent across speeds."""

    def __init__(self, env: gym.Env, *, durations: tuple[float, float] = (2.0, 6.0), goal_radius: float = 0.01):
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
