"""The ``tirl`` command: demos, train, eval, bench, rl.

It lives on the top floor (tirl_bench); tirl_envs and tirl_irl never import it. Every subcommand imports its
code lazily and the parser imports no torch, so ``tirl --help`` stays fast. Arguments are checked, and paths
probed, before any work. The training flags are read from ``tirl_irl.settings.TrainSettings``, the env ids
from ``tirl_envs.ENVS``, the presets from ``tirl_bench.presets``: each is defined once.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
from pathlib import Path

from tirl_envs import ENVS
from tirl_envs.envs.base import DURATION_RANGE, MAX_GOAL_OFFSET
from tirl_envs.perturbations import NAMES as PERTURBATIONS
from tirl_envs.robot import BACKENDS
from tirl_envs.spec import CONTEXTS, PAPER_BINS_CM, PAPER_DURATIONS, PAPER_GOALS_PER_BIN, SPLITS
from tirl_envs.version import __version__
from tirl_irl.names import BASELINE_NAMES, COST_NAMES, INNER_RULES, PRIMITIVE_NAMES
from tirl_irl.settings import TrainSettings

ENV_IDS = tuple(ENVS)
MAX_BIN_CM = 100 * MAX_GOAL_OFFSET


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
            raise argparse.ArgumentTypeError(
                f"expected comma-separated names from {', '.join(map(str, choices))}; got {text!r}"
            )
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
    try:
        if p.exists() and not p.is_dir():
            raise ValueError(f"{flag} {str(p)!r} is an existing file; give a directory")
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".tirl-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:  # unwritable, or a name the file system refuses (too long, ...)
        shown = str(p) if len(str(p)) <= 80 else str(p)[:77] + "..."
        raise ValueError(f"{flag} {shown!r} is not writable ({e.strerror or e})") from None
    return p


def check_output_file(path: str | os.PathLike, flag: str) -> Path:
    """A file path whose directory we can create and write into (an existing directory there is refused)."""
    p = Path(path)
    try:
        is_dir = p.is_dir()
    except OSError as e:
        raise ValueError(f"{flag} {str(p)[:77]!r}: not a usable file name ({e.strerror or e})") from None
    if is_dir:
        raise ValueError(f"{flag} {str(p)!r} is a directory; give a file name")
    check_output_dir(p.parent if str(p.parent) else ".", f"the directory of {flag}")
    return p


def checkpoint_dir(text: str) -> Path:
    """A checkpoint given as its folder, its cost.json (a learned cost) or primitive.json (a movement
    primitive), or a bench cell folder (``<cell>/cost/``)."""
    p = Path(text)
    if not p.exists():
        raise ValueError(f"--checkpoint {text!r} does not exist")
    if p.is_file():
        if p.name not in ("cost.json", "primitive.json"):
            raise ValueError(
                f"--checkpoint {text!r} is a file but not a cost.json or primitive.json; give the checkpoint folder"
            )
        return p.parent
    for d in (p, p / "cost"):
        if (d / "cost.json").is_file() or (d / "primitive.json").is_file():
            return d
    raise ValueError(
        f"--checkpoint {text!r} holds no checkpoint: no cost.json or primitive.json in it, nor in "
        f"{str(p / 'cost')!r} (a bench cell folder); give a folder written by tirl train"
    )


# -- commands -----------------------------------------------------------------------------------------
def cmd_demos(args) -> int:
    if args.out:
        check_output_file(args.out, "--out")
        if Path(args.out).exists() and not args.force:
            raise ValueError(f"--out {args.out!r} exists; pass --force to replace it, or give another --out")
    if args.minari:
        from tirl_envs.datasets import check_new_dataset_id

        check_new_dataset_id(args.minari)  # before any physics
    from tirl_envs import demos

    print(f"collecting the {args.context} demos of {args.env} (seed {args.seed}) in {args.backend}:", flush=True)
    print(f"{'#':>3} {'duration s':>10} {'steps':>5} {'warp':>14} {'success':>7} {'final dist cm':>13}")

    def shown(i, n, d):  # each demo as it is collected
        print(
            f"{i:3d} {d.duration:10.2f} {d.horizon:5d} {d.warp:>14} {str(d.success):>7} {100 * d.final_distance:13.3f}",
            flush=True,
        )

    ds = demos.collect(args.env, args.context, args.seed, backend=args.backend, progress=shown)
    if args.out:
        demos.save(ds, args.out, context=args.context, seed=args.seed)
        print(f"wrote {len(ds)} demos to {args.out}")
    if args.minari:
        from tirl_envs.datasets import to_minari

        m = to_minari(ds, args.minari, context=args.context, seed=args.seed)
        print(
            f"wrote Minari dataset {args.minari} ({m.total_episodes} episodes, {m.total_steps} steps) to "
            f"{m.storage.data_path.parent}; see `minari show {args.minari}`"
        )
    return 0


SNAPSHOT = "snapshot.safetensors"
#: What a finished ``tirl train`` folder holds (either kind of checkpoint), and what describes its weights.
CHECKPOINT_FILES = ("cost.json", "weights.safetensors", "primitive.json", "primitive.safetensors", "metrics.json")
STALE_FILES = ("eval.json",)


def _refuse_overwrite(out: Path, args) -> None:
    """Before any work: a folder holding a checkpoint, or an interrupted run's snapshot, is not silently
    replaced; ``--force`` replaces it (and ``--resume`` continues the snapshot)."""
    if args.force:
        return
    if (out / SNAPSHOT).is_file():  # an interrupted run, which was allowed to write here when it started
        if getattr(args, "resume", False):
            return
        raise ValueError(
            f"--out {str(out)!r} holds an interrupted run's {SNAPSHOT}: --resume continues it, --force starts again"
        )
    held = [f for f in CHECKPOINT_FILES if (out / f).is_file()]
    if held:
        raise ValueError(
            f"--out {str(out)!r} already holds a checkpoint ({', '.join(held)}); pass --force to replace it, "
            "or give another --out"
        )


def _clear_stale(out: Path, keep: tuple[str, ...]) -> None:
    """After ``--force`` wrote a new checkpoint: remove the other kind's files and reports of the old weights."""
    for f in CHECKPOINT_FILES + STALE_FILES:
        if f not in keep:
            (out / f).unlink(missing_ok=True)


def _training_demos(args):
    from tirl_envs import demos as demos_mod

    if args.demos and args.dataset:
        raise ValueError("give at most one of --demos (a .npz file) and --dataset (a Minari dataset id)")
    if args.dataset:
        from tirl_envs.datasets import from_minari

        train = from_minari(args.dataset)
    elif args.demos:
        train = demos_mod.load(args.demos)
    else:
        return demos_mod.collect(args.env or ENV_IDS[0], args.context, args.seed, backend=args.backend)
    source = "--dataset" if args.dataset else "--demos"
    if args.env not in (None, train[0].env_id):
        raise ValueError(
            f"the demos of {source} come from {train[0].env_id!r} but --env is {args.env!r}; "
            "leave --env out to use the demos' own"
        )
    if args.backend not in (None, train[0].backend):
        raise ValueError(
            f"the demos of {source} come from the {train[0].backend!r} backend but --backend is {args.backend!r}"
        )
    return train


def _run_id(cost_name: str, settings, train, seed: int) -> str:
    import hashlib

    import numpy as np

    h = hashlib.sha256(
        json.dumps([cost_name, None if settings is None else settings.to_dict(), seed], sort_keys=True).encode()
    )
    for d in train:
        h.update(np.ascontiguousarray(d.keypoints).tobytes())
    return h.hexdigest()[:16]


def _refuse_irl_flags(args) -> None:
    """A movement primitive takes none of the bi-level training's flags: refused before any work."""
    unused = [
        "--" + f.name.replace("_", "-")
        for f in dataclasses.fields(TrainSettings)
        if f.name not in ("inner_rule", "profile") and getattr(args, f.name, None) is not None
    ]
    unused += [flag for flag, on in (("--resume", args.resume), ("--heldout", args.heldout)) if on]
    unused += ["--settings"] if args.settings is not None else []
    if unused:
        raise ValueError(
            f"{', '.join(unused)} set the bi-level IRL training; {args.cost} is a movement primitive, whose "
            "settings come from its demos (leave-one-demo-out); leave them out"
        )


def _train_primitive(args, out: Path) -> int:
    """``tirl train --cost dmp|dmp-cartesian|promp``: settings by leave-one-demo-out on the demos, then the fit."""
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import primitives

    train = _training_demos(args)
    settings, scores = primitives.select_settings(args.cost, train)
    prim = primitives.fit_primitive(args.cost, train, settings)
    gain = primitives.phase_stop_gain_from_demos(args.cost, train)
    primitives.save_primitive(prim, out, phase_stop_gain=gain)
    _clear_stale(out, keep=("primitive.json", "primitive.safetensors", "metrics.json"))
    metrics = {"primitive": args.cost, "env_id": prim.env_id, "settings": prim.settings.to_dict(), "selection": scores}
    metrics["demos"] = _demo_source(args)
    atomic_write_bytes(out / "metrics.json", json.dumps(metrics, indent=2).encode())
    best = min(r["loo_error"] for r in scores)
    print(
        f"fitted {args.cost} on {len(train)} demos of {prim.env_id}: {settings.n_weights} basis functions per "
        f"dimension, demos resampled to {settings.sample_hz:g} Hz (leave-one-demo-out error {best:.4g}); wrote {out}"
    )
    return 0


def cmd_train(args) -> int:
    if args.cost in PRIMITIVE_NAMES:
        _refuse_irl_flags(args)
    try:
        _refuse_overwrite(Path(args.out), args)
    except OSError:
        pass  # a name the file system refuses: check_output_dir says so
    if args.cost in PRIMITIVE_NAMES:
        return _train_primitive(args, check_output_dir(args.out, "--out"))
    out = check_output_dir(args.out, "--out")
    snapshot = out / SNAPSHOT
    if args.resume and not snapshot.is_file():
        raise ValueError(f"--resume: {str(out)!r} holds no {SNAPSHOT} to resume from")
    from tirl_envs import demos as demos_mod
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import save_cost
    from tirl_irl.fit import prepare
    from tirl_irl.rules import settings_for
    from tirl_irl.train import Snapshots, TrainingInterrupted

    changes = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(TrainSettings)
        if f.name not in ("inner_rule", "profile")
    }
    settings = settings_for(args.cost, args.inner, args.settings, **changes)  # refused before any physics
    train = _training_demos(args)
    env_id = train[0].env_id
    held = demos_mod.collect(env_id, args.context, args.seed + 1000, backend=train[0].backend) if args.heldout else None
    run = prepare(args.cost, train, settings, heldout=held, seed=args.seed)
    describe = {"cost": args.cost, "seed": args.seed, **settings.to_dict(), "demos": _run_id("demos", None, train, 0)}
    snaps = Snapshots(snapshot, args.snapshot_every, _run_id(args.cost, settings, train, args.seed), describe)
    if not args.resume and snapshot.exists():
        snapshot.unlink()  # --force: a fresh run does not continue an old one
    try:
        cost, hist = run.run(progress=True, snapshots=snaps)
    except TrainingInterrupted as e:
        again = [a for a in args.argv if a not in ("--force", "--resume")] + ["--resume"]
        saved = (
            f"the snapshot holds epoch {e.snapshot_epoch}"
            if e.snapshot_epoch
            else f"no snapshot was saved yet (one every {args.snapshot_every} epochs)"
        )
        print(
            f"tirl train: interrupted at epoch {e.epoch} of {e.epochs}; {saved}"
            + (f"; continue with: tirl {shlex.join(again)}" if e.snapshot_epoch else ""),
            file=sys.stderr,
        )
        return 130
    cost.training_info.update({"demos": _demo_source(args)})
    save_cost(cost, out)
    _clear_stale(out, keep=("cost.json", "weights.safetensors", "metrics.json"))
    metrics = {
        "cost": cost.name,
        "env_id": env_id,
        "base_horizon": cost.base_horizon,
        "final_train_loss": hist.train_loss[-1],
        "training": cost.training_info,
        **hist.to_dict(),
        "final_heldout_loss": hist.heldout_loss[-1] if hist.heldout_loss else None,
    }
    atomic_write_bytes(out / "metrics.json", json.dumps(metrics, indent=2).encode())
    snapshot.unlink(missing_ok=True)
    print(
        f"trained {cost.name} ({settings.inner_rule}/{settings.profile}) on {len(train)} demos of {env_id}: "
        f"IRL loss {hist.train_loss[0]:.3f} -> {hist.train_loss[-1]:.3f} cm^2"
        + (f", held-out {hist.heldout_loss[-1]:.3f}" if hist.heldout_loss else "")
        + (
            f"; kept epoch {hist.selected_epochs} (rotated-copy loss {min(hist.validation_loss):.3f})"
            + (f", stopped at epoch {hist.stopped_epochs}" if hist.stopped_epochs else "")
            if hist.selected_epochs
            else ""
        )
        + f"; wrote {out}"
    )
    return 0


def _demo_source(args) -> dict:
    """Where the training demos came from, as facts the demos themselves record: the file (its SHA-256, and
    the context and seed written in it, null when it records none) or the dataset (its id, context and seed),
    or the collection this command made. No flag default stands in for them."""
    if args.dataset:
        from tirl_envs.datasets import dataset_info

        return dataset_info(args.dataset)
    if args.demos:
        from tirl_envs.demos import file_info

        return file_info(args.demos)
    return {"collected": {"context": args.context, "seed": args.seed, "backend": args.backend or "pybullet"}}


def _eval_primitive(args, ckpt: Path) -> int:
    from tirl_envs.demos import atomic_write_bytes
    from tirl_envs.version import provenance
    from tirl_irl.evaluate import report
    from tirl_irl.primitives import PRIMITIVE_CONTROLLERS, execute_primitive, load_primitive

    unused = [
        flag
        for flag, on in (
            ("--inner", args.inner is not None),
            ("--force-inner", args.force_inner),
            ("--steps", args.steps is not None),
            ("--lr", args.lr is not None),
            ("--replan-every", args.replan_every is not None),
            ("--finish", args.finish != "plain"),
        )
        if on
    ]
    if unused:
        raise ValueError(f"{', '.join(unused)} set a learned cost's planner; {ckpt} holds a movement primitive")
    if args.controller not in PRIMITIVE_CONTROLLERS:
        raise ValueError(f"a movement primitive runs under --controller {' or '.join(PRIMITIVE_CONTROLLERS)}")
    prim, gain = load_primitive(ckpt)
    tasks, kwargs, about = _eval_setup(args, ckpt, args.env or prim.env_id, prim.kind, prim.backend)
    results = execute_primitive(
        prim,
        about["env_id"],
        tasks,
        env_kwargs=kwargs,
        perturbations=tuple(args.perturb),
        controller=args.controller,
        phase_stop_gain=gain,
    )
    rep = report(results)
    rep.update({**about, "primitive": prim.kind, "seed": args.seed, **provenance()})
    _print_report(rep)
    if args.json:
        atomic_write_bytes(args.json, json.dumps(rep, indent=2).encode())
        print(f"wrote the report to {args.json}")
    return 0


def _print_report(rep: dict) -> None:
    from tirl_envs.tasks import success_needs_grasp
    from tirl_irl.evaluate import format_table

    print(format_table("duration", rep["by_duration"], " s"))
    print()
    print(format_table("goal bin", rep["by_bin"], " cm"))
    s = rep["summary"]
    planned = s["planned_distance_cm_mean"]
    print(
        f"\nall {s['n']} tasks: {s['final_distance_cm_mean']:.2f} cm executed"
        + ("" if math.isnan(planned) else f" ({planned:.2f} cm planned, in the model)")
        + f", {100 * s['success_rate']:.1f}% success"
        + (
            ""
            if success_needs_grasp(rep["env_id"])
            else f" ({100 * s['success_with_grasp_rate']:.1f}% with the grasp still held)"
        )
    )


def cmd_eval(args) -> int:
    ckpt = checkpoint_dir(args.checkpoint)  # before torch is imported
    if args.json:
        check_output_file(args.json, "--json")
    if (ckpt / "primitive.json").is_file():
        return _eval_primitive(args, ckpt)
    if args.controller not in ("open-loop", "replan"):
        raise ValueError(f"a learned cost runs under --controller open-loop or replan, got {args.controller!r}")
    if args.replan_every is not None and args.controller != "replan":
        raise ValueError("--replan-every sets the replanner; it needs --controller replan")
    if args.controller == "replan" and (args.steps is not None or args.lr is not None):
        raise ValueError("--steps and --lr set the open-loop plan; the replanner plans with the cost's own settings")
    from tirl_envs.demos import atomic_write_bytes
    from tirl_irl import load_cost
    from tirl_irl.evaluate import evaluate, report

    cost = load_cost(ckpt)
    env_id = args.env or cost.env_id
    if env_id is None:
        raise ValueError("the checkpoint names no env; pass --env")
    tasks, kwargs, about = _eval_setup(args, ckpt, env_id, cost.name, cost.training_info.get("backend", "pybullet"))
    rep = report(
        evaluate(
            cost,
            env_id,
            tasks,
            steps=args.steps,
            lr=args.lr,
            inner=args.inner,
            force_inner=args.force_inner,
            env_kwargs=kwargs,
            controller=args.controller,
            replan_every=args.replan_every or 1,
            perturbations=tuple(args.perturb),
            finish=args.finish,
        )
    )
    from tirl_envs.version import provenance

    rep.update(
        {
            **about,
            "cost": cost.name,
            "seed": args.seed,
            "replan_every": (args.replan_every or 1) if args.controller == "replan" else None,
            "finish": args.finish,
            **provenance(),
        }
    )
    _print_report(rep)
    if args.json:
        atomic_write_bytes(args.json, json.dumps(rep, indent=2).encode())
        print(f"wrote the report to {args.json}")
    return 0


def _eval_setup(args, ckpt: Path, env_id: str, method: str, trained_on: str) -> tuple[list, dict, dict]:
    """The test tasks, the env's kwargs and what is evaluated (announced before the work) for ``tirl eval``."""
    from tirl_envs import protocol

    if args.split is not None:
        given = [f for f, v in (("--durations", args.durations), ("--bins", args.bins)) if v is not None]
        if given:
            raise ValueError(f"--split {args.split} sets its own durations and bins; drop {' and '.join(given)}")
        from tirl_envs.splits import split_tasks

        tasks = split_tasks(env_id, args.split, args.seed, goals_per_bin=args.goals_per_bin)
    else:
        tasks = protocol.test_tasks(
            env_id,
            args.seed,
            durations=args.durations or PAPER_DURATIONS,
            bins_cm=args.bins or PAPER_BINS_CM,
            goals_per_bin=args.goals_per_bin,
        )
    kwargs = {k: v for k, v in (("backend", args.backend), ("control_hz", args.control_hz)) if v is not None}
    about = {
        "checkpoint": str(ckpt),
        "env_id": env_id,
        "method": method,
        "backend": args.backend or trained_on,
        "control_hz": args.control_hz or 5.0,
        "controller": args.controller,
        "perturbations": list(args.perturb),
        "split": args.split or "paper",
    }
    _announce(about, len(tasks))
    return tasks, kwargs, about


def _announce(rep_of: dict, n_tasks: int) -> None:
    """One line before the work: what is evaluated, where, and how."""
    p = ", ".join(rep_of["perturbations"]) or "none"
    print(
        f"evaluating {rep_of['method']} from {rep_of['checkpoint']} on {rep_of['env_id']} "
        f"({rep_of['backend']}, {rep_of['control_hz']:g} Hz), controller {rep_of['controller']}, perturbations: "
        f"{p}; {n_tasks} tasks ({rep_of['split']})",
        flush=True,
    )


def cmd_bench(args) -> int:
    check_output_dir(args.out or f"results/{args.preset}", "--out")
    from tirl_bench.grid import main

    return main(args)


def cmd_rl(args) -> int:
    from tirl_envs import require_extra

    require_extra("rl", "stable_baselines3", "tensorboard", what="tirl rl")  # before any work
    check_output_dir(args.out or f"results/rl-{args.preset}", "--out")
    from tirl_bench.rl import main

    return main(args)


# -- the parser ---------------------------------------------------------------------------------------
class OneLineErrors(argparse.ArgumentParser):
    """argparse's refusals in one line, as every other refusal here: the problem and where the rules are
    (argparse prints its usage block first; ``--help`` shows it)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows a default only where there is one to show (no "(default: None)" after "None: ...")."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (
            action.default not in (None, False, argparse.SUPPRESS)
            and "default" not in text
            and action.option_strings
            and not isinstance(action, argparse._VersionAction)
        ):
            text += " (default: %(default)s)"
        return text


_KINDS = {"count": positive_int, "positive": positive_float, "fraction": fraction}


def add_train_settings(parser, *, skip=(), where: str) -> None:
    """One flag per ``TrainSettings`` field (``--inner-steps`` for ``inner_steps``), default None: ``where``."""
    for f in dataclasses.fields(TrainSettings):
        if f.name in skip:
            continue
        meta, flag = f.metadata, "--" + f.name.replace("_", "-")
        kw = {"default": None, "help": f"{meta['help']} (unset: {where})"}
        if meta.get("kind") == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        elif "choices" in meta:
            kw["choices"] = meta["choices"]
        else:
            kw["type"] = _KINDS[meta["kind"]]
        parser.add_argument(flag, **kw)


def _examples(*lines: str) -> str:
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def build_parser() -> argparse.ArgumentParser:
    from tirl_bench.presets import PRESETS  # light: dataclasses and names
    from tirl_bench.rl_presets import RL_PRESETS

    fmt = HelpFormatter
    ap = OneLineErrors(
        prog="tirl",
        formatter_class=fmt,
        description="Time-invariant model-based IRL on Kuka iiwa tasks, in PyBullet and "
        "MuJoCo: collect demos, train costs, evaluate, benchmark, RL.",
        epilog=_examples(
            "tirl demos --env TIRL-Place-v0 --context c --out demos.npz",
            "tirl train --demos demos.npz --cost lambda-rbf --out ckpt",
            "tirl eval --checkpoint ckpt",
            "tirl bench --preset quick",
        ),
    )
    ap.add_argument("--version", action="version", version=f"tirl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    d = sub.add_parser(
        "demos",
        help="collect expert demos for a training context",
        formatter_class=fmt,
        epilog=_examples(
            "tirl demos --env TIRL-PegHole-v1 --context c --out peg.npz",
            "tirl demos --context b --minari tirl/Place/b-v0",
        ),
    )
    d.add_argument("--env", default=ENV_IDS[0], choices=ENV_IDS, help="env id")
    d.add_argument("--context", default="c", choices=CONTEXTS, help="the paper's training context")
    d.add_argument("--seed", type=seed, default=0, help="seed of the demo specs")
    d.add_argument("--out", default=None, help="write the demos to this .npz file")
    d.add_argument("--force", action="store_true", help="replace an existing --out file")
    d.add_argument("--backend", default="pybullet", choices=BACKENDS, help="the simulator that executes the demos")
    d.add_argument(
        "--minari",
        default=None,
        metavar="DATASET_ID",
        help="also write them as this local Minari dataset (under $MINARI_DATASETS_PATH)",
    )
    d.set_defaults(func=cmd_demos)

    t = sub.add_parser(
        "train",
        help="learn a cost from demos by bi-level IRL",
        formatter_class=fmt,
        epilog=_examples(
            "tirl train --env TIRL-Place-v0 --cost lambda-rbf --out ckpt",
            "tirl train --demos demos.npz --cost lambda-mlp --inner paper --out ckpt",
            "tirl train --dataset tirl/Place/b-v0 --out ckpt",
            "tirl train --cost lambda-mlp --out ckpt --resume   # after Ctrl-C",
            "tirl train --cost dmp --demos demos.npz --out dmp   # a movement primitive, fitted to the demos",
        ),
    )
    t.add_argument(
        "--env",
        default=None,
        choices=ENV_IDS,
        help=f"env id (unset: the env of --demos or --dataset, else {ENV_IDS[0]})",
    )
    t.add_argument(
        "--cost",
        default="lambda-rbf",
        choices=COST_NAMES + PRIMITIVE_NAMES,
        help="cost to learn, or a movement primitive to fit to the same demos (dmp, dmp-cartesian, promp)",
    )
    t.add_argument("--context", default="c", choices=CONTEXTS, help="training context (when collecting)")
    t.add_argument("--seed", type=seed, default=0, help="seed of the demos and of training")
    t.add_argument("--demos", type=existing_file, default=None, help="train on this demos .npz instead of collecting")
    t.add_argument(
        "--backend",
        default=None,
        choices=BACKENDS,
        help="the simulator of the demos collected (unset: pybullet, or the given demos')",
    )
    t.add_argument(
        "--dataset",
        default=None,
        metavar="DATASET_ID",
        help="train on this local Minari dataset (written by tirl demos --minari) instead of collecting",
    )
    t.add_argument(
        "--inner",
        "--inner-rule",
        dest="inner",
        default="gn",
        choices=INNER_RULES,
        help=TrainSettings.__dataclass_fields__["inner_rule"].metadata["help"],
    )
    t.add_argument(
        "--settings",
        "--profile",
        dest="settings",
        default=None,
        choices=TrainSettings.__dataclass_fields__["profile"].metadata["choices"],
        help=TrainSettings.__dataclass_fields__["profile"].metadata["help"]
        + " (unset: tuned under gn, paper under the paper rule)",
    )
    add_train_settings(t, skip=("inner_rule", "profile"), where="from --inner and --settings")
    t.add_argument("--heldout", action="store_true", help="also track IRL loss on held-out demos (seed + 1000)")
    t.add_argument(
        "--snapshot-every",
        type=positive_int,
        default=500,
        help="save the training state to OUT/snapshot.safetensors every this many epochs",
    )
    t.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/snapshot.safetensors, bit for bit as an uninterrupted run",
    )
    t.add_argument("--out", required=True, help="checkpoint directory (weights, cost.json, metrics.json)")
    t.add_argument(
        "--force",
        action="store_true",
        help="replace a checkpoint already in --out (and its eval.json), or start again over a snapshot",
    )
    t.set_defaults(func=cmd_train)

    e = sub.add_parser(
        "eval",
        help="plan with a trained cost on the paper's test tasks and execute in physics",
        formatter_class=fmt,
        epilog=_examples(
            "tirl eval --checkpoint ckpt --json report.json",
            "tirl eval --checkpoint results/quick/cells/<cell> --backend mujoco",
            "tirl eval --checkpoint ckpt --controller replan --perturb goal-shift --perturb noise",
            "tirl eval --checkpoint ckpt --finish goal-exact",
            "tirl eval --checkpoint dmp --controller online --perturb speed-change",
        ),
    )
    e.add_argument(
        "--checkpoint",
        required=True,
        help="a folder written by tirl train, its cost.json, or a bench cell folder (with cost/)",
    )
    e.add_argument("--env", default=None, choices=ENV_IDS, help="env id (unset: the checkpoint's)")
    e.add_argument(
        "--durations", type=durations, default=None, help=f"test durations (s) (unset: the paper's, {PAPER_DURATIONS})"
    )
    e.add_argument(
        "--bins",
        type=bins,
        default=None,
        help=f"goal distances from the centre (cm) (unset: the paper's, {PAPER_BINS_CM})",
    )
    e.add_argument(
        "--split",
        default=None,
        choices=SPLITS,
        help="a headroom split of tirl_envs.splits instead of the paper's tasks (its own durations and bins)",
    )
    e.add_argument("--goals-per-bin", type=positive_int, default=PAPER_GOALS_PER_BIN, help="goals per (duration, bin)")
    e.add_argument("--seed", type=seed, default=0, help="seed of the test goals")
    e.add_argument(
        "--backend",
        default=None,
        choices=BACKENDS,
        help="the simulator to execute in, planned with its own arm (unset: the one trained on)",
    )
    e.add_argument(
        "--control-hz",
        type=positive_float,
        default=None,
        help="control rate to plan and execute at (unset: 5 Hz, the training rate)",
    )
    e.add_argument(
        "--inner",
        default=None,
        choices=INNER_RULES,
        help="inner rule to plan with (unset: the one the cost was trained with)",
    )
    e.add_argument(
        "--force-inner", action="store_true", help="allow --inner to differ from the rule the cost was trained with"
    )
    e.add_argument("--steps", type=positive_int, default=None, help="inner steps at test time (unset: as trained)")
    e.add_argument("--lr", type=positive_float, default=None, help="inner step size at test time (unset: as trained)")
    e.add_argument(
        "--controller",
        default="open-loop",
        choices=("open-loop", "replan", "online", "online-feedback", "online-stop"),
        help="open-loop: plan once and execute blind (the paper's); replan (a learned cost): plan again from "
        "what the env shows; online, online-feedback, online-stop (a movement primitive): the goal follows the "
        "observation and a speed change changes the phase rate; -feedback acts from the measured joints, -stop "
        "adds phase stopping",
    )
    e.add_argument(
        "--finish",
        default="plain",
        choices=("plain", "goal-exact"),
        help="a learned cost's plans: plain (the paper's) or goal-exact (ours: the last keypoints are the goal)",
    )
    e.add_argument(
        "--replan-every",
        type=positive_int,
        default=None,
        help="with --controller replan: replan every K control steps (unset: every step)",
    )
    e.add_argument(
        "--perturb",
        action="append",
        default=[],
        choices=tuple(PERTURBATIONS),
        help="a perturbation on every episode (repeatable; drawn from the task's index as seed)",
    )
    e.add_argument("--json", default=None, help="also write the report (summary, tables, episodes) to this file")
    e.set_defaults(func=cmd_eval)

    b = sub.add_parser(
        "bench",
        help="run an experiment grid and write the leaderboard and plots",
        formatter_class=fmt,
        description="presets:\n" + "\n".join(f"  {n:12s} {p.about}" for n, p in PRESETS.items()),
        epilog=_examples(
            "tirl bench --preset quick",
            "tirl bench --preset paper --workers 2",
            "tirl bench --preset paper --inner paper --costs lambda-rbf --epochs 300",
        ),
    )
    b.add_argument("--preset", default="quick", choices=tuple(PRESETS), help="the grid to run (see above)")
    b.add_argument(
        "--backend",
        type=names(BACKENDS),
        default=None,
        help="comma-separated simulators to train and execute in (unset: the preset's)",
    )
    b.add_argument(
        "--inner",
        type=names(INNER_RULES),
        default=None,
        help="comma-separated inner rules, each a variant with its default settings (gn: ours, tuned; "
        "paper: the paper's setting); unset: the preset's variants",
    )
    b.add_argument("--envs", type=names(ENV_IDS), default=None, help="comma-separated env ids (unset: the preset's)")
    b.add_argument("--costs", type=names(COST_NAMES), default=None, help="comma-separated costs (unset: the preset's)")
    b.add_argument(
        "--baselines",
        type=names(BASELINE_NAMES + ("none",)),
        default=None,
        help="comma-separated baselines trained on the same demos, or 'none' (unset: the preset's)",
    )
    b.add_argument(
        "--primitives",
        type=names(PRIMITIVE_NAMES + ("none",)),
        default=None,
        help="comma-separated movement primitives fitted to the same demos, or 'none' (unset: the preset's)",
    )
    b.add_argument(
        "--contexts", type=names(CONTEXTS), default=None, help="comma-separated contexts (unset: the preset's)"
    )
    b.add_argument("--seeds", type=seeds, default=None, help="comma-separated seeds (unset: the preset's)")
    add_train_settings(
        b, skip=("inner_rule", "profile"), where="each variant's settings; set, it applies to every cost it concerns"
    )
    b.add_argument("--durations", type=durations, default=None, help="test durations (s) (unset: the preset's)")
    b.add_argument("--bins", type=bins, default=None, help="goal bins (cm) (unset: the preset's)")
    b.add_argument("--goals-per-bin", type=positive_int, default=None, help="goals per bin (unset: the preset's)")
    b.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="processes, or a local Ray instance's CPUs (unset: the number of cores)",
    )
    b.add_argument(
        "--executor",
        default="process",
        choices=("process", "ray"),
        help="process: a local process pool; ray: one Ray task per cell (pip install -e '.[distributed]')",
    )
    b.add_argument(
        "--address",
        default=None,
        help="with --executor ray: join this Ray cluster (e.g. ray://head:10001 or auto); --out must "
        "be on storage every node sees",
    )
    b.add_argument("--out", default=None, help="results directory (unset: results/<preset>)")
    b.add_argument("--no-progress", action="store_true", help="no progress lines")
    b.add_argument("--no-plots", action="store_true", help="tables only, no figures (rerun without it to draw them)")
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser(
        "rl",
        help="train SB3 agents on the env reward and on learned-cost rewards, with the commanded duration observed",
        formatter_class=fmt,
        epilog=_examples(
            "tirl rl --preset quick",
            "tirl rl --preset full --seeds 0,1,2",
            "tirl rl --checkpoint runs/lambda-rbf --timesteps 3000 --out results/rl-mine",
        ),
    )
    r.add_argument("--preset", default="quick", choices=tuple(RL_PRESETS), help="quick (smoke) or full")
    r.add_argument("--env", default=None, choices=ENV_IDS, help="env id (unset: the preset's, TIRL-Place-v0)")
    r.add_argument("--algo", default=None, choices=["sac", "ppo"], help="unset: the preset's (sac)")
    r.add_argument("--timesteps", type=positive_int, default=None, help="env steps per agent (unset: the preset's)")
    which = r.add_mutually_exclusive_group()
    which.add_argument("--seed", type=seed, default=None, help="unset: the preset's (0)")
    which.add_argument("--seeds", type=seeds, default=None, help="comma-separated seeds, e.g. 0,1,2")
    r.add_argument(
        "--agents",
        type=lambda t: tuple(x for x in t.split(",") if x),
        default=None,
        help="comma-separated agent names instead of the preset's: env, env/<reward_type>, gail, <cost>/<mode> "
        "(e.g. lambda-rbf/potential), <cost>/<mode>+plan (a residual on the cost's plan), env+plan:<cost>, and "
        "the suffixes +bc, +bcq, +rlpd on agents from scratch; what each does: python -m pydoc tirl_bench.rl",
    )
    r.add_argument(
        "--checkpoint",
        default=None,
        help="a cost trained by tirl train (its --out): the agents of that cost use it instead of fitting one "
        "(unset --env: the checkpoint's; unset --agents: <its cost>/<mode> alone)",
    )
    r.add_argument(
        "--env-reward",
        default=None,
        choices=("dense", "dense-grasp", "sparse", "staged"),
        help="the env's reward_type for the env agents and under the potential mode (unset: the preset's, dense-grasp)",
    )
    r.add_argument(
        "--mode",
        default=None,
        choices=("raw", "potential", "tracking"),
        help="learned-reward mode (unset: the preset's, potential)",
    )
    r.add_argument(
        "--end-at-horizon",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="training episodes end as terminated at the horizon, so the learner does not bootstrap "
        "past it (tirl_envs.wrappers.EndAtHorizon; unset: the preset's)",
    )
    r.add_argument(
        "--end-on-grasp-loss",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="training episodes end as terminated when the grasp is lost (tirl_envs.wrappers."
        "EndOnGraspLoss; env agents on the staged reward only; unset: the preset's, off)",
    )
    r.add_argument(
        "--features",
        default=None,
        choices=("goal-error",),
        help="ours: the policy also reads the keypoints' error to the goal in cm (tirl_bench.rl_agents; "
        "unset: SB3's inputs)",
    )
    r.add_argument("--workers", type=positive_int, default=2, help="agents trained in parallel processes")
    r.add_argument("--out", default=None, help="results directory (unset: results/rl-<preset>)")
    r.set_defaults(func=cmd_rl)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # for the resume line after Ctrl-C
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:  # every write is atomic: nothing is left half-written
        print(f"tirl {args.command}: interrupted", file=sys.stderr)
        return 130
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
