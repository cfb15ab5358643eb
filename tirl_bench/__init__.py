"""tirl_bench: the top floor. The ``tirl`` command, the experiment grid and its presets, the methods a cell
runs, leaderboards, plots and statistics, and RL on learned rewards with its saved agents."""

from __future__ import annotations


def load_agent(directory):
    """Load an agent saved by ``tirl rl`` (see ``tirl_bench.rl_agents.load_agent``); never unpickles code."""
    from tirl_bench.rl_agents import load_agent as _load

    return _load(directory)
