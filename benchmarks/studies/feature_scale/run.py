"""The MLP costs' scale on squared errors, chosen by a rule on the training demos (docs/feature_scale_rule.txt).

    python -m benchmarks.studies.feature_scale.run [--cost lambda-mlp|mlp] [--inner gn|paper] [--scales 1e-3,3e-4,1e-4]
                                       [--seeds 0,1,2] [--workers 2] [--out docs]

The first scale is the control. Each (env, scale, seed) trains the cost once (init 0, context c, gn/tuned
otherwise, or the paper rule with the paper settings for ``--inner paper``) with
``one_run``. A candidate passes if, on both envs, its median
IRL loss on the rotated copies of the training demos is lower than the control's and its median training
loss at most 2x the control's; of those that pass, the lowest geometric mean over the envs of
(candidate / control rotated median) is chosen. The plans' test distances (kinematic model) are reported,
never used. Writes ``feature_scale[_mlp][_paper].md`` and ``.json`` into ``--out``.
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
from tirl_irl.costs import check_feature_scale
from tirl_irl.data import from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.fit import fit
from tirl_irl.plan import plan
from tirl_irl.rotations import rotated_copies
from tirl_irl.train import evaluate_loss

RESULTS = Path(__file__).resolve().parent / "results"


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


def one_run(env_id: str, seed: int, feature_scale: float, cost_name: str = "lambda-mlp", inner: str = "gn") -> dict:
    """One training of ``cost_name`` (an MLP cost, under ``inner`` with that rule's default settings and
    ``feature_scale``) and its scores: training loss, rotated-copies loss, and the plans' own distances."""
    torch.set_num_threads(1)
    demos = demos_mod.collect(env_id, "c", seed)
    batch = from_demos(demos)
    rotated, _ = rotated_copies(batch, MAX_GOAL_OFFSET)
    cost, hist = fit(cost_name, demos, rules.settings_for(cost_name, inner, feature_scale=feature_scale), seed=seed)
    val = evaluate_loss(
        cost, KinematicModel(dtype=batch.keypoints.dtype), rules.solver_for(cost.training_info), rotated
    )
    tasks = protocol.test_tasks(env_id, 0)
    dist = planned_distances(cost, env_id, tasks)
    by_bin = {
        f"{b:g}": 100 * float(np.mean([d for d, t in zip(dist, tasks) if t.bin_cm == b]))
        for b in sorted({t.bin_cm for t in tasks})
    }
    return {
        "env": env_id,
        "cost": cost_name,
        "inner": inner,
        "feature_scale": cost.feature_scale,
        "seed": seed,
        "train_loss": hist.train_loss[-1],
        "rotated_loss": val,
        "planned_cm": 100 * float(np.mean(dist)),
        "planned_cm_by_bin": by_bin,
    }


ENV_IDS = ("TIRL-Place-v0", "TIRL-PegHole-v0")
TRAIN_LOSS_FACTOR = 2.0


def medians(runs: list[dict], env: str, scale: float) -> tuple[float, float]:
    """(median training loss, median rotated-copies loss) of the runs at (env, scale)."""
    mine = [r for r in runs if r["env"] == env and r["feature_scale"] == scale]
    if not mine:
        raise ValueError(f"no runs at {env} / feature scale {scale:g}")
    return float(np.median([r["train_loss"] for r in mine])), float(np.median([r["rotated_loss"] for r in mine]))


def rule_outcome(runs: list[dict], control: float, candidates, envs=ENV_IDS) -> dict:
    """Which candidates pass the rule, and the chosen scale (the control if none passes)."""
    passed = {}
    for c in candidates:
        ratios = []
        for env in envs:
            (t0, r0), (t, r) = medians(runs, env, control), medians(runs, env, c)
            if not (r < r0 and t <= TRAIN_LOSS_FACTOR * t0):
                break
            ratios.append(r / r0)
        else:
            passed[c] = float(np.exp(np.mean(np.log(ratios))))
    chosen = min(passed, key=passed.get) if passed else control
    return {"control": control, "passed": {f"{k:g}": v for k, v in passed.items()}, "chosen": chosen}


def report(runs: list[dict], outcome: dict, cost: str, inner: str = "gn") -> str:
    setting = "gn/tuned" if inner == "gn" else "the paper rule and the paper settings"
    L = [
        f"# {cost}: the scale on squared errors against what the training demos can see",
        "",
        f"Context c, init 0, {setting} otherwise. Rotated: the IRL loss on 4 copies of the training demos "
        "turned about joint 1 (the validation the tuned profile chooses its epoch on). Planned: the plan's own "
        "final distance on the 150 test tasks in the kinematic model, reported and not used. Written by "
        "`python -m benchmarks.studies.feature_scale.run`.",
        "",
        "| env | scale | seed | training loss cm² | rotated-copies loss cm² | planned cm | 1 / 3 / 5 cm bins |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        b = r["planned_cm_by_bin"]
        L.append(
            f"| {r['env']} | {r['feature_scale']:g} | {r['seed']} | {r['train_loss']:.3f} | "
            f"{r['rotated_loss']:.3f} | {r['planned_cm']:.2f} | "
            f"{' / '.join(f'{v:.2f}' for v in b.values())} |"
        )
    L += ["", "| env | scale | median training loss | median rotated loss | mean planned cm |", "|---|---|---|---|---|"]
    for env in dict.fromkeys(r["env"] for r in runs):
        for s in dict.fromkeys(r["feature_scale"] for r in runs):
            t, v = medians(runs, env, s)
            planned = np.mean([r["planned_cm"] for r in runs if r["env"] == env and r["feature_scale"] == s])
            L.append(f"| {env} | {s:g} | {t:.3f} | {v:.3f} | {planned:.2f} |")
    passed = ", ".join(f"{k} (geometric-mean ratio {v:.3f})" for k, v in outcome["passed"].items()) or "none"
    L += ["", f"Control {outcome['control']:g}. Passed the rule: {passed}. Chosen: **{outcome['chosen']:g}**."]
    return "\n".join(L) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cost", default="lambda-mlp", choices=("lambda-mlp", "mlp"))
    ap.add_argument(
        "--inner",
        default="gn",
        choices=("gn", "paper"),
        help="the inner rule, with its default settings profile (default %(default)s)",
    )
    ap.add_argument("--scales", default="1e-3,3e-4,1e-4", help="control first, then candidates (default %(default)s)")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated demo seeds (default %(default)s)")
    ap.add_argument("--envs", default=",".join(ENV_IDS), help="comma-separated env ids (default: both)")
    ap.add_argument("--workers", type=int, default=1, help="processes, 1 torch thread each (default %(default)s)")
    ap.add_argument(
        "--out",
        default=str(Path(__file__).resolve().parent / "results"),
        help="directory for feature_scale*.md/.json (default %(default)s)",
    )
    args = ap.parse_args(argv)
    try:
        scales = [check_feature_scale(float(s)) for s in args.scales.split(",")]
    except ValueError as e:
        ap.error(f"--scales: {e}")
    if len(scales) < 2 or len(set(scales)) != len(scales):
        ap.error(f"--scales needs a control and at least one candidate, all different; got {args.scales!r}")
    envs = args.envs.split(",")
    if not envs or any(e not in ENV_IDS for e in envs):
        ap.error(f"--envs must be a subset of {','.join(ENV_IDS)}; got {args.envs!r}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(env, seed, s, args.cost, args.inner) for env in envs for s in scales for seed in seeds]
    runs = []
    with job_map(args.workers) as mapper:
        for run in mapper(one_run, *zip(*jobs)):
            runs.append(run)
            print(json.dumps(run), flush=True)
    outcome = rule_outcome(runs, scales[0], scales[1:], envs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = (
        "feature_scale"
        + ("" if args.cost == "lambda-mlp" else f"_{args.cost}")
        + ("" if args.inner == "gn" else f"_{args.inner}")
    )
    record = {"cost": args.cost, "inner": args.inner, "outcome": outcome, "runs": runs}
    atomic_write_bytes(out / f"{name}.json", json.dumps(record, indent=1).encode())
    text = report(runs, outcome, args.cost, args.inner)
    atomic_write_bytes(out / f"{name}.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
