"""The small interface between a TIRL env and its physics engine.

A backend owns one physics world: its arm (``robot.arm(backend)``), static boxes, and a held object attached to
the flange with a force-bounded grasp. Tasks, success checks and the expert do not depend on the backend.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from tirl_envs import robot
from tirl_envs.tasks import Box


@dataclass(frozen=True)
class Compliance:
    """How the arm and the grasp yield to contact.

    ``joint_position_gain``: the joint position servo's gain (PyBullet's ``positionGain``; its default is 0.1,
    stiff); ``joint_max_force``: its torque bound (N m) (both PyBullet only: MuJoCo's servos use the iiwa's own
    torque limits, see ``mujoco_backend``); ``grasp_max_force``: the grasp's force bound (N) across the held
    object's axis; ``grasp_axial_max_force``: the bound along the axis (None: the same); ``grasp_max_torque``:
    the bound (N m) on the object's rotation in the grasp (None: ``grasp_max_force``'s number, PyBullet's one
    bound for every row of a constraint); ``grasp_slip_limit``: how far (m) either end of the held object (a
    keypoint) may move in the grasp, by sliding or turning, before the object is let go.
    """

    joint_position_gain: float
    joint_max_force: float
    grasp_max_force: float
    grasp_slip_limit: float
    grasp_axial_max_force: float | None = None
    grasp_max_torque: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "joint_position_gain",
            "joint_max_force",
            "grasp_max_force",
            "grasp_slip_limit",
            "grasp_axial_max_force",
            "grasp_max_torque",
        ):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"Compliance.{name} must be a positive finite number, got {v!r}")

    @property
    def axial_force(self) -> float:
        return self.grasp_max_force if self.grasp_axial_max_force is None else self.grasp_axial_max_force

    @property
    def torque(self) -> float:
        return self.grasp_max_force if self.grasp_max_torque is None else self.grasp_max_torque


#: The first build: a stiff servo that pushes on until the grasp (30 N) has slipped 3 cm and lets go.
STIFF = Compliance(joint_position_gain=0.1, joint_max_force=300.0, grasp_max_force=30.0, grasp_slip_limit=0.03)
#: The default: a compliant grasp (a soft-fingered or compliant-wrist hold) that yields sideways at 5 N, so a peg
#: pressed against the chamfer slides into the hole instead of jamming, and holds 15 N along the object's axis,
#: as fingers gripping its sides do. With 5 N along the axis too, a peg that met two chamfer faces at once (any
#: diagonal offset) slipped up the grasp before either sideways bound gave way, and was let go. It yields in
#: rotation at 0.2 N m, the torque of its 5 N sideways bound at the held object's end (4 cm from the grasp), so a
#: peg that enters the hole tilted is turned upright by its walls; at 5 N m (the first compliant build, PyBullet's
#: one bound for every row) it kept the plan's tilt. Lower servo gains were tried and made insertion worse
#: (they only add tracking lag in PyBullet's position servo).
COMPLIANT = Compliance(
    joint_position_gain=0.1,
    joint_max_force=300.0,
    grasp_max_force=5.0,
    grasp_slip_limit=0.03,
    grasp_axial_max_force=15.0,
    grasp_max_torque=5.0 * robot.HELD_LENGTH / 2,
)


class Backend(Protocol):
    def build(
        self,
        fixtures: Sequence[Box],
        held_half_extents: Sequence[float],
        held_rgba: Sequence[float],
        held_shape: str = "box",
    ) -> None:
        """Create the scene once. Later resets only move bodies. ``held_shape``: ``Task.held_shape``."""

    def reset(self, q: np.ndarray, fixtures: Sequence[Box]) -> None:
        """Set the joints to q (7,), move the fixtures to the given boxes, re-attach the held object."""

    def watch_touches(self, fixture: int) -> None:
        """From now on, ``touched`` says whether the arm or the held object touched that fixture (by index)
        at any physics tick since the last ``reset``."""

    def set_link_change(self, change: np.ndarray | None) -> None:
        """The arm's links lengthened by ``change`` (7,) m from the next ``reset`` on (None: as described)."""

    def move_fixtures(self, fixtures: Sequence[Box]) -> None:
        """Move the fixtures to the given boxes mid-episode (a goal shift)."""

    def push(self, force: np.ndarray, substeps: int, on: str) -> None:
        """A world-frame force (3,) N on the held object (``on="object"``) or the flange (``"effector"``) for
        the next ``substeps`` physics ticks."""

    def scale_held_dynamics(self, mass: float, friction: float) -> None:
        """The held object's mass and friction times these factors; (1, 1) restores them."""

    def set_joint_targets(self, q_target: np.ndarray) -> None:
        """Position-control targets (7,) for the joints."""

    def step(self, n_substeps: int) -> None:
        """Advance physics by n substeps of 1 / robot.PHYSICS_HZ seconds."""

    #: the largest ``contact_force`` (N) after any physics tick since the last reset
    peak_contact_force: float

    def contact_force(self) -> float:
        """The summed normal force (N) between the held object and the fixtures (bin, block, hole), now."""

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
