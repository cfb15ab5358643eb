"""RL with learned rewards: can one agent work at any commanded speed?

    tirl rl [--preset quick|full] [--env TIRL-Place-v0] [--algo sac|ppo] [--mode potential] [--workers 2]
            [--seeds 0,1,2] [--agents NAME,...]

One agent per reward (and seed) is trained with Stable-Baselines3 on episodes of random duration (2-6 s) and
goals within 1 cm. The policy also sees the commanded duration (``tirl_envs.wrappers.ObserveDuration``).
Rewards:

* ``env``: the env's own reward of ``env_reward_type`` (``dense-grasp``: −distance, −1 while the grasp is
  lost, +1 on success);
* ``env/<reward_type>``: the env's own reward of another type; ``env/staged`` is the engineered baseline, a
  hand-designed reward that tells the agent the strategy (``tirl_envs.envs.base.staged_reward``);
* ``<cost>/<mode>``: a cost learned by bi-level IRL (gn/tuned) from the context-c demos of the same seed,
  as a reward in ``mode`` (``tirl_irl.rewards.REWARD_MODES``). ``potential`` (the default) shapes the env
  reward with Φ = −scale·C, the scale giving Φ a unit range on the training demos;
* ``gail``: an adversarial-imitation reward from the same demos (``tirl_irl.gail``), its discriminator
  updated from the agent's replay buffer every ``gail_every`` steps;
* a ``+plan`` suffix (``<cost>/<mode>+plan``, or ``residual=True`` for every cost) or ``env+plan:<cost>``:
  the agent acts as a residual on the cost's own plan for the episode (``tirl_irl.residual.PlanResidual``),
  rewarded as before the suffix. Residual agents start at the plan (``warm_start``: the actor's mean
  layer is zeroed);
* a ``+bc`` suffix on an agent from scratch (``env+bc``, ours): the training demos are replayed into SAC's
  buffer and the actor is first fitted to them by behaviour cloning (``rl_demos.clone_demos``), then SAC
  continues on the agent's reward;
* a ``+bcq`` suffix (``env+bcq``, ours): as ``+bc``, and the cloning stays in the actor's loss during SAC as a
  Q-filtered term (``rl_demos.keep_demo_bc``; weight ``bc_alpha``), so SAC improves on the demos only where
  its critic rates its own action above the demo's;
* a ``+rlpd`` suffix (``env+rlpd``, ours after Ball et al. 2023): the training demos are replayed into SAC's
  buffer once and every batch draws ``demo_fraction`` of its transitions from them (RLPD's symmetric sampling,
  ``rl_demos.mix_demos_into_batches``), with a LayerNorm in the critics (``rl_demos.layer_norm_critics``);
  the actor starts from scratch.

SAC's entropy coefficient is auto-tuned from 0.1 rather than SB3's 1.0: from 1.0 the exploration noise
swamped the residual's corrections (training success of the λ-rbf residual fell from 25% to 5% before
recovering; from 0.1 it rose to 80% by 5k steps). That choice was made on training episodes' success.
The presets end training episodes as terminated at the horizon (``end_at_horizon``): the policy sees the
phase, so the state at the horizon is terminal, and bootstrapping past it (the env truncates) made PegHole's
training success collapse; that choice was made on training episodes' success too.

Every agent is scored the same way, on the env's *true* success, final distance and speed error (executed
keypoints against the expert's at that duration) at 2, 4 and 6 s, and evaluated during training for the
learning curves (on other goals). Writes results.md / results.json (``{"rewards": {NAME: {"2.0": {...}}}}``),
learning_curves.png, TensorBoard logs and each scored policy under agents/ (``tirl_bench.rl_agents``: weights
and JSON, loaded without unpickling), with its result beside it: rerunning into the same directory reuses the
agents already finished with the same config, so a killed run resumes. Agents run in parallel processes, one
torch thread each.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, replace
from functools import lru_cache
from pathlib import Path

import gymnasium as gym
import numpy as np

from tirl_bench.pool import process_pool
from tirl_bench.rl_agents import agent_dirname, policy_kwargs, save_agent
from tirl_bench.rl_demos import (
    add_demos_to_replay,
    clone_demos,
    keep_demo_bc,
    layer_norm_critics,
    mix_demos_into_batches,
)
from tirl_bench.rl_presets import (  # noqa: F401
    RL_PRESETS,
    RLPreset,
    checkpoint_cost_name,
    checkpoint_meta,
    clones_demos,
    parse_agent,
    replays_demos,
)
from tirl_bench.rl_report import mean_over_seeds, plot_curves, to_markdown
from tirl_bench.rl_score import BestPolicy, ZeroResidual, evaluate_agent
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.version import provenance
from tirl_envs.wrappers import EndAtHorizon, EndOnGraspLoss, ObserveDuration, RandomTaskReset


def make_env(preset: RLPreset, reward: str, learned, seed: int, plan_cost=None, potential_scale: float = 1.0):
    """The training env: random task, the reward (``learned``: a cost, or a GAIL discriminator), the
    commanded duration observed, SB3's Monitor."""
    from stable_baselines3.common.monitor import Monitor

    from tirl_irl.gail import GAILReward
    from tirl_irl.residual import PlanResidual
    from tirl_irl.rewards import LearnedCostReward

    kind, _, mode, _ = parse_agent(reward)
    reward_type = mode if kind == "env" and mode else preset.env_reward_type
    env = RandomTaskReset(gym.make(preset.env, reward_type=reward_type), durations=(2.0, 6.0), goal_radius=0.01)
    if kind == "gail":
        env = GAILReward(env, learned)
    elif kind == "cost":
        env = LearnedCostReward(env, learned, mode=mode, potential_scale=potential_scale)
    if plan_cost is not None:
        env = PlanResidual(env, plan_cost, scale=preset.residual_scale)
    if preset.end_on_grasp_loss:
        env = EndOnGraspLoss(env)
    if preset.end_at_horizon:
        env = EndAtHorizon(env)
    env = Monitor(ObserveDuration(env), info_keywords=("is_success", "distance"))
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def make_agent(preset: RLPreset, env, logdir: Path, seed: int, residual: bool = False, cloned: bool = False):
    """SB3's agent; a residual one (``warm_start``) has its actor's mean layer zeroed, so its deterministic
    policy starts as the plan (a = 0) and learns corrections from there. A residual or a ``cloned`` one (its
    actor fitted to the demos before SAC, ``clone_demos``) starts from a policy worth keeping, so it also gets
    ``residual_init_std`` and ``critic_burn_in``."""
    import torch
    from stable_baselines3 import PPO

    common = {
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": None if logdir is None else str(logdir),
        "policy_kwargs": policy_kwargs(preset.features),
    }
    if preset.algo == "sac":
        starts = min(1000, preset.timesteps // 2)
        warm = residual or cloned
        burn_in = starts + preset.critic_burn_in if warm else 0
        model = _burn_in_sac()(
            "MultiInputPolicy",
            env,
            learning_starts=starts,
            ent_coef=preset.ent_coef,
            critic_only_until=burn_in,
            **common,
        )
        mean = model.actor.mu
        if warm and preset.residual_init_std is not None:
            with torch.no_grad():
                model.actor.log_std.weight.zero_()
                model.actor.log_std.bias.fill_(float(np.log(preset.residual_init_std)))
    else:
        # rollouts of 512 steps in mini-batches of 64; a smaller budget is one rollout and one batch (SB3
        # collects whole rollouts, so 512 would overrun it)
        n_steps = max(2, min(512, preset.timesteps))
        model = PPO("MultiInputPolicy", env, n_steps=n_steps, batch_size=64 if n_steps == 512 else n_steps, **common)
        mean = model.policy.action_net
    if residual and preset.warm_start:
        with torch.no_grad():
            mean.weight.zero_()
            mean.bias.zero_()
    return model


@lru_cache(maxsize=None)
def _burn_in_sac():
    """(One class per process.) SB3's SAC whose actor and entropy coefficient stay fixed (learning rate 0) until ``critic_only_until``
    env steps: SAC reapplies its learning rates at every ``train`` call, so this is where to hold them."""
    from stable_baselines3 import SAC

    class BurnInSAC(SAC):
        def __init__(self, *args, critic_only_until: int = 0, **kwargs):
            self.critic_only_until = int(critic_only_until)
            super().__init__(*args, **kwargs)

        def _update_learning_rate(self, optimizers) -> None:
            super()._update_learning_rate(optimizers)
            if self.num_timesteps < self.critic_only_until:
                for opt in (self.actor.optimizer, self.ent_coef_optimizer):
                    for group in [] if opt is None else opt.param_groups:
                        group["lr"] = 0.0

    return BurnInSAC


def train_agent(preset: RLPreset, reward: str, seed: int, out: Path) -> dict:
    """One agent: train (with periodic true-success evaluations), then score. Runs in its own process."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from tirl_envs import demos
    from tirl_irl.gail import Discriminator

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    kind, reward_cost, _, plan_name = parse_agent(reward)
    cloned, rlpd = clones_demos(reward), reward.endswith("+rlpd")
    train_demos = demos.collect(preset.env, "c", seed) if kind != "env" or plan_name or replays_demos(reward) else None
    fitted = {
        c: _trained_cost(preset, c, train_demos, seed) for c in dict.fromkeys(x for x in (reward_cost, plan_name) if x)
    }
    learned = Discriminator(train_demos, seed=seed) if kind == "gail" else fitted.get(reward_cost)
    plan_cost = fitted.get(plan_name)
    scale = preset.potential_scale
    if scale is None and kind == "cost":
        from tirl_irl.rewards import potential_scale_from_demos

        scale = potential_scale_from_demos(learned, train_demos)

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.points = []
            self.best = BestPolicy(
                preset.best_window, durations=preset.eval_durations, control_hz=env.unwrapped.control_hz
            )

        def _on_step(self) -> bool:
            self.best.update(self.model.policy, self.locals["infos"], self.locals["dones"], self.num_timesteps)
            if kind == "gail" and self.num_timesteps % preset.gail_every == 0 and self.model.replay_buffer.size() >= 64:
                update_discriminator(learned, self.model, preset.gail_steps)
            if self.num_timesteps % preset.eval_every == 0:
                self._evaluate()
            return True

        def _on_training_start(self) -> None:
            self._evaluate()  # the curve starts at step 0: the plan itself for a warm-started residual

        def _evaluate(self) -> None:
            e = evaluate_agent(
                preset.env,
                self.model,
                preset.eval_durations,
                preset.curve_goals,
                seed + 7,
                plan_cost,
                preset.residual_scale,
            )
            self.points.append({"steps": self.num_timesteps, **{d: v["success_rate"] for d, v in e.items()}})

    t0 = time.perf_counter()
    plan_alone = (
        None
        if plan_cost is None
        else evaluate_agent(  # a = 0: the floor a residual starts from
            preset.env, ZeroResidual(), preset.eval_durations, preset.eval_goals, seed, plan_cost, preset.residual_scale
        )
    )
    env = make_env(preset, reward, learned, seed, plan_cost, potential_scale=scale or 1.0)
    model = make_agent(preset, env, out / "tensorboard", seed, residual=plan_cost is not None, cloned=cloned)
    if rlpd:
        layer_norm_critics(model)
    clone_loss = None
    if (preset.demo_copies or replays_demos(reward)) and plan_cost is None:
        added = add_demos_to_replay(
            model, env, train_demos or demos.collect(preset.env, "c", seed), 1 if rlpd else max(1, preset.demo_copies)
        )
        if rlpd:
            mix_demos_into_batches(model, added, fraction=preset.demo_fraction, seed=seed)
        if cloned:
            clone_loss = clone_demos(model, added, steps=preset.clone_steps, seed=seed)
        if reward.endswith("+bcq"):
            keep_demo_bc(model, added, alpha=preset.bc_alpha, seed=seed)
    cloned_alone = (
        None
        if clone_loss is None
        else evaluate_agent(  # the cloned actor before SAC: its floor
            preset.env, model, preset.eval_durations, preset.eval_goals, seed
        )
    )
    curve = Curve()
    model.learn(preset.timesteps, callback=curve, tb_log_name=f"{reward.replace('/', '-')}-s{seed}")
    t_train = time.perf_counter() - t0
    env.close()
    last = None
    if preset.keep_best and curve.best.state is not None:
        last = evaluate_agent(
            preset.env, model, preset.eval_durations, preset.eval_goals, seed, plan_cost, preset.residual_scale
        )  # the last policy, for comparison
        curve.best.restore(model.policy)
    result = evaluate_agent(
        preset.env, model, preset.eval_durations, preset.eval_goals, seed, plan_cost, preset.residual_scale
    )
    agent_dir = save_agent(
        out / "agents" / agent_dirname(reward, seed),
        model=model,
        algo=preset.algo,
        env_id=preset.env,
        reward=reward,
        seed=seed,
        plan_cost=plan_cost,
        residual_scale=preset.residual_scale,
        features=preset.features,
    )  # to act again
    return {
        "reward": reward,
        "seed": seed,
        "eval": result,
        "agent_dir": str(agent_dir),
        "plan_alone": plan_alone,
        "potential_scale": scale,
        "clone_loss": clone_loss,
        "cloned_alone": cloned_alone,
        "last_policy": last,
        "best_training_success": None if last is None else curve.best.best,
        "best_at_step": None if last is None else curve.best.best_step,
        "learning_curve": curve.points,
        "train_wall_s": t_train,
        "eval_wall_s": time.perf_counter() - t0 - t_train,
    }


def update_discriminator(discriminator, model, steps: int, batch: int = 256) -> float:
    """Train GAIL's discriminator on a batch of the agent's replay (observations before the step, actions
    as the env applied them)."""
    from tirl_envs import robot

    data = model.replay_buffer.sample(batch)
    obs = {k: v.cpu().numpy() for k, v in data.observations.items()}
    actions = model.policy.unscale_action(data.actions.cpu().numpy())
    durations = obs["duration"][:, 0].astype(np.float64)
    horizons = np.rint(durations * robot.CONTROL_HZ)
    return discriminator.update(obs, actions, horizons, durations, steps=steps)


#: preset fields that only choose which agents run (and so their names), not what any one agent learns
_AGENT_LISTING = ("name", "costs", "mode", "seeds", "gail", "extra", "agents", "residual")
RESULT = "result.json"


def _trained_cost(preset: RLPreset, cost: str, train_demos, seed: int):
    """The preset's checkpoint where it holds this cost, else the cost fitted on the seed's demos."""
    if preset.checkpoint is not None and checkpoint_cost_name(preset.checkpoint, preset.env) == cost:
        from tirl_irl.checkpoint import load_cost

        return load_cost(preset.checkpoint, env_id=preset.env)
    from tirl_irl.fit import fit
    from tirl_irl.rules import settings_for

    return fit(cost, train_demos, settings_for(cost, epochs=preset.cost_epochs), seed=seed)[0]


def agent_config(preset: RLPreset, reward: str, seed: int) -> dict:
    """Everything that sets one agent's result: the preset's settings, the agent, the code and the scene."""
    from tirl_envs.tasks import scene_fingerprint
    from tirl_envs.version import RESULTS_VERSION

    settings = {k: v for k, v in asdict(preset).items() if k not in _AGENT_LISTING}
    if preset.checkpoint is not None:  # its content, not its path, sets the result
        settings["checkpoint"] = checkpoint_meta(preset.checkpoint)["weights_sha256"]
    return {
        **settings,
        "reward": reward,
        "seed": seed,
        "results_version": RESULTS_VERSION,
        "scene": scene_fingerprint(preset.env),
    }


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def finished_agent(out: Path, preset: RLPreset, reward: str, seed: int) -> dict | None:
    """The result of an agent a run already finished with the same config, else None (a damaged or foreign
    file is retrained, not trusted)."""
    path = out / "agents" / agent_dirname(reward, seed) / RESULT
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(rec, dict) or rec.get("config_hash") != config_hash(agent_config(preset, reward, seed)):
        return None
    return rec.get("result") if isinstance(rec.get("result"), dict) else None


def train_and_record(preset: RLPreset, reward: str, seed: int, out: Path) -> dict:
    """``train_agent``, then its result written beside the saved policy (atomically, last), so a killed run
    resumes from the agents it finished."""
    result = train_agent(preset, reward, seed, out)
    cfg = agent_config(preset, reward, seed)
    atomic_write_bytes(
        Path(result["agent_dir"]) / RESULT,
        json.dumps(
            {"config_hash": config_hash(cfg), "config": cfg, **provenance(), "result": result}, indent=1
        ).encode(),
    )
    return result


def run(preset: RLPreset, out: Path, *, workers: int = 2) -> dict:
    """Train and score every agent of the preset; agents a run in ``out`` already finished with the same
    config are reused (``finished_agent``), so rerunning a killed run trains only what is missing."""
    preset = preset.validate()
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(r, s) for s in preset.seeds for r in preset.rewards]
    done = {job: finished_agent(out, preset, *job) for job in jobs}
    todo = [job for job in jobs if done[job] is None]
    t0 = time.perf_counter()
    if workers <= 1 or len(todo) <= 1:
        trained = [train_and_record(preset, r, s, out) for r, s in todo]
    else:
        with process_pool(min(workers, len(todo))) as pool:
            trained = list(pool.map(train_and_record, *zip(*[(preset, r, s, out) for r, s in todo])))
    done.update(zip(todo, trained))
    agents = [done[job] for job in jobs]
    results = {
        **provenance(),
        "preset": asdict(preset),
        "wall_s": time.perf_counter() - t0,
        "reused": len(jobs) - len(todo),
        "rewards": mean_over_seeds(agents),
        "agents": agents,
    }
    atomic_write_bytes(out / "results.json", json.dumps(results, indent=1).encode())
    atomic_write_bytes(out / "results.md", to_markdown(results).encode())
    plot_curves(results, out / "learning_curves.png")
    return results


def main(args) -> int:
    if args.preset not in RL_PRESETS:
        raise ValueError(f"unknown preset {args.preset!r}; known: {', '.join(RL_PRESETS)}")
    p = RL_PRESETS[args.preset]
    changes = {
        k: v
        for k, v in {
            "env": args.env,
            "algo": args.algo,
            "timesteps": args.timesteps,
            "seeds": args.seeds if args.seed is None else (args.seed,),
            "mode": args.mode,
            "env_reward_type": args.env_reward,
            "end_at_horizon": getattr(args, "end_at_horizon", None),
            "end_on_grasp_loss": getattr(args, "end_on_grasp_loss", None),
            "features": getattr(args, "features", None),
            "agents": None if args.agents is None else tuple(args.agents),
        }.items()
        if v is not None
    }
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None:
        meta = checkpoint_meta(checkpoint)
        changes.setdefault("env", meta.get("env_id") or p.env)
        cost = checkpoint_cost_name(checkpoint, changes["env"])
        # unset --agents: one agent on the checkpoint's cost alone, in the preset's (or --mode's) mode
        changes.setdefault("agents", (f"{cost}/{changes.get('mode', p.mode)}",))
        changes["checkpoint"] = str(checkpoint)
    p = replace(p, **changes).validate()
    if p.checkpoint is not None:  # its weights and settings checked before any agent trains
        from tirl_irl.checkpoint import load_cost

        load_cost(p.checkpoint, env_id=p.env)
    out = Path(args.out or f"results/rl-{p.name}")
    run(p, out, workers=args.workers)
    print((out / "results.md").read_text())
    return 0
