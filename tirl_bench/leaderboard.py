"""leaderboard.md and leaderboard.json from the cells of a benchmark run.

Rows are *methods*: a cost under a variant (inner rule / settings [/ stiff]), e.g. ``lambda-rbf [gn/tuned]``,
the naive movers' floor rows, e.g. ``joint-line [naive]``, and behaviour cloning, ``bc [baseline]``. Next to each executed number stands the plan's
own final distance in the kinematic model (the paper's appendix measures the last planned state).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from tirl_bench import paper_numbers
from tirl_bench.stats import iqm_with_ci, mean_std, probability_of_improvement
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.tasks import success_needs_grasp
from tirl_envs.version import provenance

TWINS = {"lambda-rbf": "rbf", "lambda-mlp": "mlp"}


def metric_of(env: str) -> dict:
    """Place is scored by mean final distance (cm, lower is better), PegHole by success (%, higher)."""
    if "PegHole" in env:
        return {"name": "success %", "field": "success", "scale": 100.0, "higher_is_better": True}
    return {"name": "final distance cm", "field": "final_distance", "scale": 100.0, "higher_is_better": False}


def _value(rows, env) -> float:
    m = metric_of(env)
    return m["scale"] * float(np.mean([float(r[m["field"]]) for r in rows])) if rows else float("nan")


def _planned(rows) -> float:
    return 100.0 * float(np.mean([float(r.get("planned_distance", np.nan)) for r in rows])) if rows else float("nan")


def _held(rows) -> float:
    """Success % with the grasp still held at the end."""
    if not rows:
        return float("nan")
    return 100.0 * float(np.mean([bool(r["success"]) and bool(r["grasp_intact"]) for r in rows]))


def _fmt(ms, with_std: bool = True) -> str:
    """mean (std); the mean alone where there is one seed, since a std of one number says nothing."""
    if ms is None or np.isnan(ms[0]):
        return "–"
    d = 3 if 0 < abs(ms[0]) < 0.1 else 2  # millimetre-scale distances (the primitives, goal-exact plans) stay visible
    return f"{ms[0]:.{d}f} ({ms[1]:.{d}f})" if with_std and not np.isnan(ms[1]) else f"{ms[0]:.{d}f}"


def _num(x: float) -> str:
    return "–" if np.isnan(x) else f"{x:.2f}"


def method_of(row: dict) -> str:
    """The row's method name: the cost (or baseline, or mover) and its variant."""
    return row["method"]


class Table:
    """Indexes rows by (env, method, context, seed, split) for the aggregations below."""

    def __init__(self, rows: list[dict]):
        self.by = defaultdict(list)
        self.cost_of, self.variant_of = {}, {}
        for r in rows:
            m = method_of(r)
            self.by[r["env"], m, r["context"], r["seed"], r["split"]].append(r)
            self.cost_of[m], self.variant_of[m] = r["cost"], r.get("variant", "")
        self.envs = sorted({k[0] for k in self.by}, key=lambda e: ("PegHole" in e, e))
        self.methods = list(dict.fromkeys(method_of(r) for r in rows))  # grid order: variants, then costs
        self.contexts = sorted({k[2] for k in self.by})
        self.seeds = sorted({k[3] for k in self.by})
        self.variants = list(dict.fromkeys(self.variant_of[m] for m in self.methods))

    def seeds_of(self, env, method, context, split):
        return [s for s in self.seeds if self.by.get((env, method, context, s, split))]

    def per_seed(self, env, method, context, split="test", where=lambda r: True, value=None) -> list[float]:
        """One number per seed: the env's metric (or ``value(rows)``) over that seed's matching rows."""
        out = []
        for s in self.seeds:
            rows = [r for r in self.by.get((env, method, context, s, split), []) if where(r)]
            if rows:
                out.append(_value(rows, env) if value is None else value(rows))
        return out

    def groups(self, env, method, context, split="test") -> np.ndarray:
        """(n_seeds, n_groups) metric per (duration, bin) group: the 'tasks' for IQM and P(improvement)."""
        seeds = self.seeds_of(env, method, context, split)
        keys = sorted({(r["duration"], r["bin_cm"]) for s in seeds for r in self.by[env, method, context, s, split]})
        return np.array(
            [
                [
                    _value(
                        [r for r in self.by[env, method, context, s, split] if (r["duration"], r["bin_cm"]) == k], env
                    )
                    for k in keys
                ]
                for s in seeds
            ]
        )

    def twin(self, method: str) -> str | None:
        """The non-λ twin of a λ method under the same variant."""
        base = TWINS.get(self.cost_of.get(method))
        if base is None:
            return None
        name = method.replace(self.cost_of[method], base, 1)
        return name if name in self.cost_of else None


def build(rows: list[dict], records: list[dict]) -> dict:
    t = Table(rows)
    headline = "c" if "c" in t.contexts else t.contexts[0]
    out = {
        "headline_context": headline,
        "seeds": t.seeds,
        "methods": t.methods,
        "variants": t.variants,
        "cost_of": t.cost_of,
        "variant_of": t.variant_of,
        "envs": {},
    }
    speed = lambda rows: 1e4 * float(np.mean([r["speed_error"] for r in rows]))  # cm^2
    for env in t.envs:
        m = metric_of(env)
        e = {
            "metric": m["name"],
            "higher_is_better": m["higher_is_better"],
            "test": {},
            "test_planned_cm": {},
            "test_held_success": {},
            "train": {},
            "train_planned_cm": {},
            "by_context": {},
            "by_bin": {},
            "by_duration": {},
            "iqm": {},
            "probability_of_improvement": {},
        }
        for meth in t.methods:
            if not t.seeds_of(env, meth, headline, "test"):
                continue
            e["test"][meth] = mean_std(t.per_seed(env, meth, headline))
            e["test_planned_cm"][meth] = mean_std(t.per_seed(env, meth, headline, value=_planned))
            e["test_held_success"][meth] = mean_std(t.per_seed(env, meth, headline, value=_held))
            e["train"][meth] = mean_std(t.per_seed(env, meth, headline, "train"))
            e["train_planned_cm"][meth] = mean_std(t.per_seed(env, meth, headline, "train", value=_planned))
            e["by_context"][meth] = {x: mean_std(t.per_seed(env, meth, x)) for x in t.contexts}
            test_rows = [r for s in t.seeds for r in t.by.get((env, meth, headline, s, "test"), [])]
            e["by_bin"][meth] = {
                f"{b:g}": {
                    "metric": mean_std(t.per_seed(env, meth, headline, where=lambda r, b=b: r["bin_cm"] == b)),
                    "planned_cm": mean_std(
                        t.per_seed(env, meth, headline, value=_planned, where=lambda r, b=b: r["bin_cm"] == b)
                    ),
                }
                for b in sorted({r["bin_cm"] for r in test_rows})
            }
            e["by_duration"][meth] = {
                f"{d:g}": {
                    "metric": mean_std(t.per_seed(env, meth, headline, where=lambda r, d=d: r["duration"] == d)),
                    "speed_error_cm2": mean_std(
                        t.per_seed(env, meth, headline, value=speed, where=lambda r, d=d: r["duration"] == d)
                    ),
                }
                for d in sorted({r["duration"] for r in test_rows})
            }
        transfer = [r for r in rows if r["env"] == env and r["split"] == "transfer"]
        if transfer:
            e["transfer"] = _transfer(t, env, headline, transfer)
        scores = {meth: t.groups(env, meth, headline) for meth in e["test"]}
        scores = {k: v for k, v in scores.items() if v.size}
        if scores and len(t.seeds) > 1:  # one seed: no interval to show, and the bootstrap is the slow part
            e["iqm"] = iqm_with_ci(scores)
        for meth in e["test"]:
            twin = t.twin(meth)
            if twin in scores and meth in scores and scores[meth].shape == scores[twin].shape:
                e["probability_of_improvement"][f"{meth} > {twin}"] = probability_of_improvement(
                    scores[meth], scores[twin], higher_is_better=m["higher_is_better"]
                )
        out["envs"][env] = e
    out["wall_time_s"] = {
        "cells_total": float(sum(r["wall_time_s"]["total"] for r in records)),
        "n_cells": len(records),
    }
    return out


def where_run(row: dict) -> str:
    """Where a row was executed: "<backend> <hz> Hz"."""
    return f"{row['backend']} {row['control_hz']:g} Hz"


def _transfer(t: Table, env: str, headline: str, transfer_rows: list[dict]) -> dict:
    """Per method with transfer rows: the metric where it was trained (the test split) and wherever else it ran."""
    out = {}
    for meth in dict.fromkeys(method_of(r) for r in transfer_rows):
        home_rows = [r for s in t.seeds for r in t.by.get((env, meth, headline, s, "test"), [])]
        out[meth] = {
            "trained_on": home_rows[0].get("trained_on", "pybullet") if home_rows else None,
            where_run(home_rows[0]) if home_rows else "home": mean_std(t.per_seed(env, meth, headline)),
        }
        for where in dict.fromkeys(where_run(r) for r in transfer_rows if method_of(r) == meth):
            out[meth][where] = mean_std(
                t.per_seed(env, meth, headline, "transfer", where=lambda r, w=where: where_run(r) == w)
            )
    return out


def _env_header(envs: dict, planned: bool = True) -> list[str]:
    cols = []
    for env, e in envs.items():
        cols.append(f"{env.split('-')[1]} {e['metric']}")
        if planned:
            cols.append(f"{env.split('-')[1]} planned cm")
    return ["| method | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]


def _method_rows(lb: dict, test_key: str, planned_key: str | None) -> list[str]:
    L, std = [], len(lb["seeds"]) > 1
    for meth in lb["methods"]:
        cells = []
        for e in lb["envs"].values():
            cells.append(_fmt(e[test_key].get(meth), std))
            if planned_key:
                cells.append(_fmt(e[planned_key].get(meth), std))
        L.append(f"| {meth} | " + " | ".join(cells) + " |")
    return L


def to_markdown(lb: dict, *, title: str = "tirl leaderboard", note: str = "") -> str:
    h = lb["headline_context"]
    envs = lb["envs"]
    std = len(lb["seeds"]) > 1
    fmt = lambda ms: _fmt(ms, std)
    stat = f"Mean (std) over seeds {lb['seeds']}" if std else f"One seed ({lb['seeds'][0]}): no std or interval"
    L = [
        f"# {title}",
        "",
        note,
        "",
        f"{stat}; headline training context **{h}**. Place: mean final distance "
        "in cm (lower is better); PegHole: success % (higher is better); *planned cm*: the mean keypoint "
        "distance of the plan's last state in the kinematic model, before physics (what the paper's appendix "
        "measures). Test tasks are the paper's meta-test protocol (durations x goal bins) executed in the "
        "simulator the method was trained in (PyBullet unless its name says otherwise, e.g. `(mujoco)`). "
        "Methods are `cost [inner rule/settings]`: `gn/tuned` is ours (Gauss-Newton inner step, settings from "
        "training-loss curves), `paper/paper` the paper's setting; `[naive]` rows are the floor: plans with no "
        "strategy (`tirl_envs.naive`); `bc [baseline]` is behaviour cloning on the same training demos, run closed "
        "loop (`tirl_irl.bc`); `[primitive]` rows are movement primitives fitted to the same demos (`dmp` in joint "
        "space, `dmp-cartesian` on the held object's tip, `promp`; `tirl_irl.primitives`), run open loop; "
        "`/goal-exact` (ours) plans whose last keypoints are the goal (`tirl_irl.goal_exact`), from the same "
        "trained cost as the row without it; `/stiff` marks the stiff (non-compliant) env.",
        "",
    ]
    L += ["## Test time (Table I)", ""] + _env_header(envs) + _method_rows(lb, "test", "test_planned_cm")
    pegs = {env: e for env, e in envs.items() if "test_held_success" in e and not success_needs_grasp(env)}
    if pegs:  # TIRL-PegHole-v0's success counts a peg let go that drops in; this asks for the grasp too
        L += [
            "",
            "### PegHole: success with the grasp still held (Table I)",
            "",
            "| method | " + " | ".join(f"{env.split('-')[1]} success % | held %" for env in pegs) + " |",
            "|---|" + "---|---|" * len(pegs),
        ]
        L += [
            f"| {meth} | "
            + " | ".join(f"{fmt(e['test'].get(meth))} | {fmt(e['test_held_success'].get(meth))}" for e in pegs.values())
            + " |"
            for meth in lb["methods"]
        ]
    if (
        len(
            [
                v
                for v in lb["variants"]
                if not v.startswith(("naive", "baseline", "primitive")) and "goal-exact" not in v
            ]
        )
        > 2
    ):
        L += ["", "## By variant (the ablation)", ""]
        costs = list(dict.fromkeys(c for c in lb["cost_of"].values()))
        cols = [(env, c) for env in envs for c in costs]
        L += [
            "| variant | " + " | ".join(f"{env.split('-')[1]} {c}" for env, c in cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for v in lb["variants"]:
            cells = []
            for env, c in cols:
                meth = next((m for m in lb["methods"] if lb["cost_of"][m] == c and lb["variant_of"][m] == v), None)
                cells.append(fmt(envs[env]["test"].get(meth)) if meth else "–")
            L.append(f"| {v} | " + " | ".join(cells) + " |")
    if len({x for e in envs.values() for c in e["by_context"].values() for x in c}) > 1:
        L += ["", "### By training context", ""]
        for env, e in envs.items():
            ctxs = sorted({x for c in e["by_context"].values() for x in c})
            L += [
                f"**{env}** ({e['metric']})",
                "",
                "| method | " + " | ".join(ctxs) + " |",
                "|---|" + "---|" * len(ctxs),
            ]
            L += [
                f"| {meth} | " + " | ".join(fmt(v.get(x)) for x in ctxs) + " |" for meth, v in e["by_context"].items()
            ]
            L.append("")
    L += ["", "## Per goal bin (Tables III and IV): metric, then planned cm", ""]
    for env, e in envs.items():
        bins = sorted({b for c in e["by_bin"].values() for b in c}, key=float)
        L += [
            f"**{env}** ({e['metric']} / planned cm)",
            "",
            "| method | " + " | ".join(f"{b} cm" for b in bins) + " | avg |",
            "|---|" + "---|" * (len(bins) + 1),
        ]
        for meth, v in e["by_bin"].items():
            cells = [("–" if b not in v else f"{v[b]['metric'][0]:.2f} / {_num(v[b]['planned_cm'][0])}") for b in bins]
            L.append(f"| {meth} | " + " | ".join(cells) + f" | {fmt(e['test'].get(meth))} |")
        L.append("")
    L += ["## Per duration: metric and speed error (executed vs the expert's keypoints, cm²)", ""]
    for env, e in envs.items():
        durs = sorted({d for c in e["by_duration"].values() for d in c}, key=float)
        L += [
            f"**{env}** ({e['metric']} / speed error cm²)",
            "",
            "| method | " + " | ".join(f"{d} s" for d in durs) + " |",
            "|---|" + "---|" * len(durs),
        ]
        for meth, v in e["by_duration"].items():
            cells = [
                ("–" if d not in v else f"{v[d]['metric'][0]:.2f} / {v[d]['speed_error_cm2'][0]:.2f}") for d in durs
            ]
            L.append(f"| {meth} | " + " | ".join(cells) + " |")
        L.append("")
    if any("transfer" in e for e in envs.values()):
        L += [
            "## Transfer: trained in one simulator at 5 Hz, executed in each simulator and at other rates",
            "",
            "Each row is a cost trained on one simulator's demos (PyBullet unless the row says otherwise); each "
            "column says where it was executed, planned with that simulator's own arm. The training simulator "
            "at 5 Hz is the same-simulator, same-rate number. At another rate the plan has round(duration x hz) "
            "steps; the phase is over steps (see the README).",
            "",
        ]
        for env, e in envs.items():
            tr = e.get("transfer")
            if not tr:
                continue
            wheres = list(dict.fromkeys(w for v in tr.values() for w in v if w != "trained_on"))
            wheres.sort(key=lambda w: (float(w.split()[1]), w))
            L += [
                f"**{env}** ({e['metric']})",
                "",
                "| method | trained on | " + " | ".join(wheres) + " |",
                "|---|---|" + "---|" * len(wheres),
            ]
            for meth, v in tr.items():
                L.append(f"| {meth} | {v['trained_on']} | " + " | ".join(fmt(v.get(w)) for w in wheres) + " |")
            L.append("")
    L += (
        ["## Train time (Table II): the training demos' own tasks", ""]
        + _env_header(envs)
        + _method_rows(lb, "train", "train_planned_cm")
    )
    if std:
        L += _robust(lb, envs)
    L += [
        "",
        "## The paper's own numbers (a different simulator and task build: compare orderings, not decimals)",
        "",
        "| cost | "
        + " | ".join(f"{env.split('-')[1]} Table I" for env in paper_numbers.TEST_TIME)
        + " | "
        + " | ".join(f"{env.split('-')[1]} Table II" for env in paper_numbers.TRAIN_TIME)
        + " |",
        "|---|" + "---|" * (len(paper_numbers.TEST_TIME) + len(paper_numbers.TRAIN_TIME)),
    ]
    for c in paper_numbers.COSTS:
        L.append(
            f"| {c} | "
            + " | ".join(_fmt(v.get(c), False) for v in paper_numbers.TEST_TIME.values())
            + " | "
            + " | ".join(_fmt(v.get(c), False) for v in paper_numbers.TRAIN_TIME.values())
            + " |"
        )
    L += [
        "",
        f"Compute: {lb['wall_time_s']['n_cells']} cells, {lb['wall_time_s']['cells_total'] / 60:.1f} "
        "cell-minutes (each cell's wall time, summed over cells).",
        "",
    ]
    return "\n".join(L)


def _robust(lb: dict, envs: dict) -> list[str]:
    L = [
        "",
        "## Robust statistics",
        "",
        "IQM over (seed x duration-bin group) scores with 95% stratified-bootstrap CIs (rliable, 2000 reps); "
        "P(improvement) is the probability that the λ cost beats its non-λ twin (same variant) on a random group.",
        "",
    ] + _env_header(envs, planned=False)
    for meth in lb["methods"]:
        cells = []
        for e in envs.values():
            v = e["iqm"].get(meth)
            cells.append("–" if v is None else f"{v[0]:.2f} [{v[1]:.2f}, {v[2]:.2f}]")
        L.append(f"| {meth} | " + " | ".join(cells) + " |")
    for env, e in envs.items():
        for k, v in e["probability_of_improvement"].items():
            L.append(f"\n- {env}: P({k}) = {v:.2f}")
    return L


def summary(path) -> str:
    """Table I in 10-20 lines: one row per method, each env's metric at the headline context."""
    lb = json.loads(Path(path).read_text())
    std = len(lb["seeds"]) > 1
    envs = lb["envs"]
    cols = [f"{env.removeprefix('TIRL-')} {e['metric']}" for env, e in envs.items()]
    width = max(len(m) for m in lb["methods"])
    seeds = f"mean (std) over seeds {lb['seeds']}" if std else f"seed {lb['seeds'][0]}"
    L = [
        f"Table I (test tasks), context {lb['headline_context']}, {seeds}:",
        f"{'method':<{width}}  " + "  ".join(f"{c:>24}" for c in cols),
    ]
    for m in lb["methods"]:
        L.append(f"{m:<{width}}  " + "  ".join(f"{_fmt(e['test'].get(m), std):>24}" for e in envs.values()))
    return "\n".join(L)


def write(results: Path, rows: list[dict], records: list[dict], *, note: str = "") -> dict:
    lb = {**build(rows, records), **provenance()}
    atomic_write_bytes(results / "leaderboard.json", json.dumps(lb, indent=1).encode())
    atomic_write_bytes(results / "leaderboard.md", to_markdown(lb, note=note).encode())
    return lb
