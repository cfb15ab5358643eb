"""tirl_irl: learning time-invariant costs by bi-level model-based IRL, planning, and learned rewards."""
from __future__ import annotations

__version__ = "0.2.0"


def load_cost(directory, *, env_id=None):
    """Load a cost checkpoint (see ``tirl_irl.checkpoint``); never unpickles code."""
    from tirl_irl.checkpoint import load_cost as _load
    return _load(directory, env_id=env_id)
