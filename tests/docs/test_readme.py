"""Every code block of the README runs as written, at the small sizes the README names: the test cuts
epochs, timesteps and SAC's warm-up (``SMALL``), and skips only the set-up block, which is what runs it."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(python|bash)\n(.*?)```", README, flags=re.S)
SMALL = [
    (r"epochs=\d[\d_]*", "epochs=20"),
    (r"--epochs \d+", "--epochs 20"),
    (r"\.learn\(\d[\d_]*\)", ".learn(60)"),
    (r"learning_starts=\d+", "learning_starts=30"),
    (r"--timesteps \d+", "--timesteps 60"),
]


def small(code: str) -> str:
    for pattern, repl in SMALL:
        code = re.sub(pattern, repl, code)
    return code


def test_the_readme_has_the_blocks_it_promises():
    kinds = [k for k, _ in BLOCKS]
    assert kinds.count("python") == 3 and kinds.count("bash") == 2
    setup = BLOCKS[0][1]
    assert [line.split("#")[0].strip() for line in setup.strip().splitlines()] == ["make bench", "make test"]
    assert len(README.splitlines()) <= 250
    assert "small sizes" in README  # the README says where the test shrinks its blocks


@pytest.mark.parametrize("index", range(1, len(BLOCKS)))
def test_readme_block_runs(index, tmp_path):
    kind, code = BLOCKS[index]
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}", "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-c", small(code)] if kind == "python" else ["bash", "-euo", "pipefail", "-c", small(code)]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    if kind == "python" and "print(" in code:
        assert done.stdout.strip(), "the block prints nothing"
    if "cm from the goal" in code:
        assert re.search(r"\d+\.\d\d cm from the goal", done.stdout), done.stdout
