"""The paired block bootstrap of RMSE ratios (:mod:`drift.lab.bootstrap`): intervals that must
exclude or include 1, blocks that are contiguous and shared by both models, the fast path
against a slow obvious loop, and wider intervals for correlated errors than row-by-row ones."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.bootstrap import (FREE_BLOCK, block_rows, blocks, bootstrap_predictions, claim_bound,
                                 draw_blocks, interval_text, paired_block_bootstrap, resampled_rms,
                                 worst_bound)
from drift.lab.compare import LabDataError


def _ar1(rng, n, phi, scale=1.0):
    """[n] AR(1) series with unit marginal variance times ``scale``."""
    e = np.empty(n)
    e[0] = rng.standard_normal()
    for i in range(1, n):
        e[i] = phi * e[i - 1] + np.sqrt(1 - phi ** 2) * rng.standard_normal()
    return scale * e


def test_a_clearly_better_model_has_an_interval_below_one():
    rng = np.random.default_rng(0)
    n = 800
    common = _ar1(rng, n, 0.9)                   # a hard stretch both models share
    errors = {"a": 0.5 * common + 0.1 * rng.standard_normal(n), "b": common}
    boot = paired_block_bootstrap(errors, np.zeros(n), rng=np.random.default_rng(1), block=20)
    r = boot.ratio("a", "b").iloc[0]
    assert r.hi < 1.0 and r.lo < r.ratio < r.hi
    assert r.ratio == pytest.approx(np.sqrt(np.mean(errors["a"] ** 2) / np.mean(errors["b"] ** 2)))
    assert worst_bound(boot.ratio("a", "b"), "<").hi < 1.0
    assert boot.ratio("b", "a").iloc[0].lo > 1.0


def test_two_models_of_the_same_error_level_have_an_interval_containing_one():
    rng = np.random.default_rng(2)
    n = 600
    errors = {"a": _ar1(rng, n, 0.8), "b": _ar1(rng, n, 0.8)}
    r = paired_block_bootstrap(errors, np.zeros(n), rng=np.random.default_rng(3), block=20
                               ).ratio("a", "b").iloc[0]
    assert r.lo < 1.0 < r.hi


def test_blocks_are_contiguous_cover_every_row_once_and_stay_inside_an_episode():
    episodes = np.array([0] * 45 + [1] * 7 + [2] * 40)
    spans = blocks(episodes, 20)
    assert spans[0, 0] == 0 and spans[-1, 1] == len(episodes)
    assert np.array_equal(spans[1:, 0], spans[:-1, 1])          # consecutive, no gap, no overlap
    assert np.all((spans[:, 1] - spans[:, 0] >= 1) & (spans[:, 1] - spans[:, 0] <= 20))
    for start, stop in spans:
        assert len(set(episodes[start:stop])) == 1
    assert [tuple(s) for s in spans] == [(0, 20), (20, 40), (40, 45), (45, 52), (52, 72), (72, 92)]


def test_both_models_are_resampled_with_the_same_blocks():
    # b's error is twice a's on every row: paired, every replicate's ratio is exactly 0.5; resampled
    # apart (the rows of different blocks) the ratio would scatter
    rng = np.random.default_rng(4)
    a = _ar1(rng, 500, 0.9)
    boot = paired_block_bootstrap({"a": a, "b": 2 * a}, np.zeros(500), rng=np.random.default_rng(5),
                                  n_boot=300, block=20)
    ratios = boot.replicates["a"][:, 0] / boot.replicates["b"][:, 0]
    assert np.allclose(ratios, 0.5, rtol=1e-12)
    assert np.std(boot.replicates["a"][:, 0]) > 0.01             # the replicates do vary


def test_the_fast_path_is_the_slow_obvious_loop():
    rng = np.random.default_rng(6)
    n, episodes = 130, np.repeat([0, 1, 2], [50, 33, 47])
    ea = rng.standard_normal((n, 2))
    eb = rng.standard_normal((n, 2))
    ea[3, 0] = np.nan                                            # one model misses a row
    eb[60:64, 1] = np.nan
    boot = paired_block_bootstrap({"a": ea, "b": eb}, episodes, rng=np.random.default_rng(7),
                                  n_boot=50, block=10, states=("vx", "vy"))
    spans = blocks(episodes, 10)
    draw = np.random.default_rng(7)
    for j in range(50):
        picked = draw.integers(0, len(spans), size=len(spans))
        rows = np.concatenate([np.arange(*spans[p]) for p in picked])
        for s in range(2):
            ok = np.isfinite(ea[rows, s]) & np.isfinite(eb[rows, s])
            for name, e in (("a", ea), ("b", eb)):
                slow = np.sqrt(np.mean(e[rows, s][ok] ** 2))
                assert boot.replicates[name][j, s] == pytest.approx(slow, rel=1e-12)
    ok = np.isfinite(ea) & np.isfinite(eb)
    assert list(boot.n) == list(ok.sum(axis=0))
    assert boot.rmse["a"][1] == pytest.approx(np.sqrt(np.mean(ea[ok[:, 1], 1] ** 2)))


def test_correlated_errors_get_a_wider_interval_than_rows_resampled_one_by_one():
    rng = np.random.default_rng(8)
    n = 1000
    errors = {"a": _ar1(rng, n, 0.95), "b": _ar1(rng, n, 0.95)}
    width = {}
    for block in (1, 40):
        r = paired_block_bootstrap(errors, np.zeros(n), rng=np.random.default_rng(9), block=block
                                   ).ratio("a", "b").iloc[0]
        width[block] = r.hi - r.lo
    assert width[40] > 2 * width[1]


def test_bootstrap_predictions_reads_the_prediction_contract_and_names_the_states():
    rng = np.random.default_rng(10)
    n = 200
    measured = pd.DataFrame({"t": np.arange(n) * 0.05, "episode": np.repeat([0, 1], 100),
                             **{s: rng.standard_normal(n) for s in ("vx", "vy", "r", "omega")}})
    good = measured[["vx", "vy", "r", "omega"]] + 0.1 * rng.standard_normal((n, 4))
    bad = measured[["vx", "vy", "r", "omega"]] + 1.0 * rng.standard_normal((n, 4))
    good.iloc[:10] = np.nan                                   # the first rows have no prediction
    boot = bootstrap_predictions(measured, {"good": good, "bad": bad}, rng=np.random.default_rng(11),
                                 n_boot=200)
    table = boot.ratios("good", ["bad"])
    assert list(table.state) == ["vx", "vy", "r", "omega"] and (table.hi < 1).all()
    assert (table.n == n - 10).all() and (table.blocks == 10).all()
    assert interval_text(table.iloc[1]).startswith("vy vs bad: ")


def test_block_rows_and_bad_input():
    assert block_rows(1) == 20 and block_rows(10) == 20 and block_rows(20) == 40
    assert block_rows("free") == FREE_BLOCK
    with pytest.raises(LabDataError):
        block_rows(0)
    with pytest.raises(LabDataError, match="same"):
        paired_block_bootstrap({"a": np.zeros(5), "b": np.zeros(6)}, np.zeros(5),
                               rng=np.random.default_rng(0))
    with pytest.raises(LabDataError, match="Generator"):
        paired_block_bootstrap({"a": np.zeros(5)}, np.zeros(5), rng=0)
    with pytest.raises(LabDataError, match="every model predicts"):
        paired_block_bootstrap({"a": np.full(5, np.nan), "b": np.ones(5)}, np.zeros(5),
                               rng=np.random.default_rng(0))
    table = pd.DataFrame({"state": ["vx", "vy"], "reference": ["p", "p"], "ratio": [0.5, 0.6],
                          "lo": [0.4, np.nan], "hi": [0.6, np.nan]})
    assert worst_bound(table, "<").state == "vy"                 # an interval not computed decides


def test_the_normalized_ratio_is_the_ratio_of_mean_normalized_errors_and_claim_bound_decides():
    rng = np.random.default_rng(12)
    n = 400
    a = np.column_stack([0.5 * rng.standard_normal(n), 5.0 * rng.standard_normal(n)])
    b = np.column_stack([1.0 * rng.standard_normal(n), 10.0 * rng.standard_normal(n)])
    boot = paired_block_bootstrap({"a": a, "b": b}, np.zeros(n), rng=np.random.default_rng(13),
                                  states=("vx", "r"))
    row = boot.normalized_ratio("a", "b", {"vx": 1.0, "r": 10.0}).iloc[0]
    ra, rb = np.sqrt(np.mean(a ** 2, axis=0)), np.sqrt(np.mean(b ** 2, axis=0))
    assert row.ratio == pytest.approx(np.mean(ra / [1, 10]) / np.mean(rb / [1, 10]))
    assert row.lo < row.ratio < row.hi < 1.0
    table = boot.ratios("a", ["b"])
    bound, note = claim_bound(table, "<")
    assert bound == table.hi.max() < 1.0 and note.endswith("2 of 2 intervals below 1")
    bound, note = claim_bound(boot.ratios("b", ["a"]), ">")
    assert bound > 1.0 and "above 1" in note


# --- one resampler for the whole lab: every bootstrap draws its blocks through draw_blocks ---

def test_draw_blocks_counts_the_documented_draw():
    w = draw_blocks(7, rng=np.random.default_rng(21), n_boot=50)
    pick = np.random.default_rng(21).integers(0, 7, size=(50, 7))
    slow = np.array([[np.sum(row == b) for b in range(7)] for row in pick], dtype=float)
    assert np.array_equal(w, slow) and np.all(w.sum(axis=1) == 7)
    with pytest.raises(LabDataError, match="n_blocks"):
        draw_blocks(0, rng=np.random.default_rng(0), n_boot=5)


def test_paired_bootstrap_replicates_are_the_drawn_blocks_resampled():
    rng = np.random.default_rng(22)
    episodes = np.repeat([0, 1, 2], [90, 35, 60])
    errors = {"a": rng.standard_normal((185, 2)), "b": rng.standard_normal((185, 2))}
    errors["a"][5, 1] = np.nan
    boot = paired_block_bootstrap(errors, episodes, rng=np.random.default_rng(23), n_boot=300, block=20)
    spans = blocks(episodes, 20)
    w = draw_blocks(len(spans), rng=np.random.default_rng(23), n_boot=300)
    kept = np.isfinite(errors["a"]) & np.isfinite(errors["b"])
    counts = np.array([kept[s:t].sum(axis=0) for s, t in spans], dtype=float)
    for name, e in errors.items():
        sums = np.array([np.where(kept[s:t], e[s:t], 0.0).__pow__(2).sum(axis=0) for s, t in spans])
        assert np.allclose(boot.replicates[name], resampled_rms(w, sums, counts), rtol=1e-13)
        # the slow obvious replicate: the rows of the drawn blocks, concatenated
        pick = np.random.default_rng(23).integers(0, len(spans), size=(300, len(spans)))
        rows = np.concatenate([np.arange(*spans[b]) for b in pick[0]])
        slow = np.sqrt(np.nanmean(np.where(kept[rows], e[rows], np.nan) ** 2, axis=0))
        assert np.allclose(boot.replicates[name][0], slow, rtol=1e-12)


def test_error_by_region_draws_the_blocks_of_the_paired_bootstrap():
    from drift.lab.regions import error_by_region

    rng = np.random.default_rng(24)
    n = 900
    d = pd.DataFrame({"episode": np.repeat([0, 1, 2], 300), "vx": rng.uniform(0.5, 2.5, n),
                      "vy": 0.1 * rng.standard_normal(n), "r": rng.standard_normal(n),
                      "omega": rng.uniform(20, 100, n), "delta_cmd": rng.uniform(-1, 1, n),
                      "throttle_cmd": rng.uniform(0, 1, n)})
    p = d[["vx", "vy", "r", "omega"]] + 0.1 * rng.normal(size=(len(d), 4))
    t = error_by_region(d, p, ["speed"], bins=1, rng=np.random.default_rng(25), n_boot=150, block=10)
    e = d[["vx", "vy", "r", "omega"]].to_numpy() - p.to_numpy()
    boot = paired_block_bootstrap({"model": e}, d.episode.to_numpy(), rng=np.random.default_rng(25),
                                  n_boot=150, block=10)
    lo, hi = np.quantile(boot.replicates["model"], [0.025, 0.975], axis=0)
    assert t.ci_lo.to_numpy() == pytest.approx(lo, rel=1e-12)
    assert t.ci_hi.to_numpy() == pytest.approx(hi, rel=1e-12)
    assert t.rmse.to_numpy() == pytest.approx(boot.rmse["model"], rel=1e-12)


def test_drop_by_region_draws_the_blocks_of_the_paired_bootstrap():
    from drift.lab.rank import block_ids
    from drift.lab.regions import drop_by_region

    rng = np.random.default_rng(26)
    episodes = np.repeat([0, 1], [130, 75])
    ref, cand = rng.standard_normal(205), 0.7 * rng.standard_normal(205)
    ids = block_ids(pd.DataFrame({"episode": episodes}), 20)
    assert np.array_equal([ids[s] for s, _ in blocks(episodes, 20)], np.unique(ids))
    t = drop_by_region({"ref": ref ** 2, "cand": cand ** 2}, "ref", {"all": np.ones(205, bool)}, ids,
                       rng=np.random.default_rng(27), n_boot=400).set_index("effect")
    boot = paired_block_bootstrap({"ref": ref, "cand": cand}, episodes, rng=np.random.default_rng(27),
                                  n_boot=400, block=20)
    r = boot.ratio("cand", "ref").iloc[0]
    assert t.loc["cand", "error_drop"] == pytest.approx(1 - r.ratio, rel=1e-12)
    assert t.loc["cand", "drop_lower95"] == pytest.approx(1 - r.hi, rel=1e-12)
    assert t.loc["cand", "drop_upper95"] == pytest.approx(1 - r.lo, rel=1e-12)


def test_no_module_of_the_lab_draws_bootstrap_blocks_of_its_own():
    # a second resampler would draw its own indices: rng.integers(..., size=...) outside bootstrap.py
    import re
    from pathlib import Path

    import drift.lab

    lab = Path(drift.lab.__file__).parent
    own = [f"{p.name}:{i + 1}" for p in sorted(lab.rglob("*.py")) if p.name != "bootstrap.py"
           for i, line in enumerate(p.read_text(encoding="utf-8").splitlines())
           if re.search(r"\.(integers|choice)\([^#]*size=\(?\s*n_boot", line)]
    assert own == []
    from drift.lab import rank, regions
    assert rank.draw_blocks is draw_blocks and regions.draw_blocks is draw_blocks
    assert regions.paired_block_bootstrap is paired_block_bootstrap
