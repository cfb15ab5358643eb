"""Probe the residual SAC agent's exploration settings on training episodes (ours).

    python -m benchmarks.studies.rl_residual_probe.run [--env TIRL-PegHole-v0] [--timesteps 10000] [--out DIR]

Trains ``lambda-rbf/potential+plan`` with the full RL preset's settings, once per (initial std, critic
burn-in) pair, and prints SB3's training success (the last 100 training episodes) at the end of every
2k-step block beside the last policy's score. Settings are chosen on the training numbers only.
See results/rl_residual_probe.md beside this script.
"""

from __future__ import annotations

import argparse
import glob
import json
from dataclasses import replace
from pathlib import Path

from tirl_bench.pool import process_pool

SETTINGS = ((None, 0), (0.1, 0), (None, 2000), (0.1, 2000))  # (residual_init_std, critic_burn_in)


def probe(env: str, timesteps: int, std, burn_in: int, out: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from tirl_bench.rl import RL_PRESETS, train_agent

    preset = replace(
        RL_PRESETS["full"],
        env=env,
        timesteps=timesteps,
        eval_every=10**9,
        residual_init_std=std,
        critic_burn_in=burn_in,
    ).validate()
    out.mkdir(parents=True, exist_ok=True)
    r = train_agent(preset, "lambda-rbf/potential+plan", 0, out)
    ea = EventAccumulator(glob.glob(str(out / "tensorboard" / "*"))[0])
    ea.Reload()
    blocks: dict[int, float] = {}
    for e in ea.Scalars("rollout/success_rate"):
        blocks[(e.step // 2000 + 1) * 2000] = float(e.value)
    last = r["last_policy"] or r["eval"]
    return {
        "init_std": std,
        "critic_burn_in": burn_in,
        "training_success_by_block": blocks,
        "last_policy_held": {k: v["success_with_grasp_rate"] for k, v in last.items()},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="TIRL-PegHole-v0")
    ap.add_argument("--timesteps", type=int, default=10000)
    ap.add_argument("--out", default="results/rl-residual-probe")
    args = ap.parse_args(argv)
    out = Path(args.out)
    with process_pool(2) as pool:
        rows = list(
            pool.map(probe, *zip(*[(args.env, args.timesteps, s, b, out / f"std{s}_burn{b}") for s, b in SETTINGS]))
        )
    for row in rows:
        print(json.dumps(row))
    (out / "probe.json").write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
