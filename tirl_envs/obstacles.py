"""The obstacle of the ``obstacle`` split: a square post on the floor, in the way of the held object.

The post is ``POST_HALF_WIDTH`` m half wide and ``POST_TOP`` m tall: just above the held object's tip on the
demos' carry height (0.29 m), so the demos' route and the straight route from the start to the goal both run
into it, and low enough that the arm, reaching over it into the bin at the end of the task, clears it. ``TIRL-*(obstacle=True)`` builds it and reports its top centre in
``obs["obstacle"]``; the reset option ``obstacle`` places it (x, y), or parks it at ``PARKED_XY``, behind the
robot's base, when not given. Touching it with the held object or the arm fails the task.

The split's post for a task (``draw_post``) stands on the straight line from the usual start's tip to the
target, 6-7 cm from the start's tip, 3-10 mm to one side of it: the side tells a method which way is
shorter.
"""

from __future__ import annotations

import math

import numpy as np

from tirl_envs.tasks import Box, start_keypoints

POST_HALF_WIDTH = 0.01  # m
POST_TOP = 0.295  # m above the floor
#: where the post stands when no reset option places it: behind the base, out of every task's way
PARKED_XY = (-0.5, 0.0)
#: how far (m) along the route from the start's tip to the target the split's post stands: near enough to
#: the start that the arm, reaching down into the bin at the end, still passes above it
ROUTE_DISTANCE = (0.06, 0.07)
#: how far (m) to one side of that route
SIDE_OFFSET = (0.003, 0.01)
#: the held object's half width across its axis (m): a 4 x 4 cm box, square to the post (the flange's yaw is fixed)
HELD_HALF_WIDTH = 0.02
#: the clearance (m) the expert and the planner keep between the post's axis and the held object's axis,
#: while the object is lower than the post's top plus ``TOP_MARGIN``: two squares side by side touch within
#: the sum of their half widths on each axis, so within sqrt(2) times it on a diagonal; and a 12 mm margin (a fast
#: motion lags its plan and cuts the curve)
CLEAR_RADIUS = math.sqrt(2.0) * (POST_HALF_WIDTH + HELD_HALF_WIDTH) + 0.012
TOP_MARGIN = 0.01


def post_box(xy) -> Box:
    """The post standing at ``xy`` (2,) m."""
    x, y = (float(v) for v in xy)
    return Box((x, y, POST_TOP / 2), (POST_HALF_WIDTH, POST_HALF_WIDTH, POST_TOP / 2), (0.8, 0.3, 0.3, 1.0))


def check_post_xy(xy) -> tuple[float, float]:
    try:
        v = np.asarray(xy, dtype=np.float64)
    except (TypeError, ValueError):
        v = np.asarray(np.nan)
    if v.shape != (2,) or not np.all(np.isfinite(v)) or np.abs(v).max() > 1.5:
        raise ValueError(f"obstacle must be the post's (x, y) in metres, within 1.5 m of the base, got {xy!r}")
    return float(v[0]), float(v[1])


def observed(xy) -> np.ndarray:
    """``obs["obstacle"]``: the post's top centre (3,) m."""
    return np.array([xy[0], xy[1], POST_TOP], dtype=np.float32)


def observed_post(obs: dict) -> tuple[float, float] | None:
    """The post's (x, y) m from an observation, or None: no ``obstacle`` key, or the post parked."""
    if "obstacle" not in obs:
        return None
    x, y, _ = (float(v) for v in np.asarray(obs["obstacle"], dtype=np.float64))
    parked = abs(x - PARKED_XY[0]) < 1e-6 and abs(y - PARKED_XY[1]) < 1e-6
    return None if parked else (x, y)


def draw_post(rng: np.random.Generator, target_xy) -> tuple[float, float]:
    """The split's post for a target (2,) m: on the route from the usual start's tip, to one side."""
    start = start_keypoints()[-1, :2]
    route = np.asarray(target_xy, dtype=np.float64) - start
    along = route / np.linalg.norm(route)
    side = np.array([-along[1], along[0]]) * rng.choice([-1.0, 1.0])
    at = start + rng.uniform(*ROUTE_DISTANCE) * along + rng.uniform(*SIDE_OFFSET) * side
    return float(at[0]), float(at[1])


def path_clearance(tip: np.ndarray, post_xy, samples: int = 8) -> float:
    """The least horizontal distance (m) between the post's axis and a tip path (T+1, 3), taken at ``samples``
    points per step (linear between the states), where the tip is lower than ``POST_TOP + TOP_MARGIN``
    (inf where it never is): a path clears the post when this is at least ``CLEAR_RADIUS``."""
    tip = np.asarray(tip, dtype=np.float64)
    a = np.arange(samples + 1)[None, :, None] / samples
    p = (1 - a) * tip[:-1, None] + a * tip[1:, None]  # (T, S+1, 3)
    low = p[..., 2] < POST_TOP + TOP_MARGIN
    d = np.linalg.norm(p[..., :2] - np.asarray(post_xy, dtype=np.float64), axis=-1)
    return float(d[low].min()) if low.any() else float("inf")


def around_waypoints(start_tip, above_target, post_xy) -> np.ndarray:
    """Tip waypoints (N, 3) from ``start_tip`` to ``above_target`` at their height, passing the post on the
    side the route already leans to, ``CLEAR_RADIUS`` from its axis (with a point before and after it)."""
    a, b = np.asarray(start_tip, dtype=np.float64), np.asarray(above_target, dtype=np.float64)
    c = np.asarray(post_xy, dtype=np.float64)
    route = b[:2] - a[:2]
    along = route / np.linalg.norm(route)
    side = np.array([-along[1], along[0]])
    lean = float(np.dot(a[:2] + along * np.dot(c - a[:2], along) - c, side))
    side = side if lean >= 0 else -side
    angles = (-1.0, -0.5, 0.0, 0.5, 1.0)
    r = CLEAR_RADIUS / math.cos(0.25) + 0.002  # the chords between the points cut the arc: a little more
    points = [c + r * (side * math.cos(t) + along * math.sin(t)) for t in angles]
    return np.stack([a] + [np.array([x, y, a[2]]) for x, y in points] + [b])
