"""Vehicle-engineering analyses on synthetic signals with known radius, rise time and overshoot."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.compare import STATES, LabDataError
from drift.lab.engineering import (engineering_comparison, engineering_figure, lateral_acceleration,
                                   rerun_table, sideslip_vs_lateral_acc, steady_circles, step_steer,
                                   yaw_rate_gain)

DT = 0.05


def table(vx, vy, r, steer, thr, episode=0):
    T = len(vx)
    return pd.DataFrame({"t": DT * np.arange(T), "episode": episode, "vx": vx, "vy": vy, "r": r,
                         "omega": np.asarray(vx) / 0.0233, "delta_cmd": steer, "throttle_cmd": thr})


def plateaus(levels, hold=60, ramp=20):
    """Piecewise constant with linear ramps between the levels."""
    out = [np.full(hold, levels[0])]
    for a, b in zip(levels, levels[1:]):
        out += [np.linspace(a, b, ramp + 2)[1:-1], np.full(hold, b)]
    return np.concatenate(out)


def test_steady_circles_give_radius_speed_and_sideslip():
    vx, vy, r = plateaus([1.0, 2.0, 1.5]), plateaus([0.0, -0.2, 0.3]), plateaus([1.0, 2.5, -1.0])
    steer, thr = plateaus([0.3, 0.6, -0.4]), plateaus([0.2, 0.4, 0.3])
    d = table(vx, vy, r, steer, thr)
    c = steady_circles(d)
    assert len(c) == 3
    np.testing.assert_allclose(c.radius, [1.0, np.hypot(2.0, 0.2) / 2.5, np.hypot(1.5, 0.3) / 1.0],
                               rtol=1e-9)
    np.testing.assert_allclose(c.beta, np.degrees(np.arctan2([0.0, -0.2, 0.3], [1.0, 2.0, 1.5])))
    np.testing.assert_allclose(c.delta_cmd, [0.3, 0.6, -0.4])
    # the same rows evaluated on another table
    again = steady_circles(d.assign(r=2 * d.r), segments=c)
    np.testing.assert_allclose(again.radius, c.radius / 2)


def first_order(tau, K, T=200, t_step=2.0, d0=0.0, d1=0.5):
    t = DT * np.arange(T)
    steer = np.where(t >= t_step, d1, d0)
    r = K * d0 + K * (d1 - d0) * np.where(t >= t_step, 1 - np.exp(-(t - t_step) / tau), 0.0)
    return table(np.full(T, 1.5), np.zeros(T), r, steer, np.full(T, 0.3))


def test_step_steer_of_a_first_order_lag():
    tau, K = 0.2, 4.0
    s = step_steer(first_order(tau, K), hold_s=2.0)
    assert len(s) == 1
    row = s.iloc[0]
    assert row.t_step == pytest.approx(2.0)
    assert row.gain == pytest.approx(K, rel=1e-3)
    assert row.rise_time == pytest.approx(tau * np.log(9), abs=0.02)  # 0.439 s
    assert row.t10 == pytest.approx(tau * np.log(1 / 0.9), abs=0.01)
    assert row.overshoot_pct < 0.1  # r_final is the mean of the last quarter, a hair below the end


def test_step_steer_overshoot_of_an_underdamped_response():
    zeta, wn, T, ts = 0.3, 8.0, 200, 2.0
    t = DT * np.arange(T)
    tt = np.maximum(t - ts, 0.0)
    wd = wn * np.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * tt))
    d = table(np.full(T, 2.0), np.zeros(T), -3.0 * y, np.where(t >= ts, -0.6, 0.0), np.full(T, 0.5))
    row = step_steer(d, hold_s=2.0).iloc[0]
    expected = 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2))  # 37.2 %
    assert row.overshoot_pct == pytest.approx(expected, abs=3.0)
    assert row.gain == pytest.approx(5.0, rel=0.01)  # -3 rad/s for a -0.6 step


def test_small_or_unheld_steps_are_not_steps():
    d = first_order(0.2, 4.0, d1=0.1)  # a 0.1 jump is under min_step
    assert len(step_steer(d, hold_s=1.0)) == 0
    wobbly = first_order(0.2, 4.0)
    wobbly.loc[50:, "delta_cmd"] += 0.1 * np.sin(np.arange(len(wobbly) - 50))  # not held
    assert len(step_steer(wobbly, hold_s=1.0)) == 0
    with pytest.raises(LabDataError, match="hold_s"):
        step_steer(d, hold_s=0.1)


def test_yaw_rate_gain_follows_speed():
    rng = np.random.default_rng(0)
    T = 4000
    v = rng.uniform(0.5, 3.0, T)
    steer = rng.choice([-1, 1], T) * rng.uniform(0.2, 1.0, T)
    d = table(v, np.zeros(T), 2.0 * v * steer, steer, np.full(T, 0.4))
    g = yaw_rate_gain(d, speed_edges=[0.5, 1.0, 2.0, 3.0])
    assert set(g.side) == {"left", "right"} and len(g) == 6
    np.testing.assert_allclose(g["median"], 2.0 * g["mid"], rtol=0.05)


def test_lateral_acceleration_and_sideslip():
    T = 100
    t = DT * np.arange(T)
    d = table(np.full(T, 2.0), 0.1 * t, np.full(T, 1.5), np.full(T, 0.3), np.full(T, 0.3))
    np.testing.assert_allclose(lateral_acceleration(d), 2.0 * 1.5 + 0.1)
    s = sideslip_vs_lateral_acc(d, ay_edges=[2.0, 4.0])
    assert s["count"].iloc[0] == T
    assert s["median"].iloc[0] == pytest.approx(np.degrees(np.median(np.arctan2(0.1 * t, 2.0))))


def test_comparison_of_a_log_with_itself_shows_no_gap():
    vx, vy, r = plateaus([1.0, 2.0]), plateaus([0.0, -0.2]), plateaus([1.0, 2.5])
    d = table(vx, vy, r, plateaus([0.3, 0.6]), plateaus([0.2, 0.4]))
    res = engineering_comparison(d, d[list(STATES)])
    for key, df in res.items():
        log = df[df.source == "log"].drop(columns="source").reset_index(drop=True)
        mod = df[df.source == "model"].drop(columns="source").reset_index(drop=True)
        pd.testing.assert_frame_equal(log, mod, obj=key)
    assert len(res["steady_circles"]) == 4
    fig = engineering_figure(res)
    assert len(fig.axes) == 4
    with pytest.raises(LabDataError, match="different index"):
        rerun_table(d, d[list(STATES)].iloc[1:])
    with pytest.raises(LabDataError, match="unknown analysis"):
        engineering_comparison(d, d[list(STATES)], tyre={})
