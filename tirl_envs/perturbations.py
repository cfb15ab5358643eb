"""Perturbations of an episode: what an open-loop plan cannot know about.

Each is a frozen dataclass; ``TIRLEnv.reset(options={"perturbations": [...]})`` (or the ``Perturbed``
wrapper, or the names of ``NAMES``) applies them to that episode. Random parameters are drawn from the env's
``np_random`` at reset, so the same reset seed gives the same perturbation; the drawn values are in
``env.unwrapped.perturbations`` (not in ``info``, whose keys stay the same at every step).

* ``GoalShift``: at a fraction of the horizon drawn from ``at``, the goal (the bin or the hole, and the
  observation's ``desired_goal``) moves by a distance drawn from ``distance`` (m), in a random direction.
* ``Push``: at a fraction drawn from ``at``, a force of ``force`` N acts for ``seconds`` on the held object
  (``on="object"``) or the flange (``on="effector"``), in a random horizontal direction.
* ``SpeedChange``: at the fraction ``at`` of the original horizon, the commanded duration becomes
  ``duration`` s: the horizon is recomputed, the phase runs on continuously from its value then to 1 at the
  new end, and the episode is truncated at the new time.
* ``ActuationNoise``: Gaussian noise of ``std`` rad on every applied joint delta.
* ``Latency``: each action is applied ``steps`` control steps late (zeros first).
* ``MassFriction``: the held object's mass and its friction scaled by factors drawn from ``mass`` and
  ``friction`` (each within [0.5, 2]).

Model mismatch (the physics arm differs from the model every method plans with; fixed per episode):

* ``EncoderOffset``: each joint's encoder reads its true angle plus an offset of a magnitude drawn from
  ``degrees`` and a random sign. Commands and readings are in the encoders' frame, so the arm is homed to
  read the start pose and truly sits ``offset`` away from it; the keypoints are reported from physics, as
  a camera would see them.
* ``LinkLength``: ``links`` (a count drawn from the pair) of the arm's six links between joints 1 and 7 are
  each longer or shorter by a length drawn from ``millimetres`` with a random sign (the joint frame moves
  along the link; the link's meshes stay as they are). The physics loads the changed arm; every method's
  model keeps the description file's.
* ``ServoLag``: the applied joint targets follow the commanded ones through a first-order lag of time
  constant drawn from ``seconds``, updated every physics tick.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def _range(name: str, value, low: float, high: float) -> tuple[float, float]:
    pair = (value, value) if isinstance(value, (int, float)) and not isinstance(value, bool) else value
    try:
        a, b = (float(v) for v in pair)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or a (low, high) pair, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and low <= a <= b <= high):
        raise ValueError(f"{name} must lie in [{low:g}, {high:g}] with low <= high, got {value!r}")
    return a, b


@dataclass(frozen=True)
class GoalShift:
    at: tuple[float, float] = (0.3, 0.6)
    distance: tuple[float, float] = (0.01, 0.03)

    def __post_init__(self):
        object.__setattr__(self, "at", _range("GoalShift.at", self.at, 0.0, 1.0))
        object.__setattr__(self, "distance", _range("GoalShift.distance", self.distance, 0.0, 0.08))


@dataclass(frozen=True)
class Push:
    at: tuple[float, float] = (0.3, 0.6)
    force: float = 8.0
    seconds: float = 0.05
    on: str = "object"

    def __post_init__(self):
        object.__setattr__(self, "at", _range("Push.at", self.at, 0.0, 1.0))
        _range("Push.force", self.force, 0.0, 500.0)
        _range("Push.seconds", self.seconds, 1.0 / 240.0, 1.0)
        if self.on not in ("object", "effector"):
            raise ValueError(f"Push.on must be 'object' or 'effector', got {self.on!r}")


@dataclass(frozen=True)
class SpeedChange:
    at: float = 0.4
    duration: float = 2.0

    def __post_init__(self):
        _range("SpeedChange.at", self.at, 0.0, 1.0)
        _range("SpeedChange.duration", self.duration, 1.0, 10.0)


@dataclass(frozen=True)
class ActuationNoise:
    std: float = 0.01

    def __post_init__(self):
        _range("ActuationNoise.std", self.std, 0.0, 0.2)


@dataclass(frozen=True)
class Latency:
    steps: int = 1

    def __post_init__(self):
        if not isinstance(self.steps, int) or isinstance(self.steps, bool) or not 1 <= self.steps <= 10:
            raise ValueError(f"Latency.steps must be a whole number in [1, 10], got {self.steps!r}")


@dataclass(frozen=True)
class MassFriction:
    mass: tuple[float, float] = (0.5, 2.0)
    friction: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self):
        object.__setattr__(self, "mass", _range("MassFriction.mass", self.mass, 0.5, 2.0))
        object.__setattr__(self, "friction", _range("MassFriction.friction", self.friction, 0.5, 2.0))


@dataclass(frozen=True)
class EncoderOffset:
    degrees: tuple[float, float] = (0.5, 1.5)

    def __post_init__(self):
        object.__setattr__(self, "degrees", _range("EncoderOffset.degrees", self.degrees, 0.0, 5.0))


@dataclass(frozen=True)
class LinkLength:
    millimetres: tuple[float, float] = (1.0, 5.0)
    links: tuple[int, int] = (2, 3)

    def __post_init__(self):
        object.__setattr__(self, "millimetres", _range("LinkLength.millimetres", self.millimetres, 0.0, 20.0))
        pair = self.links
        if isinstance(pair, int) and not isinstance(pair, bool):
            pair = (pair, pair)
        ok = isinstance(pair, (tuple, list)) and len(pair) == 2
        ok = ok and all(isinstance(v, int) and not isinstance(v, bool) for v in pair) and 1 <= pair[0] <= pair[1] <= 6
        if not ok:
            raise ValueError(
                f"LinkLength.links must be a whole number or a (low, high) pair in [1, 6], got {self.links!r}"
            )
        object.__setattr__(self, "links", tuple(pair))


@dataclass(frozen=True)
class ServoLag:
    seconds: tuple[float, float] = (0.05, 0.15)

    def __post_init__(self):
        object.__setattr__(self, "seconds", _range("ServoLag.seconds", self.seconds, 0.0, 1.0))


Perturbation = (
    GoalShift | Push | SpeedChange | ActuationNoise | Latency | MassFriction | EncoderOffset | LinkLength | ServoLag
)

#: The command line's names, each with its default strength.
NAMES: dict[str, Perturbation] = {
    "goal-shift": GoalShift(),
    "push": Push(),
    "speed-change": SpeedChange(),
    "noise": ActuationNoise(),
    "latency": Latency(),
    "mass-friction": MassFriction(),
    "encoder-offset": EncoderOffset(),
    "link-length": LinkLength(),
    "servo-lag": ServoLag(),
}


def parse(items) -> tuple[Perturbation, ...]:
    """Perturbation objects or ``NAMES`` keys -> a tuple of objects, at most one of each kind."""
    if items is None:
        return ()
    if isinstance(items, (set, frozenset, dict)):
        # the draws follow the order given: a set's order changes with PYTHONHASHSEED, a dict reads as its keys
        raise ValueError(
            f"perturbations must be a name, a perturbation, or a list or tuple of them (an order), got a "
            f"{type(items).__name__}: {sorted(map(str, items))}"
        )
    if isinstance(items, (str, *NAMES_TYPES)):
        items = [items]
    out = []
    for item in items:
        if isinstance(item, str):
            if item not in NAMES:
                raise ValueError(f"unknown perturbation {item!r}; known: {', '.join(NAMES)}")
            item = NAMES[item]
        if not isinstance(item, NAMES_TYPES):
            raise ValueError(f"a perturbation must be one of {', '.join(NAMES)} or its dataclass, got {item!r}")
        out.append(item)
    kinds = [type(p).__name__ for p in out]
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"at most one perturbation of each kind per episode, got {kinds}")
    return tuple(out)


NAMES_TYPES = (GoalShift, Push, SpeedChange, ActuationNoise, Latency, MassFriction, EncoderOffset, LinkLength, ServoLag)


@dataclass(frozen=True)
class Schedule:
    """One episode's perturbations with their random draws made (``draw``)."""

    goal_shift: tuple[int, np.ndarray] | None = None  # (step, offset change (2,) m)
    push: tuple[int, np.ndarray, int, str] | None = None  # (step, force (3,) N, substeps, on)
    speed_change: tuple[int, float] | None = None  # (step, new duration s)
    noise_std: float = 0.0
    latency: int = 0
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    joint_offset: np.ndarray | None = None  # (7,) rad: encoder reading minus true angle
    lag_s: float = 0.0  # the servo's time constant
    link_change: np.ndarray | None = None  # (7,) m: how much longer each joint's link is (0 for most)

    def describe(self) -> dict:
        d = {}
        if self.goal_shift:
            d["goal-shift"] = {"step": self.goal_shift[0], "offset_change_m": self.goal_shift[1].tolist()}
        if self.push:
            d["push"] = {
                "step": self.push[0],
                "force_N": self.push[1].tolist(),
                "substeps": self.push[2],
                "on": self.push[3],
            }
        if self.speed_change:
            d["speed-change"] = {"step": self.speed_change[0], "duration_s": self.speed_change[1]}
        if self.noise_std:
            d["noise"] = {"std_rad": self.noise_std}
        if self.latency:
            d["latency"] = {"steps": self.latency}
        if (self.mass_scale, self.friction_scale) != (1.0, 1.0):
            d["mass-friction"] = {"mass_scale": self.mass_scale, "friction_scale": self.friction_scale}
        if self.joint_offset is not None:
            d["encoder-offset"] = {"offset_rad": self.joint_offset.tolist()}
        if self.link_change is not None:
            d["link-length"] = {"change_m": self.link_change.tolist()}
        if self.lag_s:
            d["servo-lag"] = {"time_constant_s": self.lag_s}
        return d


def draw(
    perturbations: tuple[Perturbation, ...], rng: np.random.Generator, horizon: int, physics_hz: float
) -> Schedule:
    """The episode's schedule: every random value drawn from ``rng`` in a fixed order (deterministic by seed)."""
    kw = {}
    for p in perturbations:
        if isinstance(p, GoalShift):
            step = _step(rng.uniform(*p.at), horizon)
            angle, dist = rng.uniform(0, 2 * np.pi), rng.uniform(*p.distance)
            kw["goal_shift"] = (step, dist * np.array([np.cos(angle), np.sin(angle)]))
        elif isinstance(p, Push):
            step = _step(rng.uniform(*p.at), horizon)
            angle = rng.uniform(0, 2 * np.pi)
            force = p.force * np.array([np.cos(angle), np.sin(angle), 0.0])
            kw["push"] = (step, force, max(1, round(p.seconds * physics_hz)), p.on)
        elif isinstance(p, SpeedChange):
            kw["speed_change"] = (_step(p.at, horizon), float(p.duration))
        elif isinstance(p, ActuationNoise):
            kw["noise_std"] = float(p.std)
        elif isinstance(p, Latency):
            kw["latency"] = p.steps
        elif isinstance(p, MassFriction):
            kw["mass_scale"], kw["friction_scale"] = float(rng.uniform(*p.mass)), float(rng.uniform(*p.friction))
        elif isinstance(p, EncoderOffset):
            size = np.radians(rng.uniform(*p.degrees, size=7))
            kw["joint_offset"] = size * rng.choice([-1.0, 1.0], size=7)
        elif isinstance(p, LinkLength):
            count = int(rng.integers(p.links[0], p.links[1] + 1))
            which = 1 + rng.choice(6, size=count, replace=False)  # links 2..7: joint 1's base column stays
            change = np.zeros(7)
            change[which] = rng.uniform(*p.millimetres, size=count) * rng.choice([-1.0, 1.0], size=count) / 1000.0
            kw["link_change"] = change
        elif isinstance(p, ServoLag):
            kw["lag_s"] = float(rng.uniform(*p.seconds))
    return Schedule(**kw)


def _step(fraction: float, horizon: int) -> int:
    """The control step (1..horizon-1) at a fraction of the horizon: the change acts before that step."""
    return int(min(max(1, round(fraction * horizon)), max(1, horizon - 1)))


def to_dict(p: Perturbation) -> dict:
    return {"kind": type(p).__name__, **asdict(p)}
