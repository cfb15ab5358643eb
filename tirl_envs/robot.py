"""The robot and held-object facts, in one place.

Everything that a model of the robot needs lives here and is imported by the simulator, the expert,
the protocol and the trainer (``tirl_irl.dynamics``). Per backend, one ``Arm``: the robot description file
the simulator loads (and the kinematic model is built from), its end-effector link, joint names and limits,
and the start configuration. Shared by every backend: the keypoint offsets on the held object, the start
pose of the flange, the control rate and the physics rate.

* ``"pybullet"``: the Kuka LBR iiwa 14 R820 of ``pybullet_data`` (``kuka_iiwa/model.urdf``);
* ``"mujoco"``: the Kuka LBR iiwa 7 R800 of robosuite 1.5.1 (``models/assets/robots/iiwa/robot.xml``, MJCF).
  The two arms differ (shoulder 0.36 vs 0.34 m, links 0.42/0.40 vs 0.40/0.40 m), so each has its own start
  configuration for the same flange pose, and a cost carried from one to the other plans through the other
  arm's own kinematic model.

Units are SI: metres, radians, seconds.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pybullet_data

#: The PyBullet arm (see ``arm``). The Kuka iiwa 7-DoF URDF shipped with ``pybullet_data``; the simulator and the FK model load this file.
URDF_PATH: str = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
#: End-effector (flange) link; keypoints are rigidly attached to this link's frame.
EE_LINK: str = "lbr_iiwa_link_7"
EE_LINK_INDEX: int = 6
JOINT_NAMES: tuple[str, ...] = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
N_JOINTS: int = 7

#: Joint position limits of ``kuka_iiwa/model.urdf`` (rad); tests check these against the URDF.
JOINT_LOWER = np.array(
    [-2.96705972839, -2.09439510239, -2.96705972839, -2.09439510239, -2.96705972839, -2.09439510239, -3.05432619099]
)
JOINT_UPPER = -JOINT_LOWER

#: Physics runs at 240 Hz; each control step runs ``PHYSICS_HZ / control_hz`` substeps.
PHYSICS_HZ: float = 240.0
#: Default control rate, the paper's 5 Hz.
CONTROL_HZ: float = 5.0

#: Held object: a bar of this length whose axis is the flange z-axis, its centre this far from the flange.
HELD_LENGTH: float = 0.08
HELD_CENTRE_OFFSET: float = 0.07
#: Keypoints (K, 3) in the end-effector link frame: the held object's two axis end points
#: (top near the flange, then the tip), so tilt of the object is visible in the state.
KEYPOINT_OFFSETS = np.array(
    [[0.0, 0.0, HELD_CENTRE_OFFSET - HELD_LENGTH / 2], [0.0, 0.0, HELD_CENTRE_OFFSET + HELD_LENGTH / 2]]
)
N_KEYPOINTS: int = KEYPOINT_OFFSETS.shape[0]
KEYPOINT_DIM: int = N_KEYPOINTS * 3

#: Start configuration (rad): flange pointing straight down, at ``START_EE_POSITION``.
#: Found once with ``tirl_envs.kinematics.solve_ik`` and frozen; tests check the FK.
START_Q = np.array([0.0, 0.3766327085, 0.0, -1.9336434861, 0.0, 0.8313163716, 0.0])
START_EE_POSITION = np.array([0.45, 0.0, 0.40])
#: Flange orientation (rotation matrix) held during every task: z-axis down, x-axis forward.
EE_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


#: The physics backends, the default first.
BACKENDS: tuple[str, ...] = ("pybullet", "mujoco")


@dataclass(frozen=True, eq=False)
class Arm:
    """One backend's robot: its description file and what a kinematic model of it needs."""

    backend: str
    name: str
    description_format: str  # "urdf" or "mjcf"
    description_path: str
    ee_link: str  # keypoints are rigidly attached to this link's frame
    joint_names: tuple[str, ...]
    joint_lower: np.ndarray
    joint_upper: np.ndarray
    start_q: np.ndarray  # flange down at START_EE_POSITION, EE_DOWN (tests check the FK)

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.joint_lower, self.joint_upper)


def check_backend(backend) -> str:
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    return backend


def robosuite_iiwa_path() -> str:
    """robosuite's IIWA MJCF, found without importing robosuite (its import is slow and noisy)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        from tirl_envs import MissingExtraError

        raise MissingExtraError("backend='mujoco' needs robosuite and mujoco: pip install -e '.[mujoco]'")
    return os.path.join(spec.submodule_search_locations[0], "models", "assets", "robots", "iiwa", "robot.xml")


@lru_cache(maxsize=None)
def arm(backend: str = "pybullet") -> Arm:
    """The ``Arm`` of a backend."""
    if check_backend(backend) == "pybullet":
        return Arm(
            backend,
            "Kuka LBR iiwa 14 R820 (pybullet_data kuka_iiwa/model.urdf)",
            "urdf",
            URDF_PATH,
            EE_LINK,
            JOINT_NAMES,
            JOINT_LOWER,
            JOINT_UPPER,
            START_Q,
        )
    lower = np.array([-2.96706, -2.0944, -2.96706, -2.0944, -2.96706, -2.0944, -3.05433])
    return Arm(
        backend,
        "Kuka LBR iiwa 7 R800 (robosuite 1.5.1 iiwa/robot.xml)",
        "mjcf",
        robosuite_iiwa_path(),
        "link_7",
        tuple(f"joint_{i}" for i in range(1, 8)),
        lower,
        -lower,
        np.array([0.0, 0.3267539156, 0.0, -1.8807970728, 0.0, 0.9340416652, 0.0]),
    )


def keypoints_from_pose(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Keypoints (K, 3) for an end-effector pose (position (3,), rotation (3, 3))."""
    return np.asarray(position)[None, :] + KEYPOINT_OFFSETS @ np.asarray(rotation).T


def clamp_to_limits(q: np.ndarray) -> np.ndarray:
    return np.clip(q, JOINT_LOWER, JOINT_UPPER)
