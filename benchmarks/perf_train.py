"""Trainer and planner speed, measured in one run.

    python -m benchmarks.perf_train [--repeats 5] [--threads 1] [--plan-epochs 300] [--costs rbf,lambda-mlp]

1. Time per outer epoch on context c (12 demos of TIRL-Place-v0) for every cost and inner rule (gn, paper,
   with each rule's default settings): the batched trainer (one padded batch, one outer step) against a
   per-demo Python loop in the style of the earlier code (inner loop and outer step for one demo at a time).
   Both do the same inner steps per demo.
2. The reference's work (the earlier public model-based IRL code of Das et al., 2020, which the paper builds
   on): RBF, T = 10 (2 s at 5 Hz), 3 demos, 1 inner step; time per (outer step x demo) on both schedules,
   batched and one outer step per demo (the earlier code's), against ``REFERENCE_MS_PER_DEMO_STEP``, a
   measurement of that code (see there), not re-measured here.
3. Latency of one plan with T = 30 (6 s at 5 Hz) and 5 inner steps, for one task and for 30 tasks at once,
   under each rule, with a lambda-MLP trained for ``--plan-epochs`` epochs first (an untrained cost drives
   the arm into its joint limits, which takes the slower clamped path).

Times are the median of ``--repeats`` runs after one warm-up, wall time with the process's CPU time beside it
(CPU well below wall means the machine was busy), with ``--threads`` torch threads (default 1, the library's
policy; see ``tirl_irl.threads``).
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
from tirl_irl.linear_plan import LinearPlan
from tirl_irl.plan import held_start, plan
from tirl_irl.train import outer_loss

ENV = "TIRL-Place-v0"
#: The earlier code's time per (outer step x demo) on the reference's work, a measurement, not a constant of
#: nature: made by the tirl developers on 2026-12-18 on the project's 2-core x86-64 CI machine (1 torch
#: thread, CPU only), running the earlier public code's own training loop on RBF, T = 10, 3 demos, 1 inner
#: step, one outer step per demo; the medians of repeated runs ranged over these bounds (ms). Our side is
#: re-measured by every run; this side is not, so the printed ratios carry the load of two different days.
REFERENCE_MS_PER_DEMO_STEP = (347.0, 460.0)


def _median_time(fn, repeats: int, *, with_cpu: bool = False):
    """Median wall seconds of ``repeats`` calls after a warm-up (and the median CPU seconds, ``with_cpu``)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return (statistics.median(wall), statistics.median(cpu)) if with_cpu else statistics.median(wall)


def epoch_times(batch, name: str, rule: str, repeats: int, **overrides):
    """((wall, cpu) of one batched outer epoch, (wall, cpu) of the per-demo loop), seconds."""
    model = KinematicModel()
    torch.manual_seed(0)
    cost = costs.make(name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch))
    d = solver_settings(rules.settings_for(name, rule, **overrides), batch)
    solver = rules.solver_for(d)
    opt = Adam(cost.parameters(), lr=d["outer_lr"])  # the trainer's
    singles = [batch.select([i]) for i in range(len(batch))]
    # as the trainer does: the rollout of the initial (zero) actions is computed once, not every epoch, and
    # so is the closed form of the structured costs' one-step plans (``tirl_irl.linear_plan``)
    start = held_start(model, batch.q0, batch.n_steps)
    starts = [held_start(model, one.q0, one.n_steps) for one in singles]
    closed = LinearPlan.build(cost, model, solver, batch, start=start)
    closed_singles = [LinearPlan.build(cost, model, solver, one, start=s) for one, s in zip(singles, starts)]

    def step(one, one_start, closed_form):
        opt.zero_grad()
        if closed_form is None or closed_form.loss_and_grad() is None:
            outer_loss(cost, model, solver, one, start=one_start).backward()
        opt.step()

    def batched():
        step(batch, start, closed)

    def looped():
        for one, one_start, closed_form in zip(singles, starts, closed_singles):
            step(one, one_start, closed_form)

    return _median_time(batched, repeats, with_cpu=True), _median_time(looped, repeats, with_cpu=True)


def reference_work_times(rule: str, repeats: int) -> dict[str, tuple[float, float]]:
    """(wall, cpu) ms per (outer step x demo) for RBF on 3 demos of 2 s (T = 10) with 1 inner step, on both
    schedules: ``batched`` (one outer step for all 3) and ``per demo`` (the earlier code's)."""
    ds = [demos_mod.expert_demo(ENV, 2.0, offset) for offset in ((0.0, 0.0), (0.005, 0.0), (0.0, -0.005))]
    batch = from_demos(ds)
    batched, looped = epoch_times(batch, "rbf", rule, repeats, inner_steps=1)
    per_step = lambda t: tuple(1e3 * v / len(batch) for v in t)  # noqa: E731
    return {"batched": per_step(batched), "per demo": per_step(looped)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per figure (default %(default)s)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s)")
    ap.add_argument(
        "--plan-epochs", type=int, default=300, help="training epochs of the planned cost (default %(default)s)"
    )
    ap.add_argument(
        "--costs",
        default=",".join(c for c in costs.COST_NAMES if c != "dtw-rbf"),  # dtw-rbf: rbf's computation once aligned
        help="costs of the epoch table, comma-separated (default %(default)s)",
    )
    args = ap.parse_args(argv)
    names = args.costs.split(",")
    unknown = sorted(set(names) - set(costs.COST_NAMES))
    if unknown:
        ap.error(f"unknown costs {', '.join(unknown)}; known: {', '.join(costs.COST_NAMES)}")
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    batch = from_demos(demos_mod.collect(ENV, "c", seed=0))
    print(f"\nouter epoch on context c ({len(batch)} demos, horizons {sorted(batch.horizons.tolist())})")
    print(
        f"{'cost':>11} | {'rule':>5} | {'inner steps':>11} | {'batched ms (cpu)':>16} | "
        f"{'per-demo loop ms (cpu)':>22} | {'speed-up':>8}"
    )
    for rule in rules.INNER_RULES:
        for name in names:
            (b, bc), (lw, lc) = epoch_times(batch, name, rule, args.repeats)
            steps = rules.settings_for(name, rule).inner_steps
            print(
                f"{name:>11} | {rule:>5} | {steps:11d} | {1e3 * b:8.1f} ({1e3 * bc:5.1f}) | "
                f"{1e3 * lw:14.1f} ({1e3 * lc:5.1f}) | {lw / b:7.1f}x"
            )

    lo, hi = REFERENCE_MS_PER_DEMO_STEP
    print(
        f"\nthe reference's work: rbf, T = 10, 3 demos, 1 inner step; the earlier code measured {lo:.0f}-{hi:.0f} ms "
        "per (outer step x demo) on 2026-12-18 (REFERENCE_MS_PER_DEMO_STEP)"
    )
    for rule in rules.INNER_RULES:
        for schedule, (wall, cpu) in reference_work_times(rule, args.repeats * 4).items():
            print(
                f"  {rule:>5}, {schedule:>8}: {wall:.3f} ms wall ({cpu:.3f} ms CPU) per (outer step x demo): "
                f"{lo / wall:.0f}-{hi / wall:.0f}x the earlier code"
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
            f"for 1 task, {1e3 * many:.1f} ms for 30 tasks ({1e3 * many / 30:.2f} ms per task); "
            f"control period at 5 Hz: 200 ms"
        )
    replan_times(batch, args)


def replan_times(batch, args) -> None:
    """The closed loop's cost: every plan a ``Replanner`` makes in 6 s episodes (T = 30) whose goal drifts
    (actuation noise and a goal shift, so the problem changes and it replans), λ-RBF under gn/tuned."""
    import gymnasium as gym

    from tirl_envs import protocol
    from tirl_irl.closed_loop import Replanner

    cost, _ = fit("lambda-rbf", batch, rules.settings_for("lambda-rbf", "gn", epochs=args.plan_epochs))

    class Timed:  # the controller, with the wall time of each of its steps
        def __init__(self, policy):
            self.policy, self.steps = policy, []

        def begin(self, env, obs, info):
            t0 = time.perf_counter()
            self.policy.begin(env, obs, info)
            self.steps.append(time.perf_counter() - t0)

        def __call__(self, obs):
            t0 = time.perf_counter()
            action = self.policy(obs)
            self.steps.append(time.perf_counter() - t0)
            return action

    env = gym.make(ENV)
    plans, steps = [], []
    for i, task in enumerate(protocol.test_tasks(ENV, 0, durations=(6.0,), goals_per_bin=3)):
        timed = Timed(Replanner(cost))
        protocol.execute(ENV, task, policy=timed, env=env, perturbations=["goal-shift", "speed-change"], seed=i)
        plans += timed.policy.replan_times
        steps += timed.steps
    env.close()
    for what, seconds in (("plans", plans), ("control steps", steps)):
        ms = 1e3 * np.array(seconds)
        print(
            f"replanning (lambda-rbf gn, 6 s tasks with a goal shift and a speed change): {len(ms)} {what}, median "
            f"{np.median(ms):.2f} ms, 99th percentile {np.percentile(ms, 99):.2f} ms (target <= 5 ms)"
        )


if __name__ == "__main__":
    main()
