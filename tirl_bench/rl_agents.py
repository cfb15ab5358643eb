"""Trained RL agents on disk, to act again after ``tirl rl`` has scored them.

    <out>/agents/<agent>-s<seed>/agent.json          what the policy needs to act: env, algorithm, spaces' origin
                                 policy.safetensors  the scored policy's weights (SAC: its actor; PPO: the policy)
                                 plan_cost/          a residual agent's cost, whose plan it corrects (a cost checkpoint)

SB3's own ``model.save`` zips cloudpickled objects; loading those runs code, so these files hold tensors and
JSON only, and ``load_agent`` never unpickles. Files are written atomically, ``agent.json`` last (it records
the weights' SHA-256), so a directory with an ``agent.json`` is complete.

    agent = load_agent("results/rl-full/agents/lambda-rbf-potential+plan-s0")
    env = agent.make_env()                 # the env the agent acts in: duration observed, on its plan if residual
    obs, _ = env.reset(options={"duration": 4.0, "goal_offset": (0.005, 0.0)})
    action = agent.predict(obs)            # deterministic, as it was scored
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from tirl_envs import check_env_id
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.wrappers import ObserveDuration

FORMAT = 1
META = "agent.json"
WEIGHTS = "policy.safetensors"
PLAN_COST = "plan_cost"
ALGOS = ("sac", "ppo")


#: policy inputs beyond SB3's defaults: ``None`` (SB3's ``CombinedExtractor`` of the observation dict) or
#: ``"goal-error"`` (ours): the same plus 100 (achieved_goal - desired_goal), the keypoints' error in cm
FEATURES = (None, "goal-error")


def policy_kwargs(features: str | None) -> dict:
    """SB3 ``policy_kwargs`` for ``features`` (one of ``FEATURES``)."""
    if features not in FEATURES:
        raise ValueError(f"features must be one of {list(FEATURES)}, got {features!r}")
    return {} if features is None else {"features_extractor_class": _goal_error_extractor()}


def _goal_error_extractor():
    """SB3's ``CombinedExtractor`` with the goal error appended (cm). The policy reads the keypoints and the goal
    in metres among ~60 inputs, and PegHole needs them within 3 mm of each other; the difference at cm scale
    is what it has to act on. It is computed from the observation at every call, so HER's relabelled goals
    get their own error."""
    import torch
    from stable_baselines3.common.torch_layers import CombinedExtractor

    class GoalErrorExtractor(CombinedExtractor):
        def __init__(self, observation_space):
            super().__init__(observation_space)
            self._features_dim += int(np.prod(observation_space["achieved_goal"].shape))

        def forward(self, observations):
            error = 100.0 * (observations["achieved_goal"] - observations["desired_goal"])
            return torch.cat([super().forward(observations), error.flatten(1)], dim=1)

    return GoalErrorExtractor


def agent_dirname(reward: str, seed: int) -> str:
    """The agent's directory name: its name with '/' and ':' made path-safe, and its seed."""
    return f"{reward.replace('/', '-').replace(':', '-')}-s{seed}"


def _policy_module(policy, algo: str):
    return policy.actor if algo == "sac" else policy  # SAC acts through its actor alone


def save_agent(
    directory: str | os.PathLike,
    *,
    model,
    algo: str,
    env_id: str,
    reward: str,
    seed: int,
    plan_cost=None,
    residual_scale: float = 0.25,
    features: str | None = None,
) -> Path:
    """Write the policy of SB3 ``model`` (as it stands: call after restoring the kept policy) and what it
    needs to act. ``plan_cost``: the cost a residual agent follows (``tirl_irl.residual.PlanResidual``)."""
    from safetensors.torch import save as st_save

    from tirl_irl.checkpoint import save as save_cost

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    check_env_id(env_id)
    policy_kwargs(features)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in _policy_module(model.policy, algo).state_dict().items()}
    weights = st_save(state)
    if plan_cost is not None:
        save_cost(plan_cost, d / PLAN_COST)
    atomic_write_bytes(d / WEIGHTS, weights)
    meta = {
        "format": FORMAT,
        "algo": algo,
        "env_id": env_id,
        "reward": reward,
        "seed": int(seed),
        "residual": plan_cost is not None,
        "residual_scale": float(residual_scale),
        "features": features,
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
    }
    atomic_write_bytes(d / META, json.dumps(meta, indent=2).encode())
    return d


@dataclass
class Agent:
    """A loaded agent: ``predict(obs)`` acts on observations of ``make_env()``."""

    policy: object  # SB3's policy (SAC's MultiInputPolicy or PPO's MultiInputActorCriticPolicy)
    meta: dict
    plan_cost: object | None

    @property
    def env_id(self) -> str:
        return self.meta["env_id"]

    def make_env(self, **env_kwargs) -> gym.Env:
        """The env the agent acts in: ``env_id`` with the commanded duration observed, and a residual agent's
        plan under it. Pass each task's duration and goal offset in ``reset(options=...)``."""
        return _acting_env(self.env_id, self.plan_cost, self.meta["residual_scale"], **env_kwargs)

    def predict(self, obs: dict, deterministic: bool = True) -> np.ndarray:
        return self.policy.predict(obs, deterministic=deterministic)[0]


def _acting_env(env_id: str, plan_cost, residual_scale: float, **env_kwargs) -> gym.Env:
    env = gym.make(env_id, **env_kwargs)
    if plan_cost is not None:
        from tirl_irl.residual import PlanResidual

        env = PlanResidual(env, plan_cost, scale=residual_scale)
    return ObserveDuration(env)


def load_agent(directory: str | os.PathLike) -> Agent:
    """Read an agent written by ``save_agent``; refuses incomplete, foreign or damaged files with a
    ``ValueError`` that names the file and the fault."""
    d = Path(directory)
    if not (d / META).is_file():
        raise ValueError(f"{d}: no {META}; not an agent directory written by tirl rl (or it is incomplete)")
    try:
        meta = json.loads((d / META).read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{d / META}: not valid JSON ({e})") from None
    _check_meta(meta, d / META)
    try:
        weights = (d / WEIGHTS).read_bytes()
    except OSError as e:
        raise ValueError(f"{d / WEIGHTS}: cannot be read ({e.strerror})") from None
    if hashlib.sha256(weights).hexdigest() != meta["weights_sha256"]:
        raise ValueError(f"{d / WEIGHTS}: its SHA-256 differs from the one {META} records (damaged or replaced)")
    from safetensors.torch import load as st_load

    try:
        state = st_load(weights)
    except Exception as e:  # safetensors raises its own SafetensorError
        raise ValueError(f"{d / WEIGHTS}: not a readable safetensors file ({type(e).__name__}: {e})") from None
    plan_cost = None
    if meta["residual"]:
        from tirl_irl.checkpoint import load_cost

        plan_cost = load_cost(d / PLAN_COST, env_id=meta["env_id"])
    policy = _empty_policy(meta, plan_cost)
    module = _policy_module(policy, meta["algo"])
    expected = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in state.items()}
    if expected != found:
        missing, extra = sorted(set(expected) - set(found)), sorted(set(found) - set(expected))
        wrong = sorted(k for k in set(expected) & set(found) if expected[k] != found[k])
        raise ValueError(
            f"{d / WEIGHTS}: does not fit a {meta['algo']} policy for {meta['env_id']} "
            f"(missing {missing}, unexpected {extra}, wrong shapes {wrong})"
        )
    module.load_state_dict(state)
    policy.set_training_mode(False)
    return Agent(policy=policy, meta=meta, plan_cost=plan_cost)


def _check_meta(meta, where: Path) -> None:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(
            f"{where}: not an agent file of format {FORMAT} (got format "
            f"{meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    if meta.get("algo") not in ALGOS:
        raise ValueError(f"{where}: 'algo' must be one of {list(ALGOS)}, got {meta.get('algo')!r}")
    try:
        check_env_id(meta.get("env_id"))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: {e}") from None
    if not isinstance(meta.get("residual"), bool):
        raise ValueError(f"{where}: 'residual' must be true or false, got {meta.get('residual')!r}")
    s = meta.get("residual_scale")
    if not isinstance(s, (int, float)) or isinstance(s, bool) or not 0 < s <= 1:
        raise ValueError(f"{where}: 'residual_scale' must be a number in (0, 1], got {s!r}")
    if meta.get("features") not in FEATURES:
        raise ValueError(f"{where}: 'features' must be one of {list(FEATURES)}, got {meta.get('features')!r}")
    h = meta.get("weights_sha256")
    if not (isinstance(h, str) and len(h) == 64):
        raise ValueError(f"{where}: 'weights_sha256' must be a SHA-256 hex digest, got {h!r}")


def _empty_policy(meta: dict, plan_cost):
    """An SB3 policy of the agent's algorithm with the architecture ``make_agent`` builds (SB3's default, with
    the agent's ``features``), for the spaces of the env it acts in."""
    env = _acting_env(meta["env_id"], plan_cost, meta["residual_scale"])
    try:
        spaces = env.observation_space, env.action_space
    finally:
        env.close()
    if meta["algo"] == "sac":
        from stable_baselines3.sac.policies import MultiInputPolicy
    else:
        from stable_baselines3.common.policies import MultiInputActorCriticPolicy as MultiInputPolicy
    return MultiInputPolicy(*spaces, lr_schedule=lambda _: 0.0, **policy_kwargs(meta["features"]))
