"""Training-loss curves behind the tuned settings of ``tirl_irl.rules`` (training demos only).

For each env, cost and inner rule, every candidate setting is trained for ``--epochs`` epochs on the
context-c demos of seed 0 and its IRL training loss is recorded at every epoch. Nothing here looks at
test tasks or physics. The choice rule, applied per (env, cost, rule) and then agreed across envs:

* per (cost, rule), the candidate with the lowest final training loss relative to the best candidate of each
  env, averaged over the envs (one setting serves both envs); a candidate within 20% of that score that
  trains at least 2x faster is taken instead (the paper grid has a time budget);
* its epochs: the full budget if, on any env, the loss still fell by more than 10% over its last two thirds,
  else a third of it.

    python -m benchmarks.train_curves --out results/train_curves      # ~20 min on 2 cores

``--envs`` reruns some envs and keeps the others' curves from ``--out/curves.json`` when they were made in the
same scene (``tirl_envs.tasks.scene_fingerprint``).

Writes ``curves.json``, ``train_curves.md`` (the table) and ``train_curves.png`` (the curves).
"""

from __future__ import annotations

import argparse
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from tirl_bench.pool import process_pool
from tirl_envs import demos as demos_mod
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.tasks import scene_fingerprint

ENVS = ("TIRL-Place-v0", "TIRL-PegHole-v1")
COSTS = ("rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp")


@dataclass(frozen=True)
class Candidate:
    rule: str
    kind: str  # "structured" or "mlp"
    settings: dict = field(hash=False)

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.settings.items())


CANDIDATES = [
    *(Candidate("paper", "structured", {"inner_lr": 1e-3, "outer_lr": lr}) for lr in (1e-3, 1e-2)),
    *(
        Candidate("gn", "structured", {"inner_lr": ilr, "outer_lr": lr})
        for ilr, lr in ((8.0, 1e-3), (8.0, 1e-2), (4.0, 1e-3), (16.0, 1e-3))
    ),
    *(Candidate("paper", "mlp", {"inner_steps": 5, "inner_lr": 0.3, "outer_lr": lr}) for lr in (1e-3, 1e-2, 3e-2)),
    *(
        Candidate("gn", "mlp", {"inner_steps": k, "inner_lr": ilr, "outer_lr": lr})
        for k, ilr, lr in ((5, 3.0, 1e-3), (5, 3.0, 1e-2), (5, 3.0, 3e-2), (5, 8.0, 1e-2), (1, 8.0, 1e-2))
    ),
]


def _run(job) -> dict:
    import torch

    torch.set_num_threads(1)
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    env, cost, cand, epochs, demo_path = job
    train = demos_mod.load(demo_path)
    t0 = time.perf_counter()
    _, hist = fit(
        cost, train, settings_for(cost, cand.rule, "tuned", epochs=epochs, lr_decay=1.0, **cand.settings), seed=0
    )
    return {
        "env": env,
        "cost": cost,
        "rule": cand.rule,
        "settings": cand.settings,
        "label": cand.label,
        "loss": hist.train_loss,
        "wall_s": time.perf_counter() - t0,
        "scene": scene_fingerprint(env),
    }


def kept_curves(out: Path, rerun: set[str]) -> list[dict]:
    """Curves in ``out/curves.json`` of envs not rerun, if made in the current scene of their env."""
    path = out / "curves.json"
    if not path.exists():
        return []
    return [
        c
        for c in json.loads(path.read_text())["curves"]
        if c["env"] not in rerun and c.get("scene") == scene_fingerprint(c["env"])
    ]


def choose(curves: list[dict]) -> dict:
    """Per (cost, rule): the chosen settings and epochs (see the module docstring)."""
    best_in_env = {}
    for c in curves:
        k = (c["env"], c["cost"], c["rule"])
        best_in_env[k] = min(best_in_env.get(k, float("inf")), c["loss"][-1])
    groups: dict = {}
    for c in curves:
        groups.setdefault((c["cost"], c["rule"]), {}).setdefault(c["label"], []).append(c)
    out = {}
    for (cost, rule), by_label in groups.items():
        score = {
            lab: sum(c["loss"][-1] / best_in_env[c["env"], cost, rule] for c in cs) / len(cs)
            for lab, cs in by_label.items()
        }
        wall = {lab: sum(c["wall_s"] for c in cs) / len(cs) for lab, cs in by_label.items()}
        label = min(score, key=score.get)
        cheaper = [lab for lab in score if score[lab] <= 1.2 * score[label] and 2 * wall[lab] <= wall[label]]
        if cheaper:
            label = min(cheaper, key=score.get)
        chosen = by_label[label]
        n = len(chosen[0]["loss"])
        still_falling = any(c["loss"][-1] < 0.9 * c["loss"][n // 3 - 1] for c in chosen)
        out[f"{cost}|{rule}"] = {
            "settings": chosen[0]["settings"],
            "epochs": n if still_falling else n // 3,
            "relative_score": score[label],
            "wall_s": wall[label],
            "final_loss": {c["env"]: c["loss"][-1] for c in chosen},
        }
    return out


def plot(curves: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    costs = [cost for cost in COSTS if any(c["cost"] == cost for c in curves)]  # a partial run: its own costs
    fig, axes = plt.subplots(len(ENVS), len(costs), figsize=(4 * len(costs), 3.2 * len(ENVS)), squeeze=False)
    for i, env in enumerate(ENVS):
        for j, cost in enumerate(costs):
            ax = axes[i][j]
            for c in curves:
                if c["env"] == env and c["cost"] == cost:
                    ax.plot(c["loss"], ls="-" if c["rule"] == "gn" else "--", lw=1, label=f"{c['rule']}: {c['label']}")
            ax.set_yscale("log")
            ax.set_title(f"{env.split('-')[1]} {cost}", fontsize=9)
            ax.set_xlabel("epoch")
            if j == 0:
                ax.set_ylabel("training IRL loss (cm²)")
            ax.legend(fontsize=5)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def to_markdown(curves: list[dict], chosen: dict) -> str:
    L = [
        "# Training-loss curves behind the tuned settings",
        "",
        "Context c, seed 0, training demos only. Final training IRL loss (cm²) of each candidate; "
        "the chosen one per (cost, rule) in bold.",
        "",
        "| env | cost | rule | candidate | loss at 1/3 | final loss | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in curves:
        mark = "**" if chosen[f"{c['cost']}|{c['rule']}"]["settings"] == c["settings"] else ""
        n = len(c["loss"])
        L.append(
            f"| {c['env']} | {c['cost']} | {c['rule']} | {mark}{c['label']}{mark} | {c['loss'][n // 3 - 1]:.3f} | "
            f"{c['loss'][-1]:.3f} | {c['wall_s']:.0f} |"
        )
    L += ["", "Chosen epochs: the full budget if the loss still fell by more than 10% over its last two thirds.", ""]
    for key, v in chosen.items():
        losses = ", ".join(f"{e.split('-')[1]} {v_:.3f}" for e, v_ in v["final_loss"].items())
        L.append(f"- {key.replace('|', ' / ')}: {v['settings']}, {v['epochs']} epochs (final loss {losses})")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/train_curves", help="output directory (default %(default)s)")
    ap.add_argument("--epochs", type=int, default=3000, help="epochs per candidate (default %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    ap.add_argument("--envs", default=",".join(ENVS), help="comma-separated env ids (default: both)")
    ap.add_argument("--costs", default=",".join(COSTS), help="comma-separated costs (default: all five)")
    ap.add_argument("--rules", default="paper,gn", help="comma-separated inner rules (default: both)")
    ap.add_argument("--replot", action="store_true", help="only remake the table and plot from --out/curves.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        return _write(out, json.loads((out / "curves.json").read_text())["curves"])
    jobs = []
    rules = set(args.rules.split(","))
    if not rules or not rules <= {"paper", "gn"}:
        raise SystemExit(f"--rules takes a comma-separated subset of paper,gn; got {args.rules!r}")
    from tirl_irl.costs import is_structured

    for env in args.envs.split(","):
        path = out / f"demos_{env}_c_s0_{scene_fingerprint(env)}.npz"  # never demos of another scene
        if not path.exists():
            demos_mod.save(demos_mod.collect(env, "c", 0), path, context="c", seed=0)
        for cost in args.costs.split(","):
            kind = "structured" if is_structured(cost) else "mlp"
            jobs += [
                (env, cost, cand, args.epochs, str(path))
                for cand in CANDIDATES
                if cand.kind == kind and cand.rule in rules
            ]
    with process_pool(args.workers) as pool:
        # a partial rerun (--envs) keeps the other envs' curves, since one setting serves both envs
        curves = kept_curves(out, set(args.envs.split(",")))
        for res in pool.map(_run, jobs):
            curves.append(res)
            print(
                f"{res['env']} {res['cost']} {res['rule']} {res['label']}: loss {res['loss'][0]:.2f} -> "
                f"{res['loss'][-1]:.3f} ({res['wall_s']:.0f} s)",
                flush=True,
            )
    return _write(out, curves)


def _write(out: Path, curves: list[dict]) -> int:
    chosen = choose(curves)
    atomic_write_bytes(out / "curves.json", json.dumps({"curves": curves, "chosen": chosen}).encode())
    atomic_write_bytes(out / "train_curves.md", to_markdown(curves, chosen).encode())
    plot(curves, out / "train_curves.png")
    print(to_markdown(curves, chosen))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
