"""The RL presets and agent names of ``tirl rl``, in a module light enough for the CLI's parser to read."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirl_envs import check_env_id
from tirl_envs.envs.base import REWARD_TYPES


@dataclass(frozen=True)
class RLPreset:
    name: str
    env: str = "TIRL-Place-v0"
    algo: str = "sac"
    timesteps: int = 3000
    costs: tuple[str, ...] = ("lambda-rbf", "lambda-mlp", "rbf")
    mode: str = "potential"
    env_reward_type: str = "dense-grasp"
    cost_epochs: int | None = 300  # None: the cost's converged settings
    eval_durations: tuple[float, ...] = (2.0, 4.0, 6.0)
    eval_goals: int = 5  # per duration, from the protocol's 1 cm bin
    eval_every: int = 2000  # env steps between learning-curve evaluations
    curve_goals: int = 2
    seeds: tuple[int, ...] = (0,)
    gail: bool = True
    extra: tuple[str, ...] = ()  # more agents by name, e.g. "lambda-rbf/tracking+plan", "env+plan:lambda-rbf"
    agents: tuple[str, ...] = ()  # when given, exactly these agents (names as ``parse_agent`` reads them)
    residual: bool = False  # the learned-reward agents act as residuals on their own cost's plan ("+plan")
    residual_scale: float = 0.25
    warm_start: bool = True  # residual agents start at the plan: the actor's mean layer is zeroed
    #: SAC residual agents: the actor's initial exploration std (pre-tanh; None: SB3's, about 1), and env steps
    #: after ``learning_starts`` during which only the critic learns (a critic burn-in, as residual policy
    #: learning uses), so the first actor updates follow a critic that has seen the plan's returns
    residual_init_std: float | None = None
    critic_burn_in: int = 0
    potential_scale: float | None = None  # None: unit range of Φ on the training demos
    ent_coef: str = "auto_0.1"  # SAC's entropy coefficient, auto-tuned from 0.1 (SB3's default starts at 1)
    demo_copies: int = 0  # SAC from scratch: the training demos replayed into the replay buffer this many times
    clone_steps: int = 3000  # "+bc" agents: behaviour-cloning steps on the replayed demos before SAC
    bc_alpha: float = 2.5  # "+bcq" agents: TD3+BC's alpha for the Q-filtered cloning term (``rl_demos``)
    demo_fraction: float = 0.5  # "+rlpd" agents: the share of every batch drawn from the demos (RLPD's 0.5)
    gail_every: int = 500  # env steps between discriminator updates
    gail_steps: int = 20  # gradient steps per update
    keep_best: bool = True  # score the policy of the best training window, not the last one (see ``BestPolicy``)
    best_window: int = 10  # training episodes per window and per duration group (the groups: ``eval_durations``)
    #: training episodes end as terminated at the horizon, not truncated (``tirl_envs.wrappers.EndAtHorizon``):
    #: the agent sees the phase, so the learner should not bootstrap past the end (False: the env's truncation,
    #: as before 2026-12-17; the presets turn it on)
    end_at_horizon: bool = False
    #: training episodes end as terminated when the grasp is lost (``tirl_envs.wrappers.EndOnGraspLoss``; ours,
    #: off by default): a lost grasp is final, so its value should not be bootstrapped. Only with env rewards
    #: that are >= 0 (``staged``): under a negative per-step reward ending early pays
    end_on_grasp_loss: bool = False
    #: the policy's inputs (``tirl_bench.rl_agents.FEATURES``): None, SB3's; "goal-error" (ours, off by default)
    #: adds the keypoints' error to the goal in cm, computed inside the policy from the observation
    features: str | None = None
    #: a cost checkpoint (``tirl train --out``): agents whose reward or plan is that checkpoint's cost use it as
    #: trained, instead of fitting one on the seed's demos (the config hash records its weights' SHA-256)
    checkpoint: str | None = None

    def validate(self) -> "RLPreset":
        from tirl_irl.names import COST_NAMES
        from tirl_irl.rewards import REWARD_MODES

        check_env_id(self.env)
        if self.algo not in ("sac", "ppo"):
            raise ValueError(f"algo must be 'sac' or 'ppo', got {self.algo!r}")
        if self.mode not in REWARD_MODES:
            raise ValueError(f"mode must be one of {list(REWARD_MODES)}, got {self.mode!r}")
        if self.env_reward_type not in REWARD_TYPES:
            raise ValueError(f"env_reward_type must be one of {list(REWARD_TYPES)}, got {self.env_reward_type!r}")
        for c in self.costs:
            if c not in COST_NAMES:
                raise ValueError(f"unknown cost {c!r}; known: {', '.join(COST_NAMES)}")
        for name in self.extra + self.agents:
            parse_agent(name)
        if "gail" in self.rewards and self.algo != "sac":
            raise ValueError("the gail reward updates its discriminator from a replay buffer: it needs algo='sac'")
        if self.demo_copies and self.algo != "sac":
            raise ValueError("demo_copies fills SAC's replay buffer: it needs algo='sac'")
        if self.demo_copies < 0:
            raise ValueError(f"demo_copies must be >= 0, got {self.demo_copies}")
        if not (np.isfinite(self.bc_alpha) and self.bc_alpha > 0):
            raise ValueError(f"bc_alpha must be a positive number, got {self.bc_alpha!r}")
        if self.clone_steps < 1:
            raise ValueError(f"clone_steps must be >= 1, got {self.clone_steps}")
        if self.algo != "sac" and any(replays_demos(r) for r in self.rewards):
            raise ValueError(
                "'+bc', '+bcq' and '+rlpd' agents use the demos in SAC's replay buffer: they need algo='sac'"
            )
        if not 0.0 < self.demo_fraction < 1.0:
            raise ValueError(f"demo_fraction must be in (0, 1), got {self.demo_fraction!r}")
        if self.residual_init_std is not None and not (
            np.isfinite(self.residual_init_std) and self.residual_init_std > 0
        ):
            raise ValueError(f"residual_init_std must be a positive number or None, got {self.residual_init_std!r}")
        if self.critic_burn_in < 0:
            raise ValueError(f"critic_burn_in must be >= 0 env steps, got {self.critic_burn_in}")
        if self.end_on_grasp_loss:
            types = {parse_agent(r)[2] or self.env_reward_type for r in self.rewards if parse_agent(r)[0] == "env"}
            negative = sorted(t for t in types if t != "staged")
            if negative or any(parse_agent(r)[0] != "env" for r in self.rewards):
                raise ValueError(
                    "end_on_grasp_loss is for env agents on the 'staged' reward (>= 0 at every step); "
                    f"under {negative or 'a learned reward'} ending an episode early can pay, which "
                    "rewards dropping the object"
                )
        from tirl_bench.rl_agents import policy_kwargs

        policy_kwargs(self.features)  # refuses an unknown feature set
        if self.checkpoint is not None:
            cost = checkpoint_cost_name(self.checkpoint, self.env)
            if not any(cost in parse_agent(r)[1::2] for r in self.rewards):
                raise ValueError(
                    f"checkpoint {self.checkpoint} holds a {cost} cost, which none of the agents "
                    f"{list(self.rewards)} uses; name one such as '{cost}/{self.mode}'"
                )
        if self.best_window < 1:
            raise ValueError(f"best_window must be >= 1 episode, got {self.best_window}")
        if self.timesteps < 1 or self.eval_goals < 1 or self.eval_every < 1 or not self.seeds:
            raise ValueError("timesteps, eval_goals and eval_every must be >= 1, and seeds non-empty")
        return self

    @property
    def rewards(self) -> tuple[str, ...]:
        if self.agents:
            return tuple(dict.fromkeys(self.agents))
        plan = "+plan" if self.residual else ""
        return (
            ("env",)
            + tuple(f"{c}/{self.mode}{plan}" for c in self.costs)
            + (("gail",) if self.gail else ())
            + self.extra
        )


RL_PRESETS = {
    # a smoke run (1.8 min on 2 cores, 2026-12-15): from scratch, and as residuals on the λ-rbf plan
    "quick": RLPreset(
        name="quick", costs=("lambda-rbf",), residual=True, extra=("env+plan:lambda-rbf",), end_at_horizon=True
    ),
    # 6 agents x 30k steps, 2 at a time: 29 min on Place, 31 min on PegHole (2 cores, 2026-12-15; 7 agents since
    # env+rlpd, not timed whole)
    # residual exploration starts near the plan (std 0.1) and the actor waits 2000 steps for the critic: without
    # both, PegHole's training success fell from the random warm-up's 18-23% to 0-1% once SAC's updates began;
    # with both it rose to 85-94% (λ-RBF, seed 0, 10k-step probes; chosen on training episodes' success)
    # training episodes end as terminated at the horizon since 2026-12-17: on PegHole (λ-MLP + plan, seeds 0-2)
    # truncated episodes' training success collapsed (seed 2: 0.74 at 10k steps, 0.00 from 25k) and terminated
    # ones rose to 0.88-0.99 by 10k steps and stayed (chosen on training episodes' success;
    # benchmarks/studies/rl_learned_rewards/results/rl_end_at_horizon_peghole.md)
    # env+rlpd (2026-12-17): the env reward with the demos in half of every batch, the first env-reward agent
    # that succeeds (100% at 4 s on seeds 0-2; benchmarks/studies/rl_learned_rewards/results/rl_env_rlpd.md); RLPD's published settings, none tuned here
    "full": RLPreset(
        name="full",
        timesteps=30000,
        cost_epochs=None,
        eval_goals=10,
        eval_every=5000,
        residual=True,
        extra=("env+plan:lambda-rbf", "env+rlpd"),
        residual_init_std=0.1,
        critic_burn_in=2000,
        end_at_horizon=True,
    ),
}


def checkpoint_meta(directory: str) -> dict:
    """A cost checkpoint's ``cost.json``, refused in one line unless it is one; its weights are checked when
    the cost is loaded (``tirl_irl.checkpoint.load_cost``)."""
    import json
    from pathlib import Path

    try:
        meta = json.loads((Path(directory) / "cost.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(
            f"--checkpoint {directory}: not a readable tirl cost checkpoint ({type(e).__name__})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != "tirl-cost" or not isinstance(meta.get("cost"), str):
        raise ValueError(f"--checkpoint {directory}: not a tirl cost checkpoint (a primitive or another file?)")
    return meta


def checkpoint_cost_name(directory: str, env_id: str) -> str:
    """The cost a checkpoint holds, refusing one of another task."""
    from tirl_envs import same_task

    meta = checkpoint_meta(directory)
    trained_on = meta.get("env_id")
    if isinstance(trained_on, str) and not same_task(trained_on, env_id):
        raise ValueError(f"--checkpoint {directory}: its cost was trained on {trained_on!r}, not {env_id!r}")
    return meta["cost"]


def parse_agent(name: str) -> tuple[str, str | None, str | None, str | None]:
    """An agent name -> (reward kind 'env' | 'gail' | 'cost', reward cost, reward mode, plan cost). For an env
    agent the mode is its env ``reward_type`` (``env/staged``), None for the preset's (``env``)."""
    from tirl_irl.names import COST_NAMES
    from tirl_irl.rewards import REWARD_MODES

    base, plan_cost = name, None
    if replays_demos(name):  # a from-scratch agent that learns from the demos too (``rl_demos``)
        suffix = name[name.rindex("+") :]
        base = name = name[: -len(suffix)]
        if "+plan" in name:
            raise ValueError(
                f"agent {name}{suffix}: '{suffix}' is for agents from scratch; a '+plan' agent starts at its plan"
            )
    if name.startswith("env+plan:"):
        base, plan_cost = "env", name.split(":", 1)[1]
    elif name.endswith("+plan"):
        base = name[: -len("+plan")]
        plan_cost = base.split("/")[0]
    if base in ("env", "gail"):
        kind, cost, mode = base, None, None
    elif base.startswith("env/"):  # an env agent on another of the env's reward types
        kind, cost, mode = "env", None, base[len("env/") :]
        if mode not in REWARD_TYPES:
            raise ValueError(f"agent {name!r}: 'env/<reward_type>' takes a reward type from {list(REWARD_TYPES)}")
    else:
        kind, (cost, _, mode) = "cost", base.partition("/")
        if cost not in COST_NAMES or mode not in REWARD_MODES:
            raise ValueError(
                f"agent {name!r}: expected '<cost>/<mode>' with a cost from {list(COST_NAMES)} "
                f"and a mode from {list(REWARD_MODES)}"
            )
    if plan_cost is not None and plan_cost not in COST_NAMES:
        raise ValueError(f"agent {name!r}: unknown plan cost {plan_cost!r}")
    return kind, cost, mode, plan_cost


def clones_demos(agent: str) -> bool:
    """A ``+bc`` or ``+bcq`` agent: its actor is fitted to the demos before SAC (``rl_demos.clone_demos``)."""
    return agent.endswith(("+bc", "+bcq"))


def replays_demos(agent: str) -> bool:
    """A ``+bc``, ``+bcq`` or ``+rlpd`` agent: the training demos are replayed into SAC's buffer."""
    return clones_demos(agent) or agent.endswith("+rlpd")
