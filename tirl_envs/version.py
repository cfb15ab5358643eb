"""The package version, the results version and the git commit: the one place each is defined.

``RESULTS_VERSION`` is part of every benchmark cell's config hash. Bump it with any change that can move a
result (physics, experts, tasks, training, planning, evaluation), so a rerun never reuses a cell computed by
code that computes differently. CHANGELOG.md records each bump.
"""

from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

__version__ = "1.1.0.dev0"
RESULTS_VERSION = 4


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the source tree this package runs from (``+dirty`` with uncommitted changes), or None
    when it is not a git checkout (an installed wheel)."""
    here = os.fspath(Path(__file__).resolve().parent)
    try:
        run = lambda *a: subprocess.run(
            ["git", "-C", here, *a], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        sha = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return sha + ("+dirty" if dirty else "") if sha else None


def provenance() -> dict:
    """What every manifest, cell, checkpoint and results file records about the code that wrote it."""
    return {"tirl_version": __version__, "results_version": RESULTS_VERSION, "git_commit": git_commit()}
