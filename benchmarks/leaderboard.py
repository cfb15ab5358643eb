"""leaderboard.md and leaderboard.json from the cells of a benchmark run."""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks import paper_numbers
from benchmarks.stats import iqm_with_ci, mean_std, probability_of_improvement
from tirl_envs.demos import atomic_write_bytes

TWINS = {"lambda-rbf": "rbf", "lambda-mlp": "mlp"}


def metric_of(env: str) -> dict:
    """Place is scored by mean final distance (cm, lower is better), PegHole by success (%, higher)."""
    if "PegHole" in env:
        return {"name": "success %", "field": "success", "scale": 100.0, "higher_is_better": True}
    return {"name": "final distance cm", "field": "final_distance", "scale": 100.0, "higher_is_better": False}


def _value(rows, env) -> float:
    m = metric_of(env)
    return m["scale"] * float(np.mean([float(r[m["field"]]) for r in rows])) if rows else float("nan")


def _fmt(ms) -> str:
    return "–" if ms is None or np.isnan(ms[0]) else f"{ms[0]:.2f} ({ms[1]:.2f})"


class Table:
    """Indexes rows by (env, cost, context, seed, split) for the aggregations below."""

    def __init__(self, rows: list[dict]):
        self.by = defaultdict(list)
        for r in rows:
            self.by[r["env"], r["cost"], r["context"], r["seed"], r["split"]].append(r)
        self.envs = sorted({k[0] for k in self.by}, key=lambda e: ("PegHole" in e, e))
        self.costs = [c for c in paper_numbers.COSTS if any(k[1] == c for k in self.by)]
        self.contexts = sorted({k[2] for k in self.by})
        self.seeds = sorted({k[3] for k in self.by})

    def per_seed(self, env, cost, context, split="test", where=lambda r: True, value=None) -> list[float]:
        """One number per seed: the env's metric (or ``value(rows)``) over that seed's matching rows."""
        out = []
        for s in self.seeds:
            rows = [r for r in self.by.get((env, cost, context, s, split), []) if where(r)]
            if rows:
                out.append(_value(rows, env) if value is None else value(rows))
        return out

    def groups(self, env, cost, context, split="test") -> np.ndarray:
        """(n_seeds, n_groups) metric per (duration, bin) group: the 'tasks' for IQM and P(improvement)."""
        keys = sorted({(r["duration"], r["bin_cm"]) for s in self.seeds
                       for r in self.by.get((env, cost, context, s, split), [])})
        mat = [[_value([r for r in self.by.get((env, cost, context, s, split), [])
                        if (r["duration"], r["bin_cm"]) == k], env) for k in keys] for s in self.seeds
               if self.by.get((env, cost, context, s, split))]
        return np.array(mat)


def build(rows: list[dict], records: list[dict]) -> dict:
    t = Table([r for r in rows])
    headline = "c" if "c" in t.contexts else t.contexts[0]
    out = {"headline_context": headline, "seeds": t.seeds, "envs": {}}
    for env in t.envs:
        m = metric_of(env)
        e = {"metric": m["name"], "higher_is_better": m["higher_is_better"], "test": {}, "train": {},
             "by_context": {}, "by_bin": {}, "by_duration": {}, "iqm": {}, "probability_of_improvement": {}}
        for cost in t.costs:
            e["test"][cost] = mean_std(t.per_seed(env, cost, headline))
            e["train"][cost] = mean_std(t.per_seed(env, cost, headline, "train"))
            e["by_context"][cost] = {x: mean_std(t.per_seed(env, cost, x)) for x in t.contexts}
            bins = sorted({r["bin_cm"] for s in t.seeds for r in t.by.get((env, cost, headline, s, "test"), [])})
            e["by_bin"][cost] = {f"{b:g}": mean_std(t.per_seed(env, cost, headline, where=lambda r, b=b: r["bin_cm"] == b))
                                 for b in bins}
            durs = sorted({r["duration"] for s in t.seeds for r in t.by.get((env, cost, headline, s, "test"), [])})
            speed = lambda rows: 1e4 * float(np.mean([r["speed_error"] for r in rows]))  # cm^2
            e["by_duration"][cost] = {
                f"{d:g}": {"metric": mean_std(t.per_seed(env, cost, headline, where=lambda r, d=d: r["duration"] == d)),
                           "speed_error_cm2": mean_std(t.per_seed(env, cost, headline, value=speed,
                                                                  where=lambda r, d=d: r["duration"] == d))}
                for d in durs}
        scores = {c: t.groups(env, c, headline) for c in t.costs}
        scores = {c: v for c, v in scores.items() if v.size}
        if scores:
            e["iqm"] = iqm_with_ci(scores)
        for lam, base in TWINS.items():
            if lam in scores and base in scores and scores[lam].shape == scores[base].shape:
                e["probability_of_improvement"][f"{lam} > {base}"] = probability_of_improvement(
                    scores[lam], scores[base], higher_is_better=m["higher_is_better"])
        out["envs"][env] = e
    out["wall_time_s"] = {"cells_total": float(sum(r["wall_time_s"]["total"] for r in records)),
                          "n_cells": len(records)}
    return out


def to_markdown(lb: dict, *, title: str = "tirl leaderboard", note: str = "") -> str:
    h = lb["headline_context"]
    envs = lb["envs"]
    costs = [c for c in paper_numbers.COSTS if any(c in e["test"] for e in envs.values())]
    L = [f"# {title}", "", note, "",
         f"Mean (std) over seeds {lb['seeds']}; headline training context **{h}**. Place: mean final distance "
         "in cm (lower is better); PegHole: success % (higher is better). Test tasks are the paper's meta-test "
         "protocol (durations x goal bins) executed in PyBullet.", ""]
    L += ["## Test time (Table I)", "", "| env | " + " | ".join(costs) + " |", "|---|" + "---|" * len(costs)]
    for env, e in envs.items():
        L.append(f"| {env} ({e['metric']}) | " + " | ".join(_fmt(e["test"].get(c)) for c in costs) + " |")
    if len({x for e in envs.values() for c in e["by_context"].values() for x in c}) > 1:
        L += ["", "### By training context", "", "| env | context | " + " | ".join(costs) + " |",
              "|---|---|" + "---|" * len(costs)]
        for env, e in envs.items():
            for x in sorted(next(iter(e["by_context"].values()))):
                L.append(f"| {env} | {x} | " + " | ".join(_fmt(e["by_context"].get(c, {}).get(x)) for c in costs) + " |")
    L += ["", "## Per goal bin (Tables III and IV)", ""]
    for env, e in envs.items():
        bins = sorted({b for c in e["by_bin"].values() for b in c}, key=float)
        L += [f"**{env}** ({e['metric']})", "", "| bin | " + " | ".join(costs) + " |", "|---|" + "---|" * len(costs)]
        for b in bins:
            L.append(f"| {b} cm | " + " | ".join(_fmt(e["by_bin"].get(c, {}).get(b)) for c in costs) + " |")
        L.append("| avg | " + " | ".join(_fmt(e["test"].get(c)) for c in costs) + " |")
        L.append("")
    L += ["## Per duration: metric and speed error (executed vs the expert's keypoints, cm²)", ""]
    for env, e in envs.items():
        durs = sorted({d for c in e["by_duration"].values() for d in c}, key=float)
        L += [f"**{env}** ({e['metric']} / speed error cm²)", "", "| duration | " + " | ".join(costs) + " |",
              "|---|" + "---|" * len(costs)]
        for d in durs:
            cells = []
            for c in costs:
                v = e["by_duration"].get(c, {}).get(d)
                cells.append("–" if v is None else f"{v['metric'][0]:.2f} / {v['speed_error_cm2'][0]:.2f}")
            L.append(f"| {d} s | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Train time (Table II): the training demos' own tasks", "", "| env | " + " | ".join(costs) + " |",
          "|---|" + "---|" * len(costs)]
    for env, e in envs.items():
        L.append(f"| {env} | " + " | ".join(_fmt(e["train"].get(c)) for c in costs) + " |")
    L += ["", "## Robust statistics", "",
          "IQM over (seed x duration-bin group) scores with 95% stratified-bootstrap CIs (rliable, 2000 reps); "
          "P(improvement) is the probability that the λ cost beats its non-λ twin on a random group.", "",
          "| env | " + " | ".join(costs) + " |", "|---|" + "---|" * len(costs)]
    for env, e in envs.items():
        L.append(f"| {env} IQM [95% CI] | " + " | ".join(
            "–" if c not in e["iqm"] else f"{e['iqm'][c][0]:.2f} [{e['iqm'][c][1]:.2f}, {e['iqm'][c][2]:.2f}]"
            for c in costs) + " |")
    for env, e in envs.items():
        for k, v in e["probability_of_improvement"].items():
            L.append(f"\n- {env}: P({k}) = {v:.2f}")
    L += ["", "## The paper's own numbers (a different simulator and task build: compare orderings, not decimals)",
          "", "| env | " + " | ".join(paper_numbers.COSTS) + " |", "|---|" + "---|" * len(paper_numbers.COSTS)]
    for env, vals in paper_numbers.TEST_TIME.items():
        L.append(f"| {env} (paper, Table I) | " + " | ".join(_fmt(vals.get(c)) for c in paper_numbers.COSTS) + " |")
    L += ["", f"Compute: {lb['wall_time_s']['n_cells']} cells, {lb['wall_time_s']['cells_total'] / 60:.1f} "
          "CPU-minutes summed over cells.", ""]
    return "\n".join(L)


def write(results: Path, rows: list[dict], records: list[dict], *, note: str = "") -> dict:
    lb = build(rows, records)
    atomic_write_bytes(results / "leaderboard.json", json.dumps(lb, indent=1).encode())
    atomic_write_bytes(results / "leaderboard.md", to_markdown(lb, note=note).encode())
    return lb
