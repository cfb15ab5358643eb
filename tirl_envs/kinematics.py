"""Forward kinematics and inverse kinematics of the arm, from ``robot.URDF_PATH`` via pytorch-kinematics.

This is the *kinematic model* of the robot. The expert plans with ``solve_ik``; the trainer
(``tirl_irl.dynamics``) differentiates through ``keypoints``. Neither touches PyBullet.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytorch_kinematics as pk
import torch

from tirl_envs import robot


@lru_cache(maxsize=4)
def chain(dtype: torch.dtype = torch.float64) -> pk.SerialChain:
    """The serial chain base -> ``robot.EE_LINK``, built from the same URDF the simulator loads."""
    with open(robot.URDF_PATH, "rb") as f:
        urdf = f.read()
    c = pk.build_serial_chain_from_urdf(urdf, robot.EE_LINK)
    if tuple(c.get_joint_parameter_names()) != robot.JOINT_NAMES:
        raise RuntimeError(f"URDF joints {c.get_joint_parameter_names()} differ from robot.JOINT_NAMES")
    return c.to(dtype=dtype)


@lru_cache(maxsize=4)
def _serial_parameters(dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """The chain as per-joint fixed transforms (rotation (J,3,3), translation (J,3)), joint axes (J,3) as
    skew matrices, the driving joint indices, and a fixed tail; read from pytorch-kinematics' parse of the
    URDF (consecutive fixed frames are merged)."""
    c = chain(dtype)
    parents, static = c._direct_parent_idx.tolist(), c._static_offsets
    path, f = [], c._serial_eef_frame_idx
    while f >= 0:
        path.append(f)
        f = parents[f]
    rots, trans, skews, index, acc = [], [], [], [], torch.eye(4, dtype=dtype)
    for f in reversed(path):
        acc = acc @ static[f]
        kind = int(c.joint_type_indices[f])
        if kind == 1:  # revolute
            j = int(c._joint_indices_clamped[f])
            a = c.axes[j]
            skews.append(torch.tensor([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=dtype))
            rots.append(acc[:3, :3].clone())
            trans.append(acc[:3, 3].clone())
            index.append(j)
            acc = torch.eye(4, dtype=dtype)
        elif kind != 0:
            raise RuntimeError("only revolute and fixed joints are supported")
    k = torch.stack(skews)
    return {"fixed_r": torch.stack(rots), "fixed_p": torch.stack(trans), "skew": k, "skew2": k @ k,
            "index": torch.tensor(index), "tail_r": acc[:3, :3].clone(), "tail_p": acc[:3, 3].clone()}


def ee_pose(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose for joints q (..., 7): position (..., 3) and rotation (..., 3, 3).

    The chain's parameters come from pytorch-kinematics (``chain``); the product of joint transforms
    is written out here because (a) pytorch-kinematics 0.10's default analytical backward does not
    support higher-order gradients, which bi-level training needs, and (b) a plain serial product is
    several times faster than its general tree traversal. Tests check it against
    ``chain().forward_kinematics`` to 1e-10 m.
    """
    shape = q.shape[:-1]
    prm = _serial_parameters(q.dtype)
    angles = q.reshape(-1, robot.N_JOINTS)[:, prm["index"]]
    s, c = torch.sin(angles)[..., None, None], torch.cos(angles)[..., None, None]
    # every joint's local transform at once: fixed offset, then Rodrigues' rotation about its axis
    local = prm["fixed_r"] @ (torch.eye(3, dtype=q.dtype) + s * prm["skew"] + (1 - c) * prm["skew2"])
    rot = local[:, 0]
    pos = prm["fixed_p"][0].expand(len(angles), 3)
    for j in range(1, local.shape[1]):
        pos = pos + rot @ prm["fixed_p"][j]
        rot = rot @ local[:, j]
    pos = pos + rot @ prm["tail_p"]
    rot = rot @ prm["tail_r"]
    return pos.reshape(*shape, 3), rot.reshape(*shape, 3, 3)


def ee_pose_reference(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose by pytorch-kinematics' own ``forward_kinematics`` (for tests and IK checks)."""
    m = chain(q.dtype).forward_kinematics(q.reshape(-1, robot.N_JOINTS)).get_matrix()
    return m[:, :3, 3].reshape(*q.shape[:-1], 3), m[:, :3, :3].reshape(*q.shape[:-1], 3, 3)


def keypoints(q: torch.Tensor) -> torch.Tensor:
    """Held-object keypoints (..., K, 3) in metres for joints q (..., 7). Differentiable."""
    pos, rot = ee_pose(q)
    offsets = torch.as_tensor(robot.KEYPOINT_OFFSETS, dtype=q.dtype, device=q.device)
    return pos[..., None, :] + torch.einsum("...ij,kj->...ki", rot, offsets)


def keypoints_np(q: np.ndarray) -> np.ndarray:
    """NumPy convenience wrapper of ``keypoints`` (float64)."""
    with torch.no_grad():
        return keypoints(torch.as_tensor(np.asarray(q, dtype=np.float64))).numpy()


def _rotation_error(r_des: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    # Small-angle axis error of r_des r^T, good enough for the short IK steps here.
    e = r_des @ r.transpose(-1, -2)
    return 0.5 * torch.stack([e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0],
                              e[..., 1, 0] - e[..., 0, 1]], dim=-1)


def solve_ik(positions: np.ndarray, rotation: np.ndarray, q_init: np.ndarray, *,
             iters: int = 60, damping: float = 1e-3, tol: float = 1e-6) -> np.ndarray:
    """Damped-least-squares IK, batched over waypoints.

    positions: (N, 3) flange targets (m); rotation: (3, 3) flange orientation held for all of them;
    q_init: (7,) or (N, 7) seed. Returns (N, 7) joints within the limits. Raises if a target is not reached
    to 1 mm / 0.01 rad, so the expert never silently plans to the wrong place.
    """
    pos_t = torch.as_tensor(np.asarray(positions, dtype=np.float64)).reshape(-1, 3)
    rot_t = torch.as_tensor(np.asarray(rotation, dtype=np.float64)).expand(len(pos_t), 3, 3)
    q = torch.as_tensor(np.broadcast_to(q_init, (len(pos_t), robot.N_JOINTS)).copy())
    lo, hi = torch.as_tensor(robot.JOINT_LOWER), torch.as_tensor(robot.JOINT_UPPER)
    c = chain(torch.float64)
    eye = torch.eye(6, dtype=torch.float64)
    for _ in range(iters):
        pos, rot = ee_pose(q)
        err = torch.cat([pos_t - pos, _rotation_error(rot_t, rot)], dim=-1)  # (N, 6)
        if err.abs().max() < tol:
            break
        jac = c.jacobian(q)  # (N, 6, 7), linear then angular, base frame
        jjt = jac @ jac.transpose(1, 2) + damping * eye
        q = torch.clamp(q + (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err[..., None]))[..., 0], lo, hi)
    pos, rot = ee_pose(q)
    pos_err = (pos_t - pos).norm(dim=-1).max().item()
    rot_err = _rotation_error(rot_t, rot).norm(dim=-1).max().item()
    if pos_err > 1e-3 or rot_err > 1e-2:
        raise RuntimeError(f"IK did not converge: position error {pos_err:.4f} m, rotation error {rot_err:.4f} rad")
    return q.numpy()
