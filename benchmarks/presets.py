"""Benchmark presets: dataclasses at the edge. ``tirl bench`` flags override their fields."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tirl_envs import ENVS
from tirl_envs.robot import BACKENDS
from tirl_envs.envs.base import MAX_GOAL_OFFSET, check_control_hz, check_duration
from tirl_irl.costs import COST_NAMES, check_feature_scale
from tirl_irl.names import BASELINE_NAMES, EPOCH_SELECTIONS, MLP_INITS
from tirl_irl.rules import INNER_RULES, SETTINGS_PROFILES, default_profile


@dataclass(frozen=True)
class Variant:
    """How a cell is trained and run: the inner rule, the settings profile, the env's compliance, and whether
    the training demos get rotated copies (``augment``, ours: ``tirl_irl.augment``; label suffix ``/rot``).

    ``inner="none"`` marks the rows without a cost: the naive movers (``settings="none"``, label ``naive``)
    and the baselines trained on the demos (``settings="baseline"``, label ``baseline``)."""
    inner: str = "gn"
    settings: str = "tuned"
    compliant: bool = True
    augment: bool = False

    @property
    def label(self) -> str:
        if self.inner == "none":
            base = "naive" if self.settings == "none" else self.settings
        else:
            base = f"{self.inner}/{self.settings}"
        return base + ("" if self.compliant else "/stiff") + ("/rot" if self.augment else "")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        if not self.augment:
            del d["augment"]  # cells from before the field existed keep their config hashes
        return d

    @property
    def slug(self) -> str:
        return self.label.replace("/", "-")

    def validate(self) -> "Variant":
        if self.inner == "none":
            if self.augment:
                raise ValueError("augment applies to learned costs; a variant without an inner rule has none")
            if self.settings not in ("none", "baseline"):
                raise ValueError(f"a variant without an inner rule is 'none' (naive) or 'baseline', got "
                                 f"{self.settings!r}")
        else:
            if self.inner not in INNER_RULES:
                raise ValueError(f"unknown inner rule {self.inner!r}; known: {', '.join(INNER_RULES)}")
            if self.settings not in SETTINGS_PROFILES:
                raise ValueError(f"unknown settings {self.settings!r}; known: {', '.join(SETTINGS_PROFILES)}")
        return self


def variant_for(rule: str) -> Variant:
    """A rule with its default settings profile, in the compliant env: ``gn`` -> gn/tuned, ``paper`` -> paper/paper."""
    return Variant(rule, default_profile(rule), True).validate()


#: Ours and the paper's setting, side by side.
MAIN_VARIANTS = (Variant("gn", "tuned", True), Variant("paper", "paper", True))
#: Inner rule x training settings x compliance, every combination (ours first, the first build last).
ABLATION_VARIANTS = tuple(Variant(i, s, c) for c in (True, False) for i in ("gn", "paper") for s in ("tuned", "paper"))


@dataclass(frozen=True)
class Preset:
    name: str
    envs: tuple[str, ...] = ("TIRL-Place-v0", "TIRL-PegHole-v0")
    costs: tuple[str, ...] = COST_NAMES
    contexts: tuple[str, ...] = ("a", "b", "c")
    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[Variant, ...] = MAIN_VARIANTS
    naive: bool = True  # add the naive movers' floor rows
    baselines: tuple[str, ...] = BASELINE_NAMES  # rows trained on the same demos without IRL (bc)
    bc_epochs: int | None = None  # None: tirl_irl.bc.DEFAULT_SETTINGS
    epochs_structured: int | None = None  # None: the variant's settings (tirl_irl.rules.defaults_for)
    epochs_mlp: int | None = None
    #: How the costs pick their returned epoch (``fit(select_epoch=...)``); None: each variant's settings.
    select_epoch: str | None = None
    #: Ours: longer inner steps for the rules with line search (``fit(step_doublings=...)``, ``inner.GaussNewton``);
    #: None: each variant's settings (none doubles). Costs without line search ignore it.
    step_doublings: int | None = None
    #: How the MLP costs start (``fit(mlp_init=...)``); None: each variant's settings.
    mlp_init: str | None = None
    #: The MLP costs' scale on squared errors (``fit(feature_scale=...)``); None: each variant's settings.
    mlp_feature_scale: float | None = None
    durations: tuple[float, ...] = (2.0, 3.0, 4.0, 5.0, 6.0)
    bins_cm: tuple[float, ...] = (1.0, 3.0, 5.0)
    goals_per_bin: int = 10
    task_seed: int = 0  # the test tasks are the same for every cell
    eval_train: bool = True
    #: The simulators whose demos train a cell and which execute its home evaluation (5 Hz).
    backends: tuple[str, ...] = ("pybullet",)
    #: Extra evaluations of every cost cell on the same test tasks: (where, control_hz), where "home" is the
    #: training simulator and "other" the other backend, planned with that backend's arm (the transfer tables).
    transfer: tuple[tuple[str, float], ...] = ()

    def validate(self) -> "Preset":
        for e in self.envs:
            if e not in ENVS:
                raise ValueError(f"unknown env {e!r}; known: {sorted(ENVS)}")
        for c in self.costs:
            if c not in COST_NAMES:
                raise ValueError(f"unknown cost {c!r}; known: {', '.join(COST_NAMES)}")
        for b in self.baselines:
            if b not in BASELINE_NAMES:
                raise ValueError(f"unknown baseline {b!r}; known: {', '.join(BASELINE_NAMES)}")
        if not self.variants:
            raise ValueError("a preset needs at least one variant")
        for v in self.variants:
            v.validate()
        for c in self.contexts:
            if c not in ("a", "b", "c"):
                raise ValueError(f"unknown context {c!r}; known: a, b, c")
        if not (self.envs and self.costs and self.contexts and self.seeds):
            raise ValueError("a preset needs at least one env, cost, context and seed")
        if self.goals_per_bin < 1:
            raise ValueError(f"goals_per_bin must be >= 1, got {self.goals_per_bin}")
        if not self.durations or not self.bins_cm:
            raise ValueError("a preset needs at least one test duration and one goal bin")
        for d in self.durations:
            check_duration(d)
        for b in self.bins_cm:
            if not 0 < b <= 100 * MAX_GOAL_OFFSET:
                raise ValueError(f"goal bins must be in (0, {100 * MAX_GOAL_OFFSET:g}] cm, got {b!r}")
        if not self.backends or any(b not in BACKENDS for b in self.backends):
            raise ValueError(f"backends must be a non-empty subset of {list(BACKENDS)}, got {self.backends!r}")
        for where, hz in self.transfer:
            if where not in ("home", "other"):
                raise ValueError(f"a transfer target is ('home' or 'other', control_hz), got {(where, hz)!r}")
            check_control_hz(hz)
        if self.select_epoch is not None and self.select_epoch not in EPOCH_SELECTIONS:
            raise ValueError(f"unknown select_epoch {self.select_epoch!r}; known: {', '.join(EPOCH_SELECTIONS)}")
        if self.mlp_init is not None and self.mlp_init not in MLP_INITS:
            raise ValueError(f"unknown mlp_init {self.mlp_init!r}; known: {', '.join(MLP_INITS)}")
        if self.mlp_feature_scale is not None:
            check_feature_scale(self.mlp_feature_scale)
        if self.step_doublings is not None and (not isinstance(self.step_doublings, int) or self.step_doublings < 0):
            raise ValueError(f"step_doublings must be an integer >= 0, got {self.step_doublings!r}")
        for v in (self.epochs_structured, self.epochs_mlp, self.bc_epochs):
            if v is not None and v < 1:
                raise ValueError(f"epochs must be >= 1, got {v}")
        return self

    def epochs_for(self, cost: str) -> int | None:
        return self.epochs_mlp if "mlp" in cost else self.epochs_structured

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PRESETS: dict[str, Preset] = {
    # What `make bench` runs: one seed, context c, each variant's own (converged) settings, 27 test tasks;
    # ~4 min on 2 cores (3.5 min on 2026-12-16). (At 300 epochs the Gauss-Newton costs are far from converged: see train_curves.)
    "quick": Preset(name="quick", contexts=("c",), seeds=(0,), durations=(2.0, 4.0, 6.0), goals_per_bin=3),
    # The paper's protocol: 3 seeds, contexts a/b/c, 150 test tasks; ours (gn) beside the paper's setting.
    "paper": Preset(name="paper"),
    # The paper's rule with our tuned settings (chosen per rule from training-loss curves): every cost, context c,
    # 3 seeds, the paper preset's test tasks; the paper rule at its best beside the baselines under it.
    "paper-tuned": Preset(name="paper-tuned", contexts=("c",), variants=(Variant("paper", "tuned", True),),
                          baselines=(), naive=False),
    # The ablation: seed 0, context c, both envs, the lambda costs under every variant of ABLATION_VARIANTS.
    "ablation": Preset(name="ablation", costs=("lambda-rbf", "lambda-mlp"), contexts=("c",), seeds=(0,),
                       variants=ABLATION_VARIANTS, baselines=()),
    # Transfer (issue 10): every cost trained on each simulator's demos (seed 0, context c), executed in its own
    # simulator at 5 Hz (home), in the other simulator with the other arm, and at home at 10 and 20 Hz.
    "transfer": Preset(name="transfer", contexts=("c",), seeds=(0,), variants=(Variant("gn", "tuned", True),),
                       baselines=(), backends=("pybullet", "mujoco"),
                       transfer=(("other", 5.0), ("home", 10.0), ("home", 20.0))),
    # Ours: the costs trained on the demos and 4 copies turned about the arm's first joint to span the env's goal
    # range (tirl_irl.augment), context c, 3 seeds, both envs; compare with the paper preset's gn/tuned rows.
    "augment": Preset(name="augment", costs=("rbf", "lambda-rbf", "mlp", "lambda-mlp"), contexts=("c",),
                      variants=(Variant("gn", "tuned", True, augment=True),), baselines=(), naive=False),
    # For tests: the whole pipeline in well under a minute.
    "micro": Preset(name="micro", envs=("TIRL-Place-v0",), costs=("rbf", "lambda-rbf"), contexts=("b",),
                    seeds=(0,), epochs_structured=5, epochs_mlp=5, bc_epochs=20, durations=(2.0, 4.0), bins_cm=(1.0, 5.0),
                    goals_per_bin=1),
}


def get(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]


def override(preset: Preset, **changes) -> Preset:
    """A copy with the given (non-None) fields replaced, validated."""
    fields = {f.name for f in dataclasses.fields(Preset)}
    bad = set(changes) - fields
    if bad:
        raise ValueError(f"unknown preset fields {sorted(bad)}")
    return dataclasses.replace(preset, **{k: v for k, v in changes.items() if v is not None}).validate()
