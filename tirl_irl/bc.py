"""Behaviour cloning (BC) from the same demos the costs see: the baseline IRL has to beat.

The policy is phase- and goal-conditioned and runs closed loop at the env's control rate. Its input is the
env's observation: joints q (7), held-object keypoints z (K*3), the goal offset g - z (K*3) and the phase
t/T. It predicts the joint velocity *per unit phase*, dq/ds = T * a, and acts a = (dq/ds) / T, so the
commanded duration sets the speed, as the phase sets it for the λ costs. (This parametrisation is ours; the
paper does not describe a BC baseline.) Training minimises the mean squared error of the standardised
dq/ds with torchrl's ``BCLoss``. ``pip install -e ".[bc]"``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from torch import nn

from tirl_envs import MissingExtraError, obstacles, robot
from tirl_envs.demos import Demo, observations
from tirl_envs.envs.base import horizon_for
from tirl_irl.threads import torch_threads

#: The default settings (chosen by ``python -m benchmarks.bc_settings`` from held-out training demos).
DEFAULT_SETTINGS = {"hidden": 128, "layers": 2, "epochs": 200, "lr": 3e-3, "weight_decay": 0.0}
_KD = robot.KEYPOINT_DIM


def features(obs: dict, sees_obstacle: bool = False) -> np.ndarray:
    """(..., 7 + 2K*3 + 1) policy input from the env's Dict observation (batched or not); ``sees_obstacle``:
    and the post's top centre (3), ``obs["obstacle"]``, or the parked post's where the env has none (the
    demos: their envs had no post)."""
    o = np.asarray(obs["observation"], dtype=np.float32)
    q, z, phase = o[..., : robot.N_JOINTS], o[..., 2 * robot.N_JOINTS : 2 * robot.N_JOINTS + _KD], o[..., -1:]
    g = np.asarray(obs["desired_goal"], dtype=np.float32)
    parts = [q, z, g - z, phase]
    if sees_obstacle:
        post = obs.get("obstacle")
        post = obstacles.observed(obstacles.PARKED_XY) if post is None else np.asarray(post, dtype=np.float32)
        parts.append(np.broadcast_to(post, (*phase.shape[:-1], 3)))
    return np.concatenate(parts, axis=-1)


def dataset(demos: Sequence[Demo], sees_obstacle: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(N, F) inputs and (N, 7) targets dq/ds = T * a_t over every step of every demo, built from the
    observations the env emitted during the demo (``tirl_envs.demos.observations``, bitwise the env's)."""
    xs, ys = [], []
    for d in demos:
        xs.append(
            features({k: v[:-1] for k, v in observations(d).items()}, sees_obstacle)
        )  # the states the actions left
        ys.append(d.horizon * np.asarray(d.actions, dtype=np.float64))
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


def _mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods, width = [], n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.Tanh()]
        width = hidden
    return nn.Sequential(*mods, nn.Linear(width, n_out))


@dataclass
class BCPolicy:
    """A trained BC policy. ``for_duration(d)`` gives the obs -> action callable for one episode."""

    env_id: str
    control_hz: float
    net: nn.Module
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    settings: dict = field(default_factory=dict)
    sees_obstacle: bool = False
    train_loss: list = field(default_factory=list)
    heldout_error: list = field(default_factory=list)

    @torch.no_grad()
    def velocity(self, obs: dict) -> np.ndarray:
        """dq/ds (rad per unit phase) for a Dict observation, batched or not."""
        x = (features(obs, self.sees_obstacle) - self.x_mean) / self.x_std
        y = self.net(torch.as_tensor(x, dtype=torch.float32)).numpy()
        return y * self.y_std + self.y_mean

    def for_duration(self, duration: float):
        T = horizon_for(float(duration), self.control_hz)
        return lambda obs: self.velocity(obs).astype(np.float64) / T


def _check_settings(settings: dict) -> dict:
    s = {**DEFAULT_SETTINGS, **(settings or {})}
    unknown = set(s) - set(DEFAULT_SETTINGS)
    if unknown:
        raise ValueError(f"unknown BC settings {sorted(unknown)}; known: {sorted(DEFAULT_SETTINGS)}")
    for k in ("hidden", "layers", "epochs"):
        if not isinstance(s[k], (int, np.integer)) or isinstance(s[k], bool) or s[k] < 1:
            raise ValueError(f"BC setting {k} must be a whole number >= 1, got {s[k]!r}")
    if not s["lr"] > 0 or not s["weight_decay"] >= 0:
        raise ValueError(f"BC lr must be > 0 and weight_decay >= 0, got {s['lr']!r}, {s['weight_decay']!r}")
    return s


def fit_bc(
    demos: Sequence[Demo],
    *,
    settings: dict | None = None,
    seed: int = 0,
    threads: int = 1,
    heldout: Sequence[Demo] | None = None,
    eval_every: int = 100,
    sees_obstacle: bool = False,
) -> BCPolicy:
    """Train a BC policy on ``demos`` (one env, one control rate), full batch, deterministic for a seed.

    With ``heldout`` demos, ``policy.heldout_error`` records (epoch, MSE of dq/ds) every ``eval_every``
    epochs: what ``benchmarks.bc_settings`` selects settings by. ``sees_obstacle``: the post's pose is in the
    input (``features``); the demos had no post, so it is the parked post's throughout, a constant whose scale
    is set to 1 m (as a standard scaler leaves a constant feature)."""
    try:
        import warnings

        from tensordict import TensorDict
        from tensordict.nn import TensorDictModule
        from torchrl.objectives import BCLoss
    except ImportError:
        raise MissingExtraError('the BC baseline needs torchrl; install it with pip install -e ".[bc]"') from None
    if not demos or not all(isinstance(d, Demo) for d in demos):
        raise ValueError("fit_bc needs a non-empty list of tirl_envs.demos.Demo")
    if len({(d.env_id, d.control_hz) for d in list(demos) + list(heldout or [])}) != 1:
        raise ValueError("fit_bc needs demos (and held-out demos) of one env at one control rate")
    s = _check_settings(settings)
    x, y = dataset(demos, sees_obstacle)
    x_mean, x_std = x.mean(0), x.std(0) + 1e-6
    if sees_obstacle:
        x_std[-3:] = 1.0
    y_mean, y_std = y.mean(0), y.std(0) + 1e-6
    with torch_threads(threads):
        torch.manual_seed(seed)
        net = _mlp(x.shape[1], y.shape[1], s["hidden"], s["layers"])
        with warnings.catch_warnings():  # torchrl notes a target-network annotation BC does not use
            warnings.simplefilter("ignore", UserWarning)
            loss_fn = BCLoss(TensorDictModule(net, in_keys=["observation"], out_keys=["action"]), loss_function="mse")
        # BCLoss trains the module's own parameters in place (its functional params share their storage)
        data = TensorDict(
            {"observation": torch.as_tensor((x - x_mean) / x_std), "action": torch.as_tensor((y - y_mean) / y_std)},
            batch_size=[len(x)],
        )
        opt = torch.optim.Adam(loss_fn.parameters(), lr=s["lr"], weight_decay=s["weight_decay"])
        policy = BCPolicy(
            env_id=demos[0].env_id,
            control_hz=float(demos[0].control_hz),
            net=net,
            x_mean=x_mean,
            x_std=x_std,
            y_mean=y_mean,
            y_std=y_std,
            settings=s,
            sees_obstacle=bool(sees_obstacle),
        )
        for epoch in range(1, s["epochs"] + 1):
            opt.zero_grad()
            loss = loss_fn(data)["loss_bc"]
            loss.backward()
            opt.step()
            policy.train_loss.append(loss.item())
            if heldout and (epoch % eval_every == 0 or epoch == s["epochs"]):
                policy.heldout_error.append((epoch, heldout_error(policy, heldout)))
    net.eval()
    return policy


def heldout_error(policy: BCPolicy, demos: Sequence[Demo]) -> float:
    """Mean squared error of dq/ds on ``demos`` (rad² per unit phase²): the settings-selection score."""
    x, y = dataset(demos, policy.sees_obstacle)
    with torch.no_grad():
        pred = policy.net(torch.as_tensor((x - policy.x_mean) / policy.x_std)).numpy() * policy.y_std + policy.y_mean
    return float(np.mean((pred - y) ** 2))
