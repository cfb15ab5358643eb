"""Open loop against replanning under each perturbation: one question, one table.

    python -m benchmarks.closed_loop [--seeds 0,1,2] [--goals-per-bin 2] [--epochs 1000] [--workers 2]

For each env and seed: λ-RBF under gn/tuned is trained on context c (``--epochs``; the paper preset's is
9000), then planned open loop (the paper's way) and run by ``tirl_irl.closed_loop.Replanner`` (replanning
every step) on the protocol's test tasks (durations 2, 4, 6 s, bins 1, 3, 5 cm, ``--goals-per-bin`` goals
each), with no perturbation and with each of ``tirl_envs.perturbations.NAMES`` (task i's drawn from seed i).
Prints mean final distance (cm), success (%) and speed error per cell, the plans' wall time (median and 99th
percentile, 1 thread), and for the speed change the achieved end time against the commanded one.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CONDITIONS = ("none", "goal-shift", "push", "speed-change", "speed-up", "noise", "latency", "mass-friction")


def _perturbations(condition: str):
    from tirl_envs.perturbations import SpeedChange

    if condition == "none":
        return None
    if condition == "speed-up":  # 4 -> 6 s pace at 40%, the slower change
        return [SpeedChange(at=0.4, duration=6.0)]
    return [condition]


def one_run(env_id: str, seed: int, goals_per_bin: int, epochs: int) -> dict:
    import torch

    torch.set_num_threads(1)
    import gymnasium as gym

    from tirl_envs import demos, protocol
    from tirl_envs.tasks import task_for
    from tirl_irl.closed_loop import Replanner
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.rules import settings_for

    cost, _ = fit("lambda-rbf", demos.collect(env_id, "c", seed), settings_for("lambda-rbf", epochs=epochs), seed=seed)
    tasks = protocol.test_tasks(env_id, seed, durations=(2.0, 4.0, 6.0), goals_per_bin=goals_per_bin)
    env = gym.make(env_id)
    out, plan_ms, ends = {}, [], []
    try:
        for condition in CONDITIONS:
            pert = _perturbations(condition)
            for controller in ("open-loop", "replan"):
                rows = []
                for i, task in enumerate(tasks):
                    kw = {"perturbations": pert, "seed": i} if pert else {}
                    if controller == "open-loop":
                        goal = task_for(env_id).desired_keypoints(task.goal_offset)[None]
                        joints = plan(cost, goal=goal, duration=task.duration).joint_positions[0]
                        r = protocol.execute(env_id, task, joints, env=env, **kw)
                    else:
                        policy = Replanner(cost)
                        r = protocol.execute(env_id, task, policy=policy, env=env, **kw)
                        plan_ms += [1e3 * s for s in policy.replan_times]
                    rows.append((r.final_distance, r.success, r.speed_error))
                    if condition.startswith("speed"):  # the last step that still moved the object > 1 mm
                        moved = np.linalg.norm(np.diff(r.keypoints, axis=0), axis=-1).max(axis=-1) > 1e-3
                        last = int(np.flatnonzero(moved)[-1]) + 1 if moved.any() else 0
                        ends.append((controller, len(r.keypoints) - 1, last))
                out[(condition, controller)] = [float(np.mean(c)) for c in zip(*rows)]
    finally:
        env.close()
    return {"env": env_id, "seed": seed, "cells": out, "plan_ms": plan_ms, "ends": ends}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default %(default)s)")
    ap.add_argument("--goals-per-bin", type=int, default=2, help="goals per (duration, bin) (default %(default)s)")
    ap.add_argument("--epochs", type=int, default=1000, help="λ-RBF training epochs (default %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(e, s) for e in ("TIRL-Place-v0", "TIRL-PegHole-v1") for s in seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(one_run, *zip(*jobs), [args.goals_per_bin] * len(jobs), [args.epochs] * len(jobs)))
    print(
        f"λ-RBF gn/tuned, {args.epochs} epochs, context c, seeds {seeds}, {args.goals_per_bin} goals per bin; "
        f"{time.perf_counter() - t0:.0f} s wall\n"
    )
    print(
        "| perturbation | env | open loop cm | open loop % | replan cm | replan % | speed error open / replan (cm²) |"
    )
    print("|---|---|---|---|---|---|---|")
    for condition in CONDITIONS:
        for env_id in ("TIRL-Place-v0", "TIRL-PegHole-v1"):
            mine = [r["cells"] for r in runs if r["env"] == env_id]
            o = np.mean([c[(condition, "open-loop")] for c in mine], axis=0)
            p = np.mean([c[(condition, "replan")] for c in mine], axis=0)
            print(
                f"| {condition} | {env_id.split('-')[1]} | {100 * o[0]:.2f} | {100 * o[1]:.1f} | {100 * p[0]:.2f} | "
                f"{100 * p[1]:.1f} | {1e4 * o[2]:.2f} / {1e4 * p[2]:.2f} |"
            )
    ms = [m for r in runs for m in r["plan_ms"]]
    print(
        f"\nreplanning: {len(ms)} plans, median {statistics.median(ms):.2f} ms, 99th percentile "
        f"{np.percentile(ms, 99):.2f} ms (1 thread)"
    )
    for controller in ("open-loop", "replan"):
        gaps = [horizon - last for c, horizon, last in (e for r in runs for e in r["ends"]) if c == controller]
        print(
            f"speed changes, {controller}: the motion's last step is the new end's in {np.mean(np.abs(gaps) <= 1):.0%} "
            f"of {len(gaps)} episodes (within one step); mean gap {np.mean(gaps):.1f} steps"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
