"""The benchmark harness: timings of a known workload, unavailable cases, the table, and the
registered bench problems building to the reference values."""

from __future__ import annotations

import argparse
import concurrent.futures
import time

import numpy as np
import pytest

from drift.tools import bench


def test_time_case_counts_runs_and_orders_statistics():
    calls = []
    case = bench.Case("sleep", setup=lambda: 0.01, run=lambda d: (calls.append(1), time.sleep(d)))
    t = bench.time_case(case, repeats=5)
    assert len(calls) == 1 + 5 + 1                       # warm-up, timed runs, traced run
    assert 0.009 < t.min_s <= t.median_s <= t.max_s < 1.0
    assert t.repeats == 5 and t.iqr_s >= 0 and t.max_rss_bytes > 0
    with pytest.raises(ValueError, match="repeats must be >= 5"):
        bench.time_case(case, repeats=2)


def test_unavailable_case_is_reported_not_raised():
    with pytest.raises(bench.CaseUnavailable):
        bench.load_case("drift.no_such_module:case")
    assert isinstance(bench._measure("missing", "drift.no_such_module:case", 5), str)
    table = bench.markdown_table([("missing", "no module named drift.no_such_module")])
    assert "missing" in table and "not available" in table


def test_registered_bench_problem_evaluates_to_the_reference(bench_reference):
    case = bench.load_case("drift.mm.bench_problem:case_bench_car_small")
    J, dJ = case.run(case.setup())
    ref = next(c for c in bench_reference["cases"] if c["name"] == "bench-car-small")["outputs"]
    assert abs(J - ref["J"]) < 1e-9
    np.testing.assert_allclose(dJ, ref["dJdp_vector"], rtol=1e-8, atol=1e-10)


def test_a_single_case_runs_once_and_an_opt_in_case_only_when_named(monkeypatch):
    calls = []
    case = bench.Case("long", setup=lambda: 0.0, run=lambda d: calls.append(1), single=True)
    t = bench.time_case(case, repeats=5)
    assert len(calls) == 1 and t.repeats == 1 and t.min_s == t.median_s == t.max_s
    assert bench.FIGS67 in bench.OPT_IN and bench.FIGS67 in dict(bench.CASES)
    case67 = bench.load_case(dict(bench.CASES)[bench.FIGS67])
    assert case67.single
    measured = []
    monkeypatch.setattr(bench, "_measure", lambda name, target, repeats: measured.append(name) or "skip")

    class Pool(concurrent.futures.Executor):          # runs _measure in this process
        def __init__(self, *args, **kwargs):
            pass

        def submit(self, fn, *args):
            future = concurrent.futures.Future()
            future.set_result(fn(*args))
            return future

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", Pool)
    bench.main(argparse.Namespace(only=None, repeats=5, out=None, strict=False))
    assert bench.FIGS67 not in measured and len(measured) == len(bench.CASES) - len(bench.OPT_IN)
    measured.clear()
    bench.main(argparse.Namespace(only=[bench.FIGS67], repeats=5, out=None, strict=False))
    assert measured == [bench.FIGS67]


def test_figs67_case_recomputes_into_an_empty_store(monkeypatch):
    import os

    import drift.tools.notebooks

    seen = []

    def fake_run(path, parameters, output):
        seen.append((path.name, parameters["check_claims"], os.environ["DRIFT_RESULTS"],
                     os.environ["DRIFT_CACHE"]))

    monkeypatch.setattr(drift.tools.notebooks, "run_notebook", fake_run)
    monkeypatch.setenv("DRIFT_RESULTS", "kept")
    case = bench.load_case(dict(bench.CASES)[bench.FIGS67])
    tmp = case.setup()
    try:
        case.run(tmp)
    finally:
        case.teardown(tmp)
    assert [s[0] for s in seen] == ["fig06_drift_sigma_c.py", "fig07_turning.py"]
    assert all(not claims and res.startswith(str(tmp)) and cache.startswith(str(tmp))
               for _, claims, res, cache in seen)
    assert os.environ["DRIFT_RESULTS"] == "kept" and not tmp.exists()


def test_compare_measures_a_revision_and_this_checkout_in_their_own_trees():
    """--baseline: each side runs in a fresh process that imports drift from its own tree (the
    harness checks where drift came from), and the table gives both medians and their ratio."""
    name = "exp of 1e6 float64, numpy (glibc)"
    text = bench.compare("HEAD", [name], rounds=1, repeats=5)
    row = next(line for line in text.splitlines() if line.startswith(f"| {name}"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    old, new, ratio = float(cells[1]), float(cells[2]), float(cells[3])
    assert old > 0 and new > 0 and ratio == pytest.approx(new / old, rel=0.02)
    assert cells[4] == cells[5] == "1"
