"""``tirl train``, ``tirl eval``, ``tirl bench`` and ``tirl rl``."""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def cmd_train(args) -> int:
    from tirl_envs import demos as demos_mod
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import save_cost
    from tirl_irl.fit import fit
    train = demos_mod.load(args.demos) if args.demos else demos_mod.collect(args.env, args.context, args.seed)
    if train[0].env_id != args.env:
        raise ValueError(f"--demos come from {train[0].env_id!r} but --env is {args.env!r}")
    held = demos_mod.collect(args.env, args.context, args.seed + 1000) if args.heldout else None
    cost, hist = fit(args.cost, train, inner=args.inner, settings=args.settings, epochs=args.epochs,
                     inner_steps=args.inner_steps, inner_lr=args.inner_lr, outer_lr=args.outer_lr,
                     lr_decay=args.lr_decay, inner_optimizer=args.inner_optimizer, damping=args.damping,
                     line_search=args.line_search, dtw_reference=args.dtw_reference, heldout=held, seed=args.seed,
                     progress=True)
    cost.training_info.update({"context": args.context, "demos": args.demos})
    save_cost(cost, args.out)
    metrics = {"cost": cost.name, "env_id": args.env, "base_horizon": cost.base_horizon,
               "final_train_loss": hist.train_loss[-1] if hist.train_loss else None,
               "final_heldout_loss": hist.heldout_loss[-1] if hist.heldout_loss else None,
               "training": cost.training_info, **hist.to_dict()}
    atomic_write_bytes(Path(args.out) / "metrics.json", json.dumps(metrics, indent=2).encode())
    print(f"trained {cost.name} on {len(train)} demos of {args.env}: IRL loss "
          f"{hist.train_loss[0] if hist.train_loss else float('nan'):.3f} -> {metrics['final_train_loss'] or float('nan'):.3f} cm^2"
          + (f", held-out {hist.heldout_loss[-1]:.3f}" if hist.heldout_loss else "") + f"; wrote {args.out}")
    return 0


def cmd_eval(args) -> int:
    from tirl_envs import protocol
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import load_cost
    from tirl_irl.evaluate import evaluate, format_table, report
    cost = load_cost(args.checkpoint)
    env_id = args.env or cost.env_id
    if env_id is None:
        raise ValueError("the checkpoint names no env; pass --env")
    tasks = protocol.test_tasks(env_id, args.seed, durations=args.durations, bins_cm=args.bins,
                                goals_per_bin=args.goals_per_bin)
    rep = report(evaluate(cost, env_id, tasks, steps=args.steps, lr=args.lr, inner=args.inner,
                          force_inner=args.force_inner))
    rep.update({"checkpoint": str(args.checkpoint), "env_id": env_id, "cost": cost.name, "seed": args.seed})
    print(format_table("duration", rep["by_duration"], " s"))
    print()
    print(format_table("goal bin", rep["by_bin"], " cm"))
    s = rep["summary"]
    print(f"\nall {s['n']} tasks: {s['final_distance_cm_mean']:.2f} cm executed "
          f"({s['planned_distance_cm_mean']:.2f} cm planned, in the model), {100 * s['success_rate']:.1f}% success")
    if args.json:
        atomic_write_bytes(args.json, json.dumps(rep, indent=2).encode())
    return 0


def cmd_bench(args) -> int:
    from benchmarks.run import main
    return main(args)


def cmd_rl(args) -> int:
    from benchmarks.rl import main
    return main(args)


def add_commands(sub, floats) -> None:
    from tirl_irl.costs import COST_NAMES
    from tirl_irl.rules import INNER_RULES, SETTINGS_PROFILES
    inner_help = ("inner update rule: gn (damped Gauss-Newton, ours) or paper (the paper's gradient step) "
                  "(default: %(default)s)")
    t = sub.add_parser("train", help="learn a cost from demos by bi-level IRL")
    t.add_argument("--env", default="TIRL-Place-v0")
    t.add_argument("--cost", default="lambda-rbf", choices=COST_NAMES)
    t.add_argument("--context", default="c", choices=["a", "b", "c"])
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--demos", default=None, help="train on this demos .npz instead of collecting")
    t.add_argument("--inner", default="gn", choices=INNER_RULES, help=inner_help)
    t.add_argument("--settings", default=None, choices=SETTINGS_PROFILES,
                   help="training settings: tuned (ours, from training-loss curves) or paper (the paper's); "
                        "default: tuned under gn, paper under the paper rule")
    t.add_argument("--epochs", type=int, default=None, help="outer steps (default: from --inner/--settings)")
    t.add_argument("--inner-steps", type=int, default=None, help="inner steps (default: from --inner/--settings)")
    t.add_argument("--inner-lr", type=float, default=None, help="inner step size (default: from --inner/--settings)")
    t.add_argument("--outer-lr", type=float, default=None, help="outer Adam lr (default: from --inner/--settings)")
    t.add_argument("--lr-decay", type=float, default=None,
                   help="the outer lr decays exponentially to this fraction over training (default: from settings)")
    t.add_argument("--damping", type=float, default=None,
                   help="gn only: damping as a fraction of the largest eigenvalue of J^T J (default 1e-3)")
    t.add_argument("--line-search", default=None, action=argparse.BooleanOptionalAction,
                   help="gn only: halve each inner step until the cost does not rise (default: on for MLP costs)")
    t.add_argument("--inner-optimizer", default=None,
                   help="paper rule only: sgd (fast path, default) or a torch.optim name run through higher")
    t.add_argument("--dtw-reference", default="slowest", choices=["slowest", "cv"])
    t.add_argument("--heldout", action="store_true", help="also track IRL loss on held-out demos (seed + 1000)")
    t.add_argument("--out", required=True)
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="plan with a trained cost on the paper's test tasks and execute in physics")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--env", default=None, help="defaults to the checkpoint's env")
    e.add_argument("--durations", type=floats, default=[2.0, 3.0, 4.0, 5.0, 6.0])
    e.add_argument("--bins", type=floats, default=[1.0, 3.0, 5.0])
    e.add_argument("--goals-per-bin", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--inner", default=None, choices=INNER_RULES,
                   help="inner rule to plan with (default: the one the cost was trained with)")
    e.add_argument("--force-inner", action="store_true",
                   help="allow --inner to differ from the rule the cost was trained with")
    e.add_argument("--steps", type=int, default=None, help="inner steps at test time (default: as trained)")
    e.add_argument("--lr", type=float, default=None, help="inner step size at test time (default: as trained)")
    e.add_argument("--json", default=None)
    e.set_defaults(func=cmd_eval)

    def strs(text):
        return tuple(v.strip() for v in text.split(",") if v.strip())

    def ints(text):
        return tuple(int(v) for v in strs(text))

    b = sub.add_parser("bench", help="run the paper's experiment grid and write the leaderboard and plots")
    b.add_argument("--preset", default="quick", help="quick (default), paper, ablation or micro")
    b.add_argument("--inner", type=strs, default=None,
                   help="comma-separated inner rules, each a variant with its default settings: gn (ours, tuned "
                        "settings) and/or paper (the paper's setting); default: the preset's variants (gn,paper)")
    b.add_argument("--envs", type=strs, default=None)
    b.add_argument("--costs", type=strs, default=None)
    b.add_argument("--contexts", type=strs, default=None)
    b.add_argument("--seeds", type=ints, default=None)
    b.add_argument("--epochs-structured", type=int, default=None)
    b.add_argument("--epochs-mlp", type=int, default=None)
    b.add_argument("--durations", type=lambda s: tuple(floats(s)), default=None)
    b.add_argument("--bins", type=lambda s: tuple(floats(s)), default=None)
    b.add_argument("--goals-per-bin", type=int, default=None)
    b.add_argument("--workers", type=int, default=None, help="processes (default: the number of cores)")
    b.add_argument("--out", default=None, help="results directory (default results/<preset>)")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser("rl", help="train SB3 agents on the env reward and on learned lambda-rbf / rbf rewards")
    r.add_argument("--preset", default="quick", help="quick (default) or full")
    r.add_argument("--env", default=None)
    r.add_argument("--algo", default=None, choices=["sac", "ppo"])
    r.add_argument("--timesteps", type=int, default=None)
    r.add_argument("--seed", type=int, default=None)
    r.add_argument("--out", default=None)
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=cmd_rl)
