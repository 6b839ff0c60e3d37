"""Prediction contract of the lab (drift.lab.predict): shapes, NaN pattern, exactness on noise-free
data from the same model, delay handling against the simulator, and the two evaluators' agreement."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.predict import (BURN_IN, STATES, episodes_of, free_run, predict, rmse,
                               rollout_windows, substep_weights, window_starts)
from drift.vehicle import sigma_s, simulate

from lab_helpers import simulated_log


def _log(model, T, seed, episode=0, noise=None):
    """Tidy episode simulated by ``model`` under piecewise-constant random commands."""
    return simulated_log(model, T, np.random.default_rng(seed), episode, noise, hold=15,
                         steer_max=0.8, throttle=(0.15, 0.6))


@pytest.fixture(scope="module")
def truth():
    return sigma_s().with_effect("latency", delay=0.05)


@pytest.fixture(scope="module")
def two_episodes(truth):
    a = _log(truth, 120, 1, episode=3)
    b = _log(truth, 90, 2, episode=7)
    df = pd.concat([a, b], ignore_index=True)
    df.index = df.index + 1000              # a non-default index must be kept
    return df


def test_contract_shapes_index_and_nan_pattern(truth, two_episodes):
    out = predict(truth, two_episodes, horizons=(1, 5), burn_in=BURN_IN)
    assert set(out) == {1, 5, "free"}
    for key, frame in out.items():
        assert list(frame.columns) == list(STATES)
        assert frame.index.equals(two_episodes.index)
    ep = two_episodes["episode"].to_numpy()
    first = {e: np.flatnonzero(ep == e)[0] for e in (3, 7)}
    for k in (1, 5):
        values = out[k].to_numpy()
        for e, a in first.items():
            assert np.isnan(values[a:a + BURN_IN + k]).all(), "rows before burn_in + k must be NaN"
            assert np.isfinite(values[a + BURN_IN + k]).all()
    free = out["free"].to_numpy()
    for e, a in first.items():
        assert np.isnan(free[a:a + BURN_IN + 1]).all() and np.isfinite(free[a + BURN_IN + 1]).all()


def test_true_model_on_noise_free_data_is_exact(truth, two_episodes):
    """Same model, same substeps as the simulator: predictions match the log to rounding."""
    out = predict(truth, two_episodes, horizons=(1, 10), substeps=20)
    for key in (1, 10, "free"):
        assert rmse(out[key], two_episodes).max() < 1e-8, key
    # a wrong model is visibly wrong (the test can fail)
    wrong = predict(sigma_s(), two_episodes, horizons=(10,), free=False)[10]
    assert rmse(wrong, two_episodes)["r"] > 1e-2


def test_servo_state_is_burned_in(two_episodes):
    model = sigma_s().with_effect("servo_lag", tau=0.08)
    df = _log(model, 200, 5)
    err = rmse(predict(model, df, horizons=(5,), free=False, substeps=20)[5], df)
    # internal state starts at the commanded angle, then 10 steps (6 time constants) of burn-in
    assert err["r"] < 5e-3 and err["vy"] < 1e-3


def test_k_step_equals_simulation_from_the_logged_state(truth, two_episodes):
    """Row i + k of the k-step frame is simulate() from the state at row i (slow obvious version)."""
    k, i = 7, 40
    out = predict(truth, two_episodes, horizons=(k,), free=False, substeps=20)[k]
    row = two_episodes.iloc[i]
    ctrl = two_episodes[["delta_cmd", "throttle_cmd"]].to_numpy()
    # the simulator's delay buffer holds the command issued before row i
    tr = simulate(truth, {s: row[s] for s in STATES}, ctrl[i:i + k], substeps=20,
                  u_before=ctrl[i - 1])
    for s in STATES:
        assert out[s].iloc[i + k] == pytest.approx(getattr(tr, s)[k], abs=1e-8)


def test_numpy_windows_agree_with_compiled_free_run():
    model = sigma_s().with_effect("servo_lag").with_effect("latency", delay=0.037)
    df = _log(model, 80, 4)
    eps = episodes_of(df)
    free = free_run(model, eps, burn_in=5)
    start = np.array([5])
    win = rollout_windows(model, eps, start, 60, burn_in=5)[0, 0]
    assert np.allclose(win, free[6:66], rtol=1e-10, atol=1e-10)


def test_delay_weights_multiple_of_substep_and_continuity():
    off, w = substep_weights(0.05, 10)          # exactly one control step
    assert np.all(off == -1) and np.allclose(w, 1.0)
    off, w = substep_weights(0.0, 10)
    assert np.all(off == 0) and np.allclose(w, 1.0)
    # half a substep (h = 5 ms): only the first substep straddles the previous command
    off, w = substep_weights(0.0025, 10)
    assert off[0, 0] == -1 and w[0, 0] == pytest.approx(0.5)
    assert np.allclose(w[0, 1:], 1.0) and np.all(off[0, 1:] == 0)
    # continuous in the delay: a tiny change of d changes the weights a little
    _, w1 = substep_weights(0.0301, 10)
    _, w2 = substep_weights(0.0301 + 1e-6, 10)
    assert np.max(np.abs(w1 - w2)) < 1e-3
    with pytest.raises(ValueError, match="delay"):
        substep_weights(-0.01, 10)


def test_variants_vectorize(truth, two_episodes):
    eps = episodes_of(two_episodes)
    starts = window_starts(eps, BURN_IN, 5, stride=5, full=True)
    both = rollout_windows(truth, eps, starts, 5, theta={"tire_d_rear": np.array([0.855, 0.7])})
    one = rollout_windows(truth.with_parameters({"tire_d_rear": 0.7}), eps, starts, 5)
    assert np.allclose(both[1], one[0], atol=1e-12)
    assert not np.allclose(both[0], both[1])


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.drop(columns="vx"), "lacks column"),   # omega may be absent: no encoder
    (lambda d: d.assign(vx=np.where(np.arange(len(d)) == 3, np.nan, d["vx"])), "not finite"),
    (lambda d: d.assign(delta_cmd=d["delta_cmd"] * 3), "outside"),
    (lambda d: d.assign(t=d["t"] * 2), "control interval"),
    (lambda d: pd.concat([d.iloc[:30], d.iloc[30:60].assign(episode=9), d.iloc[60:]]), "contiguous"),
])
def test_bad_input_is_named(truth, mutate, match):
    df = _log(truth, 90, 0)
    with pytest.raises(ValueError, match=match):
        predict(truth, mutate(df), horizons=(1,))


def test_bad_arguments(truth):
    df = _log(truth, 40, 0)
    with pytest.raises(ValueError, match="horizons"):
        predict(truth, df, horizons=(0,))
    with pytest.raises(TypeError, match="Model"):
        predict("sigma_s", df)
    with pytest.raises(ValueError, match="burn_in"):
        predict(truth, df, burn_in=-1)


def test_short_episode_gives_all_nan(truth):
    df = _log(truth, BURN_IN, 0)
    out = predict(truth, df, horizons=(1,))
    assert out[1].isna().all().all() and out["free"].isna().all().all()
