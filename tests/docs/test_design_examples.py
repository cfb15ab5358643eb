"""The design notes' runnable example (docs/design/scale.md's vector env) runs as a script, as a user would
paste it into a file: its worker is spawned, so it needs (and has) the ``__main__`` guard."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_the_vector_env_example_of_scale_md_runs_as_a_script(tmp_path):
    pytest.importorskip("stable_baselines3")
    text = (ROOT / "docs/design/scale.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "HybridVecEnv" in b]
    assert 'if __name__ == "__main__":' in block
    script = tmp_path / "example.py"
    script.write_text(block.replace(".learn(10_000)", ".learn(20)"))  # at a small size, as the README's test does
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240
    )
    assert run.returncode == 0, run.stderr[-2000:]
