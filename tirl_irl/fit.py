"""One call from demos to a trained cost: builds the batch, the cost, the model and the inner solver."""
from __future__ import annotations

from typing import Sequence

import torch

from tirl_irl import costs as costs_mod
from tirl_irl import inner
from tirl_irl.align import align_to, slowest
from tirl_irl.costs import Cost, DTWRBFCost
from tirl_irl.data import DemoBatch, base_horizon, from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.train import History, choose_dtw_reference, defaults_for, train


def fit(cost_name: str, demos: Sequence, *, epochs: int | None = None, inner_steps: int | None = None,
        inner_lr: float | None = None, outer_lr: float | None = None, inner_optimizer: str = "sgd",
        dtw_reference: str = "slowest", heldout: Sequence | None = None, seed: int = 0,
        progress: bool = False, cost_kwargs: dict | None = None) -> tuple[Cost, History]:
    """Train a cost named ``cost_name`` on ``demos`` (``tirl_envs.demos.Demo`` records of one env).

    Unset settings take ``tirl_irl.train.defaults_for`` the cost. The returned cost carries its env id,
    base horizon and training settings (``cost.training_info``), which its checkpoint stores.
    """
    batch = demos if isinstance(demos, DemoBatch) else from_demos(demos)
    held = None if heldout is None else (heldout if isinstance(heldout, DemoBatch) else from_demos(heldout))
    if held is not None and held.env_id != batch.env_id:
        raise ValueError(f"held-out demos come from {held.env_id!r}, training demos from {batch.env_id!r}")
    torch.manual_seed(seed)
    d = defaults_for(cost_name)  # also rejects an unknown name before any work
    cfg = {"epochs": d["epochs"] if epochs is None else int(epochs),
           "inner_steps": d["inner_steps"] if inner_steps is None else int(inner_steps),
           "inner_lr": d["inner_lr"] if inner_lr is None else float(inner_lr),
           "outer_lr": d["outer_lr"] if outer_lr is None else float(outer_lr),
           "inner_optimizer": inner_optimizer, "seed": int(seed), "n_demos": len(batch)}
    solver = inner.make(inner_optimizer, steps=cfg["inner_steps"], lr=cfg["inner_lr"])
    model = KinematicModel(dtype=batch.keypoints.dtype)
    kwargs = dict(cost_kwargs or {})
    if issubclass(costs_mod.cost_class(cost_name), DTWRBFCost):
        kwargs["reference"] = dtw_reference
        if dtw_reference == "cv":
            factory = lambda base: costs_mod.make(cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base,
                                                  **kwargs).to(batch.keypoints.dtype)
            ref = choose_dtw_reference(factory, model, solver, batch, epochs=max(1, cfg["epochs"] // 4),
                                       outer_lr=cfg["outer_lr"], seed=seed)
        else:
            ref = slowest(batch)
        batch = align_to(batch, ref)
        cfg["dtw_reference_index"] = ref  # held-out demos stay unaligned: rbf is scored on real timing
    torch.manual_seed(seed)
    cost = costs_mod.make(cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch),
                          **kwargs).to(batch.keypoints.dtype)
    cost.env_id = batch.env_id
    hist = train(cost, model, solver, batch, epochs=cfg["epochs"], outer_lr=cfg["outer_lr"], heldout=held,
                 seed=seed, progress=progress)
    cost.training_info = cfg
    return cost, hist

