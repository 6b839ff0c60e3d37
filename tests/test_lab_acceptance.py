"""Acceptance suite of the lab: data with a hidden effect (the lab issue's tests).

The truth is the simulator with one library effect switched on at a stated strength
(:data:`HIDDEN`, away from the effect's default so that recovery is not the starting value);
the nominal model is Σs with that effect removed where Σs contains it. Logs:
:func:`drift.lab.generate.hidden_effect_dataset` (closed-loop realistic excitation, sensor
noise at the low, motion-capture-like level, DART raw format read back through the adapter,
split by whole log, the held-out part with a different manoeuvre mix). For every effect:

* it ranks first among all library candidates (or a partner flagged inseparable on these
  logs by :func:`drift.lab.identify.signatures` does);
* its main parameter (:data:`MAIN`) is recovered within 15 % with an interval containing
  the truth (the interval calibrated through the data chain with new drives,
  :mod:`drift.lab.calibrate`, at the simultaneous level of the full suite's 24 intervals,
  :data:`~drift.lab.confusion.FAMILY_LEVEL`), and the 95 % intervals of the suite miss no more
  often than their level allows (:func:`~drift.lab.confusion.coverage_problem`);
* the adopted model's held-out k-step error is within 10 % of the oracle's (the true model on
  the same noisy data, same predictor) and at least 3 x below the nominal model's; the adopted
  model is the lab's result: the adopted fit calibrated through the data chain with the same
  drives (its bias-corrected parameters, :func:`drift.lab.calibrate.calibrate_adopted`).

Null case: nothing hidden, nothing adopted. Two hidden effects: the greedy loop finds both.
CI size (:data:`CI`): one seed, short logs, a 5-step horizon and two re-fitted base
parameters; ``--run-slow`` runs :data:`FULL` (three seeds, 10-step horizon, the default base
parameters). The case, its checks and the measured misses (the strict-xfail tables) are
defined in :mod:`drift.lab.confusion`, which also sweeps them over seeds and noise levels.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from drift.lab.confusion import (
    CI,
    FULL,
    FULL_MISSES,
    HIDDEN,
    INTERVAL_MISSES_CI,
    MAIN,
    case_row,
    confusion,
    coverage_problem,
    dataset,
    error_problem,
    interval_problem,
    parameter_problem,
    rank_case,
    rank_problem,
    top_ranked,
    truth_and_nominal,
)
from drift.lab.rank import greedy


@functools.cache
def case(effects: tuple, seed: int, full: bool):
    """Ranking of the nominal model on data with ``effects`` hidden (shared by the tests)."""
    return rank_case(effects, seed, FULL if full else CI, noise="low")


def _check_ranks_first(c, effect):
    problem = rank_problem(c, effect)
    assert problem is None, problem


def _check_parameter(c, effect):
    """Fitted within 15 % of the truth."""
    problem = parameter_problem(c, effect)
    assert problem is None, problem


def _check_interval(c, effect):
    """The interval calibrated through the case's data chain (simultaneous level) contains the
    truth."""
    if MAIN[effect] is not None:                      # an effect without one has no interval
        cal = c["interval"]
        assert cal is not None and cal.fit is c["ranking"].fits[effect] and cal.n_used >= 6, cal
    problem = interval_problem(c, effect)
    assert problem is None, problem


def _check_error(c, effect):
    problem = error_problem(c, effect)
    assert problem is None, problem


ALL = sorted(HIDDEN)


@pytest.mark.parametrize("effect", ALL)
def test_hidden_effect_ranks_first(effect):
    _check_ranks_first(case((effect,), CI["seeds"][0], False), effect)


@pytest.mark.parametrize("effect", ALL)
def test_hidden_parameter_within_15_percent(effect):
    _check_parameter(case((effect,), CI["seeds"][0], False), effect)


@pytest.mark.parametrize("effect", [
    pytest.param(e, marks=pytest.mark.xfail(strict=True, reason=INTERVAL_MISSES_CI[e]))
    if e in INTERVAL_MISSES_CI else e for e in ALL])
def test_hidden_parameter_interval_contains_truth(effect):
    _check_interval(case((effect,), CI["seeds"][0], False), effect)


def test_hidden_parameter_intervals_cover_at_their_level():
    """The 95 % intervals of the CI suite's 8 parameters: at most 2 misses (binomial test)."""
    rows = [case_row(case((e,), CI["seeds"][0], False), (e,), CI["seeds"][0], "low")
            for e in ALL if MAIN[e] is not None]
    assert len(rows) == 8 and all(r["covers"] is not None for r in rows)
    problem = coverage_problem(rows)
    assert problem is None, problem


@pytest.mark.parametrize("effect", ALL)
def test_adopted_error_near_oracle(effect):
    _check_error(case((effect,), CI["seeds"][0], False), effect)


def test_null_case_adopts_nothing():
    r = case((), CI["seeds"][0], False)["ranking"]
    assert r.adopted is None, r.verdict
    assert r.verdict.startswith("no candidate explains the error significantly")


def test_two_hidden_effects_greedy_finds_both():
    hidden = {"servo_lag": HIDDEN["servo_lag"], "friction_change": HIDDEN["friction_change"]}
    truth, nominal = truth_and_nominal(hidden)
    train, held, _ = dataset(hidden, 7, CI)
    hist = greedy(nominal, train, held, fit_params=CI["fit_params"], horizon=CI["horizon"],
                  rng=np.random.default_rng(7))
    assert set(hist.adopted) == set(hidden), hist.summary().to_string()
    assert not nominal.has_effect("servo_lag") and hist.model.has_effect("servo_lag")


def test_confusion_table_ci_is_diagonal():
    rankings = {e: case((e,), CI["seeds"][0], False)["ranking"] for e in ALL}
    rows = [{"hidden": e, "seed": CI["seeds"][0], "noise": "low", "top": top_ranked(r),
             "adopted": r.adopted} for e, r in rankings.items()]
    table = confusion(rows, "low")
    off = {(h, t): int(table.loc[h, t]) for h in table.index for t in table.columns
           if h != t and table.loc[h, t] > 0}
    assert not off, f"confusions (hidden, top): {off}\n{table}"


def _full_cases(check):
    misses = FULL_MISSES[check]
    return [pytest.param(e, s, marks=pytest.mark.xfail(strict=True, reason=misses[(e, s)]))
            if (e, s) in misses else (e, s) for s in FULL["seeds"] for e in ALL]


@pytest.mark.slow
@pytest.mark.parametrize("effect, seed", _full_cases("rank"))
def test_full_ranks_first(effect, seed):
    _check_ranks_first(case((effect,), seed, True), effect)


@pytest.mark.slow
@pytest.mark.parametrize("effect, seed", _full_cases("parameter"))
def test_full_parameter_within_15_percent(effect, seed):
    _check_parameter(case((effect,), seed, True), effect)


@pytest.mark.slow
@pytest.mark.parametrize("effect, seed", _full_cases("interval"))
def test_full_interval_contains_truth(effect, seed):
    _check_interval(case((effect,), seed, True), effect)


@pytest.mark.slow
def test_full_intervals_cover_at_their_level():
    rows = [case_row(case((e,), s, True), (e,), s, "low")
            for s in FULL["seeds"] for e in ALL if MAIN[e] is not None]
    assert len(rows) == 24
    problem = coverage_problem(rows)
    assert problem is None, problem


@pytest.mark.slow
@pytest.mark.parametrize("effect, seed", _full_cases("error"))
def test_full_error_near_oracle(effect, seed):
    _check_error(case((effect,), seed, True), effect)


@pytest.mark.slow
@pytest.mark.parametrize("seed", FULL["seeds"])
def test_full_null_case(seed):
    assert case((), seed, True)["ranking"].adopted is None
