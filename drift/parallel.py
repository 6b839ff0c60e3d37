"""Independent learning runs in parallel processes, behind one ``concurrent.futures`` interface.

Runs of different seeds are independent, so they are submitted to an ``Executor``: local
processes by default (``jobs`` of them, each with one BLAS thread, started with the ``spawn``
method so that the thread setting takes effect), or serially when ``jobs == 1``. The local
processes are kept for the next call (starting them and importing drift's learning code takes
most of a second, and Algorithm 1 calls this once per line it runs in parallel) as long as the
caller's environment variables, working directory and ``sys.path`` are the ones they were
started with; otherwise new ones are started, so a worker always sees what a fresh one would.
They ignore SIGINT: an interrupt reaches the caller, which then stops them; and each watches
its parent, exiting as soon as the caller dies (even by ``kill -9``) instead of finishing the
queue and then waiting forever. Any
``concurrent.futures.Executor`` may be passed instead; :func:`dask_executor` gives one for an
existing Dask cluster (``dask.distributed``, the optional extra ``drift[dask]``), named by its
scheduler address — or a throwaway local cluster with ``"local"``. A progress bar (tqdm) on
standard error counts finished runs when ``progress`` names the loop.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Callable, Sequence

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "DRIFT_THREADS")


def default_jobs() -> int:
    """Worker count: env ``DRIFT_JOBS`` or the number of CPUs."""
    return int(os.environ.get("DRIFT_JOBS", os.cpu_count() or 1))


def _progress(total: int, desc: str | None):
    if desc is None:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", leave=True)


def _collect(executor: Executor, fn: Callable, items: list, desc: str | None) -> list:
    futures = [executor.submit(fn, item) for item in items]
    bar = _progress(len(futures), desc)
    try:
        for _ in as_completed(futures):
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return [f.result() for f in futures]


def map_runs(fn: Callable, items: Sequence, *, jobs: int | None = None,
             executor: Executor | None = None, progress: str | None = None) -> list:
    """``[fn(item) for item in items]``, in parallel; results in the order of ``items``.

    ``fn`` and the items must be picklable (module-level functions, plain data).
    ``executor``: run on it instead of local processes; ``progress``: label of a progress bar.
    The first failed run's exception is raised after all runs have finished (finished runs
    that cache their results are not lost).
    """
    items = list(items)
    if executor is not None:
        return _collect(executor, fn, items, progress)
    jobs = default_jobs() if jobs is None else jobs
    if jobs <= 1 or len(items) <= 1:
        bar = _progress(len(items), progress)
        out = []
        for item in items:
            out.append(fn(item))
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        return out
    pool = _local_pool(jobs)
    try:
        # one BLAS thread per worker: inherited by workers spawned now, before numpy loads
        with environment({k: "1" for k in _THREAD_VARS}):
            return _collect(pool, fn, items, progress)
    except BaseException as exc:
        if not isinstance(exc, Exception):        # KeyboardInterrupt, SystemExit: stop the runs
            _close_local_pool(kill=True)
        raise


# The kept local worker processes: (pool, the environment they were started in).
_LOCAL: list = [None, None]


def _ignore_sigint() -> None:
    """Worker initializer: interrupts are the caller's (a notebook kernel's interrupt or
    shutdown signals its whole process group; idle workers would print tracebacks); and the
    worker exits when its parent dies (:func:`_exit_with_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()


def _exit_with_parent() -> None:
    """Start a daemon thread that ends this (worker) process when its parent process ends.

    A spawned child holds its parent's *sentinel*, a pipe that becomes readable when the parent
    exits however it exits; the thread waits on it and then calls ``os._exit``: the parent is
    gone, so no result could be delivered, and a killed caller leaves no idle workers behind.
    """
    import threading
    from multiprocessing.connection import wait

    parent = multiprocessing.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="drift-exit-with-parent", daemon=True).start()


def _local_pool(jobs: int) -> ProcessPoolExecutor:
    """The kept pool of ``jobs`` spawned workers, or a new one when there is none, it broke, or
    the caller's environment, working directory or ``sys.path`` changed since it started."""
    started_in = (jobs, tuple(sorted(os.environ.items())), os.getcwd(), tuple(sys.path))
    pool, key = _LOCAL
    if pool is not None and (key != started_in or getattr(pool, "_broken", False)):
        _close_local_pool()
        pool = None
    if pool is None:
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_ignore_sigint)
        _LOCAL[:] = [pool, started_in]
    return pool


def _close_local_pool(kill: bool = False) -> None:
    """Shut the kept workers down (``kill``: at once, abandoning their runs)."""
    pool = _LOCAL[0]
    _LOCAL[:] = [None, None]
    if pool is None:
        return
    if kill:
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
    pool.shutdown(wait=not kill, cancel_futures=True)


@contextmanager
def environment(values: dict):
    """Set the environment variables ``values`` (name -> string) for the duration of the
    context; each variable is restored afterwards (removed when it was not set)."""
    saved = {k: os.environ.get(k) for k in values}
    try:
        os.environ.update(values)
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def dask_executor(address: str):
    """A ``concurrent.futures.Executor`` on a Dask cluster, for :func:`map_runs`.

    ``address``: the scheduler of an existing cluster (``"tcp://host:8786"``), or ``"local"``
    for a local cluster of processes (one BLAS thread each) that lives as long as the context.
    Needs ``dask.distributed`` (``pip install drift[dask]``); without it, ``ImportError`` says so.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ImportError("dask_executor needs dask.distributed: pip install 'drift[dask]'") from exc
    if address == "local":
        env = {k: "1" for k in _THREAD_VARS}
        with LocalCluster(n_workers=default_jobs(), threads_per_worker=1, processes=True,
                          dashboard_address=None, env=env) as cluster, Client(cluster) as client:
            yield client.get_executor()
    else:
        with Client(address) as client:
            yield client.get_executor()
