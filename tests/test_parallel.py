"""Learning runs in parallel: local processes, any Executor, a local Dask cluster."""

from __future__ import annotations

import os

import pytest

from drift.parallel import dask_executor, map_runs


def square_with_threads(x):
    """Module level (picklable): the value and the BLAS thread setting the worker saw."""
    return x * x, os.environ.get("OPENBLAS_NUM_THREADS")


def worker_view(name):
    """The worker's process id, the variable ``name`` and its SIGINT handler."""
    import signal

    return os.getpid(), os.environ.get(name), signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def fails_on_three(x):
    if x == 3:
        raise ValueError("run 3 failed")
    return x


def test_processes_keep_order_and_one_blas_thread():
    out = map_runs(square_with_threads, [3, 1, 2], jobs=2, progress="test runs")
    assert [v for v, _ in out] == [9, 1, 4]
    assert {t for _, t in out} == {"1"}


def test_serial_and_failure_is_raised():
    assert [v for v, _ in map_runs(square_with_threads, [2, 5], jobs=1)] == [4, 25]
    with pytest.raises(ValueError, match="run 3 failed"):
        map_runs(fails_on_three, [1, 3, 4], jobs=2)


def test_workers_are_kept_while_the_environment_is_unchanged(monkeypatch):
    """A second call reuses the workers of the first (no new start-up); a changed environment
    variable gives new workers that see it; workers ignore SIGINT (the caller handles it)."""
    monkeypatch.setenv("DRIFT_T_WORKER", "a")
    first = map_runs(worker_view, ["DRIFT_T_WORKER"] * 4, jobs=2)
    second = map_runs(worker_view, ["DRIFT_T_WORKER"] * 4, jobs=2)
    assert {v for _, v, _ in first + second} == {"a"}
    assert all(ignored for _, _, ignored in first + second)
    assert {pid for pid, _, _ in second} <= {pid for pid, _, _ in first}
    assert os.getpid() not in {pid for pid, _, _ in first}
    monkeypatch.setenv("DRIFT_T_WORKER", "b")
    third = map_runs(worker_view, ["DRIFT_T_WORKER"] * 4, jobs=2)
    assert {v for _, v, _ in third} == {"b"}
    assert not {pid for pid, _, _ in third} & {pid for pid, _, _ in first}


def test_a_failed_run_keeps_the_workers_usable():
    with pytest.raises(ValueError, match="run 3 failed"):
        map_runs(fails_on_three, [1, 3, 4], jobs=2)
    assert map_runs(fails_on_three, [1, 2, 4], jobs=2) == [1, 2, 4]


def test_tiny_sweep_on_a_local_dask_cluster(monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setenv("DRIFT_JOBS", "2")
    with dask_executor("local") as ex:
        out = map_runs(square_with_threads, list(range(5)), executor=ex, progress="dask")
    assert [v for v, _ in out] == [0, 1, 4, 9, 16]
    assert {t for _, t in out} == {"1"}


def test_environment_sets_and_restores(monkeypatch):
    import os

    from drift.parallel import environment

    monkeypatch.setenv("DRIFT_T_SET", "before")
    monkeypatch.delenv("DRIFT_T_UNSET", raising=False)
    with environment({"DRIFT_T_SET": "inside", "DRIFT_T_UNSET": "x"}):
        assert os.environ["DRIFT_T_SET"] == "inside" and os.environ["DRIFT_T_UNSET"] == "x"
    assert os.environ["DRIFT_T_SET"] == "before" and "DRIFT_T_UNSET" not in os.environ
