"""The expert on every headroom split, before any method runs on them: a split counts only where it scores >= 95%.

    python -m benchmarks.hard_expert --workers 2                # every split, both envs, both backends
    python -m benchmarks.hard_expert --goals-per-bin 2 --backends pybullet   # a quick look

The ceiling is ``tirl_envs.expert.ExpertPolicy``: the scripted expert, planning from each episode's own start,
goal and duration, and on the model-mismatch split from the drawn encoder offsets and servo lag (privileged).
Beside it, on that split, the same expert planning with the known model (as every method must): what the
mismatch costs. Writes ``hard_expert.md`` and ``hard_expert.json`` (per split, env and backend: success %,
mean final distance, peak contact force, flange jerk, arrival error) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tirl_envs import LATEST_ENVS, protocol, robot, splits
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.expert import ExpertPolicy
from tirl_envs.version import provenance

BAR = 95.0  # % of a split's tasks the expert must solve


def run_job(env_id: str, split: str, backend: str, privileged: bool, goals_per_bin: int, seed: int) -> dict:
    import torch

    torch.set_num_threads(1)  # the IK of the plans: small tensors (tirl_irl.threads)
    t0 = time.perf_counter()
    tasks = splits.split_tasks(env_id, split, seed, goals_per_bin=goals_per_bin)
    rows = []
    for i, task in enumerate(tasks):
        r = protocol.execute(
            env_id, task, policy=ExpertPolicy(env_id, privileged=privileged), backend=backend, seed=seed * 100_000 + i
        )
        rows.append(
            {
                "success": r.success,
                "final_cm": 100 * r.final_distance,
                "peak_force_n": r.peak_contact_force,
                "jerk": r.flange_jerk,
                "arrival_s": r.arrival_error,
                "duration": task.duration,
                "bin_cm": task.bin_cm,
            }
        )
    arr = lambda k: np.array([row[k] for row in rows], dtype=np.float64)  # noqa: E731
    arrival = arr("arrival_s")
    return {
        "env": env_id,
        "split": split,
        "backend": backend,
        "privileged": privileged,
        "tasks": len(rows),
        "success_pct": 100 * float(np.mean(arr("success"))),
        "final_cm": float(np.mean(arr("final_cm"))),
        "peak_force_n": float(np.mean(arr("peak_force_n"))),
        "peak_force_n_max": float(np.max(arr("peak_force_n"))),
        "jerk": float(np.mean(arr("jerk"))),
        "arrival_s": float(np.nanmean(arrival)) if np.isfinite(arrival).any() else float("nan"),
        "wall_s": time.perf_counter() - t0,
        "failures": [row for row in rows if not row["success"]][:10],
    }


def to_markdown(results: list[dict], command: str) -> str:
    lines = [
        f"> Made by `{command}` on {time.strftime('%Y-%m-%d')}, commit {provenance()['git_commit']}.",
        "",
        "# The expert on the headroom splits",
        "",
        "`tirl_envs.expert.ExpertPolicy` on each split of `tirl_envs.splits` (seed 0). A split counts only where",
        f"the privileged expert solves >= {BAR:g}% of its tasks (Place: within 2 cm with the grasp held; PegHole:",
        "inserted with the grasp held). *known model*: the same expert planning without the drawn mismatch, as",
        "every method must. Force: the mean over tasks of each episode's peak normal force between the held object",
        "and the fixtures (N; max over tasks in brackets). Jerk: the flange's mean squared jerk (m²/s⁶).",
        "Arrival: when success first holds for good, minus the commanded end (s).",
        "",
        "| split | env | backend | expert | tasks | success % | final cm | force N | jerk | arrival s | counts |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        who = "privileged" if r["privileged"] else "known model"
        counts = ("yes" if r["success_pct"] >= BAR else "**no**") if r["privileged"] else ""
        lines.append(
            f"| {r['split']} | {r['env'].split('-')[1]} | {r['backend']} | {who} | {r['tasks']} | "
            f"{r['success_pct']:.1f} | {r['final_cm']:.3f} | {r['peak_force_n']:.1f} ({r['peak_force_n_max']:.1f}) | "
            f"{r['jerk']:.1f} | {r['arrival_s']:+.2f} | {counts} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--goals-per-bin", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backends", default=",".join(robot.BACKENDS))
    ap.add_argument("--out", default="docs/results")
    args = ap.parse_args(argv)
    backends = tuple(b for b in args.backends.split(",") if b)
    jobs = [(e, s, b, True) for s in splits.SPLITS for e in LATEST_ENVS for b in backends if splits.applies(e, s)]
    jobs += [(e, "model-mismatch", b, False) for e in LATEST_ENVS for b in backends]
    from tirl_bench.pool import job_map

    with job_map(args.workers) as map_:
        results = list(
            map_(
                run_job,
                *zip(*[(e, s, b, p, args.goals_per_bin, args.seed) for e, s, b, p in jobs]),
            )
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python -m benchmarks.hard_expert " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    atomic_write_bytes(out / "hard_expert.json", json.dumps({**provenance(), "results": results}, indent=1).encode())
    atomic_write_bytes(out / "hard_expert.md", to_markdown(results, command.strip()).encode())
    print(to_markdown(results, command.strip()))
    return 0 if all(r["success_pct"] >= BAR for r in results if r["privileged"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
