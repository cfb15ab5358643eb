"""Where a saved RL agent loses its grasp: its scored episodes, step by step.

    python -m benchmarks.studies.rl_grasp_loss.run <out>/agents/<agent>-s<seed> [more agent dirs] [--out docs/name]

For each agent (``tirl_bench.rl_agents``) and evaluation duration it replays the episodes ``tirl rl`` scored
(the same tasks and deterministic policy), and reports per episode: success, whether the grasp held, and at
the first step without it the step, the tip's height above its target (cm; negative: deeper) and its
horizontal distance from it, and the same at the end. Writes <out>.md when ``--out`` is given.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tirl_bench.rl_agents import load_agent
from tirl_bench.rl_score import scored_tasks
from tirl_envs.demos import atomic_write_bytes


def _tip_offset(obs: dict, target_tip: np.ndarray) -> tuple[float, float]:
    """(height above the target tip, horizontal distance from it), cm."""
    tip = obs["achieved_goal"].reshape(-1, 3)[-1].astype(np.float64)
    return 100 * float(tip[2] - target_tip[2]), 100 * float(np.linalg.norm(tip[:2] - target_tip[:2]))


def episodes(agent, duration: float, goals: int) -> list[dict]:
    """The agent's scored episodes at ``duration`` (``tirl_bench.rl_score.scored_tasks``), step by step."""
    tasks = scored_tasks(agent.env_id, duration, goals, agent.meta["seed"])
    env = agent.make_env()
    rows = []
    try:
        for task in tasks:
            obs, _ = env.reset(options={"duration": task.duration, "goal_offset": task.goal_offset})
            target_tip = env.unwrapped.task.desired_keypoints(task.goal_offset)[-1]
            lost, done, step, info = None, False, 0, {}
            while not done:
                obs, _, terminated, truncated, info = env.step(agent.predict(obs))
                step, done = step + 1, terminated or truncated
                if lost is None and not info["grasp_intact"]:
                    lost = (step, *_tip_offset(obs, target_tip))
            rows.append(
                {
                    "success": bool(info["is_success"]),
                    "held": bool(info["grasp_intact"]),
                    "horizon": env.unwrapped.horizon,
                    "lost": lost,
                    "end": _tip_offset(obs, target_tip),
                }
            )
    finally:
        env.close()
    return rows


def report(agent_dirs, durations, goals: int) -> str:
    lines = [
        "# Where the grasp is lost",
        "",
        "Each agent's scored episodes replayed (`python -m benchmarks.studies.rl_grasp_loss.run`). Tip: the held "
        "object's last keypoint, height above its target (cm, negative: deeper) / horizontal distance from "
        "it (cm).",
        "",
    ]
    for d in agent_dirs:
        agent = load_agent(d)
        lines += [
            f"**{Path(d).name}** ({agent.env_id})",
            "",
            "| duration | success | held | grasp lost at step / T | tip at the loss | tip at the end |",
            "|---|---|---|---|---|---|",
        ]
        for duration in durations:
            for r in episodes(agent, duration, goals):
                lost = "–" if r["lost"] is None else f"{r['lost'][0]} / {r['horizon']}"
                at = "–" if r["lost"] is None else f"{r['lost'][1]:+.2f} / {r['lost'][2]:.2f}"
                lines.append(
                    f"| {duration:.1f} s | {'yes' if r['success'] else 'no'} | "
                    f"{'yes' if r['held'] else 'no'} | {lost} | {at} | "
                    f"{r['end'][0]:+.2f} / {r['end'][1]:.2f} |"
                )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("agents", nargs="+", help="agent directories written by tirl rl (<out>/agents/...)")
    ap.add_argument("--durations", default="2,4,6", help="seconds, comma-separated (default %(default)s)")
    ap.add_argument("--goals", type=int, default=10, help="goals per duration, as tirl rl scored (default %(default)s)")
    ap.add_argument("--out", default=None, help="write <out>.md")
    args = ap.parse_args(argv)
    text = report(args.agents, [float(x) for x in args.durations.split(",")], args.goals)
    print(text)
    if args.out:
        atomic_write_bytes(Path(args.out + ".md"), text.encode())


if __name__ == "__main__":
    main()
