"""Run one episode of a TIRL env under a joint plan or a policy, recording what the simulator did."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from tirl_envs import robot

Policy = Callable[[dict], np.ndarray]


@dataclass
class Trajectory:
    joint_positions: np.ndarray  # (T+1, 7) rad, measured
    joint_velocities: np.ndarray  # (T+1, 7) rad/s, measured
    keypoints: np.ndarray  # (T+1, K, 3) m, from the simulated object
    actions: np.ndarray  # (T, 7) the policy's actions after clipping: rad, as applied, for the plain env
    final_info: dict
    phases: np.ndarray | None = None  # (T+1,) the env's phase at each state
    successes: np.ndarray | None = None  # (T+1,) info["is_success"] at each state


class PlanFollower:
    """A policy that tracks a joint plan (T+1, 7) open loop: each action moves the commanded target to the
    next plan point, clipped to the action box, so clipping never accumulates drift."""

    def __init__(self, plan: np.ndarray, max_delta: float, *, backend: str = "pybullet", start_q=None) -> None:
        plan = np.asarray(plan, dtype=np.float64)
        if plan.ndim != 2 or plan.shape[1] != robot.N_JOINTS or len(plan) < 2:
            raise ValueError(f"joint plan must have shape (T+1, {robot.N_JOINTS}) with T >= 1, got {plan.shape}")
        if not np.all(np.isfinite(plan)):
            raise ValueError("joint plan contains NaN or inf")
        self.arm = robot.arm(backend)
        start = self.arm.start_q if start_q is None else np.asarray(start_q, dtype=np.float64)
        if np.abs(plan[0] - start).max() > 1e-3:
            where = (
                f"the {backend} arm's START_Q (robot.arm({backend!r}).start_q)"
                if start_q is None
                else "the episode's start_q"
            )
            raise ValueError(
                f"joint plan must start at {where}, the env's start configuration; max difference is "
                f"{np.abs(plan[0] - start).max():.4f} rad"
            )
        self.plan, self.max_delta = plan, max_delta
        self._cmd = start.copy()
        self._t = 0

    def __call__(self, obs: dict) -> np.ndarray:
        return self.next_action()

    def next_action(self, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """The delta to the next plan point plus ``offset`` (rad), clipped to the action box; the plan's last
        point is held once it is reached. Tracks the commanded target, as the env does."""
        target = self.plan[min(self._t + 1, len(self.plan) - 1)]
        a = np.clip(target - self._cmd + offset, -self.max_delta, self.max_delta)
        self._cmd = self.arm.clamp(self._cmd + a)
        self._t += 1
        return a


def run_episode(env, policy: Policy, *, seed: int | None = None, options: dict | None = None) -> Trajectory:
    """Reset ``env`` and run ``policy`` to the end. A policy with ``begin(env, obs, info)`` (a closed-loop
    controller) is told of the episode first."""
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "begin"):
        policy.begin(env, obs, info)
    # actions are clipped to the joint-speed limit, or to a wrapper's own action space (e.g. a residual one)
    if env.action_space == env.unwrapped.action_space:
        low, high = -env.unwrapped.max_delta, env.unwrapped.max_delta
    else:
        low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    qs, qds, kps, acts = [info["joint_positions"]], [info["joint_velocities"]], [info["keypoints"]], []
    phases, successes = [info["phase"]], [info["is_success"]]
    done = False
    while not done:
        a = np.clip(np.asarray(policy(obs), dtype=np.float64), low, high)
        obs, _, terminated, truncated, info = env.step(a)
        done = terminated or truncated
        acts.append(a)
        qs.append(info["joint_positions"])
        qds.append(info["joint_velocities"])
        kps.append(info["keypoints"])
        phases.append(info["phase"])
        successes.append(info["is_success"])
    return Trajectory(
        np.array(qs), np.array(qds), np.array(kps), np.array(acts), info, np.array(phases), np.array(successes)
    )
