"""The thread policy: tirl's training and planning run with 1 torch thread unless told otherwise.

Our tensors are small (a few demos of ~30 steps, a 7-joint chain), so intra-op threads only add
synchronisation; on a busy 2-core machine torch's default of one thread per core made an outer epoch
5-24x slower. A fixed count also makes results bitwise reproducible: with 2 threads, parallel reductions
sum in another order and weights differ in the last bits (~1e-8). ``fit``, ``plan`` and the CLI take
``threads`` (default 1); the previous setting is restored afterwards, so callers' own torch code is untouched.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch

DEFAULT_THREADS = 1


def check_threads(threads) -> int:
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a whole number >= 1, got {threads!r}")
    return threads


@contextmanager
def torch_threads(threads: int = DEFAULT_THREADS):
    """Run the body with ``threads`` intra-op torch threads, then restore the previous count."""
    check_threads(threads)
    before = torch.get_num_threads()
    if before != threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
