"""Which goal-exact finish do the learned costs' plans get? (results/rule.txt)

    python -m benchmarks.studies.primitives.run [--costs lambda-rbf,lambda-mlp] [--seeds 0,1,2]
                                                [--workers 2] [--trained DIR] [--out DIR]

Each (env, cost, seed) is the gn/tuned cost, trained here or read from a paper grid's training cache
(``--trained``, the ``trained`` folder of ``tirl bench --preset paper``, which trains exactly these costs). It
plans the training demos' own tasks plain and under each weighting of ``tirl_irl.goal_exact`` and executes them
open loop in PyBullet. Writes ``primitives.md`` and ``.json`` into ``--out`` (default: this study's results/).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tirl_bench import grid, presets
from tirl_bench.pool import job_map
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.tasks import task_for
from tirl_irl.evaluate import episode_row, execute_plans
from tirl_irl.goal_exact import WEIGHTINGS
from tirl_irl.plan import plan

RESULTS = Path(__file__).resolve().parent / "results"
ENV_IDS = ("TIRL-Place-v0", "TIRL-PegHole-v0")
CANDIDATES = ("plain",) + WEIGHTINGS
SPEED_FACTOR, TIE_CM = 1.05, 0.005


def trained_cost(env_id: str, cost_name: str, seed: int, trained: Path | None, scratch: Path):
    """The gn/tuned cost of (env, cost, context c, seed): from a grid's training cache, else trained (and kept
    in ``scratch``, the same cache layout)."""
    cell = grid.Cell(env_id, cost_name, "c", seed, presets.Variant())
    method = grid.method_for(cell, presets.get("paper"))
    root = trained.parent if trained is not None else scratch
    cache = grid.trained_cache(root, cell, method)
    demos = None if (cache / "training.json").is_file() else grid.training_demos(scratch, env_id, "c", seed)
    method.train(demos, seed, cache=cache)
    return method.cost


def one_run(job: tuple) -> list[dict]:
    env_id, cost_name, seed, trained, scratch = job
    torch.set_num_threads(1)
    cost = trained_cost(env_id, cost_name, seed, trained, scratch)
    tasks = grid.train_tasks("c", seed)
    task = task_for(env_id)
    out = []
    for cand in CANDIDATES:
        finish = {"finish": "plain"} if cand == "plain" else {"finish": "goal-exact", "weighting": cand}
        plans = [
            plan(cost, goal=task.desired_keypoints(t.goal_offset)[None], duration=t.duration, **finish) for t in tasks
        ]
        rows = [episode_row(r) for r in execute_plans(env_id, tasks, [p.joint_positions[0] for p in plans])]
        out += [{"env": env_id, "cost": cost_name, "seed": seed, "candidate": cand, **r} for r in rows]
    return out


def plan_times(cost, env_id: str, n: int = 60) -> dict:
    """ms per single plan (B = 1, as the replanner plans), plain and goal-exact, interleaved; median and p99."""
    goal = task_for(env_id).desired_keypoints((0.02, -0.01))[None]
    times = {"plain": [], "goal-exact": []}
    for _ in range(n):
        for finish in times:
            t0 = time.perf_counter()
            plan(cost, goal=goal, duration=4.0, finish=finish)
            times[finish].append(1e3 * (time.perf_counter() - t0))
    return {k: {"median_ms": float(np.median(v)), "p99_ms": float(np.percentile(v, 99))} for k, v in times.items()}


def summarise(rows: list[dict]) -> dict:
    """Per (env, cost, candidate), pooled over seeds: final distance (cm), success (%), speed error (cm²)."""
    out = {}
    for key in sorted({(r["env"], r["cost"], r["candidate"]) for r in rows}):
        rs = [r for r in rows if (r["env"], r["cost"], r["candidate"]) == key]
        out["|".join(key)] = {
            "final_cm": 100 * float(np.mean([r["final_distance"] for r in rs])),
            "success_pct": 100 * float(np.mean([r["success"] and r["grasp_intact"] for r in rs])),
            "speed_cm2": 1e4 * float(np.mean([r["speed_error"] for r in rs])),
            "n": len(rs),
        }
    return out


def choose(summary: dict) -> tuple[str, dict]:
    """The rule: pass = success >= plain's and speed error <= 1.05x plain's on every (env, cost); the lowest
    mean final distance wins, within 0.005 cm the first in WEIGHTINGS' order; 'plain' if none passes."""
    pairs = sorted({tuple(k.split("|")[:2]) for k in summary})
    verdicts = {}
    for cand in WEIGHTINGS:
        ok = all(
            summary[f"{e}|{c}|{cand}"]["success_pct"] >= summary[f"{e}|{c}|plain"]["success_pct"]
            and summary[f"{e}|{c}|{cand}"]["speed_cm2"] <= SPEED_FACTOR * summary[f"{e}|{c}|plain"]["speed_cm2"]
            for e, c in pairs
        )
        mean = float(np.mean([summary[f"{e}|{c}|{cand}"]["final_cm"] for e, c in pairs]))
        verdicts[cand] = {"passes": ok, "mean_final_cm": mean}
    passing = [c for c in WEIGHTINGS if verdicts[c]["passes"]]
    if not passing:
        return "plain", verdicts
    low = min(verdicts[c]["mean_final_cm"] for c in passing)
    return next(c for c in passing if verdicts[c]["mean_final_cm"] <= low + TIE_CM), verdicts


def to_markdown(summary: dict, chosen: str, verdicts: dict, times: dict) -> str:
    L = [
        "# Goal-exact finish: the training demos' own tasks (results/rule.txt)",
        "",
        "Pooled over seeds; success with the grasp held; speed error against the expert.",
        "",
        "| env | cost | candidate | final cm | success % | speed error cm² | n |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, v in summary.items():
        e, c, cand = k.split("|")
        L.append(
            f"| {e.split('-')[1]} | {c} | {cand} | {v['final_cm']:.3f} | {v['success_pct']:.1f} | {v['speed_cm2']:.3f} | {v['n']} |"
        )
    L += ["", "| candidate | passes | mean final cm |", "|---|---|---|"]
    L += [f"| {c} | {v['passes']} | {v['mean_final_cm']:.4f} |" for c, v in verdicts.items()]
    L += ["", f"**Chosen: {chosen}.**", "", "Plan time, one task (B = 1), 4 s, interleaved, 1 thread (ms):", ""]
    L += ["| env | cost | plain median / p99 | goal-exact median / p99 |", "|---|---|---|---|"]
    for k, v in times.items():
        e, c = k.split("|")
        p, g = v["plain"], v["goal-exact"]
        L.append(
            f"| {e.split('-')[1]} | {c} | {p['median_ms']:.2f} / {p['p99_ms']:.2f} | {g['median_ms']:.2f} / {g['p99_ms']:.2f} |"
        )
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--costs", default="lambda-rbf,lambda-mlp")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trained", type=Path, default=None, help="a paper grid's trained/ folder")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    costs = [c for c in args.costs.split(",") if c]
    bad = [c for c in costs if c not in ("lambda-rbf", "lambda-mlp", "rbf", "dtw-rbf", "mlp")]
    if bad or not costs:
        ap.error(f"--costs: unknown {bad}; known: lambda-rbf, lambda-mlp, rbf, dtw-rbf, mlp")
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds must be comma-separated whole numbers, got {args.seeds!r}")
    if args.workers < 1:
        ap.error("--workers must be >= 1")
    if args.trained is not None and not args.trained.is_dir():
        ap.error(f"--trained: {args.trained} is not a folder")
    scratch = args.out / "scratch"
    jobs = [(e, c, s, args.trained, scratch) for e in ENV_IDS for c in costs for s in seeds]
    with job_map(args.workers) as run_all:
        rows = [r for rs in run_all(one_run, jobs) for r in rs]
    summary = summarise(rows)
    chosen, verdicts = choose(summary)
    torch.set_num_threads(1)
    times = {
        f"{e}|{c}": plan_times(trained_cost(e, c, seeds[0], args.trained, scratch), e) for e in ENV_IDS for c in costs
    }
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"summary": summary, "verdicts": verdicts, "chosen": chosen, "plan_times": times, "rows": rows}
    atomic_write_bytes(args.out / "primitives.json", json.dumps(report, indent=1).encode())
    atomic_write_bytes(args.out / "primitives.md", to_markdown(summary, chosen, verdicts, times).encode())
    print(to_markdown(summary, chosen, verdicts, times))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
