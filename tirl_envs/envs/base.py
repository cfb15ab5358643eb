"""Shared machinery of the TIRL envs: argument checks, the control loop, observations and rewards.

Each concrete env (``place.py``, ``peg_hole.py``) only picks its task and documents it.
"""

from __future__ import annotations

import math
import numbers
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tirl_envs import obstacles, robot
from tirl_envs import perturbations as perturbations_mod
from tirl_envs.backends import COMPLIANT, STIFF, PyBulletBackend
from tirl_envs.tasks import Task, keypoint_distance

DURATION_RANGE = (1.0, 10.0)  # s
MAX_GOAL_OFFSET = 0.08  # m
#: The joint speed limit that bounds an action: ``max_delta = MAX_JOINT_SPEED / control_hz``.
MAX_JOINT_SPEED = 2.0  # rad/s
#: ``reward_type`` values. ``dense``: −distance (m), the default. ``dense-grasp``: −distance − LOST_PENALTY
#: while the grasp is lost + SUCCESS_BONUS on success. ``sparse``: 0 on success, else −1 (goal-env style).
#: ``staged``: a hand-designed reward that carries the task's strategy (``staged_reward``).
#: Success in a reward = the task's goal test on the (relabelled) goals and the grasp intact.
REWARD_TYPES = ("dense", "dense-grasp", "sparse", "staged")
LOST_PENALTY = 1.0
SUCCESS_BONUS = 1.0


def _is_real(x: Any) -> bool:
    """A real number: Python or NumPy int/float, not a bool, a string or a complex number."""
    return isinstance(x, (numbers.Real, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def check_duration(duration: Any) -> float:
    if not _is_real(duration):
        raise ValueError(
            f"duration must be a real number of seconds in {list(DURATION_RANGE)} (not a string or "
            f"bool), got {duration!r}"
        )
    d = float(duration)
    if not math.isfinite(d) or not DURATION_RANGE[0] <= d <= DURATION_RANGE[1]:
        raise ValueError(f"duration must be a finite number of seconds in {list(DURATION_RANGE)}, got {duration!r}")
    return d


def shifted_goal(offset: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """A goal offset moved by a goal shift, kept in the workspace: a shift that would leave the disc of
    ``MAX_GOAL_OFFSET`` ends on its edge, in the shift's direction from the centre."""
    g = np.asarray(offset, dtype=np.float64) + np.asarray(shift, dtype=np.float64)
    n = float(np.linalg.norm(g))
    return g if n <= MAX_GOAL_OFFSET else g * (MAX_GOAL_OFFSET / n)


def check_goal_offset(goal_offset: Any) -> np.ndarray:
    try:
        raw = np.asarray(goal_offset)
    except (TypeError, ValueError):
        raise ValueError(f"goal_offset must be (dx, dy) in metres, got {goal_offset!r}") from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"goal_offset must be two real numbers (dx, dy) in metres, got {goal_offset!r}")
    g = raw.astype(np.float64)
    if g.shape != (2,):
        raise ValueError(f"goal_offset must have shape (2,) = (dx, dy) in metres, got shape {g.shape}")
    if not np.all(np.isfinite(g)) or np.linalg.norm(g) > MAX_GOAL_OFFSET + 1e-12:
        raise ValueError(f"goal_offset must be finite with norm <= {MAX_GOAL_OFFSET} m, got {g.tolist()}")
    return g


def check_control_hz(control_hz: Any) -> tuple[float, int]:
    if not _is_real(control_hz):
        raise ValueError(f"control_hz must be a real number that divides {robot.PHYSICS_HZ:g} Hz, got {control_hz!r}")
    hz = float(control_hz)
    ratio = robot.PHYSICS_HZ / hz if hz > 0 and math.isfinite(hz) else float("nan")
    if not math.isfinite(ratio) or ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(
            f"control_hz must give a whole number of {robot.PHYSICS_HZ:g} Hz physics substeps "
            f"(e.g. 1, 2, 4, 5, 10, 20), got {control_hz!r}"
        )
    return hz, int(round(ratio))


def with_backend(env_kwargs: dict | None, *backends: str | None) -> dict:
    """A copy of ``env_kwargs`` with its backend resolved from ``env_kwargs["backend"]`` and ``backends``
    (``None`` entries say nothing); refuses two different names. PyBullet, the default, is left out, so the
    kwargs (and the demo files that record them) are those of before the backends existed."""
    kwargs = dict(env_kwargs or {})
    named = {b for b in (kwargs.pop("backend", None), *backends) if b is not None}
    if len(named) > 1:
        raise ValueError(f"the backends named disagree: {sorted(named, key=str)}; give one")
    chosen = robot.check_backend(named.pop() if named else "pybullet")
    return {**kwargs, "backend": chosen} if chosen != "pybullet" else kwargs


def horizon_for(duration: float, control_hz: float) -> int:
    """Number of control steps in an episode of ``duration`` seconds: ``round(duration * control_hz)`` >= 1."""
    horizon = int(round(duration * control_hz))
    if horizon < 1:
        raise ValueError(
            f"duration {duration:g} s at control_hz {control_hz:g} gives {horizon} control steps; an "
            f"episode needs at least 1 (duration >= {0.5 / control_hz:g} s at this rate)"
        )
    return horizon


def check_action(action: Any) -> np.ndarray:
    """Joint deltas (7,) as float64; refuses strings, bools, complex numbers, wrong shapes and NaN/inf."""
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError):
        raw = np.asarray(None)
    if raw.dtype.kind not in "iuf":
        raise ValueError(
            f"action must be {robot.N_JOINTS} real numbers (joint-position deltas in rad); got "
            f"{type(action).__name__} of dtype {raw.dtype}"
        )
    a = raw.astype(np.float64)
    if a.shape != (robot.N_JOINTS,):
        raise ValueError(f"action must have shape ({robot.N_JOINTS},) joint-position deltas (rad), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (no NaN or inf), got {a.tolist()}")
    return a


# Bounds of obs["observation"] = [q (7), qd (7), keypoints (K*3), phase]: joint limits, a generous joint-speed
# bound, a 3 m workspace cube and phase in [0, 1].
_KD = robot.KEYPOINT_DIM
OBSERVATION_LOW = np.concatenate([robot.JOINT_LOWER, np.full(robot.N_JOINTS, -50.0), np.full(_KD, -3.0), [0.0]]).astype(
    np.float32
)
OBSERVATION_HIGH = np.concatenate([robot.JOINT_UPPER, np.full(robot.N_JOINTS, 50.0), np.full(_KD, 3.0), [1.0]]).astype(
    np.float32
)


def check_start_q(start_q: Any, arm: robot.Arm) -> np.ndarray:
    """A start configuration (7,) rad within the arm's joint limits (the ``start_q`` reset option)."""
    try:
        q = np.asarray(start_q, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"start_q must be {robot.N_JOINTS} joint angles in rad, got {start_q!r}") from None
    if q.shape != (robot.N_JOINTS,) or not np.all(np.isfinite(q)):
        raise ValueError(f"start_q must be {robot.N_JOINTS} finite joint angles in rad, got shape {q.shape}")
    if not np.array_equal(arm.clamp(q), q):
        raise ValueError(f"start_q {np.round(q, 4).tolist()} is outside the {arm.name}'s joint limits")
    return q


def make_observation(q, qd, keypoints, phase: float, desired_keypoints) -> dict:
    """The env's Dict observation from measured state: the one place it is built (the env, datasets and
    policies trained on demos all use it, so they see bitwise the same float32 arrays)."""
    kp = np.asarray(keypoints, dtype=np.float64).ravel()
    return {
        "observation": np.clip(
            np.concatenate([q, qd, kp, [phase]]).astype(np.float32), OBSERVATION_LOW, OBSERVATION_HIGH
        ),
        "achieved_goal": kp.astype(np.float32),
        "desired_goal": np.asarray(desired_keypoints, dtype=np.float64).ravel().astype(np.float32),
    }


def staged_reward(task: Task, achieved_goal, desired_goal, intact: np.ndarray, success: np.ndarray) -> np.ndarray:
    """The ``staged`` reward, in the style of robosuite's staged rewards: the best of two stages, each a
    bounded progress, so that every stage pays more than the one before it.

    * carry, in [0, 0.5]: ``0.5 * (1 - tanh(5 d_above))``, d_above the keypoint distance to the goal's keypoints
      raised by ``task.approach_height`` (the expert's waypoint above the target);
    * descend, in [0.5, 1], once the tip is within ``task.descend_radius`` of the target horizontally:
      ``0.5 + 0.5 * (1 - tanh(5 d))``;
    * +1 on success (grasp intact); 0 while the grasp is lost, whatever the stage.

    It is the engineered-reward baseline: it tells the agent the strategy (go above, then down) that the
    learned costs are meant to infer from demonstrations."""
    a = np.asarray(achieved_goal, dtype=np.float64)
    d = np.asarray(desired_goal, dtype=np.float64)
    a3, d3 = a.reshape(*a.shape[:-1], -1, 3), d.reshape(*d.shape[:-1], -1, 3)
    above = d3 + np.array([0.0, 0.0, task.approach_height])
    carry = 0.5 * (1.0 - np.tanh(5.0 * keypoint_distance(a3, above)))
    near = np.linalg.norm(a3[..., -1, :2] - d3[..., -1, :2], axis=-1) < task.descend_radius
    descend = np.where(near, 0.5 + 0.5 * (1.0 - np.tanh(5.0 * keypoint_distance(a3, d3))), 0.0)
    return np.where(intact, np.maximum(carry, descend) + success, 0.0)


def info_column(info, key: str, n: int) -> np.ndarray:
    """info[key] for n goals (n, ...), from one info dict or a sequence of n of them (HER passes one per
    goal). Refuses a missing key with the HER hint, since SB3 hands compute_reward empty infos by default."""
    if isinstance(info, dict) or info is None:
        infos = [info or {}]  # no info: refused below, as a missing key
    else:
        infos = list(np.ravel(np.asarray(info, dtype=object)))
        if len(infos) != n or not all(isinstance(i, dict) for i in infos):
            raise ValueError(f"info must be one dict or {n} dicts (one per goal), got {type(info).__name__}")
    if not all(key in i for i in infos):
        raise ValueError(
            f"this reward needs info[{key!r}] for every goal (one info dict, or one per goal); with "
            f"SB3's HerReplayBuffer pass replay_buffer_kwargs={{'copy_info_dict': True}}"
        )
    values = np.stack([np.asarray(i[key]) for i in infos])
    return np.broadcast_to(values, (n, *values.shape[1:]))


def _make_backend(backend: str, compliance):
    if backend == "mujoco":  # imported only when asked for: robosuite and mujoco are an extra
        from tirl_envs.backends.mujoco_backend import MuJoCoBackend

        return MuJoCoBackend(compliance)
    return PyBulletBackend(compliance)


def _rebuild(cls, kwargs, spec=None):
    env = cls(**kwargs)
    env.spec = spec
    return env


class TIRLEnv(gym.Env):
    """Base class; see the env cards in ``place.py`` and ``peg_hole.py``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": robot.CONTROL_HZ}

    def __init__(
        self,
        task: Task,
        *,
        duration: float = 4.0,
        goal_offset=(0.0, 0.0),
        control_hz: float = robot.CONTROL_HZ,
        compliant: bool = True,
        reward_type: str = "dense",
        backend: str = "pybullet",
        render_mode: str | None = None,
        obstacle: bool = False,
    ) -> None:
        self.backend = robot.check_backend(backend)
        if not isinstance(obstacle, (bool, np.bool_)):
            raise ValueError(
                f"obstacle must be True (a post, obs['obstacle'], the reset option) or False, got {obstacle!r}"
            )
        self.obstacle = bool(obstacle)
        self.arm = robot.arm(backend)
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {list(REWARD_TYPES)}, got {reward_type!r}")
        self.reward_type = reward_type
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not isinstance(compliant, (bool, np.bool_)):
            raise ValueError(
                f"compliant must be True (the compliant 5 N grasp, the default) or False (the stiff "
                f"30 N grasp of the first build), got {compliant!r}"
            )
        self.compliant = bool(compliant)
        self.task = task
        self.render_mode = render_mode
        self.duration = check_duration(duration)
        self.goal_offset = check_goal_offset(goal_offset)
        self.control_hz, self.substeps = check_control_hz(control_hz)
        horizon_for(self.duration, self.control_hz)  # refuse a 0-step episode before any work
        # copies and unpickled envs are rebuilt from these (see __reduce__)
        self._init_kwargs = {
            "duration": self.duration,
            "goal_offset": tuple(self.goal_offset.tolist()),
            "control_hz": self.control_hz,
            "compliant": self.compliant,
            "reward_type": reward_type,
            "backend": backend,
            "render_mode": render_mode,
            **({"obstacle": True} if self.obstacle else {}),
        }
        self.metadata = {**self.metadata, "render_fps": self.control_hz}
        self.max_delta = MAX_JOINT_SPEED / self.control_hz
        self.action_space = spaces.Box(-self.max_delta, self.max_delta, shape=(robot.N_JOINTS,), dtype=np.float32)
        goal_box = spaces.Box(-3.0, 3.0, shape=(robot.KEYPOINT_DIM,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(OBSERVATION_LOW, OBSERVATION_HIGH, dtype=np.float32),
                "achieved_goal": goal_box,
                "desired_goal": goal_box,
                **({"obstacle": spaces.Box(-3.0, 3.0, shape=(3,), dtype=np.float32)} if self.obstacle else {}),
            }
        )
        self._backend = _make_backend(backend, COMPLIANT if self.compliant else STIFF)
        self._post_xy = obstacles.PARKED_XY
        self._backend.build(self._fixtures(self.goal_offset), task.held_half_extents, task.held_rgba, task.held_shape)
        if self.obstacle:
            self._backend.watch_touches(len(task.fixtures_at_centre))
        self._episode_duration = self.duration
        self._episode_offset = self.goal_offset
        self._schedule = perturbations_mod.Schedule()
        self._set_clock(horizon_for(self.duration, self.control_hz))
        self._pending: deque = deque()  # actions waiting out a latency
        self._scaled = False
        self._t = 0
        self._needs_reset = True  # reset() before step(), as Gymnasium's OrderEnforcing would enforce
        self._q_cmd = self.arm.start_q.copy()
        self._start_q = self._q_cmd.copy()
        self._q_applied = self._q_cmd.copy()
        self._desired = task.desired_keypoints(self.goal_offset)

    # -- episode parameters ------------------------------------------------------------------------
    @property
    def horizon(self) -> int:
        """Control steps in the current episode: ``round(duration * control_hz)``, or after a speed change the
        steps until the new end."""
        return self._horizon

    def _set_clock(self, horizon: int, at_step: int = 0, phase: float = 0.0) -> None:
        """From step ``at_step`` the phase runs linearly from ``phase`` to 1 at step ``horizon``."""
        self._horizon, self._clock_step, self._clock_phase = int(horizon), int(at_step), float(phase)

    def _phase(self, t: int) -> float:
        k, p0 = self._clock_step, self._clock_phase
        if t >= self._horizon:
            return 1.0  # exactly: after a speed change the sum below can round to 1 - 1e-16
        return p0 + (1.0 - p0) * (t - k) / (self._horizon - k)

    @property
    def elapsed_steps(self) -> int:
        """Control steps taken in the current episode."""
        return self._t

    @property
    def episode_duration(self) -> float:
        """The duration the episode was reset with (s); after a speed change it ends at ``end_time``."""
        return self._episode_duration

    @property
    def end_time(self) -> float:
        """When the episode ends (s): ``horizon / control_hz``."""
        return self.horizon / self.control_hz

    @property
    def perturbations(self) -> dict:
        """The current episode's perturbations as drawn at reset (name -> its drawn values; {} for none)."""
        return self._schedule.describe()

    @property
    def phase(self) -> float:
        """The episode's phase now, in [0, 1]: t / horizon, continuous through a speed change."""
        return self._phase(self._t)

    def measured_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured joint positions (7,) rad (as the encoders read them) and the held object's keypoints
        (K, 3) m (from physics), now."""
        return self._measured_joints()[0], self._backend.held_keypoints()

    @property
    def episode_start_q(self) -> np.ndarray:
        """The joints (7,) the episode started from, as commanded and read: ``arm.start_q`` unless the reset
        option ``start_q`` gave another."""
        return self._start_q.copy()

    @property
    def peak_contact_force(self) -> float:
        """The largest normal force (N) between the held object and the fixtures (Place's bin, PegHole's block,
        hole and chamfer) at any physics tick of the episode so far: what fragile parts feel."""
        return float(self._backend.peak_contact_force)

    @property
    def episode_goal_offset(self) -> np.ndarray:
        return self._episode_offset.copy()

    @property
    def desired_keypoints(self) -> np.ndarray:
        return self._desired.copy()

    # -- gym API -----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._check_open("reset")
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict with keys 'duration' and/or 'goal_offset', got {options!r}")
        options = dict(options or {})
        unknown = set(options) - {"goal_offset", "duration", "perturbations", "start_q", "obstacle"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)}; allowed: 'goal_offset', 'duration', 'perturbations', "
                "'start_q', 'obstacle'"
            )
        if "obstacle" in options and not self.obstacle:
            raise ValueError("the reset option 'obstacle' needs an env made with obstacle=True")
        # validate everything first, then apply: a refused reset leaves the env as it was
        duration = check_duration(options.get("duration", self.duration))
        horizon = horizon_for(duration, self.control_hz)
        offset = check_goal_offset(options.get("goal_offset", self.goal_offset))
        start_q = check_start_q(options["start_q"], self.arm) if "start_q" in options else self.arm.start_q
        post = options.get("obstacle")
        post_xy = obstacles.PARKED_XY if post is None else obstacles.check_post_xy(post)
        chosen = perturbations_mod.parse(options.get("perturbations"))
        schedule = perturbations_mod.draw(chosen, self.np_random, horizon, robot.PHYSICS_HZ)

        self._episode_duration, self._episode_offset = duration, offset
        self._post_xy = post_xy
        self._schedule = schedule
        self._set_clock(horizon)
        self._pending = deque(np.zeros(robot.N_JOINTS) for _ in range(schedule.latency))
        self._desired = self.task.desired_keypoints(self._episode_offset)
        self._t = 0
        self._start_q = start_q.copy()
        self._q_cmd = start_q.copy()  # in the encoders' frame: the arm is homed to read it
        self._q_applied = self._true_joints(self._q_cmd)  # what the servos track (behind the command under a lag)
        self._backend.set_link_change(schedule.link_change)
        self._backend.reset(self._q_applied, self._fixtures(self._episode_offset))
        if self._scaled or (schedule.mass_scale, schedule.friction_scale) != (1.0, 1.0):
            self._backend.scale_held_dynamics(schedule.mass_scale, schedule.friction_scale)
            self._scaled = (schedule.mass_scale, schedule.friction_scale) != (1.0, 1.0)
        self._needs_reset = False
        return self._observe()

    def step(self, action):
        self._check_open("step")
        a = check_action(action)
        if self._needs_reset:
            raise gym.error.ResetNeeded("Cannot call step() before reset(); call env.reset() first")
        if self._t >= self.horizon:
            raise gym.error.ResetNeeded("step() called after the episode ended (truncated); call env.reset()")
        self._perturb_before_step()
        if self._pending or self._schedule.latency:  # the action waits; an older one is applied
            self._pending.append(a)
            a = self._pending.popleft()
        if self._schedule.noise_std:
            a = a + self.np_random.normal(0.0, self._schedule.noise_std, robot.N_JOINTS)
        # Out-of-range deltas are clipped to the action box, like a joint speed limit.
        a = np.clip(a, -self.max_delta, self.max_delta)
        self._q_cmd = self.arm.clamp(self._q_cmd + a)
        target = self._true_joints(self._q_cmd)
        if self._schedule.lag_s:  # a first-order lag, updated every physics tick
            keep = np.exp(-1.0 / (robot.PHYSICS_HZ * self._schedule.lag_s))
            for _ in range(self.substeps):
                self._q_applied = keep * self._q_applied + (1.0 - keep) * target
                self._backend.set_joint_targets(self._q_applied)
                self._backend.step(1)
        else:
            self._q_applied = target
            self._backend.set_joint_targets(target)
            self._backend.step(self.substeps)
        self._t += 1
        obs, info = self._observe()
        # from the float32 observation, so that compute_reward on it gives exactly this reward (HER relies on it)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, False, self._t >= self.horizon, info

    def _perturb_before_step(self) -> None:
        """The schedule's events due before step ``_t``: a goal shift, a push, a speed change."""
        s, t = self._schedule, self._t
        if s.goal_shift is not None and s.goal_shift[0] == t:
            self._episode_offset = shifted_goal(self._episode_offset, s.goal_shift[1])
            self._desired = self.task.desired_keypoints(self._episode_offset)
            self._backend.move_fixtures(self._fixtures(self._episode_offset))
        if s.push is not None and s.push[0] == t:
            self._backend.push(s.push[1], s.push[2], s.push[3])
        if s.speed_change is not None and s.speed_change[0] == t:
            # the rest of the motion at the pace of a motion of the new duration; the phase runs on from here
            phase = self._phase(t)
            remaining = max(1, round((1.0 - phase) * s.speed_change[1] * self.control_hz))
            self._set_clock(t + remaining, t, phase)

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """The ``reward_type``'s reward, vectorised over leading dimensions of (…, K*3) goals; ``info`` is one
        info dict or one per goal (the grasp term needs ``grasp_intact``; ``dense`` needs no info)."""
        distance = keypoint_distance(achieved_goal, desired_goal)
        if self.reward_type == "dense":
            return -distance
        intact = info_column(info, "grasp_intact", distance.size).astype(bool).reshape(distance.shape)
        success = self.task.goal_reached(achieved_goal, desired_goal) & intact
        if self.reward_type == "sparse":
            return success.astype(np.float64) - 1.0
        if self.reward_type == "staged":
            return staged_reward(self.task, achieved_goal, desired_goal, intact, success)
        lost = ~intact
        return -distance - LOST_PENALTY * lost + SUCCESS_BONUS * success

    def render(self):
        self._check_open("render")
        if self.render_mode != "rgb_array":
            return None
        xy = self.task.target_xy(self._episode_offset)
        # look at the middle of the start (0.45, 0, 0.3) and the target
        return self._backend.render(320, 240, (0.5 * (0.45 + xy[0]), 0.5 * xy[1], 0.2))

    def close(self):
        self._backend.close()

    def __reduce__(self):
        """``copy``, ``deepcopy`` and ``pickle`` give a *new* env built from the same constructor arguments, with
        its own physics client (call ``reset`` on it); they never share or copy a physics world. ``gym.make``
        returns the env itself (no wrappers), so ``copy.copy(gym.make(id))`` is such a new env too."""
        return _rebuild, (type(self), dict(self._init_kwargs), self.spec)

    # -- internals ---------------------------------------------------------------------------------
    def _check_open(self, what: str) -> None:
        if self._backend.closed:
            raise gym.error.ClosedEnvironmentError(
                f"{what}() called on a closed {type(self).__name__}; make a new env with gym.make"
            )

    def _fixtures(self, goal_offset) -> list:
        """The task's fixtures for a goal, and the post last (an obstacle env's)."""
        boxes = self.task.fixtures(goal_offset)
        return boxes + [obstacles.post_box(self._post_xy)] if self.obstacle else boxes

    @property
    def obstacle_xy(self) -> tuple[float, float] | None:
        """Where the post stands (x, y) m (``PARKED_XY`` when the reset placed none); None without a post."""
        return self._post_xy if self.obstacle else None

    def _true_joints(self, q_encoder: np.ndarray) -> np.ndarray:
        """Joint angles in physics for encoder readings (an ``EncoderOffset`` makes them differ)."""
        off = self._schedule.joint_offset
        return q_encoder if off is None else q_encoder - off

    def _measured_joints(self) -> tuple[np.ndarray, np.ndarray]:
        q, qd = self._backend.joint_state()
        off = self._schedule.joint_offset
        return (q if off is None else q + off), qd

    def _observe(self):
        q, qd = self._measured_joints()
        kp = self._backend.held_keypoints()
        phase = self._phase(self._t)
        obs = make_observation(q, qd, kp, phase, self._desired)
        info = self.task.evaluate(kp, self._episode_offset, self._backend.grasp_intact)
        if self.obstacle:
            obs["obstacle"] = obstacles.observed(self._post_xy)
            info["obstacle_touched"] = bool(self._backend.touched)
            info["is_success"] = bool(info["is_success"] and not info["obstacle_touched"])
        info["phase"] = phase
        info["horizon"] = self.horizon
        info["keypoints"] = kp
        info["joint_positions"] = q
        info["joint_velocities"] = qd
        return obs, info
