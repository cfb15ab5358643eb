"""Statistics for the leaderboard: mean and std over seeds, IQM with stratified-bootstrap CIs (rliable),
and the probability of improvement."""

from __future__ import annotations

import numpy as np
from scipy.stats import trim_mean


def mean_std(values) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof=1); a single value has no std (NaN), not a std of 0."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end)."""
    return float(trim_mean(np.asarray(values, dtype=np.float64).ravel(), 0.25))


def iqm_with_ci(
    scores: dict[str, np.ndarray], *, reps: int = 2000, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """IQM and its 95% stratified-bootstrap CI for each method. scores[m]: (n_runs, n_tasks)."""
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(seed)  # rliable draws from numpy's global generator
    point, ci = rly.get_interval_estimates(scores, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps)
    return {m: (float(point[m][0]), float(ci[m][0, 0]), float(ci[m][1, 0])) for m in scores}


def probability_of_improvement(x: np.ndarray, y: np.ndarray, *, higher_is_better: bool = True) -> float:
    """P(X > Y) averaged over tasks (rliable's Mann-Whitney form). x, y: (n_runs, n_tasks)."""
    from rliable import metrics

    if not higher_is_better:
        x, y = -np.asarray(x), -np.asarray(y)
    return float(metrics.probability_of_improvement(np.asarray(x), np.asarray(y)))
