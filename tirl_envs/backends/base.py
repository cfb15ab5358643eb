"""The small interface between a TIRL env and its physics engine.

A backend owns one physics world: the arm from ``robot.URDF_PATH``, static boxes, and a held object
attached to the flange with a force-bounded grasp. A MuJoCo backend (through robosuite) is planned and
would implement the same methods; tasks, success checks and the expert do not depend on the backend.
"""
from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np

from tirl_envs.tasks import Box


class Backend(Protocol):
    def build(self, fixtures: Sequence[Box], held_half_extents: Sequence[float],
              held_rgba: Sequence[float]) -> None:
        """Create the scene once. Later resets only move bodies."""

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
