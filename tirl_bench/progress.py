"""Progress of a benchmark run, one line per event: what is reused, what runs, what finished, and the time
left, estimated from the cells measured so far (by kind of cell: a cost's name and epochs, BC, naive)."""

from __future__ import annotations

import sys
import time
from collections import defaultdict


def kind_of(config: dict) -> str:
    """Cells of one kind take about the same time: the same method and training length."""
    m = config["method"]
    epochs = m.get("settings", {}).get("epochs")
    return f"{m['method']}:{m.get('cost', m.get('mover', ''))}:{epochs}"


class Progress:
    def __init__(self, total: int, reused: int, workers: int, *, enabled: bool = True, stream=None):
        self.total, self.done, self.workers = total, reused, workers
        self.enabled, self.stream = enabled, stream or sys.stderr
        self.t0 = time.perf_counter()
        self.seconds = defaultdict(list)  # kind -> measured cell seconds
        self.running: dict[str, str] = {}  # cell key -> label
        self.pending: dict[str, str] = {}  # cell key -> kind, for the estimate
        if reused:
            self._say(f"reused {reused} of {total} cells already computed with the same config")

    def measured(self, kind: str, seconds: float) -> None:
        """A cell cost known beforehand (e.g. a reused cell's), for the estimate."""
        self.seconds[kind].append(seconds)

    def queued(self, key: str, kind: str) -> None:
        self.pending[key] = kind

    def started(self, key: str, label: str) -> None:
        self.running[key] = label

    def finished(self, key: str, label: str, seconds: float) -> None:
        kind = self.pending.pop(key, None)
        self.running.pop(key, None)
        if kind is not None:
            self.seconds[kind].append(seconds)
        self.done += 1
        left = self.time_left()
        eta = "" if left is None else f"; about {_duration(left)} left"
        running = "" if not self.running else "; running: " + ", ".join(list(self.running.values())[:2])
        self._say(f"[{self.done}/{self.total}] {label} ({seconds:.0f} s){eta}{running}")

    def time_left(self) -> float | None:
        if not self.pending:
            return 0.0
        known = [s for v in self.seconds.values() for s in v]
        if not known:
            return None
        fallback = sum(known) / len(known)
        total = sum(_mean(self.seconds.get(k)) or fallback for k in self.pending.values())
        return total / max(1, min(self.workers, len(self.pending)))

    def _say(self, text: str) -> None:
        if self.enabled:
            print(f"tirl bench {_duration(time.perf_counter() - self.t0):>6}  {text}", file=self.stream, flush=True)


def _mean(v):
    return sum(v) / len(v) if v else None


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"
