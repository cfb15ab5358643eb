"""One call from demos to a trained cost: builds the batch, the cost, the model and the inner solver."""
from __future__ import annotations

from typing import Sequence

import torch

from tirl_envs.envs.base import MAX_GOAL_OFFSET
from tirl_irl import costs as costs_mod
from tirl_irl import rules
from tirl_irl.align import align_to, slowest
from tirl_irl.augment import rotated_copies, rotation_angles, with_base_rotations
from tirl_irl.costs import Cost, DTWRBFCost
from tirl_irl.data import DemoBatch, base_horizon, from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.names import EPOCH_SELECTIONS, MLP_INITS
from tirl_irl.threads import DEFAULT_THREADS, torch_threads
from tirl_irl.train import History, choose_dtw_reference, train

EVAL_EVERY = 10  # epochs between the validation scores of select_epoch="rotated"


def settings_for(cost_name: str, batch: DemoBatch, *, inner: str = rules.DEFAULT_RULE, settings: str | None = None,
                 **overrides) -> dict:
    """The full training settings: ``rules.defaults_for(cost_name, inner, settings)`` with the non-None
    overrides, plus what the rule derives from the training demos (the Gauss-Newton reference pose)."""
    cfg = {"inner_rule": rules.check_rule(inner), **rules.defaults_for(cost_name, inner, settings)}
    if not costs_mod.is_structured(cost_name):
        cfg.setdefault("mlp_init", "torch")
        cfg.setdefault("feature_scale", costs_mod.DEFAULT_FEATURE_SCALE)
    known = (set(cfg) - {"settings", "inner_rule"}) | ({"inner_optimizer"} if inner == "paper" else {"step_doublings"})
    bad = {k for k, v in overrides.items() if v is not None} - known
    if bad:
        raise ValueError(f"settings {sorted(bad)} do not apply to the {inner!r} rule; it takes {sorted(known)}")
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    if inner == "paper":
        cfg.setdefault("inner_optimizer", "sgd")
    else:
        cfg["reference_q"] = [float(v) for v in rules.reference_pose(batch)]
    return cfg


def fit(cost_name: str, demos: Sequence, *, inner: str = rules.DEFAULT_RULE, settings: str | None = None,
        epochs: int | None = None,
        inner_steps: int | None = None, inner_lr: float | None = None, outer_lr: float | None = None,
        lr_decay: float | None = None, inner_optimizer: str | None = None, damping: float | None = None,
        line_search: bool | None = None, step_doublings: int | None = None, mlp_init: str | None = None,
        feature_scale: float | None = None, dtw_reference: str = "slowest", augment: bool = False,
        select_epoch: str | None = None, heldout: Sequence | None = None, seed: int = 0, progress: bool = False,
        cost_kwargs: dict | None = None, threads: int = DEFAULT_THREADS) -> tuple[Cost, History]:
    """Train a cost named ``cost_name`` on ``demos`` (``tirl_envs.demos.Demo`` records of one env).

    ``inner``: the inner update rule, ``"gn"`` (Gauss-Newton, the default) or ``"paper"`` (the paper's
    gradient step). ``settings``: ``"tuned"`` (ours, the default under gn) or ``"paper"`` (the paper's, the
    default under the paper rule). Unset values take ``rules.defaults_for(cost_name, inner, settings)``. The returned cost
    carries its env id, base horizon and training settings (``cost.training_info``), which its checkpoint
    stores and ``plan`` reads back. ``threads``: torch threads while training (see ``tirl_irl.threads``).
    ``step_doublings`` (gn with line search only; ours, 0 unless set): see ``inner.GaussNewton.max_doublings``.
    ``mlp_init`` (MLP costs only): ``"torch"`` or ``"attractor"`` (ours), see ``costs.MLPCost``; None: the
    settings' choice.
    ``feature_scale`` (MLP costs only): the scale on the squared errors (cm²) at the MLP's input, see
    ``costs.MLPCost``; None: the settings' choice (3e-4 for λ-MLP under gn/tuned, else 1e-3).
    ``augment`` (ours, off by default): train on the demos and 4 copies turned about the arm's first joint to
    span the env's goal range (``tirl_irl.augment``); the angles are recorded in the settings.
    ``select_epoch`` (None: the settings' choice, ``"rotated"`` for the MLP costs' tuned profile under gn,
    else ``"last"``): ``"rotated"`` (ours) scores the IRL loss every 10 epochs on those 4 rotated copies,
    never trained on, and returns the parameters where it was lowest (``training_info["selection"]`` records
    where). With ``augment``, which trains on those copies, it scores the 4 copies at the angles between
    them instead (kind ``"rotated-between"``).
    It exists because training longer fits λ-MLP's 1 cm training range better and its wider goals worse
    (docs/lambda_mlp_epochs.md).
    """
    costs_mod.cost_class(cost_name)  # rejects an unknown name before any work
    if "init" in (cost_kwargs or {}):
        raise ValueError("set the MLP costs' init with fit(mlp_init=...), not cost_kwargs, so the settings record it")
    if mlp_init is not None and mlp_init not in MLP_INITS:
        raise ValueError(f"unknown mlp_init {mlp_init!r}; known: {', '.join(MLP_INITS)}")
    if "feature_scale" in (cost_kwargs or {}):
        raise ValueError("set the MLP costs' feature scale with fit(feature_scale=...), not cost_kwargs, "
                         "so the settings record it")
    if feature_scale is not None:
        if costs_mod.is_structured(cost_name):
            raise ValueError(f"feature_scale applies to the MLP costs only, not {cost_name!r}")
        costs_mod.check_feature_scale(feature_scale)
    if select_epoch is not None and select_epoch not in EPOCH_SELECTIONS:
        raise ValueError(f"unknown select_epoch {select_epoch!r}; known: {', '.join(EPOCH_SELECTIONS)}")
    with torch_threads(threads):
        return _fit(cost_name, demos, inner=inner, settings=settings, epochs=epochs, inner_steps=inner_steps,
                    inner_lr=inner_lr, outer_lr=outer_lr, lr_decay=lr_decay, inner_optimizer=inner_optimizer,
                    damping=damping, line_search=line_search, step_doublings=step_doublings, mlp_init=mlp_init,
                    feature_scale=feature_scale, dtw_reference=dtw_reference, heldout=heldout,
                    seed=seed, progress=progress, cost_kwargs=cost_kwargs, augment=augment, select_epoch=select_epoch)


def _fit(cost_name, demos, *, inner, settings, epochs, inner_steps, inner_lr, outer_lr, lr_decay, inner_optimizer,
         damping, line_search, step_doublings, mlp_init, feature_scale, dtw_reference, heldout, seed, progress,
         cost_kwargs, augment, select_epoch):
    batch = demos if isinstance(demos, DemoBatch) else from_demos(demos)
    held = None if heldout is None else (heldout if isinstance(heldout, DemoBatch) else from_demos(heldout))
    if held is not None and (held.env_id, held.backend) != (batch.env_id, batch.backend):
        raise ValueError(f"held-out demos come from {held.env_id!r} on {held.backend!r}, training demos from "
                         f"{batch.env_id!r} on {batch.backend!r}")
    overrides = {"epochs": epochs, "inner_steps": inner_steps, "inner_lr": inner_lr, "outer_lr": outer_lr,
                 "lr_decay": lr_decay, "inner_optimizer": inner_optimizer, "damping": damping,
                 "line_search": line_search, "step_doublings": step_doublings, "mlp_init": mlp_init,
                 "feature_scale": feature_scale}
    torch.manual_seed(seed)
    model = KinematicModel(dtype=batch.keypoints.dtype, backend=batch.backend)
    kwargs = dict(cost_kwargs or {})
    extra = {}
    if issubclass(costs_mod.cost_class(cost_name), DTWRBFCost):
        kwargs["reference"] = dtw_reference
        if dtw_reference == "cv":
            factory = lambda base: costs_mod.make(cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base,
                                                  **kwargs).to(batch.keypoints.dtype)
            cfg = settings_for(cost_name, batch, inner=inner, settings=settings, **overrides)
            ref = choose_dtw_reference(factory, model, lambda b: rules.solver_for(
                settings_for(cost_name, b, inner=inner, settings=settings, **overrides)), batch,
                epochs=max(1, cfg["epochs"] // 4), outer_lr=cfg["outer_lr"], seed=seed)
        else:
            ref = slowest(batch)
        batch = align_to(batch, ref)
        extra["dtw_reference_index"] = ref  # held-out demos stay unaligned: rbf is scored on real timing
    select = select_epoch or rules.defaults_for(cost_name, inner, settings).get("select_epoch", "last")
    validation = None
    if select == "rotated":  # with augment, on the copies between the trained ones (never trained on)
        validation, angles = rotated_copies(batch, MAX_GOAL_OFFSET, between=augment)
        extra["selection"] = {"kind": "rotated-between" if augment else "rotated",
                              "angles_rad": [float(a) for a in angles], "eval_every": EVAL_EVERY}
    if augment:
        angles = rotation_angles(batch, MAX_GOAL_OFFSET)
        batch = with_base_rotations(batch, angles)
        extra["augment"] = {"kind": "base-rotations", "angles_rad": [float(a) for a in angles]}
    cfg = {**settings_for(cost_name, batch, inner=inner, settings=settings, **overrides), "seed": int(seed),
           "n_demos": len(batch) // (len(extra["augment"]["angles_rad"]) if augment else 1),
           **extra, "select_epoch": select}
    if batch.backend != "pybullet":  # the arm of the demos (and of reference_q); absent means PyBullet's
        cfg["backend"] = batch.backend
    solver = rules.solver_for(cfg)
    if "mlp_init" in cfg:
        kwargs["init"], kwargs["feature_scale"] = cfg["mlp_init"], cfg["feature_scale"]
    torch.manual_seed(seed)
    cost = costs_mod.make(cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch),
                          **kwargs).to(batch.keypoints.dtype)
    cost.env_id = batch.env_id
    hist = train(cost, model, solver, batch, epochs=cfg["epochs"], outer_lr=cfg["outer_lr"],
                 lr_decay=cfg["lr_decay"], heldout=held, validation=validation, select_best=validation is not None,
                 eval_every=EVAL_EVERY, seed=seed, progress=progress)
    if validation is not None:
        cfg["selection"].update(epochs_trained=hist.selected_epochs, rotated_loss=min(hist.validation_loss))
    cost.training_info = cfg
    return cost, hist
