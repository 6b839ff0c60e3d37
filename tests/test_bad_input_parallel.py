"""``drift.parallel.map_runs`` when its caller is killed: the workers exit with it (issue 19)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# the caller: learn the workers' ids, then keep them busy with a long queue until it is killed
CALLER = """
import sys
sys.path.insert(0, {tests!r})
from drift.parallel import map_runs
from test_bad_input_parallel import sleep_then_pid
pids = sorted(set(map_runs(sleep_then_pid, [0.2] * 6, jobs=2)))
print(" ".join(map(str, pids)), flush=True)
map_runs(sleep_then_pid, [0.5] * 40, jobs=2)
"""


def sleep_then_pid(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting to be reaped counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_workers_exit_when_their_caller_is_killed():
    """``kill -9`` of the caller used to leave its workers finishing the queue and then idle
    forever; they now exit within a few seconds."""
    caller = subprocess.Popen([sys.executable, "-c", CALLER.format(tests=str(Path(__file__).parent))],
                              stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(p) for p in caller.stdout.readline().split()]
        assert len(workers) == 2 and all(_running(p) for p in workers)
        time.sleep(0.5)                               # the long queue is running
        caller.send_signal(signal.SIGKILL)
        caller.wait(timeout=10)
        deadline = time.monotonic() + 8.0
        while any(_running(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [p for p in workers if _running(p)]
        assert not left, f"workers {left} outlived their killed caller"
    finally:
        caller.kill()
        for p in workers if "workers" in locals() else []:
            if _running(p):
                os.kill(p, signal.SIGKILL)
