"""Jobs side by side in forked worker processes that stop when the parent is interrupted.

A `concurrent.futures.ProcessPoolExecutor` on its own does not stop. Its workers inherit the parent's signal
handlers: rig/signals.py turns SIGTERM into an exception, which a worker sends back as its job's result before it
takes the next job. On Ctrl-C, `shutdown(cancel_futures=True)` still waits for the runs in flight and for the
jobs already handed to the workers' queue. Seen on `rig experiment li2018 --jobs 2`: after SIGTERM, more
than a minute of training went on. Here each worker ignores SIGINT (a terminal's Ctrl-C reaches the whole
process group; the parent decides) and dies on SIGTERM or SIGHUP. An interrupted parent terminates its
workers before it re-raises. So a job must be resumable from wherever it is killed (a training run
resumes from its last.pt). A job that fails with an ordinary error still lets the others in flight finish."""
from __future__ import annotations

import functools
import multiprocessing
import signal
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed

JOIN_TIMEOUT_S = 5.0


def run_side_by_side(jobs: Iterable, do: Callable, on_done: Callable, workers: int,
                     initializer: Callable[[], None] | None = None) -> None:
    """`do(job)` for every job in `workers` forked processes, `on_done(job, result)` in this process as each
    finishes. `do` must be a module-level function: every call is pickled to a worker."""
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=functools.partial(_start_worker, initializer))
    try:
        futures = {pool.submit(do, job): job for job in jobs}
        for done in as_completed(futures):
            on_done(futures[done], done.result())
    except KeyboardInterrupt:                       # Ctrl-C, and SIGTERM / SIGHUP through rig/signals.py
        workers_now = list((getattr(pool, "_processes", None) or {}).values())   # shutdown() forgets them
        # The executor cancels what it has not handed out yet (cancelling futures from here races its
        # bookkeeping); what it has handed out dies with the workers.
        pool.shutdown(wait=False, cancel_futures=True)
        _terminate(workers_now)
        raise
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)   # the runs in flight finish and keep their results
        raise
    finally:
        pool.shutdown(wait=True)


def _start_worker(initializer: Callable[[], None] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    if initializer is not None:
        initializer()


def _terminate(processes: list) -> None:
    """SIGTERM to every worker, then wait for each (bounded). The list comes from the executor's process table,
    which is private (Python 3.14 adds a public `terminate_workers()`; this project runs on 3.11)."""
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(JOIN_TIMEOUT_S)
