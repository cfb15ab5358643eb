"""Trainer and planner speed, measured in one run.

    python -m benchmarks.perf_train [--repeats 5] [--threads 1]

1. Time per outer epoch on context c (12 demos of TIRL-Place-v0) for every cost and inner rule (gn, paper,
   with each rule's default settings): the batched trainer (one padded batch, one outer step) against a
   per-demo Python loop in the style of the earlier code (inner loop and outer step for one demo at a time).
   Both do the same inner steps per demo.
2. The reference's work (the earlier public model-based IRL code of Das et al., 2020, which the paper builds on): RBF, T = 10 (2 s at 5 Hz), 3 demos,
   1 inner step; time per (outer step x demo), against the reference's 320 ms measured on this machine.
3. Latency of one plan with T = 30 (6 s at 5 Hz) and 5 inner steps, for one task and for 30 tasks at once,
   under each rule, with a lambda-MLP trained for ``--plan-epochs`` epochs first (an untrained cost drives
   the arm into its joint limits, which takes the slower clamped path).

Times are the median of ``--repeats`` runs after one warm-up, with ``--threads`` torch threads (default 1,
the library's policy; see ``tirl_irl.threads``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from tirl_envs import demos as demos_mod
from tirl_envs.tasks import task_for
from tirl_irl import costs, rules
from tirl_irl.adam import Adam
from tirl_irl.data import base_horizon, from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.fit import fit, solver_settings
from tirl_irl.plan import held_start, plan
from tirl_irl.train import outer_loss

ENV = "TIRL-Place-v0"
#: The reference's time per (outer step x demo) on this work, measured side by side on this machine.
REFERENCE_MS_PER_DEMO_STEP = 320.0


def _median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def epoch_times(batch, name: str, rule: str, repeats: int, **overrides) -> tuple[float, float]:
    model = KinematicModel()
    torch.manual_seed(0)
    cost = costs.make(name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch))
    d = solver_settings(rules.settings_for(name, rule, **overrides), batch)
    solver = rules.solver_for(d)
    opt = Adam(cost.parameters(), lr=d["outer_lr"])  # the trainer's
    singles = [batch.select([i]) for i in range(len(batch))]
    # as the trainer does: the rollout of the initial (zero) actions is computed once, not every epoch
    start = held_start(model, batch.q0, batch.n_steps)
    starts = [held_start(model, one.q0, one.n_steps) for one in singles]

    def batched():
        opt.zero_grad()
        outer_loss(cost, model, solver, batch, start=start).backward()
        opt.step()

    def looped():
        for one, one_start in zip(singles, starts):
            opt.zero_grad()
            outer_loss(cost, model, solver, one, start=one_start).backward()
            opt.step()

    return _median_time(batched, repeats), _median_time(looped, repeats)


def reference_work_times(rule: str, repeats: int) -> float:
    """ms per (outer step x demo) for RBF on 3 demos of 2 s (T = 10) with 1 inner step, batched."""
    ds = [demos_mod.expert_demo(ENV, 2.0, offset) for offset in ((0.0, 0.0), (0.005, 0.0), (0.0, -0.005))]
    batch = from_demos(ds)
    batched, _ = epoch_times(batch, "rbf", rule, repeats, inner_steps=1)
    return 1e3 * batched / len(batch)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per figure (default %(default)s)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s)")
    ap.add_argument(
        "--plan-epochs", type=int, default=300, help="training epochs of the planned cost (default %(default)s)"
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    batch = from_demos(demos_mod.collect(ENV, "c", seed=0))
    print(f"\nouter epoch on context c ({len(batch)} demos, horizons {sorted(batch.horizons.tolist())})")
    print(
        f"{'cost':>11} | {'rule':>5} | {'inner steps':>11} | {'batched ms':>10} | {'per-demo loop ms':>16} | "
        f"{'speed-up':>8}"
    )
    for rule in rules.INNER_RULES:
        for name in costs.COST_NAMES:
            if name == "dtw-rbf":
                continue  # the same computation as rbf once the demos are aligned
            b, l_ = epoch_times(batch, name, rule, args.repeats)
            steps = rules.settings_for(name, rule).inner_steps
            print(f"{name:>11} | {rule:>5} | {steps:11d} | {1e3 * b:10.1f} | {1e3 * l_:16.1f} | {l_ / b:7.1f}x")

    print("\nthe reference's work: rbf, T = 10, 3 demos, 1 inner step (batched)")
    for rule in rules.INNER_RULES:
        ms = reference_work_times(rule, args.repeats * 4)
        print(
            f"  {rule:>5}: {ms:.3f} ms per (outer step x demo); reference {REFERENCE_MS_PER_DEMO_STEP:.0f} ms: "
            f"{REFERENCE_MS_PER_DEMO_STEP / ms:.0f}x (target >= 1000x, <= 0.32 ms)"
        )

    task = task_for(ENV)
    goal1 = task.desired_keypoints((0.01, 0.005))[None]
    goals30 = np.repeat(goal1, 30, axis=0)
    for rule in rules.INNER_RULES:
        cost, _ = fit(
            "lambda-mlp", batch, rules.settings_for("lambda-mlp", rule, epochs=args.plan_epochs, inner_steps=5)
        )
        one = _median_time(lambda: plan(cost, goal=goal1, duration=6.0, threads=args.threads), args.repeats * 4)
        many = _median_time(lambda: plan(cost, goal=goals30, duration=6.0, threads=args.threads), args.repeats)
        print(
            f"plan ({rule}), T = 30 steps, 5 inner steps (lambda-mlp, {args.plan_epochs} epochs): {1e3 * one:.1f} ms "
            f"for 1 task (target <= 2 ms), {1e3 * many:.1f} ms for 30 tasks ({1e3 * many / 30:.2f} ms per task); "
            f"control period at 5 Hz: 200 ms"
        )


if __name__ == "__main__":
    main()
