"""A process pool whose workers never outlive the run that started them.

``concurrent.futures.ProcessPoolExecutor`` leaves its spawned workers running when the parent is killed
(SIGTERM, SIGKILL, an out-of-memory kill): they finish their cell or agent, minutes later, on cores the next
run needs. Here each worker asks the kernel to send it SIGTERM when its parent dies (Linux ``prctl``), and
an exception in the parent (Ctrl-C included) cancels the queued jobs and stops the running ones instead of
waiting for them; workers hold no named semaphores, so stopping them leaks none. Results are written atomically, so a killed job leaves no half-written file; a rerun
resumes where it stopped.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

_PR_SET_PDEATHSIG = 1


def _worker_init(parent_pid: int) -> None:
    # Ctrl-C reaches the whole process group: the parent alone handles it, and stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    # tqdm makes a named multiprocessing lock on its first bar; a worker stopped by terminate() (Ctrl-C on the
    # parent) cannot unlink it, and the resource tracker then warns of "leaked semaphore objects"
    try:
        from tqdm import tqdm
    except ImportError:
        return
    tqdm.set_lock(threading.RLock())


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:  # the parent died before the request above was in place
        os._exit(1)


@contextmanager
def process_pool(workers: int):
    """A spawn-context ``ProcessPoolExecutor`` of ``workers`` processes, tied to this process's life."""
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(os.getpid(),)
    )
    try:
        yield pool
    except BaseException:
        # the running jobs too: otherwise the interpreter's exit waits for them. ``_processes`` is private
        # but has held the workers since Python 3.2 (shutdown clears it, so read it first).
        workers_now = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in workers_now:
            proc.terminate()
        for proc in workers_now:  # gone before the interpreter's exit joins the pool's manager thread
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()
        raise
    pool.shutdown(wait=True)


@contextmanager
def job_map(workers: int):
    """``map`` over a ``process_pool(workers)``, or the built-in ``map`` in this process for 1 worker (so a
    test's monkeypatches reach the jobs, and nothing is spawned)."""
    if workers == 1:
        yield map
        return
    with process_pool(workers) as pool:
        yield pool.map
