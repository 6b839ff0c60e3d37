"""Chain-calibrated parameter intervals (drift.lab.calibrate) and the re-fit they rest on."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from lab_helpers import simulated_log
from scipy.stats import t as student_t

from drift.lab import calibrate
from drift.lab.calibrate import Chain, calibrate_adopted, chain_bootstrap
from drift.lab.fit import fit, refit
from drift.lab.generate import drive_logs, hidden_effect_dataset
from drift.simcar.sensors import HIGH
from drift.vehicle import sigma_s

NOISE = {"vx": 0.01, "vy": 0.01, "r": 0.02, "omega": 0.5}
NAMES = ("tire_d_rear", "servo_lag.tau")


@pytest.fixture(scope="module")
def servo_fit():
    truth = sigma_s().with_effect("servo_lag", tau=0.12)
    rng = np.random.default_rng(3)
    train = [simulated_log(truth, 200, rng, i, NOISE) for i in range(2)]
    start = sigma_s().with_effect("servo_lag")
    return train, fit(start, train, NAMES, k_fit=5, rng=np.random.default_rng(1))


def _logs_of(model, b):
    rng = np.random.default_rng(500 + b)
    return [simulated_log(model, 200, rng, i, NOISE) for i in range(2)]


def test_refit_repeats_the_estimator(servo_fit):
    train, res = servo_fit
    assert res.options["k_fit"] == 5 and res.options["n_starts"] == 4
    again = refit(res, train, rng=np.random.default_rng(1))
    assert again.values == res.values and again.start_model is res.start_model
    assert again.k_fit == 5 and again.scale.equals(res.scale)


def test_unbiased_chain_gives_an_interval_around_the_fit(servo_fit):
    """Logs whose chain adds only white noise: little bias, an interval that holds the truth."""
    _, res = servo_fit
    cal = chain_bootstrap(res, _logs_of, n_boot=4, seed=0)
    tau = "servo_lag.tau"
    assert cal.health == "ok" and cal.n_used == 4 and len(cal.replicates) == 4
    assert cal.lower[tau] < 0.12 < cal.upper[tau]
    assert abs(cal.bias[tau]) < 0.05 * res.values[tau]
    assert cal.lower[tau] < cal.corrected[tau] < cal.upper[tau]
    table = cal.table()
    assert list(table.index) == list(NAMES)
    assert {"lower95", "upper95", "noise_lower95", "noise_upper95", "bias"} <= set(table.columns)


def _fake_refit(values_of):
    """A stand-in for drift.lab.fit.refit that returns prescribed values per call."""
    calls = iter(values_of)

    def fake(res, logs, rng=None):
        values, health = next(calls)
        return SimpleNamespace(values=values, health=health)
    return fake


def test_bias_correction_and_width_follow_the_formula(servo_fit, monkeypatch):
    """Replicates at z_hat + d + e: the corrected value is z_hat - d, the half width
    t(0.975, B - 1) sd(e) sqrt(1 + 1/B) (tau is log-scaled, tire_d_rear too)."""
    _, res = servo_fit
    tau_hat = res.values["servo_lag.tau"]
    e = np.array([-0.01, 0.0, 0.02, 0.03])
    d = 0.05
    reps = [({"tire_d_rear": res.values["tire_d_rear"], "servo_lag.tau": tau_hat * math.exp(d + x)},
             "ok") for x in e]
    reps.append(({"tire_d_rear": 9.9, "servo_lag.tau": 9.9}, "failed"))   # left out
    monkeypatch.setattr(calibrate, "refit", _fake_refit(reps))
    cal = chain_bootstrap(res, lambda m, b: [], n_boot=5)
    dz = d + e.mean()
    half = student_t.ppf(0.975, 3) * e.std(ddof=1) * math.sqrt(1 + 1 / 4)
    assert cal.n_used == 4 and "1 of 5 re-fits failed" in cal.health
    assert cal.corrected["servo_lag.tau"] == pytest.approx(tau_hat * math.exp(-dz), rel=1e-12)
    assert cal.lower["servo_lag.tau"] == pytest.approx(tau_hat * math.exp(-dz - half), rel=1e-12)
    assert cal.upper["servo_lag.tau"] == pytest.approx(tau_hat * math.exp(-dz + half), rel=1e-12)
    assert cal.bias["servo_lag.tau"] == pytest.approx(tau_hat * (math.exp(dz) - 1), rel=1e-12)
    assert cal.spread["tire_d_rear"] == 0.0
    # the same replicates at another level: the same centre, the t quantile of that level
    lo99, hi99 = cal.interval(0.99)
    half99 = student_t.ppf(0.995, 3) * e.std(ddof=1) * math.sqrt(1 + 1 / 4)
    assert lo99["servo_lag.tau"] == pytest.approx(tau_hat * math.exp(-dz - half99), rel=1e-12)
    assert hi99["servo_lag.tau"] == pytest.approx(tau_hat * math.exp(-dz + half99), rel=1e-12)
    assert cal.interval(0.95) == (cal.lower, cal.upper)
    with pytest.raises(ValueError, match="level"):
        cal.interval(1.0)
    # the calibrated model carries the corrected values; the fit's model is unchanged
    assert cal.model.parameters()["servo_lag.tau"] == cal.corrected["servo_lag.tau"]
    assert res.model.parameters()["servo_lag.tau"] == tau_hat


def _linear_refit(res, a, g, e):
    """A stand-in re-fit whose estimator mean is linear in z = log tau: replicate ``b`` of logs
    made from a model with ``z`` returns ``a + g z + e[b]`` (the same ``e[b]`` at every point:
    common random numbers); the simulator passes the model through as the "logs"."""
    state = {"b": 0}

    def fake(res_, logs, rng=None):
        (model,) = logs
        z = math.log(model.parameters()["servo_lag.tau"])
        b = state["b"] % len(e)
        state["b"] += 1
        return SimpleNamespace(values={"tire_d_rear": res.values["tire_d_rear"],
                                       "servo_lag.tau": math.exp(a + g * z + e[b])}, health="ok")
    return fake


@pytest.mark.parametrize("g", [0.5, 1.0, 2.0])
def test_two_points_solve_for_the_value_whose_replicates_centre_on_the_fit(servo_fit, monkeypatch, g):
    """A bias that changes with the parameter (slope g of the estimator's mean): the second point
    measures g from paired replicates, the centre solves mu(z) = z_hat, the width is divided by g
    (the one-point calibration, which assumes g = 1, misses the truth when g != 1)."""
    _, res = servo_fit
    z_hat = math.log(res.values["servo_lag.tau"])
    z_true = z_hat - 0.04                       # the truth: mu(z_true) = z_hat on average
    e = np.array([-0.004, 0.001, 0.003, 0.0])
    a = z_hat - g * z_true - e.mean()           # mu(z) = a + g z + mean(e)
    monkeypatch.setattr(calibrate, "refit", _linear_refit(res, a, g, e))
    cal = chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=2)
    tau = "servo_lag.tau"
    assert cal.points == 2 and cal.health == "ok" and len(cal.replicates) == 8
    assert list(cal.replicates["point"]) == [1] * 4 + [2] * 4
    assert cal.slope[tau] == pytest.approx(g, rel=1e-9)
    assert cal.slope["tire_d_rear"] == 1.0      # no bias, no second point to learn from
    assert math.log(cal.corrected[tau]) == pytest.approx(z_true, abs=1e-12)
    half = student_t.ppf(0.975, 3) * e.std(ddof=1) * math.sqrt(1 + 1 / 4) / g
    assert math.log(cal.lower[tau]) == pytest.approx(z_true - half, abs=1e-12)
    assert math.log(cal.upper[tau]) == pytest.approx(z_true + half, abs=1e-12)
    one = chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=1)
    assert one.slope[tau] == 1.0
    contains = math.log(one.lower[tau]) <= z_true <= math.log(one.upper[tau])
    assert contains == (g == 1.0)


def test_two_points_fall_back_to_a_constant_bias(servo_fit, monkeypatch):
    """A slope that is not positive, or too uncertain, is not used (slope 1, said in health);
    a steep or flat one is bounded by SLOPE_RANGE."""
    _, res = servo_fit
    tau = "servo_lag.tau"
    z_hat = math.log(res.values["servo_lag.tau"])
    e = np.array([-0.004, 0.001, 0.003, 0.0])
    monkeypatch.setattr(calibrate, "refit", _linear_refit(res, 0.04 + 1.5 * z_hat, -0.5, e))
    cal = chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=2)
    assert cal.slope[tau] == 1.0 and "not increasing between the two points" in cal.health
    monkeypatch.setattr(calibrate, "refit", _linear_refit(res, 0.04 + 0.9 * z_hat, 0.1, e))
    cal = chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=2)
    assert cal.slope[tau] == calibrate.SLOPE_RANGE[0]
    # noise that does not cancel between the points: the slope's error is too large
    noisy = iter(np.r_[e, 10 * np.array([0.03, -0.02, 0.01, -0.03])])

    def fake(res_, logs, rng=None):
        (model,) = logs
        z = math.log(model.parameters()[tau])
        return SimpleNamespace(values={"tire_d_rear": res.values["tire_d_rear"],
                                       tau: math.exp(z + 0.04 + next(noisy))}, health="ok")
    monkeypatch.setattr(calibrate, "refit", fake)
    cal = chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=2)
    assert cal.slope[tau] == 1.0
    with pytest.raises(ValueError, match="points must be 1 or 2"):
        chain_bootstrap(res, lambda m, b: [m], n_boot=4, points=3)


def test_corrected_values_stay_within_the_bounds(servo_fit, monkeypatch):
    _, res = servo_fit
    upper = res.start_model.parameter_specs()["servo_lag.tau"].upper
    tau_hat = res.values["servo_lag.tau"]
    # replicates far below the fit: the correction would push tau above its upper bound
    reps = [({"tire_d_rear": res.values["tire_d_rear"], "servo_lag.tau": tau_hat * f}, "ok")
            for f in (1e-3, 1.1e-3, 0.9e-3)]
    monkeypatch.setattr(calibrate, "refit", _fake_refit(reps))
    cal = chain_bootstrap(res, lambda m, b: [], n_boot=3)
    assert cal.corrected["servo_lag.tau"] == pytest.approx(upper, rel=1e-12)
    assert cal.upper["servo_lag.tau"] == pytest.approx(upper, rel=1e-12)
    assert "clipped to its bound: servo_lag.tau" in cal.health


def test_calibrate_adopted_takes_the_adopted_fit(servo_fit, monkeypatch):
    _, res = servo_fit
    assert calibrate_adopted(SimpleNamespace(adopted=None, fits={}), _logs_of) is None
    values = dict(res.values)
    monkeypatch.setattr(calibrate, "refit", _fake_refit([(values, "ok")] * 3))
    ranking = SimpleNamespace(adopted="servo_lag", fits={"servo_lag": res})
    cal, interval = calibrate_adopted(ranking, lambda m, b: [], n_boot=3, intervals=False)
    assert interval is None
    assert cal.fit is res and cal.corrected == pytest.approx(res.values, rel=1e-12)


def test_bad_input(servo_fit, monkeypatch):
    _, res = servo_fit
    with pytest.raises(ValueError, match="n_boot"):
        chain_bootstrap(res, _logs_of, n_boot=2)
    with pytest.raises(ValueError, match="level"):
        chain_bootstrap(res, _logs_of, n_boot=3, level=1.5)
    failed = [({"tire_d_rear": 1.0, "servo_lag.tau": 1.0}, "failed")] * 3
    monkeypatch.setattr(calibrate, "refit", _fake_refit(failed))
    with pytest.raises(ValueError, match="only 0 of 3 bootstrap re-fits succeeded"):
        chain_bootstrap(res, lambda m, b: [], n_boot=3)
    with pytest.raises(ValueError, match="no log"):
        Chain(mixes=())
    with pytest.raises(ValueError, match="unknown sensor noise level"):
        Chain(mixes=("standard",), sensor="medium")


def test_chain_of_generated_data_makes_fresh_logs_the_same_way():
    g = hidden_effect_dataset({"latency": {"delay": 0.08}}, seed=4, noise=HIGH, n_train=2,
                              n_heldout=1, duration_s=3.0)
    chain = Chain.of_generated(g)
    assert chain.mixes == tuple(g.truth["mixes"]["train"]) and chain.seed == 4
    assert chain.sensor == HIGH and chain.duration_s == 3.0
    a = chain.simulate(g.oracle_model, 0)
    assert len(a) == 2 and [len(x) for x in a] == [len(x) for x in g.train]
    assert list(a[0].columns) == list(g.train[0].columns)
    pd.testing.assert_frame_equal(a[1], chain.simulate(g.oracle_model, 0)[1])   # deterministic
    assert not np.allclose(a[0]["vx"], g.train[0]["vx"])          # not the training log again
    assert not np.allclose(a[0]["vx"], chain.simulate(g.oracle_model, 1)[0]["vx"])
    assert chain.same_drive and chain.indices == (0, 1)


def test_same_drive_keeps_the_driver_draws_and_renews_the_car_streams():
    g = hidden_effect_dataset({}, seed=2, n_train=1, n_heldout=0, duration_s=4.0)
    original = g.truth["logs"][0]["schedule"]
    kw = {"seed": 2, "duration_s": 4.0}
    (raw_same, _, same), = drive_logs(g.oracle_model, ["standard"], seed_indices=[777],
                                      driver_indices=[0], **kw)
    (_, _, new), = drive_logs(g.oracle_model, ["standard"], seed_indices=[777], **kw)
    assert same == original and new != original
    assert not raw_same.table.equals(g.raw[0].table)        # new sensor noise
    with pytest.raises(ValueError, match="driver_indices has 2 entries for 1 logs"):
        drive_logs(g.oracle_model, ["standard"], driver_indices=[0, 1], **kw)
    with pytest.raises(ValueError, match="Chain.indices has 1 entries for 2 logs"):
        Chain(mixes=("standard", "standard"), indices=(0,))
