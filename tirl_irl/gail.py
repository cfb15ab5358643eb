"""An adversarial-imitation reward (GAIL) from the same demos, for comparison rows next to the learned costs.

A discriminator D(s, a) in (0, 1) tells the demos' (observation, action) pairs from the agent's, trained
with torchrl's ``GAILLoss`` (binary cross-entropy; ``pip install -e ".[bc]"``). The reward of a step is
r = −log(1 − D(s_t, a_t)), large where the agent acts like the expert. ``GAILReward`` wraps a TIRL env with
it (the env's reward stays in ``info["original_env_rew"]``); ``Discriminator.update`` takes gradient steps
on a batch of the agent's transitions, e.g. from an SB3 replay buffer (``tirl_bench.rl`` does it from a
callback). Rewards are computed at step time, so older replay entries keep the discriminator of their time
(the simple off-policy variant; no reward relabelling).

Inputs: joints (7), keypoints (K*3), goal − keypoints (K*3), phase, duration (s), and the action scaled by
the horizon (T·a, rad per unit phase), each standardised with the demos' statistics.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from tirl_envs import MissingExtraError
from tirl_envs.demos import Demo
from tirl_irl.bc import dataset as bc_dataset
from tirl_irl.bc import features


def _inputs(obs: dict, actions: np.ndarray, horizons: np.ndarray, durations: np.ndarray) -> np.ndarray:
    return np.concatenate(
        [
            features(obs),
            np.asarray(durations, np.float32).reshape(-1, 1),
            np.asarray(horizons, np.float32).reshape(-1, 1) * np.asarray(actions, np.float32),
        ],
        -1,
    )


class Discriminator:
    """D(s, a) trained by torchrl's ``GAILLoss`` against the demos. Deterministic for a seed."""

    def __init__(self, demos: Sequence[Demo], *, hidden: int = 64, lr: float = 3e-4, seed: int = 0) -> None:
        try:
            from tensordict.nn import TensorDictModule
            from torchrl.objectives import GAILLoss
        except ImportError:
            raise MissingExtraError('the GAIL reward needs torchrl; install it with pip install -e ".[bc]"') from None
        if not demos or not all(isinstance(d, Demo) for d in demos):
            raise ValueError("Discriminator needs a non-empty list of tirl_envs.demos.Demo")
        x, y = bc_dataset(demos)  # y = T * a
        durations = np.concatenate([np.full(d.horizon, d.duration) for d in demos]).astype(np.float32)
        self.expert = np.concatenate([x, durations[:, None], y], -1).astype(np.float32)
        self.mean, self.std = self.expert.mean(0), self.expert.std(0) + 1e-6
        torch.manual_seed(seed)
        self._rng = np.random.default_rng(seed)
        self.net = nn.Sequential(
            nn.Linear(self.expert.shape[1], hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 1),
            nn.Sigmoid(),
        )
        import warnings

        with warnings.catch_warnings():  # torchrl notes a target-network annotation GAIL does not use
            warnings.simplefilter("ignore", UserWarning)
            self.loss = GAILLoss(
                TensorDictModule(_Joined(self.net), in_keys=["observation", "action"], out_keys=["d_logits"])
            )
        self.opt = torch.optim.Adam(self.loss.parameters(), lr=lr)
        self.losses: list[float] = []

    def _standardise(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor((np.asarray(x, np.float32) - self.mean) / self.std)

    @torch.no_grad()
    def reward(self, obs: dict, actions, horizons, durations) -> np.ndarray:
        """−log(1 − D) (N,) for batched observations, actions (N, 7), horizons and durations (N,)."""
        d = self.net(self._standardise(_inputs(obs, actions, horizons, durations)))[:, 0].double().numpy()
        return -np.log(np.clip(1.0 - d, 1e-6, 1.0))

    def update(self, obs: dict, actions, horizons, durations, *, steps: int = 1) -> float:
        """``steps`` gradient steps on the agent's transitions against as many expert pairs; returns the loss."""
        from tensordict import TensorDict

        agent = self._standardise(_inputs(obs, actions, horizons, durations))
        n = len(agent)
        for _ in range(steps):
            expert = self._standardise(self.expert[self._rng.integers(0, len(self.expert), n)])
            data = TensorDict(
                {
                    "observation": expert[:, :-7],
                    "action": expert[:, -7:],
                    "collector_observation": agent[:, :-7],
                    "collector_action": agent[:, -7:],
                },
                batch_size=[n],
            )
            self.opt.zero_grad()
            loss = self.loss(data)["loss"]
            loss.backward()
            self.opt.step()
            self.losses.append(loss.item())
        return self.losses[-1]


class _Joined(nn.Module):
    """D(observation, action) from the concatenated standardised inputs."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], -1))


class GAILReward(gym.Wrapper):
    """Replace a TIRL env's reward with the discriminator's −log(1 − D(s_t, a_t)); the env's reward is kept
    in ``info["original_env_rew"]``, and ``info["gail_input"]`` holds what D saw (for ``update``)."""

    def __init__(self, env: gym.Env, discriminator: Discriminator) -> None:
        super().__init__(env)
        self.discriminator = discriminator
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("step() called before reset()")
        base = self.env.unwrapped
        applied = np.clip(np.asarray(action, dtype=np.float64), -base.max_delta, base.max_delta)
        before = {k: np.asarray(v)[None] for k, v in self._obs.items()}
        obs, rew, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["original_env_rew"] = rew
        r = self.discriminator.reward(before, applied[None], [base.horizon], [base.episode_duration])[0]
        self._obs = obs
        return obs, float(r), terminated, truncated, info
