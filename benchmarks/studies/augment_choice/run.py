"""Should a cost train on rotated copies of its demos (``augment``)? Decided on training demos only.

    python -m benchmarks.studies.augment_choice.run --plain results/paper --augmented results/augment [--out docs]

Reads the finished cells of benchmark runs without and with ``augment`` (gn/tuned, context c; several
directories each, if the cells were run apart),
and scores every trained cost by its IRL loss on 8 copies of its own training demos turned about joint 1
(``tirl_irl.augment``) at the odd eighths of the env's goal range, ±a/8 ... ±7a/8. Neither run trained on
those angles or chose its epoch on them: the augmented costs train at 0, ±a/2, ±a and choose on ±a/4, ±3a/4;
the plain ones train at 0 and choose on ±a/2, ±a (the MLP costs; the structured costs keep their last epoch).

The rule, fixed before this was run: a cost gets ``augment`` when the geometric mean, over the two envs, of
(augmented loss / plain loss) on seed 0 is below 1. Seeds 1 and 2 are shown, not used. The test-task
metrics of the cells are printed beside, for reading only; they choose nothing. Writes
``augment_choice.md`` and ``.json`` into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from tirl_envs.demos import atomic_write_bytes
from tirl_envs.envs.base import MAX_GOAL_OFFSET
from tirl_irl import rules
from tirl_irl.augment import between_angles, rotation_angles, with_base_rotations
from tirl_irl.checkpoint import load_cost
from tirl_irl.data import from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.train import evaluate_loss

CHOICE_SEED = 0


def choice_angles(batch) -> list[float]:
    """±a/8, ±3a/8, ±5a/8, ±7a/8: between every angle either run trained or chose its epoch on."""
    trained = rotation_angles(batch, MAX_GOAL_OFFSET)  # 0, ±a/2, ±a
    return between_angles(sorted(trained + between_angles(trained)))


def score_cell(results: Path, cell: dict) -> dict:
    from tirl_bench.grid import training_demos
    cost = load_cost(results / "cells" / cell["key"] / "cost", env_id=cell["env"])
    batch = from_demos(training_demos(results, cell["env"], cell["context"], cell["seed"]))
    model, solver = KinematicModel(dtype=batch.keypoints.dtype), rules.solver_for(cost.training_info)
    angles = choice_angles(batch)
    test = cell["test"]
    return {"env": cell["env"], "cost": cell["cost"], "seed": cell["seed"],
            "augmented": bool(cost.training_info.get("augment")),
            "choice_loss": evaluate_loss(cost, model, solver, with_base_rotations(batch, angles)),
            "demo_loss": evaluate_loss(cost, model, solver, batch), "angles_rad": angles,
            "epochs_trained": cost.training_info.get("selection", {}).get("epochs_trained"),
            "test_final_distance_cm": test.get("final_distance_cm_mean"), "test_success_rate": test.get("success_rate")}


def cells_of(results: Path, *, augmented: bool) -> list[dict]:
    out = []
    for path in sorted((results / "cells").glob("*.json")):
        rec = json.loads(path.read_text())
        variant = rec.get("variant", {})
        if (rec.get("context") == "c" and variant.get("inner") == "gn" and variant.get("settings") == "tuned"
                and variant.get("compliant", True) and bool(variant.get("augment", False)) == augmented
                and rec.get("backend", "pybullet") == "pybullet"):
            if _current(rec):
                out.append(rec)
            else:
                print(f"skipped {path}: trained with other settings than today's gn/tuned ones")
    return out


def _current(rec: dict) -> bool:
    """The cell was trained with today's gn/tuned settings for its cost (stale cells are not compared)."""
    settings = {k: v for k, v in (rec.get("config", {}).get("settings") or {}).items() if k != "selection_kind"}
    return settings == rules.defaults_for(rec["cost"], "gn", "tuned")


def choose(rows: list[dict]) -> dict:
    """cost -> {"ratios": {env: aug/plain}, "augment": bool} on CHOICE_SEED, for costs with both runs."""
    by = {(r["cost"], r["env"], r["augmented"]): r["choice_loss"] for r in rows if r["seed"] == CHOICE_SEED}
    out = {}
    for cost in sorted({c for c, _, _ in by}):
        envs = sorted(e for c, e, a in by if c == cost and a and (c, e, False) in by)
        if envs:
            ratios = {e: by[cost, e, True] / by[cost, e, False] for e in envs}
            gmean = math.exp(sum(math.log(v) for v in ratios.values()) / len(ratios))
            out[cost] = {"ratios": ratios, "geometric_mean": gmean, "augment": gmean < 1, "envs": envs}
    return out


def report(rows: list[dict], choice: dict, command: str) -> str:
    L = ["# Rotated copies or not: the IRL loss on copies neither run saw", "", f"`{command}`", "",
         "IRL loss (cm²) on the training demos turned to the odd eighths of the goal range (±a/8 ... ±7a/8); "
         "the rule reads seed 0 only. The test columns are for reading only.", "",
         "| cost | env | seed | plain | + rotated copies | ratio | plain test | + copies test |", "|---|---|---|---|---|---|---|---|"]
    by = {(r["cost"], r["env"], r["seed"], r["augmented"]): r for r in rows}
    fmt = lambda r: ("—" if r is None else f"{r['test_final_distance_cm']:.2f} cm" if "Place" in r["env"]
                     else f"{100 * r['test_success_rate']:.1f}%")
    for cost, env, seed in sorted({k[:3] for k in by}):
        p, a = by.get((cost, env, seed, False)), by.get((cost, env, seed, True))
        ratio = f"{a['choice_loss'] / p['choice_loss']:.2f}" if p and a else "—"
        L.append(f"| {cost} | {env} | {seed} | {p['choice_loss']:.3f} | " if p else f"| {cost} | {env} | {seed} | — | ")
        L[-1] += (f"{a['choice_loss']:.3f} | " if a else "— | ") + f"{ratio} | {fmt(p)} | {fmt(a)} |"
    L += ["", "| cost | ratio per env (seed 0) | geometric mean | augment |", "|---|---|---|---|"]
    for cost, c in choice.items():
        L.append(f"| {cost} | {', '.join(f'{e}: {v:.2f}' for e, v in c['ratios'].items())} | "
                 f"{c['geometric_mean']:.2f} | {'yes' if c['augment'] else 'no'} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plain", type=Path, nargs="+", required=True, help="benchmark results directories without augment")
    ap.add_argument("--augmented", type=Path, nargs="+", required=True, help="ones with augment (the augment preset)")
    ap.add_argument("--out", type=Path, default=Path("docs"))
    args = ap.parse_args(argv)
    for d in (*args.plain, *args.augmented):
        if not (d / "cells").is_dir():
            raise SystemExit(f"{d}: no cells/ directory; give a results directory of `tirl bench`")
    import torch
    torch.set_num_threads(1)
    rows = [score_cell(d, c) for dirs, aug in ((args.plain, False), (args.augmented, True)) for d in dirs
            for c in cells_of(d, augmented=aug)]
    if not rows:
        raise SystemExit("no gn/tuned context-c cells found in either directory")
    choice = choose(rows)
    command = "python -m benchmarks.studies.augment_choice.run " + " ".join(sys.argv[1:] if argv is None else argv)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.out / "augment_choice.json",
                       json.dumps({"command": command, "rows": rows, "choice": choice}, indent=1).encode())
    text = report(rows, choice, command)
    atomic_write_bytes(args.out / "augment_choice.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
