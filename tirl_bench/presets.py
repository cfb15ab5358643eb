"""Benchmark presets: dataclasses at the edge. ``tirl bench`` flags override their fields."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tirl_envs import ENVS, LATEST_ENVS
from tirl_envs.envs.base import MAX_GOAL_OFFSET, check_control_hz, check_duration
from tirl_envs.robot import BACKENDS
from tirl_envs.spec import CONTEXTS, PAPER_BINS_CM, PAPER_DURATIONS, PAPER_GOALS_PER_BIN, SPLITS
from tirl_irl.names import BASELINE_NAMES, COST_NAMES, INNER_RULES, PRIMITIVE_NAMES, SETTINGS_PROFILES
from tirl_irl.settings import TrainSettings


@dataclass(frozen=True)
class Variant:
    """How a cell is trained and run: the inner rule, the settings profile and the env's compliance.

    ``inner="none"`` marks the rows without a cost: the naive movers (``settings="none"``, label ``naive``),
    the baselines trained on the demos (``settings="baseline"``, label ``baseline``) and the movement
    primitives fitted to them (``settings="primitive"``, label ``primitive``)."""

    inner: str = "gn"
    settings: str = "tuned"
    compliant: bool = True
    #: How a cost's plans end: ``plain`` (the paper's) or ``goal-exact`` (ours, ``tirl_irl.goal_exact``).
    finish: str = "plain"

    @property
    def label(self) -> str:
        if self.inner == "none":
            base = {"none": "naive", "expert": "scripted"}.get(self.settings, self.settings)
        else:
            base = f"{self.inner}/{self.settings}" + ("/goal-exact" if self.finish == "goal-exact" else "")
        return base + ("" if self.compliant else "/stiff")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def slug(self) -> str:
        return self.label.replace("/", "-")

    def validate(self) -> "Variant":
        if self.finish not in ("plain", "goal-exact"):
            raise ValueError(f"finish must be 'plain' or 'goal-exact', got {self.finish!r}")
        if self.inner == "none":
            if self.finish != "plain":
                raise ValueError("only a cost's plans can be goal-exact; a variant without an inner rule is plain")
            if self.settings not in ("none", "baseline", "primitive", "expert"):
                raise ValueError(
                    "a variant without an inner rule is 'none' (naive), 'baseline', 'primitive' or 'expert', "
                    f"got {self.settings!r}"
                )
        else:
            if self.inner not in INNER_RULES:
                raise ValueError(f"unknown inner rule {self.inner!r}; known: {', '.join(INNER_RULES)}")
            if self.settings not in SETTINGS_PROFILES:
                raise ValueError(f"unknown settings {self.settings!r}; known: {', '.join(SETTINGS_PROFILES)}")
        return self


def variant_for(rule: str) -> Variant:
    """A rule with its default settings profile, in the compliant env: ``gn`` -> gn/tuned, ``paper`` -> paper/paper."""
    from tirl_irl.rules import default_profile  # torch: imported when used, so `tirl --help` stays light

    return Variant(rule, default_profile(rule), True).validate()


#: Ours, the paper's setting, and ours with goal-exact plans (the same training as ours: the grid trains it once).
MAIN_VARIANTS = (
    Variant("gn", "tuned", True),
    Variant("paper", "paper", True),
    Variant("gn", "tuned", True, "goal-exact"),
)
#: Inner rule x training settings x compliance, every combination (ours first, the first build last).
ABLATION_VARIANTS = tuple(Variant(i, s, c) for c in (True, False) for i in ("gn", "paper") for s in ("tuned", "paper"))


#: The controllers a preset can run methods under (each method runs those of its own that the preset names).
CONTROLLERS = ("open-loop", "replan", "online", "online-feedback", "online-stop")


@dataclass(frozen=True)
class Preset:
    name: str
    envs: tuple[str, ...] = LATEST_ENVS
    costs: tuple[str, ...] = COST_NAMES
    contexts: tuple[str, ...] = CONTEXTS
    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[Variant, ...] = MAIN_VARIANTS
    naive: bool = True  # add the naive movers' floor rows
    baselines: tuple[str, ...] = BASELINE_NAMES  # rows trained on the same demos without IRL (bc)
    #: Movement primitives fitted to the same demos (``tirl_irl.primitives``): DMPs and a ProMP.
    primitives: tuple[str, ...] = PRIMITIVE_NAMES
    bc_epochs: int | None = None  # None: tirl_irl.bc.DEFAULT_SETTINGS
    #: Changes to the costs' training settings, as (field of ``TrainSettings``, value) pairs, applied where the
    #: field applies (e.g. ``feature_scale`` to the MLP costs only); a field named ``mlp.F`` or ``structured.F``
    #: changes F for that kind of cost only, after the unscoped changes. () keeps each variant's settings.
    train_changes: tuple[tuple[str, object], ...] = ()
    durations: tuple[float, ...] = PAPER_DURATIONS
    bins_cm: tuple[float, ...] = PAPER_BINS_CM
    goals_per_bin: int = PAPER_GOALS_PER_BIN
    task_seed: int = 0  # the test tasks are the same for every cell
    eval_train: bool = True
    #: The simulators whose demos train a cell and which execute its home evaluation (5 Hz).
    backends: tuple[str, ...] = ("pybullet",)
    #: Extra evaluations of every cost cell on the same test tasks: (where, control_hz), where "home" is the
    #: training simulator and "other" the other backend, planned with that backend's arm (the transfer tables).
    transfer: tuple[tuple[str, float], ...] = ()
    #: The robustness tables: every cell is also run under each of these perturbations
    #: (``tirl_envs.perturbations.NAMES``), once per controller it has, learned costs under each of
    #: ``controllers`` (and replanning without a perturbation too); ``expert`` adds the expert's rows.
    perturbations: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ("open-loop",)
    expert: bool = False
    #: The headroom tables (``hard.md``): every cell also runs on each of these splits
    #: (``tirl_envs.splits.SPLITS``, ``goals_per_bin`` goals per duration and bin), once per controller it has
    #: that ``controllers`` names (its first one if none).
    splits: tuple[str, ...] = ()
    #: One line for ``tirl bench --help``: what the preset is, its size and its run time.
    about: str = ""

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
        for b in self.primitives:
            if b not in PRIMITIVE_NAMES:
                raise ValueError(f"unknown primitive {b!r}; known: {', '.join(PRIMITIVE_NAMES)}")
        if not self.variants:
            raise ValueError("a preset needs at least one variant")
        for v in self.variants:
            v.validate()
        for c in self.contexts:
            if c not in CONTEXTS:
                raise ValueError(f"unknown context {c!r}; known: {', '.join(CONTEXTS)}")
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
        fields = {f.name for f in dataclasses.fields(TrainSettings)}
        for name, _ in self.train_changes:
            if (
                name.split(".", 1)[-1] not in fields
                or name.count(".") > 1
                or ("." in name and name.split(".")[0] not in ("mlp", "structured"))
            ):
                raise ValueError(f"unknown training setting {name!r}; known: {', '.join(sorted(fields))}")
        for cost in self.costs:  # every change checked against every cost's settings, before any work
            for v in self.variants:
                if v.inner != "none":
                    self.train_settings(cost, v.inner, v.settings)
        from tirl_envs.perturbations import NAMES

        unknown = [p for p in self.perturbations if p not in NAMES]
        if unknown:
            raise ValueError(f"unknown perturbations {unknown}; known: {', '.join(NAMES)}")
        if any(s not in SPLITS for s in self.splits):
            raise ValueError(
                f"unknown splits {[s for s in self.splits if s not in SPLITS]}; known: {', '.join(SPLITS)}"
            )
        if not self.controllers or any(c not in CONTROLLERS for c in self.controllers):
            raise ValueError(f"controllers must be a non-empty subset of {CONTROLLERS}, got {self.controllers!r}")
        for v in (self.bc_epochs,):
            if v is not None and v < 1:
                raise ValueError(f"epochs must be >= 1, got {v}")
        return self

    def train_settings(self, cost: str, inner: str, profile: str) -> TrainSettings:
        """The variant's settings for ``cost`` with the preset's changes where they apply."""
        from tirl_irl.rules import settings_for

        base = settings_for(cost, inner, profile)
        kind = "mlp" if "mlp" in cost else "structured"
        changes = {k: v for k, v in self.train_changes if "." not in k}
        changes |= {k.split(".")[1]: v for k, v in self.train_changes if k.startswith(kind + ".")}
        return base.replace(**{k: v for k, v in changes.items() if getattr(base, k) is not None}).check(cost)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: The quick preset's shorter training (ours, for time only: the paper preset trains each cost to its
#: settings' budget). Chosen so that make bench runs in about 2 minutes on 2 cores.
QUICK_CHANGES = (("epochs", 1000), ("mlp.epochs", 300))

GN_TUNED = (Variant("gn", "tuned", True), Variant("gn", "tuned", True, "goal-exact"))

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            name="quick",
            variants=GN_TUNED,
            contexts=("c",),
            seeds=(0,),
            durations=(2.0, 4.0, 6.0),
            goals_per_bin=2,
            train_changes=QUICK_CHANGES,
            eval_train=False,
            about="make bench: the five costs (gn/tuned plain and goal-exact, training shortened to 1000 epochs, MLP "
            "costs 300), BC, the primitives and the naive floor on both envs, context c, seed 0, 18 test tasks; 32 "
            "cells, 54 s on 2 cores (2026-12-22)",
        ),
        Preset(
            name="paper",
            about="the paper's protocol: 5 costs x 3 variants (gn/tuned, paper/paper, gn/tuned/goal-exact), BC, the "
            "primitives and the naive floor, contexts a/b/c, 3 seeds, 150 test tasks; 354 cells (context c alone: "
            "118 cells, 31.9 min on 2 cores, 2026-12-22)",
        ),
        Preset(
            name="paper-tuned",
            contexts=("c",),
            variants=(Variant("paper", "tuned", True),),
            baselines=(),
            primitives=(),
            naive=False,
            about="the paper's rule with tuned settings, every cost, context c, 3 seeds; 30 cells, 11.4 min on 2 cores (2026-12-18)",
        ),
        Preset(
            name="ablation",
            costs=("lambda-rbf", "lambda-mlp"),
            contexts=("c",),
            seeds=(0,),
            variants=ABLATION_VARIANTS,
            baselines=(),
            primitives=(),
            about="the lambda costs under inner rule x settings x compliance, context c, seed 0; 40 cells, "
            "9.4 min on 2 cores (2026-12-18)",
        ),
        Preset(
            name="transfer",
            contexts=("c",),
            seeds=(0,),
            variants=GN_TUNED,
            baselines=(),
            backends=("pybullet", "mujoco"),
            transfer=(("other", 5.0), ("home", 10.0), ("home", 20.0)),
            about="every cost (plain and goal-exact) and primitive trained in each simulator, executed in the other "
            "and at 10 and 20 Hz (needs the mujoco extra); 60 cells, 48.0 min on 2 cores (2026-12-22)",
        ),
        Preset(
            name="robust",
            costs=("lambda-rbf", "lambda-mlp"),
            contexts=("c",),
            variants=GN_TUNED,
            durations=(2.0, 4.0, 6.0),
            goals_per_bin=2,
            eval_train=False,
            perturbations=("goal-shift", "push", "speed-change", "noise", "latency", "mass-friction"),
            controllers=CONTROLLERS,
            expert=True,
            about="open loop against closed loop: the lambda costs (gn/tuned, plain and goal-exact, fully trained), "
            "BC, the primitives, the naive floor and the expert under each perturbation and controller, both envs, "
            "context c, 3 seeds, 18 test tasks; 54 cells, ~30 min on 2 cores",
        ),
        Preset(
            name="hard",
            costs=("lambda-rbf", "lambda-mlp"),
            contexts=("c",),
            variants=GN_TUNED,
            goals_per_bin=5,
            eval_train=False,
            controllers=("open-loop", "replan", "online"),
            expert=True,
            splits=SPLITS,
            about="headroom: the lambda costs (gn/tuned, plain and goal-exact; open loop and replanning), BC, the "
            "primitives (open loop and online), the naive floor and the expert on every split of tirl_envs.splits "
            "(5 goals per duration and bin: 305 tasks on Place, 230 on PegHole), both envs, context c, 3 seeds; "
            "54 cells, 43.7 min on 2 cores (2026-12-22)",
        ),
        Preset(
            name="micro",
            envs=("TIRL-Place-v0",),
            costs=("rbf", "lambda-rbf"),
            contexts=("b",),
            seeds=(0,),
            train_changes=(("epochs", 5),),
            bc_epochs=20,
            primitives=("dmp",),
            durations=(2.0, 4.0),
            bins_cm=(1.0, 5.0),
            goals_per_bin=1,
            about="for tests: the whole pipeline on 10 cells in well under a minute",
        ),
    )
}
PRESET_NAMES = tuple(PRESETS)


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
