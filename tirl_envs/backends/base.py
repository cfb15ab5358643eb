"""The small interface between a TIRL env and its physics engine.

A backend owns one physics world: its arm (``robot.arm(backend)``), static boxes, and a held object attached to
the flange with a force-bounded grasp. Tasks, success checks and the expert do not depend on the backend.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from tirl_envs.tasks import Box


@dataclass(frozen=True)
class Compliance:
    """How the arm and the grasp yield to contact.

    ``joint_position_gain``: the joint position servo's gain (PyBullet's ``positionGain``; its default is 0.1,
    stiff); ``joint_max_force``: its torque bound (N m) (both PyBullet only: MuJoCo's servos use the iiwa's own
    torque limits, see ``mujoco_backend``); ``grasp_max_force``: the grasp's force bound (N) across the held
    object's axis and on its rotation (N m); ``grasp_axial_max_force``: the bound along the axis (None: the
    same); ``grasp_slip_limit``: how far (m) the object may slide in the grasp before it is let go.
    """
    joint_position_gain: float
    joint_max_force: float
    grasp_max_force: float
    grasp_slip_limit: float
    grasp_axial_max_force: float | None = None

    @property
    def axial_force(self) -> float:
        return self.grasp_max_force if self.grasp_axial_max_force is None else self.grasp_axial_max_force


#: The first build: a stiff servo that pushes on until the grasp (30 N) has slipped 3 cm and lets go.
STIFF = Compliance(joint_position_gain=0.1, joint_max_force=300.0, grasp_max_force=30.0, grasp_slip_limit=0.03)
#: The default: a compliant grasp (a soft-fingered or compliant-wrist hold) that yields sideways at 5 N, so a peg
#: pressed against the chamfer slides into the hole instead of jamming, and holds 15 N along the object's axis,
#: as fingers gripping its sides do. With 5 N along the axis too, a peg that met two chamfer faces at once (any
#: diagonal offset) slipped up the grasp before either sideways bound gave way, and was let go. Lower servo
#: gains were tried and made insertion worse (they only add tracking lag in PyBullet's position servo).
COMPLIANT = Compliance(joint_position_gain=0.1, joint_max_force=300.0, grasp_max_force=5.0, grasp_slip_limit=0.03,
                       grasp_axial_max_force=15.0)


class Backend(Protocol):
    def build(self, fixtures: Sequence[Box], held_half_extents: Sequence[float],
              held_rgba: Sequence[float], held_shape: str = "box") -> None:
        """Create the scene once. Later resets only move bodies. ``held_shape``: ``Task.held_shape``."""

    def reset(self, q: np.ndarray, fixtures: Sequence[Box]) -> None:
        """Set the joints to q (7,), move the fixtures to the given boxes, re-attach the held object."""

    def set_joint_targets(self, q_target: np.ndarray) -> None:
        """Position-control targets (7,) for the joints."""

    def step(self, n_substeps: int) -> None:
        """Advance physics by n substeps of 1 / robot.PHYSICS_HZ seconds."""

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions and velocities, each (7,)."""

    def held_keypoints(self) -> np.ndarray:
        """Keypoints (K, 3) of the held object, from its own simulated pose."""

    @property
    def grasp_intact(self) -> bool:
        """False once the object slipped out of the grasp (it is then a free body)."""

    def render(self, width: int, height: int, target: Sequence[float]) -> np.ndarray:
        """An RGB image (height, width, 3) uint8 looking at ``target``."""

    def close(self) -> None: ...
