"""Forward kinematics, keypoint Jacobians and inverse kinematics of the arm, from each backend's robot
description (``robot.arm(backend)``: a URDF for PyBullet, robosuite's MJCF for MuJoCo), read by
``tirl_envs.description``.

This is the *kinematic model* of the robot. The expert plans with ``solve_ik``; the trainer
(``tirl_irl.dynamics``) differentiates through ``keypoints``, and the Gauss-Newton rule and the planner use
``keypoints_and_jacobian``. Neither touches a simulator. Every function takes ``backend`` (default
``"pybullet"``) and models that backend's arm.
"""

from __future__ import annotations

from functools import lru_cache, wraps

import numpy as np
import torch

from tirl_envs import description, robot


@lru_cache(maxsize=8)
def serial_chain(backend: str = "pybullet") -> description.Chain:
    """The chain base -> the arm's end-effector link, read from the description the simulator loads."""
    a = robot.arm(backend)
    with open(a.description_path, "rb") as f:
        text = f.read()
    parse = description.from_urdf if a.description_format == "urdf" else description.from_mjcf
    c = parse(text, a.ee_link)
    if c.joint_names != a.joint_names:
        raise RuntimeError(f"{a.description_path} joints {c.joint_names} differ from {a.joint_names}")
    return c


def _skew(a: np.ndarray) -> np.ndarray:
    k = np.zeros((4, 4))
    k[:3, :3] = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
    return k


def tensor_cache(maxsize: int):
    """``functools.lru_cache`` for functions that return tensors, which it builds outside inference mode: a
    cache filled during an inference-mode plan must not hold inference tensors, which autograd cannot save
    when training later uses them."""

    def decorate(fn):
        @wraps(fn)
        def build(*args, **kwargs):
            with torch.inference_mode(False):
                return fn(*args, **kwargs)

        return lru_cache(maxsize=maxsize)(build)

    return decorate


@tensor_cache(maxsize=8)
def _serial_parameters(dtype: torch.dtype, backend: str = "pybullet") -> dict[str, torch.Tensor]:
    """The chain as 8 homogeneous factors A_j(θ_j) = F_j + sin θ_j P1_j + (1 - cos θ_j) P2_j: the 7 revolute
    joints (F_j the fixed transform before joint j, P1 = F K, P2 = F K² for the joint axis' skew matrix K,
    Rodrigues' formula) and a fixed tail (P1 = P2 = 0). Products are formed in float64, then cast."""
    c = serial_chain(backend)
    F = np.concatenate([c.fixed, c.tail[None]])
    K = np.stack([_skew(a) for a in c.axes] + [np.zeros((4, 4))])
    offsets = np.asarray(robot.KEYPOINT_OFFSETS, dtype=np.float64)
    t = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)
    return {
        "F": t(F),
        "P1": t(F @ K),
        "P2": t(F @ K @ K),
        "axes": t(c.axes),  # (7, 3) joint axes in their own frames (= in the frame after F_j)
        # keypoints in homogeneous flange coordinates (4, K)
        "offsets_h": t(np.concatenate([offsets.T, np.ones((1, len(offsets)))])),
    }


# Homogeneous transforms are kept in structure-of-arrays layout, (4, 4, ..., N) with the N configurations
# last: a product of two is then one broadcast multiply and one sum over N-long rows. Batched 4x4 matmuls
# (N, 4, 4) cost up to 2x more from a few hundred configurations on, since each tiny matrix pays the kernel's
# per-matrix overhead, and the same for a single plan's ~30. The sums run in the matmul's order: keypoints,
# Jacobians and IK are bitwise those of the (N, 4, 4) products (tests check the simulators' FK and autograd).


@tensor_cache(maxsize=8)
def _soa_parameters(dtype: torch.dtype, backend: str = "pybullet") -> dict[str, torch.Tensor]:
    """``_serial_parameters`` in the layout of ``_compose``: F, P1, P2 (4, 4, 8, 1), joint axes (3, 7, 1) and
    the homogeneous keypoint offsets (1, 4, K, 1)."""
    p = _serial_parameters(dtype, backend)
    soa = lambda m: m.permute(1, 2, 0)[..., None].contiguous()
    return {
        "F": soa(p["F"]),
        "P1": soa(p["P1"]),
        "P2": soa(p["P2"]),
        "axes": p["axes"].T[:, :, None].contiguous(),
        "offsets_h": p["offsets_h"][None, :, :, None].contiguous(),
    }


def _compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Products a b of homogeneous transforms, each (4, 4, ...) (configurations last)."""
    return (a[:, :, None] * b[None]).sum(1)


def _factors(q: torch.Tensor, backend: str) -> torch.Tensor:
    """The 8 factors A_j(q_j), (4, 4, 8, N), for joints q (..., 7)."""
    prm = _soa_parameters(q.dtype, backend)
    # (8, N), contiguous: a transposed view would leave every factor and product strided (~1.6x the FK's time)
    angles = torch.nn.functional.pad(q.reshape(-1, robot.N_JOINTS), (0, 1)).T.contiguous()  # tail: θ = 0
    return prm["F"] + torch.sin(angles) * prm["P1"] + (1 - torch.cos(angles)) * prm["P2"]


def _flange_transform(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Flange transforms (4, 4, N) for joints q (..., 7): the product A_0 ... A_7, taken as a balanced tree
    (3 products instead of 7 sequential ones)."""
    a = _factors(q, backend)
    while a.shape[2] > 1:
        a = _compose(a[:, :, 0::2], a[:, :, 1::2])
    return a[:, :, 0]


def _prefix_transforms(q: torch.Tensor, backend: str) -> torch.Tensor:
    """All prefix products A_0 ... A_i, i = 0..7, (4, 4, 8, N): a log-depth scan (3 products) that forms the
    last one, the flange, in the same order as ``_flange_transform``."""
    x = _factors(q, backend)
    for shift in (1, 2, 4):
        x = torch.cat([x[:, :, :shift], _compose(x[:, :, :-shift], x[:, :, shift:])], dim=2)
    return x


def _keypoints_of(flange: torch.Tensor, q: torch.Tensor, backend: str) -> torch.Tensor:
    """Keypoints (3, K, N) of flange transforms (4, 4, N)."""
    return (flange[:3, :, None] * _soa_parameters(q.dtype, backend)["offsets_h"]).sum(1)


def _batch_first(kp: torch.Tensor, lead) -> torch.Tensor:
    """(3, K, N) -> (*lead, K, 3)."""
    return kp.permute(2, 1, 0).reshape(*lead, kp.shape[1], 3)


def ee_pose(q: torch.Tensor, backend: str = "pybullet") -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose for joints q (..., 7): position (..., 3) and rotation (..., 3, 3).

    The product of joint transforms is written out (rather than a general kinematics library's tree
    traversal) so that it is a few batched tensor operations, twice differentiable for bi-level training.
    Tests check it against the simulators' own forward kinematics.
    """
    m = _flange_transform(q, backend)
    return m[:3, 3].T.reshape(*q.shape[:-1], 3), m[:3, :3].permute(2, 0, 1).reshape(*q.shape[:-1], 3, 3)


def keypoints(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Held-object keypoints (..., K, 3) in metres for joints q (..., 7). Differentiable."""
    return _batch_first(_keypoints_of(_flange_transform(q, backend), q, backend), q.shape[:-1])


def _joint_axes(x: torch.Tensor, backend: str) -> tuple[torch.Tensor, torch.Tensor]:
    """World axes (3, 7, N) and origins (3, 7, N) of the revolute joints from the prefix transforms.
    A_j = F_j R_j with R_j a rotation about the joint axis through joint j's origin, so the prefix up to
    A_j has joint j's origin as its translation and maps its axis a_j to the world axis."""
    axes = (x[:3, :3, : robot.N_JOINTS] * _soa_parameters(x.dtype, backend)["axes"][None]).sum(1)
    return axes, x[:3, 3, : robot.N_JOINTS]


def keypoints_and_jacobian(q: torch.Tensor, backend: str = "pybullet") -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints (..., K, 3) in metres and their Jacobian d kp / d q (..., K, 3, 7), analytic:
    column j is axis_j x (kp - origin_j) for revolute joint j. Equal to autograd's Jacobian of ``keypoints``
    (tests check it), without a backward pass."""
    x = _prefix_transforms(q, backend)
    kp = _keypoints_of(x[:, :, -1], q, backend)  # (3, K, N)
    axes, origins = _joint_axes(x, backend)
    lever = kp[:, :, None] - origins[:, None]  # (3, K, 7, N)
    jac = torch.linalg.cross(axes[:, None].expand_as(lever), lever, dim=0)  # (3, K, 7, N)
    lead = q.shape[:-1]
    return _batch_first(kp, lead), jac.permute(3, 1, 0, 2).reshape(*lead, kp.shape[1], 3, robot.N_JOINTS)


def ee_jacobian(q: torch.Tensor, backend: str = "pybullet") -> torch.Tensor:
    """Geometric Jacobian of the flange (N, 6, 7) for joints q (N, 7): linear rows, then angular, base frame."""
    x = _prefix_transforms(q, backend)
    axes, origins = _joint_axes(x, backend)
    linear = torch.linalg.cross(axes, x[:3, 3, -1, None] - origins, dim=0)
    return torch.cat([linear, axes], dim=0).permute(2, 0, 1)


def keypoints_np(q: np.ndarray, backend: str = "pybullet") -> np.ndarray:
    """NumPy convenience wrapper of ``keypoints`` (float64)."""
    with torch.no_grad():
        return keypoints(torch.as_tensor(np.asarray(q, dtype=np.float64)), backend).numpy()


def _rotation_error(r_des: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    # Small-angle axis error of r_des r^T, good enough for the short IK steps here.
    e = r_des @ r.transpose(-1, -2)
    return 0.5 * torch.stack(
        [e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0], e[..., 1, 0] - e[..., 0, 1]], dim=-1
    )


def solve_ik(
    positions: np.ndarray,
    rotation: np.ndarray,
    q_init: np.ndarray,
    *,
    iters: int = 60,
    damping: float = 1e-3,
    tol: float = 1e-6,
    backend: str = "pybullet",
) -> np.ndarray:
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
    eye = torch.eye(6, dtype=torch.float64)
    for _ in range(iters):
        pos, rot = ee_pose(q, backend)
        err = torch.cat([pos_t - pos, _rotation_error(rot_t, rot)], dim=-1)  # (N, 6)
        if err.abs().max() < tol:
            break
        jac = ee_jacobian(q, backend)  # (N, 6, 7), linear then angular, base frame
        jjt = jac @ jac.transpose(1, 2) + damping * eye
        q = torch.clamp(q + (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err[..., None]))[..., 0], lo, hi)
    pos, rot = ee_pose(q, backend)
    pos_err = (pos_t - pos).norm(dim=-1).max().item()
    rot_err = _rotation_error(rot_t, rot).norm(dim=-1).max().item()
    if pos_err > 1e-3 or rot_err > 1e-2:
        raise RuntimeError(f"IK did not converge: position error {pos_err:.4f} m, rotation error {rot_err:.4f} rad")
    return q.numpy()
