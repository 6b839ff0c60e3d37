"""The numbers docs/lab.md states about the lab's acceptance cases are those of their tables and
constants: the committed sweep ``figures/table_lab_cases.csv`` (written by
``notebooks/lab_confusion.py``) and :mod:`drift.lab.confusion`."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from drift.lab.confusion import CALIBRATION_BOOT, FAMILY_SIZE, FULL, FULL_MISSES, coverage_problem

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "lab.md"


def _doc() -> str:
    return re.sub(r"\s+", " ", DOC.read_text(encoding="utf-8"))


def _true(column: pd.Series) -> pd.Series:
    return column.astype(str).str.strip().str.lower().eq("true")


def test_the_sweep_numbers_of_the_acceptance_cases_are_those_of_table_lab_cases():
    cases = pd.read_csv(ROOT / "figures" / "table_lab_cases.csv")
    low = cases[cases.noise == "low"]
    seeds = ", ".join(str(s) for s in sorted(low.seed.unique()))
    with_main = low[low.main.notna()]
    scored = low[low.ratio_to_oracle.notna()]
    fit_ratio = scored.error_fit / scored.error_oracle
    n, m = len(with_main), len(scored)
    expected = (
        f"seeds {seeds}, low noise; checked against the table by `tests/test_docs_lab.py`): the "
        f"simultaneous intervals contain the truth in {_true(with_main.covers_family).sum()} of {n} "
        f"cases, the 95 % intervals in {_true(with_main.covers).sum()} of {n} (the fit's noise-only "
        f"interval: {_true(with_main.covers_noise).sum()} of {n}), and the calibrated model's "
        f"held-out error is within 10 % of the oracle's in {(scored.ratio_to_oracle <= 1.1).sum()} "
        f"of {m} (at most {scored.ratio_to_oracle.max():.2f}×; the uncalibrated fit's: "
        f"{(fit_ratio <= 1.1).sum()} of {m}, at most {fit_ratio.max():.2f}×)")
    assert expected in _doc(), f"docs/lab.md should say: {expected}"


def test_the_acceptance_suite_constants_docs_lab_states():
    text = _doc()
    assert n_of(FAMILY_SIZE) in text and f"0.95²⁴ = {0.95 ** FAMILY_SIZE:.0%}".replace("%", " %") in text
    assert (f"{len(FULL['seeds'])} seeds, {FULL['n_train']} logs of {FULL['duration_s']:.0f} s, "
            f"{FULL['horizon']}-step horizon, {CALIBRATION_BOOT} replicates each way") in text
    assert not any(FULL_MISSES.values()) and "`drift.lab.confusion.FULL_MISSES` is empty" in text
    # the binomial test's largest accepted number of misses, for 8 and for 24 intervals
    allowed = {}
    for size in (8, 24):
        allowed[size] = max(k for k in range(size + 1)
                            if coverage_problem([{"covers": i >= k} for i in range(size)]) is None)
    assert f"(8 intervals: at most {allowed[8]} misses, 24: at most {allowed[24]})" in text


def n_of(size: int) -> str:
    return f"the level 1 − 0.05/{size} of the full suite's {size}"
