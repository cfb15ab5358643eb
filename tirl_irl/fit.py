"""One call from demos to a trained cost: builds the batch, the cost, the model and the inner solver.

``fit(cost_name, demos, settings)`` is ``prepare(...).run()``; ``prepare`` gives the run itself, which the
CLI drives with snapshots so that ``tirl train --resume`` continues an interrupted run bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from tirl_envs.envs.base import MAX_GOAL_OFFSET
from tirl_irl import costs as costs_mod
from tirl_irl import rules
from tirl_irl.align import align_to, slowest
from tirl_irl.costs import Cost
from tirl_irl.data import DemoBatch, base_horizon, from_demos
from tirl_irl.dynamics import KinematicModel
from tirl_irl.rotations import rotated_copies
from tirl_irl.settings import TrainSettings
from tirl_irl.threads import DEFAULT_THREADS, torch_threads
from tirl_irl.train import History, Snapshots, choose_dtw_reference, train

EVAL_EVERY = 10  # epochs between the validation scores of select_epoch="rotated"


def stop_after(epochs: int) -> int:
    """select_epoch="rotated" ends a run once its rotated-copy loss has not reached a new low for a third of
    its epoch budget (3000 of 9000): fixed from the training-demo curves of benchmarks/studies/lambda_mlp_epochs,
    where that loss falls to its low at epochs 2570-5460 (3 seeds) and then rises and stays above it to 9000."""
    return max(EVAL_EVERY, epochs // 3)


def fit(
    cost_name: str,
    demos: Sequence,
    settings: TrainSettings | None = None,
    *,
    heldout: Sequence | None = None,
    seed: int = 0,
    progress: bool = False,
) -> tuple[Cost, History]:
    """Train a cost named ``cost_name`` on ``demos`` (``tirl_envs.demos.Demo`` records of one env).

    ``settings``: a ``TrainSettings``; None gives ``rules.settings_for(cost_name)``, the default rule (gn,
    ours) with its tuned settings. ``rules.settings_for(cost_name, "paper")`` is the paper's setting, and
    ``settings.replace(epochs=...)`` changes one field. The returned cost carries its env id, base horizon
    and training record (``cost.training_info``: the settings and the facts of the run), which its checkpoint
    stores and ``plan`` reads back. ``heldout``: demos whose IRL loss is tracked, never trained on.
    ``progress``: a line with the epoch, the loss and the time left. Runs on 1 torch thread
    (``tirl_irl.threads``).
    """
    return prepare(cost_name, demos, settings, heldout=heldout, seed=seed).run(progress=progress)


@dataclass
class TrainingRun:
    """A prepared training run: the cost (untrained), its solver, batches and training record."""

    cost: Cost
    model: KinematicModel
    solver: object
    batch: DemoBatch
    heldout: DemoBatch | None
    validation: DemoBatch | None
    settings: TrainSettings
    record: dict
    seed: int

    def run(self, *, progress: bool = False, snapshots: Snapshots | None = None) -> tuple[Cost, History]:
        """Train the cost in place; with ``snapshots``, save the state every ``snapshots.every`` epochs and
        resume from the last one saved."""
        s = self.settings
        with torch_threads(DEFAULT_THREADS):
            hist = train(
                self.cost,
                self.model,
                self.solver,
                self.batch,
                epochs=s.epochs,
                outer_lr=s.outer_lr,
                lr_decay=s.lr_decay,
                heldout=self.heldout,
                validation=self.validation,
                select_best=self.validation is not None,
                eval_every=EVAL_EVERY,
                stop_after=None if self.validation is None else self.record["selection"]["stop_after"],
                seed=self.seed,
                progress=progress,
                snapshots=snapshots,
            )
        info = dict(self.record)
        if self.validation is not None:
            info["selection"] = {
                **info["selection"],
                "epochs_trained": hist.selected_epochs,
                "epochs_run": hist.stopped_epochs or s.epochs,
                "rotated_loss": min(hist.validation_loss),
            }
        self.cost.training_info = info
        return self.cost, hist


def prepare(
    cost_name: str,
    demos: Sequence,
    settings: TrainSettings | None = None,
    *,
    heldout: Sequence | None = None,
    seed: int = 0,
) -> TrainingRun:
    """Everything ``fit`` trains with, checked before any training."""
    settings = rules.settings_for(cost_name) if settings is None else settings
    if not isinstance(settings, TrainSettings):
        raise ValueError(
            f"settings must be a tirl_irl.settings.TrainSettings (see rules.settings_for), "
            f"got {type(settings).__name__}"
        )
    settings.check(cost_name)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a whole number >= 0, got {seed!r}")
    batch = demos if isinstance(demos, DemoBatch) else from_demos(demos)
    held = None if heldout is None else (heldout if isinstance(heldout, DemoBatch) else from_demos(heldout))
    if held is not None and (held.env_id, held.backend) != (batch.env_id, batch.backend):
        raise ValueError(
            f"held-out demos come from {held.env_id!r} on {held.backend!r}, training demos from "
            f"{batch.env_id!r} on {batch.backend!r}"
        )
    with torch_threads(DEFAULT_THREADS):
        torch.manual_seed(seed)
        model = KinematicModel(dtype=batch.keypoints.dtype, backend=batch.backend)
        kwargs, record = {}, {}
        if cost_name == "dtw-rbf":
            kwargs["reference"] = settings.dtw_reference
            if settings.dtw_reference == "cv":
                factory = lambda base: costs_mod.make(
                    cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base, **kwargs
                ).to(batch.keypoints.dtype)
                ref = choose_dtw_reference(
                    factory,
                    model,
                    lambda b: rules.solver_for(solver_settings(settings, b)),
                    batch,
                    epochs=max(1, settings.epochs // 4),
                    outer_lr=settings.outer_lr,
                    seed=seed,
                )
            else:
                ref = slowest(batch)
            batch = align_to(batch, ref)
            record["dtw_reference_index"] = ref  # held-out demos stay unaligned: rbf is scored on real timing
        validation = None
        if settings.select_epoch == "rotated":
            validation, angles = rotated_copies(batch, MAX_GOAL_OFFSET)
            record["selection"] = {
                "kind": "rotated",
                "angles_rad": [float(a) for a in angles],
                "eval_every": EVAL_EVERY,
                "stop_after": stop_after(settings.epochs),
            }
        record = {**solver_settings(settings, batch), "seed": int(seed), "n_demos": len(batch), **record}
        solver = rules.solver_for(record)
        if settings.feature_scale is not None:
            kwargs["feature_scale"] = settings.feature_scale
        torch.manual_seed(seed)
        cost = costs_mod.make(
            cost_name, keypoint_dim=batch.keypoint_dim, base_horizon=base_horizon(batch), **kwargs
        ).to(batch.keypoints.dtype)
    cost.env_id = batch.env_id
    return TrainingRun(cost, model, solver, batch, held, validation, settings, record, seed)


def solver_settings(settings: TrainSettings, batch: DemoBatch) -> dict:
    """The settings and what the rule derives from the demos: the Gauss-Newton reference pose, and the arm."""
    d = settings.to_dict()
    if settings.inner_rule == "gn":
        d["reference_q"] = [float(v) for v in rules.reference_pose(batch)]
    if batch.backend != "pybullet":  # the arm of the demos (and of reference_q); absent means PyBullet's
        d["backend"] = batch.backend
    return d
