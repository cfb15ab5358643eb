"""Rotated copies of the training demos (ours): the validation set of ``select_epoch="rotated"``.

The paper's context c has goals within 1 cm of the centre; the test goals lie up to 5 cm away. A cost of
the squared errors that is linear in them (the RBF costs) extrapolates to larger errors exactly; the MLP
costs do not: at a goal 5 cm to the side, the lateral errors along the motion are up to ~25x larger than
any seen in training, and lambda-MLP's plans go astray there (seed 1: 0.54 cm in the 1 cm bin, 11.5 cm in
the 5 cm bin).

Turning a whole demo about the vertical axis of joint 1 (through the base) is exact for the kinematic model:
add the angle to joint 1 at every step and rotate every keypoint about that axis. The copies span the
env's goal range (``MAX_GOAL_OFFSET`` sideways at the demo goals' mean distance from the axis), so that
range comes from the task's specification, not from the test results. Only the model's copies move: no
physics is run, and the demos themselves are unchanged.
"""

from __future__ import annotations

import numpy as np
import torch

from tirl_envs import kinematics
from tirl_irl.data import DemoBatch
from tirl_irl.dynamics import UNITS_PER_METRE


def check_vertical_base_axis(backend: str) -> float:
    """Joint 1 must turn about the world's vertical axis through the origin for the rotation to be exact.
    Returns the axis' direction, +1 (up) or -1 (down)."""
    chain = kinematics.serial_chain(backend)
    axis = chain.fixed[0, :3, :3] @ chain.axes[0]
    origin = chain.fixed[0, :3, 3]
    if not (np.allclose(np.abs(axis), (0, 0, 1), atol=1e-9) and np.allclose(origin[:2], 0, atol=1e-9)):
        raise ValueError(
            f"the {backend!r} arm's first joint does not turn about the vertical axis through the "
            f"origin (axis {axis.round(6).tolist()}, at {origin.round(6).tolist()}); "
            "base rotations would not be exact"
        )
    return float(np.sign(axis[2]))


def rotate_about_base(batch: DemoBatch, angle: float) -> DemoBatch:
    """The demos turned by ``angle`` (rad) about joint 1's axis: joint 1 + angle, keypoints rotated."""
    if batch.joints is None:
        raise ValueError("rotating demos needs their joint positions (DemoBatch.joints)")
    sign = check_vertical_base_axis(batch.backend)
    c, s = np.cos(sign * angle), np.sin(sign * angle)
    kp = batch.keypoints.reshape(*batch.keypoints.shape[:-1], -1, 3)
    x, y = kp[..., 0], kp[..., 1]
    kp = torch.stack([c * x - s * y, s * x + c * y, kp[..., 2]], dim=-1).reshape(batch.keypoints.shape)
    joints, q0 = batch.joints.clone(), batch.q0.clone()
    joints[..., 0] += angle
    q0[:, 0] += angle
    goals = kp[torch.arange(len(batch)), batch.horizons]
    return DemoBatch(kp, batch.mask, batch.horizons, goals, q0, batch.env_id, joints, batch.backend)


def rotation_angles(batch: DemoBatch, max_offset_m: float, per_side: int = 2) -> list[float]:
    """2 * per_side + 1 angles, evenly from -a to a, where a turns the demo goals (on average) sideways by
    ``max_offset_m``."""
    if per_side < 1 or not max_offset_m > 0:
        raise ValueError(f"per_side must be >= 1 and max_offset_m > 0, got {per_side!r}, {max_offset_m!r}")
    goals = batch.goals.double().reshape(len(batch), -1, 3) / UNITS_PER_METRE
    radius = float(goals[..., :2].norm(dim=-1).mean())
    span = max_offset_m / radius
    return [span * k / per_side for k in range(-per_side, per_side + 1)]


def rotated_copies(batch: DemoBatch, max_offset_m: float) -> tuple[DemoBatch, list[float]]:
    """A validation set made from the training demos, and its angles: the 4 rotated copies of
    ``rotation_angles`` without the demos themselves (never trained on)."""
    angles = [a for a in rotation_angles(batch, max_offset_m) if a != 0.0]
    return with_base_rotations(batch, angles), angles


def with_base_rotations(batch: DemoBatch, angles) -> DemoBatch:
    """The demos and their rotated copies, one batch (angle 0 is the demos themselves)."""
    parts = [batch if a == 0 else rotate_about_base(batch, a) for a in angles]  # same horizons and padding
    cat = lambda name: torch.cat([getattr(p, name) for p in parts])
    return DemoBatch(
        cat("keypoints"),
        cat("mask"),
        cat("horizons"),
        cat("goals"),
        cat("q0"),
        batch.env_id,
        cat("joints"),
        batch.backend,
    )
