"""λ-MLP averaged over initialisations (ours; a probe, not in the library): does the mean of K independently
trained λ-MLP costs cut the spread that their initialisations cause?

    python -m benchmarks.studies.lambda_mlp_ensemble.run [--envs TIRL-Place-v0,TIRL-PegHole-v0] [--seeds 0,1,2]
                                             [--members 3] [--workers 2] [--work results/lambda_mlp_ensemble]
                                             [--out docs]

Member k of seed s is λ-MLP trained by ``fit`` with its defaults (gn/tuned, context c, fit seed s + 1000 k), so
member 0 is the paper preset's cell. The mean cost is (1/K) Σ_k C_k: its value and its closed-form dC/dz are
the members' means, so the planner takes it as any cost. For each member and for the mean, of seed s:

* the IRL loss (cm²) on the training demos and on their rotated copies (``tirl_irl.rotations``): what the
  training demos can tell;
* the 150 protocol test tasks executed in physics: final cm, success %, planned cm (reported, never used to
  choose anything).

The members' checkpoints stay in ``--work``, so a rerun trains nothing twice (delete it after a code change).
Writes ``lambda_mlp_ensemble.md`` and ``.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from tirl_bench.pool import job_map
from tirl_envs import demos as demos_mod
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.envs.base import MAX_GOAL_OFFSET
from tirl_envs.protocol import test_tasks
from tirl_irl import checkpoint, rules
from tirl_irl.costs import Cost
from tirl_irl.data import from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.evaluate import evaluate
from tirl_irl.fit import fit
from tirl_irl.rotations import rotated_copies
from tirl_irl.train import evaluate_loss

ENVS = ("TIRL-Place-v0", "TIRL-PegHole-v0")


class MeanCost(Cost):
    """(1/K) Σ_k C_k over trained costs of one kind, planned with the first member's training settings."""

    def __init__(self, members: list[Cost]):
        first = members[0]
        if any(type(m) is not type(first) or m.base_horizon != first.base_horizon for m in members):
            raise ValueError("the members must be costs of one kind trained on the same demos")
        super().__init__(keypoint_dim=first.keypoint_dim, base_horizon=first.base_horizon)
        self.name, self.uses_lambda = first.name, first.uses_lambda
        self.members = nn.ModuleList(members)
        self.env_id, self.training_info = first.env_id, dict(first.training_info)

    def forward(self, phase, z, goal, mask):
        return sum(m(phase, z, goal, mask) for m in self.members) / len(self.members)

    def total_grad(self, phase, z, goal, mask, *, create_graph: bool = False):
        return sum(m.total_grad(phase, z, goal, mask, create_graph=create_graph) for m in self.members) / len(
            self.members
        )


def member_dir(work: Path, env_id: str, seed: int, k: int) -> Path:
    return work / f"{env_id}__s{seed}__m{k}"


def train_member(env_id: str, seed: int, k: int, work: str) -> str:
    torch.set_num_threads(1)
    d = member_dir(Path(work), env_id, seed, k)
    if not (d / "cost.json").exists():
        cost, _ = fit("lambda-mlp", demos_mod.collect(env_id, "c", seed), seed=seed + 1000 * k)
        checkpoint.save(cost, d)
    return str(d)


def score_seed(env_id: str, seed: int, members: int, work: str) -> list[dict]:
    """One row for each member of ``seed``, then one for their mean (``which`` = "mean")."""
    torch.set_num_threads(1)
    costs = [checkpoint.load_cost(member_dir(Path(work), env_id, seed, k)) for k in range(members)]
    batch = from_demos(demos_mod.collect(env_id, "c", seed))
    rotated = rotated_copies(batch, MAX_GOAL_OFFSET)[0]
    model, tasks = KinematicModel(dtype=batch.keypoints.dtype), test_tasks(env_id, 0)
    rows = []
    for which, cost in [*enumerate(costs), ("mean", MeanCost(costs))]:
        solver = rules.solver_for(cost.training_info)
        results = evaluate(cost, env_id, tasks)
        rows.append(
            {
                "env": env_id,
                "seed": seed,
                "which": which,
                "train_loss": evaluate_loss(cost, model, solver, batch),
                "rotated_loss": evaluate_loss(cost, model, solver, rotated),
                "final_cm": 100 * float(np.mean([r.final_distance for r in results])),
                "success_pct": 100 * float(np.mean([r.success for r in results])),
                "planned_cm": 100 * float(np.mean([r.planned_distance for r in results])),
            }
        )
    return rows


def report(rows: list[dict], members: int) -> str:
    L = [
        "# λ-MLP: K independently trained costs and their mean",
        "",
        f"Context c, gn/tuned, K = {members}, member k trained with fit seed = seed + 1000·k (member 0 is the "
        "paper preset's cell). Losses are the IRL loss in cm² on the training demos and on their rotated copies; "
        "the test columns are the 150 protocol tasks executed in physics, reported only. Written by "
        "`python -m benchmarks.studies.lambda_mlp_ensemble.run`.",
        "",
        "| env | seed | cost | training loss | rotated loss | final cm | success % | planned cm |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        name = "**mean**" if r["which"] == "mean" else f"member {r['which']}"
        L.append(
            f"| {r['env']} | {r['seed']} | {name} | {r['train_loss']:.3f} | {r['rotated_loss']:.3f} | "
            f"{r['final_cm']:.2f} | {r['success_pct']:.1f} | {r['planned_cm']:.2f} |"
        )
    L += [
        "",
        "Means over seeds:",
        "",
        "| env | cost | training loss | rotated loss | final cm | success % |",
        "|---|---|---|---|---|---|",
    ]
    for env in dict.fromkeys(r["env"] for r in rows):
        for which in [*range(members), "mean"]:
            rs = [r for r in rows if r["env"] == env and r["which"] == which]
            name = "**mean**" if which == "mean" else f"member {which}"
            L.append(
                f"| {env} | {name} | "
                + " | ".join(
                    f"{np.mean([r[k] for r in rs]):.{p}f}"
                    for k, p in (("train_loss", 3), ("rotated_loss", 3), ("final_cm", 2), ("success_pct", 1))
                )
                + " |"
            )
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", default=",".join(ENVS), help="comma-separated env ids (default %(default)s)")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated demo seeds (default %(default)s)")
    ap.add_argument("--members", type=int, default=3, help="costs averaged per seed (default %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="processes, 1 torch thread each (default %(default)s)")
    ap.add_argument("--work", default="results/lambda_mlp_ensemble", help="the members' checkpoints")
    ap.add_argument(
        "--out",
        default=str(Path(__file__).resolve().parent / "results"),
        help="directory for lambda_mlp_ensemble.md/.json",
    )
    args = ap.parse_args(argv)
    envs = args.envs.split(",")
    if unknown := [e for e in envs if e not in ENVS]:
        ap.error(f"unknown envs {unknown}; allowed: {', '.join(ENVS)}")
    if args.members < 2:
        ap.error(f"--members must be >= 2 (a mean of one cost is the cost), got {args.members}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    seeds = [int(s) for s in args.seeds.split(",")]
    trains = [(e, s, k, args.work) for e in envs for s in seeds for k in range(args.members)]
    scores = [(e, s, args.members, args.work) for e in envs for s in seeds]
    with job_map(args.workers) as mapper:
        list(mapper(train_member, *zip(*trains)))
        rows = [row for seed_rows in mapper(score_seed, *zip(*scores)) for row in seed_rows]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out / "lambda_mlp_ensemble.json", json.dumps({"members": args.members, "rows": rows}, indent=1).encode()
    )
    text = report(rows, args.members)
    atomic_write_bytes(out / "lambda_mlp_ensemble.md", text.encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
