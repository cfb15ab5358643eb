"""Expert demonstrations: the ``Demo`` record, the paper's training contexts, and npz storage.

Units are SI throughout: metres, seconds, radians.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from tirl_envs import ENVS, __version__, check_env_id, robot
from tirl_envs.envs.base import make_observation, with_backend
from tirl_envs.expert import Warp, expert_plan, power_warp
from tirl_envs.rollout import PlanFollower, run_episode
from tirl_envs.tasks import goal_in_disc

FORMAT = "tirl-demos"
FORMAT_VERSION = 2  # 2: per-demo content digests and the file's context and seed (version 1 files still load)
from tirl_envs.spec import CONTEXTS  # noqa: E402,F401

_ARRAYS = ("joint_positions", "joint_velocities", "keypoints", "actions", "goal")


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: The metadata schema of one demo, in demos files and datasets alike: field -> (what it must be, test).
#: A demos file's metadata keys are exactly these.
_SCHEMA = {
    "env_id": (f"one of {sorted(ENVS)}", lambda v: isinstance(v, str) and v in ENVS),
    "env_kwargs": ("an object of env arguments", lambda v: isinstance(v, dict) and all(isinstance(k, str) for k in v)),
    "seed": ("a whole number >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
    "duration": ("a finite number of seconds > 0", lambda v: _real(v) and np.isfinite(v) and v > 0),
    "control_hz": ("a finite rate > 0 (Hz)", lambda v: _real(v) and np.isfinite(v) and v > 0),
    "success": ("true or false", lambda v: isinstance(v, (bool, np.bool_))),
    "warp": ("a string", lambda v: isinstance(v, str)),
    "final_distance": ("a number (m)", lambda v: _real(v)),
}
_META_FIELDS = tuple(_SCHEMA)


@dataclass
class Demo:
    """One expert episode as the simulator executed it. T = horizon, K = keypoints.

    joint_positions (T+1, 7) rad; joint_velocities (T+1, 7) rad/s; keypoints (T+1, K, 3) m;
    actions (T, 7) rad (joint-position deltas as applied); goal (K, 3) m, the target keypoints.
    """

    env_id: str
    env_kwargs: dict
    seed: int
    duration: float
    control_hz: float
    goal: np.ndarray
    success: bool
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    keypoints: np.ndarray
    actions: np.ndarray
    warp: str = "none"
    final_distance: float = field(default=float("nan"))

    @property
    def horizon(self) -> int:
        return len(self.actions)

    @property
    def backend(self) -> str:
        """The physics backend that executed the demo (``env_kwargs["backend"]``, PyBullet when absent)."""
        return self.env_kwargs.get("backend", "pybullet")


def observations(demo: Demo) -> dict[str, np.ndarray]:
    """The Dict observations the env emitted during ``demo``, stacked: each key (T+1, ...) float32, built by the
    env's own ``make_observation`` from the demo's measured state (bitwise what the env returned)."""
    T = demo.horizon
    obs = [
        make_observation(demo.joint_positions[t], demo.joint_velocities[t], demo.keypoints[t], t / T, demo.goal)
        for t in range(T + 1)
    ]
    return {k: np.stack([o[k] for o in obs]) for k in obs[0]}


def expert_demo(
    env_id: str,
    duration: float,
    goal_offset=(0.0, 0.0),
    seed: int = 0,
    warp: Warp | None = None,
    *,
    warp_name: str | None = None,
    env=None,
    env_kwargs: dict | None = None,
    backend: str | None = None,
) -> Demo:
    """Plan the expert's motion with IK and execute it in physics; the record is what the simulator did.

    ``env_kwargs`` (e.g. ``{"compliant": False}``) go to ``gym.make`` and are recorded in ``Demo.env_kwargs``;
    ``backend`` (``"pybullet"`` by default, or ``"mujoco"``) is recorded there too when it is not the default."""
    check_env_id(env_id)
    kwargs = with_backend(env_kwargs, backend)
    backend = kwargs.get("backend", "pybullet")
    kwargs.update(duration=float(duration), goal_offset=[float(v) for v in goal_offset])
    own = env is None
    if not own and env.unwrapped.backend != backend:
        raise ValueError(f"the env given runs backend {env.unwrapped.backend!r}, the demo asks for {backend!r}")
    env = env if env is not None else gym.make(env_id, **kwargs)
    try:
        plan, _ = expert_plan(env_id, duration, goal_offset, warp, control_hz=env.unwrapped.control_hz, backend=backend)
        traj = run_episode(
            env,
            PlanFollower(plan, env.unwrapped.max_delta, backend=backend),
            seed=seed,
            options={"duration": float(duration), "goal_offset": kwargs["goal_offset"]},
        )
        base = env.unwrapped
        return Demo(
            env_id=env_id,
            env_kwargs=kwargs,
            seed=int(seed),
            duration=float(duration),
            control_hz=base.control_hz,
            goal=base.desired_keypoints,
            success=bool(traj.final_info["is_success"]),
            joint_positions=traj.joint_positions,
            joint_velocities=traj.joint_velocities,
            keypoints=traj.keypoints,
            actions=traj.actions,
            warp=warp_name or ("none" if warp is None else "custom"),
            final_distance=float(traj.final_info["distance"]),
        )
    finally:
        if own:
            env.close()


def context_specs(context: str, seed: int) -> list[dict]:
    """The paper's training contexts (Sec. IV-B), as (duration, goal_offset, warp gamma) specs.

    a: 4 time-aligned demos (4 s, no warp), goals uniform within 1 cm of the centre.
    b: the centre goal, 4 misaligned demos: 2 lasting U(2.8, 3.2) s and 2 lasting U(4.8, 5.2) s.
    c: 12 misaligned demos (6 of each duration group) for goals within 1 cm.
    Misaligned demos also get a mild power time-warp, gamma ~ U(0.85, 1.15), so demos of one length
    differ in speed profile too.
    """
    if context not in CONTEXTS:
        raise ValueError(f"unknown context {context!r}; known: {list(CONTEXTS)}")
    rng = np.random.default_rng([seed, ord(context)])
    if context == "a":
        return [{"duration": 4.0, "goal_offset": goal_in_disc(rng, 0.01), "gamma": 1.0} for _ in range(4)]
    n_per_group = 2 if context == "b" else 6
    specs = []
    for lo, hi in ((2.8, 3.2), (4.8, 5.2)):
        for _ in range(n_per_group):
            offset = np.zeros(2) if context == "b" else goal_in_disc(rng, 0.01)
            specs.append(
                {"duration": float(rng.uniform(lo, hi)), "goal_offset": offset, "gamma": float(rng.uniform(0.85, 1.15))}
            )
    return specs


def collect(
    env_id: str,
    context: str,
    seed: int = 0,
    *,
    env_kwargs: dict | None = None,
    backend: str | None = None,
    progress=None,
) -> list[Demo]:
    """Expert demos for one of the paper's training contexts, executed by ``backend`` (default PyBullet);
    the same seed gives the same demos. ``progress(i, n, demo)``, if given, is called after each demo."""
    check_env_id(env_id)
    specs = context_specs(context, seed)
    env_kwargs = with_backend(env_kwargs, backend)
    env = gym.make(env_id, **env_kwargs)
    try:
        out = []
        for i, s in enumerate(specs):
            out.append(
                expert_demo(
                    env_id,
                    s["duration"],
                    s["goal_offset"],
                    seed=seed + i,
                    warp=None if s["gamma"] == 1.0 else power_warp(s["gamma"]),
                    warp_name="none" if s["gamma"] == 1.0 else f"power({s['gamma']:.4f})",
                    env=env,
                    env_kwargs=env_kwargs,
                )
            )
            if progress is not None:
                progress(i, len(specs), out[-1])
        return out
    finally:
        env.close()


# -- storage: npz arrays + JSON metadata, never pickle ---------------------------------------------
def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write to a temporary file beside ``path`` and rename it into place."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            # mkstemp makes the file 0600; give it the mode a plain open() would under the user's umask
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save(demos: list[Demo], path: str | os.PathLike, *, context: str | None = None, seed: int | None = None) -> None:
    """Write ``demos`` atomically, with a content digest per demo and, when given, the training ``context``
    and ``seed`` they were collected for (a checkpoint trained on the file records both)."""
    if not demos:
        raise ValueError("save() needs at least one demo")
    if context is not None and context not in CONTEXTS:
        raise ValueError(f"context must be one of {list(CONTEXTS)} or None, got {context!r}")
    if seed is not None and not _SCHEMA["seed"][1](seed):
        raise ValueError(f"seed must be {_SCHEMA['seed'][0]} or None, got {seed!r}")
    for i, d in enumerate(demos):
        validate(d, where=f"demo {i}")
    check_labels(demos, context, seed, "save()")  # before anything is written
    arrays, meta = {}, []
    for i, d in enumerate(demos):
        for name in _ARRAYS:
            arrays[f"{i}/{name}"] = np.asarray(getattr(d, name), dtype=np.float64)
        meta.append({k: getattr(d, k) for k in _META_FIELDS})
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "tirl_version": __version__,
        "context": context,
        "seed": seed,
        "demos": meta,
        "digests": [digests(d) for d in demos],
        "keypoint_offsets": robot.KEYPOINT_OFFSETS.tolist(),
    }
    arrays["__meta__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def digests(demo: Demo) -> dict[str, str]:
    """SHA-256 of each field of ``demo``: metadata fields in a canonical text, arrays as float64 bytes with their
    shape. Written at export, checked at import, so a changed field is found and named."""

    def text(name, value) -> bytes:
        if name in ("duration", "control_hz", "final_distance"):
            return float(value).hex().encode()
        return json.dumps(value, sort_keys=True).encode()

    out = {name: hashlib.sha256(text(name, getattr(demo, name))).hexdigest() for name in _META_FIELDS}
    for name in _ARRAYS:
        a = np.ascontiguousarray(getattr(demo, name), dtype=np.float64)
        out[name] = hashlib.sha256(repr(a.shape).encode() + a.tobytes()).hexdigest()
    return out


def check_digests(demo: Demo, recorded, where: str) -> None:
    """Refuse ``demo`` if a field differs from the digest ``recorded`` at export, naming the field."""
    want = digests(demo)
    if not isinstance(recorded, dict) or set(recorded) != set(want):
        raise ValueError(f"{where}: its content digests are missing or corrupt (need one per field: {sorted(want)})")
    for name, value in want.items():
        if recorded[name] != value:
            raise ValueError(
                f"{where}: field {name!r} differs from the content digest written at export "
                f"({str(recorded[name])[:12]}..., the content now gives {value[:12]}...): it was changed after export"
            )


def file_info(path: str | os.PathLike) -> dict:
    """What a demos file says of itself, without loading its arrays: its SHA-256 and the context and seed
    it was collected for (None when it does not record them)."""
    with open(os.fspath(path), "rb") as f:
        data = f.read()
    header = _header(_members(io.BytesIO(data), path), path)
    return {
        "file": os.fspath(path),
        "sha256": hashlib.sha256(data).hexdigest(),
        "context": header.get("context"),
        "seed": header.get("seed"),
    }


def _members(source, path) -> dict:
    """Every member of an npz file, as arrays; anything else is refused as not a tirl demos file."""
    try:
        with np.load(source, allow_pickle=False) as z:
            files = dict(z.items())
    except FileNotFoundError:
        raise
    except Exception as e:  # zip, npy or pickle-refusal errors all mean "not our file"
        raise ValueError(f"{path}: not a readable tirl demos file ({type(e).__name__}: {e})") from None
    foreign = sorted(name for name, v in files.items() if not isinstance(v, np.ndarray))
    if foreign:  # np.load hands back a member that is not an .npy file as raw bytes
        raise ValueError(f"{path}: members {foreign} are not .npy arrays; a tirl demos file holds .npy members only")
    return files


def _header(files: dict, path) -> dict:
    if "__meta__" not in files:
        raise ValueError(f"{path}: not a tirl demos file (no __meta__ entry)")
    raw = files["__meta__"]
    try:
        header = json.loads(raw.tobytes().decode(), object_pairs_hook=_unique_keys)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: corrupt metadata ({e})") from None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: corrupt metadata (the header is a {type(header).__name__}, not an object)")
    if header.get("format") != FORMAT:
        raise ValueError(f"{path}: format is {header.get('format')!r}, expected {FORMAT!r}")
    if header.get("format_version") not in (1, FORMAT_VERSION):
        raise ValueError(
            f"{path}: format version {header.get('format_version')!r}; this tirl reads 1 and {FORMAT_VERSION}"
        )
    checks = {
        "context": (f"one of {list(CONTEXTS)}", lambda v: v in CONTEXTS),
        "seed": _SCHEMA["seed"],
    }
    for key, (what, ok) in checks.items():
        value = header.get(key)
        if value is not None and not ok(value):
            raise ValueError(f"{path}: header field {key!r} must be null or {what}, got {value!r}")
    return header


def load(path: str | os.PathLike) -> list[Demo]:
    """Load demos written by ``save``. Raises ValueError for a corrupt or foreign file."""
    files = _members(os.fspath(path), path)
    header = _header(files, path)
    files.pop("__meta__")
    offsets = header.get("keypoint_offsets")
    if (
        offsets is None
        or np.shape(offsets) != robot.KEYPOINT_OFFSETS.shape
        or not np.allclose(np.asarray(offsets, dtype=np.float64), robot.KEYPOINT_OFFSETS, atol=1e-12)
    ):
        raise ValueError(
            f"{path}: recorded keypoint offsets {offsets!r} differ from this tirl's "
            f"{robot.KEYPOINT_OFFSETS.tolist()}; the demos were made with another held-object model"
        )
    metas = header.get("demos")
    if not isinstance(metas, list) or not metas:
        raise ValueError(f"{path}: corrupt metadata ('demos' must be a non-empty list, got {type(metas).__name__})")
    recorded = header.get("digests") if header["format_version"] >= 2 else None
    if header["format_version"] >= 2 and (not isinstance(recorded, list) or len(recorded) != len(metas)):
        raise ValueError(f"{path}: corrupt metadata ('digests' must list one entry per demo)")
    expected = {n for n in _META_FIELDS}
    extra = {k for k in files if not any(k == f"{i}/{n}" for i in range(len(metas)) for n in _ARRAYS)}
    if extra:
        raise ValueError(f"{path}: arrays {sorted(extra)[:5]} belong to no demo in the metadata")
    demos = []
    for i, m in enumerate(metas):
        where = f"{path}: demo {i}"
        if not isinstance(m, dict) or set(m) != expected:
            got = sorted(m) if isinstance(m, dict) else type(m).__name__
            raise ValueError(f"{where}: metadata keys must be exactly {sorted(expected)}, got {got}")
        try:
            arr = {name: files[f"{i}/{name}"] for name in _ARRAYS}
        except KeyError as e:
            raise ValueError(f"{where} is missing array {e}") from None
        for name, a in arr.items():
            if a.dtype.kind not in "iuf":
                raise ValueError(f"{where}: {name} has dtype {a.dtype}; it must hold real numbers")
        arr = {name: a.astype(np.float64) for name, a in arr.items()}
        if m["env_id"] not in ENVS:
            raise ValueError(f"{where}: unknown env id {m['env_id']!r}; known: {sorted(ENVS)}")
        if (
            not isinstance(m["control_hz"], (int, float))
            or not isinstance(m["duration"], (int, float))
            or m["control_hz"] <= 0
            or round(m["duration"] * m["control_hz"]) != len(arr["actions"])
        ):
            raise ValueError(
                f"{where}: duration {m['duration']!r} s at control_hz {m['control_hz']!r} does not "
                f"match its {len(arr['actions'])} actions"
            )
        demo = Demo(**m, **arr)
        _check_metadata(demo, where)  # the schema first, then the digests, then the content's evidence
        if recorded is not None:
            check_digests(demo, recorded[i], where)
        validate(demo, where=where)
        demos.append(demo)
    check_labels(demos, header.get("context"), header.get("seed"), path)
    return demos


def check_labels(demos: list[Demo], context, seed, where) -> None:
    """A file's or dataset's context and seed determine its demos' tasks (``context_specs``): demo j of the
    context has seed ``seed + j``, and its duration and goal are spec j's. Each demo must be one of them (a
    subset is fine), so an edited label is refused rather than recorded downstream."""
    if context is None or seed is None:
        return  # a custom set of demos: nothing to check against
    specs = context_specs(context, seed)
    seen = set()
    for i, d in enumerate(demos):
        j = d.seed - seed
        offset = np.asarray(d.env_kwargs.get("goal_offset", (np.nan, np.nan)), dtype=np.float64)
        if (
            not 0 <= j < len(specs)
            or j in seen
            or abs(float(d.duration) - specs[j]["duration"]) > 1e-9
            or offset.shape != (2,)
            or not np.allclose(offset, specs[j]["goal_offset"], atol=1e-12)
        ):
            raise ValueError(
                f"{where}: labelled context {context!r} with seed {seed}, but demo {i} (seed {d.seed}) is not "
                "one of that context's tasks (its durations, goals and seeds, from context_specs): the label was "
                "edited or belongs to other demos"
            )
        seen.add(j)


def _unique_keys(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise json.JSONDecodeError(f"duplicate keys {sorted({k for k in keys if keys.count(k) > 1})}", "", 0)
    return dict(pairs)


def validate(demo: Demo, where: str = "demo") -> None:
    """Check the metadata's fields (one schema for demo files and datasets), shapes and values, and the demo's
    evidence of its env; raises ValueError naming what is wrong."""
    _check_metadata(demo, where)
    T = len(demo.actions)
    k = demo.goal.shape[0] if demo.goal.ndim == 2 else -1
    expected = {
        "joint_positions": (T + 1, robot.N_JOINTS),
        "joint_velocities": (T + 1, robot.N_JOINTS),
        "keypoints": (T + 1, k, 3),
        "actions": (T, robot.N_JOINTS),
        "goal": (k, 3),
    }
    if T < 1:
        raise ValueError(f"{where}: has length 0; a demo needs at least one action")
    for name, shape in expected.items():
        a = np.asarray(getattr(demo, name))
        if a.shape != shape:
            raise ValueError(f"{where}: {name} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: {name} contains NaN or inf")
    _check_goal_evidence(demo, where)
    _check_kinematic_evidence(demo, where)


def _check_metadata(demo: Demo, where: str) -> None:
    for name, (what, ok) in _SCHEMA.items():
        value = getattr(demo, name)
        if not ok(value):
            raise ValueError(f"{where}: metadata field {name!r} must be {what}, got {value!r}")
    # the fields that say one fact twice must agree: the env ran at the rate its kwargs gave it
    rate = demo.env_kwargs.get("control_hz", robot.CONTROL_HZ)
    if not _real(rate) or float(rate) != float(demo.control_hz):
        raise ValueError(
            f"{where}: metadata field 'control_hz' is {demo.control_hz!r}, but its env_kwargs ran the env at "
            f"{rate!r} Hz (the default {robot.CONTROL_HZ:g} Hz when they name none)"
        )


def _check_goal_evidence(demo: Demo, where: str) -> None:
    """A demo carries its own evidence of its env: its goal keypoints are that env's target for the goal
    offset it records (Place's bin and PegHole's hole lie at other places), so a relabelled env id is refused."""
    from tirl_envs.tasks import task_for

    offset = demo.env_kwargs.get("goal_offset") if isinstance(demo.env_kwargs, dict) else None
    if offset is None or np.shape(offset) != (2,):
        raise ValueError(f"{where}: env_kwargs records no goal_offset (two numbers, m); got {offset!r}")
    want = task_for(demo.env_id).desired_keypoints(tuple(float(v) for v in offset))
    if np.shape(demo.goal) != np.shape(want) or not np.allclose(demo.goal, want, atol=1e-6):
        raise ValueError(
            f"{where}: its goal keypoints {np.round(demo.goal, 4).tolist()} are not {demo.env_id}'s target for its "
            f"goal_offset {list(offset)} ({np.round(want, 4).tolist()}): the demo does not come from {demo.env_id}"
        )


#: How far a demo's recorded keypoints may lie from the kinematic model's keypoints of its recorded joints (m).
#: Measured on expert demos: <= 0.002 mm in PyBullet, <= 0.1 mm in MuJoCo (the grasp's give).
KEYPOINT_EVIDENCE_TOLERANCE = 0.005
#: How far its first joint positions may lie from the arm's start configuration (rad); measured: exactly 0.
START_EVIDENCE_TOLERANCE = 1e-3


def _check_kinematic_evidence(demo: Demo, where: str) -> None:
    """Its first joints are the start configuration of its backend's arm, and its keypoints are that arm's
    keypoints of its joints: keypoints or joints from elsewhere, or a relabelled backend, are refused."""
    from tirl_envs import kinematics

    try:
        arm = robot.arm(demo.backend)
    except ValueError as e:
        raise ValueError(f"{where}: env_kwargs['backend']: {e}") from None
    start_gap = float(np.abs(demo.joint_positions[0] - arm.start_q).max())
    if start_gap > START_EVIDENCE_TOLERANCE:
        raise ValueError(
            f"{where}: joint_positions[0] is {start_gap:.4f} rad from the {demo.backend} arm's start configuration "
            f"(allowed {START_EVIDENCE_TOLERANCE}): it does not start where {demo.env_id} starts"
        )
    model = kinematics.keypoints_np(demo.joint_positions, demo.backend)
    gap = np.linalg.norm(model - demo.keypoints, axis=-1).max(axis=-1)
    step = int(np.argmax(gap))
    if gap[step] > KEYPOINT_EVIDENCE_TOLERANCE:
        raise ValueError(
            f"{where}: keypoints at step {step} lie {gap[step] * 100:.2f} cm from the {demo.backend} arm's keypoints "
            f"of its joint_positions (allowed {KEYPOINT_EVIDENCE_TOLERANCE * 100:g} cm): the keypoints and joints "
            "do not come from one execution of this arm"
        )
