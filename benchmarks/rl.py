"""RL with learned rewards: does a lambda-cost reward let one agent work at several speeds?

    tirl rl [--preset quick|full] [--env TIRL-Place-v0] [--algo sac|ppo] [--out results/rl-quick]

Three agents are trained with Stable-Baselines3 on episodes of random duration (2-6 s) and goals within
1 cm of the centre: one on the env's own dense reward (-distance), one on a learned ``lambda-rbf`` reward
and one on a learned ``rbf`` reward (both costs trained by bi-level IRL on context-c demos of the same
seed). Each agent is then scored on the env's *true* success and final distance at 2, 4 and 6 s.
Writes results.md / results.json, learning_curves.png and TensorBoard logs.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from tirl_envs import check_env_id, protocol
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.wrappers import RandomTaskReset

REWARDS = ("env", "lambda-rbf", "rbf")


@dataclass(frozen=True)
class RLPreset:
    name: str
    env: str = "TIRL-Place-v0"
    algo: str = "sac"
    timesteps: int = 3000
    cost_epochs: int | None = 300
    eval_durations: tuple[float, ...] = (2.0, 4.0, 6.0)
    eval_goals: int = 5  # per duration, from the protocol's 1 cm bin
    seed: int = 0

    def validate(self) -> "RLPreset":
        check_env_id(self.env)
        if self.algo not in ("sac", "ppo"):
            raise ValueError(f"algo must be 'sac' or 'ppo', got {self.algo!r}")
        if self.timesteps < 1 or self.eval_goals < 1:
            raise ValueError("timesteps and eval_goals must be >= 1")
        return self


RL_PRESETS = {
    "quick": RLPreset(name="quick"),  # a smoke run of a few thousand steps
    "full": RLPreset(name="full", timesteps=60000, cost_epochs=None, eval_goals=10),
}


def make_env(preset: RLPreset, reward: str, cost, seed: int):
    from stable_baselines3.common.monitor import Monitor
    from tirl_irl.rewards import LearnedCostReward
    env = RandomTaskReset(gym.make(preset.env), durations=(2.0, 6.0), goal_radius=0.01)
    if reward != "env":
        env = LearnedCostReward(env, cost)
    env = Monitor(env, info_keywords=("is_success", "distance"))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def make_agent(preset: RLPreset, env, logdir: Path):
    from stable_baselines3 import PPO, SAC
    common = {"seed": preset.seed, "device": "cpu", "verbose": 0, "tensorboard_log": str(logdir)}
    if preset.algo == "sac":
        return SAC("MultiInputPolicy", env, learning_starts=min(500, preset.timesteps // 2), **common)
    return PPO("MultiInputPolicy", env, n_steps=512, batch_size=64, **common)


def evaluate_agent(preset: RLPreset, model) -> dict:
    """True success and final distance of the deterministic policy at each evaluation duration."""
    env = gym.make(preset.env)
    out = {}
    try:
        for d in preset.eval_durations:
            tasks = protocol.test_tasks(preset.env, seed=preset.seed + 100, durations=[d], bins_cm=[1.0],
                                        goals_per_bin=preset.eval_goals)
            res = [protocol.execute(preset.env, t, policy=lambda o: model.predict(o, deterministic=True)[0], env=env)
                   for t in tasks]
            out[f"{d:g}"] = {"success_rate": float(np.mean([r.success for r in res])),
                             "final_distance_cm": 100 * float(np.mean([r.final_distance for r in res])),
                             "speed_error_cm2": 1e4 * float(np.mean([r.speed_error for r in res]))}
    finally:
        env.close()
    return out


def run(preset: RLPreset, out: Path, *, progress: bool = True) -> dict:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    from tirl_envs import demos
    from tirl_irl.fit import fit

    class Progress(BaseCallback):
        def __init__(self, bar):
            super().__init__()
            self.bar, self.curve = bar, []

        def _on_step(self) -> bool:
            self.bar.update(1)
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    self.curve.append((self.num_timesteps, 100 * float(info["distance"]), float(info["is_success"])))
            return True

    preset = preset.validate()
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(preset.seed)
    train = demos.collect(preset.env, "c", preset.seed)
    learned = {name: fit(name, train, epochs=preset.cost_epochs, seed=preset.seed)[0] for name in ("lambda-rbf", "rbf")}
    results = {"preset": asdict(preset), "rewards": {}}
    for reward in REWARDS:
        t0 = time.perf_counter()
        env = make_env(preset, reward, learned.get(reward), preset.seed)
        model = make_agent(preset, env, out / "tensorboard")
        with tqdm(total=preset.timesteps, desc=f"{preset.algo} on {reward} reward", disable=not progress,
                  mininterval=1.0) as bar:
            cb = Progress(bar)
            model.learn(preset.timesteps, callback=cb, tb_log_name=reward)
        t_train = time.perf_counter() - t0
        results["rewards"][reward] = {"eval": evaluate_agent(preset, model), "learning_curve": cb.curve,
                                      "train_wall_s": t_train, "eval_wall_s": time.perf_counter() - t0 - t_train}
        env.close()
    atomic_write_bytes(out / "results.json", json.dumps(results, indent=1).encode())
    atomic_write_bytes(out / "results.md", to_markdown(results).encode())
    plot_curves(results, out / "learning_curves.png")
    return results


def to_markdown(results: dict) -> str:
    p = results["preset"]
    durs = p["eval_durations"]
    L = [f"# RL on learned rewards: {p['algo'].upper()} on {p['env']}, {p['timesteps']} steps, seed {p['seed']}", "",
         "Trained on random durations 2-6 s; scored on the env's true success / final distance "
         f"({p['eval_goals']} goals in the 1 cm bin per duration).", "",
         "| reward | " + " | ".join(f"{d:g} s success | {d:g} s dist cm" for d in durs) + " | train wall s |",
         "|---|" + "---|---|" * len(durs) + "---|"]
    for reward, r in results["rewards"].items():
        cells = []
        for d in durs:
            e = r["eval"][f"{d:g}"]
            cells.append(f"{100 * e['success_rate']:.0f}% | {e['final_distance_cm']:.2f}")
        L.append(f"| {reward} | " + " | ".join(cells) + f" | {r['train_wall_s']:.0f} |")
    return "\n".join(L) + "\n"


def plot_curves(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for reward, r in results["rewards"].items():
        c = np.array(r["learning_curve"])
        if len(c):
            k = max(1, len(c) // 20)
            smooth = np.convolve(c[:, 1], np.ones(k) / k, mode="valid")
            ax.plot(c[k - 1:, 0], smooth, label=f"{reward} reward")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("true final distance (cm), training episodes")
    ax.set_yscale("log")
    ax.legend()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(args) -> int:
    if args.preset not in RL_PRESETS:
        raise ValueError(f"unknown preset {args.preset!r}; known: {', '.join(RL_PRESETS)}")
    p = RL_PRESETS[args.preset]
    changes = {k: v for k, v in {"env": args.env, "algo": args.algo, "timesteps": args.timesteps,
                                 "seed": args.seed}.items() if v is not None}
    p = replace(p, **changes).validate()
    out = Path(args.out or f"results/rl-{p.name}")
    run(p, out, progress=not args.no_progress)
    print((out / "results.md").read_text())
    return 0
