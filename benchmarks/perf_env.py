"""env.step throughput next to the raw engine stepping the same scene, per backend, and robosuite's own IIWA Lift.

    python -m benchmarks.perf_env [--rounds 15]

For each env and backend, one env instance runs the same actions two ways, interleaved round by round:
``env.step``, and a raw loop that sets the same joint targets and steps the engine the same number of substeps
(PyBullet: ``setJointMotorControlArray`` + ``stepSimulation``; MuJoCo: ``data.ctrl`` + ``mj_step``). Resets are
outside the timed regions. The overhead is everything the env adds (observation, keypoints, grasp check,
success terms, argument checks). robosuite's Lift (IIWA, no cameras, 20 Hz OSC control, its default) runs in
the same rounds; every figure is a median over rounds, and the speeds are compared in simulated seconds per
wall-clock second, since the control rates differ. Run with one torch thread on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import tirl_envs
from tirl_envs import robot

STEPS = 50  # control steps per round (10 s at 5 Hz)


def _raw_pybullet(base, targets) -> float:
    import pybullet as p

    b = base._backend
    t0 = time.perf_counter()
    for q in targets:
        p.setJointMotorControlArray(
            b.robot_id,
            list(range(7)),
            p.POSITION_CONTROL,
            targetPositions=q,
            forces=[b.compliance.joint_max_force] * 7,
            positionGains=[b.compliance.joint_position_gain] * 7,
            physicsClientId=b._client,
        )
        for _ in range(base.substeps):
            p.stepSimulation(physicsClientId=b._client)
    return time.perf_counter() - t0


def _raw_mujoco(base, targets) -> float:
    import mujoco

    from tirl_envs.backends.mujoco_backend import SUBSTEPS_PER_TICK

    b = base._backend
    n = base.substeps * SUBSTEPS_PER_TICK
    t0 = time.perf_counter()
    for q in targets:
        b.data.ctrl[b._arm_act] = q
        mujoco.mj_step(b.model, b.data, nstep=n)
    return time.perf_counter() - t0


def _robosuite_lift():
    import robosuite as suite

    env = suite.make(
        "Lift",
        robots="IIWA",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
        horizon=10_000,
    )
    env.reset()
    return env


def _time_robosuite(env, steps: int) -> float:
    """Simulated seconds per wall second over ``steps`` control steps of small random actions."""
    env.reset()
    low, high = env.action_spec
    actions = np.random.default_rng(0).uniform(low, high, (steps, len(low))) * 0.1
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps / env.control_freq / (time.perf_counter() - t0)


def measure(rounds: int, lift: bool = True) -> dict:
    envs = {
        (env_id, be): gym.make(env_id, duration=STEPS / robot.CONTROL_HZ, backend=be)
        for env_id in sorted(tirl_envs.ENVS)
        for be in robot.BACKENDS
    }
    rs = _robosuite_lift() if lift else None
    actions = np.random.default_rng(0).uniform(-0.02, 0.02, (STEPS, 7))
    t_env = {k: [] for k in envs}
    t_raw = {k: [] for k in envs}
    lift_speed = []
    for _ in range(rounds):
        for (env_id, be), env in envs.items():
            base = env.unwrapped
            env.reset(seed=0)
            t0 = time.perf_counter()
            for a in actions:
                env.step(a)
            t_env[env_id, be].append(time.perf_counter() - t0)
            env.reset(seed=0)
            targets = np.cumsum(actions, axis=0) + base.arm.start_q
            t_raw[env_id, be].append((_raw_mujoco if be == "mujoco" else _raw_pybullet)(base, targets))
        if rs is not None:
            lift_speed.append(_time_robosuite(rs, 200))
    for env in envs.values():
        env.close()
    sim_s = STEPS / robot.CONTROL_HZ
    out = {"robosuite_lift_sim_s_per_s": statistics.median(lift_speed) if lift_speed else None, "envs": {}}
    for k in envs:
        ratios = [e / r for e, r in zip(t_env[k], t_raw[k])]
        out["envs"][f"{k[0]} {k[1]}"] = {
            "control_steps_per_s": STEPS / statistics.median(t_env[k]),
            "sim_s_per_s": sim_s / statistics.median(t_env[k]),
            "raw_sim_s_per_s": sim_s / statistics.median(t_raw[k]),
            "overhead_pct": 100 * (statistics.median(ratios) - 1),
        }
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds of 50 control steps per env")
    ap.add_argument("--no-lift", action="store_true", help="skip robosuite's Lift")
    args = ap.parse_args(argv)
    r = measure(args.rounds, lift=not args.no_lift)
    lift = r["robosuite_lift_sim_s_per_s"]
    print(
        f"{'env backend':26} {'ctrl steps/s':>12} {'sim s / s':>10} {'raw sim s / s':>14} {'overhead':>9} {'x Lift':>7}"
    )
    for name, v in r["envs"].items():
        x = f"{v['sim_s_per_s'] / lift:7.1f}" if lift else "      –"
        print(
            f"{name:26} {v['control_steps_per_s']:12.1f} {v['sim_s_per_s']:10.1f} {v['raw_sim_s_per_s']:14.1f} "
            f"{v['overhead_pct']:8.1f}% {x}"
        )
    if lift:
        print(f"robosuite Lift (IIWA, 20 Hz OSC, no cameras): {lift:.1f} simulated s per wall s")
        print("targets (MuJoCo env): >= 5x Lift, <= 10% overhead over raw mj_step")


if __name__ == "__main__":
    main()
