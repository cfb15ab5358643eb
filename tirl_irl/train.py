"""Bi-level model-based IRL (the paper's Algorithm 2), batched over demos of different lengths.

For each demo: goal = its final keypoints, lambda = |tau_base| / T_demo, actions start at zero. The inner
solver takes K steps on the actions under the current cost, keeping the graph; the outer loop takes an
Adam step on the cost's parameters to lower the IRL loss, the MSE (cm^2) between planned and demo keypoints
over that demo's own horizon.

One epoch is one outer step on the mean IRL loss over all training demos, computed in one padded batch
(the paper steps once per demo; batching is what makes the loop fast, see ``benchmarks/perf_train.py``).

The settings per cost and inner rule live in ``tirl_irl.rules.settings_for``. ``lr_decay`` is an
exponential schedule: the outer lr falls smoothly to ``lr_decay`` times its start over the epochs.

``validation`` (ours): a second batch scored every ``eval_every`` epochs; with ``select_best`` the cost
ends with the parameters of its lowest validation loss, and ``stop_after`` ends the run once that loss has
not reached a new low for that many epochs (a later epoch could only have replaced the returned parameters
by beating the low).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save as st_save
from tqdm.auto import tqdm

from tirl_envs import same_task
from tirl_envs.demos import atomic_write_bytes
from tirl_irl.adam import Adam
from tirl_irl.costs import Cost
from tirl_irl.data import DemoBatch
from tirl_irl.dynamics import DynamicsModel
from tirl_irl.linear_plan import LinearPlan
from tirl_irl.plan import held_start, optimise


def irl_loss(z_pred: torch.Tensor, batch: DemoBatch) -> torch.Tensor:
    """Per-demo IRL loss (B,): mean over steps 1..T_i and coordinates of (z_pred - z_demo)^2, cm^2."""
    per_step = ((z_pred[:, 1:] - batch.keypoints[:, 1:]) ** 2).mean(-1)
    return (per_step * batch.mask).sum(1) / batch.mask.sum(1)


def outer_loss(cost: Cost, model: DynamicsModel, solver, batch: DemoBatch, *, start=None) -> torch.Tensor:
    """Mean IRL loss of the plans made through the (differentiable) inner loop. ``start``: see ``optimise``."""
    z, _, _ = optimise(
        cost, model, solver, batch.q0, batch.goals, batch.horizons, batch.mask, create_graph=True, start=start
    )
    return irl_loss(z, batch).mean()


def evaluate_loss(cost: Cost, model: DynamicsModel, solver, batch: DemoBatch) -> float:
    """IRL loss of plans on (e.g. held-out) demos; no outer graph is kept."""
    with torch.enable_grad():
        z, _, _ = optimise(cost, model, solver, batch.q0, batch.goals, batch.horizons, batch.mask, create_graph=False)
    return float(irl_loss(z.detach(), batch).mean())


@dataclass
class History:
    train_loss: list[float] = field(default_factory=list)
    heldout_loss: list[float] = field(default_factory=list)
    heldout_epochs: list[int] = field(default_factory=list)
    validation_loss: list[float] = field(default_factory=list)
    validation_epochs: list[int] = field(default_factory=list)  # outer steps taken before each evaluation
    selected_epochs: int | None = None  # outer steps behind the returned parameters (None: all of them)
    stopped_epochs: int | None = None  # outer steps run when ``stop_after`` ended the run (None: all)
    #: outer steps whose loss and gradient came in closed form (``tirl_irl.linear_plan``); the others went
    #: through autograd (every step of the MLP costs; a structured cost's steps only where the model gives no
    #: clamp pass-through and its plan reached a joint limit)
    closed_form_epochs: int = 0

    def to_dict(self) -> dict:
        return {
            "train_loss": self.train_loss,
            "heldout_loss": self.heldout_loss,
            "heldout_epochs": self.heldout_epochs,
            "validation_loss": self.validation_loss,
            "validation_epochs": self.validation_epochs,
            "selected_epochs": self.selected_epochs,
            "stopped_epochs": self.stopped_epochs,
            "closed_form_epochs": self.closed_form_epochs,
        }


@dataclass(frozen=True)
class Snapshots:
    """Save the training state to ``path`` every ``every`` epochs (atomically: safetensors tensors and JSON
    values, no pickles); ``train`` resumes from ``path`` when it exists and was made by the same run
    (``run_id``: anything that tells runs apart, e.g. a digest of the settings, demos and seed)."""

    path: Path
    every: int
    run_id: str
    #: what the run is, field by field (JSON values), so that a snapshot of another run can name what differs
    describe: dict | None = None

    def __post_init__(self):
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ValueError(f"snapshots need every >= 1 epochs, got {self.every!r}")

    def save(self, epoch: int, cost: Cost, opt: Adam, hist: "History", best) -> None:
        adam_tensors, adam_values = opt.state_dict()
        tensors = {f"cost.{k}": v.detach().contiguous() for k, v in cost.state_dict().items()}
        tensors |= {f"adam.{k}": v.contiguous() for k, v in adam_tensors.items()}
        if best[1] is not None:
            tensors |= {f"best.{k}": v.contiguous() for k, v in best[1].items()}
        values = {
            "run_id": self.run_id,
            "epoch": epoch,
            "adam": adam_values,
            "history": hist.to_dict(),
            "best_loss": best[0] if best[1] is not None else None,
            "describe": self.describe,
        }
        atomic_write_bytes(self.path, st_save(tensors, metadata={"tirl": json.dumps(values)}))

    def load(self):
        """(epoch, tensors, values) of the saved state, or None when there is none."""
        if not os.path.exists(self.path):
            return None
        try:
            with safe_open(self.path, framework="pt") as f:
                values = json.loads(f.metadata()["tirl"])
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:  # a damaged snapshot is refused, not silently restarted
            raise ValueError(f"{self.path}: not a readable training snapshot ({type(e).__name__}: {e})") from None
        if not isinstance(values, dict):
            raise ValueError(f"{self.path}: a damaged training snapshot (its values are not an object)")
        if values.get("run_id") != self.run_id:
            theirs, ours = values.get("describe"), self.describe
            differ = (
                sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
                if isinstance(theirs, dict) and isinstance(ours, dict)
                else []
            )
            what = (
                f" ({', '.join(f'{k}: {theirs.get(k)!r} there, {ours.get(k)!r} here' for k in differ)})"
                if differ
                else ""
            )
            raise ValueError(
                f"{self.path}: the snapshot belongs to another run{what or ' (other settings, demos or seed)'}; "
                "resume with the same flags, or --force to start again"
            )
        epoch = values.get("epoch")
        if isinstance(epoch, bool) or not isinstance(epoch, int):
            raise ValueError(f"{self.path}: a damaged training snapshot (epoch {epoch!r} is not a whole number)")
        return epoch, tensors, values


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``train``: the epochs completed, and the epoch the snapshot file holds (None: none)."""

    def __init__(self, epoch: int, epochs: int, snapshot_epoch: int | None):
        super().__init__(f"interrupted at epoch {epoch} of {epochs}")
        self.epoch, self.epochs, self.snapshot_epoch = epoch, epochs, snapshot_epoch


def _restore(saved, cost: Cost, opt: Adam, epochs: int, path) -> tuple[int, "History", tuple]:
    """The state of a snapshot, checked before any of it is used: one line naming what is damaged."""
    first, tensors, values = saved

    def damaged(what: str):
        return ValueError(f"{path}: a damaged training snapshot ({what}); --force starts the run again")

    if not 0 < first < epochs:
        raise damaged(f"epoch {first} is outside this run's 1..{epochs - 1}")
    pick = lambda prefix: {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    own = cost.state_dict()
    got = pick("cost.")
    if set(got) != set(own):
        raise damaged(f"cost tensors {sorted(set(got) ^ set(own))} missing or extra")
    for k, v in got.items():
        if v.shape != own[k].shape or not torch.isfinite(v).all():
            raise damaged(f"cost tensor {k!r} has shape {tuple(v.shape)} (want {tuple(own[k].shape)}) or is not finite")
    adam = pick("adam.")
    for i, prm in enumerate(opt.params):
        for m in ("m", "v"):
            t = adam.get(f"{m}.{i}")
            if t is None or t.shape != prm.shape or not torch.isfinite(t).all():
                raise damaged(f"optimiser moment {m}.{i} is missing, misshapen or not finite")
    try:
        hist = History(**values["history"])
        steps, lr = values["adam"]["steps"], float(values["adam"]["lr"])
        bad_hist = len(hist.train_loss) != first or not all(isinstance(x, (int, float)) for x in hist.train_loss)
        bad_steps = len(steps) != len(opt.params) or not all(isinstance(x, int) and 0 <= x for x in steps)
    except (KeyError, TypeError, ValueError) as e:
        raise damaged(f"history or optimiser values unreadable: {type(e).__name__}") from None
    if bad_hist:
        raise damaged(f"its history holds {len(hist.train_loss)} losses for {first} epochs")
    if bad_steps or not (lr > 0 and math.isfinite(lr)):
        raise damaged("optimiser step counts or lr out of range")
    best = (float("inf"), None)
    if values.get("best_loss") is not None:
        b = pick("best.")
        if set(b) != set(own) or any(b[k].shape != own[k].shape for k in b):
            raise damaged("the kept best parameters do not match the cost")
        best = (float(values["best_loss"]), b)
    with torch.no_grad():
        cost.load_state_dict(got, strict=True)
    opt.load_state_dict(adam, values["adam"])
    return first, hist, best


def check_batch(cost: Cost, batch: DemoBatch, what: str = "demos") -> None:
    if batch.keypoint_dim != cost.keypoint_dim:
        raise ValueError(f"{what} have keypoint size {batch.keypoint_dim}, the cost expects {cost.keypoint_dim}")
    if cost.env_id is not None and batch.env_id is not None and not same_task(batch.env_id, cost.env_id):
        raise ValueError(f"{what} come from {batch.env_id!r} but the cost belongs to {cost.env_id!r}")


def train(
    cost: Cost,
    model: DynamicsModel,
    solver,
    demos: DemoBatch,
    *,
    epochs: int,
    outer_lr: float = 1e-3,
    lr_decay: float = 1.0,
    heldout: DemoBatch | None = None,
    validation: DemoBatch | None = None,
    select_best: bool = False,
    eval_every: int = 10,
    stop_after: int | None = None,
    seed: int = 0,
    progress: bool = False,
    snapshots: Snapshots | None = None,
) -> History:
    """Train ``cost`` in place on ``demos`` (already aligned for dtw-rbf; see ``fit``). Deterministic per seed.

    ``heldout`` and ``validation`` are both scored every ``eval_every`` epochs (and after the last);
    ``select_best`` restores the parameters of the lowest validation loss at the end; ``stop_after`` (with
    ``select_best``) stops once no new lowest validation loss came for that many epochs. ``snapshots``: save
    the state every few epochs, and resume from a saved one; the result is bitwise that of one run."""
    if epochs < 0:
        raise ValueError(f"epochs must be >= 0, got {epochs}")
    if not 0 < lr_decay <= 1:
        raise ValueError(f"lr_decay must be in (0, 1], got {lr_decay!r}")
    if not (isinstance(eval_every, int) and eval_every >= 1):
        raise ValueError(f"eval_every must be a positive int, got {eval_every!r}")
    if select_best and (validation is None or epochs < 1):
        raise ValueError("select_best needs a validation batch and at least one epoch")
    if stop_after is not None and not (select_best and isinstance(stop_after, int) and stop_after >= 1):
        raise ValueError(f"stop_after needs select_best and a positive number of epochs, got {stop_after!r}")
    check_batch(cost, demos)
    if heldout is not None:
        check_batch(cost, heldout, "held-out demos")
    if validation is not None:
        check_batch(cost, validation, "validation demos")
    torch.manual_seed(seed)
    opt = Adam(cost.parameters(), lr=outer_lr)  # torch.optim.Adam's update, without its import of torch._dynamo
    gamma = lr_decay ** (1.0 / max(epochs, 1))
    hist = History()
    best = (float("inf"), None)
    start = held_start(model, demos.q0, demos.n_steps)  # the same every epoch
    closed_form = LinearPlan.build(cost, model, solver, demos, start=start)  # None: autograd every epoch
    first = 0
    saved = snapshots.load() if snapshots is not None else None
    if saved is not None:
        first, hist, best = _restore(saved, cost, opt, epochs, snapshots.path)
    snapshot_epoch = None
    bar = tqdm(
        range(first, epochs),
        desc=f"train {cost.name}",
        disable=not progress,
        leave=True,  # the last line stays: epochs, the final loss and the time taken
        mininterval=0.5,
        initial=first,
        total=epochs,
        unit="epoch",
    )
    epoch = first
    try:
        for epoch in bar:
            opt.zero_grad(set_to_none=True)
            loss = None if closed_form is None else closed_form.loss_and_grad()
            if loss is not None:
                hist.closed_form_epochs += 1
            else:
                loss = outer_loss(cost, model, solver, demos, start=start)
                if torch.isfinite(loss):
                    loss.backward()
            if not torch.isfinite(loss):
                raise FloatingPointError(f"IRL loss became {loss.item()} at epoch {epoch}; lower the inner lr")
            opt.step()
            cost.project_()
            if gamma != 1.0:
                for group in opt.param_groups:
                    group["lr"] *= gamma
            hist.train_loss.append(float(loss.detach()))
            if heldout is not None and (epoch % eval_every == 0 or epoch == epochs - 1):
                hist.heldout_loss.append(evaluate_loss(cost, model, solver, heldout))
                hist.heldout_epochs.append(epoch)
            if validation is not None and ((epoch + 1) % eval_every == 0 or epoch == epochs - 1):
                val = evaluate_loss(cost, model, solver, validation)
                hist.validation_loss.append(val)
                hist.validation_epochs.append(epoch + 1)
                if select_best and val < best[0]:  # a NaN never wins, so a diverged epoch is never kept
                    best = (val, {k: v.detach().clone() for k, v in cost.state_dict().items()})
                    hist.selected_epochs = epoch + 1
                if (
                    stop_after is not None
                    and epoch + 1 - (hist.selected_epochs or 0) >= stop_after
                    and epoch + 1 < epochs
                ):
                    hist.stopped_epochs = epoch + 1
                    break
            bar.set_postfix(loss=f"{hist.train_loss[-1]:.3f}", refresh=epoch + 1 == epochs)
            if snapshots is not None and (epoch + 1) % snapshots.every == 0 and epoch + 1 < epochs:
                snapshots.save(epoch + 1, cost, opt, hist, best)
                snapshot_epoch = epoch + 1
    except KeyboardInterrupt:
        bar.close()
        if snapshots is not None:  # what the file holds (Ctrl-C may come while it is written)
            try:
                snapshot_epoch = (snapshots.load() or (None,))[0]
            except ValueError:
                snapshot_epoch = None
        raise TrainingInterrupted(len(hist.train_loss), epochs, snapshot_epoch) from None
    bar.close()
    if select_best:
        if best[1] is None:
            raise FloatingPointError("the validation loss was never finite; nothing to select")
        cost.load_state_dict(best[1])
    return hist


def choose_dtw_reference(
    cost_factory, model, solver_factory, demos: DemoBatch, *, epochs: int, outer_lr: float, seed: int
) -> int:
    """Cross-validated DTW reference: for each candidate, 2-fold train on aligned demos, score held-out IRL loss."""
    from tirl_irl.align import align_to

    n = len(demos)
    if n < 2:
        return 0
    rng = np.random.default_rng(seed)
    folds = np.array_split(rng.permutation(n), 2)
    scores = []
    for ref in range(n):
        aligned = align_to(demos, ref)
        total = 0.0
        for k in range(2):
            tr, te = folds[1 - k], folds[k]
            c = cost_factory(float(aligned.horizons[0]))
            solver = solver_factory(aligned.select(tr))  # its reference pose from the training fold only
            train(c, model, solver, aligned.select(tr), epochs=epochs, outer_lr=outer_lr, seed=seed)
            total += evaluate_loss(c, model, solver, aligned.select(te))
        scores.append(total)
    return int(np.argmin(scores))
