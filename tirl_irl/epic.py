"""EPIC (Gleave et al. 2021): a distance between reward functions that ignores potential shaping.

A reward R(s, a, s') is canonicalised against distributions of states S, S' and actions A,

    C(R)(s, a, s') = R(s, a, s') + E[γ R(s', A, S') − R(s, A, S') − γ R(S, A, S')],

which removes any potential shaping γ Φ(s') − Φ(s) exactly when S and S' are drawn alike (here: the same
samples); the distance is the Pearson distance sqrt((1 − ρ) / 2) of two canonical rewards over transitions.
Used to check that the ``potential`` form of a learned reward (``tirl_irl.rewards``) is the task reward it
shapes, not a new one. Rewards are vectorised functions ``R(s (N, ...), a (N, ...), s' (N, ...)) -> (N,)``
on arrays whose first axis indexes transitions.
"""

from __future__ import annotations

import numpy as np


def _pairs(x: np.ndarray, m: int) -> np.ndarray:
    """Each of x's N rows repeated m times, (N m, ...)."""
    return np.repeat(np.asarray(x), m, axis=0)


def _tile(x: np.ndarray, n: int) -> np.ndarray:
    """x's m rows tiled n times, (n m, ...)."""
    x = np.asarray(x)
    return np.tile(x, (n,) + (1,) * (x.ndim - 1))


def canonical(reward, s, a, s_next, states, actions, gamma: float) -> np.ndarray:
    """C(R) (N,) on transitions (s, a, s_next), with ``states`` (M, ...) as the samples of S and S' and
    ``actions`` (M, ...) as those of A (row j of each drawn together)."""
    n, m = len(s), len(states)
    r = np.asarray(reward(s, a, s_next), dtype=np.float64)
    after = np.asarray(reward(_pairs(s_next, m), _tile(actions, n), _tile(states, n)), dtype=np.float64)
    before = np.asarray(reward(_pairs(s, m), _tile(actions, n), _tile(states, n)), dtype=np.float64)
    rolled = np.roll(np.arange(m), 1)  # S and S' independent: S' is another sample than S
    mean = float(np.mean(reward(states, actions, states[rolled])))
    return r + gamma * after.reshape(n, m).mean(1) - before.reshape(n, m).mean(1) - gamma * mean


def epic_distance(reward_a, reward_b, s, a, s_next, states, actions, gamma: float) -> float:
    """The Pearson distance in [0, 1] between the canonical rewards of ``reward_a`` and ``reward_b``."""
    ca = canonical(reward_a, s, a, s_next, states, actions, gamma)
    cb = canonical(reward_b, s, a, s_next, states, actions, gamma)
    rho = float(np.corrcoef(ca, cb)[0, 1])
    return float(np.sqrt(max(0.0, 1.0 - rho) / 2.0))
