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


def link_key(link_change) -> tuple[float, ...] | None:
    """A link change (7,) m as a cache key: None for none (or all zeros), else a tuple of floats."""
    if link_change is None:
        return None
    d = np.asarray(link_change, dtype=np.float64).ravel()
    if d.shape != (robot.N_JOINTS,) or not np.all(np.isfinite(d)):
        raise ValueError(f"link_change must be {robot.N_JOINTS} finite lengths (m), got {link_change!r}")
    return tuple(float(v) for v in d) if np.any(d) else None


def serial_chain(backend: str = "pybullet", link_change=None) -> description.Chain:
    """The chain base -> the arm's end-effector link, read from the description the simulator loads;
    ``link_change`` (7,) m lengthens its links (``description.with_link_change``): the arm of an episode under
    ``perturbations.LinkLength``."""
    return _serial_chain(backend, link_key(link_change))


@lru_cache(maxsize=64)
def _serial_chain(backend: str, link_change: tuple[float, ...] | None) -> description.Chain:
    if link_change is not None:
        return description.with_link_change(_serial_chain(backend, None), link_change)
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


@tensor_cache(maxsize=64)
def _chain_parameters(dtype: torch.dtype, backend: str = "pybullet", links: tuple[float, ...] | None = None) -> dict:
    """The chain as 8 homogeneous factors A_j(θ_j) = F_j + sin θ_j P1_j + (1 - cos θ_j) P2_j: the 7 revolute
    joints (F_j the fixed transform before joint j, P1 = F K, P2 = F K² for the joint axis' skew matrix K,
    Rodrigues' formula) and a fixed tail, laid out for ``_prefixes``. Products are formed in float64, then cast.

    A transform's top three rows (its last row is 0 0 0 1) are kept as 12 rows of N configurations, (12, N),
    row 4 i + c holding entry (i, c). Right-multiplying by a fixed 4x4 M is then the (12, 12) product with
    kron(I_3, M^T), so a step of the chain, T_j = T_{j-1} A_j(θ_j), is one (12, 36) x (36, N) product of
    [F_j' P1_j' P2_j'] with T_{j-1} stacked over (1, sin θ_j, 1 - cos θ_j): two large, contiguous operations
    per joint, where N tiny 4x4 products would each pay a kernel's overhead.
    """
    c = _serial_chain(backend, links)
    F = np.concatenate([c.fixed, c.tail[None]])  # (8, 4, 4)
    K = np.stack([_skew(a) for a in c.axes] + [np.zeros((4, 4))])
    P1, P2 = F @ K, F @ K @ K
    right = lambda m: np.kron(np.eye(3), m.T)  # T M in the (12, N) layout
    offsets = np.asarray(robot.KEYPOINT_OFFSETS, dtype=np.float64)
    n_kp = len(offsets)
    # keypoint k, coordinate i = sum_c flange[i, c] h[c, k] for the homogeneous offsets h (4, K): row i K + k
    to_keypoints = np.kron(np.eye(3), np.concatenate([offsets, np.ones((n_kp, 1))], axis=1)) @ right(F[7])
    rolled = [0, 1, 2, 0, 1]  # coordinates 0 1 2 0 1: rows 1..3 and 2..4 are the two rolls a cross product takes
    t = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)
    return {
        # the first factor, from the identity: (12, 3) @ (1, sin θ_0, 1 - cos θ_0)
        "first": t(np.stack([F[0, :3].ravel(), P1[0, :3].ravel(), P2[0, :3].ravel()], axis=1)),
        "steps": [t(np.concatenate([right(F[j]), right(P1[j]), right(P2[j])], 1)) for j in range(1, robot.N_JOINTS)],
        "tail": t(right(F[7])),  # (12, 12): the fixed transform to the end-effector link
        "to_keypoints": t(to_keypoints),  # (3 K, 12): from the last joint's prefix to the keypoints
        "to_keypoints_rolled": t(to_keypoints.reshape(3, n_kp, 12)[rolled].reshape(-1, 12)),  # (5 K, 12)
        "axes": t(c.axes.T[None, :, :, None]),  # (1, 3, 7, 1): joint axes in their own frames (after F_j)
        "n_keypoints": n_kp,
        "one": t(1.0),  # 1 - cos θ with a tensor 1: the same arithmetic, without a Python scalar's wrapping
    }


def _prefixes(q: torch.Tensor, backend: str, links=None) -> list[torch.Tensor]:
    """The prefix products A_0 ... A_j, j = 0..6, each (12, N), for joints q (..., 7)."""
    prm = _chain_parameters(q.dtype, backend, links)
    angles = q.reshape(-1, robot.N_JOINTS).t()  # (7, N)
    ones, sines, versines = torch.ones_like(angles), torch.sin(angles), torch.sub(prm["one"], torch.cos(angles))
    weights = torch.stack([ones, sines, versines], dim=1).unsqueeze(2)  # (7, 3, 1, N)
    # torch.mm, not @: the same product without matmul's dispatch (the chain is many small calls)
    t = torch.mm(prm["first"], weights[0, :, 0])
    prefixes = [t]
    for j, step in enumerate(prm["steps"], start=1):
        t = torch.mm(step, (weights[j] * t).view(36, -1))
        prefixes.append(t)
    return prefixes


def _batch_first(kp: torch.Tensor, lead) -> torch.Tensor:
    """(3, K, N) -> (*lead, K, 3)."""
    return kp.permute(2, 1, 0).reshape(*lead, kp.shape[1], 3)


def _joint_axes(prefixes: list[torch.Tensor], backend: str, links=None) -> tuple[torch.Tensor, torch.Tensor]:
    """World axes (5, 7, N) and origins (5, 7, N) of the revolute joints from the prefix transforms, in the
    rolled coordinate order 0 1 2 0 1 (a cross product's two rolls are then views). A_j = F_j R_j with R_j a
    rotation about the joint axis through joint j's origin, so the prefix up to A_j has joint j's origin as
    its translation and maps its axis a_j to the world axis."""
    x = torch.stack(prefixes, dim=1).view(3, 4, robot.N_JOINTS, -1)  # (row, column, joint, N)
    x = torch.cat([x, x[:2]])  # rows 0 1 2 0 1: a copy, as indexing would make, at less cost
    return (x[:, :3] * _chain_parameters(x.dtype, backend, links)["axes"]).sum(1), x[:, 3]


def ee_pose(q: torch.Tensor, backend: str = "pybullet", *, link_change=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Flange pose for joints q (..., 7): position (..., 3) and rotation (..., 3, 3).

    The product of joint transforms is written out (rather than a general kinematics library's tree
    traversal) so that it is a few batched tensor operations, twice differentiable for bi-level training.
    Tests check it against the simulators' own forward kinematics.
    """
    links = link_key(link_change)
    m = (_chain_parameters(q.dtype, backend, links)["tail"] @ _prefixes(q, backend, links)[-1]).T.reshape(
        *q.shape[:-1], 3, 4
    )
    return m[..., 3], m[..., :3]


def keypoints(q: torch.Tensor, backend: str = "pybullet", *, link_change=None) -> torch.Tensor:
    """Held-object keypoints (..., K, 3) in metres for joints q (..., 7). Differentiable."""
    links = link_key(link_change)
    prm = _chain_parameters(q.dtype, backend, links)
    kp = (prm["to_keypoints"] @ _prefixes(q, backend, links)[-1]).view(3, prm["n_keypoints"], -1)
    return _batch_first(kp, q.shape[:-1])


def keypoints_and_jacobian(
    q: torch.Tensor, backend: str = "pybullet", *, link_change=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints (..., K, 3) in metres and their Jacobian d kp / d q (..., K, 3, 7), analytic:
    column j is axis_j x (kp - origin_j) for revolute joint j. Equal to autograd's Jacobian of ``keypoints``
    (tests check it), without a backward pass."""
    links = link_key(link_change)
    prm = _chain_parameters(q.dtype, backend, links)
    prefixes = _prefixes(q, backend, links)
    # every coordinate in the rolled order 0 1 2 0 1, so the cross product's two rolls are views
    kp = torch.mm(prm["to_keypoints_rolled"], prefixes[-1]).view(5, prm["n_keypoints"], 1, -1)
    axes, origins = _joint_axes(prefixes, backend, links)
    axes, lever = axes[:, None], kp - origins[:, None]  # (5, 1, 7, N), (5, K, 7, N)
    jac = axes[1:4] * lever[2:5] - axes[2:5] * lever[1:4]  # axis_j x lever, (3, K, 7, N)
    lead = q.shape[:-1]
    return _batch_first(kp[:3, :, 0], lead), jac.permute(3, 1, 0, 2).reshape(*lead, kp.shape[1], 3, robot.N_JOINTS)


def ee_jacobian(q: torch.Tensor, backend: str = "pybullet", *, link_change=None) -> torch.Tensor:
    """Geometric Jacobian of the flange (N, 6, 7) for joints q (N, 7): linear rows, then angular, base frame."""
    links = link_key(link_change)
    prm = _chain_parameters(q.dtype, backend, links)
    prefixes = _prefixes(q, backend, links)
    flange = torch.mm(prm["tail"], prefixes[-1]).view(3, 4, -1)
    flange = torch.cat([flange, flange[:2]])  # rows 0 1 2 0 1, as in _joint_axes
    axes, origins = _joint_axes(prefixes, backend, links)
    lever = flange[:, 3, None] - origins  # (5, 7, N)
    linear = axes[1:4] * lever[2:5] - axes[2:5] * lever[1:4]
    return torch.cat([linear, axes[:3]], dim=0).permute(2, 0, 1)


def keypoints_np(q: np.ndarray, backend: str = "pybullet", *, link_change=None) -> np.ndarray:
    """NumPy convenience wrapper of ``keypoints`` (float64)."""
    with torch.no_grad():
        return keypoints(torch.as_tensor(np.asarray(q, dtype=np.float64)), backend, link_change=link_change).numpy()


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
    link_change=None,
) -> np.ndarray:
    """Damped-least-squares IK, batched over waypoints.

    positions: (N, 3) flange targets (m); rotation: (3, 3) flange orientation held for all of them;
    q_init: (7,) or (N, 7) seed. Returns (N, 7) joints within the limits. Raises if a target is not reached
    to 1 mm / 0.01 rad, so the expert never silently plans to the wrong place. ``link_change``: the arm's
    links lengthened (``serial_chain``).
    """
    pos_t = torch.as_tensor(np.asarray(positions, dtype=np.float64)).reshape(-1, 3)
    rot_t = torch.as_tensor(np.asarray(rotation, dtype=np.float64)).expand(len(pos_t), 3, 3)
    q = torch.as_tensor(np.broadcast_to(q_init, (len(pos_t), robot.N_JOINTS)).copy())
    a = robot.arm(backend)
    lo, hi = torch.as_tensor(a.joint_lower), torch.as_tensor(a.joint_upper)
    eye = torch.eye(6, dtype=torch.float64)
    for _ in range(iters):
        pos, rot = ee_pose(q, backend, link_change=link_change)
        err = torch.cat([pos_t - pos, _rotation_error(rot_t, rot)], dim=-1)  # (N, 6)
        if err.abs().max() < tol:
            break
        jac = ee_jacobian(q, backend, link_change=link_change)  # (N, 6, 7), linear then angular, base frame
        jjt = jac @ jac.transpose(1, 2) + damping * eye
        q = torch.clamp(q + (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err[..., None]))[..., 0], lo, hi)
    pos, rot = ee_pose(q, backend, link_change=link_change)
    pos_err = (pos_t - pos).norm(dim=-1).max().item()
    rot_err = _rotation_error(rot_t, rot).norm(dim=-1).max().item()
    if pos_err > 1e-3 or rot_err > 1e-2:
        raise RuntimeError(f"IK did not converge: position error {pos_err:.4f} m, rotation error {rot_err:.4f} rad")
    return q.numpy()
