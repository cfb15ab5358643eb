"""Naive movers: plans that know the goal but no strategy. They are the floor rows of every leaderboard table.

* ``cartesian-line``: the held object's tip along the straight line from its start to the target
  (minimum-jerk progress, IK at every step, the flange kept pointing down);
* ``joint-line``: minimum-jerk interpolation in joint space from the arm's start configuration to the goal's IK
  solution (the expert's final configuration).

Both reach the goal in the kinematic model; the task geometry is what makes them fail in physics.
"""

from __future__ import annotations

import numpy as np

from tirl_envs import kinematics, robot
from tirl_envs.envs.base import check_control_hz, check_duration, check_goal_offset, horizon_for
from tirl_envs.expert import along_path, expert_plan, min_jerk
from tirl_envs.tasks import task_for

NAIVE_MOVERS = ("cartesian-line", "joint-line")


def naive_plan(
    env_id: str,
    mover: str,
    duration: float,
    goal_offset=(0.0, 0.0),
    control_hz: float = robot.CONTROL_HZ,
    backend: str = "pybullet",
    start_q=None,
) -> np.ndarray:
    """Joint plan (T+1, 7) of a naive mover for the backend's arm, T = round(duration * control_hz), from
    ``start_q`` (default: the arm's start pose)."""
    if mover not in NAIVE_MOVERS:
        raise ValueError(f"unknown naive mover {mover!r}; known: {', '.join(NAIVE_MOVERS)}")
    task = task_for(env_id)
    hz, _ = check_control_hz(control_hz)
    T = horizon_for(check_duration(duration), hz)
    offset = check_goal_offset(goal_offset)
    s = min_jerk(np.linspace(0.0, 1.0, T + 1))
    usual = start_q is None
    start_q = robot.arm(backend).start_q if usual else np.asarray(start_q, dtype=np.float64)
    if mover == "joint-line":
        q_goal = expert_plan(env_id, duration, offset, control_hz=hz, backend=backend)[0][-1]
        return start_q + s[:, None] * (q_goal - start_q)
    start_tip = None if usual else kinematics.keypoints_np(start_q, backend)[-1]
    tips = along_path(task.expert_waypoints(offset, start_tip)[[0, -1]], s)
    q = kinematics.solve_ik(tips - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[-1], robot.EE_DOWN, start_q, backend=backend)
    q[0] = start_q
    return q
