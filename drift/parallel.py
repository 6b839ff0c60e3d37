"""Independent learning runs in parallel processes, behind one ``concurrent.futures`` interface.

Runs of different seeds are independent, so they are submitted to an ``Executor``: local
processes by default (``jobs`` of them, each with one BLAS thread, started with the ``spawn``
method so that the thread setting takes effect), or serially when ``jobs == 1``. Any
``concurrent.futures.Executor`` may be passed instead (for example a ``dask.distributed``
client's executor).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Callable, Sequence

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "DRIFT_THREADS")


def default_jobs() -> int:
    """Worker count: env ``DRIFT_JOBS`` or the number of CPUs."""
    return int(os.environ.get("DRIFT_JOBS", os.cpu_count() or 1))


def map_runs(fn: Callable, items: Sequence, *, jobs: int | None = None,
             executor: Executor | None = None) -> list:
    """``[fn(item) for item in items]``, in parallel; results in the order of ``items``.

    ``fn`` and the items must be picklable (module-level functions, plain data).
    """
    items = list(items)
    if executor is not None:
        return list(executor.map(fn, items))
    jobs = default_jobs() if jobs is None else jobs
    if jobs <= 1 or len(items) <= 1:
        return [fn(item) for item in items]
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    try:
        for k in _THREAD_VARS:
            os.environ[k] = "1"          # inherited by the spawned workers before numpy loads
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=ctx) as pool:
            return list(pool.map(fn, items))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
