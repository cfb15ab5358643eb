"""The benchmarks' process pool: its workers end with the run that started them."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tirl_bench.pool import process_pool

ROOT = Path(__file__).resolve().parents[1]
PARENT = """
import os, sys, time
from tirl_bench.pool import process_pool
if __name__ == "__main__":
    with process_pool(2) as pool:
        futures = [pool.submit(time.sleep, 120) for _ in range(4)]
        while len(pool._processes or {}) < 2:
            time.sleep(0.05)
        print(" ".join(str(p) for p in pool._processes), flush=True)
        if sys.argv[1] == "raise":
            time.sleep(0.5)
            raise RuntimeError("stop")
        time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _workers_after(how: str, tmp_path) -> tuple[list[int], float]:
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(script), how], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env
    )
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    t0 = time.monotonic()
    if how != "raise":
        proc.send_signal(getattr(signal, how))
    proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [p for p in pids if _alive(p)]
    for p in left:  # never leave a sleeper behind, even when the test fails
        os.kill(p, signal.SIGKILL)
    return left, time.monotonic() - t0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL", "raise"])
def test_workers_end_with_their_parent(how, tmp_path):
    left, waited = _workers_after(how, tmp_path)
    assert left == [], f"workers {left} outlived their parent ({how})"
    assert waited < 10  # they were stopped, not waited for (each job sleeps 120 s)


def test_pool_runs_jobs_and_refuses_bad_sizes():
    with process_pool(2) as pool:
        assert list(pool.map(abs, [-1, -2, 3])) == [1, 2, 3]
    with pytest.raises(ValueError, match="positive int"):
        with process_pool(0):
            pass


CTRL_C = """
import sys, time
from tqdm import tqdm
from tirl_bench.pool import process_pool

def job(i):
    for _ in tqdm(range(3), disable=True):  # training loops make a bar, which makes tqdm's lock
        pass
    open(f"{sys.argv[1]}/in-job-{i}", "w").close()
    time.sleep(120)

if __name__ == "__main__":
    try:
        with process_pool(2) as pool:
            futures = [pool.submit(job, i) for i in range(2)]
            while len(__import__("glob").glob(f"{sys.argv[1]}/in-job-*")) < 2:
                time.sleep(0.05)
            print("in their jobs", flush=True)
            time.sleep(120)
    except KeyboardInterrupt:
        sys.exit(130)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process groups and named semaphores")
def test_ctrl_c_on_a_pool_leaks_no_semaphores(tmp_path):
    script = tmp_path / "ctrl_c.py"
    script.write_text(CTRL_C)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
        # as from a terminal: SIGINT at its default (a test runner's worker may ignore it, and children inherit that)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert proc.stdout.readline().strip() == "in their jobs"  # each holding tqdm's lock
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "leaked semaphore" not in err, err
