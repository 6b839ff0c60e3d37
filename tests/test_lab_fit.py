"""Fitting (drift.lab.fit), ranking plumbing (drift.lab.rank) and signatures (drift.lab.identify) on
small simulated logs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from lab_helpers import simulated_log

from drift.lab.fit import FitResult, Transform, _window_sandwich, fit
from drift.lab.identify import separating_manoeuvre, signatures
from drift.lab.rank import REFERENCE, adopt, combine, rank_effects
from drift.vehicle import Effect, Param, sigma_s

NOISE = {"vx": 0.01, "vy": 0.01, "r": 0.02, "omega": 0.5}


def _log(model, T, rng, episode=0, noise=NOISE):
    return simulated_log(model, T, rng, episode, noise)


@pytest.fixture(scope="module")
def servo_data():
    truth = sigma_s().with_effect("servo_lag", tau=0.12)
    rng = np.random.default_rng(11)
    return truth, [_log(truth, 300, rng, i) for i in range(3)], [_log(truth, 300, rng, 9)]


def test_fit_recovers_servo_tau_and_leaves_input_unchanged(servo_data):
    truth, train, _ = servo_data
    start = sigma_s().with_effect("servo_lag")          # tau = 0.1 at the start
    before = start.parameters()
    res = fit(start, train, ("tire_d_rear", "servo_lag.tau"), rng=np.random.default_rng(0))
    assert isinstance(res, FitResult)
    assert start.parameters() == before, "the input model must not change"
    assert res.model is not start and res.model.parameters()["servo_lag.tau"] == res.values["servo_lag.tau"]
    tau, lo, hi = res.values["servo_lag.tau"], res.lower["servo_lag.tau"], res.upper["servo_lag.tau"]
    assert abs(tau - 0.12) < 0.05 * 0.12 and lo < 0.12 < hi
    assert res.values["tire_d_rear"] == pytest.approx(0.855, rel=0.05)
    assert res.health in ("ok", "at_bound") and res.cost < res.start_cost
    assert res.n_params == 2 and res.n_samples == res.n_windows * res.k_fit * 4
    assert np.isfinite(res.bic()) and np.isfinite(res.aicc())
    table = res.table()
    assert list(table.index) == ["tire_d_rear", "servo_lag.tau"]


def test_failed_fit_is_flagged(servo_data):
    _, train, _ = servo_data
    # one iteration from a start far off, inside narrow bounds that exclude the truth
    res = fit(sigma_s().with_effect("servo_lag", tau=0.5), train, ("servo_lag.tau",),
              bounds={"servo_lag.tau": (0.4, 0.6)}, max_nfev=3, n_starts=1)
    assert res.health in ("at_bound", "failed")
    assert any("bound" in f or "above" in f for f in res.flags)


def test_transform_round_trip_and_bounds():
    model = sigma_s().with_effect("latency")
    tf = Transform.build(model, ("tire_d_rear", "latency.delay"), {"latency.delay": (0.0, 0.2)})
    theta = np.array([0.7, 0.03])
    assert np.allclose(tf.to_theta(tf.to_z(theta)), theta)
    assert tf.log.tolist() == [True, False]
    assert tf.upper[1] == 0.2
    with pytest.raises(KeyError, match="unknown parameter"):
        Transform.build(model, ("servo_lag.tau",))
    with pytest.raises(ValueError, match="bounds"):
        Transform.build(model, ("latency.delay",), {"latency.delay": (0.3, 0.2)})


def test_sandwich_equals_gauss_newton_for_independent_windows():
    """One residual per window: the sandwich is the heteroscedasticity-robust form; with equal
    residual magnitudes it equals s^2 (J^T J)^-1 up to the factor n/(n-p)."""
    rng = np.random.default_rng(0)
    J = rng.standard_normal((400, 2))
    r = np.where(rng.random(400) < 0.5, -1.0, 1.0) * 0.3
    cov = _window_sandwich(J, r, 400)
    gn = 0.09 * np.linalg.inv(J.T @ J)
    assert np.allclose(cov, gn, rtol=0.35)


def test_fit_bad_input(servo_data):
    _, train, _ = servo_data
    with pytest.raises(KeyError, match="unknown parameter"):
        fit(sigma_s(), train, ("servo_lag.tau",))
    with pytest.raises(ValueError, match="no training window"):
        fit(sigma_s(), [train[0].iloc[:15]], ("tire_d_rear",))
    with pytest.raises(ValueError, match="k_fit"):
        fit(sigma_s(), train, ("tire_d_rear",), k_fit=0)


def test_rank_two_candidates_and_adopt(servo_data):
    truth, train, held = servo_data
    nominal = sigma_s()
    r = rank_effects(nominal, train, held, ["servo_lag", "friction_change"],
                     fit_params=("tire_d_rear",), n_boot=100)
    assert r.adopted == "servo_lag", r.verdict
    row = r.table.set_index("effect").loc["servo_lag"]
    assert row["rank"] == 1 and row["error_drop"] > 0.5 and row["delta_bic"] < 0
    assert row["rank_first_freq"] > 0.9
    assert set(r.table["effect"]) >= {"servo_lag", "friction_change", REFERENCE}
    new = adopt(nominal, r)
    assert new.has_effect("servo_lag") and not nominal.has_effect("servo_lag")
    with pytest.raises(ValueError, match="another model"):
        adopt(new, r)
    with pytest.raises(ValueError, match="already in the model"):
        rank_effects(new, train, held, ["servo_lag"])


class _BrakeDrag(Effect):
    """User effect: a speed-proportional drag on the wheel, T = c omega."""

    name = "wheel_drag"
    params = (Param("c", "N m s", 1e-4, 1e-7, 1e-2, "wheel drag coefficient"),)

    def resistance(self, v, q, B):
        return 0.0, 0.0, v.c * q.x.omega


def test_user_effect_is_ranked_like_the_library_ones():
    rng = np.random.default_rng(3)
    truth = sigma_s().with_effect(_BrakeDrag(), c=3e-4)
    train = [_log(truth, 300, rng, i) for i in range(2)]
    held = [_log(truth, 300, rng, 5)]
    r = rank_effects(sigma_s(), train, held, [_BrakeDrag(), "friction_change"],
                     fit_params=("motor_force",), n_boot=50)
    assert r.adopted == "wheel_drag", r.verdict
    c = r.fits["wheel_drag"].values["wheel_drag.c"]
    assert c == pytest.approx(3e-4, rel=0.15)


def test_signatures_flag_absorbed_and_similar_effects(servo_data):
    _, train, _ = servo_data
    sig = signatures(sigma_s(), train[:1], ["servo_lag", "latency", "friction_change"],
                     base_params=("tire_d_front", "tire_d_rear", "tire_d_long"))
    tab = sig.table.set_index("effect")
    # scaling every peak friction is exactly what re-fitting the three peaks does
    assert tab.loc["friction_change", "identifiable[friction_change.mu_scale]"] < 0.05
    assert tab.loc["servo_lag", "identifiable"] > 0.3
    assert sig.similarity.loc["servo_lag", "latency"] == sig.similarity.loc["latency", "servo_lag"]
    assert "steering steps" in separating_manoeuvre("servo_lag", "latency")


def test_combine_renumbers_episodes():
    a = pd.DataFrame({"episode": [0, 0, 1], "x": [1, 2, 3]})
    b = pd.DataFrame({"episode": [0, 0], "x": [4, 5]})
    out = combine([a, b])
    assert out["episode"].tolist() == [0, 0, 1, 2, 2]


class _NeverValid(Effect):
    """User effect whose cross-check rejects every value (a start the lab can never use)."""

    name = "never_valid"
    params = (Param("k", "-", 1.0, 0.1, 10.0, "a gain"),)

    def check(self, v, params):
        raise ValueError("never_valid: rejected")


def test_an_invalid_default_start_moves_to_a_valid_one_or_is_skipped(servo_data):
    from drift.lab.fit import feasible_start
    from drift.vehicle import get_effect

    lt = get_effect("load_transfer")
    grippy = sigma_s().with_parameters({"tire_d_front": 2.2, "tire_d_rear": 2.2})
    with pytest.raises(ValueError, match="too high"):        # the defaults are invalid here
        grippy.with_effect(lt)
    m, note = feasible_start(grippy, lt)
    h = m.parameters()["load_transfer.cog_height"]
    assert 0.0 < h < lt.params[0].default and "started at cog_height=" in note
    same, none = feasible_start(sigma_s(), lt)               # valid defaults: used as they are
    assert none == "" and same.parameters()["load_transfer.cog_height"] == lt.params[0].default
    with pytest.raises(ValueError, match="never_valid"):
        feasible_start(sigma_s(), _NeverValid())
    # in a ranking: the moved start is flagged, the impossible candidate skipped and named
    _, train, held = servo_data
    r = rank_effects(grippy, train[:1], held, ["load_transfer", _NeverValid()],
                     fit_params=("tire_d_rear",), n_boot=20)
    assert "never_valid" in r.skipped and "never_valid" not in set(r.table["effect"])
    assert "skipped (no valid start)" in r.verdict
    flags = r.table.set_index("effect").loc["load_transfer", "flags"]
    try:                                                     # the re-fitted base decides
        r.fits[REFERENCE].model.with_effect(lt)
        moved = False
    except ValueError:
        moved = True
    assert ("started at cog_height=" in flags) == moved, (moved, flags)
