"""Task definitions: scene geometry, target keypoints, success checks and expert waypoints.

Pure NumPy: nothing here knows about the physics engine, so a second backend (MuJoCo) reuses it.
All positions are in metres in the world frame; the robot base is at the origin, the floor at z = 0.
A task's fixtures and target move together with ``goal_offset`` (dx, dy), so the geometry that makes
the task strategy-sensitive is the same for every goal.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from tirl_envs import robot

#: Object-frame offsets of the keypoints (the object's frame is its centre, axes as the flange).
_KEYPOINTS_IN_OBJECT = robot.KEYPOINT_OFFSETS - np.array([0.0, 0.0, robot.HELD_CENTRE_OFFSET])


@dataclass(frozen=True)
class Box:
    """A static box: centre (3,), half extents (3,), colour, and orientation as roll-pitch-yaw (rad).
    Its centre moves with the goal offset."""

    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.65, 1.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: float = 0.6


def keypoints_in_object_frame() -> np.ndarray:
    return _KEYPOINTS_IN_OBJECT.copy()


def start_keypoints() -> np.ndarray:
    """Keypoints (K, 3) at ``robot.START_Q`` (flange down at ``robot.START_EE_POSITION``)."""
    return robot.keypoints_from_pose(robot.START_EE_POSITION, robot.EE_DOWN)


def upright_keypoints(tip: np.ndarray) -> np.ndarray:
    """Keypoints (K, 3) of the held object hanging straight down with its tip at ``tip`` (3,)."""
    return robot.keypoints_from_pose(np.asarray(tip) - robot.EE_DOWN @ robot.KEYPOINT_OFFSETS[-1], robot.EE_DOWN)


@dataclass(frozen=True)
class Task:
    """What a task is made of. Subclasses set the geometry and the success rule."""

    name: str
    goal_centre: np.ndarray  # (2,) xy of the target for goal_offset = (0, 0)
    target_tip_z: float  # height of the held object's tip at the target
    held_half_extents: tuple[float, float, float]
    held_rgba: tuple[float, float, float, float] = (0.85, 0.35, 0.2, 1.0)
    #: ``"box"``, or ``"cylinder"`` of radius ``held_half_extents[0]`` along the held object's axis
    held_shape: str = "box"
    fixtures_at_centre: tuple[Box, ...] = field(default_factory=tuple)
    #: The ``staged`` reward's descent stage opens when the tip is this close (m, horizontally) to the target:
    #: close enough that descending from there clears the fixtures the strategy goes around.
    descend_radius: float = 0.01

    def __post_init__(self):
        if self.held_shape not in ("box", "cylinder"):
            raise ValueError(f"held_shape must be 'box' or 'cylinder', got {self.held_shape!r}")

    def target_xy(self, goal_offset) -> np.ndarray:
        return self.goal_centre + np.asarray(goal_offset, dtype=np.float64)

    def desired_keypoints(self, goal_offset) -> np.ndarray:
        """Target keypoints (K, 3) for this goal."""
        xy = self.target_xy(goal_offset)
        return upright_keypoints(np.array([xy[0], xy[1], self.target_tip_z]))

    def fixtures(self, goal_offset) -> list[Box]:
        dx, dy = np.asarray(goal_offset, dtype=np.float64)
        return [
            Box((b.centre[0] + dx, b.centre[1] + dy, b.centre[2]), b.half_extents, b.rgba, b.rpy, b.friction)
            for b in self.fixtures_at_centre
        ]

    def expert_waypoints(self, goal_offset, start_tip=None) -> np.ndarray:
        """Tip waypoints (N, 3) of the demonstrated strategy: move at the start height above the target, then
        down. ``start_tip`` (3,): where the tip starts when not at the usual start pose; the waypoint above the
        target stays at the usual start height."""
        usual = start_keypoints()[-1]
        start_tip = usual if start_tip is None else np.asarray(start_tip, dtype=np.float64)
        target_tip = self.desired_keypoints(goal_offset)[-1]
        above = np.array([target_tip[0], target_tip[1], usual[2]])
        return np.stack([start_tip, above, target_tip])

    @property
    def approach_height(self) -> float:
        """How far (m) the strategy's waypoint above the target (``expert_waypoints``) is above the target."""
        return float(start_keypoints()[-1, 2] - self.target_tip_z)

    def evaluate(self, keypoints: np.ndarray, goal_offset, grasp_intact: bool) -> dict[str, float | bool]:
        """Success and task terms for keypoints (K, 3). Same keys at every step."""
        raise NotImplementedError

    def goal_reached(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """Vectorised success from goals alone (..., K*3) -> bool (...), the grasp aside: what a reward
        recomputes for relabelled goals (HER). With the true goal it equals ``evaluate``'s geometric test."""
        raise NotImplementedError


def goal_in_disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A goal offset (2,) drawn uniformly from the disc of ``radius`` metres around the centre."""
    r, a = radius * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
    return np.array([r * np.cos(a), r * np.sin(a)])


def keypoint_distance(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Mean Euclidean distance over keypoints; inputs (..., K*3) or (..., K, 3), output (...)."""
    a = np.asarray(achieved, dtype=np.float64)
    d = np.asarray(desired, dtype=np.float64)
    a = a.reshape(*a.shape[:-1], -1, 3) if a.shape[-1] != 3 else a
    d = d.reshape(*d.shape[:-1], -1, 3) if d.shape[-1] != 3 else d
    return np.linalg.norm(a - d, axis=-1).mean(axis=-1)


def _tilt(keypoints: np.ndarray) -> np.ndarray:
    """Angle (rad) of the held object's axis from vertical, for keypoints (..., K, 3)."""
    axis = keypoints[..., -1, :] - keypoints[..., 0, :]
    return np.arccos(np.clip(-axis[..., 2] / (np.linalg.norm(axis, axis=-1) + 1e-12), -1.0, 1.0))


# --- Place: a bin whose near wall blocks a straight move; only "forward first, then down" works. ---
_BIN_FLOOR_Z = 0.10
_BIN_WALL_TOP = 0.22
_PLACE_CENTRE = np.array([0.65, 0.0])
_WALL_T = 0.01  # half thickness


def _bin(cx: float, cy: float) -> tuple[Box, ...]:
    inner_back, inner_front, half_y = cx - 0.06, cx + 0.11, 0.11
    mid_x, half_x = (inner_back + inner_front) / 2, (inner_front - inner_back) / 2
    wall_h = (_BIN_WALL_TOP - _BIN_FLOOR_Z) / 2
    wall_z = _BIN_FLOOR_Z + wall_h
    grey, blue = (0.55, 0.55, 0.6, 1.0), (0.3, 0.45, 0.75, 1.0)
    return (
        Box((mid_x, cy, _BIN_FLOOR_Z / 2), (half_x + 2 * _WALL_T, half_y + 2 * _WALL_T, _BIN_FLOOR_Z / 2), grey),
        Box((inner_back - _WALL_T, cy, wall_z), (_WALL_T, half_y + 2 * _WALL_T, wall_h), blue),  # near wall
        Box((inner_front + _WALL_T, cy, wall_z), (_WALL_T, half_y + 2 * _WALL_T, wall_h), blue),
        Box((mid_x, cy - half_y - _WALL_T, wall_z), (half_x, _WALL_T, wall_h), blue),
        Box((mid_x, cy + half_y + _WALL_T, wall_z), (half_x, _WALL_T, wall_h), blue),
    )


@dataclass(frozen=True)
class PlaceTask(Task):
    success_radius: float = 0.02

    def evaluate(self, keypoints, goal_offset, grasp_intact):
        dist = float(keypoint_distance(keypoints, self.desired_keypoints(goal_offset)))
        return {
            "distance": dist,
            "grasp_intact": bool(grasp_intact),
            "tilt": float(_tilt(keypoints)),
            "is_success": bool(grasp_intact and dist < self.success_radius),
        }

    def goal_reached(self, achieved, desired):
        return keypoint_distance(achieved, desired) < self.success_radius


def place_task() -> PlaceTask:
    # descend_radius: the near wall's inner face is 6 cm behind the target and the box 2 cm half-wide
    return PlaceTask(
        name="place",
        goal_centre=_PLACE_CENTRE.copy(),
        target_tip_z=_BIN_FLOOR_Z + 0.003,
        held_half_extents=(0.02, 0.02, robot.HELD_LENGTH / 2),
        fixtures_at_centre=_bin(*_PLACE_CENTRE),
        descend_radius=0.03,
    )


# --- PegHole: a block with a square hole, 3 mm clearance per side for a round peg and a 45-degree chamfer (2 cm
# wide) at its mouth that guides a nearly aligned peg in; move above the hole, then descend. ---
_BLOCK_TOP = 0.12
_HOLE_DEPTH = 0.05
_HOLE_HALF = 0.015
_PEG_HALF = 0.012
_CHAMFER = 0.02  # width and height of the 45-degree funnel at the hole's mouth
_CHAMFER_FRICTION = 0.1  # a smooth chamfer lets a peg that lands on it slide in
#: The chamfer's face meets the block top this far inside the hole's edge, so no flat ledge is left at the rim
#: where a peg a few mm off axis could come to rest (it would then tip over when let go).
_CHAMFER_INSET = 0.0015
_PEG_CENTRE = np.array([0.55, -0.25])


def _holed_block(cx: float, cy: float) -> tuple[Box, ...]:
    outer, h = 0.08, _BLOCK_TOP - _HOLE_DEPTH
    ring_z, ring_h = h + _HOLE_DEPTH / 2, _HOLE_DEPTH / 2
    side = (outer - _HOLE_HALF) / 2
    off = _HOLE_HALF + side
    c, funnel = (0.35, 0.6, 0.4, 1.0), (0.3, 0.5, 0.35, 1.0)
    boxes = [
        Box((cx, cy, h / 2), (outer, outer, h / 2), (0.5, 0.5, 0.5, 1.0)),
        Box((cx - off, cy, ring_z), (side, outer, ring_h), c),
        Box((cx + off, cy, ring_z), (side, outer, ring_h), c),
        Box((cx, cy - off, ring_z), (_HOLE_HALF, side, ring_h), c),
        Box((cx, cy + off, ring_z), (_HOLE_HALF, side, ring_h), c),
    ]
    # Chamfer plates: inner face from the hole's edge at the block top, 45 degrees up and out.
    t, half_slope = 0.004, _CHAMFER * np.sqrt(2) / 2
    mid_r, mid_z = _HOLE_HALF - _CHAMFER_INSET + _CHAMFER / 2, _BLOCK_TOP + _CHAMFER / 2
    back = t / np.sqrt(2)  # the plate's centre sits half a thickness behind its inner face
    span = _HOLE_HALF + _CHAMFER + t
    for sign in (-1.0, 1.0):
        r = mid_r + back
        boxes.append(
            Box(
                (cx + sign * r, cy, mid_z - back),
                (half_slope, span, t),
                funnel,
                (0.0, -np.pi / 4 if sign > 0 else -3 * np.pi / 4, 0.0),
                _CHAMFER_FRICTION,
            )
        )
        boxes.append(
            Box(
                (cx, cy + sign * r, mid_z - back),
                (span, half_slope, t),
                funnel,
                (np.pi / 4 if sign > 0 else 3 * np.pi / 4, 0.0, 0.0),
                _CHAMFER_FRICTION,
            )
        )
    return tuple(boxes)


@dataclass(frozen=True)
class PegHoleTask(Task):
    required_depth: float = 0.03
    max_tilt: float = 0.15  # rad
    #: True from TIRL-PegHole-v1 on: success needs the grasp held, as Place's and every reward's success do.
    #: TIRL-PegHole-v0 counted a peg that had dropped out of the grasp into the hole.
    success_needs_grasp: bool = True

    def evaluate(self, keypoints, goal_offset, grasp_intact):
        xy = self.target_xy(goal_offset)
        tip = keypoints[-1]
        inside = bool(np.all(np.abs(tip[:2] - xy) <= _HOLE_HALF))
        depth = float(max(0.0, _BLOCK_TOP - tip[2])) if inside else 0.0
        tilt = float(_tilt(keypoints))
        dist = float(keypoint_distance(keypoints, self.desired_keypoints(goal_offset)))
        inserted = bool(depth >= self.required_depth and tilt <= self.max_tilt)
        return {
            "distance": dist,
            "grasp_intact": bool(grasp_intact),
            "tilt": tilt,
            "insertion_depth": depth,
            "inserted": inserted,
            "is_success": inserted and (bool(grasp_intact) or not self.success_needs_grasp),
        }

    def goal_reached(self, achieved, desired):
        a = np.asarray(achieved, dtype=np.float64)
        a = a.reshape(*a.shape[:-1], -1, 3)
        d = np.asarray(desired, dtype=np.float64)
        d = d.reshape(*d.shape[:-1], -1, 3)
        tip, hole_xy = a[..., -1, :], d[..., -1, :2]  # the desired tip sits on the hole's axis
        inside = np.all(np.abs(tip[..., :2] - hole_xy) <= _HOLE_HALF, axis=-1)
        depth = np.where(inside, np.maximum(0.0, _BLOCK_TOP - tip[..., 2]), 0.0)
        return (depth >= self.required_depth) & (_tilt(a) <= self.max_tilt)


def peg_hole_task(*, success_needs_grasp: bool = True) -> PegHoleTask:
    return PegHoleTask(
        success_needs_grasp=success_needs_grasp,
        name="peg_hole",
        goal_centre=_PEG_CENTRE.copy(),
        target_tip_z=_BLOCK_TOP - _HOLE_DEPTH + 0.01,
        held_half_extents=(_PEG_HALF, _PEG_HALF, robot.HELD_LENGTH / 2),
        held_rgba=(0.9, 0.75, 0.2, 1.0),
        fixtures_at_centre=_holed_block(*_PEG_CENTRE),
        # round, as robosuite's peg-in-hole: the keypoints lie on the peg's axis, so a plan
        # cannot see (or correct) the peg's turn about it, which a square peg must match
        held_shape="cylinder",
        descend_radius=0.01,
    )  # inside the chamfer's capture range (2 cm) with room to spare


_TASKS = {
    "TIRL-Place-v0": place_task,
    "TIRL-PegHole-v1": peg_hole_task,
    "TIRL-PegHole-v0": functools.partial(peg_hole_task, success_needs_grasp=False),
}


def task_for(env_id: str) -> Task:
    """The task behind a registered env id."""
    if env_id not in _TASKS:
        raise ValueError(f"unknown env id {env_id!r}; known: {sorted(_TASKS)}")
    return _TASKS[env_id]()


def success_needs_grasp(env_id: str) -> bool:
    """Whether the env's ``info["is_success"]`` asks for the grasp held (all but TIRL-PegHole-v0)."""
    return getattr(task_for(env_id), "success_needs_grasp", True)


def scene_fingerprint(env_id: str) -> str:
    """A short hash of everything geometric about a task (fixtures, target, held object, success rule), so
    caches of demos and results made in another scene are never reused for this one."""
    task = task_for(env_id)
    fields = {k: np.asarray(v).tolist() if isinstance(v, np.ndarray) else v for k, v in vars(task).items()}
    text = json.dumps({"type": type(task).__name__, **fields}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:12]
