"""The benchmark harness: timings of a known workload, unavailable cases, the table, and the
registered bench problems building to the reference values."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drift import bench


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
