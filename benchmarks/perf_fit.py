"""Training time of one bench cell, per cost and inner rule: what a cell of the paper grid trains.

    python -m benchmarks.perf_fit [--env TIRL-Place-v0] [--costs lambda-rbf,lambda-mlp] [--rules gn,paper]
                                  [--context c] [--seed 0] [--epochs N]

Each cost trains on the env's expert demos of ``--context`` with the settings of its rule's default profile
(gn/tuned, paper/paper: what ``tirl bench --preset paper`` trains), on 1 torch thread; one line per cell
with the epochs run, wall and CPU seconds, the final training loss and how many epochs took the closed form
(``tirl_irl.linear_plan``, which every structured epoch takes, joint limits included; the MLP costs' epochs
go through autograd), and a JSON line for scripts.
``--epochs`` caps the budget (then the time is for that many epochs). It uses only ``fit`` and
``rules.settings_for``, so the same file times an older checkout: ``PYTHONPATH=<checkout> python
benchmarks/perf_fit.py`` (what the speed notes compare, interleaved, with medians of repeated runs).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from tirl_envs import demos as demos_mod
from tirl_irl import rules
from tirl_irl.fit import fit


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="TIRL-Place-v0")
    ap.add_argument("--costs", default="rbf,dtw-rbf,lambda-rbf,mlp,lambda-mlp")
    ap.add_argument("--rules", default="gn,paper")
    ap.add_argument("--context", default="c")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=None, help="cap on the epochs (unset: the profile's budget)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    demos = demos_mod.collect(args.env, args.context, seed=0)
    for rule in args.rules.split(","):
        for name in args.costs.split(","):
            settings = rules.settings_for(name, rule)
            if args.epochs is not None:
                settings = settings.replace(epochs=min(args.epochs, settings.epochs))
            t0, c0 = time.perf_counter(), time.process_time()
            _, hist = fit(name, demos, settings, seed=args.seed)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            run = len(hist.train_loss)
            closed = getattr(hist, "closed_form_epochs", None)  # None: an older checkout's History
            print(
                f"{name:>11} [{rule}/{settings.profile}]: {run} of {settings.epochs} epochs, {wall:7.1f} s wall "
                f"({cpu:.1f} s CPU, {1e3 * wall / max(run, 1):.2f} ms per epoch), final loss {hist.train_loss[-1]:.6f}"
                + ("" if closed is None else f"; {closed} epochs in closed form, {run - closed} through autograd")
            )
            record = {"cost": name, "rule": rule, "epochs_run": run, "wall_s": wall, "cpu_s": cpu}
            record |= {} if closed is None else {"closed_form_epochs": closed}
            print(json.dumps({**record, "loss": hist.train_loss[-1]}))


if __name__ == "__main__":
    main()
