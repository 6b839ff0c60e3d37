"""The numbers the guides in ``docs/`` state outside their generated blocks are those of the code,
the data or the tests they name (issue 26: every sentence of ``docs/`` that states a number is
generated from its table or checked by a test).

Checked here, each against what it quotes: ``docs/datasets.md``'s converted steady drift of the
two DART drift runs (and ``docs/lab.md``'s wheel slip there), ``docs/lab.md``'s description of
the DART authors' model (its lags and tire curves), ``docs/reproduction.md``'s reading of the
committed B × x0 sweep, ``docs/pilco-core.md``'s tolerances and ``docs/architecture.md``'s GP
subset test. The numbers the slow lab tests measure are checked by those tests
(``tests/test_lab_helps_where.py``, ``tests/test_lab_second_car_verdict.py``,
``tests/test_lab_second_car.py``); ``docs/lab.md``'s acceptance-suite sentence by
``tests/test_docs_lab.py``; the generated blocks by ``tests/test_reproduction_report.py`` and
``tests/test_docs_benchmarks.py``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _doc(name: str) -> str:
    """A page of ``docs/`` with its whitespace collapsed (sentences wrap at any word)."""
    return re.sub(r"\s+", " ", (ROOT / "docs" / name).read_text(encoding="utf-8"))


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


def test_datasets_md_states_the_steady_drift_the_adapter_converts():
    from drift.data import FetchError, fetch, load_registry
    from drift.logs import DART, convert_file

    drifts = sorted(p for p in load_registry() if "/81_drifting_tapes_and_tiles/" in p)
    assert len(drifts) == 2
    try:
        local = [fetch(rel, download=False) for rel in drifts]
    except (FetchError, FileNotFoundError) as exc:
        if _in_ci():
            pytest.fail(f"CI needs the dataset mirror: {exc}")
        pytest.skip(f"dataset mirror not available: {exc}")
    # the rows of tests/test_logs_real.py's steady drift: throttle > 0.7, |r| > 2.5 rad/s
    means = []
    for k, path in enumerate(local):
        d = convert_file(path, DART, episode=k).data
        s = d[(d.throttle_cmd > 0.7) & (d.r.abs() > 2.5)]
        means.append({"vx": s.vx.mean(), "vy": abs(s.vy.mean()), "r": s.r.mean(),
                      "ws": s.wheel_speed.mean(),
                      "beta": abs(np.degrees(np.arctan2(s.vy, s.vx)).mean())})
    a, b = means
    minus = lambda x: f"{x:.3f}".replace("-", "−")
    expected = (f"converts to vx {a['vx']:.3f}/{b['vx']:.3f} m/s, |vy| {a['vy']:.3f}/{b['vy']:.3f} m/s, "
                f"r {minus(a['r'])}/{minus(b['r'])} rad/s, wheel surface speed "
                f"{a['ws']:.2f}/{b['ws']:.2f} m/s, sideslip {a['beta']:.0f}°/{b['beta']:.0f}°")
    assert expected in _doc("datasets.md"), f"docs/datasets.md should say: {expected}"
    # docs/lab.md's wheel slip of the drift: the surface speed and the car's, both runs rounded
    ws = {f"{m['ws']:.1f}" for m in means}
    vx = {f"{m['vx']:.1f}" for m in means}
    assert len(ws) == len(vx) == 1
    expected = f"(surface ≈ {ws.pop()} m/s under a car at ≈ {vx.pop()} m/s)"
    assert expected in _doc("lab.md"), f"docs/lab.md should say: {expected}"


def test_lab_md_describes_the_dart_authors_lags_and_tires_as_their_values():
    from drift.lab.dart_authors import PARAMS

    text = _doc("lab.md")
    assert f"a {PARAMS['time_C_m']:.3f} s first-order lag" in text
    assert f"a {PARAMS['k_stdn']:.3f} s steering lag" in text
    # F_y = m g D sin(C atan(B alpha)): with C < 1 no peak, the force saturating at sin(C pi / 2)
    alpha = np.linspace(0.0, 1.5, 150_001)
    at90 = {}
    for axle in ("f", "r"):
        B, C = PARAMS[f"b_t_{axle}"], PARAMS[f"c_t_{axle}"]
        assert C < 1
        f = np.sin(C * np.arctan(B * alpha))
        assert np.all(np.diff(f) > 0)                          # no peak: rising throughout
        at90[axle] = alpha[np.argmax(f >= 0.9 * np.sin(C * np.pi / 2))]
    expected = (f"(no peak: with C < 1 the force saturates with the slip angle, 90 % of its limit at "
                f"{at90['f']:.2f} rad front and {at90['r']:.2f} rad rear; no combined slip)")
    assert expected in text, f"docs/lab.md should say: {expected}"


def test_reproduction_md_reads_the_committed_sweep():
    sweep = pd.read_csv(ROOT / "data" / "sweeps" / "fig04_B_x0.csv")
    seed0 = sweep[sweep.seed == 0].set_index(["B", "x0"])
    holds = seed0[seed0.all_claims == 1].index
    fails = seed0[seed0.all_claims != 1].index
    assert set(holds) == {(B, x0) for B in (100, 400, 1000) for x0 in (0.02, 0.05)} | {(1000, 0.01)}
    assert set(fails) == {(100, 0.01), (400, 0.01)}
    assert (seed0.loc[list(holds), "u0_final"] > 0).all()
    assert (seed0.loc[list(fails), "u0_final"] < 0).all()
    p = seed0["p_rw_mean_pi_c"]
    expected = ("seed 0: the policy flips and every claim holds for x0 ∈ {0.02, 0.05} with B ∈ {100, "
                "400, 1000} and for x0 = 0.01 with B = 1000; for x0 = 0.01 with B = 100 or 400 the "
                f"mean p_rw along the forward-transfer policy's path is only {p[(100, 0.01)]:.2f} / "
                f"{p[(400, 0.01)]:.2f}, the re-planned policy stays within ε of π_c and Algorithm 1 "
                "stops with u0 < 0")
    assert expected in _doc("reproduction.md"), f"docs/reproduction.md should say: {expected}"


def test_pilco_core_md_states_the_tolerances_of_the_reference_tests():
    reference = (ROOT / "tests" / "test_mm_reference.py").read_text(encoding="utf-8")
    head = re.sub(r"\s+", " ", reference.split('"""')[1])
    assert "values to rtol 1e-9, derivatives to rtol 1e-7" in head
    assert "J of the bench problems to atol 1e-9 and dJ/dp to rtol 1e-8" in head
    assert "rtol=1e-8" in reference
    text = _doc("pilco-core.md")
    assert ("(values to rtol 1e-9, derivatives to rtol 1e-7) and the bench problems (J to atol 1e-9, "
            "dJ/dp to rtol 1e-8)") in text
    mc = (ROOT / "tests" / "test_mm_montecarlo.py").read_text(encoding="utf-8")
    assert "N = 200_000" in mc and "The tests agree with Monte Carlo (2e5 samples)" in text


def test_architecture_md_states_the_subset_test_s_sizes_and_bound():
    source = (ROOT / "tests" / "test_car_domain.py").read_text(encoding="utf-8")
    test = source.split("def test_subset_gp_is_about_as_accurate_as_the_dense_gp")[1].split("\ndef ")[0]
    assert "size=(300, 2)" in test and "size=(200, 2)" in test and "n_max=150" in test
    assert '1.5 * acc["rmse_dense"] + 0.01' in test
    assert ("(points dwelling near one spot and a few exploring, 500 of them, 150 kept) every output's "
            "held-out RMSE stays below 1.5 times the dense GP's plus 0.01") in _doc("architecture.md")


def test_reproduction_md_states_p_rw_of_the_seed_table():
    seeds = pd.read_csv(ROOT / "figures" / "table_1d_seeds.csv")
    assert len(seeds) == 10
    p = seeds["p_rw_mean_pi_c"]
    expected = (f"after the first Σrw visit the mean p_rw along that path is {p.min():.2f}–{p.max():.2f} "
                f"over the {len(seeds)} seeds of `figures/table_1d_seeds.md` (median {p.median():.2f})")
    assert expected in _doc("reproduction.md"), f"docs/reproduction.md should say: {expected}"
