"""Merge ``tirl rl`` runs of the same preset on different seeds into one table per agent, seed by seed.

    python -m benchmarks.rl_seeds results/rl-full3 results/rl-place-seeds12b --out docs/rl_seeds_place

Each input is a results directory (or its ``results.json``) written by ``tirl rl``. The runs must share
every preset setting except ``FREE_FIELDS`` (an agent trained under other settings is not the same agent; a
field only one run has, added by a later version, is not compared), and no (agent, seed) may appear twice.
Writes ``<out>.json`` (the agents, and per agent and duration the mean over seeds) and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tirl_bench.rl_report import held, mean_over_seeds
from tirl_envs.demos import atomic_write_bytes

#: preset fields that may differ between the merged runs: which agents and seeds each one trained
FREE_FIELDS = ("name", "seeds", "agents", "extra", "gail")


def load(path: Path) -> dict:
    path = path / "results.json" if path.is_dir() else path
    if not path.exists():
        raise ValueError(f"{path}: no results.json (give a directory written by `tirl rl`)")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(results, dict) or not {"preset", "agents"} <= set(results):
        raise ValueError(f"{path}: not a `tirl rl` results file (needs 'preset' and 'agents')")
    return results


def merge(runs: list[dict]) -> dict:
    """One record: the common preset, every agent of every run, and per agent the seed means."""
    if not runs:
        raise ValueError("give at least one results directory")
    common = {k: v for k, v in runs[0]["preset"].items() if k not in FREE_FIELDS}
    for r in runs[1:]:
        other = {k: v for k, v in r["preset"].items() if k not in FREE_FIELDS}
        # a field only one run has was added by a later version, at a default that keeps earlier behaviour
        diff = sorted(k for k in set(common) & set(other) if common[k] != other[k])
        if diff:
            raise ValueError(f"the runs differ in preset settings {diff}: only {list(FREE_FIELDS)} may differ")
    agents, seen = [], set()
    for r in runs:
        for a in r["agents"]:
            key = (a["reward"], a["seed"])
            if key in seen:
                raise ValueError(f"agent {a['reward']!r} on seed {a['seed']} appears in more than one run")
            seen.add(key)
            agents.append(a)
    seeds = {
        name: sorted(a["seed"] for a in agents if a["reward"] == name)
        for name in dict.fromkeys(a["reward"] for a in agents)
    }
    return {
        "preset": common,
        "wall_s": [r.get("wall_s") for r in runs],
        "seeds": seeds,
        "rewards": mean_over_seeds(agents),
        "agents": agents,
    }


def to_markdown(merged: dict, title: str) -> str:
    p = merged["preset"]
    durs = [f"{d:.1f}" for d in p["eval_durations"]]
    L = [
        f"# {title}",
        "",
        f"{p['algo'].upper()} on {p['env']}, {p['timesteps']} steps per agent; "
        f"{p['eval_goals']} goals in the 1 cm bin per duration and seed. Success (with the grasp held where it "
        "differs) / final distance cm / speed error cm², of the kept policy (`keep_best`). Written by "
        "`python -m benchmarks.rl_seeds`.",
        "",
        "| agent | seed | " + " | ".join(f"{d} s" for d in durs) + " | last policy, success | plan alone, success |",
        "|---|---|" + "---|" * len(durs) + "---|---|",
    ]

    def cell(s: dict) -> str:
        return f"{100 * s['success_rate']:.0f}%{held(s)} / {s['final_distance_cm']:.2f} / {s['speed_error_cm2']:.2f}"

    def successes(scores: dict | None) -> str:
        return "–" if not scores else " / ".join(f"{100 * scores[d]['success_rate']:.0f}" for d in durs) + " %"

    for name, by_d in merged["rewards"].items():
        for a in sorted((a for a in merged["agents"] if a["reward"] == name), key=lambda a: a["seed"]):
            L.append(
                f"| {name} | {a['seed']} | "
                + " | ".join(cell(a["eval"][d]) for d in durs)
                + f" | {successes(a.get('last_policy'))} | {successes(a.get('plan_alone'))} |"
            )
        L.append(f"| **{name}** | **mean** | " + " | ".join(cell(by_d[d]) for d in durs) + " | | |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="results directories written by `tirl rl`")
    ap.add_argument("--out", type=Path, required=True, help="output path without suffix (writes .json and .md)")
    ap.add_argument("--title", default="RL on learned rewards, seed by seed")
    args = ap.parse_args(argv)
    merged = merge([load(p) for p in args.runs])
    atomic_write_bytes(args.out.with_suffix(".json"), json.dumps(merged, indent=1).encode())
    atomic_write_bytes(args.out.with_suffix(".md"), to_markdown(merged, args.title).encode())
    print(to_markdown(merged, args.title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
