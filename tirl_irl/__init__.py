"""tirl_irl: learning time-invariant costs by bi-level model-based IRL, planning, and learned rewards."""

from __future__ import annotations

from tirl_envs.version import __version__  # noqa: F401  (the one definition)


def save_cost(cost, directory):
    """Write a cost checkpoint atomically (see ``tirl_irl.checkpoint``)."""
    from tirl_irl.checkpoint import save as _save

    return _save(cost, directory)


def load_cost(directory, *, env_id=None):
    """Load a cost checkpoint (see ``tirl_irl.checkpoint``); never unpickles code."""
    from tirl_irl.checkpoint import load_cost as _load

    return _load(directory, env_id=env_id)
