"""Without the new options (start poses, model mismatch, contact measures), the envs step bit for bit as the
code of the last release before them did: the same rollout in a fresh process on each tree."""

import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BEFORE = "42f2e81"  # main before TIRL-PegHole-v1, the splits and the measures
#: observations, keypoints and rewards of six episodes (with and without the older perturbations)
ROLLOUT = """
import hashlib, sys, numpy as np, gymnasium as gym, tirl_envs
h = hashlib.sha256()
for env_id, backend in (("TIRL-Place-v0", "pybullet"), ("TIRL-PegHole-v0", "pybullet"), ("TIRL-PegHole-v0", "mujoco")):
    env = gym.make(env_id, backend=backend, duration=2.0, goal_offset=(0.01, -0.02))
    rng = np.random.default_rng(0)
    for seed, options in ((0, None), (1, {"perturbations": ["push", "noise", "latency"]})):
        obs, info = env.reset(seed=seed, options=options)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 7))
            done = term or trunc
            for v in (obs["observation"], obs["achieved_goal"], info["keypoints"], np.float64(r)):
                h.update(np.ascontiguousarray(v).tobytes())
    env.close()
print(h.hexdigest())
"""


def _digest(tree: Path, tmp_path: Path) -> str:
    run = subprocess.run(
        [sys.executable, "-c", ROLLOUT],
        cwd=tmp_path,
        env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout.strip().splitlines()[-1]


def test_the_envs_step_as_before_the_new_options(tmp_path):
    pytest.importorskip("mujoco")
    if shutil.which("git") is None:
        pytest.skip("needs git")
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", BEFORE, "tirl_envs"], capture_output=True
    )
    if archive.returncode != 0:
        pytest.skip(f"commit {BEFORE} is not in this checkout (a shallow clone?)")
    old = tmp_path / "old"
    old.mkdir()
    (tmp_path / "old.tar").write_bytes(archive.stdout)
    with tarfile.open(tmp_path / "old.tar") as tar:
        tar.extractall(old, filter="data")
    assert _digest(old, tmp_path) == _digest(ROOT, tmp_path)
