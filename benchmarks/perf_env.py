"""env.step throughput next to raw p.stepSimulation of the same scene, in one run.

    python -m benchmarks.perf_env [--episodes 6]

Both loops run on the same env instance and scene, with the same joint targets: the env loop calls
``env.step``; the raw loop sets the same targets with ``p.setJointMotorControlArray`` and calls
``p.stepSimulation`` the same number of times. Resets are outside both timed regions. The overhead
is everything the env adds: observation, keypoints, grasp check, success terms, argument checks.
"""
from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import pybullet as p

import tirl_envs  # noqa: F401


def measure(env_id: str, episodes: int) -> dict:
    env = gym.make(env_id, duration=10.0)
    base = env.unwrapped
    client, robot_id = base._backend._client, base._backend.robot_id
    T, n_sub = base.horizon, base.substeps
    actions = np.random.default_rng(0).uniform(-0.02, 0.02, (T, 7))
    t_env = t_raw = 0.0
    for _ in range(episodes):  # resets are outside the timed regions
        env.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        t_env += time.perf_counter() - t0
        env.reset(seed=0)
        # Raw: the same motion commanded straight through pybullet, no env code at all.
        targets = np.cumsum(actions, axis=0) + tirl_envs.robot.START_Q
        t0 = time.perf_counter()
        for q in targets:
            p.setJointMotorControlArray(robot_id, list(range(7)), p.POSITION_CONTROL, targetPositions=q,
                                        forces=[300.0] * 7, physicsClientId=client)
            for _ in range(n_sub):
                p.stepSimulation(physicsClientId=client)
        t_raw += time.perf_counter() - t0
    env.close()
    steps = episodes * T
    return {"env_id": env_id, "control_steps_per_s": steps / t_env, "substeps_per_s_env": steps * n_sub / t_env,
            "substeps_per_s_raw": steps * n_sub / t_raw, "overhead_pct": 100 * (t_env / t_raw - 1)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=6, help="episodes of 50 control steps each")
    args = ap.parse_args(argv)
    print(f"{'env':18} {'ctrl steps/s':>12} {'substeps/s (env)':>17} {'substeps/s (raw)':>17} {'overhead':>9}")
    for env_id in sorted(tirl_envs.ENVS):
        r = measure(env_id, args.episodes)
        print(f"{env_id:18} {r['control_steps_per_s']:12.1f} {r['substeps_per_s_env']:17.0f} "
              f"{r['substeps_per_s_raw']:17.0f} {r['overhead_pct']:8.1f}%")


if __name__ == "__main__":
    main()
