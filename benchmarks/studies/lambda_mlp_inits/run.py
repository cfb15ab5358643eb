"""How much of λ-MLP's Place error is its initialisation, and can the training demos tell good inits apart?

    python -m benchmarks.studies.lambda_mlp_inits.run [--env TIRL-Place-v0] [--seeds 0,1,2] [--inits 4] [--out docs]
                                          [--cost-init torch|attractor] [--workers 1]

For each demo seed (context c) and each of ``--inits`` initialisations (fit seed ``seed + 1000 k``), λ-MLP is
trained with its default settings (gn/tuned). Three numbers per run:

* the final training loss (cm²);
* the IRL loss on the training demos turned about joint 1 (``tirl_irl.augment``, the 4 copies that span
  the env's goal range): a validation set made from the training demos only;
* the plan's own final distance on the protocol's 150 test tasks, in the kinematic model (no physics), by
  goal bin: what the criteria above would have to predict.

``--cost-init`` is the MLP's initialisation scheme (``names.MLP_INITS``; default ``torch``, the scheme compared
against, and the library's default; see ``tirl_irl.rules`` for why ``attractor`` stays opt-in).
Writes ``lambda_mlp_inits[_attractor][_monotone][_peghole].md`` and ``.json`` into ``--out``. The test tasks
are only reported here, never used to choose anything.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tirl_bench.pool import job_map
from tirl_envs import demos as demos_mod
from tirl_envs import protocol
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.envs.base import MAX_GOAL_OFFSET
from tirl_envs.tasks import keypoint_distance, task_for
from tirl_irl import rules
from tirl_irl.augment import rotated_copies
from tirl_irl.data import from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.fit import fit
from tirl_irl.names import MLP_INITS
from tirl_irl.plan import plan
from tirl_irl.train import evaluate_loss


def planned_distances(cost, env_id: str, tasks) -> list[float]:
    """The plan's final mean keypoint distance (m) for each task, in the kinematic model."""
    task = task_for(env_id)
    out = {}
    for d in sorted({t.duration for t in tasks}):
        idx = [i for i, t in enumerate(tasks) if t.duration == d]
        goals = np.stack([task.desired_keypoints(tasks[i].goal_offset) for i in idx])
        p = plan(cost, goal=goals, duration=d)
        for i, kp, g in zip(idx, p.keypoints, goals):
            out[i] = float(keypoint_distance(kp[-1], g.reshape(-1, 3)))
    return [out[i] for i in range(len(tasks))]


def one_run(env_id: str, seed: int, init: int, cost_init: str = "torch", monotone: bool = False,
            feature_scale: float | None = None, cost_name: str = "lambda-mlp", inner: str = "gn") -> dict:
    """One training of ``cost_name`` (an MLP cost, under ``inner`` with that rule's default settings;
    ``feature_scale`` None: the settings') and its scores."""
    torch.set_num_threads(1)
    demos = demos_mod.collect(env_id, "c", seed)
    batch = from_demos(demos)
    rotated, _ = rotated_copies(batch, MAX_GOAL_OFFSET)
    cost, hist = fit(cost_name, demos, inner=inner, seed=seed + 1000 * init, mlp_init=cost_init,
                     feature_scale=feature_scale,
                     cost_kwargs={"monotone": monotone})
    val = evaluate_loss(cost, KinematicModel(dtype=batch.keypoints.dtype), rules.solver_for(cost.training_info),
                        rotated)
    tasks = protocol.test_tasks(env_id, 0)
    dist = planned_distances(cost, env_id, tasks)
    by_bin = {f"{b:g}": 100 * float(np.mean([d for d, t in zip(dist, tasks) if t.bin_cm == b]))
              for b in sorted({t.bin_cm for t in tasks})}
    return {"env": env_id, "cost": cost_name, "inner": inner, "feature_scale": cost.feature_scale,
            "seed": seed, "init": init, "cost_init": cost_init, "monotone": monotone,
            "train_loss": hist.train_loss[-1], "rotated_loss": val, "planned_cm": 100 * float(np.mean(dist)),
            "planned_cm_by_bin": by_bin}


def spearman(a, b) -> float:
    ra, rb = (np.argsort(np.argsort(x)) for x in (a, b))
    return float(np.corrcoef(ra, rb)[0, 1])


def report(runs: list[dict], env_id: str, cost_init: str = "torch") -> str:
    L = [f"# λ-MLP on {env_id}: initialisations against what the training demos can see", "",
         f"Context c, gn/tuned settings, MLP init scheme `{cost_init}`, fit seed = seed + 1000·init. "
         "Planned distance: the plan's own final distance on the 150 protocol test tasks in the kinematic model "
         "(no physics). "
         "Written by `python -m benchmarks.studies.lambda_mlp_inits.run`.", "",
         "| seed | init | training loss cm² | rotated-copies loss cm² | planned cm | 1 cm bin | 3 cm bin | 5 cm bin |",
         "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        b = r["planned_cm_by_bin"]
        L.append(f"| {r['seed']} | {r['init']} | {r['train_loss']:.3f} | {r['rotated_loss']:.3f} | "
                 f"{r['planned_cm']:.2f} | {b.get('1', float('nan')):.2f} | {b.get('3', float('nan')):.2f} | "
                 f"{b.get('5', float('nan')):.2f} |")
    planned = [r["planned_cm"] for r in runs]
    L += ["", f"Planned distance over the {len(runs)} runs: median {np.median(planned):.2f} cm, "
          f"min {min(planned):.2f}, max {max(planned):.2f}.",
          f"Spearman rank correlation with the planned distance: training loss "
          f"{spearman([r['train_loss'] for r in runs], planned):+.2f}, rotated-copies loss "
          f"{spearman([r['rotated_loss'] for r in runs], planned):+.2f}."]
    return "\n".join(L) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="TIRL-Place-v0", choices=("TIRL-Place-v0", "TIRL-PegHole-v0"))
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated demo seeds (default %(default)s)")
    ap.add_argument("--inits", type=int, default=4, help="initialisations per seed (default %(default)s)")
    ap.add_argument("--out", default="docs", help="directory for lambda_mlp_inits.md/.json (default %(default)s)")
    ap.add_argument("--cost-init", default="torch", choices=MLP_INITS,
                    help="the MLP's initialisation scheme (default %(default)s)")
    ap.add_argument("--monotone", action="store_true", help="keep the MLP's slope on every squared error >= 0")
    ap.add_argument("--workers", type=int, default=1, help="processes, 1 torch thread each (default %(default)s)")
    args = ap.parse_args(argv)
    if args.inits < 1:
        ap.error(f"--inits must be >= 1, got {args.inits}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(args.env, seed, init, args.cost_init, args.monotone) for seed in seeds for init in range(args.inits)]
    runs = []
    with job_map(args.workers) as mapper:
        for run in mapper(one_run, *zip(*jobs)):
            runs.append(run)
            print(json.dumps(run), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "lambda_mlp_inits" + ("" if args.cost_init == "torch" else f"_{args.cost_init}") + \
        ("_monotone" if args.monotone else "") + ("" if args.env == "TIRL-Place-v0" else "_peghole")
    record = {"env": args.env, "cost_init": args.cost_init, "monotone": args.monotone, "runs": runs}
    atomic_write_bytes(out / f"{name}.json", json.dumps(record, indent=1).encode())
    text = report(runs, args.env, args.cost_init + (", monotone" if args.monotone else ""))
    atomic_write_bytes(out / f"{name}.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
