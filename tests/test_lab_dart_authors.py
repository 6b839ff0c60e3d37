"""The DART authors' published model as a baseline (``drift.lab.dart_authors``): its pieces
against their published formulas' values, its behaviour, the prediction contract, the re-fit."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab import dart_authors as da
from drift.lab.baselines import persistence
from drift.lab.compare import compare


def test_the_steering_map_gives_the_authors_angles():
    # their map: +0.320 rad at +1, -0.403 rad at -1 (asymmetric), -0.014 rad at 0
    assert da.steering_angle(1.0) == pytest.approx(0.3202, abs=5e-4)
    assert da.steering_angle(-1.0) == pytest.approx(-0.4026, abs=5e-4)
    assert da.steering_angle(0.0) == pytest.approx(-0.0141, abs=5e-4)


def test_the_motor_has_a_dead_zone_and_friction_stops_the_car():
    assert abs(da.longitudinal_force(0.0, 0.10, 0.0)) < 1e-3            # below the dead zone
    f = da.longitudinal_force(1.0, 1.0, 0.0)
    motor = (da.PARAMS["a_m"] - da.PARAMS["b_m"]) * (1 + da.PARAMS["c_m"])
    friction = da.PARAMS["a_f"] * np.tanh(da.PARAMS["b_f"]) + da.PARAMS["c_f"] + da.PARAMS["d_f"]
    steering = -(0.5 + 0.5 * np.tanh(20 * 0.7)) * (da.PARAMS["e_stfr"] + 0.5 * da.PARAMS["d_stfr"]) \
        * da.PARAMS["a_stfr"]                                           # at zero steering angle
    assert f == pytest.approx(motor - friction + steering, rel=1e-6)
    assert da.longitudinal_force(1.0, 0.0, 0.0) < 0                    # coasting decelerates


def test_a_left_command_turns_left_and_a_straight_one_goes_straight():
    def run(steer):
        vx, vy, r = 1.0, 0.0, 0.0
        for _ in range(300):
            a, b, c = da.derivatives(vx, vy, r, 0.5, steer)
            vx, vy, r = vx + 0.01 * a, vy + 0.01 * b, r + 0.01 * c
        return vx, vy, r
    vx, _, r = run(0.5)
    assert r > 0.5 and vx > 1.0
    assert abs(run(-da.PARAMS["c_s"])[2]) < 1e-6                       # zero angle: no yaw


def _drive(u, p=da.PARAMS):
    """(T, 3) states of the model driven by the commands ``u`` (T, 2) from 1 m/s straight: row
    i is the state at the start of row i."""
    x, a, rows = np.array([[1.0, 0.0, 0.0]]), da.actuator_states(u, p)[:1], []
    for i in range(len(u)):
        rows.append(x[0])
        x, a = da.step_row(x, a, u[i:i + 1], p)
    return np.array(rows)


def _log(T=120, seed=0, p=da.PARAMS):
    """The model's own trajectory under random held commands: its predictions must be exact."""
    rng = np.random.default_rng(seed)
    steer = np.repeat(rng.uniform(-0.6, 0.6, T // 20 + 1), 20)[:T]
    thr = np.repeat(rng.uniform(0.2, 0.6, T // 20 + 1), 20)[:T]
    x = _drive(np.c_[steer, thr], p)
    return pd.DataFrame({"t": 0.05 * np.arange(T), "episode": 0, "delta_cmd": steer,
                         "throttle_cmd": thr, "vx": x[:, 0], "vy": x[:, 1], "r": x[:, 2],
                         "omega": x[:, 0] / 0.0233})


def test_the_predictions_follow_the_contract_and_are_exact_on_the_models_own_data():
    d = _log()
    p = da.predict_dart_authors(d, (1, 5, 10, "free"))
    assert set(p) == {1, 5, 10, "free"}
    for k in (1, 5, 10):
        assert p[k].index.equals(d.index) and list(p[k].columns) == ["vx", "vy", "r", "omega"]
        assert p[k].iloc[:k].isna().all().all() and p[k]["omega"].isna().all()
        np.testing.assert_allclose(p[k][["vx", "vy", "r"]].iloc[k:], d[["vx", "vy", "r"]].iloc[k:],
                                   rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(p["free"][["vx", "vy", "r"]], d[["vx", "vy", "r"]], atol=1e-9)
    c = compare(d, {"a": p, "p": persistence(d, (1, 5, 10))}, states=("vx", "vy", "r"))
    assert (c[c.model == "a"]["rmse"] < 1e-8).all()


def test_the_refit_recovers_a_changed_parameter_and_refuses_unknown_names():
    truth = {**da.PARAMS, "a_m": 0.8 * da.PARAMS["a_m"]}
    d = _log(T=200, seed=1, p=truth)          # the commands driven by the changed model
    fitted = da.fit_dart_authors([d], ("a_m",), k=5, stride=5, max_nfev=20)
    assert fitted["a_m"] == pytest.approx(truth["a_m"], rel=0.02)
    assert fitted["_fit"]["cost"] < fitted["_fit"]["cost_start"]
    with pytest.raises(KeyError, match="unknown parameter"):
        da.fit_dart_authors([d], ("no_such",))


# --- on the logs of the floor its values were fitted on ------------------------------------------

def _registered_logs(folder: str):
    """The registered Vicon + on-board logs of ``folder``, converted (skipped without a mirror;
    never downloads)."""
    from drift.data import FetchError
    from drift.data.registry import load_registry
    from drift.realworld.calibrate import load_logs

    paths = sorted(p for p, e in load_registry().items()
                   if e.content == "vicon+onboard" and f"/{folder}/" in p)
    try:
        return load_logs(paths)
    except (FetchError, FileNotFoundError) as exc:
        pytest.skip(f"dataset mirror not available: {exc}")


def _rmse(measured, pred, k):
    return np.array([float(np.sqrt(np.nanmean((pred[k][s] - measured[s]).to_numpy() ** 2)))
                     for s in ("vx", "vy", "r")])


def test_on_the_rubbery_floor_circles_it_beats_persistence_and_its_tire_sign_is_right():
    """The authors' published values come from their fits on the rubbery floor (their tire-fit
    script names the rubbery-floor circles): on the registered rubbery-floor circles their model
    beats persistence at 10 steps in vx, vy and r (at 5 steps in vy and r, vx a tie), so the port (signs, units, the
    command conventions of the tidy logs) is right. Their tire peaks ``d_t_f``, ``d_t_r`` are
    negative because their slip angle is ``atan2(V_y, V_x)``: the force opposes the wheel's
    lateral velocity; with the signs flipped the model runs away within a second."""
    from drift.lab.rank import combine

    m = combine(list(_registered_logs("80_circles_rubbery_floor").values()))
    ours, per = da.predict_dart_authors(m, (5, 10)), persistence(m, (5, 10))
    e5, p5, e10, p10 = _rmse(m, ours, 5), _rmse(m, per, 5), _rmse(m, ours, 10), _rmse(m, per, 10)
    assert np.all(e10 < p10), (e10, p10)               # measured: 0.124 0.033 0.288 < 0.145 0.036 0.546
    assert np.all(e5[1:] < p5[1:]) and e5[0] < 1.02 * p5[0], (e5, p5)     # vx at 5 steps: a tie
    flipped = {**da.PARAMS, "d_t_f": -da.PARAMS["d_t_f"], "d_t_r": -da.PARAMS["d_t_r"]}
    bad = da.predict_dart_authors(m, (10,), flipped)
    assert np.all(_rmse(m, bad, 10) > 3 * _rmse(m, ours, 10))


def test_on_the_drift_runs_it_over_rotates_in_the_measured_direction():
    """Why it loses to persistence on the drift runs (their 10-step yaw-rate error is larger
    than the signal): not a sign or a convention, since its yaw rate follows the measured one
    (correlation > 0.8, the same sign in most rows), but an over-rotation: the drift runs are
    slow full-lock, full-throttle slides on tape and tiles (mean vx about 0.5 m/s), far from
    the rubbery-floor circles its values were fitted on, and there its yaw rate is more than
    twice the measured one on average."""
    from drift.lab.rank import combine

    m = combine(list(_registered_logs("81_drifting_tapes_and_tiles").values()))
    pred = da.predict_dart_authors(m, (10,))[10]["r"]
    ok = pred.notna()
    r, p = m["r"][ok].to_numpy(), pred[ok].to_numpy()
    assert np.corrcoef(r, p)[0, 1] > 0.8                   # measured: 0.87
    assert np.mean(np.sign(r) == np.sign(p)) > 0.75        # measured: 0.83
    assert abs(p.mean()) > 2 * abs(r.mean())               # measured: −5.3 against −2.0 rad/s
    assert _rmse(m, da.predict_dart_authors(m, (10,)), 10)[2] > 4 * _rmse(m, persistence(m, (10,)), 10)[2]
