"""Does a SAC residual on the λ-RBF plan, trained under perturbations, beat the plan and replanning?

    python -m benchmarks.studies.rl_residual_perturbed.run [--timesteps 20000] [--env TIRL-Place-v0]

λ-RBF (gn/tuned, 1000 epochs, context c, seed 0); SAC acts as a residual on the cost's plan (``PlanResidual``,
scale 0.25, the commanded duration observed), rewarded by the env's dense-grasp reward shaped with the
learned cost (the README's RL recipe). Training episodes: 2-6 s, goals within 1 cm (``RandomTaskReset``), each
under one of goal-shift, speed-change, noise or none (``Perturbed(one_of=True)``). Scored with the
open-loop plan and ``Replanner`` on the quick preset's 18 test tasks under each perturbation and none
(task i's drawn from seed i). Writes ``results/scores.md`` beside this file.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

PERTURBATIONS = ("goal-shift", "speed-change", "noise")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timesteps", type=int, default=20000)
    ap.add_argument("--env", default="TIRL-Place-v0")
    args = ap.parse_args(argv)
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    from tirl_envs import demos, protocol
    from tirl_envs.demos import atomic_write_bytes
    from tirl_envs.tasks import task_for
    from tirl_envs.wrappers import ObserveDuration, Perturbed, RandomTaskReset
    from tirl_irl.closed_loop import Replanner
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.residual import PlanResidual
    from tirl_irl.rewards import LearnedCostReward, potential_scale_from_demos
    from tirl_irl.rules import settings_for

    t0 = time.perf_counter()
    train = demos.collect(args.env, "c", 0)
    cost, _ = fit("lambda-rbf", train, settings_for("lambda-rbf", epochs=1000))
    scale = potential_scale_from_demos(cost, train)

    def residual_env(perturbed):
        env = gym.make(args.env, reward_type="dense-grasp")
        env = RandomTaskReset(Perturbed(env, PERTURBATIONS, one_of=True)) if perturbed else env
        env = LearnedCostReward(env, cost, mode="potential", potential_scale=scale)
        return ObserveDuration(PlanResidual(env, cost))

    env = residual_env(True)
    agent = SAC("MultiInputPolicy", env, learning_starts=500, seed=0).learn(args.timesteps)
    t_train = time.perf_counter() - t0
    tasks = protocol.test_tasks(args.env, 0, durations=(2.0, 4.0, 6.0), goals_per_bin=2)
    score_env = residual_env(False)
    plain = gym.make(args.env)
    rows, success = [], {}
    residual_size = {c: [] for c in ("none", *PERTURBATIONS)}
    for condition in ("none", *PERTURBATIONS):
        pert = None if condition == "none" else [condition]
        out = {"open loop": [], "replanning": [], "SAC residual": []}
        for i, task in enumerate(tasks):
            kw = {"perturbations": pert, "seed": i} if pert else {}
            goal = task_for(args.env).desired_keypoints(task.goal_offset)[None]
            joints = plan(cost, goal=goal, duration=task.duration).joint_positions[0]
            out["open loop"].append(protocol.execute(args.env, task, joints, env=plain, **kw))
            out["replanning"].append(protocol.execute(args.env, task, policy=Replanner(cost), env=plain, **kw))
            options = {"duration": task.duration, "goal_offset": task.goal_offset, "perturbations": pert}
            obs, info = score_env.reset(seed=i, options=options)
            done = False
            while not done:
                action = agent.predict(obs, deterministic=True)[0]
                residual_size[condition].append(float(np.abs(action).mean()))
                obs, _, terminated, truncated, info = score_env.step(action)
                done = terminated or truncated
            out["SAC residual"].append(info)
        for name, results in out.items():
            dist = [r["distance"] if isinstance(r, dict) else r.final_distance for r in results]
            succ = [r["is_success"] if isinstance(r, dict) else r.success for r in results]
            success[condition, name] = 100 * np.mean(succ)
            rows.append(f"| {condition} | {name} | {100 * np.mean(dist):.2f} | {100 * np.mean(succ):.1f} |")
    text = "\n".join(
        [
            f"# SAC residual under perturbations: {args.env}, {args.timesteps} steps "
            f"({t_train:.0f} s training, {time.perf_counter() - t0:.0f} s in all)",
            "",
            "| perturbation | controller | final distance cm | success % |",
            "|---|---|---|---|",
            *rows,
            "",
            "The residual's mean |action| (a fraction of its 0.25 x joint-speed range; 0 follows the plan): "
            + ", ".join(f"{c} {np.mean(v):.3f}" for c, v in residual_size.items()),
            "",
        ]
    )
    out_dir = Path(__file__).parent / "results"
    _figure(success, out_dir / f"success_{args.env.split('-')[1].lower()}.png", args.env)
    atomic_write_bytes(out_dir / f"scores_{args.env.split('-')[1].lower()}.md", text.encode())
    print(text)
    return 0


def _figure(success: dict, path: Path, env_id: str) -> None:
    """Success per perturbation for each controller, as grouped bars."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tirl_envs.demos import atomic_write_bytes

    conditions = list(dict.fromkeys(c for c, _ in success))
    names = list(dict.fromkeys(n for _, n in success))
    fig, ax = plt.subplots(figsize=(6, 3))
    for k, name in enumerate(names):
        x = np.arange(len(conditions)) + (k - 1) * 0.27
        ax.bar(x, [success[c, name] for c in conditions], width=0.27, label=name)
    ax.set_xticks(np.arange(len(conditions)), conditions)
    ax.set_ylabel("success %")
    ax.set_title(f"{env_id}: 18 test tasks per perturbation")
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


if __name__ == "__main__":
    raise SystemExit(main())
