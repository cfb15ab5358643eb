"""The benchmark's figures (matplotlib, PNG), written next to the leaderboard."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from tirl_bench.leaderboard import Table, metric_of  # noqa: E402
from tirl_envs.demos import atomic_write_bytes  # noqa: E402
from tirl_envs.expert import expert_plan  # noqa: E402
from tirl_envs.tasks import task_for  # noqa: E402

COLOURS = {
    "rbf": "tab:blue",
    "dtw-rbf": "tab:purple",
    "lambda-rbf": "tab:orange",
    "mlp": "tab:green",
    "lambda-mlp": "tab:red",
    "bc": "tab:brown",
    "dmp": "tab:pink",
    "dmp-cartesian": "tab:olive",
    "promp": "tab:cyan",
    "cartesian-line": "0.55",
    "joint-line": "0.3",
}
STYLES = ("-", "--", ":", "-.", (0, (1, 3)))


def _main_methods(t: Table) -> list[str]:
    """The first variant's methods, the baselines, the primitives and the naive floor rows (the compliant ones)."""
    first = next((v for v in t.variants if not v.startswith(("naive", "baseline", "primitive"))), None)
    return [m for m in t.methods if t.variant_of[m] in (first, "naive", "baseline", "primitive")]


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _ci(values) -> tuple[float, float]:
    v = np.asarray(values, dtype=np.float64)
    return float(v.mean()), float(1.96 * v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def by_bin(t: Table, context: str, path: Path) -> None:
    fig, axes = plt.subplots(1, len(t.envs), figsize=(5.5 * len(t.envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], t.envs):
        m = metric_of(env)
        bins = sorted({r["bin_cm"] for k, rows in t.by.items() if k[0] == env and k[4] == "test" for r in rows})
        methods = _main_methods(t)
        width = 0.8 / max(1, len(methods))
        heights = []
        for i, c in enumerate(methods):
            stats = [
                _ci(
                    [
                        m["scale"] * float(r[m["field"]])
                        for s in t.seeds
                        for r in t.by.get((env, c, context, s, "test"), [])
                        if r["bin_cm"] == b
                    ]
                )
                for b in bins
            ]
            ax.bar(
                np.arange(len(bins)) + i * width,
                [s[0] for s in stats],
                width,
                yerr=[s[1] for s in stats],
                color=COLOURS.get(t.cost_of[c]),
                label=c,
                capsize=2,
            )
            heights += [s[0] for s in stats]
        positive = [h for h in heights if h > 0]
        if not m["higher_is_better"] and positive and max(positive) > 20 * min(positive):
            ax.set_yscale("log")  # distances span orders of magnitude: 0.4 cm bars beside 65 cm ones
        ax.set_xticks(np.arange(len(bins)) + width * (len(methods) - 1) / 2, [f"{b:g} cm" for b in bins])
        ax.set_title(f"{env}: {m['name']} by goal bin (context {context})")
        ax.set_ylabel(m["name"])
    handles, labels = axes[0][0].get_legend_handles_labels()  # below the bars, which a legend inside would hide
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4, fontsize=8, frameon=False)
    fig.text(0.01, -0.14, "bars: mean over seeds and episodes; whiskers: 95% normal CI over episodes", fontsize=7)
    _save(fig, path)


def speed_by_duration(t: Table, context: str, path: Path) -> None:
    fig, axes = plt.subplots(1, len(t.envs), figsize=(5.5 * len(t.envs), 3.6), squeeze=False)
    for ax, env in zip(axes[0], t.envs):
        durs = sorted({r["duration"] for k, rows in t.by.items() if k[0] == env and k[4] == "test" for r in rows})
        for c in t.methods:
            if t.variant_of[c].startswith("naive"):
                continue
            stats = [
                _ci(
                    [
                        1e4 * r["speed_error"]
                        for s in t.seeds
                        for r in t.by.get((env, c, context, s, "test"), [])
                        if r["duration"] == d
                    ]
                )
                for d in durs
            ]
            ax.errorbar(
                durs,
                [s[0] for s in stats],
                yerr=[s[1] for s in stats],
                marker="o",
                capsize=2,
                color=COLOURS.get(t.cost_of[c]),
                ls=STYLES[t.variants.index(t.variant_of[c]) % len(STYLES)],
                label=c,
            )
        ax.set_yscale("log")
        ax.set_xlabel("episode duration (s)")
        ax.set_ylabel("speed error: MSE to expert keypoints (cm²)")
        ax.set_title(f"{env}: generalising to different speeds")
    axes[0][0].legend(fontsize=8)
    _save(fig, path)


def lambda_rbf_weights(cost, path: Path, durations=(2.0, 4.0, 6.0), control_hz: float = 5.0) -> None:
    """The learned per-step weights K(lambda x) w of the tip's x and z at several durations."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    names = {3: "tip x", 5: "tip z"}
    for d in durations:
        T = int(round(d * control_hz))
        with torch.no_grad():
            ph = cost.phase(torch.tensor([T]), T)
            w = cost.step_weights(ph.to(cost.weights.dtype))[0].numpy()
        t = np.arange(1, T + 1) / control_hz
        for ax, (k, name) in zip(axes, names.items()):
            ax.plot(t / d, w[:, k], marker=".", label=f"{d:g} s ({T} steps)")
            ax.set_title(f"learned λ-RBF weight on {name}")
            ax.set_xlabel("time / duration (phase)")
    axes[0].legend(fontsize=8)
    fig.text(
        0.01, -0.03, "The same weight profile at every duration: the kernel centres move with the motion.", fontsize=7
    )
    _save(fig, path)


def training_curves(records: list[dict], context: str, path: Path) -> None:
    envs = sorted({r["env"] for r in records}, key=lambda e: ("PegHole" in e, e))
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 3.4), squeeze=False)
    variants = list(dict.fromkeys(r.get("variant_label", "") for r in records if r["train_loss"]))
    for ax, env in zip(axes[0], envs):
        for rec in records:
            if (
                rec["env"] == env
                and rec["context"] == context
                and rec["seed"] == min(r["seed"] for r in records)
                and rec["train_loss"]
            ):
                v = rec.get("variant_label", "")
                ax.plot(
                    rec["train_loss"],
                    color=COLOURS.get(rec["cost"]),
                    ls=STYLES[variants.index(v) % len(STYLES)],
                    label=rec.get("method", rec["cost"]),
                )
        ax.set_yscale("log")
        ax.set_xlabel("epoch (one outer step)")
        ax.set_ylabel("IRL loss (cm²)")
        ax.set_title(f"{env}: training loss (context {context})")
    axes[0][0].legend(fontsize=8)
    _save(fig, path)


def planned_trajectories(costs: dict, env: str, path: Path, durations=(2.0, 4.0, 6.0)) -> None:
    """Tip x and z of plans (model prediction) for the centre goal, next to the expert's, at 3 durations."""
    from tirl_irl.plan import plan

    goal = task_for(env).desired_keypoints((0.0, 0.0))[None]
    fig, axes = plt.subplots(2, len(durations), figsize=(4 * len(durations), 5), sharey="row", squeeze=False)
    for j, d in enumerate(durations):
        _, ex = expert_plan(env, d)
        t = np.arange(len(ex)) / 5.0
        for i, (k, name) in enumerate(((0, "tip x (m)"), (2, "tip z (m)"))):
            ax = axes[i][j]
            ax.plot(t, ex[:, -1, k], "k--", label="expert")
            for c, cost in costs.items():
                p = plan(cost, goal=goal, duration=d)
                ax.plot(t, p.keypoints[0, :, -1, k], color=COLOURS.get(c), label=c)
            ax.set_title(f"{d:g} s") if i == 0 else ax.set_xlabel("time (s)")
            if j == 0:
                ax.set_ylabel(name)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{env}: planned vs expert trajectories")
    _save(fig, path)


def write_all(results: Path, rows: list[dict], records: list[dict], context: str) -> list[Path]:
    from tirl_irl import load_cost

    t = Table(rows)
    out = [results / "by_bin.png", results / "speed_by_duration.png", results / "training_loss.png"]
    by_bin(t, context, out[0])
    speed_by_duration(t, context, out[1])
    training_curves(records, context, out[2])
    seed = min(r["seed"] for r in records)
    main = set(_main_methods(t))
    for env in t.envs:
        loaded = {}
        for rec in records:
            if (
                rec["env"] == env
                and rec["context"] == context
                and rec["seed"] == seed
                and rec.get("method", rec["cost"]) in main
                and (results / "cells" / rec["key"] / "cost" / "cost.json").exists()  # a learned cost, not a primitive
            ):
                loaded[rec["cost"]] = load_cost(results / "cells" / rec["key"] / "cost")
        short = env.split("-")[1].lower()
        if "lambda-rbf" in loaded:
            p = results / f"lambda_rbf_weights_{short}.png"
            lambda_rbf_weights(loaded["lambda-rbf"], p)
            out.append(p)
        if loaded:
            p = results / f"planned_trajectories_{short}.png"
            planned_trajectories(
                {c: loaded[c] for c in loaded if c in ("rbf", "lambda-rbf", "lambda-mlp", "mlp")} or loaded, env, p
            )
            out.append(p)
    return out
