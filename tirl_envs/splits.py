"""Test splits with headroom: the paper's protocol, each pushed along one axis that the demos do not cover.

The paper's test tasks (``protocol.test_tasks``) put goals within 5 cm of demos that vary by 1 cm, start every
motion from one pose, and plan with the physics' own arm. Each split here moves one of those, keeping the
rest of the paper's grid (5 durations x 3 bins, unless the split changes them), deterministic by seed:

* ``far-goals``: the 6.5 and 8 cm goal bins (8 cm is the envs' limit, ``MAX_GOAL_OFFSET``).
* ``extreme-durations``: 1.5 s and 9 s (the demos last about 3 s and 5 s; the envs allow 1-10 s).
* ``start-poses``: the flange starts 3-8 cm from the usual start pose in a random direction (at most 30 degrees
  below the horizontal, and at least 0.40 m from the base's axis, within reach), still pointing down (``Task.start_offset``; the ``start_q`` reset option). The demos
  all start from the usual pose.
* ``obstacle`` (Place only): a post stands on the route from the start to the bin, placed per task
  (``tirl_envs.obstacles.draw_post``), which the demos' route and the straight route both touch; touching it
  fails the task. The env is made with ``obstacle=True`` (its pose is in ``obs["obstacle"]``); the demos had
  no post.
* ``model-mismatch``: the physics arm differs from every method's model: encoder offsets of 0.5-1.5 degrees per
  joint, two or three links 1-5 mm longer or shorter, and a 50-150 ms servo lag (``perturbations.EncoderOffset``,
  ``perturbations.LinkLength``, ``perturbations.ServoLag``), drawn per episode from its seed.

``split_tasks(env_id, name, seed)`` gives a split's tasks (150, as the paper's protocol; ``goals_per_bin``
fewer goals per duration and bin, drawn as ``protocol.test_tasks`` draws them). The expert's scores on each split are in
``docs/results/hard_expert.md`` (``python -m benchmarks.hard_expert``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tirl_envs import check_env_id, obstacles, robot
from tirl_envs.perturbations import EncoderOffset, LinkLength, ServoLag
from tirl_envs.protocol import Task, test_tasks
from tirl_envs.spec import PAPER_BINS_CM, PAPER_DURATIONS, PAPER_GOALS_PER_BIN, SPLIT_TASKS, SPLITS
from tirl_envs.tasks import task_for

FAR_BINS_CM = (6.5, 8.0)
EXTREME_DURATIONS = (1.5, 9.0)
START_DISTANCE_M = (0.03, 0.08)
START_MAX_BELOW_HORIZONTAL = np.radians(30.0)
#: within reach: the flange stays this far (m) from the base's vertical axis (the usual start is 0.45 m). Nearer,
#: the elbow meets its limit and the flange cannot point down (checked for both arms in the tests).
START_MIN_RADIUS_M = 0.40
MISMATCH = (EncoderOffset(), LinkLength(), ServoLag())


def draw_start_offset(rng: np.random.Generator) -> tuple[float, float, float]:
    """A flange displacement (3,) m: a distance in ``START_DISTANCE_M``, a direction uniform on the sphere
    with at most ``START_MAX_BELOW_HORIZONTAL`` below the horizontal, within reach (``START_MIN_RADIUS_M``);
    by rejection, so deterministic by rng."""
    while True:
        v = rng.normal(size=3)
        v /= np.linalg.norm(v)
        d = rng.uniform(*START_DISTANCE_M)
        x, y, _ = robot.START_EE_POSITION + d * v
        if v[2] >= -np.sin(START_MAX_BELOW_HORIZONTAL) and np.hypot(x, y) >= START_MIN_RADIUS_M:
            return tuple(float(c) for c in d * v)


def fingerprint(env_id: str, names, seed: int, goals_per_bin: int) -> str:
    """A digest (16 hex digits) of the tasks of the splits ``names`` that apply to ``env_id``: a benchmark
    cell hashes it, so a split whose definition changes is run again."""
    import hashlib

    tasks = [(n, split_tasks(env_id, n, seed, goals_per_bin=goals_per_bin)) for n in names if applies(env_id, n)]
    return hashlib.sha256(repr(tasks).encode()).hexdigest()[:16]


def applies(env_id: str, name: str) -> bool:
    """Whether split ``name`` has tasks on ``env_id`` (``obstacle`` is Place's only)."""
    return SPLIT_TASKS.get(name, task_for(env_id).name) == task_for(env_id).name


def split_tasks(env_id: str, name: str, seed: int = 0, *, goals_per_bin: int = PAPER_GOALS_PER_BIN) -> list[Task]:
    """The tasks of split ``name`` (one of ``SPLITS``) for ``env_id``, deterministic by ``seed``."""
    check_env_id(env_id)
    if name not in SPLITS:
        raise ValueError(f"unknown split {name!r}; known: {', '.join(SPLITS)}")
    if not applies(env_id, name):
        raise ValueError(f"the {name!r} split is {SPLIT_TASKS[name]}'s only; {env_id} has no tasks in it")
    if name == "far-goals":
        return test_tasks(env_id, seed, bins_cm=FAR_BINS_CM, goals_per_bin=goals_per_bin)
    if name == "extreme-durations":
        return test_tasks(env_id, seed, durations=EXTREME_DURATIONS, goals_per_bin=goals_per_bin)
    base = test_tasks(env_id, seed, durations=PAPER_DURATIONS, bins_cm=PAPER_BINS_CM, goals_per_bin=goals_per_bin)
    if name == "model-mismatch":
        return [replace(t, perturbations=MISMATCH) for t in base]
    if name == "obstacle":
        rng = np.random.default_rng([seed, 13])  # one post per task, in the tasks' order
        task = task_for(env_id)
        return [replace(t, obstacle=obstacles.draw_post(rng, task.target_xy(t.goal_offset))) for t in base]
    rng = np.random.default_rng([seed, 11])  # start-poses: one start per task, in the tasks' order
    return [replace(t, start_offset=draw_start_offset(rng)) for t in base]
