"""The MLP costs' epoch budget under gn/tuned: a quarter of the epochs at a larger outer lr (results/rule.txt).

    python -m benchmarks.studies.mlp_budget.run [--costs lambda-mlp,mlp] [--factors 4,8] [--epochs 2250]
                                               [--seeds 0,1,2] [--workers 2] [--control-cells DIR] [--out DIR]

Each (env, cost, lr factor, seed) trains once with the cost's gn/tuned profile, ``--epochs`` and the control's
outer lr times the factor. The control is the profile as the study found it (``CONTROL``: 9000 epochs at outer lr
3e-2 for MLP, 1e-2 for λ-MLP): trained here, or read from the training records of a
paper grid's cells (``--control-cells``, the ``cells`` directory of ``tirl bench --preset paper``), which train
exactly these runs. Scores come from the training demos only: the rotated-copy loss of the returned
parameters and the training loss at the selected epoch. Writes ``mlp_budget.md`` and ``.json`` into ``--out``
(default: this study's results/).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tirl_bench.pool import job_map
from tirl_envs import demos as demos_mod
from tirl_envs.demos import atomic_write_bytes
from tirl_irl import rules
from tirl_irl.fit import fit

RESULTS = Path(__file__).resolve().parent / "results"
ENV_IDS = ("TIRL-Place-v0", "TIRL-PegHole-v0")
ROTATED_FACTOR, TRAIN_LOSS_FACTOR = 1.05, 2.0
#: the control: each cost's gn/tuned profile as the study found it (the candidates scale its outer lr), fixed
#: here so that the study reproduces after the profile adopts its outcome
CONTROL = {"mlp": {"epochs": 9000, "outer_lr": 3e-2}, "lambda-mlp": {"epochs": 9000, "outer_lr": 1e-2}}


def scores(selection: dict, train_loss: list[float]) -> dict:
    """The run's scores from its training record: rotated-copy loss and training loss at the kept epoch."""
    kept = selection["epochs_trained"]
    return {
        "rotated_loss": float(selection["rotated_loss"]),
        "train_loss": float(train_loss[kept - 1]),
        "epochs_trained": kept,
        "epochs_run": selection["epochs_run"],
    }


def one_run(job: tuple) -> dict:
    env_id, cost_name, factor, epochs, seed = job
    torch.set_num_threads(1)
    base = rules.settings_for(cost_name, "gn", **CONTROL[cost_name])
    settings = base if factor is None else base.replace(epochs=epochs, outer_lr=base.outer_lr * factor)
    demos = demos_mod.collect(env_id, "c", seed)
    t0 = time.perf_counter()
    cost, hist = fit(cost_name, demos, settings, seed=seed)
    wall = time.perf_counter() - t0
    return {
        "env": env_id,
        "cost": cost_name,
        "factor": factor,
        "epochs": settings.epochs,
        "outer_lr": settings.outer_lr,
        "seed": seed,
        "train_s": wall,
        **scores(cost.training_info["selection"], hist.train_loss),
    }


def control_from_cells(cells: Path, costs, seeds) -> list[dict]:
    """The control runs from a paper grid's cells (their gn/tuned training records)."""
    runs = []
    for env_id in ENV_IDS:
        for cost_name in costs:
            for seed in seeds:
                path = cells / f"{env_id}__{cost_name}__c__s{seed}__gn-tuned.json"
                if not path.is_file():
                    raise FileNotFoundError(f"no control cell {path}: run tirl bench --preset paper first")
                cell = json.loads(path.read_text())
                s = cell["training"]
                runs.append(
                    {
                        "env": env_id,
                        "cost": cost_name,
                        "factor": None,
                        "epochs": s["epochs"],
                        "outer_lr": s["outer_lr"],
                        "seed": seed,
                        "train_s": cell["wall_time_s"]["train"],
                        "from": f"{path.name} ({cell['git_commit'][:7]}, results version {cell['results_version']})",
                        **scores(s["selection"], cell["train_loss"]),
                    }
                )
    return runs


def median(runs, env, cost, factor, key) -> float:
    vals = [r[key] for r in runs if (r["env"], r["cost"], r["factor"]) == (env, cost, factor)]
    if not vals:
        raise ValueError(f"no runs of {cost} at factor {factor} on {env}")
    return float(np.median(vals))


def rule_outcome(runs: list[dict], cost: str, factors) -> dict:
    """Which factors pass for ``cost``, and the chosen one (None: the control, if none passes)."""
    passed = {}
    for f in factors:
        ratios = []
        for env in ENV_IDS:
            r0, r = median(runs, env, cost, None, "rotated_loss"), median(runs, env, cost, f, "rotated_loss")
            t0, t = median(runs, env, cost, None, "train_loss"), median(runs, env, cost, f, "train_loss")
            if not (r <= ROTATED_FACTOR * r0 and t <= TRAIN_LOSS_FACTOR * t0):
                break
            ratios.append(r / r0)
        else:
            passed[f] = float(np.exp(np.mean(np.log(ratios))))
    return {"passed": passed, "chosen": min(passed, key=passed.get) if passed else None}


def report(runs: list[dict], outcomes: dict) -> str:
    L = [
        "# The MLP costs' epoch budget under gn/tuned",
        "",
        "Context c, seeds 0-2, training demos only (results/rule.txt). Rotated: the IRL loss of the returned "
        "parameters on 4 rotated copies of the training demos. Train: the training loss at the kept epoch. "
        "Medians over the seeds; train s is the median training time per run. Written by "
        "`python -m benchmarks.studies.mlp_budget.run`.",
        "",
        "| cost | env | budget | outer lr | rotated (per seed) | rotated median | train median | kept epochs | train s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cost in outcomes:
        factors = sorted({r["factor"] for r in runs if r["cost"] == cost}, key=lambda f: (f is not None, f or 0))
        for env in ENV_IDS:
            for f in factors:
                mine = [r for r in runs if (r["env"], r["cost"], r["factor"]) == (env, cost, f)]
                mine.sort(key=lambda r: r["seed"])
                L.append(
                    f"| {cost} | {env} | {mine[0]['epochs']} | {mine[0]['outer_lr']:g} | "
                    + " / ".join(f"{r['rotated_loss']:.3f}" for r in mine)
                    + f" | {median(runs, env, cost, f, 'rotated_loss'):.3f} | {median(runs, env, cost, f, 'train_loss'):.3f}"
                    + f" | {', '.join(str(r['epochs_trained']) for r in mine)} | {median(runs, env, cost, f, 'train_s'):.0f} |"
                )
    L.append("")
    for cost, o in outcomes.items():
        passed = ", ".join(f"{f}x ({g:.3f})" for f, g in o["passed"].items()) or "none"
        chosen = "the control (9000 epochs)" if o["chosen"] is None else f"{o['chosen']}x the outer lr, 2250 epochs"
        L.append(f"- **{cost}**: passing factors (geometric mean of rotated ratios): {passed}; chosen: {chosen}.")
    return "\n".join(L) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--costs", default="lambda-mlp,mlp")
    ap.add_argument("--factors", default="4,8")
    ap.add_argument("--epochs", type=int, default=2250)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--control-cells", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    costs = args.costs.split(",")
    unknown = sorted(set(costs) - {"mlp", "lambda-mlp"})
    if unknown:
        ap.error(f"--costs takes mlp and lambda-mlp (the costs with select_epoch='rotated'), got {unknown}")
    try:
        factors = [float(f) for f in args.factors.split(",")]
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError as e:
        ap.error(f"--factors are numbers and --seeds integers, comma-separated: {e}")
    if not all(np.isfinite(f) and f > 0 for f in factors) or len(set(factors)) != len(factors):
        ap.error(f"--factors must be distinct positive numbers, got {args.factors!r}")
    if args.epochs < 1 or args.workers < 1:
        ap.error(f"--epochs and --workers must be >= 1, got {args.epochs} and {args.workers}")
    jobs = [(e, c, f, args.epochs, s) for c in costs for e in ENV_IDS for f in factors for s in seeds]
    if args.control_cells is None:
        jobs += [(e, c, None, None, s) for c in costs for e in ENV_IDS for s in seeds]
    with job_map(args.workers) as run:
        runs = list(run(one_run, jobs))
    if args.control_cells is not None:
        runs += control_from_cells(args.control_cells, costs, seeds)
    outcomes = {c: rule_outcome(runs, c, factors) for c in costs}
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"runs": runs, "outcomes": outcomes}
    atomic_write_bytes(args.out / "mlp_budget.json", json.dumps(record, indent=1).encode())
    text = report(runs, outcomes)
    atomic_write_bytes(args.out / "mlp_budget.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
