"""Choose the BC baseline's settings from training demos only: 4-fold cross-validation over the demos.

For each env, the context-c demos of seed 0 are split into 4 folds by demo; each candidate trains on 3 folds
and is scored by the mean squared error of dq/ds on the held-out fold, every 100 epochs. A candidate's
score is its held-out error relative to the env's best, averaged over envs; the winner's epoch count is
the minimum of its mean held-out curve. No test task is run. Writes docs/results/bc_settings.md (and .json).

    python -m benchmarks.bc_settings [--out docs]
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tirl_envs import demos as demos_mod
from tirl_envs.demos import atomic_write_bytes

ENVS = ("TIRL-Place-v0", "TIRL-PegHole-v1")


@dataclass(frozen=True)
class Grid:
    hidden: tuple[int, ...] = (32, 128)
    weight_decay: tuple[float, ...] = (0.0, 1e-3, 1e-2)
    layers: int = 2
    lr: float = 3e-3
    max_epochs: int = 3000
    folds: int = 4
    context: str = "c"
    seed: int = 0


def cross_validate(grid: Grid) -> dict:
    from tirl_irl.bc import fit_bc

    results = {}
    for env in ENVS:
        ds = demos_mod.collect(env, grid.context, grid.seed)
        for hidden, wd in itertools.product(grid.hidden, grid.weight_decay):
            curves = []
            for k in range(grid.folds):
                held = [d for i, d in enumerate(ds) if i % grid.folds == k]
                train = [d for i, d in enumerate(ds) if i % grid.folds != k]
                p = fit_bc(
                    train,
                    heldout=held,
                    seed=grid.seed,
                    settings={
                        "hidden": hidden,
                        "layers": grid.layers,
                        "epochs": grid.max_epochs,
                        "lr": grid.lr,
                        "weight_decay": wd,
                    },
                )
                curves.append([e for _, e in p.heldout_error])
            epochs = [e for e, _ in p.heldout_error]
            results.setdefault(f"{hidden}/{wd:g}", {})[env] = {
                "epochs": epochs,
                "heldout_mse": np.mean(curves, 0).tolist(),
            }
            print(env, hidden, wd, f"best held-out {min(np.mean(curves, 0)):.4f}", flush=True)
    return results


def choose(results: dict, grid: Grid) -> dict:
    best = {env: min(min(r[env]["heldout_mse"]) for r in results.values()) for env in ENVS}
    score = {k: float(np.mean([min(r[env]["heldout_mse"]) / best[env] for env in ENVS])) for k, r in results.items()}
    winner = min(score, key=score.get)
    mean_curve = np.mean([np.asarray(results[winner][env]["heldout_mse"]) / best[env] for env in ENVS], 0)
    epochs = results[winner][ENVS[0]]["epochs"][int(np.argmin(mean_curve))]
    hidden, wd = winner.split("/")
    return {
        "settings": {
            "hidden": int(hidden),
            "layers": grid.layers,
            "epochs": int(epochs),
            "lr": grid.lr,
            "weight_decay": float(wd),
        },
        "relative_score": score,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/results", help="directory for bc_settings.md/.json")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    grid = Grid()
    results = cross_validate(grid)
    chosen = choose(results, grid)
    out = Path(args.out)
    atomic_write_bytes(
        out / "bc_settings.json", json.dumps({"grid": grid.__dict__, "results": results, **chosen}, indent=1).encode()
    )
    lines = [
        "# BC settings from 4-fold cross-validation over the training demos",
        "",
        f"Context {grid.context}, seed {grid.seed}, {grid.folds} folds by demo, Adam lr {grid.lr}, "
        f"{grid.layers} tanh layers, up to {grid.max_epochs} epochs. Score: held-out MSE of dq/ds relative to "
        "each env's best candidate, averaged over envs (lower is better). No test task is used.",
        "",
        "| hidden / weight decay | "
        + " | ".join(f"{e} best held-out MSE (epoch)" for e in ENVS)
        + " | relative score |",
        "|---|" + "---|" * (len(ENVS) + 1),
    ]
    for k, r in results.items():
        cells = [
            f"{min(r[e]['heldout_mse']):.4f} ({r[e]['epochs'][int(np.argmin(r[e]['heldout_mse']))]})" for e in ENVS
        ]
        lines.append(f"| {k} | " + " | ".join(cells) + f" | {chosen['relative_score'][k]:.3f} |")
    lines += ["", f"Chosen: `{chosen['settings']}` (tirl_irl.bc.DEFAULT_SETTINGS).", ""]
    atomic_write_bytes(out / "bc_settings.md", "\n".join(lines).encode())
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
