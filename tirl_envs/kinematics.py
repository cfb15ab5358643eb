"""Forward kinematics and inverse kinematics of the arm, from each backend's robot description
(``robot.arm(backend)``: a URDF for PyBullet, robosuite's MJCF for MuJoCo) via pytorch-kinematics.

This is the *kinematic model* of the robot. The expert plans with ``solve_ik``; the trainer
(``tirl_irl.dynamics``) differentiates through ``keypoints``. Neither touches a simulator. Every function takes
``backend`` (default ``"pybullet"``) and models that backend's arm.
"""
from __future__ import annotations

from functools import lru_cache

import glob
import os

import numpy as np
import pytorch_kinematics as pk
import torch

from tirl_envs import robot


@lru_cache(maxsize=8)
def chain(dtype: torch.dtype = torch.float64, backend: str = "pybullet") -> pk.SerialChain:
    """The serial chain base -> the arm's end-effector link, built from the description the simulator loads."""
    a = robot.arm(backend)
    with open(a.description_path, "rb") as f:
        text = f.read()
    if a.description_format == "urdf":
        c = pk.build_serial_chain_from_urdf(text, a.ee_link)
    else:  # MJCF: pytorch-kinematics compiles it with MuJoCo, which needs the meshes it names
        folder = os.path.dirname(a.description_path)
        assets = {os.path.relpath(f, folder): open(f, "rb").read()
                  for f in glob.glob(os.path.join(folder, "meshes", "*.stl"))}
        c = pk.SerialChain(pk.build_chain_from_mjcf(text.decode(), assets=assets), a.ee_link)
    if tuple(c.get_joint_parameter_names()) != a.joint_names:
        raise RuntimeError(f"{a.description_path} joints {c.get_joint_parameter_names()} differ from {a.joint_names}")
    return c.to(dtype=dtype)


@lru_cache(maxsize=8)
def _serial_parameters(dtype: torch.dtype, backend: str = "pybullet") -> dict[str, torch.Tensor]:
    """The chain as 8 homogeneous factors A_j(θ_j) = F_j + sin θ_j P1_j + (1 - cos θ_j) P2_j: the 7 revolute
    joints (F_j the fixed transform before joint j, P1 = F K, P2 = F K² for the joint axis' skew matrix K,
    Rodrigues' formula) and a fixed tail (P1 = P2 = 0). Read from pytorch-kinematics' parse of the robot
    description (consecutive fixed frames are merged)."""
    c = chain(dtype, backend)
    parents, static = c._direct_parent_idx.tolist(), c._static_offsets
    path, f = [], c._serial_eef_frame_idx
    while f >= 0:
        path.append(f)
        f = parents[f]
    fixed, skews, index, acc = [], [], [], torch.eye(4, dtype=dtype)
    for f in reversed(path):
        acc = acc @ static[f]
        kind = int(c.joint_type_indices[f])
        if kind == 1:  # revolute
            j = int(c._joint_indices_clamped[f])
            a = c.axes[j]
            k = torch.zeros(4, 4, dtype=dtype)
            k[:3, :3] = torch.tensor([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=dtype)
            skews.append(k)
            fixed.append(acc.clone())
            index.append(j)
            acc = torch.eye(4, dtype=dtype)
        elif kind != 0:
            raise RuntimeError("only revolute and fixed joints are supported")
    if len(index) != robot.N_JOINTS:
        raise RuntimeError(f"expected {robot.N_JOINTS} revolute joints on the path, found {len(index)}")
    F, K = torch.stack(fixed + [acc.clone()]), torch.stack(skews + [torch.zeros(4, 4, dtype=dtype)])
    offsets = torch.as_tensor(robot.KEYPOINT_OFFSETS, dtype=dtype)
    return {"F": F, "P1": F @ K, "P2": F @ K @ K, "index": torch.tensor(index),
            # keypoints in homogeneous flange coordinates (4, K)
            "offsets_h": torch.cat([offsets.T, torch.ones(1, len(offsets), dtype=dtype)])}


def _flange_transform(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Homogeneous flange transforms (N, 4, 4) for joints q (..., 7): the product A_0 ... A_7, taken as a
    balanced tree (3 batched matmuls instead of 7 sequential ones)."""
    prm = _serial_parameters(q.dtype, backend)
    angles = torch.nn.functional.pad(q.reshape(-1, robot.N_JOINTS)[:, prm["index"]], (0, 1))  # tail: θ = 0
    s, c = torch.sin(angles)[..., None, None], torch.cos(angles)[..., None, None]
    a = prm["F"] + s * prm["P1"] + (1 - c) * prm["P2"]  # (N, 8, 4, 4)
    while a.shape[1] > 1:
        a = a[:, 0::2] @ a[:, 1::2]
    return a[:, 0]


def ee_pose(q: torch.Tensor, backend: str = "pybullet") -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose for joints q (..., 7): position (..., 3) and rotation (..., 3, 3).

    The chain's parameters come from pytorch-kinematics (``chain``); the product of joint transforms
    is written out here because (a) pytorch-kinematics 0.10's default analytical backward does not
    support higher-order gradients, which bi-level training needs, and (b) a plain product of a few
    batched tensors is several times faster than its general tree traversal. Tests check it against
    ``chain().forward_kinematics`` to 1e-10 m.
    """
    m = _flange_transform(q, backend)
    return m[:, :3, 3].reshape(*q.shape[:-1], 3), m[:, :3, :3].reshape(*q.shape[:-1], 3, 3)


def ee_pose_reference(q: torch.Tensor, backend: str = "pybullet") -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose by pytorch-kinematics' own ``forward_kinematics`` (for tests and IK checks)."""
    m = chain(q.dtype, backend).forward_kinematics(q.reshape(-1, robot.N_JOINTS)).get_matrix()
    return m[:, :3, 3].reshape(*q.shape[:-1], 3), m[:, :3, :3].reshape(*q.shape[:-1], 3, 3)


def keypoints(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Held-object keypoints (..., K, 3) in metres for joints q (..., 7). Differentiable."""
    kp = (_flange_transform(q, backend) @ _serial_parameters(q.dtype, backend)["offsets_h"])[:, :3].transpose(-1, -2)
    return kp.reshape(*q.shape[:-1], *kp.shape[1:])


def keypoints_np(q: np.ndarray, backend: str = "pybullet") -> np.ndarray:
    """NumPy convenience wrapper of ``keypoints`` (float64)."""
    with torch.no_grad():
        return keypoints(torch.as_tensor(np.asarray(q, dtype=np.float64)), backend).numpy()


def _rotation_error(r_des: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    # Small-angle axis error of r_des r^T, good enough for the short IK steps here.
    e = r_des @ r.transpose(-1, -2)
    return 0.5 * torch.stack([e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0],
                              e[..., 1, 0] - e[..., 0, 1]], dim=-1)


def solve_ik(positions: np.ndarray, rotation: np.ndarray, q_init: np.ndarray, *,
             iters: int = 60, damping: float = 1e-3, tol: float = 1e-6, backend: str = "pybullet") -> np.ndarray:
    """Damped-least-squares IK, batched over waypoints.

    positions: (N, 3) flange targets (m); rotation: (3, 3) flange orientation held for all of them;
    q_init: (7,) or (N, 7) seed. Returns (N, 7) joints within the limits. Raises if a target is not reached
    to 1 mm / 0.01 rad, so the expert never silently plans to the wrong place.
    """
    pos_t = torch.as_tensor(np.asarray(positions, dtype=np.float64)).reshape(-1, 3)
    rot_t = torch.as_tensor(np.asarray(rotation, dtype=np.float64)).expand(len(pos_t), 3, 3)
    q = torch.as_tensor(np.broadcast_to(q_init, (len(pos_t), robot.N_JOINTS)).copy())
    a = robot.arm(backend)
    lo, hi = torch.as_tensor(a.joint_lower), torch.as_tensor(a.joint_upper)
    c = chain(torch.float64, backend)
    eye = torch.eye(6, dtype=torch.float64)
    for _ in range(iters):
        pos, rot = ee_pose(q, backend)
        err = torch.cat([pos_t - pos, _rotation_error(rot_t, rot)], dim=-1)  # (N, 6)
        if err.abs().max() < tol:
            break
        jac = c.jacobian(q)  # (N, 6, 7), linear then angular, base frame
        jjt = jac @ jac.transpose(1, 2) + damping * eye
        q = torch.clamp(q + (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err[..., None]))[..., 0], lo, hi)
    pos, rot = ee_pose(q, backend)
    pos_err = (pos_t - pos).norm(dim=-1).max().item()
    rot_err = _rotation_error(rot_t, rot).norm(dim=-1).max().item()
    if pos_err > 1e-3 or rot_err > 1e-2:
        raise RuntimeError(f"IK did not converge: position error {pos_err:.4f} m, rotation error {rot_err:.4f} rad")
    return q.numpy()
