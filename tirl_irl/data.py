"""Demos as one padded batch in model units (cm), with masks, for the trainer and the planner."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from tirl_envs import robot
from tirl_irl.dynamics import UNITS_PER_METRE


@dataclass
class DemoBatch:
    """B trajectories padded to T = max horizon.

    keypoints (B, T+1, D) cm (padding repeats the last state); mask (B, T) marks steps 1..T_i;
    horizons (B,) steps; goals (B, D) cm = each demo's final keypoints; q0 (B, 7) rad;
    joints (B, T+1, 7) rad, padded like the keypoints, or None when only keypoints are known;
    backend: the physics backend whose arm executed the demos (its joints are that arm's).
    """

    keypoints: torch.Tensor
    mask: torch.Tensor
    horizons: torch.Tensor
    goals: torch.Tensor
    q0: torch.Tensor
    env_id: str | None = None
    joints: torch.Tensor | None = None
    backend: str = "pybullet"

    def __len__(self) -> int:
        return len(self.horizons)

    @property
    def n_steps(self) -> int:
        return self.mask.shape[1]

    @property
    def keypoint_dim(self) -> int:
        return self.keypoints.shape[-1]

    def select(self, idx: Sequence[int]) -> "DemoBatch":
        i = torch.as_tensor(list(idx), dtype=torch.long)
        T = int(self.horizons[i].max())
        return DemoBatch(
            self.keypoints[i, : T + 1],
            self.mask[i, :T],
            self.horizons[i],
            self.goals[i],
            self.q0[i],
            self.env_id,
            None if self.joints is None else self.joints[i, : T + 1],
            self.backend,
        )


def _pad(trajs: list[np.ndarray], T: int) -> np.ndarray:
    """Stack (T_i+1, D) arrays into (B, T+1, D), repeating each one's last row."""
    out = np.zeros((len(trajs), T + 1, trajs[0].shape[1]))
    for i, a in enumerate(trajs):
        out[i, : len(a)] = a
        out[i, len(a) :] = a[-1]
    return out


def from_trajectories(
    keypoints_m: Sequence[np.ndarray],
    q0: Sequence[np.ndarray],
    *,
    env_id: str | None = None,
    dtype: torch.dtype = torch.float32,
    joints: Sequence[np.ndarray] | None = None,
    backend: str = "pybullet",
) -> DemoBatch:
    """Batch keypoint trajectories, each (T_i+1, K, 3) or (T_i+1, D) in metres, with start joints (7,)
    and optionally the joint trajectories (T_i+1, 7) rad."""
    if len(keypoints_m) == 0:
        raise ValueError("no demos given; need at least one")
    trajs = []
    for i, kp in enumerate(keypoints_m):
        a = np.asarray(kp, dtype=np.float64)
        a = a.reshape(len(a), -1) if a.ndim == 3 else a
        if a.ndim != 2 or len(a) < 2:
            raise ValueError(
                f"demo {i}: keypoints must be (T+1, D) with T >= 1 (length 0 is not a demo), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"demo {i}: keypoints contain NaN or inf")
        trajs.append(a)
    dims = {a.shape[1] for a in trajs}
    if len(dims) != 1:
        raise ValueError(f"demos have mismatched keypoint sizes {sorted(dims)}; all must share one D")
    horizons = [len(a) - 1 for a in trajs]
    T = max(horizons)
    kp = _pad(trajs, T)
    mask = np.zeros((len(trajs), T))
    for i, h in enumerate(horizons):
        mask[i, :h] = 1.0
    q = np.asarray(q0, dtype=np.float64)
    if q.shape != (len(trajs), 7) or not np.all(np.isfinite(q)):
        raise ValueError(f"q0 must be finite with shape ({len(trajs)}, 7), got {q.shape}")
    js = None
    if joints is not None:
        js = [np.asarray(j, dtype=np.float64) for j in joints]
        if len(js) != len(trajs) or any(
            j.shape != (h + 1, 7) or not np.all(np.isfinite(j)) for j, h in zip(js, horizons)
        ):
            raise ValueError("joints must be one finite (T_i+1, 7) array per demo, matching its keypoints")
        js = torch.as_tensor(_pad(js, T), dtype=dtype)
    kp_t = torch.as_tensor(kp * UNITS_PER_METRE, dtype=dtype)
    return DemoBatch(
        kp_t,
        torch.as_tensor(mask, dtype=dtype),
        torch.as_tensor(horizons),
        kp_t[torch.arange(len(trajs)), torch.as_tensor(horizons)].clone(),
        torch.as_tensor(q, dtype=dtype),
        env_id,
        js,
        robot.check_backend(backend),
    )


def from_demos(demos: Sequence, *, dtype: torch.dtype = torch.float32) -> DemoBatch:
    """Batch ``tirl_envs.demos.Demo`` records (all from one env)."""
    if len(demos) == 0:
        raise ValueError("no demos given; need at least one")
    envs = {d.env_id for d in demos}
    if len(envs) != 1:
        raise ValueError(f"demos come from several envs {sorted(envs)}; train on one env at a time")
    backends = {d.backend for d in demos}
    if len(backends) != 1:
        raise ValueError(
            f"demos come from several backends {sorted(backends)}; their arms differ, so train on "
            f"one backend's demos at a time"
        )
    return from_trajectories(
        [d.keypoints for d in demos],
        [d.joint_positions[0] for d in demos],
        env_id=envs.pop(),
        dtype=dtype,
        joints=[d.joint_positions for d in demos],
        backend=backends.pop(),
    )


def base_horizon(batch: DemoBatch) -> float:
    """|tau_base|: the mean horizon of the training demos, in steps."""
    return float(batch.horizons.double().mean())
