"""The README's task pictures: start, middle and end of an expert demo, rendered by the envs themselves.

python -m benchmarks.task_pictures --out docs     # place.png, peg_hole.png (PyBullet) and the same
                                                  # two in MuJoCo: place_mujoco.png, peg_hole_mujoco.png
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import gymnasium as gym
import numpy as np

import tirl_envs  # noqa: F401  (registers the envs)
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.expert import expert_plan
from tirl_envs.rollout import PlanFollower

FILES = {"TIRL-Place-v0": "place.png", "TIRL-PegHole-v1": "peg_hole.png"}


def frames(env_id: str, duration: float = 4.0, backend: str = "pybullet") -> list[np.ndarray]:
    env = gym.make(env_id, duration=duration, render_mode="rgb_array", backend=backend)
    try:
        obs, _ = env.reset()
        follow = PlanFollower(
            expert_plan(env_id, duration, backend=backend)[0], env.unwrapped.max_delta, backend=backend
        )
        horizon = env.unwrapped.horizon
        shots = [env.render()]
        for t in range(1, horizon + 1):
            obs, *_ = env.step(follow(obs))
            if t in (horizon // 2, horizon):
                shots.append(env.render())
        return shots
    finally:
        env.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/images", help="output directory (default %(default)s)")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for backend in ("pybullet", "mujoco"):
        for env_id, name in FILES.items():
            name = name if backend == "pybullet" else name.replace(".png", f"_{backend}.png")
            buf = io.BytesIO()
            plt.imsave(buf, np.concatenate(frames(env_id, backend=backend), axis=1), format="png")  # start|mid|end
            atomic_write_bytes(Path(args.out) / name, buf.getvalue())
            print(f"wrote {Path(args.out) / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
