"""Vectorised-env throughput: 2 envs in SB3's SubprocVecEnv, gymnasium's AsyncVectorEnv and our
HybridVecEnv (env 0 in this process, tirl_envs.vector; also with its opt-in spin_s) against 1 env.

    python -m benchmarks.perf_vec [--rounds 5] [--steps 300] [--spin-s 0.002]

Each round times every configuration once, interleaved, on random actions; construction and the first
reset are outside the timed region. Throughput is env steps per second summed over the envs; the speed-up is
the median over rounds of (2-env throughput / 1-env throughput) within the same round.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

ENV = "tirl_envs:TIRL-Place-v0"  # the module prefix lets subprocesses register the env


def _make(n: int, kind: str, spin_s: float):
    if kind == "single":
        return gym.make(ENV, duration=10.0)
    if kind == "sb3-subproc":
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import SubprocVecEnv

        return make_vec_env(
            ENV,
            n_envs=n,
            vec_env_cls=SubprocVecEnv,
            env_kwargs={"duration": 10.0},
            vec_env_kwargs={"start_method": "forkserver"},
        )
    if kind == "hybrid":
        from tirl_envs.vector import HybridVecEnv

        return HybridVecEnv([lambda: gym.make(ENV, duration=10.0)] * n)
    if kind == "hybrid-spin":
        from tirl_envs.vector import HybridVecEnv

        return HybridVecEnv([lambda: gym.make(ENV, duration=10.0)] * n, spin_s=spin_s)
    if kind == "gym-async":
        return gym.vector.AsyncVectorEnv([lambda: gym.make(ENV, duration=10.0)] * n, context="forkserver")
    raise ValueError(kind)


def _time(kind: str, n: int, steps: int, spin_s: float) -> float:
    """Env steps per second over ``steps`` vector steps (auto-reset inside)."""
    env = _make(n, kind, spin_s)
    rng = np.random.default_rng(0)
    try:
        if kind in ("sb3-subproc", "hybrid", "hybrid-spin"):
            env.reset()
            acts = rng.uniform(-0.05, 0.05, (steps, n, 7)).astype(np.float32)
            t0 = time.perf_counter()
            for a in acts:
                env.step(a)
        elif kind == "gym-async":
            env.reset(seed=0)
            acts = rng.uniform(-0.05, 0.05, (steps, n, 7)).astype(np.float32)
            t0 = time.perf_counter()
            for a in acts:
                env.step(a)
        else:
            env.reset(seed=0)
            acts = rng.uniform(-0.05, 0.05, (steps, 7)).astype(np.float32)
            t0 = time.perf_counter()
            for a in acts:
                _, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset()
        return steps * n / (time.perf_counter() - t0)
    finally:
        env.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=300, help="vector steps per timing")
    ap.add_argument("--spin-s", type=float, default=0.002, help="HybridVecEnv's spin_s for hybrid-spin")
    args = ap.parse_args(argv)
    configs = [("single", 1), ("sb3-subproc", 2), ("gym-async", 2), ("hybrid", 2), ("hybrid-spin", 2)]
    rates = {c: [] for c in configs}
    for _ in range(args.rounds):
        for kind, n in configs:
            rates[kind, n].append(_time(kind, n, args.steps, args.spin_s))
    base = rates["single", 1]
    print(f"{'config':16} {'envs':>4} {'env steps/s (median)':>21} {'speed-up vs 1 env (median)':>27}")
    for (kind, n), r in rates.items():
        ratio = statistics.median(x / b for x, b in zip(r, base))
        print(f"{kind:16} {n:4d} {statistics.median(r):21.1f} {ratio:27.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
