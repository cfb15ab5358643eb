"""The robustness leaderboard (``robust.md``): each method and controller under each perturbation.

Rows come from a robust preset's cells: the home test rows (split ``test``) are the open-loop (or the
method's own controller's) unperturbed column; the rows of split ``perturbed`` carry ``controller`` and
``perturbation``. Place is scored by the mean final distance (cm), PegHole by success (%); each entry is the
mean over seeds, with the spread over seeds in brackets when there are several.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from tirl_envs.demos import atomic_write_bytes


def _key(row: dict) -> tuple[str, str, str]:
    own = "open-loop" if row["variant"] != "baseline" else "policy"  # primitives' own test run is open loop too
    if row["split"] == "test":
        return row["method"], own, "none"
    return row["method"], row["controller"], row["perturbation"]


def _metric(env: str, rows: list[dict]) -> float:
    if "PegHole" in env:
        return 100 * float(np.mean([r["success"] for r in rows]))
    return 100 * float(np.mean([r["final_distance"] for r in rows]))


def _num(env: str, x: float) -> str:
    """PegHole's % to 1 decimal; Place's cm to 2, or 3 below 0.1 cm (the primitives and goal-exact plans)."""
    if "PegHole" in env:
        return f"{x:.1f}"
    return f"{x:.3f}" if 0 < abs(x) < 0.1 else f"{x:.2f}"


def table(rows: list[dict]) -> str:
    rows = [r for r in rows if r["split"] in ("test", "perturbed")]
    perturbations = ["none"] + sorted({r["perturbation"] for r in rows if r["split"] == "perturbed"} - {"none"})
    by = defaultdict(lambda: defaultdict(list))  # (env, method, controller, perturbation) -> seed -> rows
    for r in rows:
        by[(r["env"], *_key(r))][r["seed"]].append(r)
    lines = []
    for env in sorted({r["env"] for r in rows}):
        unit = "success %" if "PegHole" in env else "final distance cm"
        lines += [f"### {env}: {unit}", "", "| method | controller | " + " | ".join(perturbations) + " |"]
        lines.append("|---|---|" + "---|" * len(perturbations))
        for method, controller in sorted({(k[1], k[2]) for k in by if k[0] == env}):
            cells = []
            for p in perturbations:
                seeds = by.get((env, method, controller, p), {})
                values = [_metric(env, rs) for rs in seeds.values()]
                if not values:
                    cells.append("–")
                elif len(values) == 1:
                    cells.append(_num(env, values[0]))
                else:
                    cells.append(f"{_num(env, np.mean(values))} ({_num(env, np.std(values, ddof=1))})")
            lines.append(f"| {method} | {controller} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += best_table(rows)
    lines += speed_change_table(rows)
    return "\n".join(lines)


def _group(row: dict) -> str | None:
    from tirl_irl.names import PRIMITIVE_NAMES

    if row["cost"] in PRIMITIVE_NAMES:
        return "primitive"
    return "λ cost" if row["cost"].startswith("lambda-") else None


def best_table(rows: list[dict]) -> list[str]:
    """Per env and perturbation: the better of the λ costs (any variant) against the better of the primitives,
    each under its best controller on these tasks (mean over seeds), and which wins."""
    by = defaultdict(lambda: defaultdict(list))  # (env, group, perturbation) -> (method, controller) -> rows
    for r in rows:
        g = _group(r)
        if g is not None:
            method, controller, p = _key(r)
            by[(r["env"], g, p)][(method, controller)].append(r)
    out = [
        "### The best λ cost against the best primitive, each under its best controller",
        "",
        "| env | perturbation | best λ cost | controller | score | best primitive | controller | score | better |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    perturbations = sorted({k[2] for k in by}, key=lambda p: (p != "none", p))
    for env in sorted({k[0] for k in by}):
        higher = "PegHole" in env
        for p in perturbations:
            best = {}
            for g in ("λ cost", "primitive"):
                scored = [(_metric(env, rs), m, c) for (m, c), rs in by.get((env, g, p), {}).items()]
                if scored:
                    best[g] = max(scored) if higher else min(scored)
            if len(best) < 2:
                continue
            (a, am, ac), (b, bm, bc) = best["λ cost"], best["primitive"]
            tie = _num(env, a) == _num(env, b)  # equal as printed
            win = "tie" if tie else ("λ cost" if (a > b) == higher else "primitive")
            out.append(
                f"| {env.split('-')[1]} | {p} | {am} | {ac} | {_num(env, a)} | {bm} | {bc} | {_num(env, b)} | {win} |"
            )
    return out + [""]


def speed_change_table(rows: list[dict]) -> list[str]:
    """Under the speed change, against the same method unperturbed: success and the speed error measured
    against the new schedule (the expert at the env's phase)."""
    groups = defaultdict(list)
    for r in rows:
        method, controller, p = _key(r)
        if p in ("none", "speed-change"):
            groups[(r["env"], method, controller, p)].append(r)
    out = [
        "### speed change (at 40%, the rest at the pace of a 2 s motion): against unperturbed",
        "",
        "| env | method | controller | success % unperturbed / changed | speed error cm² unperturbed / changed |",
        "|---|---|---|---|---|",
    ]
    for env, method, controller, p in sorted(groups):
        if p != "speed-change" or (env, method, controller, "none") not in groups:
            continue
        a, b = groups[(env, method, controller, "none")], groups[(env, method, controller, p)]
        sa, sb = (100 * np.mean([r["success"] for r in g]) for g in (a, b))
        ea, eb = (1e4 * np.mean([r["speed_error"] for r in g]) for g in (a, b))
        out.append(f"| {env.split('-')[1]} | {method} | {controller} | {sa:.1f} / {sb:.1f} | {ea:.2f} / {eb:.2f} |")
    return out + [""]


def write(results: Path, rows: list[dict]) -> Path | None:
    if not any(r["split"] == "perturbed" for r in rows):
        return None
    path = results / "robust.md"
    atomic_write_bytes(
        path,
        ("# Robustness: open loop against closed loop\n\n" + __doc__.split("\n\n", 1)[1] + "\n" + table(rows)).encode(),
    )
    return path
