"""Benchmark presets: dataclasses at the edge. ``tirl bench`` flags override their fields."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from tirl_envs import ENVS
from tirl_irl.costs import COST_NAMES


@dataclass(frozen=True)
class Preset:
    name: str
    envs: tuple[str, ...] = ("TIRL-Place-v0", "TIRL-PegHole-v0")
    costs: tuple[str, ...] = COST_NAMES
    contexts: tuple[str, ...] = ("a", "b", "c")
    seeds: tuple[int, ...] = (0, 1, 2)
    epochs_structured: int | None = None  # None: tirl_irl.train.defaults_for (1000)
    epochs_mlp: int | None = None  # None: the paper's 1000
    durations: tuple[float, ...] = (2.0, 3.0, 4.0, 5.0, 6.0)
    bins_cm: tuple[float, ...] = (1.0, 3.0, 5.0)
    goals_per_bin: int = 10
    task_seed: int = 0  # the test tasks are the same for every cell
    eval_train: bool = True

    def validate(self) -> "Preset":
        for e in self.envs:
            if e not in ENVS:
                raise ValueError(f"unknown env {e!r}; known: {sorted(ENVS)}")
        for c in self.costs:
            if c not in COST_NAMES:
                raise ValueError(f"unknown cost {c!r}; known: {', '.join(COST_NAMES)}")
        for c in self.contexts:
            if c not in ("a", "b", "c"):
                raise ValueError(f"unknown context {c!r}; known: a, b, c")
        if not (self.envs and self.costs and self.contexts and self.seeds):
            raise ValueError("a preset needs at least one env, cost, context and seed")
        if self.goals_per_bin < 1:
            raise ValueError(f"goals_per_bin must be >= 1, got {self.goals_per_bin}")
        for v in (self.epochs_structured, self.epochs_mlp):
            if v is not None and v < 1:
                raise ValueError(f"epochs must be >= 1, got {v}")
        return self

    def epochs_for(self, cost: str) -> int | None:
        return self.epochs_mlp if "mlp" in cost else self.epochs_structured

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PRESETS: dict[str, Preset] = {
    # What `make bench` runs: one seed, context c, reduced epochs and tasks; a few minutes on 2 cores.
    "quick": Preset(name="quick", contexts=("c",), seeds=(0,), epochs_structured=300, epochs_mlp=300,
                    durations=(2.0, 4.0, 6.0), goals_per_bin=3),
    # The paper's protocol: 3 seeds, contexts a/b/c, paper epochs, 150 test tasks.
    "paper": Preset(name="paper"),
    # For tests: the whole pipeline in well under a minute.
    "micro": Preset(name="micro", envs=("TIRL-Place-v0",), costs=("rbf", "lambda-rbf"), contexts=("b",),
                    seeds=(0,), epochs_structured=5, epochs_mlp=5, durations=(2.0, 4.0), bins_cm=(1.0, 5.0),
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
