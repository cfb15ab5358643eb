"""Does BC need more demos than IRL? BC and λ-RBF (gn/tuned) trained on 12, 24 and 48 context-c demos.

n demos = the context-c demos of seeds 0 .. n/12 - 1 (12 each: two duration groups, goals within 1 cm). Each
method keeps its default settings (chosen at 12 demos from training data only). Every model is run on the
paper's 150 protocol tasks (task seed 0) in PyBullet. Writes results/bc_demos.md and .json beside this script.

    python -m benchmarks.studies.bc_demos.run [--sizes 12,24,48] [--out docs]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tirl_envs import demos as demos_mod
from tirl_envs import protocol
from tirl_envs.demos import atomic_write_bytes

ENVS = ("TIRL-Place-v0", "TIRL-PegHole-v0")
METHODS = ("bc", "lambda-rbf")


def demos_for(env: str, n: int) -> list:
    if n % 12:
        raise ValueError(f"sizes must be multiples of 12 (one context-c set per seed), got {n}")
    return [d for s in range(n // 12) for d in demos_mod.collect(env, "c", s)]


def score(env: str, method: str, train: list, tasks: list) -> dict:
    from tirl_irl.bc import fit_bc
    from tirl_irl.evaluate import evaluate, execute_policies
    from tirl_irl.fit import fit

    t0 = time.perf_counter()
    if method == "bc":
        results = execute_policies(env, tasks, fit_bc(train, seed=0).for_duration)
    else:
        cost, _ = fit(method, train, seed=0)
        results = evaluate(cost, env, tasks)
    by_duration = {}
    for d in sorted({t.duration for t in tasks}):
        rs = [r for r in results if r.task.duration == d]
        by_duration[f"{d:g}"] = {
            "final_distance_cm": 100 * float(np.mean([r.final_distance for r in rs])),
            "success_rate": float(np.mean([r.success for r in rs])),
        }
    return {
        "final_distance_cm": 100 * float(np.mean([r.final_distance for r in results])),
        "success_rate": float(np.mean([r.success for r in results])),
        "speed_error_cm2": 1e4 * float(np.mean([r.speed_error for r in results])),
        "by_duration": by_duration,
        "wall_s": time.perf_counter() - t0,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="12,24,48", help="comma-separated demo counts (multiples of 12)")
    ap.add_argument(
        "--out", default=str(Path(__file__).resolve().parent / "results"), help="directory for bc_demos.md/.json"
    )
    args = ap.parse_args(argv)
    sizes = [int(v) for v in args.sizes.split(",")]
    for n in sizes:
        if n < 12 or n % 12:
            ap.error(f"--sizes must be multiples of 12, got {n}")
    import torch

    torch.set_num_threads(1)
    out: dict = {"sizes": sizes, "envs": {}}
    for env in ENVS:
        tasks = protocol.test_tasks(env, 0)
        for n in sizes:
            train = demos_for(env, n)
            for m in METHODS:
                out["envs"].setdefault(env, {}).setdefault(m, {})[str(n)] = r = score(env, m, train, tasks)
                print(env, m, n, f"{r['final_distance_cm']:.2f} cm, {100 * r['success_rate']:.1f}%", flush=True)
    path = Path(args.out)
    atomic_write_bytes(path / "bc_demos.json", json.dumps(out, indent=1).encode())
    durs = list(next(iter(next(iter(out["envs"].values())).values()))[str(sizes[0])]["by_duration"])
    L = [
        "# BC against λ-RBF by number of demos",
        "",
        "Context-c demos of seeds 0..n/12-1, each method at its default settings, seed 0; the paper's 150 "
        "protocol tasks in PyBullet. Place: final distance cm; PegHole: success %. Training durations are "
        "2.8-5.2 s, so 2 s and 6 s are durations neither method saw.",
        "",
    ]
    for env, by_method in out["envs"].items():
        peg = "PegHole" in env
        L += [
            f"**{env}**",
            "",
            "| method | demos | all | " + " | ".join(f"{d} s" for d in durs) + " |",
            "|---|---|---|" + "---|" * len(durs),
        ]
        for m, by_n in by_method.items():
            for n, r in by_n.items():
                val = (
                    (lambda s: f"{100 * s['success_rate']:.1f}") if peg else (lambda s: f"{s['final_distance_cm']:.2f}")
                )
                L.append(f"| {m} | {n} | {val(r)} | " + " | ".join(val(r["by_duration"][d]) for d in durs) + " |")
        L.append("")
    atomic_write_bytes(path / "bc_demos.md", "\n".join(L).encode())
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
