"""drift.lab.confusion: tables of hand-made rows with a known answer, bad input, one real case."""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest

from drift.lab.confusion import (
    CHECKS,
    NOTHING,
    check_summary,
    confusion,
    mixups,
    run_case,
    run_cases,
)
from drift.lab.identify import separating_manoeuvre

TINY = {"n_train": 2, "n_held": 1, "duration_s": 10.0, "horizon": 5, "fit_params": ["tire_d_rear"]}


def _row(hidden, top, adopted, seed=0, noise="low", similarity=None, partners=(), **extra):
    row = {"hidden": hidden, "top": top, "adopted": adopted, "seed": seed, "noise": noise,
           "similarity": similarity or {}, "partners": list(partners),
           "identifiable": {hidden: 0.5}, "hidden_drop": 0.2, "hidden_drop_lower95": 0.1,
           "hidden_delta_bic": -10.0, "top_drop": 0.3,
           "ranks_first": None, "parameter_ok": None, "interval_ok": None, "error_ok": None,
           "adopts_nothing": None}
    row.update(extra)
    return row


ROWS = [
    _row("servo_lag", "servo_lag", "servo_lag", seed=0),
    _row("servo_lag", "latency", "latency", seed=1, similarity={"latency": 0.8}),
    _row("servo_lag", "latency", None, seed=2, similarity={"latency": 0.6}),
    _row("latency", "servo_lag", "servo_lag", seed=3, similarity={"servo_lag": 0.2},
         hidden_drop=0.5, hidden_passes=False, hidden_drop_lower95=-0.25, top_drop=0.19),
    _row("latency", "latency", "latency", seed=0),
    _row(NOTHING, "friction_change", None, seed=0),
    _row(NOTHING, "latency", "latency", seed=1, top_drop=0.15),
    _row("servo_lag", "servo_lag", "servo_lag", seed=0, noise="high"),
    _row("motor_deadband", "rolling_resistance", "rolling_resistance", seed=0, noise="high",
         similarity={"rolling_resistance": -0.95}, partners=["rolling_resistance"]),
]


def test_confusion_counts_hidden_by_top():
    t = confusion([r for r in ROWS if r["seed"] != 3], "low")
    assert list(t.index) == ["servo_lag", "latency", NOTHING]
    # every hidden effect is a column (the diagonal is complete), then the other picks
    assert list(t.columns) == ["servo_lag", "latency", "friction_change"]
    assert t.loc["servo_lag", "servo_lag"] == 1 and t.loc["servo_lag", "latency"] == 2
    assert t.loc["latency", "latency"] == 1 and t.loc["latency", "servo_lag"] == 0
    assert t.loc[NOTHING, "friction_change"] == 1 and t.loc[NOTHING, "latency"] == 1
    assert int(t.to_numpy().sum()) == 6       # the two high-noise rows are left out


def test_confusion_counts_hidden_by_adopted():
    t = confusion([r for r in ROWS if r["seed"] != 3], "low", by="adopted")
    assert list(t.columns) == ["servo_lag", "latency", NOTHING]
    assert t.loc["servo_lag"].tolist() == [1, 1, 1]
    assert t.loc[NOTHING, NOTHING] == 1 and t.loc[NOTHING, "latency"] == 1
    high = confusion(ROWS, "high", by="adopted")
    assert high.loc["motor_deadband", "rolling_resistance"] == 1
    assert high.loc["motor_deadband", "motor_deadband"] == 0


def test_mixups_lists_the_off_diagonal_with_reasons():
    m = mixups(ROWS)
    key = {(r.noise, r.kind, r.hidden, r.picked): r for r in m.itertuples()}
    assert set(key) == {
        ("low", "top", "servo_lag", "latency"),
        ("low", "adopted", "servo_lag", "latency"),
        ("low", "adopted", "servo_lag", NOTHING),
        ("low", "adopted", NOTHING, "latency"),        # a false adoption; the null's top is no mix-up
        ("low", "top", "latency", "servo_lag"),
        ("low", "adopted", "latency", "servo_lag"),
        ("high", "top", "motor_deadband", "rolling_resistance"),
        ("high", "adopted", "motor_deadband", "rolling_resistance"),
    }
    top = key[("low", "top", "servo_lag", "latency")]
    assert top.count == 2 and top.seeds == [1, 2]
    assert top.similarity == pytest.approx(0.7)
    assert not top.flagged_inseparable
    assert top.manoeuvre == separating_manoeuvre("servo_lag", "latency")
    assert "similar signatures (cosine +0.70" in top.reason and "failed the adoption" not in top.reason
    better = key[("low", "top", "latency", "servo_lag")]
    assert "signatures differ (cosine +0.20)" in better.reason
    assert "latency predicted better but failed the adoption rule (drop lower 95 % -25.0%" \
        in better.reason
    flagged = key[("high", "top", "motor_deadband", "rolling_resistance")]
    assert flagged.flagged_inseparable and flagged.similarity == pytest.approx(-0.95)
    assert "flagged inseparable" in flagged.reason
    none = key[("low", "adopted", "servo_lag", NOTHING)]
    assert none.count == 1 and "no candidate passed the adoption rule" in none.reason
    assert np.isnan(none.similarity)
    false = key[("low", "adopted", NOTHING, "latency")]
    assert "nothing hidden" in false.reason and "15.0%" in false.reason


def test_no_mixups_on_a_diagonal():
    rows = [_row("servo_lag", "servo_lag", "servo_lag"), _row(NOTHING, "latency", None)]
    assert mixups(rows).empty
    t = confusion(rows, "low", by="adopted")
    assert t.loc["servo_lag", "servo_lag"] == 1 and t.loc[NOTHING, NOTHING] == 1


def test_check_summary_counts_only_where_a_check_applies():
    rows = [_row("servo_lag", "servo_lag", "servo_lag", ranks_first=True, parameter_ok=True,
                 interval_ok=False, error_ok=True),
            _row("rear_drive", "latency", None, ranks_first=False, error_ok=False),
            _row(NOTHING, "latency", None, adopts_nothing=True)]
    s = check_summary(rows).set_index("noise").loc["low"]
    assert s["cases"] == 3
    assert (s["ranks_first"], s["parameter_ok"], s["interval_ok"], s["error_ok"],
            s["adopts_nothing"]) == ("1/2", "1/1", "0/1", "1/2", "1/1")


@pytest.mark.parametrize("call, match", [
    (lambda: run_case(("no_such_effect",), 0, "low", TINY), "unknown hidden effect.*no_such_effect"),
    (lambda: run_case(("servo_lag", "latency"), 0, "low", TINY), "at most one effect"),
    (lambda: run_case(("servo_lag",), 0, "medium", TINY), "unknown noise level 'medium'"),
    (lambda: run_case(("servo_lag",), -1, "low", TINY), "seed"),
    (lambda: run_case(("servo_lag",), 0, "low", {"n_train": 2}), "size lacks"),
    (lambda: run_case(("servo_lag",), 0, "low", {**TINY, "fit_params": []}), "fit_params"),
    (lambda: run_cases([], [0], ["low"], TINY), "effects_list is empty"),
    (lambda: run_cases([("servo_lag",)], [], ["low"], TINY), "seeds is empty"),
    (lambda: run_cases([("servo_lag",)], [0], [], TINY), "noises is empty"),
    (lambda: run_cases([("servo_lag",)], [0], ["loud"], TINY), "unknown noise level"),
    (lambda: confusion([], "low"), "no rows"),
    (lambda: confusion(ROWS, "loud"), "unknown noise level"),
    (lambda: confusion(ROWS, "low", by="first"), "by must be"),
    (lambda: confusion([r for r in ROWS if r["noise"] == "low"], "high"), "no row at noise 'high'"),
    (lambda: mixups([{"hidden": "servo_lag"}]), "must be a mapping with the keys"),
])
def test_bad_input_is_refused_with_a_clear_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_one_real_case_row_and_its_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "cache"))
    row = run_case(("servo_lag",), 0, "low", TINY)
    assert len(pickle.dumps(row)) < 20_000                     # plain data, no big objects
    assert row["hidden"] == "servo_lag" and row["noise"] == "low" and row["seed"] == 0
    assert row["top"] == "servo_lag" and row["adopted"] == "servo_lag"
    assert row["main"] == "servo_lag.tau" and row["truth"] == 0.15
    # the calibrated interval (new drives) is its own; the noise-only one is centred on the fit
    assert row["lower"] < row["upper"]
    assert row["calibration"] == "same drives: ok; new drives: ok"
    assert row["error_fit"] > 0 and row["error_adopted"] > 0
    assert row["noise_lower"] <= row["value"] <= row["noise_upper"]
    assert row["covers_noise"] == (row["noise_lower"] <= 0.15 <= row["noise_upper"])
    assert row["corrected"] == pytest.approx(row["value"] - row["bias"], rel=0.01)
    assert row["rel_error"] == pytest.approx((row["value"] - 0.15) / 0.15)
    assert row["covers"] == (row["lower"] <= 0.15 <= row["upper"])
    # the simultaneous interval: the same centre, wider, and the one the interval check uses
    assert row["lower_family"] < row["lower"] < row["upper"] < row["upper_family"]
    assert row["covers_family"] == (row["lower_family"] <= 0.15 <= row["upper_family"])
    assert row["interval_ok"] == row["covers_family"]
    assert all(isinstance(row[k], bool) for k in CHECKS) and row["adopts_nothing"] is None
    assert row["ranks_first"] and row["parameter_ok"]
    assert row["error_ok"] == (row["error_adopted"] <= 1.1 * row["error_oracle"]
                               and 3 * row["error_adopted"] <= row["error_nominal"])
    assert (row["problems"] == []) == all(row[k] for k in CHECKS)
    assert set(row["similarity"]) == set(row["identifiable"]) - {"servo_lag"}
    assert all(abs(v) <= 1 + 1e-9 for v in row["similarity"].values())
    assert row["seconds"] > 0
    files = list((tmp_path / "cache").glob("lab_confusion_case-*.json"))
    assert len(files) == 1
    t0 = time.perf_counter()
    again = run_cases([("servo_lag",)], [0], ["low"], TINY, jobs=1)
    assert time.perf_counter() - t0 < 2.0, "the second run should read the cached row"
    assert again == [row]


def test_coverage_problem_is_a_binomial_test_of_the_level():
    from drift.lab.confusion import coverage_problem

    rows = lambda misses, n: [{"covers": i >= misses} for i in range(n)] + [{"covers": None}]
    assert coverage_problem(rows(0, 8)) is None
    assert coverage_problem(rows(2, 8)) is None            # P(>= 2 of 8) = 0.057
    assert "3 of 8" in coverage_problem(rows(3, 8))        # P(>= 3 of 8) = 0.0058
    assert coverage_problem(rows(3, 24)) is None           # P(>= 3 of 24) = 0.12
    assert "4 of 24" in coverage_problem(rows(4, 24))      # P(>= 4 of 24) = 0.030
    assert coverage_problem([{"covers": None}]) == "no interval to check"


# --- the per-row errors behind the two error claims, and their intervals ---------------------

def _small_case():
    """A tiny case without a ranking: the logs of latency hidden, and a stand-in ranking whose
    reference is the nominal model with the ranking's scale and options (what the per-row
    functions read)."""
    from types import SimpleNamespace

    from drift.lab.confusion import HIDDEN, generated, truth_and_nominal
    from drift.lab.fit import as_episodes, state_scale
    from drift.lab.predict import BURN_IN, stable_substeps
    from drift.lab.rank import REFERENCE, combine

    size = {"n_train": 1, "n_held": 1, "duration_s": 6.0, "horizon": 5, "fit_params": ["tire_d_rear"]}
    hidden = {"latency": HIDDEN["latency"]}
    truth, nominal = truth_and_nominal(hidden)
    g = generated(hidden, 0, size, "low")
    scale = state_scale(as_episodes(combine(g.train)))
    options = {"burn_in": BURN_IN, "substeps": stable_substeps(nominal)}
    ranking = SimpleNamespace(
        fits={REFERENCE: SimpleNamespace(model=nominal, scale=scale, options=options),
              "latency": SimpleNamespace(model=g.oracle_model, scale=scale, options=options)},
        errors={}, horizon=size["horizon"], model=nominal)
    return ranking, g, size


def test_per_row_errors_have_the_summary_errors_as_their_rms():
    from drift.lab.confusion import _ranking_sq, heldout_error, heldout_sq
    from drift.lab.rank import combine, heldout_row_errors

    ranking, g, size = _small_case()
    n = len(combine(g.heldout))
    for model in (g.oracle_model, ranking.model):
        sq = heldout_sq(ranking, model, g.heldout, size)
        assert sq.shape[0] == n and np.isnan(sq).any() and np.isfinite(sq).any()
        assert np.sqrt(np.nanmean(sq)) == pytest.approx(heldout_error(ranking, model, g.heldout, size),
                                                        rel=1e-12)
    # the ranking's terms: the root mean square of the rows it scores, as rank.heldout_row_errors
    rows, valid = heldout_row_errors(ranking, g.train, g.heldout)
    for name, res in ranking.fits.items():
        sq = _ranking_sq(ranking, res.model, g.train, g.heldout)
        assert np.array_equal(np.isfinite(sq).all(axis=1), valid)
        assert np.sqrt(np.nanmean(sq)) == pytest.approx(np.sqrt(rows[name][valid].mean()), rel=1e-12)


def test_error_ratios_resample_the_same_blocks_as_the_lab_bootstrap():
    from drift.lab.bootstrap import paired_block_bootstrap
    from drift.lab.confusion import error_ratios

    rng = np.random.default_rng(3)
    episodes = np.repeat([0, 1, 2], [70, 55, 40])
    base = rng.normal(size=(len(episodes), 1)) ** 2
    sq = {"oracle": base, "adopted": 1.05 * base + 0.01, "nominal": 30.0 * base + 1.0}
    table = error_ratios(sq, episodes, block=20, rng=np.random.default_rng(0), n_boot=500)
    boot = paired_block_bootstrap({k: np.sqrt(v) for k, v in sq.items()}, episodes,
                                  rng=np.random.default_rng(0), n_boot=500, block=20)
    for (a, b), row in zip((("adopted", "oracle"), ("nominal", "adopted")), table.itertuples()):
        ref = boot.ratio(a, b).iloc[0]
        assert (row.model, row.reference) == (a, b)
        assert row.ratio == pytest.approx(ref["ratio"], rel=1e-12)
        assert (row.lo, row.hi) == pytest.approx((ref["lo"], ref["hi"]), rel=1e-12)
        assert row.lo < row.ratio < row.hi and row.blocks == boot.n_blocks == 9
    # each model on its own scored terms: a NaN term of one model leaves the others' errors as they were
    holed = dict(sq, nominal=np.where(np.arange(len(episodes))[:, None] < 5, np.nan, sq["nominal"]))
    t2 = error_ratios(holed, episodes, block=20, rng=np.random.default_rng(0), n_boot=500)
    assert t2.ratio[0] == table.ratio[0]
    assert t2.ratio[1] == pytest.approx(np.sqrt(np.nanmean(holed["nominal"]) / np.mean(sq["adopted"])))


def test_per_row_errors_are_stored_once_and_read_back(tmp_path, monkeypatch):
    """``stored_case_errors`` keeps a case's per-row errors in the results store, keyed as the
    case: the second call reads the arrays back, bit for bit, without recomputing them."""
    from drift.lab import confusion

    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "cache"))
    rng = np.random.default_rng(0)
    sq = {m: rng.random((6, 4)) for m in ("adopted", "oracle", "nominal")}
    sq["nominal"][2, 1] = np.nan                                # a term the ranking does not score
    calls = []

    def fake(effects, seed, noise, size):
        calls.append((effects, seed, noise))
        return {"hidden": effects[0], "seed": seed, "noise": noise, "sq": sq,
                "episodes": np.array([0, 0, 0, 1, 1, 1]), "error_adopted": 0.5,
                "error_oracle": 0.4, "error_nominal": 2.0}

    monkeypatch.setattr(confusion, "case_errors", fake)
    first = confusion.stored_case_errors(("servo_lag",), 0, "low", TINY)
    files = list((tmp_path / "cache").glob("lab_confusion_errors-*.json"))
    assert len(files) == 1 and files[0].with_suffix(".npz").is_file()
    again = confusion.stored_case_errors(("servo_lag",), 0, "low", TINY)
    assert calls == [(("servo_lag",), 0, "low")]
    for m in sq:
        np.testing.assert_array_equal(again["sq"][m], sq[m])
    np.testing.assert_array_equal(again["episodes"], first["episodes"])
    assert again["error_nominal"] == 2.0
    # keyed as the case: the same parameters give the same key in both studies
    params = {"effects": ["servo_lag"], "seed": 0, "noise": "low",
              "size": confusion.check_size(TINY),
              "hidden": {"servo_lag": confusion.HIDDEN["servo_lag"]}}
    assert files[0].name == f"lab_confusion_errors-{confusion.ERRORS.key(params)}.json"
    assert confusion.ERRORS.key(params) != confusion.CASE.key(params)
