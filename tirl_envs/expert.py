"""The scripted expert: a kinematic joint plan along the task's waypoints, with an optional time-warp.

The plan is made with IK on the kinematic model (no physics); ``tirl_envs.demos`` executes it in physics.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from tirl_envs import kinematics, obstacles, robot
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
    start_q=None,
    joint_offset=None,
    link_change=None,
    obstacle_xy=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint plan (T+1, 7) and its keypoints (T+1, K, 3) for the task, T = round(duration * control_hz), for
    the backend's arm (the keypoint path is the same on every backend; the joints are each arm's own).

    ``start_q`` (7,): the arm's start when it is not the usual pose (flange down; the ``start_q`` reset option).
    ``joint_offset`` (7,) rad: the privileged expert of the model-mismatch split, which knows the encoders'
    offsets (``perturbations.EncoderOffset``): it plans in the true joints, from the true start ``start_q -
    joint_offset``, and commands (returns) encoder readings; the keypoints returned are the true ones.
    ``link_change`` (7,) m: it also knows the arm's changed links (``perturbations.LinkLength``) and plans
    with that chain. ``obstacle_xy`` (2,) m: a post stands there (``tirl_envs.obstacles``); the carry passes it
    ``obstacles.CLEAR_RADIUS`` from its axis, at the carry's height (``obstacles.around_waypoints``)."""
    arm = robot.arm(backend)
    start_q = arm.start_q if start_q is None else np.asarray(start_q, dtype=np.float64)
    offset_q = np.zeros(robot.N_JOINTS) if joint_offset is None else np.asarray(joint_offset, dtype=np.float64)
    true_start = start_q - offset_q
    task = task_for(env_id)
    hz, _ = check_control_hz(control_hz)
    horizon = horizon_for(check_duration(duration), hz)
    offset = check_goal_offset(goal_offset)
    s = min_jerk(_check_warp(warp, horizon + 1))
    # the demos' own plan, bit for bit
    usual = np.array_equal(start_q, arm.start_q) and joint_offset is None and link_change is None
    start_tip = None if usual else kinematics.keypoints_np(true_start, backend, link_change=link_change)[-1]
    waypoints = task.expert_waypoints(offset, start_tip)
    if obstacle_xy is not None:  # start, around the post, above the target, the target
        around = obstacles.around_waypoints(waypoints[0], waypoints[-2], obstacle_xy)
        waypoints = np.concatenate([around, waypoints[-1:]])
    tips = along_path(waypoints, s)
    flange = tips - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[-1]
    q = kinematics.solve_ik(flange, robot.EE_DOWN, true_start, backend=backend, link_change=link_change)
    q[0] = true_start
    return q + offset_q, kinematics.keypoints_np(q, backend, link_change=link_change)


def lead_for_lag(plan: np.ndarray, lag_s: float, control_hz: float) -> np.ndarray:
    """Commands (T+1, 7) that bring a first-order lag of time constant ``lag_s`` (updated continuously, the
    command held for a control step) to ``plan``'s points at the control steps: u_k = (q_{k+1} - e q_k) / (1 - e)
    with e = exp(-1 / (control_hz lag_s)), so the applied target reaches q_{k+1} at the end of step k."""
    if lag_s <= 0:
        return plan
    e = float(np.exp(-1.0 / (control_hz * lag_s)))
    out = plan.copy()
    out[1:] = (plan[1:] - e * plan[:-1]) / (1.0 - e)
    return out


class ExpertPolicy:
    """The scripted expert as a policy, the ceiling of the test splits: at reset it plans from the episode's
    own start, goal and duration (``expert_plan``). ``privileged=True`` also plans with what the episode's
    model mismatch is (``env.unwrapped.perturbations``): the encoders' offsets, the links' lengths, and
    commands ahead of a servo lag (``lead_for_lag``). ``privileged=False`` plans with the known model, as every method does."""

    def __init__(self, env_id: str, *, privileged: bool = True) -> None:
        self.env_id, self.privileged = env_id, privileged

    def begin(self, env, obs, info) -> None:
        from tirl_envs.rollout import PlanFollower

        u = env.unwrapped
        drawn = u.perturbations if self.privileged else {}
        offset = drawn.get("encoder-offset", {}).get("offset_rad")
        start = u.episode_start_q  # as commanded and read by the encoders
        plan, _ = expert_plan(
            self.env_id,
            u.episode_duration,
            u.episode_goal_offset,
            control_hz=u.control_hz,
            backend=u.backend,
            start_q=start,
            joint_offset=offset,
            link_change=drawn.get("link-length", {}).get("change_m"),
            obstacle_xy=obstacles.observed_post(obs),
        )
        lag = drawn.get("servo-lag", {}).get("time_constant_s", 0.0)
        self._follower = PlanFollower(
            lead_for_lag(plan, lag, u.control_hz), u.max_delta, backend=u.backend, start_q=start
        )

    def __call__(self, obs) -> np.ndarray:
        return self._follower.next_action()
