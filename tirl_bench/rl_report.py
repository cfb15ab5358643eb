"""Tables and plots of ``tirl rl`` results (``tirl_bench.rl.run``'s results.json)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def mean_over_seeds(agents: list[dict]) -> dict:
    """Per agent name (in first-seen order) and duration, each metric of ``eval`` averaged over its seeds."""
    out = {}
    for name in dict.fromkeys(a["reward"] for a in agents):
        mine = [a for a in agents if a["reward"] == name]
        out[name] = {
            d: {k: float(np.mean([a["eval"][d][k] for a in mine])) for k in mine[0]["eval"][d]} for d in mine[0]["eval"]
        }
    return out


def held(scores: dict) -> str:
    """The "(n% held)" suffix where success with the grasp held differs from success (PegHole allows a drop)."""
    with_grasp = scores.get("success_with_grasp_rate", scores["success_rate"])
    return "" if with_grasp == scores["success_rate"] else f" ({100 * with_grasp:.0f}% held)"


def to_markdown(results: dict) -> str:
    p = results["preset"]
    durs = [f"{d:.1f}" for d in p["eval_durations"]]
    L = [
        f"# RL on learned rewards: {p['algo'].upper()} on {p['env']}, {p['timesteps']} steps, seeds {p['seeds']}",
        "",
        f"Trained on random durations 2-6 s with the commanded duration observed; learned rewards in the "
        f"`{p['mode']}` mode; env reward `{p['env_reward_type']}`. Scored on the env's true success, final "
        f"distance and speed error ({p['eval_goals']} goals in the 1 cm bin per duration, mean over seeds). "
        f"Wall: {results['wall_s'] / 60:.1f} min"
        + (
            f" ({results['reused']} agents reused from an earlier run in this directory)"
            if results.get("reused")
            else ""
        )
        + ".",
        "",
        "| reward | " + " | ".join(f"{d} s success | {d} s dist cm | {d} s speed err cm²" for d in durs) + " |",
        "|---|" + "---|---|---|" * len(durs),
    ]
    for reward, by_d in results["rewards"].items():
        cells = [
            f"{100 * by_d[d]['success_rate']:.0f}%{held(by_d[d])} | {by_d[d]['final_distance_cm']:.2f} | "
            f"{by_d[d]['speed_error_cm2']:.2f}"
            for d in durs
        ]
        L.append(f"| {reward} | " + " | ".join(cells) + " |")
    kept = [a for a in results.get("agents", []) if a.get("last_policy")]
    if kept:
        L += [
            "",
            f"Scored: the policy of the best training window (`keep_best`: the last {p.get('best_window')} episodes "
            "of each duration group, scored by the lowest group's success with the grasp held). "
            "The last policy, for comparison (success per duration):",
            "",
            "| agent | seed | best training window | at step | "
            + " | ".join(f"last policy {d} s" for d in durs)
            + " |",
            "|---|---|---|---|" + "---|" * len(durs),
        ]
        for a in kept:
            L.append(
                f"| {a['reward']} | {a['seed']} | {100 * a['best_training_success']:.0f}% | {a['best_at_step']} | "
                + " | ".join(f"{100 * a['last_policy'][d]['success_rate']:.0f}%" for d in durs)
                + " |"
            )
    starts = [(a, k) for a in results.get("agents", []) for k in ("plan_alone", "cloned_alone") if a.get(k)]
    if starts:
        L += [
            "",
            "Where SAC started (no RL): a residual's plan (a = 0), or a `+bc` agent's cloned actor:",
            "",
            "| agent | seed | start | " + " | ".join(f"{d} s success | {d} s cm" for d in durs) + " |",
            "|---|---|---|" + "---|---|" * len(durs),
        ]
        for a, k in starts:
            L.append(
                f"| {a['reward']} | {a['seed']} | {'plan' if k == 'plan_alone' else 'cloned actor'} | "
                + " | ".join(
                    f"{100 * a[k][d]['success_rate']:.0f}%{held(a[k][d])} | {a[k][d]['final_distance_cm']:.2f}"
                    for d in durs
                )
                + " |"
            )
    return "\n".join(L) + "\n"


def plot_curves(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    durs = [f"{d:.1f}" for d in results["preset"]["eval_durations"]]
    fig, axes = plt.subplots(1, len(durs), figsize=(4.2 * len(durs), 3.3), sharey=True, squeeze=False)
    for ax, d in zip(axes[0], durs):
        for reward in results["rewards"]:
            curves = [a["learning_curve"] for a in results["agents"] if a["reward"] == reward and a["learning_curve"]]
            if curves:
                n = min(len(c) for c in curves)
                steps = [c["steps"] for c in curves[0][:n]]
                ax.plot(steps, [100 * np.mean([c[i][d] for c in curves]) for i in range(n)], marker=".", label=reward)
        ax.set_title(f"{d} s")
        ax.set_xlabel("environment steps")
    axes[0][0].set_ylabel("true success % (deterministic policy)")
    axes[0][0].legend(fontsize=7)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
