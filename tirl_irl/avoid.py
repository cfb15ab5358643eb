"""Plans that clear a post (ours): the learned cost's plan, composed at plan time with an obstacle hinge.

The hinge is on the horizontal distance between the held object's axis and the post's axis: ``w *
relu(CLEAR_RADIUS - d)^2`` wherever the object's tip is lower than the post's top plus ``TOP_MARGIN``
(``tirl_envs.obstacles``), evaluated along the whole path (at ``SAMPLES`` points between consecutive plan
states, since at 5 Hz one step moves the object about as far as the post is wide). It is composed with the
learned plan as a least-squares problem in the tip's horizontal path, x_t (t = 1..T):

    sum_t |x_t - x_t^plan|^2 + w sum_{t, a} relu(R - |(1 - a) x_t + a x_{t+1} - post|)^2,

the learned plan's path standing for the learned cost around its minimum, ``w = HINGE_WEIGHT`` (large: the
hinge is a constraint). Each state's keypoints are then moved by its x_t - x_t^plan and the smallest joint
change that puts them there is solved by IK (``goal_exact.keypoint_ik``). The learned cost shapes the path
and its timing everywhere else; the start is never moved. (The paper's inner rule takes one Gauss-Newton
step from the arm at rest, where a hinge is zero, so adding it to the inner objective would not move the
plan: hence the composition after it.) The arm's links need no term: on every task of the split the post
stands below the arm (``tirl_envs.obstacles``).
"""

from __future__ import annotations

import numpy as np

from tirl_envs import kinematics, obstacles
from tirl_irl.goal_exact import keypoint_ik

SAMPLES = 8  # hinge points per plan step, its end included
HINGE_WEIGHT = 1e4


def hinge_problem(tip: np.ndarray, post_xy):
    """The least-squares problem above for a tip path (T+1, 3): ``(residuals, jacobian, x0)`` in the free
    states' horizontal positions x_1..x_T (flattened), the start fixed; None when no part of the path is low
    enough to meet the post."""
    tip = np.asarray(tip, dtype=np.float64)
    ref, z = tip[:, :2], tip[:, 2]
    c = np.asarray(post_xy, dtype=np.float64)
    a = np.arange(1, SAMPLES + 1) / SAMPLES  # (S,)
    z_at = (1 - a)[None] * z[:-1, None] + a[None] * z[1:, None]  # (T, S)
    low = z_at < obstacles.POST_TOP + obstacles.TOP_MARGIN
    if not low.any():
        return None
    scale, T = np.sqrt(HINGE_WEIGHT), len(ref) - 1

    def points(free):
        x = np.concatenate([ref[:1], free.reshape(-1, 2)])
        return x, (1 - a)[None, :, None] * x[:-1, None] + a[None, :, None] * x[1:, None]  # (T, S, 2)

    def residuals(free):
        x, p = points(free)
        d = np.linalg.norm(p - c, axis=-1)
        hinge = np.where(low, np.maximum(obstacles.CLEAR_RADIUS - d, 0.0), 0.0)
        return np.concatenate([(x[1:] - ref[1:]).ravel(), scale * hinge.ravel()])

    def jacobian(free):
        _, p = points(free)
        diff = p - c
        d = np.linalg.norm(diff, axis=-1)
        on = low & (d < obstacles.CLEAR_RADIUS)
        grad = np.where(on[..., None], -scale * diff / np.maximum(d, 1e-12)[..., None], 0.0)  # (T, S, 2)
        jac = np.zeros((2 * T + T * a.size, 2 * T))
        jac[: 2 * T] = np.eye(2 * T)
        rows = 2 * T + np.arange(T * a.size).reshape(T, a.size)
        for k in range(2):  # segment t's points move with x_t (weight 1 - a) and x_{t+1} (weight a)
            after = 2 * np.arange(T) + k  # x_{t+1}'s column: free index t
            jac[rows, after[:, None]] = a[None] * grad[..., k]
            jac[rows[1:], after[:-1, None]] = (1 - a)[None] * grad[1:, :, k]  # x_t's, for t >= 1 (x_0 is fixed)
        return jac

    return residuals, jacobian, ref[1:].ravel()


def clear_path(tip: np.ndarray, post_xy) -> np.ndarray:
    """The tip's horizontal path (T+1, 2) m nearest to ``tip`` (T+1, 3)'s that clears the post (the
    least-squares problem above); the start stays."""
    from scipy.optimize import least_squares

    tip = np.asarray(tip, dtype=np.float64)
    problem = hinge_problem(tip, post_xy)
    if problem is None:
        return tip[:, :2].copy()
    residuals, jacobian, x0 = problem
    if not np.any(residuals(x0)[x0.size :]):
        return tip[:, :2].copy()  # the plan already clears the post
    fit = least_squares(residuals, x0, jac=jacobian, xtol=1e-10, ftol=1e-10, max_nfev=200)
    return np.concatenate([tip[:1, :2], fit.x.reshape(-1, 2)])


def clear_post(joints: np.ndarray, posts, backend: str = "pybullet") -> np.ndarray:
    """Joint plans (B, T+1, 7) moved clear of their posts (``posts``: B entries, each (x, y) m or None)."""
    q = np.array(joints, dtype=np.float64)
    if len(posts) != len(q):
        raise ValueError(f"one post (or None) per plan: got {len(posts)} for {len(q)} plans")
    for b, post in enumerate(posts):
        if post is None:
            continue
        kp = kinematics.keypoints_np(q[b], backend)  # (T+1, K, 3)
        shift = clear_path(kp[:, -1], post) - kp[:, -1, :2]
        moved = np.flatnonzero(np.abs(shift).max(axis=1) > 1e-9)
        if len(moved):
            target = kp[moved].copy()
            target[..., :2] += shift[moved][:, None, :]
            q[b, moved] = keypoint_ik(q[b, moved], target.reshape(len(moved), -1), backend)
    return q
