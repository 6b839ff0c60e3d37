"""Residual tests (as MATLAB resid) and the residual model, on residuals of known structure."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.compare import STATES, LabDataError
from drift.lab.residual_model import fit_residual_model
from drift.lab.residuals import resid, resid_figure


def frame(u, x, episodes):
    df = pd.DataFrame(x, columns=list(STATES))
    df.insert(0, "episode", episodes)
    df.insert(0, "t", 0.05 * np.concatenate([np.arange((episodes == e).sum())
                                              for e in pd.unique(episodes)]))
    df["delta_cmd"], df["throttle_cmd"] = u[:, 0], u[:, 1]
    return df


def delayed_system(delay, T=600, episodes=2, seed=0):
    """x_{i+1} = 0.9 x_i + b delta_{i-delay} (+ small noise); the model assumes no delay."""
    rng = np.random.default_rng(seed)
    b = np.array([1.0, 0.5, -0.8, 2.0])
    parts_u, parts_x, parts_p, eps = [], [], [], []
    for ep in range(episodes):
        u = np.c_[rng.uniform(-1, 1, T), rng.uniform(0, 1, T)]
        x = np.zeros((T, 4))
        p = np.full((T, 4), np.nan)
        for i in range(T - 1):
            x[i + 1] = 0.9 * x[i] + b * u[max(i - delay, 0), 0] + 0.01 * rng.normal(size=4)
            p[i + 1] = 0.9 * x[i] + b * u[i, 0]
        parts_u.append(u), parts_x.append(x), parts_p.append(p), eps.append(np.full(T, ep))
    ep = np.concatenate(eps)
    d = frame(np.vstack(parts_u), np.vstack(parts_x), ep)
    return d, pd.DataFrame(np.vstack(parts_p), index=d.index, columns=list(STATES))


def test_a_two_step_input_delay_peaks_at_lag_two():
    d, p = delayed_system(delay=2)
    res = resid(d, p, max_lag=10)
    for s in STATES:
        c = res.ccf[(res.ccf.state == s) & (res.ccf.input == "delta_cmd")].set_index("lag").value
        assert c.abs().idxmax() in (0, 2)  # equal lobes: -b at lag 0 and +b at lag 2
        assert abs(c[2]) > 0.6 and c[0] * c[2] < 0 and abs(c[5]) < 0.15
        verdicts = res.verdicts[res.verdicts.state == s].set_index("test")
        v = verdicts.loc[["cross-correlation with delta_cmd"]]
        assert v.significant.iloc[0] and v.peak_lag.iloc[0] == 2
        assert "about 2 steps (0.10 s)" in v.verdict.iloc[0]
        t = verdicts.loc[["cross-correlation with throttle_cmd"]]
        assert not t.significant.iloc[0]  # throttle plays no part
    acf = res.acf[res.acf.lag == 0].value
    assert np.allclose(acf, 1.0)
    bound = res.bound.bound.iloc[0]
    assert bound == pytest.approx(2.5758 / np.sqrt(res.bound.n.iloc[0]), rel=1e-4)


def test_the_right_model_leaves_white_residuals_independent_of_the_inputs():
    d, p = delayed_system(delay=0, seed=3)
    res = resid(d, p, max_lag=15)
    assert not res.verdicts.significant.any(), res.summary()
    assert all("white" in line or "no significant" in line for line in res.summary())


def test_an_autocorrelated_residual_reads_as_missing_dynamics():
    rng = np.random.default_rng(1)
    T = 800
    e = np.zeros(T)
    for i in range(1, T):
        e[i] = 0.8 * e[i - 1] + rng.normal()
    x = np.tile(rng.normal(size=(T, 1)), (1, 4))
    u = np.c_[rng.uniform(-1, 1, T), rng.uniform(0, 1, T)]
    d = frame(u, x, np.zeros(T, dtype=int))
    p = d[list(STATES)].copy()
    p["vy"] = d.vy - e
    p.iloc[0] = np.nan
    res = resid(d, p, max_lag=10)
    v = res.verdicts.set_index(["state", "test"])
    assert v.loc[("vy", "autocorrelation"), "significant"]
    assert "dynamics missing" in v.loc[("vy", "autocorrelation"), "verdict"]
    a = res.acf[(res.acf.state == "vy") & (res.acf.lag == 1)].value.iloc[0]
    assert a == pytest.approx(0.8, abs=0.06)


def test_a_command_reacting_to_the_state_reads_as_feedback():
    rng = np.random.default_rng(2)
    T = 800
    e = rng.normal(size=T)
    x = np.zeros((T, 4))
    # the controller sees the state at row i and sets the command of row i: u_i = -0.8 e_i + noise
    u = np.c_[np.clip(-0.3 * e + 0.2 * rng.normal(size=T), -1, 1), rng.uniform(0, 1, T)]
    d = frame(u, x, np.zeros(T, dtype=int))
    p = d[list(STATES)].copy()
    p["r"] = -e
    res = resid(d, p, max_lag=5)
    v = res.verdicts.set_index(["state", "test"]).loc[("r", "cross-correlation with delta_cmd")]
    assert v.significant and v.peak_lag == -1 and "feedback" in v.verdict


def test_a_residual_following_the_command_level_reads_as_a_static_error():
    rng = np.random.default_rng(4)
    T = 800
    u = np.c_[np.repeat([0.6, -0.4, 0.9, -0.8], T // 4), rng.uniform(0, 1, T)]
    x = np.zeros((T, 4))
    d = frame(u, x, np.zeros(T, dtype=int))
    p = d[list(STATES)].copy()
    p["vx"] = -0.5 * np.r_[0.0, u[:-1, 0]] + 0.05 * rng.normal(size=T)  # a steering-gain error
    p.iloc[0] = np.nan
    res = resid(d, p, max_lag=10)
    v = res.verdicts.set_index(["state", "test"]).loc[("vx", "cross-correlation with delta_cmd")]
    assert v.significant and "level of delta_cmd" in v.verdict and "not a delay" in v.verdict


def test_pairs_never_span_two_episodes():
    d, p = delayed_system(delay=0, seed=5, T=200, episodes=2)
    res_two = resid(d, p, max_lag=4)
    # relabelled as one episode, pairs across the boundary enter: the values change
    one = d.assign(episode=0)
    res_one = resid(one, p, max_lag=4)
    assert not np.allclose(res_two.ccf.value, res_one.ccf.value)
    fig = resid_figure(res_two)
    assert len(fig.axes) == 4 * 3


def test_resid_rejects_bad_input():
    d, p = delayed_system(delay=0, T=100, episodes=1)
    with pytest.raises(LabDataError, match="max_lag"):
        resid(d, p, max_lag=0)
    with pytest.raises(LabDataError, match="different index"):
        resid(d, p.iloc[1:])
    with pytest.raises(LabDataError, match="need at least"):
        resid(d, p, max_lag=60)
    with pytest.raises(LabDataError, match=r"lacks column\(s\) \['throttle_cmd'\]"):
        resid(d.drop(columns="throttle_cmd"), p)


def _throttle_error_data(seed, T=300, episodes=2, strength=2.0):
    rng = np.random.default_rng(seed)
    parts = []
    for ep in range(episodes):
        u = np.c_[np.clip(np.cumsum(rng.normal(0, 0.1, T)), -1, 1),
                  np.clip(np.abs(np.cumsum(rng.normal(0, 0.1, T))), 0, 1)]
        x = rng.normal(size=(T, 4)) + [1.5, 0, 0, 60]
        parts.append(frame(u, x, np.full(T, seed * 10 + ep)))
    d = pd.concat(parts, ignore_index=True)
    origin_throttle = d.groupby("episode").throttle_cmd.shift(1)  # the row the prediction starts from
    p = d[list(STATES)] + 0.05 * rng.normal(size=(len(d), 4))
    p["vy"] = d.vy - strength * (origin_throttle - 0.5) ** 2 + 0.05 * rng.normal(size=len(d))
    p[origin_throttle.isna()] = np.nan
    return d, p


def test_the_residual_model_finds_the_input_the_error_depends_on():
    dt, pt = _throttle_error_data(0)
    dh, ph = _throttle_error_data(1)
    m = fit_residual_model(dt, pt, dh, ph, rng=np.random.default_rng(0), max_points=150,
                           max_iter=100)
    assert m.importance.feature.iloc[0] == "throttle_cmd"
    assert m.importance.loc[m.importance.feature == "throttle_cmd", "rank"].iloc[0] == 1
    assert m.explained_by_state["vy"] > 0.8
    assert abs(m.explained_by_state["vx"]) < 0.15  # pure noise: nothing to explain
    assert m.n_train == 150
    pred = m.predict(dh)
    assert pred.index.equals(dh.index) and pred.vy.notna().sum() == len(dh) - 2


def test_the_residual_model_explains_nothing_in_noise():
    dt, pt = _throttle_error_data(0, strength=0.0)
    dh, ph = _throttle_error_data(1, strength=0.0)
    m = fit_residual_model(dt, pt, dh, ph, rng=np.random.default_rng(0), max_points=100,
                           max_iter=100)
    assert m.explained_fraction < 0.1
    with pytest.raises(LabDataError, match="not 'free'"):
        fit_residual_model(dt, pt, dh, ph, rng=np.random.default_rng(0), horizon="free")
    with pytest.raises(LabDataError, match="unknown feature 'tyre_temp'"):
        fit_residual_model(dt, pt, dh, ph, rng=np.random.default_rng(0), features=("tyre_temp",))
