"""The robot and held-object facts, in one place.

Everything that a model of the robot needs lives here and is imported by the simulator, the expert,
the protocol and the trainer (``tirl_irl.dynamics``): the URDF path, the end-effector link, the joint
limits, the start configuration, the keypoint offsets on the held object and the control rate.

Units are SI: metres, radians, seconds.
"""
from __future__ import annotations

import os

import numpy as np
import pybullet_data

#: The Kuka iiwa 7-DoF URDF shipped with ``pybullet_data``; the simulator and the FK model load this file.
URDF_PATH: str = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
#: End-effector (flange) link; keypoints are rigidly attached to this link's frame.
EE_LINK: str = "lbr_iiwa_link_7"
EE_LINK_INDEX: int = 6
JOINT_NAMES: tuple[str, ...] = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
N_JOINTS: int = 7

#: Joint position limits of ``kuka_iiwa/model.urdf`` (rad); tests check these against the URDF.
JOINT_LOWER = np.array([-2.96705972839, -2.09439510239, -2.96705972839, -2.09439510239,
                        -2.96705972839, -2.09439510239, -3.05432619099])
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
KEYPOINT_OFFSETS = np.array([[0.0, 0.0, HELD_CENTRE_OFFSET - HELD_LENGTH / 2],
                             [0.0, 0.0, HELD_CENTRE_OFFSET + HELD_LENGTH / 2]])
N_KEYPOINTS: int = KEYPOINT_OFFSETS.shape[0]
KEYPOINT_DIM: int = N_KEYPOINTS * 3

#: Start configuration (rad): flange pointing straight down, at ``START_EE_POSITION``.
#: Found once with ``tirl_envs.kinematics.solve_ik`` and frozen; tests check the FK.
START_Q = np.array([0.0, 0.3766327085, 0.0, -1.9336434861, 0.0, 0.8313163716, 0.0])
START_EE_POSITION = np.array([0.45, 0.0, 0.40])
#: Flange orientation (rotation matrix) held during every task: z-axis down, x-axis forward.
EE_DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])


def keypoints_from_pose(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Keypoints (K, 3) for an end-effector pose (position (3,), rotation (3, 3))."""
    return np.asarray(position)[None, :] + KEYPOINT_OFFSETS @ np.asarray(rotation).T


def clamp_to_limits(q: np.ndarray) -> np.ndarray:
    return np.clip(q, JOINT_LOWER, JOINT_UPPER)
