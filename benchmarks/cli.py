"""The ``tirl`` command: demos, train, eval, bench, rl.

It lives on the top floor (benchmarks) because ``bench`` and ``rl`` are benchmark code; tirl_envs and tirl_irl
never import it. Every subcommand imports its code lazily and the parser imports nothing heavy, so
``tirl --help`` does not load torch. Arguments are checked, and output paths probed, before any work.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from tirl_irl.names import BASELINE_NAMES, COST_NAMES, EPOCH_SELECTIONS, INNER_RULES, MLP_INITS, SETTINGS_PROFILES
from tirl_envs.robot import BACKENDS

ENV_IDS = ("TIRL-Place-v0", "TIRL-PegHole-v0")
CONTEXTS = ("a", "b", "c")
DURATION_RANGE = (1.0, 10.0)  # s, as tirl_envs.envs.base (which imports gymnasium; checked again there)
MAX_BIN_CM = 8.0  # |goal_offset| <= 0.08 m


# -- argument types: each refuses bad input with a message that says what is allowed ------------------
def whole_number(minimum: int):
    """An argparse type for whole numbers >= ``minimum``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = minimum - 1
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}")
        return v
    return parse


positive_int = whole_number(1)
seed = whole_number(0)
nonnegative_int = whole_number(0)


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def fraction(text: str) -> float:
    v = positive_float(text)
    if v > 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return v


def _number_list(text: str, what: str, ok, allowed: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError(f"expected at least one {what}, got {text!r}")
    bad = [v for v in vals if not (math.isfinite(v) and ok(v))]
    if bad:
        raise argparse.ArgumentTypeError(f"{what}s must be {allowed}, got {bad}")
    return vals


def durations(text: str) -> tuple[float, ...]:
    lo, hi = DURATION_RANGE
    return _number_list(text, "duration", lambda v: lo <= v <= hi, f"seconds in [{lo:g}, {hi:g}]")


def bins(text: str) -> tuple[float, ...]:
    return _number_list(text, "goal bin", lambda v: 0 < v <= MAX_BIN_CM, f"cm in (0, {MAX_BIN_CM:g}]")


def names(choices):
    def parse(text: str) -> tuple[str, ...]:
        vals = tuple(v.strip() for v in text.split(",") if v.strip())
        bad = [v for v in vals if v not in choices]
        if not vals or bad:
            raise argparse.ArgumentTypeError(f"expected comma-separated names from {', '.join(map(str, choices))}; "
                                             f"got {text!r}")
        return vals
    return parse


def seeds(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not vals or any(v < 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers >= 0, got {text!r}")
    return vals


def existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text!r}")
    return text


# -- output paths: probed before any work ---------------------------------------------------------------
def check_output_dir(path: str | os.PathLike, flag: str) -> Path:
    """A directory we can create and write into (an existing file there is refused)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {str(p)!r} is an existing file; give a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".tirl-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"{flag} {str(p)!r} is not writable ({e.strerror or e})") from None
    return p


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """A file path whose directory we can create and write into (an existing directory there is refused)."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {str(p)!r} is a directory; give a file name")
    check_output_dir(p.parent if str(p.parent) else ".", f"the directory of {flag}")
    return p


def apply_threads(threads: int) -> None:
    import torch
    torch.set_num_threads(threads)


# -- commands -----------------------------------------------------------------------------------------
def cmd_demos(args) -> int:
    if args.out:
        check_output_file(args.out, "--out")
    if args.minari:
        from tirl_envs.datasets import check_new_dataset_id
        check_new_dataset_id(args.minari)  # before any physics
    from tirl_envs import demos
    ds = demos.collect(args.env, args.context, args.seed, backend=args.backend)
    print(f"{'#':>3} {'duration s':>10} {'steps':>5} {'warp':>14} {'success':>7} {'final dist cm':>13}")
    for i, d in enumerate(ds):
        print(f"{i:3d} {d.duration:10.2f} {d.horizon:5d} {d.warp:>14} {str(d.success):>7} {100 * d.final_distance:13.3f}")
    if args.out:
        demos.save(ds, args.out)
        print(f"wrote {len(ds)} demos to {args.out}")
    if args.minari:
        from tirl_envs.datasets import to_minari
        m = to_minari(ds, args.minari, context=args.context, seed=args.seed)
        print(f"wrote Minari dataset {args.minari} ({m.total_episodes} episodes, {m.total_steps} steps) to "
              f"{m.storage.data_path.parent}; see `minari show {args.minari}`")
    return 0


def cmd_train(args) -> int:
    out = check_output_dir(args.out, "--out")
    from tirl_envs import demos as demos_mod
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import save_cost
    from tirl_irl.fit import fit
    if args.demos and args.dataset:
        raise ValueError("give at most one of --demos (a .npz file) and --dataset (a Minari dataset id)")
    if args.dataset:
        from tirl_envs.datasets import from_minari
        train = from_minari(args.dataset)
    else:
        train = demos_mod.load(args.demos) if args.demos else demos_mod.collect(args.env, args.context, args.seed,
                                                                                 backend=args.backend)
    if train[0].env_id != args.env:
        raise ValueError(f"the demos come from {train[0].env_id!r} but --env is {args.env!r}")
    if (args.demos or args.dataset) and args.backend not in (None, train[0].backend):
        raise ValueError(f"the demos come from the {train[0].backend!r} backend but --backend is {args.backend!r}")
    held = demos_mod.collect(args.env, args.context, args.seed + 1000, backend=train[0].backend) \
        if args.heldout else None
    cost, hist = fit(args.cost, train, inner=args.inner, settings=args.settings, epochs=args.epochs,
                     inner_steps=args.inner_steps, inner_lr=args.inner_lr, outer_lr=args.outer_lr,
                     lr_decay=args.lr_decay, inner_optimizer=args.inner_optimizer, damping=args.damping,
                     line_search=args.line_search, dtw_reference=args.dtw_reference,
                     step_doublings=args.step_doublings, mlp_init=args.mlp_init,
                     feature_scale=args.feature_scale, augment=args.augment, select_epoch=args.select_epoch, heldout=held, seed=args.seed,
                     progress=True, threads=args.threads)
    cost.training_info.update({"context": args.context, "demos": args.demos, "dataset": args.dataset})
    save_cost(cost, out)
    metrics = {"cost": cost.name, "env_id": args.env, "base_horizon": cost.base_horizon,
               "final_train_loss": hist.train_loss[-1], "training": cost.training_info, **hist.to_dict(),
               "final_heldout_loss": hist.heldout_loss[-1] if hist.heldout_loss else None}
    atomic_write_bytes(out / "metrics.json", json.dumps(metrics, indent=2).encode())
    print(f"trained {cost.name} ({cost.training_info['inner_rule']}/{cost.training_info['settings']}) on "
          f"{len(train)} demos of {args.env}: IRL loss {hist.train_loss[0]:.3f} -> {hist.train_loss[-1]:.3f} cm^2"
          + (f", held-out {hist.heldout_loss[-1]:.3f}" if hist.heldout_loss else "")
          + (f"; kept epoch {hist.selected_epochs} (rotated-copy loss {min(hist.validation_loss):.3f})"
             if hist.selected_epochs else "") + f"; wrote {out}")
    return 0


def cmd_eval(args) -> int:
    if args.json:
        check_output_file(args.json, "--json")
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
    apply_threads(args.threads)
    kwargs = {k: v for k, v in (("backend", args.backend), ("control_hz", args.control_hz)) if v is not None}
    rep = report(evaluate(cost, env_id, tasks, steps=args.steps, lr=args.lr, inner=args.inner,
                          force_inner=args.force_inner, env_kwargs=kwargs))
    rep.update({"checkpoint": str(args.checkpoint), "env_id": env_id, "cost": cost.name, "seed": args.seed,
                "backend": args.backend or cost.training_info.get("backend", "pybullet"),
                "control_hz": args.control_hz or 5.0})
    print(format_table("duration", rep["by_duration"], " s"))
    print()
    print(format_table("goal bin", rep["by_bin"], " cm"))
    s = rep["summary"]
    print(f"\nall {s['n']} tasks: {s['final_distance_cm_mean']:.2f} cm executed "
          f"({s['planned_distance_cm_mean']:.2f} cm planned, in the model), {100 * s['success_rate']:.1f}% success "
          f"({100 * s['success_with_grasp_rate']:.1f}% with the grasp still held)")
    if args.json:
        atomic_write_bytes(args.json, json.dumps(rep, indent=2).encode())
    return 0


def cmd_bench(args) -> int:
    check_output_dir(args.out or f"results/{args.preset}", "--out")
    from benchmarks.run import main
    return main(args)


def cmd_rl(args) -> int:
    check_output_dir(args.out or f"results/rl-{args.preset}", "--out")
    from benchmarks.rl import main
    return main(args)


# -- the parser ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    ap = argparse.ArgumentParser(prog="tirl", formatter_class=fmt,
                                 description="Time-invariant model-based IRL on PyBullet Kuka tasks.")
    sub = ap.add_subparsers(dest="command", required=True)
    threads_help = "torch threads (1 is fastest for these small tensors and makes results bitwise reproducible)"

    d = sub.add_parser("demos", help="collect expert demos for a training context", formatter_class=fmt)
    d.add_argument("--env", default="TIRL-Place-v0", choices=ENV_IDS, help="env id")
    d.add_argument("--context", default="c", choices=CONTEXTS, help="the paper's training context")
    d.add_argument("--seed", type=seed, default=0, help="seed of the demo specs")
    d.add_argument("--out", default=None, help="write the demos to this .npz file")
    d.add_argument("--backend", default="pybullet", choices=BACKENDS, help="the simulator that executes the demos")
    d.add_argument("--minari", default=None, metavar="DATASET_ID",
                   help="also write them as this local Minari dataset (under $MINARI_DATASETS_PATH)")
    d.set_defaults(func=cmd_demos)

    t = sub.add_parser("train", help="learn a cost from demos by bi-level IRL", formatter_class=fmt)
    t.add_argument("--env", default="TIRL-Place-v0", choices=ENV_IDS, help="env id")
    t.add_argument("--cost", default="lambda-rbf", choices=COST_NAMES, help="cost to learn")
    t.add_argument("--context", default="c", choices=CONTEXTS, help="training context (when collecting)")
    t.add_argument("--seed", type=seed, default=0, help="seed of the demos and of training")
    t.add_argument("--demos", type=existing_file, default=None, help="train on this demos .npz instead of collecting")
    t.add_argument("--backend", default=None, choices=BACKENDS,
                   help="the simulator of the demos collected (None: pybullet, or the given demos')")
    t.add_argument("--dataset", default=None, metavar="DATASET_ID",
                   help="train on this local Minari dataset (written by tirl demos --minari) instead of collecting")
    t.add_argument("--inner", default="gn", choices=INNER_RULES,
                   help="inner update rule: gn (damped Gauss-Newton, ours) or paper (the paper's gradient step)")
    t.add_argument("--settings", default=None, choices=SETTINGS_PROFILES,
                   help="training settings: tuned (ours, from training-loss curves) or paper (the paper's); "
                        "None: tuned under gn, paper under the paper rule")
    t.add_argument("--epochs", type=positive_int, default=None, help="outer steps (None: from --inner/--settings)")
    t.add_argument("--inner-steps", type=positive_int, default=None, help="inner steps (None: from the settings)")
    t.add_argument("--inner-lr", type=positive_float, default=None, help="inner step size (None: from the settings)")
    t.add_argument("--outer-lr", type=positive_float, default=None, help="outer Adam lr (None: from the settings)")
    t.add_argument("--lr-decay", type=fraction, default=None,
                   help="the outer lr decays exponentially to this fraction over training (None: from the settings)")
    t.add_argument("--damping", type=positive_float, default=None,
                   help="gn only: damping as a fraction of the largest eigenvalue of J^T J (None: 1e-3)")
    t.add_argument("--line-search", default=None, action=argparse.BooleanOptionalAction,
                   help="gn only: halve each inner step until the cost does not rise (None: on for MLP costs)")
    t.add_argument("--inner-optimizer", default=None,
                   help="paper rule only: sgd (fast path) or a torch.optim name run through higher (None: sgd)")
    t.add_argument("--dtw-reference", default="slowest", choices=["slowest", "cv"], help="dtw-rbf's reference demo")
    t.add_argument("--augment", action="store_true",
                   help="ours: also train on 4 copies of the demos turned about the arm's first joint, spanning the "
                        "env's goal range (tirl_irl.augment)")
    t.add_argument("--select-epoch", default=None, choices=EPOCH_SELECTIONS,
                   help="ours: keep the last epoch's parameters, or those with the lowest IRL loss on rotated "
                        "copies of the demos (None: the settings' choice, rotated for MLP costs under gn/tuned)")
    t.add_argument("--step-doublings", type=nonnegative_int, default=None,
                   help="ours, gn with line search only: a full inner step that was accepted is doubled up to this "
                        "many times while the cost keeps falling (None: 0)")
    t.add_argument("--mlp-init", default=None, choices=MLP_INITS,
                   help="MLP costs only: how the network starts; attractor (ours) makes every squared error's slope "
                        ">= 0 (None: the settings' choice)")
    t.add_argument("--feature-scale", type=positive_float, default=None,
                   help="MLP costs only: the scale on the squared errors (cm^2) at the network's input (None: the "
                        "settings' choice, 3e-4 for lambda-mlp under gn/tuned, else 1e-3)")
    t.add_argument("--heldout", action="store_true", help="also track IRL loss on held-out demos (seed + 1000)")
    t.add_argument("--threads", type=positive_int, default=1, help=threads_help)
    t.add_argument("--out", required=True, help="checkpoint directory (weights, cost.json, metrics.json)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="plan with a trained cost on the paper's test tasks and execute in physics",
                       formatter_class=fmt)
    e.add_argument("--checkpoint", required=True, help="a directory written by tirl train")
    e.add_argument("--env", default=None, choices=ENV_IDS, help="None: the checkpoint's env")
    e.add_argument("--durations", type=durations, default=(2.0, 3.0, 4.0, 5.0, 6.0), help="test durations (s)")
    e.add_argument("--bins", type=bins, default=(1.0, 3.0, 5.0), help="goal distances from the centre (cm)")
    e.add_argument("--goals-per-bin", type=positive_int, default=10, help="goals per (duration, bin)")
    e.add_argument("--seed", type=seed, default=0, help="seed of the test goals")
    e.add_argument("--backend", default=None, choices=BACKENDS,
                   help="the simulator to execute in, planned with its own arm (None: the one the cost was trained on)")
    e.add_argument("--control-hz", type=positive_float, default=None,
                   help="control rate to plan and execute at (None: 5 Hz, the training rate)")
    e.add_argument("--inner", default=None, choices=INNER_RULES,
                   help="inner rule to plan with (None: the one the cost was trained with)")
    e.add_argument("--force-inner", action="store_true",
                   help="allow --inner to differ from the rule the cost was trained with")
    e.add_argument("--steps", type=positive_int, default=None, help="inner steps at test time (None: as trained)")
    e.add_argument("--lr", type=positive_float, default=None, help="inner step size at test time (None: as trained)")
    e.add_argument("--threads", type=positive_int, default=1, help=threads_help)
    e.add_argument("--json", default=None, help="also write the report (summary, tables, episodes) to this file")
    e.set_defaults(func=cmd_eval)

    b = sub.add_parser("bench", help="run the paper's experiment grid and write the leaderboard and plots",
                       formatter_class=fmt)
    b.add_argument("--backend", type=names(BACKENDS), default=None,
                   help="comma-separated simulators to train and execute in (None: the preset's)")
    b.add_argument("--preset", default="quick",
                   choices=("quick", "paper", "paper-tuned", "ablation", "transfer", "augment", "micro"),
                   help="quick: make bench's smoke run; paper: the paper's protocol; paper-tuned: the paper's rule "
                        "with tuned settings (context c, 3 seeds); ablation: seed 0, context c; "
                        "augment: ours, the demos with rotated copies (context c, 3 seeds)")
    b.add_argument("--inner", type=names(INNER_RULES), default=None,
                   help="comma-separated inner rules, each a variant with its default settings (gn: ours, tuned; "
                        "paper: the paper's setting); None: the preset's variants")
    b.add_argument("--envs", type=names(ENV_IDS), default=None, help="comma-separated env ids (None: the preset's)")
    b.add_argument("--costs", type=names(COST_NAMES), default=None, help="comma-separated costs (None: the preset's)")
    b.add_argument("--baselines", type=names(BASELINE_NAMES + ("none",)), default=None,
                   help="comma-separated baselines trained on the same demos, or 'none' (None: the preset's)")
    b.add_argument("--contexts", type=names(CONTEXTS), default=None, help="comma-separated contexts (None: the preset's)")
    b.add_argument("--seeds", type=seeds, default=None, help="comma-separated seeds (None: the preset's)")
    b.add_argument("--epochs-structured", type=positive_int, default=None,
                   help="epochs of the RBF costs (None: each variant's settings)")
    b.add_argument("--epochs-mlp", type=positive_int, default=None,
                   help="epochs of the MLP costs (None: each variant's settings)")
    b.add_argument("--select-epoch", default=None, choices=EPOCH_SELECTIONS,
                   help="ours: each cost keeps its last epoch, or the one with the lowest IRL loss on rotated copies "
                        "of its demos (None: each variant's settings, rotated for the MLP costs under gn/tuned)")
    b.add_argument("--step-doublings", type=nonnegative_int, default=None,
                   help="ours: longer inner steps for the costs with line search (the MLP costs under gn); see "
                        "tirl train --step-doublings (None: each variant's settings, 0)")
    b.add_argument("--mlp-init", default=None, choices=MLP_INITS,
                   help="how the MLP costs start; see tirl train --mlp-init (None: each variant's settings)")
    b.add_argument("--mlp-feature-scale", type=positive_float, default=None,
                   help="the MLP costs' scale on squared errors; see tirl train --feature-scale (None: each "
                        "variant's settings)")
    b.add_argument("--durations", type=durations, default=None, help="test durations (s) (None: the preset's)")
    b.add_argument("--bins", type=bins, default=None, help="goal bins (cm) (None: the preset's)")
    b.add_argument("--goals-per-bin", type=positive_int, default=None, help="goals per bin (None: the preset's)")
    b.add_argument("--workers", type=positive_int, default=None,
                   help="processes, or a local Ray instance's CPUs (None: the number of cores)")
    b.add_argument("--executor", default="process", choices=("process", "ray"),
                   help="process: a local process pool; ray: one Ray task per cell (pip install 'tirl[distributed]')")
    b.add_argument("--address", default=None,
                   help="with --executor ray: join this Ray cluster (e.g. ray://head:10001 or auto); --out must "
                        "be on storage every node sees")
    b.add_argument("--out", default=None, help="results directory (None: results/<preset>)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser("rl", help="train SB3 agents on the env reward and on learned-cost rewards, with the "
                                  "commanded duration observed", formatter_class=fmt)
    r.add_argument("--preset", default="quick", choices=("quick", "full"), help="quick (smoke) or full")
    r.add_argument("--env", default=None, choices=ENV_IDS, help="None: the preset's (TIRL-Place-v0)")
    r.add_argument("--algo", default=None, choices=["sac", "ppo"], help="None: the preset's (sac)")
    r.add_argument("--timesteps", type=positive_int, default=None, help="env steps per agent (None: the preset's)")
    which = r.add_mutually_exclusive_group()
    which.add_argument("--seed", type=seed, default=None, help="None: the preset's (0)")
    which.add_argument("--seeds", type=seeds, default=None, help="comma-separated seeds, e.g. 0,1,2")
    r.add_argument("--agents", type=lambda t: tuple(x for x in t.split(",") if x), default=None,
                   help="comma-separated agent names instead of the preset's, e.g. "
                        "lambda-rbf/potential+plan,env+plan:lambda-rbf (see benchmarks/rl.py)")
    r.add_argument("--env-reward", default=None, choices=("dense", "dense-grasp", "sparse", "staged"),
                   help="the env's reward_type for the env agents and under the potential mode (None: the "
                        "preset's, dense-grasp)")
    r.add_argument("--mode", default=None, choices=("raw", "potential", "tracking"),
                   help="learned-reward mode (None: the preset's, potential)")
    r.add_argument("--end-at-horizon", action=argparse.BooleanOptionalAction, default=None,
                   help="training episodes end as terminated at the horizon, so the learner does not bootstrap "
                        "past it (tirl_envs.wrappers.EndAtHorizon; None: the preset's)")
    r.add_argument("--end-on-grasp-loss", action=argparse.BooleanOptionalAction, default=None,
                   help="training episodes end as terminated when the grasp is lost (tirl_envs.wrappers."
                        "EndOnGraspLoss; env agents on the staged reward only; None: the preset's, off)")
    r.add_argument("--features", default=None, choices=("goal-error",),
                   help="ours: the policy also reads the keypoints' error to the goal in cm (benchmarks.rl_agents; "
                        "None: SB3's inputs)")
    r.add_argument("--workers", type=positive_int, default=2, help="agents trained in parallel processes")
    r.add_argument("--out", default=None, help="results directory (None: results/rl-<preset>)")
    r.set_defaults(func=cmd_rl)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:  # bad input: a clear message, no traceback
        print(f"tirl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        from tirl_envs import MissingExtraError
        if not isinstance(e, MissingExtraError):
            raise
        print(f"tirl {args.command}: error: {e}", file=sys.stderr)  # an optional extra is not installed
        return 2


if __name__ == "__main__":
    sys.exit(main())
