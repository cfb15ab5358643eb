"""Damaged and mislabelled inputs, tried as a new user would: each probe prepares its input, runs the ``tirl``
command in a fresh process, and checks that it is refused in one line (rc 2) naming what is wrong, in time.

    python -m benchmarks.integrity_probes            # every probe (~3 min on 2 cores)
    python -m benchmarks.integrity_probes -k minari  # the probes whose name holds "minari"

The probes are variations of the cases the unit tests cover (other fields, other damage, other envs), so a
check that only matches the tests' exact edits shows up here. Prints one row per probe and exits 1 if any fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _train(folder: Path, *source: str) -> list[str]:
    return ["train", "--epochs", "1", "--cost", "rbf", *source, "--out", str(folder / "run")]


@dataclasses.dataclass(frozen=True)
class Probe:
    name: str
    prepare: Callable[[Path], list[str]]  # makes the input under a folder, returns the tirl arguments
    expect: str  # a substring of the one-line error
    limit_s: float = 60.0


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its size and modification time: a refused command changes none."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()
    }


def _tirl(args: list[str], env: dict) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    run = subprocess.run(
        [sys.executable, "-m", "tirl_bench.cli", *args], capture_output=True, text=True, env=env, timeout=300
    )
    return run.returncode, run.stderr.strip(), time.perf_counter() - t0


_CACHE: dict[str, list] = {}


def _demos(env_id="TIRL-Place-v0", backend="pybullet"):
    from tirl_envs import demos

    key = f"{env_id}/{backend}"
    if key not in _CACHE:
        _CACHE[key] = demos.collect(env_id, "b", 1, backend=backend)[:3]
    return _CACHE[key]


def _npz(folder: Path, header_edit=None, array_edit=None, env_id="TIRL-Place-v0", backend="pybullet") -> Path:
    """A demos file of ``env_id`` with its JSON header and arrays edited in place (digests left as written)."""
    from tirl_envs import demos

    good = folder / "good.npz"
    demos.save(_demos(env_id, backend), good, context="b", seed=1)
    with np.load(good) as z:
        arrays = dict(z.items())
    header = json.loads(arrays.pop("__meta__").tobytes().decode())
    if header_edit:
        header_edit(header)
    if array_edit:
        array_edit(arrays)
    arrays["__meta__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    bad = folder / "bad.npz"
    bad.write_bytes(buf.getvalue())
    return bad


def _forge(header: dict, index: int, **changes) -> None:
    """Change demo ``index``'s metadata and recompute its digests: a self-consistent forgery."""
    from tirl_envs import demos

    d = dataclasses.replace(_demos()[index], **changes)
    header["demos"][index].update({k: getattr(d, k) for k in header["demos"][index]})
    header["digests"][index] = demos.digests(d)


def _dataset(folder: Path, dataset_id="tirl/Place/probe-v0") -> Path:
    from tirl_envs import datasets

    datasets.to_minari(_demos(), dataset_id)
    return folder / "minari" / dataset_id / "data"


def _probes() -> list[Probe]:
    def one_demo_relabelled(f):  # only demo 2 of 3 says PegHole, with its digest forged to match
        return _train(f, "--demos", str(_npz(f, header_edit=lambda h: _forge(h, 2, env_id="TIRL-PegHole-v1"))))

    def seed_edited(f):  # a plausible seed, digest untouched
        return _train(f, "--demos", str(_npz(f, header_edit=lambda h: h["demos"][1].update(seed=7))))

    def duration_forged(f):  # a duration that still fits the action count at 10 Hz, control_hz forged too
        def edit(h):
            _forge(h, 0, control_hz=10.0, duration=_demos()[0].horizon / 10.0)

        return _train(f, "--demos", str(_npz(f, header_edit=edit)))

    def joints_shifted(f):  # joints moved by 0.05 rad after the start, keypoints and digests left
        def edit(a):
            a["0/joint_positions"][5:, 0] += 0.05

        return _train(f, "--demos", str(_npz(f, array_edit=edit)))

    def truncated(f):
        good = _npz(f)
        good.write_bytes(good.read_bytes()[:-200])
        return _train(f, "--demos", str(good))

    def extra_member(f):
        return _train(f, "--demos", str(_npz(f, array_edit=lambda a: a.update({"9/actions": np.zeros((3, 7))}))))

    def unknown_backend(f):  # forged with its digest, so only the backend check can refuse it
        kwargs = {**_demos()[0].env_kwargs, "backend": "gpu"}
        return _train(f, "--demos", str(_npz(f, header_edit=lambda h: _forge(h, 0, env_kwargs=kwargs))))

    def header_context_bogus(f):
        return _train(f, "--demos", str(_npz(f, header_edit=lambda h: h.update(context="z"))))

    def peghole_relabelled_place(f):  # the other direction: PegHole demos that say Place
        edit = lambda h: [d.update(env_id="TIRL-Place-v0") for d in h["demos"]]  # noqa: E731
        return _train(f, "--demos", str(_npz(f, env_id="TIRL-PegHole-v1", header_edit=edit)))

    def minari_episode_seed(f):
        import minari

        _dataset(f)
        storage = minari.load_dataset("tirl/Place/probe-v0").storage
        storage.update_episode_metadata([{"tirl/warp": "none"}], episode_indices=[1])  # episode 1's warp label edited
        return _train(f, "--dataset", "tirl/Place/probe-v0")

    def minari_metadata_missing(f):
        (_dataset(f) / "metadata.json").unlink()
        return _train(f, "--dataset", "tirl/Place/probe-v0")

    def minari_metadata_string(f):
        (_dataset(f) / "metadata.json").write_text('"hello"')
        return _train(f, "--dataset", "tirl/Place/probe-v0")

    def minari_observation(f):
        import h5py

        with h5py.File(_dataset(f) / "main_data.hdf5", "r+") as h:
            h["episode_2/observations/desired_goal"][4] += 0.02
        return _train(f, "--dataset", "tirl/Place/probe-v0")

    def minari_root_is_a_file(f):
        (f / "minari").rmdir()
        (f / "minari").write_text("not a folder")
        return ["demos", "--context", "b", "--minari", "tirl/Place/new-v0"]

    def out_under_a_file(f):  # (a read-only folder would not do: root writes anywhere)
        (f / "file").write_text("")
        return ["train", "--epochs", "1", "--out", str(f / "file" / "run")]

    def ray_bench(address):  # the micro grid on a Ray cluster at ``address``
        return lambda f: [
            "bench",
            "--preset",
            "micro",
            "--executor",
            "ray",
            "--address",
            address,
            "--out",
            str(f / "r"),
        ]

    ray_malformed, ray_unroutable = ray_bench("ray://nohost"), ray_bench("10.255.255.1:6379")

    def eval_checkpoint_is_demos(f):
        return ["eval", "--checkpoint", str(_npz(f))]

    def flags(*argv):
        return lambda f: [a.replace("{f}", str(f)) for a in argv]

    def checkpoint(f, edit) -> list[str]:  # a tiny trained checkpoint, then damaged by edit(folder)
        from tirl_envs import demos

        path = f / "d.npz"
        demos.save(_demos(), path, context="b", seed=1)
        ck = f / "ck"
        subprocess.run(
            [sys.executable, "-m", "tirl_bench.cli", *_train(f, "--demos", str(path))[:-1], str(ck)],
            capture_output=True,
            check=True,
        )
        edit(ck)
        return ["eval", "--checkpoint", str(ck), "--durations", "2", "--bins", "1", "--goals-per-bin", "1"]

    def training_list(ck):
        meta = json.loads((ck / "cost.json").read_text())
        meta["training"] = [1]
        (ck / "cost.json").write_text(json.dumps(meta))

    def foreign_weights(ck):  # another model's safetensors file, with the SHA-256 in cost.json recomputed
        import hashlib

        from safetensors.numpy import save

        data = save({"encoder.weight": np.zeros((4, 3), np.float32)})
        (ck / "weights.safetensors").write_bytes(data)
        meta = json.loads((ck / "cost.json").read_text())
        meta["weights_sha256"] = hashlib.sha256(data).hexdigest()
        (ck / "cost.json").write_text(json.dumps(meta))

    def tiny_checkpoint(f, env_id="TIRL-Place-v0") -> Path:
        from tirl_envs import demos

        path = f / "d.npz"
        demos.save(_demos(env_id), path, context="b", seed=1)
        ck = f / "ck"
        subprocess.run(
            [sys.executable, "-m", "tirl_bench.cli", *_train(f, "--demos", str(path))[:-1], str(ck)],
            capture_output=True,
            check=True,
        )
        return ck

    def train_over_a_checkpoint(f):
        ck = tiny_checkpoint(f)
        return _train(f, "--demos", str(f / "d.npz"))[:-1] + [str(ck)]

    def demos_over_a_file(f):
        (f / "demos.npz").write_bytes(b"mine")
        return ["demos", "--context", "b", "--out", str(f / "demos.npz")]

    def interrupted_run(f, damage=None) -> list[str]:
        """A training run stopped after its first snapshot (in this process), its snapshot then edited."""
        from safetensors import safe_open
        from safetensors.torch import save_file

        from tirl_bench.cli import main as tirl_main
        from tirl_irl import train as train_mod

        real = train_mod.Snapshots.save

        def stop(self, epoch, *a):
            real(self, epoch, *a)
            raise KeyboardInterrupt

        train_mod.Snapshots.save, argv = stop, ["train", "--cost", "rbf", "--context", "b", "--epochs", "6"]
        argv += ["--snapshot-every", "3", "--out", str(f / "run")]
        try:
            tirl_main(argv)
        finally:
            train_mod.Snapshots.save = real
        snap = f / "run" / "snapshot.safetensors"
        if damage:
            with safe_open(str(snap), framework="pt") as z:
                values, tensors = json.loads(z.metadata()["tirl"]), {k: z.get_tensor(k) for k in z.keys()}
            damage(values)
            save_file(tensors, str(snap), metadata={"tirl": json.dumps(values)})
        return argv + ["--resume"]

    def snapshot_epoch_negative(f):
        return interrupted_run(f, lambda v: v.update(epoch=-3))

    def resume_with_other_epochs(f):
        argv = interrupted_run(f)
        return [a if a != "6" else "9" for a in argv]

    def minari_episode_seed_text(f):
        import minari

        _dataset(f)
        storage = minari.load_dataset("tirl/Place/probe-v0").storage
        storage.update_episode_metadata([{"seed": "x"}], episode_indices=[0])
        return _train(f, "--dataset", "tirl/Place/probe-v0")

    def rl_checkpoint_other_env(f):
        return ["rl", "--checkpoint", str(tiny_checkpoint(f)), "--env", "TIRL-PegHole-v1", "--out", str(f / "rl")]

    def rl_checkpoint_weights_replaced(f):
        ck = tiny_checkpoint(f)
        (ck / "weights.safetensors").write_bytes(b"not weights")
        return ["rl", "--checkpoint", str(ck), "--out", str(f / "rl")]

    def eval_place_cost_on_peghole(f):
        return ["eval", "--checkpoint", str(tiny_checkpoint(f)), "--env", "TIRL-PegHole-v1", "--durations", "2"]

    def eval_replan_every_open_loop(f):
        return ["eval", "--checkpoint", str(tiny_checkpoint(f)), "--replan-every", "3", "--durations", "2"]

    def ray_auto(f):
        return ray_bench("auto")(f)

    return [
        Probe("train: over a checkpoint, no --force", train_over_a_checkpoint, "already holds a checkpoint"),
        Probe("demos: over a file, no --force", demos_over_a_file, "pass --force", limit_s=15),
        Probe("train: --resume, snapshot epoch -3", snapshot_epoch_negative, "damaged training snapshot"),
        Probe("train: --resume with --epochs changed", resume_with_other_epochs, "epochs"),
        Probe("train: a 300-byte --out name", flags("train", "--epochs", "1", "--out", "{f}/" + "x" * 300), "not", 15),
        Probe("minari: an episode seed 'x'", minari_episode_seed_text, "seed"),
        Probe("rl: --checkpoint of another env", rl_checkpoint_other_env, "trained on 'TIRL-Place-v0'", limit_s=30),
        Probe("rl: --checkpoint with replaced weights", rl_checkpoint_weights_replaced, "recorded hash", limit_s=30),
        Probe("eval: a Place cost on PegHole", eval_place_cost_on_peghole, "trained on"),
        Probe("eval: --replan-every, open loop", eval_replan_every_open_loop, "--replan-every"),
        Probe("eval: --perturb unknown", flags("eval", "--checkpoint", "{f}", "--perturb", "wind"), "perturb", 15),
        Probe("ray: auto, no cluster", ray_auto, "Ray found no cluster at 'auto'", limit_s=30),
        Probe("earlier: train --epochs 0", flags("train", "--epochs", "0", "--out", "{f}/r"), "epochs", 15),
        Probe("earlier: train --outer-lr inf", flags("train", "--outer-lr", "inf", "--out", "{f}/r"), "outer", 15),
        Probe(
            "earlier: train --demos missing", flags("train", "--demos", "{f}/none.npz", "--out", "{f}/r"), "none.npz"
        ),
        Probe(
            "earlier: bench --durations ''",
            flags("bench", "--preset", "micro", "--durations", "", "--out", "{f}"),
            "durations",
            15,
        ),
        Probe(
            "earlier: bench --durations 0",
            flags("bench", "--preset", "micro", "--durations", "0", "--out", "{f}"),
            "duration",
            15,
        ),
        Probe(
            "earlier: bench --bins 50", flags("bench", "--preset", "micro", "--bins", "50", "--out", "{f}"), "bins", 15
        ),
        Probe(
            "earlier: bench --bins -1", flags("bench", "--preset", "micro", "--bins", "-1", "--out", "{f}"), "bins", 15
        ),
        Probe("earlier: eval, training is a list", lambda f: checkpoint(f, training_list), "training"),
        Probe("earlier: eval, foreign weights", lambda f: checkpoint(f, foreign_weights), "weights"),
        Probe(
            "npz: one demo of three relabelled, digest forged",
            one_demo_relabelled,
            "does not come from TIRL-PegHole-v1",
        ),
        Probe(
            "npz: PegHole demos relabelled Place",
            peghole_relabelled_place,
            "field 'env_id' differs from the content digest",
        ),
        Probe("npz: a seed edited", seed_edited, "demo 1: field 'seed' differs from the content digest"),
        Probe("npz: control_hz and duration forged", duration_forged, "demo 0: metadata field 'control_hz' is 10.0"),
        Probe("npz: joints shifted", joints_shifted, "field 'joint_positions' differs from the content digest"),
        Probe("npz: truncated", truncated, "not a readable tirl demos file"),
        Probe("npz: an extra member", extra_member, "belong to no demo"),
        Probe("npz: unknown backend", unknown_backend, "backend"),
        Probe("npz: header context bogus", header_context_bogus, "header field 'context'"),
        Probe("minari: episode label edited", minari_episode_seed, "field 'warp' differs from the content digest"),
        Probe("minari: metadata.json missing", minari_metadata_missing, "probe-v0"),
        Probe("minari: metadata.json a string", minari_metadata_string, "metadata.json"),
        Probe("minari: an observation edited", minari_observation, "episode 2: observations['desired_goal'] at step 4"),
        Probe("minari: datasets root is a file", minari_root_is_a_file, "not writable", limit_s=15),
        Probe("train: --out under a file", out_under_a_file, "is not writable", limit_s=15),
        Probe("ray: address without a port", ray_malformed, "not host:port", limit_s=15),
        Probe("ray: unroutable address", ray_unroutable, "10.255.255.1:6379", limit_s=15),
        Probe("eval: --checkpoint is a demos file", eval_checkpoint_is_demos, "checkpoint", limit_s=15),
    ]


#: In-process cases of the earlier hardening, each a script that prints OK when the library behaves.
SNIPPETS = {
    "env: a 0-step horizon is refused at make": """
import gymnasium as gym, tirl_envs
try: gym.make("TIRL-PegHole-v1", duration=1.0, control_hz=0.4)
except ValueError as e: print("OK" if "0 control steps" in str(e) else e)
""",
    "env: a refused reset changes nothing": """
import gymnasium as gym, numpy as np, tirl_envs
env = gym.make("TIRL-PegHole-v1"); env.reset(seed=0)
try: env.reset(options={"duration": 2.5, "goal_offset": (0.5, 0.5)})
except ValueError: print("OK" if env.unwrapped.episode_duration == 4.0 else "changed")
""",
    "env: complex, string and NaN actions are refused": """
import gymnasium as gym, numpy as np, tirl_envs
env = gym.make("TIRL-PegHole-v1", backend="mujoco"); env.reset(seed=0); bad = 0
for a in (np.full(7, 1j), "left", np.full(7, np.nan), {"a": 1}):
    try: env.step(a)
    except ValueError: bad += 1
print("OK" if bad == 4 else bad)
""",
    "env: step after close names the closed env": """
import gymnasium as gym, numpy as np, tirl_envs
env = gym.make("TIRL-PegHole-v1", backend="mujoco"); env.reset(); env.close()
try: env.step(np.zeros(7))
except gym.error.ClosedEnvironmentError as e: print("OK" if "closed PegHoleEnv" in str(e) else e)
""",
    "env: 20 unclosed envs are freed by gc": """
import gc, gymnasium as gym, pybullet as p, tirl_envs
ids = []
for _ in range(20):
    env = gym.make("TIRL-PegHole-v1"); ids.append(env.unwrapped._backend._client); del env
gc.collect(); print("OK" if not any(p.isConnected(physicsClientId=c) for c in ids) else "leak")
""",
    "env: copy.copy of a PegHole env in MuJoCo is independent": """
import copy, gymnasium as gym, numpy as np, tirl_envs
env = gym.make("TIRL-PegHole-v1", backend="mujoco"); env.reset(seed=0); other = copy.copy(env); other.close()
env.step(np.zeros(7)); print("OK")
""",
    "env: a set of perturbation names is refused": """
import gymnasium as gym, tirl_envs
env = gym.make("TIRL-Place-v0")
try: env.reset(seed=0, options={"perturbations": {"goal-shift", "push"}})
except ValueError as e: print("OK" if "set" in str(e) and "list" in str(e) else e)
""",
    "env: a speed change ends the phase at exactly 1": """
import gymnasium as gym, numpy as np, tirl_envs
from tirl_envs.perturbations import SpeedChange
env = gym.make("TIRL-Place-v0", duration=1.9); env.reset(seed=0, options={"perturbations": [SpeedChange(at=0.05, duration=2)]})
done = False
while not done: _, _, term, trunc, info = env.step(np.zeros(7)); done = term or trunc
print("OK" if info["phase"] == 1.0 else repr(info["phase"]))
""",
    "env: a goal shift at the workspace edge stays legal": """
import gymnasium as gym, numpy as np, tirl_envs
from tirl_envs.envs.base import check_goal_offset
env = gym.make("TIRL-PegHole-v1", goal_offset=(0.0, -0.0795)); ok = 0
for seed in range(20):
    env.reset(seed=seed, options={"perturbations": ["goal-shift"]})
    for _ in range(env.unwrapped.horizon): *_, info = env.step(np.zeros(7))
    ok += np.array_equal(check_goal_offset(env.unwrapped._episode_offset), env.unwrapped._episode_offset)
print("OK" if ok == 20 else ok)
""",
    "files: demos get the umask's mode": """
import os, tempfile, tirl_envs.demos as d
path = os.path.join(tempfile.mkdtemp(), "x.bin"); os.umask(0o022); d.atomic_write_bytes(path, b"1")
print("OK" if (os.stat(path).st_mode & 0o777) == 0o644 else oct(os.stat(path).st_mode))
""",
}


def _run_snippets(names_with: str) -> int:
    failed = 0
    for name, code in SNIPPETS.items():
        if names_with not in name:
            continue
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        out = run.stdout.strip().splitlines()[-1:] or [run.stderr.strip()[-150:]]
        ok = run.returncode == 0 and out == ["OK"]
        failed += not ok
        print(
            f"{name:52} {run.returncode:3d} {time.perf_counter() - t0:5.1f}  {'pass' if ok else 'FAIL'}: {out[0][:150]}"
        )
    return failed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-k", default="", help="run the probes whose name holds this text")
    args = parser.parse_args(argv)
    failed = 0
    print(f"{'probe':52} {'rc':>3} {'s':>5}  verdict: first line of the error")
    for probe in (p for p in _probes() if args.k in p.name):
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            (folder / "minari").mkdir()
            env = {**os.environ, "MINARI_DATASETS_PATH": str(folder / "minari"), "TORCH_NUM_THREADS": "1"}
            os.environ["MINARI_DATASETS_PATH"] = env["MINARI_DATASETS_PATH"]  # the preparation writes there too
            argv_ = probe.prepare(folder)
            before = _files(folder)
            rc, err, seconds = _tirl(argv_, env)
            last = err.splitlines()[-1] if err else ""
            one_line = len(err.splitlines()) == 1 and last.startswith("tirl")  # no banner, no traceback
            untouched = _files(folder) == before  # nothing written, replaced or removed
            ok = rc == 2 and one_line and untouched and probe.expect in last and seconds <= probe.limit_s
            failed += not ok
            why = "" if untouched else " [files changed]"
            print(f"{probe.name:52} {rc:3d} {seconds:5.1f}  {'pass' if ok else 'FAIL'}: {last[:150]}{why}")
    failed += _run_snippets(args.k)
    total = len([p for p in _probes() if args.k in p.name]) + len([n for n in SNIPPETS if args.k in n])
    print(f"{failed} of {total} probes failed" if failed else f"all {total} probes passed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
