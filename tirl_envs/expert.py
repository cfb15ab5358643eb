"""The scripted expert: a kinematic joint plan along the task's waypoints, with an optional time-warp.

The plan is made with IK on the kinematic model (no physics); ``tirl_envs.demos`` executes it in physics.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from tirl_envs import kinematics, robot
from tirl_envs.envs.base import check_control_hz, check_duration, check_goal_offset, horizon_for
from tirl_envs.tasks import task_for

Warp = Callable[[np.ndarray], np.ndarray]


def power_warp(gamma: float) -> Warp:
    """u -> u**gamma: gamma < 1 starts fast and ends slow, gamma > 1 the reverse."""
    if not (np.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be a positive finite number, got {gamma!r}")
    return lambda u: np.asarray(u, dtype=np.float64) ** gamma


def _check_warp(warp: Warp | None, n: int) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    if warp is None:
        return u
    w = np.asarray(warp(u), dtype=np.float64)
    if w.shape != u.shape or not np.all(np.isfinite(w)):
        raise ValueError("warp must map an array of times in [0, 1] to finite values of the same shape")
    if abs(w[0]) > 1e-9 or abs(w[-1] - 1) > 1e-9 or np.any(np.diff(w) < -1e-12):
        raise ValueError("warp must be monotone non-decreasing with warp(0) = 0 and warp(1) = 1")
    return w


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0 -> 1 with zero velocity and acceleration at both ends."""
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def along_path(waypoints: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (N, 3) at arc-length fractions s (N,) of the polyline through waypoints (M, 3)."""
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    return np.stack([np.interp(s, cum, waypoints[:, k]) for k in range(3)], axis=1)


def expert_plan(
    env_id: str,
    duration: float,
    goal_offset=(0.0, 0.0),
    warp: Warp | None = None,
    control_hz: float = robot.CONTROL_HZ,
    backend: str = "pybullet",
) -> tuple[np.ndarray, np.ndarray]:
    """Joint plan (T+1, 7) and its keypoints (T+1, K, 3) for the task, T = round(duration * control_hz), for
    the backend's arm (the keypoint path is the same on every backend; the joints are each arm's own)."""
    start_q = robot.arm(backend).start_q
    task = task_for(env_id)
    hz, _ = check_control_hz(control_hz)
    horizon = horizon_for(check_duration(duration), hz)
    offset = check_goal_offset(goal_offset)
    s = min_jerk(_check_warp(warp, horizon + 1))
    tips = along_path(task.expert_waypoints(offset), s)
    flange = tips - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[-1]
    q = kinematics.solve_ik(flange, robot.EE_DOWN, start_q, backend=backend)
    q[0] = start_q
    return q, kinematics.keypoints_np(q, backend)
