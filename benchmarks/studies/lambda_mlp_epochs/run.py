"""Can a validation set made from the training demos see λ-MLP overfit as it trains longer?

    python -m benchmarks.studies.lambda_mlp_epochs.run [--env TIRL-Place-v0] [--seeds 0,1,2] [--epochs 9000] [--out docs]

At the 9000-epoch budget the training-loss rule chose (docs/results/train_curves_lambda_mlp.md), λ-MLP fits its
training tasks better and its plans fail at goals beyond the training demos' 1 cm range
(benchmarks/studies/lambda_mlp_epochs/results/leaderboard_mlp9000.md). Here λ-MLP (gn/tuned) is trained on the context-c demos of each seed, and
every 10 epochs the IRL loss is measured on the training demos turned about joint 1 (``tirl_irl.rotations``:
the 4 copies that span the env's goal range, never trained on). No test task is used. Writes
``lambda_mlp_epochs.md`` and ``.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tirl_bench.pool import process_pool
from tirl_envs.demos import atomic_write_bytes

MARKS = (1000, 3000, 6000, 9000)


def _run(job) -> dict:
    import torch

    torch.set_num_threads(1)
    from tirl_envs import demos as demos_mod
    from tirl_envs.envs.base import MAX_GOAL_OFFSET
    from tirl_irl.data import from_demos
    from tirl_irl.fit import fit
    from tirl_irl.rotations import rotated_copies

    env, seed, epochs = job
    batch = from_demos(demos_mod.collect(env, "c", seed))
    rotated, angles = rotated_copies(batch, MAX_GOAL_OFFSET)
    t0 = time.perf_counter()
    from tirl_irl.rules import settings_for

    _, hist = fit(
        "lambda-mlp", batch, settings_for("lambda-mlp", "gn", "tuned", epochs=epochs), heldout=rotated, seed=seed
    )
    return {
        "env": env,
        "seed": seed,
        "epochs": epochs,
        "angles_rad": angles,
        "wall_s": time.perf_counter() - t0,
        "train_loss": hist.train_loss,
        "rotated_loss": hist.heldout_loss,
        "rotated_epochs": hist.heldout_epochs,
    }


def _at(run: dict, epoch: int, key: str) -> float | None:
    if key == "train_loss":
        return run[key][epoch - 1] if epoch <= len(run[key]) else None
    done = [i for i, e in enumerate(run["rotated_epochs"]) if e < epoch]
    return run[key][done[-1]] if done else None


def to_markdown(runs: list[dict], command: str) -> str:
    marks = [m for m in MARKS if m <= runs[0]["epochs"]] or [runs[0]["epochs"]]
    head = " | ".join(f"{kind} @{m}" for kind in ("train", "rotated") for m in marks)
    L = [
        "# λ-MLP: training loss and a validation loss on rotated copies of the training demos",
        "",
        f"`{command}`. IRL losses in cm² (the rotated loss is the last evaluation before each mark).",
        "",
        f"| env | seed | {head} | rotated min (epoch) | wall s |",
        "|---|---|" + "---|" * (2 * len(marks) + 2),
    ]
    for r in runs:
        vals = " | ".join(f"{_at(r, m, k):.3f}" for k in ("train_loss", "rotated_loss") for m in marks)
        i = min(range(len(r["rotated_loss"])), key=r["rotated_loss"].__getitem__)
        L.append(
            f"| {r['env']} | {r['seed']} | {vals} | {r['rotated_loss'][i]:.3f} ({r['rotated_epochs'][i]}) | "
            f"{r['wall_s']:.0f} |"
        )
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="TIRL-Place-v0")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated demo seeds (default %(default)s)")
    ap.add_argument("--epochs", type=int, default=9000, help="epochs per run (default %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    ap.add_argument(
        "--out", default=str(Path(__file__).resolve().parent / "results"), help="output directory (default %(default)s)"
    )
    args = ap.parse_args(argv)
    from tirl_envs import check_env_id

    check_env_id(args.env)
    if args.epochs < 1:
        raise SystemExit(f"--epochs must be >= 1, got {args.epochs}")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(args.env, s, args.epochs) for s in seeds]
    with process_pool(args.workers) as pool:
        runs = list(pool.map(_run, jobs))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = (
        f"python -m benchmarks.studies.lambda_mlp_epochs.run --env {args.env} --seeds {args.seeds} "
        f"--epochs {args.epochs}"
    )
    atomic_write_bytes(out / "lambda_mlp_epochs.json", json.dumps({"command": command, "runs": runs}).encode())
    md = to_markdown(runs, command)
    atomic_write_bytes(out / "lambda_mlp_epochs.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
