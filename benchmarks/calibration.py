"""Learned dynamics on the model-mismatch split: does a grey-box calibration win back what the mismatch costs?

    python -m benchmarks.calibration --workers 2           # both envs, 5 goals per duration and bin, ~6 min
    python -m benchmarks.calibration --goals-per-bin 1     # a quick look

For each env: a λ-RBF cost (gn/tuned, context c, seed 0; goal-exact, open loop) and a joint-space DMP (its
settings by leave-one-demo-out; its goal's IK through the model) fitted to the same demos plan every task of
the ``model-mismatch`` split (``tirl_envs.splits``) with

* the **known** model (the description file's arm, as every method plans today);
* the **calibrated** model (``tirl_irl.calibration``), fitted on k = 1, 2, 5 calibration rollouts: the
  first k training demos' commanded joints replayed on the task's own arm (the same reset seed, so the same
  drawn mismatch), recording the commands, the encoders' readings and the keypoints;
* the **residual** model (``tirl_irl.residual_model``, λ-RBF only): the known chain plus an affine keypoint
  correction fitted on the same rollouts;
* the **true** model: the drawn offsets, links and lag (the ceiling, as the privileged expert).

λ-RBF also replans every step (``tirl_irl.closed_loop.Replanner``, acting from the measured joints, without
the lag's inversion) through the known, the one-rollout calibrated and the true model.

Each plan runs through its model's lag inversion (``calibration.commands_for``; none for the known model).
Recovered = (known - calibrated) / (known - true), in cm of final distance on Place and in points of success
on PegHole. Writes ``calibration.md``, ``calibration.json`` and ``calibration.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tirl_envs import LATEST_ENVS, demos, protocol, splits
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.tasks import task_for
from tirl_envs.version import provenance

COUNTS = (1, 2, 5)
REPLANNED = ("known", "calibrated-1", "true")


def run_env(env_id: str, goals_per_bin: int, epochs: int | None) -> dict:
    import gymnasium as gym
    import torch

    from tirl_irl import primitives
    from tirl_irl.calibration import Calibration, commands_for, fit_calibration, replay
    from tirl_irl.closed_loop import Replanner
    from tirl_irl.dynamics import KinematicModel
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.residual_model import fit_residual_model
    from tirl_irl.rules import settings_for

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    train = demos.collect(env_id, "c", 0)
    cost, _ = fit("lambda-rbf", train, settings_for("lambda-rbf", **({} if epochs is None else {"epochs": epochs})))
    dtype = next(cost.parameters()).dtype
    dmp = primitives.fit_primitive("dmp", train, primitives.select_settings("dmp", train)[0])
    task = task_for(env_id)

    def lam(goal, duration, cal):
        model = cal if hasattr(cal, "rollout") else KinematicModel(dtype=dtype, calibration=cal)
        return plan(cost, model, goal=goal[None], duration=duration, finish="goal-exact").joint_positions[0]

    planners = {"lambda-rbf": lam, "dmp": lambda goal, duration, cal: dmp.plan(goal, duration, calibration=cal)}

    def replanned(t, seed, cal):  # λ-RBF replanning every step through the model, from the measured joints
        model = cal if hasattr(cal, "rollout") or cal is None else KinematicModel(dtype=dtype, calibration=cal)
        policy = Replanner(cost, finish="goal-exact", model=model)
        return protocol.execute(env_id, t, policy=policy, env=env, seed=seed)

    tasks = splits.split_tasks(env_id, "model-mismatch", 0, goals_per_bin=goals_per_bin)
    env = gym.make(env_id)
    rows = []
    try:
        for i, t in enumerate(tasks):
            env.reset(seed=i, options={"perturbations": t.perturbations})
            truth = Calibration.from_perturbations(env.unwrapped.perturbations)
            rollouts = [replay(env, d, i, t.perturbations) for d in train[: max(COUNTS)]]
            models = {"known": None, "true": truth}
            fitted = {}
            for k in COUNTS:
                fitted[k] = fit_calibration(rollouts[:k], env.unwrapped.control_hz)
                models[f"calibrated-{k}"] = fitted[k]
            goal = task.desired_keypoints(t.goal_offset)
            row = {"duration": t.duration, "bin_cm": t.bin_cm}
            residual = {f"residual-{k}": fit_residual_model(rollouts[:k], 5.0, dtype=dtype) for k in COUNTS}
            for method, planner in planners.items():
                for name, cal in {**models, **(residual if method == "lambda-rbf" else {})}.items():
                    joints = planner(goal, t.duration, cal)
                    commands = joints if cal is None else commands_for(joints, cal, env.unwrapped.control_hz)
                    r = protocol.execute(env_id, t, commands, env=env, seed=i)
                    row[f"{method}/{name}"] = {"success": r.success, "final_cm": 100 * r.final_distance}
            for name in REPLANNED:
                r = replanned(t, i, models[name])
                row[f"lambda-rbf-replan/{name}"] = {"success": r.success, "final_cm": 100 * r.final_distance}
            row["fit_error"] = {
                str(k): {
                    "offset_deg": float(np.degrees(np.abs(c.joint_offset - truth.joint_offset).max())),
                    "link_mm": float(1000 * np.abs(c.link_change - truth.link_change).max()),
                    "lag_ms": float(1000 * (c.lag_s - truth.lag_s)),
                }
                for k, c in fitted.items()
            }
            rows.append(row)
    finally:
        env.close()
    kinds = ["calibrated", "residual"]
    names = [
        f"{m}/{n}"
        for m in planners
        for n in [
            "known",
            *[f"{c}-{k}" for c in kinds for k in COUNTS if m == "lambda-rbf" or c == "calibrated"],
            "true",
        ]
    ] + [f"lambda-rbf-replan/{n}" for n in REPLANNED]
    summary = {
        n: {
            "success_pct": 100 * float(np.mean([r[n]["success"] for r in rows])),
            "final_cm": float(np.mean([r[n]["final_cm"] for r in rows])),
        }
        for n in names
    }
    return {"env": env_id, "tasks": len(rows), "summary": summary, "rows": rows, "wall_s": time.perf_counter() - t0}


def recovered(result: dict, name: str) -> float:
    """The share of what the mismatch costs ``name``'s method with the known model that ``name`` wins back."""
    s, method = result["summary"], name.split("/")[0]
    key = "final_cm" if "Place" in result["env"] else "success_pct"
    lost = s[f"{method}/known"][key] - s[f"{method}/true"][key]
    return float("nan") if abs(lost) < 1e-12 else (s[f"{method}/known"][key] - s[name][key]) / lost


def to_markdown(results: list[dict], command: str) -> str:
    lines = [
        f"> Made by `{command}` on {time.strftime('%Y-%m-%d')}, commit {provenance()['git_commit']}.",
        "",
        "# Learned dynamics on the model-mismatch split: a grey-box calibration and a residual model",
        "",
        "λ-RBF (gn/tuned, context c, seed 0; goal-exact) and a joint-space DMP fitted to the same demos, open loop,",
        "PyBullet; each task on its own drawn arm (encoder offsets, changed links, a servo lag). Models: *known* (the",
        "description file's arm), *calibrated-k* (`tirl_irl.calibration`, fitted on k rollouts: training demos",
        "replayed on that arm), *residual-k* (`tirl_irl.residual_model`: the chain plus an affine keypoint",
        "correction, λ-RBF only), *true* (the drawn parameters: the ceiling). Recovered: the share of what the",
        "mismatch costs the method with the known model that the model wins back (cm on Place, points on PegHole).",
        "*lambda-rbf-replan*: λ-RBF goal-exact replanning every step through the model, acting from the measured",
        "joints (no lag inversion).",
        "",
        "| env | tasks | method | model | success % | final cm | recovered |",
        "|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for name, s in res["summary"].items():
            method, model = name.split("/")
            rec = "" if model in ("known", "true") else f"{100 * recovered(res, name):.0f}%"
            env = res["env"].replace("TIRL-", "").split("-v")[0]
            lines.append(
                f"| {env} | {res['tasks']} | {method} | {model} | {s['success_pct']:.1f} | {s['final_cm']:.2f} | {rec} |"
            )
    lines.append("")
    for res in results:
        errs = {k: np.median([r["fit_error"][str(k)]["offset_deg"] for r in res["rows"]]) for k in COUNTS}
        lags = {k: np.median([abs(r["fit_error"][str(k)]["lag_ms"]) for r in res["rows"]]) for k in COUNTS}
        lines.append(
            f"{res['env']}: median worst encoder-offset error "
            + ", ".join(f"k={k}: {errs[k]:.2f}°" for k in COUNTS)
            + "; median lag error "
            + ", ".join(f"k={k}: {lags[k]:.0f} ms" for k in COUNTS)
            + f"; {res['wall_s'] / 60:.1f} min."
        )
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(4.5 * len(results), 3.2))
    for ax, res in zip(np.atleast_1d(axes), results, strict=True):
        s = res["summary"]
        key, unit = ("final_cm", "final distance (cm)") if "Place" in res["env"] else ("success_pct", "success (%)")
        for c, method in enumerate(sorted({n.split("/")[0] for n in s} - {"lambda-rbf-replan"})):
            ax.plot(COUNTS, [s[f"{method}/calibrated-{k}"][key] for k in COUNTS], "o-", color=f"C{c}", label=method)
            if f"{method}/residual-1" in s:
                ax.plot(
                    COUNTS,
                    [s[f"{method}/residual-{k}"][key] for k in COUNTS],
                    "s-.",
                    color=f"C{c}",
                    label=f"{method}, residual",
                )
            ax.axhline(s[f"{method}/known"][key], color=f"C{c}", ls="--", lw=0.8)
            ax.axhline(s[f"{method}/true"][key], color=f"C{c}", ls=":", lw=0.8)
        ax.plot([], [], "k--", lw=0.8, label="known model")
        ax.plot([], [], "k:", lw=0.8, label="true model")
        ax.set(xlabel="calibration rollouts", ylabel=unit, title=res["env"], xticks=list(COUNTS))
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goals-per-bin", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=None, help="training epochs (default: the rule's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="docs/results")
    args = ap.parse_args(argv)
    from tirl_bench.pool import job_map

    envs = list(LATEST_ENVS)
    with job_map(args.workers) as map_:
        results = list(map_(run_env, envs, [args.goals_per_bin] * len(envs), [args.epochs] * len(envs)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "python -m benchmarks.calibration " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    atomic_write_bytes(out / "calibration.json", json.dumps({**provenance(), "results": results}, indent=1).encode())
    text = to_markdown(results, command.strip())
    atomic_write_bytes(out / "calibration.md", text.encode())
    plot(results, out / "calibration.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
