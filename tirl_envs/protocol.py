"""The paper's meta-test protocol (Sec. IV-C): test tasks, and executing a plan or policy on them."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from tirl_envs import check_env_id, kinematics, measures, robot
from tirl_envs import perturbations as perturbations_mod
from tirl_envs.envs.base import check_duration, check_goal_offset, horizon_for, with_backend
from tirl_envs.expert import expert_plan
from tirl_envs.rollout import PlanFollower, run_episode
from tirl_envs.spec import PAPER_BINS_CM, PAPER_DURATIONS, PAPER_GOALS_PER_BIN  # noqa: E402,F401
from tirl_envs.tasks import keypoint_distance, task_for


@dataclass(frozen=True)
class Task:
    duration: float  # s
    goal_offset: tuple[float, float]  # m, from the task's goal centre
    bin_cm: float  # distance of the goal from the centre, cm
    #: m: the flange starts this far from the usual start pose, still pointing down (the ``start_q`` reset
    #: option, solved for each backend's arm by ``start_q_for``); None: the usual start
    start_offset: tuple[float, float, float] | None = None
    #: what acts on the episode (``tirl_envs.perturbations`` objects), drawn from the episode's seed
    perturbations: tuple = ()
    #: m: a post stands here (``tirl_envs.obstacles``; the env is made with ``obstacle=True``); None: no post
    obstacle: tuple[float, float] | None = None


@dataclass
class EpisodeResult:
    task: Task
    final_distance: float  # m, mean keypoint distance at the last step
    success: bool
    keypoints: np.ndarray  # (T+1, K, 3) m, executed
    speed_error: float  # m^2, MSE of executed keypoints vs the expert's at this task and duration
    final_info: dict
    #: m, mean keypoint distance of the plan's last state in the kinematic model (NaN for a policy): what
    #: the paper's appendix measures, before physics.
    planned_distance: float = float("nan")
    #: ``tirl_envs.measures``: the peak contact force between the held object and the fixtures (N), the
    #: flange's mean squared jerk (m^2/s^6), and the arrival time minus the commanded end (s; NaN: no arrival)
    peak_contact_force: float = float("nan")
    flange_jerk: float = float("nan")
    arrival_error: float = float("nan")


def test_tasks(
    env_id: str,
    seed: int = 0,
    *,
    durations: Sequence[float] = PAPER_DURATIONS,
    bins_cm: Sequence[float] = PAPER_BINS_CM,
    goals_per_bin: int = PAPER_GOALS_PER_BIN,
) -> list[Task]:
    """Meta-test tasks: every duration x bin, each with its own ``goals_per_bin`` goals at exactly
    ``bin_cm`` from the centre in a uniformly random direction. 150 tasks by default."""
    check_env_id(env_id)
    if goals_per_bin < 1:
        raise ValueError(f"goals_per_bin must be >= 1, got {goals_per_bin}")
    for d in durations:
        check_duration(d)
    tasks = []
    rng = np.random.default_rng([seed, 7])
    for d in durations:
        for b in bins_cm:
            for _ in range(goals_per_bin):
                angle = rng.uniform(0, 2 * np.pi)
                offset = check_goal_offset(b / 100 * np.array([np.cos(angle), np.sin(angle)]))
                tasks.append(Task(float(d), (float(offset[0]), float(offset[1])), float(b)))
    return tasks


@lru_cache(maxsize=4096)
def _expert_keypoints(
    env_id: str, duration: float, goal_offset: tuple[float, float], control_hz: float, backend: str, start=None
) -> np.ndarray:
    start_q = None if start is None else start_q_for(start, backend)
    return expert_plan(env_id, duration, goal_offset, control_hz=control_hz, backend=backend, start_q=start_q)[1]


def expert_keypoints(
    env_id: str, task: Task, *, control_hz: float = robot.CONTROL_HZ, backend: str = "pybullet"
) -> np.ndarray:
    """The expert's (unwarped) keypoint trajectory (T+1, K, 3) for a task, from the task's start: the target
    speed."""
    start = None if task.start_offset is None else tuple(task.start_offset)
    return _expert_keypoints(
        env_id, float(task.duration), tuple(task.goal_offset), float(control_hz), robot.check_backend(backend), start
    ).copy()


@lru_cache(maxsize=4096)
def _start_q(start_offset: tuple[float, float, float], backend: str) -> np.ndarray:
    arm = robot.arm(backend)
    flange = robot.START_EE_POSITION + np.asarray(start_offset, dtype=np.float64)
    return kinematics.solve_ik(flange[None], robot.EE_DOWN, arm.start_q, backend=backend)[0]


def start_of(task: Task, backend: str = "pybullet") -> np.ndarray | None:
    """The task's start joints for the backend's arm, or None for the usual start pose."""
    return None if task.start_offset is None else start_q_for(task.start_offset, backend)


def start_q_for(start_offset, backend: str = "pybullet") -> np.ndarray:
    """The backend's joints (7,) with the flange ``start_offset`` (3,) m from the usual start, pointing down
    (IK from the usual start; raises if the pose is out of reach)."""
    return _start_q(tuple(float(v) for v in start_offset), robot.check_backend(backend)).copy()


def env_kwargs_for(tasks, env_kwargs: dict | None) -> dict:
    """``env_kwargs`` with ``obstacle=True`` when a task has a post: the env the tasks run in."""
    kwargs = dict(env_kwargs or {})
    return {**kwargs, "obstacle": True} if any(t.obstacle is not None for t in tasks) else kwargs


def execute(
    env_id: str,
    task: Task,
    joint_plan: np.ndarray | None = None,
    *,
    policy: Callable[[dict], np.ndarray] | None = None,
    env=None,
    env_kwargs: dict | None = None,
    backend: str | None = None,
    perturbations=None,
    seed: int | None = None,
) -> EpisodeResult:
    """Execute a joint plan (T+1, 7) for the backend's arm, or a policy obs -> action, on one task in physics.

    ``perturbations`` (``tirl_envs.perturbations`` objects or names) act on the episode, drawn from ``seed``.
    The speed error is measured against the expert at the env's own phase, so after a speed change it is
    the error against the new schedule.

    ``env`` reuses an env instance; otherwise one is made with ``env_kwargs`` (e.g. ``{"compliant": False}``).
    ``backend`` (default: the env's, else ``env_kwargs``', else ``"pybullet"``) must agree with both."""
    check_env_id(env_id)
    if (joint_plan is None) == (policy is None):
        raise ValueError("give exactly one of joint_plan or policy")
    env_kwargs = with_backend(env_kwargs, backend, env.unwrapped.backend if env is not None else None)
    backend = env_kwargs.get("backend", "pybullet")
    own = env is None
    if task.obstacle is not None and env is not None and not getattr(env.unwrapped, "obstacle", False):
        raise ValueError("this task has a post: execute it in an env made with obstacle=True (env_kwargs_for)")
    env_kwargs = env_kwargs_for([task], env_kwargs)
    env = (
        env if env is not None else gym.make(env_id, **env_kwargs, duration=task.duration, goal_offset=task.goal_offset)
    )
    try:
        options = {"duration": task.duration, "goal_offset": task.goal_offset}
        if task.obstacle is not None:
            options["obstacle"] = task.obstacle
        if task.start_offset is not None:
            options["start_q"] = start_q_for(task.start_offset, backend)
        acting = tuple(task.perturbations) + tuple(perturbations_mod.parse(perturbations))
        if acting:
            options["perturbations"] = acting
        if joint_plan is not None:
            horizon = horizon_for(task.duration, env.unwrapped.control_hz)
            plan = np.asarray(joint_plan, dtype=np.float64)
            if plan.ndim != 2 or len(plan) != horizon + 1:
                raise ValueError(
                    f"joint plan for a {task.duration} s task must have shape ({horizon + 1}, 7), got {plan.shape}"
                )
            policy = PlanFollower(plan, env.unwrapped.max_delta, backend=backend, start_q=options.get("start_q"))
        traj = run_episode(env, policy, seed=seed, options=options)
        peak_force, hz = env.unwrapped.peak_contact_force, env.unwrapped.control_hz
    finally:
        if own:
            env.close()
    ref = expert_keypoints(env_id, task, control_hz=env.unwrapped.control_hz, backend=backend)
    if len(ref) == len(traj.keypoints) and np.array_equal(traj.phases, np.arange(len(ref)) / (len(ref) - 1)):
        speed_error = float(np.mean((traj.keypoints - ref) ** 2))
    else:  # another schedule (a speed change): the expert at the env's phase
        at = traj.phases * (len(ref) - 1)
        flat = ref.reshape(len(ref), -1)
        resampled = np.stack([np.interp(at, np.arange(len(ref)), flat[:, i]) for i in range(flat.shape[1])], axis=1)
        speed_error = float(np.mean((traj.keypoints - resampled.reshape(traj.keypoints.shape)) ** 2))
    info = traj.final_info
    planned = float("nan")
    if joint_plan is not None:
        desired = task_for(env_id).desired_keypoints(task.goal_offset)
        planned = float(keypoint_distance(kinematics.keypoints_np(plan[-1], backend), desired))
    return EpisodeResult(
        task,
        float(info["distance"]),
        bool(info["is_success"]),
        traj.keypoints,
        speed_error,
        info,
        planned,
        peak_force,
        measures.flange_jerk(traj.joint_positions, hz, backend),
        measures.arrival_error(traj.successes, hz),
    )
