"""The ``tirl`` command: demos, train, eval, bench, rl. Each subcommand imports its code lazily."""
from __future__ import annotations

import argparse
import sys


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def cmd_demos(args) -> int:
    from tirl_envs import demos
    ds = demos.collect(args.env, args.context, args.seed)
    print(f"{'#':>3} {'duration s':>10} {'steps':>5} {'warp':>14} {'success':>7} {'final dist cm':>13}")
    for i, d in enumerate(ds):
        print(f"{i:3d} {d.duration:10.2f} {d.horizon:5d} {d.warp:>14} {str(d.success):>7} {100 * d.final_distance:13.3f}")
    if args.out:
        demos.save(ds, args.out)
        print(f"wrote {len(ds)} demos to {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tirl", description="Time-invariant model-based IRL on PyBullet Kuka tasks.")
    sub = ap.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demos", help="collect expert demos for a training context")
    d.add_argument("--env", default="TIRL-Place-v0")
    d.add_argument("--context", default="c", choices=["a", "b", "c"])
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default=None, help="write the demos to this .npz file")
    d.set_defaults(func=cmd_demos)

    from tirl_irl import cli_commands  # train / eval / bench / rl live there
    cli_commands.add_commands(sub, _floats)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:  # bad input: a clear message, no traceback
        print(f"tirl {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
