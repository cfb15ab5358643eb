"""Where does a trained cost's plan reach? Its own final distance, in the model, by goal direction and steps.

    python -m benchmarks.studies.plan_reach.run COST_DIR [COST_DIR ...] [--steps 1,3,5,8] [--out FILE.md]

For each checkpoint (``tirl_irl.save_cost``), plans (no physics) for goals moved 1, 3 and 5 cm from the
env's centre forward (+x, away from the base), back, left and right, at 2, 4 and 6 s, with the inner loop
cut at each of ``--steps`` (the trained number is marked). Prints the mean keypoint distance of the plan's
last state, in cm. A diagnosis for reading, not a choice of anything: the goals are those of the test bins.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tirl_envs.demos import atomic_write_bytes
from tirl_envs.tasks import keypoint_distance, task_for
from tirl_irl.checkpoint import load_cost
from tirl_irl.plan import plan

DIRECTIONS = {"forward": (1.0, 0.0), "back": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}
DISTANCES_CM = (1.0, 3.0, 5.0)
DURATIONS = (2.0, 4.0, 6.0)


def reach_table(cost, steps: list[int]) -> dict:
    """{(direction, cm): {steps: mean over DURATIONS of the plan's final distance, cm}}."""
    task = task_for(cost.env_id)
    out = {}
    for name, (dx, dy) in DIRECTIONS.items():
        for cm in DISTANCES_CM:
            offset = np.array([dx, dy]) * cm / 100
            goal = task.desired_keypoints(offset)[None]
            out[name, cm] = {
                n: float(
                    np.mean(
                        [
                            100
                            * keypoint_distance(plan(cost, goal=goal, duration=d, steps=n).keypoints[0, -1], goal[0])
                            for d in DURATIONS
                        ]
                    )
                )
                for n in steps
            }
    return out


def report(path: Path, cost, table: dict, steps: list[int]) -> list[str]:
    trained = int(cost.training_info["inner_steps"])
    head = " | ".join(f"{n} steps{' (trained)' if n == trained else ''}" for n in steps)
    L = [
        f"**{path}** ({cost.name} on {cost.env_id}, trained with {trained} inner steps)",
        "",
        f"| goal | {head} |",
        "|---|" + "---|" * len(steps),
    ]
    for (name, cm), row in table.items():
        L.append(f"| {name} {cm:g} cm | " + " | ".join(f"{row[n]:.2f}" for n in steps) + " |")
    return L + [""]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("costs", type=Path, nargs="+", help="checkpoint directories (tirl_irl.save_cost)")
    ap.add_argument("--steps", default="1,3,5,8", help="comma-separated inner-step counts to cut the plan at")
    ap.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    args = ap.parse_args(argv)
    try:
        steps = [int(s) for s in args.steps.split(",")]
    except ValueError:
        raise SystemExit(f"--steps must be comma-separated positive integers, got {args.steps!r}") from None
    if not steps or min(steps) < 1:
        raise SystemExit(f"--steps must be comma-separated positive integers, got {args.steps!r}")
    import torch

    torch.set_num_threads(1)
    L = [
        "# The plan's own final distance (cm, model only) by goal direction and inner steps",
        "",
        "Mean over 2, 4 and 6 s. Forward is +x, away from the arm's base.",
        "",
    ]
    for path in args.costs:
        cost = load_cost(path)
        L += report(path, cost, reach_table(cost, steps), steps)
    text = "\n".join(L)
    if args.out is not None:
        atomic_write_bytes(args.out, text.encode())
    print(text)


if __name__ == "__main__":
    main()
