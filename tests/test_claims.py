"""The claims ledger (drift.claims): verdicts, the per-notebook files, the merge, the strict
known-difference rules and the summary line."""

from __future__ import annotations

import math
import os

import numpy as np
import pandas as pd
import pytest

from drift import claims as cl
from drift.claims import (COLUMNS, Ledger, assess, merge_claims, read_claims,
                          read_known_differences, verdict)


# --- verdicts: each comparison, both ways ---------------------------------------------------

@pytest.mark.parametrize("measured, op, threshold, expected", [
    (-0.7, "<", 0.0, True), (0.0, "<", 0.0, False), (0.3, "<", 0.0, False),
    (0.0, "<=", 0.0, True), (0.1, "<=", 0.0, False),
    (0.76, ">", 0.0, True), (0.0, ">", 0.0, False),
    (3.0, ">=", 3.0, True), (2.99, ">=", 3.0, False),
    (27, "==", 27, True), (26, "==", 27, False), (27, "==", 27.0, True),
    (True, "==", True, True), (False, "==", True, False),
    ("servo_lag", "==", "servo_lag", True), ("latency", "==", "servo_lag", False),
    ("latency", "!=", "servo_lag", True), (3, "!=", 3, False),
    (0.15, "between", (0.1485, 0.1526), True), (0.1485, "between", (0.1485, 0.1526), True),
    (0.1526, "between", (0.1485, 0.1526), True), (0.16, "between", (0.1485, 0.1526), False),
    ("latency", "in", ("latency", "servo_lag"), True), ("rear_drive", "in", ["latency"], False),
    (np.float64(-1.0), "<", np.float64(0.0), True), (np.int64(9), ">=", 9, True),
    (np.bool_(True), "==", True, True),
])
def test_verdict_of_each_comparison(measured, op, threshold, expected):
    assert verdict(measured, op, threshold) is expected


@pytest.mark.parametrize("op, threshold", [("<", 1.0), ("<=", 1.0), (">", -1.0), (">=", -1.0),
                                           ("==", 1.0), ("!=", 1.0), ("between", (-1, 1)),
                                           ("in", (1.0,))])
@pytest.mark.parametrize("measured", [math.nan, math.inf, -math.inf, None])
def test_nothing_measured_never_reproduces(measured, op, threshold):
    assert verdict(measured, op, threshold) is False


@pytest.mark.parametrize("measured, op, threshold, error", [
    (1.0, "~", 1.0, ValueError), (1.0, "<", math.nan, ValueError), (1.0, "<", None, ValueError),
    (True, "<", 1.0, TypeError), ("a", ">", 0.0, TypeError), (1.0, "<", "1", TypeError),
    (1.0, "==", "1.0", TypeError), (True, "==", 1, TypeError),
    (1.0, "between", (2.0, 1.0), ValueError), (1.0, "between", 1.0, ValueError),
    (1.0, "between", (0.0, math.inf), ValueError), ("a", "between", (0.0, 1.0), TypeError),
    ("a", "in", "abc", ValueError), ("a", "in", (), ValueError),
])
def test_malformed_comparisons_raise(measured, op, threshold, error):
    with pytest.raises(error):
        verdict(measured, op, threshold)


# --- one notebook's ledger file ---------------------------------------------------------------

def _claim(ledger, cid="fig04.u0_sim_negative", measured=-0.7, op="<", threshold=0.0, **kw):
    return ledger.claim(cid, "Fig 4", "the new data all in the negative u range", measured, op,
                        threshold, what="u0 of the Σc policy", figure="fig04_oned.png", **kw, kind="paper")


def test_the_ledger_computes_the_verdict_and_writes_the_row(tmp_path):
    ledger = Ledger("fig04_oned", tmp_path)
    c = _claim(ledger, note="mean of 10 Σrw episodes")
    assert c.holds and c.verdict == "reproduced"
    bad = _claim(ledger, "fig04.u0_replanned_positive", measured=-0.2, op=">")
    assert not bad.holds and bad.verdict == "not reproduced"
    df = read_claims(tmp_path / "claims" / "fig04_oned.csv")
    assert tuple(df.columns) == COLUMNS
    assert list(df["claim"]) == ["fig04.u0_sim_negative", "fig04.u0_replanned_positive"]
    assert list(df["verdict"]) == ["reproduced", "not reproduced"]
    assert df.loc[0, "measured"] == "-0.7" and df.loc[0, "threshold"] == "0"
    assert df.loc[0, "note"] == "mean of 10 Σrw episodes"
    assert set(df["scale"]) == {"full"} and set(df["notebook"]) == {"fig04_oned"}


def test_numbers_are_formatted_as_asked(tmp_path):
    ledger = Ledger("nb", tmp_path)
    assert ledger.claim("x.a", "Fig 2", "p", 0.123456, "<", 1, fmt=".2f", kind="paper").measured == "0.12"
    assert ledger.claim("x.b", "Fig 2", "p", 27, "==", 27, kind="paper").measured == "27"
    assert ledger.claim("x.c", "Fig 2", "p", 0.15, "between", (0.14851, 0.1526), kind="paper").threshold \
        == "[0.1485, 0.1526]"
    assert ledger.claim("x.d", "Fig 2", "p", "a", "in", ("a", "b"), kind="paper").threshold == "{a, b}"
    assert ledger.claim("x.e", "Fig 2", "p", math.nan, "<", 1, kind="paper").measured == "nan"


def test_a_rerun_replaces_the_notebooks_rows(tmp_path):
    first = Ledger("fig04_oned", tmp_path)
    _claim(first)
    _claim(first, "fig04.old_claim")
    second = Ledger("fig04_oned", tmp_path)          # the notebook run again
    _claim(second, measured=0.5)
    df = read_claims(tmp_path / "claims" / "fig04_oned.csv")
    assert list(df["claim"]) == ["fig04.u0_sim_negative"]     # the old claim is gone
    assert list(df["verdict"]) == ["not reproduced"]


def test_a_cell_run_twice_replaces_its_own_row_in_place(tmp_path):
    ledger = Ledger("fig04_oned", tmp_path)
    _claim(ledger, "fig04.a")
    _claim(ledger, "fig04.b")
    _claim(ledger, "fig04.a", measured=1.0)
    df = read_claims(ledger.path)
    assert list(df["claim"]) == ["fig04.a", "fig04.b"]
    assert list(df["verdict"]) == ["not reproduced", "reproduced"]


def test_the_file_is_written_atomically(tmp_path, monkeypatch):
    ledger = Ledger("fig04_oned", tmp_path)
    _claim(ledger, "fig04.a")
    before = ledger.path.read_bytes()

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        _claim(ledger, "fig04.b")
    monkeypatch.undo()
    assert ledger.path.read_bytes() == before                 # the old file, whole
    assert [p.name for p in ledger.path.parent.iterdir()] == ["fig04_oned.csv"]   # no temporary


def test_smoke_rows_are_marked(tmp_path):
    ledger = Ledger("fig04_oned", tmp_path, full=False)
    c = _claim(ledger)
    assert c.scale == "smoke" and "smoke" in str(c)
    assert set(read_claims(ledger.path)["scale"]) == {"smoke"}


@pytest.mark.parametrize("cid", ["Fig04.a", "fig04", "fig04.", "fig 04.a", ".a", "fig04.a-b"])
def test_claim_ids_are_checked(tmp_path, cid):
    with pytest.raises(ValueError, match="claim id"):
        _claim(Ledger("nb", tmp_path), cid)


def test_empty_or_multiline_fields_are_refused(tmp_path):
    ledger = Ledger("nb", tmp_path)
    with pytest.raises(ValueError, match="paper is empty"):
        ledger.claim("x.a", "Fig 1", " ", 1.0, "<", 2.0, kind="paper")
    with pytest.raises(ValueError, match="one line"):
        ledger.claim("x.a", "Fig 1", "two\nlines", 1.0, "<", 2.0, kind="paper")
    with pytest.raises(ValueError, match="stem"):
        Ledger("../nb", tmp_path)
    assert not ledger.path.exists()


# --- the merge --------------------------------------------------------------------------------

def test_merge_concatenates_every_notebook_and_writes_the_ledger(tmp_path):
    _claim(Ledger("fig04_oned", tmp_path), "fig04.a")
    b = Ledger("fig02_logistic", tmp_path)
    _claim(b, "fig02.a")
    _claim(b, "fig02.b", measured=1.0)
    merged = merge_claims(tmp_path / "claims", tmp_path / "claims.csv")
    assert list(merged["claim"]) == ["fig02.a", "fig02.b", "fig04.a"]   # by notebook file name
    assert read_claims(tmp_path / "claims.csv").equals(merged)


def test_merge_refuses_an_id_recorded_twice(tmp_path):
    _claim(Ledger("fig04_oned", tmp_path), "fig04.a")
    _claim(Ledger("table_1d_seeds", tmp_path), "fig04.a")
    with pytest.raises(ValueError, match="more than once.*fig04_oned.*table_1d_seeds"):
        merge_claims(tmp_path / "claims")


def test_merge_refuses_rows_in_another_notebooks_file(tmp_path):
    ledger = Ledger("fig04_oned", tmp_path)
    _claim(ledger)
    ledger.path.rename(ledger.path.with_name("fig02_logistic.csv"))
    with pytest.raises(ValueError, match="rows of notebook"):
        merge_claims(tmp_path / "claims")


def test_merge_of_nothing_is_an_empty_ledger(tmp_path):
    merged = merge_claims(tmp_path / "claims")
    assert merged.empty and tuple(merged.columns) == COLUMNS


def test_read_claims_refuses_other_columns(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("claim,verdict\nfig04.a,reproduced\n")
    with pytest.raises(ValueError, match="columns"):
        read_claims(path)


# --- known differences: strict ------------------------------------------------------------------

def _ledger(tmp_path, rows):
    ledger = Ledger("nb", tmp_path)
    for cid, holds in rows:
        ledger.claim(cid, "Fig 7", "the prior solves it", 1.0 if holds else 3.0, "<", 2.0, kind="paper")
    return read_claims(ledger.path)


def test_a_failing_claim_that_is_not_listed_fails(tmp_path):
    a = assess(_ledger(tmp_path, [("fig07.a", True), ("fig07.b", False)]), {})
    assert not a.ok and a.unexpected == ("fig07.b",) and a.reproduced == ("fig07.a",)


def test_a_listed_claim_that_holds_fails(tmp_path):
    a = assess(_ledger(tmp_path, [("fig07.a", True)]), {"fig07.a": "the prior solves 3 of 20"})
    assert not a.ok and a.holding == ("fig07.a",) and a.reproduced == ()


def test_a_listed_claim_that_fails_passes(tmp_path):
    a = assess(_ledger(tmp_path, [("fig07.a", True), ("fig07.b", False)]),
               {"fig07.b": "the prior solves 3 of 20"})
    assert a.ok and a.known == ("fig07.b",) and a.reproduced == ("fig07.a",)


def test_a_listed_claim_no_notebook_records_fails(tmp_path):
    a = assess(_ledger(tmp_path, [("fig07.a", True)]), {"fig07.renamed": "why"})
    assert not a.ok and a.unrecorded == ("fig07.renamed",)


def test_smoke_rows_are_not_counted(tmp_path):
    ledger = Ledger("nb", tmp_path, full=False)
    ledger.claim("fig07.a", "Fig 7", "p", 3.0, "<", 2.0, kind="paper")
    a = assess(read_claims(ledger.path), {})
    assert a.ok and a.n == 0 and a.smoke == ("fig07.a",) and a.unexpected == ()


def test_the_summary_line(tmp_path):
    df = _ledger(tmp_path, [("fig04.a", True), ("fig07.a", False), ("fig07.b", False),
                            ("lab.c", True)])
    a = assess(df, {"fig07.a": "r1", "fig07.b": "r2"})
    assert a.summary() == "paper: 4 claims: 2 reproduced, 2 known differences (fig07.a, fig07.b)"
    a = assess(df, {"fig07.a": "r1", "lab.c": "r3"})
    assert a.summary() == ("paper: 4 claims: 1 reproduced, 1 known differences (fig07.a); 1 NOT "
                           "REPRODUCED and not in known_differences.csv (fig07.b); 1 listed in "
                           "known_differences.csv but REPRODUCED (lab.c): remove them from the list")
    assert assess(df.iloc[:1], {}).summary() == "paper: 1 claims: 1 reproduced, 0 known differences (none)"


def test_known_differences_file_is_checked(tmp_path):
    path = tmp_path / "known_differences.csv"
    assert read_known_differences(path) == {}
    path.write_text("claim,reason\nfig07.a,the prior solves 3 of 20 runs\n")
    assert read_known_differences(path) == {"fig07.a": "the prior solves 3 of 20 runs"}
    path.write_text("claim,reason\nfig07.a,one\nfig07.a,two\n")
    with pytest.raises(ValueError, match="twice"):
        read_known_differences(path)
    path.write_text("claim,reason\nfig07.a,\n")
    with pytest.raises(ValueError, match="without a reason"):
        read_known_differences(path)
    path.write_text("id,why\nfig07.a,x\n")
    with pytest.raises(ValueError, match="columns"):
        read_known_differences(path)


def test_the_module_needs_only_the_standard_library_pandas_and_paths():
    import ast
    import sys

    tree = ast.parse(open(cl.__file__, encoding="utf-8").read())
    imported = {(n.module if isinstance(n, ast.ImportFrom) else a.name).split(".")[0]
                for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                for a in (n.names if isinstance(n, ast.Import) else [n])}
    drift_imports = {n.module for n in ast.walk(tree)
                     if isinstance(n, ast.ImportFrom) and n.module.startswith("drift")}
    assert drift_imports == {"drift.paths"}
    assert imported - {"drift", "pandas", "__future__"} <= set(sys.stdlib_module_names)


# --- kinds --------------------------------------------------------------------------------------

def test_a_claim_has_one_of_the_kinds(tmp_path):
    ledger = Ledger("fig07_turning", tmp_path)
    with pytest.raises(TypeError):
        ledger.claim("fig07.a", "Fig 7", "p", 1.0, "<", 2.0)              # no kind: no claim
    with pytest.raises(ValueError, match="kind"):
        ledger.claim("fig07.a", "Fig 7", "p", 1.0, "<", 2.0, kind="ours")
    for kind in cl.KINDS:
        ledger.claim(f"fig07.{kind}", "Fig 7", "p", 1.0, "<", 2.0, kind=kind)
    assert list(read_claims(ledger.path)["kind"]) == list(cl.KINDS)


def test_the_summary_counts_each_kind_apart_the_papers_first(tmp_path):
    ledger = Ledger("fig07_turning", tmp_path)
    ledger.claim("fig07.a", "Fig 7", "p", 1.0, "<", 2.0, kind="model")
    ledger.claim("fig07.b", "Fig 7", "p", 3.0, "<", 2.0, kind="paper")
    ledger.claim("fig07.c", "Fig 7", "p", 1.0, "<", 2.0, kind="lab")
    ledger.claim("fig07.d", "Fig 7", "p", 1.0, "<", 2.0, kind="paper")
    a = assess(read_claims(ledger.path), {"fig07.b": "why"})
    assert a.summary() == ("paper: 2 claims: 1 reproduced, 1 known differences (fig07.b); "
                           "model: 1 claims: 1 reproduced, 0 known differences (none); "
                           "lab: 1 claims: 1 reproduced, 0 known differences (none)")
    assert a.of_kind("paper").reproduced == ("fig07.d",)


def test_a_ledger_file_with_an_unknown_kind_is_refused(tmp_path):
    ledger = Ledger("fig07_turning", tmp_path)
    ledger.claim("fig07.a", "Fig 7", "p", 1.0, "<", 2.0, kind="paper")
    ledger.path.write_text(ledger.path.read_text().replace(",paper,", ",ours,"))
    with pytest.raises(ValueError, match="kind"):
        read_claims(ledger.path)


# --- quotes: the paper's words ------------------------------------------------------------------

PAPER_TEXT = ("In  $\\Sigma_c$ , the optimal solution is to start with negative  $u$ , while in\n"
              "$\\Sigma_{rw}$  the optimal policy starts with positive  $u$ . The car’s drift — "
              "**settling** on a near constant steering angle.")


@pytest.mark.parametrize("quote", [
    "the optimal solution is to start with negative u",
    "In Σc, the optimal solution is to start with negative u, while in Σrw the optimal policy",
    "in Σ_rw the optimal policy starts with positive u",           # markup and case
    "the optimal solution ... starts with positive u",             # an ellipsis leaves words out
    "The car's drift - settling on a near constant steering angle",
])
def test_a_verbatim_quote_is_found(quote):
    assert cl.unquoted(quote, PAPER_TEXT) == []


@pytest.mark.parametrize("quote, missing", [
    ("settling on ... a steady-state drift", ["a steady-state drift"]),           # not there
    ("starts with positive u ... the optimal solution", ["the optimal solution"]),  # out of order
    ("the optimal solution is to start with positive u", ["the optimal solution is to start with positive u"]),
    ("the optimal policy starts with positive u (Fig 3)", ["the optimal policy starts with positive u (Fig 3)"]),
])
def test_a_splice_or_a_paraphrase_is_not(quote, missing):
    assert cl.unquoted(quote, PAPER_TEXT) == missing


def _paper_text():
    from drift.paths import shared_dir
    try:
        papers = sorted((shared_dir() / "paper").glob("*.txt"))
    except FileNotFoundError:
        papers = []
    if not papers:
        pytest.skip("the paper's text (shared/paper/*.txt) is not beside this checkout")
    return "\n".join(p.read_text(encoding="utf-8") for p in papers)


def test_every_quote_of_the_ledger_is_the_papers_words():
    """The rule: a claim of kind paper or model quotes the paper verbatim (whitespace, LaTeX
    and Markdown markup, dashes, quotation marks and case normalized: :func:`normalize_text`);
    an ellipsis may join verbatim fragments in the paper's order; nothing is added, not even
    a bracketed gloss (that goes in ``what`` or ``note``). A lab claim gives its issue's
    words, which the paper does not hold."""
    from drift.paths import FIGURES_DIR
    text = _paper_text()
    claims = read_claims(FIGURES_DIR / "claims.csv")
    quoted = claims[claims["kind"] != cl.LAB]
    bad = {row.claim: cl.unquoted(row.paper, text) for row in quoted.itertuples()
           if cl.unquoted(row.paper, text)}
    assert not bad, f"quotes that are not the paper's words: {bad}"


def test_the_paired_difference_and_its_standard_error():
    mean, se = cl.paired_difference([3.0, 5.0, 4.0], [1.0, 2.0, 2.0])     # d = 2, 3, 2
    assert mean == pytest.approx(7 / 3)
    assert se == pytest.approx(np.std([2, 3, 2], ddof=1) / np.sqrt(3))
    with pytest.raises(ValueError):
        cl.paired_difference([1.0], [0.0])
    with pytest.raises(ValueError):
        cl.paired_difference([1.0, 2.0], [0.0])
