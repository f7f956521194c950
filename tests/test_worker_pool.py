"""rig.learning.worker_pool: jobs side by side in worker processes, and an interrupted parent that stops them at
once instead of waiting for the runs in flight and the queued jobs."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from rig.learning.worker_pool import run_side_by_side
from rig.signals import Terminated, terminate_like_ctrl_c

JOB_S = 60.0


def _long_job(job: tuple) -> str:
    """Marks that it started (with its process id), then works for JOB_S unless killed."""
    folder, name = job
    (Path(folder) / f"{name}.started").write_text(str(os.getpid()))
    end = time.monotonic() + JOB_S
    while time.monotonic() < end:
        time.sleep(0.05)
    (Path(folder) / f"{name}.finished").write_text("")
    return name


def _square(job: int) -> int:
    return job * job


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _signal_once_started(folder: Path, count: int, signum: int) -> threading.Thread:
    def send():
        deadline = time.monotonic() + 20.0
        while len(list(folder.glob("*.started"))) < count and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(os.getpid(), signum)
    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


def test_every_job_runs_and_reports_in_the_parent():
    done = {}
    run_side_by_side(range(7), _square, lambda job, result: done.__setitem__(job, result), workers=2)
    assert done == {j: j * j for j in range(7)}


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_parent_kills_its_workers_and_starts_no_queued_job(tmp_path, signum):
    jobs = [(str(tmp_path), f"job{i}") for i in range(6)]
    t0 = time.monotonic()
    sender = _signal_once_started(tmp_path, 2, signum)
    with pytest.raises(KeyboardInterrupt) as err:
        with terminate_like_ctrl_c():            # the CLI's handlers: SIGTERM raises Terminated
            run_side_by_side(jobs, _long_job, lambda job, result: None, workers=2)
    sender.join()
    assert isinstance(err.value, Terminated) == (signum == signal.SIGTERM)
    # Well before one job's JOB_S: the parent did not wait for the runs in flight.
    assert time.monotonic() - t0 < JOB_S / 2
    started = sorted(tmp_path.glob("*.started"))
    assert len(started) == 2 and not list(tmp_path.glob("*.finished"))
    pids = [int(p.read_text()) for p in started]
    deadline = time.monotonic() + 5.0
    while not all(_gone(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(_gone(pid) for pid in pids)
