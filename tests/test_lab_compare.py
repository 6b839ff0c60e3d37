"""Comparison metrics, baselines and the report of the lab (synthetic data with known answers)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.baselines import fit_linear_arx, linear_arx, persistence
from drift.lab.compare import (STATES, LabDataError, compare, horizon_figure, metrics,
                               overlay_figure, wide_table)
from drift.lab.report import comparison_report


def tidy(episodes=2, T=150, seed=0, A=None, B=None):
    """Episodes of a stable linear system x_{i+1} = A x_i + B u_i driven by random steps."""
    rng = np.random.default_rng(seed)
    A = np.diag([0.9, 0.8, 0.7, 0.95]) if A is None else A
    B = np.array([[0.1, 0.5], [0.3, 0.0], [0.8, 0.0], [0.0, 4.0]]) if B is None else B
    parts = []
    for ep in range(episodes):
        u = np.repeat(rng.uniform([-1, 0], [1, 1], (T // 5 + 1, 2)), 5, axis=0)[:T]
        x = np.zeros((T, 4))
        x[0] = rng.normal(size=4)
        for i in range(T - 1):
            x[i + 1] = A @ x[i] + B @ u[i]
        df = pd.DataFrame(x, columns=list(STATES))
        df.insert(0, "t", 0.05 * np.arange(T))
        df.insert(1, "episode", ep)
        df["delta_cmd"], df["throttle_cmd"] = u[:, 0], u[:, 1]
        parts.append(df)
    return pd.concat(parts, ignore_index=True)


def test_fit_is_100_for_a_perfect_prediction_and_0_for_the_mean():
    y = np.sin(np.linspace(0, 6, 200))
    assert metrics(y, y)["fit_pct"] == pytest.approx(100.0)
    assert metrics(y, np.full_like(y, y.mean()))["fit_pct"] == pytest.approx(0.0, abs=1e-12)
    m = metrics(y, y + 0.1)
    assert m["rmse"] == pytest.approx(0.1)
    assert m["nrmse"] == pytest.approx(0.1 / y.std())
    assert m["fit_pct"] == pytest.approx(100 * (1 - np.linalg.norm(0.1 * np.ones_like(y))
                                                / np.linalg.norm(y - y.mean())))


def test_metrics_skip_nan_rows():
    y = np.array([1.0, 2.0, np.nan, 4.0])
    yhat = np.array([1.5, np.nan, 3.0, 4.5])
    m = metrics(y, yhat)
    assert m["n"] == 2 and m["rmse"] == pytest.approx(0.5)


def test_persistence_is_the_state_k_steps_earlier_within_each_episode():
    d = tidy()
    p = persistence(d, horizons=(1, 3, "free"))
    for _, g in d.groupby("episode"):
        idx = g.index
        assert p[3].loc[idx[:3]].isna().all().all()  # no row before the episode start
        np.testing.assert_array_equal(p[3].loc[idx[3:], "vx"].to_numpy(), g.vx.to_numpy()[:-3])
        np.testing.assert_array_equal(p["free"].loc[idx, "r"].to_numpy(), g.r.iloc[0])
    assert p[1].index.equals(d.index)


def test_linear_arx_recovers_a_linear_system_exactly():
    d = tidy()
    model = fit_linear_arx(d, nb=1, ridge=0.0)
    np.testing.assert_allclose(model.A, np.diag([0.9, 0.8, 0.7, 0.95]), atol=1e-8)
    pred = linear_arx(d, horizons=(1, 7, "free"), nb=1, ridge=0.0)
    table = compare(d, {"arx": pred})
    assert table.rmse.max() < 1e-7
    assert (table[table.horizon == 7].n == 2 * (150 - 7)).all()


def test_compare_scores_every_model_on_the_same_rows():
    d = tidy()
    p = persistence(d, horizons=(1, 5))
    holey = {k: v.copy() for k, v in p.items()}
    holey[1].iloc[10:30] = np.nan
    t = compare(d, {"a": p, "b": holey})
    n1 = t[(t.horizon == 1)].n
    assert (n1 == 2 * 149 - 20).all()  # a is scored on b's rows too
    t2 = compare(d, {"a": p, "b": holey}, common_rows=False)
    assert t2[(t2.model == "a") & (t2.horizon == 1)].n.iloc[0] == 2 * 149
    assert list(t.columns) == ["model", "horizon", "horizon_s", "state", "unit", "rmse", "nrmse",
                               "fit_pct", "n"]
    only_second = compare(d, {"a": p}, rows=(d.episode == 1).to_numpy())
    assert (only_second[only_second.horizon == 5].n == 150 - 5).all()
    with pytest.raises(LabDataError, match="selects no row"):
        compare(d, {"a": p}, rows=np.zeros(len(d), dtype=bool))
    wide = wide_table(t)
    assert list(wide.columns) == ["model", "horizon", *STATES] and len(wide) == 4


def test_error_grows_with_the_horizon_for_persistence():
    d = tidy()
    t = compare(d, {"p": persistence(d, horizons=(1, 2, 5, 10))})
    for s in STATES:
        r = t[t.state == s].sort_values("horizon_s").rmse.to_numpy()
        assert np.all(np.diff(r) > 0), s


def test_bad_input_is_named():
    d = tidy()
    p = persistence(d, horizons=(1,))
    with pytest.raises(LabDataError, match="different index"):
        compare(d, {"p": {1: p[1].iloc[:-1]}})
    with pytest.raises(LabDataError, match=r"lacks column\(s\) \['omega'\]"):
        compare(d.drop(columns="omega"), {"p": p})
    with pytest.raises(LabDataError, match=r"lacks column\(s\) \['vy'\]"):
        compare(d, {"p": {1: p[1].drop(columns="vy")}})
    nan = d.copy()
    nan["r"] = np.nan
    with pytest.raises(LabDataError, match="'r' has no finite value"):
        compare(nan, {"p": p})
    with pytest.raises(LabDataError, match="horizon 0"):
        compare(d, {"p": {0: p[1]}})
    with pytest.raises(LabDataError, match="non-empty"):
        compare(d, {})
    shuffled = pd.concat([d[d.episode == 0].iloc[:50], d[d.episode == 1], d[d.episode == 0].iloc[50:]])
    with pytest.raises(LabDataError, match="not consecutive"):
        persistence(shuffled)


def test_figures_have_one_panel_per_state():
    d = tidy()
    preds = {"p": persistence(d), "arx": linear_arx(d)}
    fig = horizon_figure(compare(d, preds))
    assert len(fig.axes) == 4
    fig2 = overlay_figure(d, preds, 5, episode=1, t_window=(1.0, 4.0))
    assert len(fig2.axes) == 4 and len(fig2.axes[0].lines) == 3
    with pytest.raises(LabDataError, match="episode 7"):
        overlay_figure(d, preds, 5, episode=7)


def test_report_writes_tables_and_markdown(tmp_path):
    d = tidy(T=120)
    preds = {"persistence": persistence(d), "arx": linear_arx(d[d.episode == 0], d)}
    text = comparison_report(d, preds, tmp_path, diagnose=["arx"], max_lag=5, figures=False)
    assert "### 1. Prediction error" in text and "### 2. Where arx fails" in text
    assert "### 2. Where persistence fails" not in text
    assert (tmp_path / "comparison.md").read_text() == text
    for name in ("lab_compare.csv", "lab_compare_rmse.md", "lab_resid_arx.csv", "lab_regions_arx.csv",
                 "lab_worst_arx.csv", "lab_engineering_arx_step_steer.csv"):
        assert (tmp_path / name).is_file(), name
    table = pd.read_csv(tmp_path / "lab_compare.csv")
    assert set(table.model) == {"persistence", "arx"}
    assert not list(tmp_path.glob("*.png"))
    with pytest.raises(LabDataError, match="unknown model"):
        comparison_report(d, preds, tmp_path, diagnose=["nope"])


def test_report_draws_its_figures(tmp_path):
    d = tidy(T=60)
    comparison_report(d, {"p": persistence(d, horizons=(1, 2))}, tmp_path, diagnose=[])
    assert (tmp_path / "lab_error_vs_horizon.png").is_file()
    assert (tmp_path / "lab_error_vs_horizon.pdf").is_file()
