"""The README's GIFs: one learned cost executed at 2, 4 and 6 s side by side, and open loop against replanning
under a mid-motion speed change and a goal shift, rendered by the envs themselves (PyBullet).

    python -m benchmarks.videos --out docs/images     # place_speeds.gif, place_closed_loop.gif, and PegHole's

The cost is λ-RBF under gn/tuned trained on context c, seed 0 (``--epochs``, the quick preset's 1000 by
default). Frames are one per control step (200 ms, real time); an episode that has ended holds its last
frame. Written with Pillow, 160x120 per panel.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import gymnasium as gym
import numpy as np

import tirl_envs  # noqa: F401  (registers the envs)
from tirl_envs import demos
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.perturbations import GoalShift, SpeedChange
from tirl_envs.rollout import PlanFollower
from tirl_envs.tasks import task_for

NAMES = {"TIRL-Place-v0": "place", "TIRL-PegHole-v1": "peg_hole"}
PANEL = (160, 120)
CHANGES = [SpeedChange(at=0.4, duration=2.0), GoalShift(at=(0.3, 0.3), distance=(0.03, 0.03))]


def episode_frames(env_id: str, policy_for, duration: float, offset, perturbations=None, seed=0):
    """Rendered frames (one per control step) of one episode and its final info; ``policy_for(env)`` gives
    its policy."""
    env = gym.make(env_id, render_mode="rgb_array")
    try:
        options = {"duration": duration, "goal_offset": offset, "perturbations": perturbations}
        obs, info = env.reset(seed=seed, options=options)
        policy = policy_for(env)
        if hasattr(policy, "begin"):
            policy.begin(env, obs, info)
        frames, done = [env.render()], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            frames.append(env.render())
            done = terminated or truncated
        return frames, info
    finally:
        env.close()


def side_by_side(episodes: list[list[np.ndarray]], labels: list[str]) -> list:
    from PIL import Image, ImageDraw

    n = max(len(e) for e in episodes)
    out = []
    for t in range(n):
        canvas = Image.new("RGB", (PANEL[0] * len(episodes), PANEL[1]))
        for i, (frames, label) in enumerate(zip(episodes, labels)):
            panel = Image.fromarray(frames[min(t, len(frames) - 1)]).resize(PANEL)
            ImageDraw.Draw(panel).text((4, 4), f"{label}  {min(t, len(frames) - 1) * 0.2:.1f} s", fill=(0, 0, 0))
            canvas.paste(panel, (PANEL[0] * i, 0))
        out.append(canvas.quantize(colors=128))
    return out


def save_gif(frames, path: Path) -> int:
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=200, loop=0, optimize=True)
    atomic_write_bytes(path, buf.getvalue())
    return len(buf.getvalue())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/images", help="output directory (default %(default)s)")
    ap.add_argument("--epochs", type=int, default=1000, help="λ-RBF training epochs (default %(default)s)")
    ap.add_argument("--envs", default=",".join(NAMES), help="comma-separated env ids (default: both)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from tirl_irl.closed_loop import Replanner
    from tirl_irl.fit import fit
    from tirl_irl.plan import plan
    from tirl_irl.rules import settings_for

    for env_id in args.envs.split(","):
        cost, _ = fit("lambda-rbf", demos.collect(env_id, "c", 0), settings_for("lambda-rbf", epochs=args.epochs))
        offset = (0.02, -0.01)
        goal = task_for(env_id).desired_keypoints(offset)[None]

        def open_loop(duration):
            joints = plan(cost, goal=goal, duration=duration).joint_positions[0]
            return lambda env: PlanFollower(joints, env.unwrapped.max_delta)

        speeds = [episode_frames(env_id, open_loop(d), d, offset)[0] for d in (2.0, 4.0, 6.0)]
        size = save_gif(side_by_side(speeds, ["2 s", "4 s", "6 s"]), Path(args.out) / f"{NAMES[env_id]}_speeds.gif")
        print(f"wrote {Path(args.out) / (NAMES[env_id] + '_speeds.gif')} ({size // 1024} KiB)")
        pair = [
            episode_frames(env_id, open_loop(4.0), 4.0, offset, CHANGES),
            episode_frames(env_id, lambda env: Replanner(cost), 4.0, offset, CHANGES),
        ]
        path = Path(args.out) / f"{NAMES[env_id]}_closed_loop.gif"
        size = save_gif(side_by_side([frames for frames, _ in pair], ["open loop", "replanning"]), path)
        (_, blind), (_, closed) = pair
        print(
            f"wrote {path} ({size // 1024} KiB): speed change to a 2 s pace and a 3 cm goal shift; final distance "
            f"open loop {100 * blind['distance']:.2f} cm, replanning {100 * closed['distance']:.2f} cm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
