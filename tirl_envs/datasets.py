"""Demos as Minari datasets (minari 0.5, ``pip install -e ".[datasets]"``), written through Minari's own
``create_dataset_from_buffers``, and read back bitwise as ``Demo`` objects.

One episode per demo, T control steps:

* ``observations``: the env's Dict observation (float32), T+1 entries, built by the env's own
  ``make_observation`` from the demo's measured state (``tirl_envs.demos.observations``), so they equal what the env emitted;
* ``actions`` (T, 7): joint-position deltas as applied, float64 (the dataset's action space is the env's
  box in float64; the env accepts float64 actions);
* ``rewards``: the env's step reward (−distance); ``truncations`` only at the last step;
* ``infos``, T+1 entries, stable keys: ``joint_positions``, ``joint_velocities``, ``keypoints`` (float64,
  the ``Demo`` arrays), ``phase``, ``horizon``;
* episode metadata: ``seed`` and ``options`` = {``duration``, ``goal_offset``} (what ``env.reset`` took),
  and ``tirl/...``: horizon, control_hz, goal, env_kwargs (JSON), success, warp, final_distance.

Datasets go under ``MINARI_DATASETS_PATH`` when set (Minari's rule), else ``~/.minari/datasets``. A dataset
is built in a hidden directory beside its final place and renamed into it, so a failed or killed export
leaves nothing half-written where Minari looks.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import numpy as np

from tirl_envs import ENVS, MissingExtraError, __version__, robot
from tirl_envs.demos import Demo, check_digests, check_labels, digests, validate
from tirl_envs.demos import observations as demo_observations
from tirl_envs.version import git_commit

#: What users install to get this module.
EXTRA = 'pip install -e ".[datasets]"  (minari[hdf5] 0.5.x)'
INFO_KEYS = ("joint_positions", "joint_velocities", "keypoints", "phase", "horizon")
DATASET_FORMAT = "tirl-demos-minari"
DATASET_FORMAT_VERSION = 2  # 2: per-episode content digests (version 1 datasets still load)
_META_PREFIX = "tirl"


def _minari():
    try:
        import minari
    except ImportError:
        raise MissingExtraError(f"Minari datasets need minari; install it with {EXTRA}") from None
    return minari


def _base_kwargs(demo: Demo) -> dict:
    """The env kwargs that are not per-episode reset options."""
    return {k: v for k, v in demo.env_kwargs.items() if k not in ("duration", "goal_offset")}


def _episode_buffer(demo: Demo, index: int, env):
    from minari.data_collector import EpisodeBuffer

    T = demo.horizon
    observations = demo_observations(demo)
    rewards = env.unwrapped.compute_reward(observations["achieved_goal"][1:], observations["desired_goal"][1:])
    infos = {
        "joint_positions": demo.joint_positions,
        "joint_velocities": demo.joint_velocities,
        "keypoints": demo.keypoints,
        "phase": np.array([t / T for t in range(T + 1)]),
        "horizon": np.full(T + 1, T, dtype=np.int64),
    }
    options = {
        "duration": float(demo.duration),
        "goal_offset": np.asarray(demo.env_kwargs["goal_offset"], dtype=np.float64),
    }
    return EpisodeBuffer(
        id=index,
        seed=int(demo.seed),
        options=options,
        observations=observations,
        actions=np.asarray(demo.actions, dtype=np.float64),
        rewards=list(map(float, rewards)),
        terminations=[False] * T,
        truncations=[False] * (T - 1) + [True],
        infos=infos,
    )


def _episode_metadata(demo: Demo) -> dict:
    p = _META_PREFIX
    return {
        f"{p}/horizon": demo.horizon,
        f"{p}/control_hz": float(demo.control_hz),
        f"{p}/goal": demo.goal,
        f"{p}/env_kwargs": json.dumps(demo.env_kwargs),
        f"{p}/success": bool(demo.success),
        f"{p}/warp": demo.warp,
        f"{p}/final_distance": float(demo.final_distance),
        f"{p}/digests": json.dumps(digests(demo), sort_keys=True),
    }


def describe(demos: list[Demo], *, context: str | None = None, seed: int | None = None) -> str:
    """The dataset card's description: env, context, seed, episodes and their durations."""
    durations = ", ".join(f"{d.duration:.2f}" for d in demos)
    ctx = f"training context {context!r}" if context else "a custom set of demos"
    seed_text = f", seed {seed}" if seed is not None else ""
    return (
        f"Expert demonstrations of {demos[0].env_id} ({ctx}{seed_text}) for time-invariant IRL (tirl "
        f"{__version__}). {len(demos)} episodes; durations (s): {durations}; control at "
        f"{demos[0].control_hz:g} Hz; env kwargs {_base_kwargs(demos[0])}. Scripted IK expert executed in "
        f"PyBullet; each episode's reset options (duration, goal_offset) are its episode metadata. "
        f"Actions are joint-position deltas (rad) as applied, stored in float64. Read back with "
        f"tirl_envs.datasets.from_minari."
    )


@contextmanager
def _datasets_root(root: Path):
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = os.fspath(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def check_new_dataset_id(dataset_id: str) -> Path:
    """The directory a new dataset ``dataset_id`` would take; refuses a malformed or existing id."""
    _minari()
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    if not isinstance(dataset_id, str) or not dataset_id or dataset_id.startswith((".", "/")) or ".." in dataset_id:
        raise ValueError(
            f"dataset id must be a Minari id '(namespace/)(env_name/)dataset_name-v<version>', "
            f"e.g. 'tirl/Place/context-c-seed0-v0'; got {dataset_id!r}"
        )
    try:
        parse_dataset_id(dataset_id)
    except Exception as e:
        raise ValueError(
            f"dataset id {dataset_id!r} is not a Minari id '(namespace/)(env_name/)dataset_name-v<version>': {e}"
        ) from None
    root = os.environ.get("MINARI_DATASETS_PATH", "Minari's default")  # named in the error below
    try:  # the datasets root must take a new dataset: found before any physics runs
        root = Path(get_dataset_path())  # Minari makes the root here
        root.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(dir=root, prefix=".tirl-write-probe-"))
    except OSError as e:
        raise ValueError(
            f"the Minari datasets root {str(root)!r} (MINARI_DATASETS_PATH) is not writable "
            f"({e.strerror or e}); set MINARI_DATASETS_PATH to a directory you can write"
        ) from None
    final = Path(get_dataset_path(dataset_id))
    if final.exists():
        raise ValueError(
            f"a Minari dataset {dataset_id!r} already exists at {final}; choose another id or "
            f"version, or delete it with `minari delete {dataset_id}`"
        )
    return final


def _permalink() -> str:
    """tirl's version, and its git commit when it runs from a checkout."""
    sha = git_commit()
    return f"tirl=={__version__}" + (f" (git {sha})" if sha else "") + ": tirl_envs/datasets.py"


def to_minari(
    demos: list[Demo],
    dataset_id: str,
    *,
    context: str | None = None,
    seed: int | None = None,
    author: str = "tirl developers",
    author_email: str = "tirl developers (see the package)",
    code_permalink: str | None = None,
    description: str | None = None,
):
    """Write ``demos`` (one env id, one set of env kwargs) as the local Minari dataset ``dataset_id``.

    ``context``/``seed`` go into the description and metadata; ``code_permalink`` defaults to tirl's version
    and git commit. Returns the ``minari.MinariDataset``. Refuses an existing id, like Minari."""
    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces
    from minari.storage.datasets_root_dir import get_dataset_path
    from minari.utils import create_dataset_from_buffers

    if not isinstance(demos, (list, tuple)) or not demos or not all(isinstance(d, Demo) for d in demos):
        raise ValueError("to_minari needs a non-empty list of tirl_envs.demos.Demo")
    env_id, base = demos[0].env_id, _base_kwargs(demos[0])
    for i, d in enumerate(demos):
        validate(d, where=f"demo {i}")
        if d.env_id != env_id or _base_kwargs(d) != base:
            raise ValueError(
                f"demo {i} is from {d.env_id} {_base_kwargs(d)}, demo 0 from {env_id} {base}: one "
                f"dataset holds one env with one set of env kwargs"
            )
    check_labels(demos, context, seed, "to_minari()")
    final = check_new_dataset_id(dataset_id)
    root = Path(get_dataset_path())
    staging = Path(tempfile.mkdtemp(dir=root, prefix=".tmp-tirl-"))  # hidden: Minari's listings skip it
    try:
        env = gym.make(env_id, **base)
        try:
            limit = env.unwrapped.max_delta
            action_space = gym.spaces.Box(-limit, limit, shape=env.action_space.shape, dtype=np.float64)
            buffers = [_episode_buffer(d, i, env) for i, d in enumerate(demos)]
            with _datasets_root(staging), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # eval_env None: the collecting env is the eval env
                ds = create_dataset_from_buffers(
                    dataset_id,
                    buffers,
                    env=env.spec,
                    algorithm_name="scripted IK expert (tirl_envs.expert)",
                    author=author,
                    author_email=author_email,
                    code_permalink=code_permalink or _permalink(),
                    action_space=action_space,
                    observation_space=env.observation_space,
                    description=description or describe(demos, context=context, seed=seed),
                    requirements=[f"tirl=={__version__}", "pybullet>=3.2.5"],
                    data_format="hdf5",
                )
                ds.storage.update_episode_metadata([_episode_metadata(d) for d in demos])
                ds.storage.update_metadata(
                    {
                        f"{_META_PREFIX}_format": DATASET_FORMAT,
                        f"{_META_PREFIX}_format_version": DATASET_FORMAT_VERSION,
                        f"{_META_PREFIX}_keypoint_offsets": robot.KEYPOINT_OFFSETS.tolist(),
                        f"{_META_PREFIX}_context": context,
                        f"{_META_PREFIX}_seed": seed,
                    }
                )
        finally:
            env.close()
        namespace = parse_dataset_id(dataset_id)[0]
        if namespace is not None and namespace not in list_local_namespaces():
            create_namespace(namespace)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return minari.load_dataset(dataset_id)


def dataset_info(dataset_id: str) -> dict:
    """What a tirl dataset says of itself, from its metadata alone: its id, env and the training context
    and seed it was collected for (None when it does not record them)."""
    _minari()
    _, meta, env_id = _checked_metadata(dataset_id)
    p = _META_PREFIX
    return {"dataset": dataset_id, "env_id": env_id, "context": meta.get(f"{p}_context"), "seed": meta.get(f"{p}_seed")}


def _checked_metadata(dataset_id: str):
    """The dataset's data path, metadata and env id, checked before Minari reads anything: a foreign
    dataset could name an env whose entry point Minari would import."""
    from minari.dataset.minari_storage import MinariStorage
    from minari.storage.datasets_root_dir import get_dataset_path

    if not isinstance(dataset_id, str) or not dataset_id:
        raise ValueError(f"dataset id must be a non-empty string, got {dataset_id!r}")
    data_path = Path(get_dataset_path(dataset_id)) / "data"
    if not data_path.is_dir():
        raise ValueError(
            f"no local Minari dataset {dataset_id!r} under {get_dataset_path()} (set "
            f"MINARI_DATASETS_PATH, or write one with `tirl demos ... --minari ID`)"
        )
    try:
        meta = MinariStorage.read_raw_metadata(data_path)
        env_id = json.loads(meta["env_spec"])["id"] if isinstance(meta, dict) and "env_spec" in meta else None
    except (ValueError, OSError, KeyError, TypeError) as e:
        raise ValueError(f"Minari dataset {dataset_id!r} has corrupt metadata ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict):
        raise ValueError(
            f"{data_path / 'metadata.json'}: Minari dataset {dataset_id!r} has corrupt metadata (a JSON "
            f"{type(meta).__name__}, not the object of fields Minari and tirl write)"
        )
    if meta.get(f"{_META_PREFIX}_format") != DATASET_FORMAT:
        raise ValueError(
            f"Minari dataset {dataset_id!r} was not written by tirl_envs.datasets.to_minari (its "
            f"metadata has no {_META_PREFIX}_format={DATASET_FORMAT!r}); tirl reads only its own demos"
        )
    if meta.get(f"{_META_PREFIX}_format_version") not in (1, DATASET_FORMAT_VERSION):
        raise ValueError(
            f"Minari dataset {dataset_id!r} has tirl format version "
            f"{meta.get(f'{_META_PREFIX}_format_version')!r}; this tirl reads 1 and {DATASET_FORMAT_VERSION}"
        )
    offsets = meta.get(f"{_META_PREFIX}_keypoint_offsets")
    if (
        offsets is None
        or np.shape(offsets) != robot.KEYPOINT_OFFSETS.shape
        or not np.allclose(offsets, robot.KEYPOINT_OFFSETS, atol=1e-12)
    ):
        raise ValueError(
            f"Minari dataset {dataset_id!r} was made with another held-object model (keypoint offsets {offsets!r})"
        )
    if env_id not in ENVS:
        raise ValueError(f"Minari dataset {dataset_id!r} is for env {env_id!r}; tirl knows {sorted(ENVS)}")
    return data_path, meta, env_id


def from_minari(dataset_id: str) -> list[Demo]:
    """The ``Demo`` objects of a dataset written by ``to_minari``, bitwise. Raises ValueError for a missing,
    corrupt, foreign or changed dataset: each episode's metadata is checked against the demo schema, its
    fields against the digests written at export, and its observations against its recorded state. Never
    unpickles: Minari's metadata is JSON and its data HDF5."""
    minari = _minari()
    _, meta, env_id = _checked_metadata(dataset_id)
    with_digests = meta[f"{_META_PREFIX}_format_version"] >= 2
    try:
        ds = minari.load_dataset(dataset_id)
    except Exception as e:
        raise ValueError(f"Minari dataset {dataset_id!r} is corrupt or unreadable ({type(e).__name__}: {e})") from None
    try:
        metas = []
        for i in range(ds.total_episodes):  # one at a time: Minari's own int() of a seed names no episode
            try:
                (m,) = ds.storage.get_episode_metadata([i])
            except ValueError as e:
                raise ValueError(
                    f"Minari dataset {dataset_id!r} episode {i}: its field 'seed' must be a whole number >= 0 ({e})"
                ) from None
            seed = m.get("seed") if isinstance(m, dict) else None
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(
                    f"Minari dataset {dataset_id!r} episode {i}: its field 'seed' must be a whole number >= 0, "
                    f"got {seed!r}"
                )
            metas.append(m)
        episodes = list(ds.storage.get_episodes(range(ds.total_episodes)))
        demos = [
            _demo_of(env_id, ep, m, where=f"Minari dataset {dataset_id!r} episode {i}", with_digests=with_digests)
            for i, (ep, m) in enumerate(zip(episodes, metas))
        ]
    except (KeyError, TypeError, json.JSONDecodeError, OSError) as e:
        raise ValueError(f"Minari dataset {dataset_id!r} is corrupt ({type(e).__name__}: {e})") from None
    p = _META_PREFIX
    check_labels(demos, meta.get(f"{p}_context"), meta.get(f"{p}_seed"), f"Minari dataset {dataset_id!r}")
    return demos


def _demo_of(env_id: str, episode: dict, meta: dict, *, where: str, with_digests: bool) -> Demo:
    p = meta.get(_META_PREFIX)
    infos = episode.get("infos") or {}
    if not isinstance(p, dict) or not all(k in infos for k in INFO_KEYS):
        raise ValueError(f"{where}: missing tirl episode metadata or info keys {list(INFO_KEYS)}")
    demo = Demo(
        env_id=env_id,
        env_kwargs=json.loads(str(p["env_kwargs"])),
        seed=int(meta["seed"]),
        duration=float(meta["options"]["duration"]),
        control_hz=float(p["control_hz"]),
        goal=np.asarray(p["goal"], dtype=np.float64),
        success=bool(p["success"]),
        joint_positions=np.asarray(infos["joint_positions"], dtype=np.float64),
        joint_velocities=np.asarray(infos["joint_velocities"], dtype=np.float64),
        keypoints=np.asarray(infos["keypoints"], dtype=np.float64),
        actions=np.asarray(episode["actions"], dtype=np.float64),
        warp=str(p["warp"]),
        final_distance=float(p["final_distance"]),
    )
    if with_digests:
        check_digests(demo, json.loads(str(p.get("digests", "null"))), where)
    validate(demo, where=where)
    _check_observations(demo, episode.get("observations"), where)
    if demo.horizon != int(p["horizon"]) or round(demo.duration * demo.control_hz) != demo.horizon:
        raise ValueError(
            f"{where}: {demo.horizon} actions, but metadata horizon {p['horizon']} and duration "
            f"{demo.duration} s at {demo.control_hz} Hz"
        )
    return demo


def _check_observations(demo: Demo, observations, where: str) -> None:
    """The dataset's observations are what the env emits for the demo's recorded state (other Minari users
    read them, tirl reads the state): they must agree, key by key and step by step."""
    want = demo_observations(demo)
    if not isinstance(observations, dict) or set(observations) != set(want):
        raise ValueError(f"{where}: observations must be a dict with keys {sorted(want)}")
    for key, w in want.items():
        got = np.asarray(observations[key])
        if got.shape != w.shape:
            raise ValueError(f"{where}: observations[{key!r}] has shape {got.shape}, expected {w.shape}")
        bad = np.flatnonzero(~np.all(np.isclose(got, w, rtol=0, atol=1e-6), axis=-1))
        if bad.size:
            raise ValueError(
                f"{where}: observations[{key!r}] at step {int(bad[0])} disagree with the episode's recorded joint "
                "and keypoint infos: the dataset was changed after export"
            )
