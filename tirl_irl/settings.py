"""Training settings as one frozen dataclass: what ``fit`` takes, what a checkpoint stores, what the CLI's
flags are made from. ``tirl_irl.rules.settings_for`` gives each (cost, inner rule, profile) its defaults.

Fields that do not apply to a cost or a rule are None (for example ``damping`` under the paper's rule, or
``feature_scale`` for an RBF cost); ``check`` refuses a value where it would be ignored. This module imports
no torch, so ``tirl --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from tirl_irl.names import (
    COST_NAMES,
    DTW_REFERENCES,
    EPOCH_SELECTIONS,
    INNER_OPTIMIZERS,
    INNER_RULES,
    SETTINGS_PROFILES,
)


def _doc(help: str, **cli) -> dict:
    return {"help": help, **cli}


@dataclass(frozen=True, kw_only=True)
class TrainSettings:
    """How a cost is trained. Build it with ``rules.settings_for(cost_name, inner, profile, **changes)``."""

    inner_rule: str = field(
        default="gn",
        metadata=_doc(
            "inner update rule: gn (damped Gauss-Newton, ours) or paper (the paper's gradient step)",
            choices=INNER_RULES,
        ),
    )
    profile: str = field(
        default="tuned",
        metadata=_doc(
            "settings profile: tuned (ours, from training-loss curves) or paper (the paper's)",
            choices=SETTINGS_PROFILES,
        ),
    )
    epochs: int = field(metadata=_doc("outer steps (one batched step on all demos per epoch)", kind="count"))
    inner_steps: int = field(metadata=_doc("inner steps per plan", kind="count"))
    inner_lr: float = field(metadata=_doc("inner step size", kind="positive"))
    outer_lr: float = field(metadata=_doc("outer Adam learning rate", kind="positive"))
    lr_decay: float = field(
        default=1.0, metadata=_doc("the outer lr decays exponentially to this fraction over training", kind="fraction")
    )
    damping: float | None = field(
        default=None,
        metadata=_doc("gn only: damping as a fraction of the largest eigenvalue of J^T J", kind="positive"),
    )
    line_search: bool | None = field(
        default=None, metadata=_doc("gn only: halve each inner step until the cost does not rise", kind="bool")
    )
    inner_optimizer: str | None = field(
        default=None,
        metadata=_doc(
            "paper rule only: sgd (fast path) or a torch.optim name run through higher", choices=INNER_OPTIMIZERS
        ),
    )
    feature_scale: float | None = field(
        default=None,
        metadata=_doc("MLP costs only: the scale on the squared errors (cm^2) at the network's input", kind="positive"),
    )
    select_epoch: str = field(
        default="last",
        metadata=_doc(
            "ours: keep the last epoch, or the one with the lowest IRL loss on rotated copies of the demos",
            choices=EPOCH_SELECTIONS,
        ),
    )
    dtw_reference: str | None = field(
        default=None, metadata=_doc("dtw-rbf only: the demo the others are warped to", choices=DTW_REFERENCES)
    )

    def replace(self, **changes) -> "TrainSettings":
        """A copy with ``changes`` (None values ignored); unknown fields are refused by name."""
        known = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(changes) - known)
        if bad:
            raise ValueError(f"unknown training settings {bad}; known: {sorted(known)}")
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> dict:
        """The settings that apply (the None fields left out), as the checkpoint stores them."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    @classmethod
    def from_dict(cls, d: dict) -> "TrainSettings":
        """The settings part of a checkpoint's ``training`` record (its other keys are facts about the run)."""
        if not isinstance(d, dict):
            raise ValueError(f"training settings must be an object, got {d!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def check(self, cost_name: str) -> "TrainSettings":
        """Refuse values out of range, and values set where they do not apply; names the field."""
        if cost_name not in COST_NAMES:
            raise ValueError(f"unknown cost {cost_name!r}; known costs: {', '.join(COST_NAMES)}")
        _choice("inner_rule", self.inner_rule, INNER_RULES)
        _choice("profile", self.profile, SETTINGS_PROFILES)
        _choice("select_epoch", self.select_epoch, EPOCH_SELECTIONS)
        for name in ("epochs", "inner_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"training settings: {name} must be a whole number >= 1, got {v!r}")
        for name in ("inner_lr", "outer_lr"):
            _positive(name, getattr(self, name))
        if isinstance(self.lr_decay, bool) or not isinstance(self.lr_decay, (int, float)) or not 0 < self.lr_decay <= 1:
            raise ValueError(f"training settings: lr_decay must be in (0, 1], got {self.lr_decay!r}")
        gn = self.inner_rule == "gn"
        _applies("damping", self.damping, gn, "the gn rule")
        _applies("line_search", self.line_search, gn, "the gn rule")
        _applies("inner_optimizer", self.inner_optimizer, not gn, "the paper rule")
        if gn:
            _positive("damping", self.damping)
            if not isinstance(self.line_search, bool):
                raise ValueError(f"training settings: line_search must be true or false, got {self.line_search!r}")
        else:
            _choice("inner_optimizer", self.inner_optimizer, INNER_OPTIMIZERS)
        mlp = "mlp" in cost_name
        _applies("feature_scale", self.feature_scale, mlp, "the MLP costs")
        if mlp:
            _positive("feature_scale", self.feature_scale)
        dtw = cost_name == "dtw-rbf"
        _applies("dtw_reference", self.dtw_reference, dtw, "dtw-rbf")
        if dtw:
            _choice("dtw_reference", self.dtw_reference, DTW_REFERENCES)
        return self


def _choice(name, value, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"training settings: unknown {name} {value!r}; known: {', '.join(allowed)}")


def _positive(name, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"training settings: {name} must be a positive finite number, got {value!r}")


def _applies(name, value, applies: bool, where: str) -> None:
    if applies and value is None:
        raise ValueError(f"training settings: {name} is required under {where}")
    if not applies and value is not None:
        raise ValueError(f"training settings: {name} applies to {where} only, got {value!r}")
