"""Evaluate a cost on protocol tasks: plan through the model, execute the plan in physics, summarise."""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from tirl_envs import protocol, robot, same_task
from tirl_envs.envs.base import with_backend
from tirl_envs.perturbations import parse as parse_perturbations
from tirl_envs.tasks import task_for
from tirl_irl.costs import Cost
from tirl_irl.plan import plan


def episode_row(result: protocol.EpisodeResult) -> dict:
    t = result.task
    return {
        "duration": t.duration,
        "bin_cm": t.bin_cm,
        "goal_offset": list(t.goal_offset),
        "final_distance": result.final_distance,
        "planned_distance": result.planned_distance,
        "success": result.success,
        "speed_error": result.speed_error,
        # TIRL-PegHole-v0's success did not ask for the grasp, so the grasp at the end is kept beside it
        "grasp_intact": bool(result.final_info["grasp_intact"]),
        "peak_contact_force": result.peak_contact_force,  # N
        "flange_jerk": result.flange_jerk,  # m^2/s^6
        "arrival_error": result.arrival_error,  # s; NaN: never arrived for good
        # an env with a post (the obstacle split): whether the arm or the held object touched it
        **({"touched": bool(result.final_info["obstacle_touched"])} if "obstacle_touched" in result.final_info else {}),
    }


def summarise(rows: Sequence[dict]) -> dict:
    """Means over episodes: executed and planned (kinematic model) final distance in cm, success rate in
    [0, 1], speed error in m^2."""
    if not rows:
        return {
            "final_distance_cm_mean": float("nan"),
            "planned_distance_cm_mean": float("nan"),
            "success_rate": float("nan"),
            "success_with_grasp_rate": float("nan"),
            "speed_error_mean": float("nan"),
            "n": 0,
        }
    return {
        "final_distance_cm_mean": 100 * float(np.mean([r["final_distance"] for r in rows])),
        "planned_distance_cm_mean": 100 * float(np.mean([r.get("planned_distance", np.nan) for r in rows])),
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "success_with_grasp_rate": (
            float(np.mean([r["success"] and r["grasp_intact"] for r in rows]))
            if all("grasp_intact" in r for r in rows)
            else float("nan")
        ),
        "speed_error_mean": float(np.mean([r["speed_error"] for r in rows])),
        "n": len(rows),
    }


def group(rows: Sequence[dict], key: str) -> dict[str, dict]:
    groups: dict[float, list] = defaultdict(list)
    for r in rows:
        groups[r[key]].append(r)
    return {f"{k:g}": summarise(v) for k, v in sorted(groups.items())}


def evaluate(
    cost: Cost,
    env_id: str,
    tasks: Sequence[protocol.Task],
    *,
    steps: int | None = None,
    lr: float | None = None,
    inner: str | None = None,
    force_inner: bool = False,
    env_kwargs: dict | None = None,
    timings: dict | None = None,
    controller: str = "open-loop",
    replan_every: int = 1,
    perturbations=(),
    finish: str = "plain",
) -> list[protocol.EpisodeResult]:
    """Plan every task (batched per duration) and execute each plan in one env instance.

    ``controller``: ``"open-loop"`` (the paper's: plan once, execute blind) or ``"replan"``
    (``tirl_irl.closed_loop.Replanner``, replanning every ``replan_every`` steps). ``perturbations``
    (``tirl_envs.perturbations`` names or objects) act on every episode, task i's drawn from seed i.
    ``finish``: ``"plain"`` (the paper's plans) or ``"goal-exact"`` (ours, ``tirl_irl.goal_exact``), for
    either controller.

    ``timings`` (optional dict): the wall seconds spent planning and in physics are added to its ``"plan"``
    and ``"physics"`` entries, for the speed reports.

    ``inner``/``force_inner``/``steps``/``lr`` go to ``plan``; ``env_kwargs`` (e.g. ``{"compliant": False}``)
    to ``gym.make``. ``env_kwargs["backend"]`` (default: the backend the cost was trained on) picks the simulator
    and the arm planned for; ``env_kwargs["control_hz"]`` the rate, planned as ``round(duration * hz)`` steps
    (see the README's transfer section for how the phase carries across rates)."""
    if cost.env_id is not None and not same_task(cost.env_id, env_id):
        raise ValueError(f"this cost was trained on {cost.env_id!r}; evaluating it on {env_id!r} is refused")
    # the backend asked for, else the one the cost was trained on
    trained_on = (cost.training_info or {}).get("backend")
    env_kwargs = with_backend(env_kwargs, None if (env_kwargs or {}).get("backend") else trained_on)
    backend = env_kwargs.get("backend", "pybullet")
    hz = env_kwargs.get("control_hz", robot.CONTROL_HZ)
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    perturbations = parse_perturbations(perturbations)
    if controller == "replan":
        from tirl_irl.closed_loop import Replanner

        policy = Replanner(cost, every=replan_every, inner=inner, force_inner=force_inner, finish=finish)
        t0 = time.perf_counter()
        results = execute_policies(env_id, tasks, lambda d: policy, env_kwargs=env_kwargs, perturbations=perturbations)
        if timings is not None:
            timings["closed loop"] = timings.get("closed loop", 0.0) + time.perf_counter() - t0
        return results
    task = task_for(env_id)
    by_duration: dict[float, list[int]] = defaultdict(list)
    for i, t in enumerate(tasks):
        by_duration[t.duration].append(i)
    plans: dict[int, np.ndarray] = {}
    t0 = time.perf_counter()
    for duration, idx in by_duration.items():
        goals = np.stack([task.desired_keypoints(tasks[i].goal_offset) for i in idx])
        starts = [protocol.start_of(tasks[i], backend) for i in idx]
        q0 = (
            None
            if all(q is None for q in starts)
            else np.stack([robot.arm(backend).start_q if q is None else q for q in starts])
        )
        p = plan(
            cost,
            q0=q0,
            goal=goals,
            duration=duration,
            control_hz=hz,
            steps=steps,
            lr=lr,
            inner=inner,
            force_inner=force_inner,
            backend=backend,
            finish=finish,
            obstacles=[tasks[i].obstacle for i in idx],
        )
        plans.update({i: p.joint_positions[j] for j, i in enumerate(idx)})
    t1 = time.perf_counter()
    results = execute_plans(
        env_id, tasks, [plans[i] for i in range(len(tasks))], env_kwargs=env_kwargs, perturbations=perturbations
    )
    if timings is not None:
        timings["plan"] = timings.get("plan", 0.0) + t1 - t0
        timings["physics"] = timings.get("physics", 0.0) + time.perf_counter() - t1
    return results


def execute_plans(
    env_id: str,
    tasks: Sequence[protocol.Task],
    plans: Sequence[np.ndarray],
    *,
    env_kwargs: dict | None = None,
    perturbations=(),
) -> list[protocol.EpisodeResult]:
    """Execute one joint plan per task in physics, in one env instance (``perturbations``: task i's drawn
    from seed i)."""
    if len(plans) != len(tasks):
        raise ValueError(f"got {len(plans)} plans for {len(tasks)} tasks; give one plan per task")
    env = gym.make(env_id, **protocol.env_kwargs_for(tasks, env_kwargs))
    try:
        return [
            protocol.execute(env_id, t, p, env=env, **_perturbed(perturbations, i, t))
            for i, (t, p) in enumerate(zip(tasks, plans))
        ]
    finally:
        env.close()


def execute_policies(
    env_id: str,
    tasks: Sequence[protocol.Task],
    policy_for: Callable[[float], Callable],
    *,
    env_kwargs: dict | None = None,
    perturbations=(),
) -> list[protocol.EpisodeResult]:
    """Run a closed-loop policy on every task in one env instance; ``policy_for(duration)`` gives the
    obs -> action callable for an episode of that duration (e.g. ``BCPolicy.for_duration``)."""
    env = gym.make(env_id, **protocol.env_kwargs_for(tasks, env_kwargs))
    try:
        return [
            protocol.execute(env_id, t, policy=policy_for(t.duration), env=env, **_perturbed(perturbations, i, t))
            for i, t in enumerate(tasks)
        ]
    finally:
        env.close()


CONTROLLERS = ("open-loop", "replan")


def _perturbed(perturbations, index: int, task: protocol.Task) -> dict:
    """The execute() arguments of task ``index``: its perturbations (and the task's own) drawn from seed
    ``index``, or none."""
    if not perturbations and not task.perturbations:
        return {}
    return {"perturbations": perturbations, "seed": index}


def report(results: Sequence[protocol.EpisodeResult]) -> dict:
    rows = [episode_row(r) for r in results]
    return {
        "summary": summarise(rows),
        "by_duration": group(rows, "duration"),
        "by_bin": group(rows, "bin_cm"),
        "episodes": rows,
    }


def format_table(title: str, groups: dict[str, dict], unit: str) -> str:
    lines = [f"{title:>10} | {'dist cm':>8} | {'success':>7} | {'speed err cm^2':>14} | {'n':>4}"]
    for k, s in groups.items():
        lines.append(
            f"{k + unit:>10} | {s['final_distance_cm_mean']:8.2f} | {100 * s['success_rate']:6.1f}% | "
            f"{1e4 * s['speed_error_mean']:14.3f} | {s['n']:4d}"
        )
    return "\n".join(lines)
