"""Goal-exact plans (ours): the learned cost shapes the path and its timing, the plan's last keypoints are the goal.

A λ cost reaches the goal only through its learned minimum, so its plans end a few millimetres to a
centimetre off, more at goals far from the demos'. ``pin_to_goal`` takes a finished plan and

1. solves the IK of the goal keypoints from the plan's last configuration (damped least squares on the
   keypoints through the kinematic model: the smallest joint change that puts them on the goal);
2. spreads that change over the plan by a weight w_t that rises from 0 at the start to 1 at the end, so
   state t moves by w_t times the final correction and the path keeps its shape.

``WEIGHTINGS`` are the candidates of the ``goal_exact`` study (``benchmarks/studies/primitives``):
``progress`` (w_t: the fraction of the plan's keypoint path travelled by step t, so a dwell at the end is
corrected fully and the start not at all), ``linear`` (w_t = t / T) and ``final-quarter`` (0 until 3/4 of
the steps, then linear to 1). The paper's plain plan is ``finish="plain"``.
"""

from __future__ import annotations

import numpy as np
import torch

from tirl_envs import kinematics, robot

FINISHES = ("plain", "goal-exact")
WEIGHTINGS = ("progress", "linear", "final-quarter")
#: The study's choice by its rule (benchmarks/studies/primitives): the only candidate within 5% of the plain
#: plan's speed error on every training set.
DEFAULT_WEIGHTING = "final-quarter"


def check_finish(finish: str) -> str:
    if finish not in FINISHES:
        raise ValueError(f"finish must be one of {FINISHES}, got {finish!r}")
    return finish


def keypoint_ik(
    q: np.ndarray,
    goals: np.ndarray,
    backend: str,
    *,
    iters: int = 30,
    damping: float = 1e-6,
    calibration=None,
    fk=None,
):
    """Joints (B, 7) near q (B, 7) whose keypoints are goals (B, K*3) m: damped least squares from q, within
    the joint limits. The keypoints lie on the held object's axis, so the turn about it stays q's.
    ``calibration`` (``tirl_irl.calibration.Calibration``): through that arm's chain, q as its encoders read.
    ``fk``: another model's keypoints and Jacobians, ``fk(q (B, 7)) -> ((B, K, 3), (B, K, 3, 7))`` in m."""
    off = 0.0 if calibration is None else np.asarray(calibration.joint_offset, dtype=np.float64)
    link = None if calibration is None else calibration.link_change
    arm = robot.arm(backend)
    lo, hi = torch.as_tensor(arm.joint_lower), torch.as_tensor(arm.joint_upper)
    qt = torch.as_tensor(np.array(q, dtype=np.float64) - off)
    g = torch.as_tensor(np.asarray(goals, dtype=np.float64)).reshape(len(qt), -1)
    eye = torch.eye(g.shape[1], dtype=torch.float64)
    for _ in range(iters):
        kp, jac = kinematics.keypoints_and_jacobian(qt, backend, link_change=link) if fk is None else fk(qt)
        err = g - kp.reshape(len(qt), -1)
        if float(err.abs().max()) < 1e-9:
            break
        jac = jac.reshape(len(qt), -1, robot.N_JOINTS)
        step = jac.transpose(1, 2) @ torch.linalg.solve(jac @ jac.transpose(1, 2) + damping * eye, err[..., None])
        qt = torch.clamp(qt + step[..., 0], lo, hi)
    return qt.numpy() + off


def weights(joints: np.ndarray, weighting: str, backend: str) -> np.ndarray:
    """w (B, T+1): 0 at the start, 1 at the end, non-decreasing."""
    B, n = joints.shape[:2]
    T = n - 1
    if weighting == "linear":
        return np.broadcast_to(np.arange(n) / T, (B, n)).copy()
    if weighting == "final-quarter":
        start = 0.75 * T
        return np.broadcast_to(np.clip((np.arange(n) - start) / (T - start), 0.0, 1.0), (B, n)).copy()
    if weighting != "progress":
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    kp = kinematics.keypoints_np(joints, backend)  # (B, T+1, K, 3)
    step = np.linalg.norm(np.diff(kp, axis=1), axis=-1).mean(-1)  # (B, T)
    cum = np.concatenate([np.zeros((B, 1)), np.cumsum(step, axis=1)], axis=1)
    total = cum[:, -1:]
    return np.where(total > 1e-12, cum / np.maximum(total, 1e-12), np.arange(n) / T)


def pin_to_goal(
    joints: np.ndarray,
    goals: np.ndarray,
    backend: str,
    weighting: str = DEFAULT_WEIGHTING,
    calibration=None,
    fk=None,
) -> np.ndarray:
    """The plan (B, T+1, 7) moved so that its last keypoints are goals (B, K*3) m; its start is kept.
    ``calibration``, ``fk``: the goal's IK through that arm's chain or that model (``keypoint_ik``)."""
    joints = np.asarray(joints, dtype=np.float64)
    w = weights(joints, weighting, backend)
    delta = keypoint_ik(joints[:, -1], goals, backend, calibration=calibration, fk=fk) - joints[:, -1]
    arm = robot.arm(backend)
    return np.clip(joints + w[..., None] * delta[:, None, :], arm.joint_lower, arm.joint_upper)
