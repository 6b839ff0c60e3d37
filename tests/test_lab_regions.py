"""Error by operating region, heat maps and worst segments, on synthetic errors placed by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from drift.lab.compare import STATES, LabDataError
from drift.lab.regions import (error_by_region, heatmap_figure, operating_variables,
                               region_heatmap, segments_figure, worst_segments)

R = 0.0233  # DART wheel radius (m)


def driving(T=400, episodes=2, seed=0):
    rng = np.random.default_rng(seed)
    parts = []
    for ep in range(episodes):
        thr = np.clip(np.repeat(rng.uniform(0, 1, T // 20 + 1), 20)[:T], 0, 1)
        steer = np.clip(np.cumsum(rng.normal(0, 0.05, T)), -1, 1)
        vx = 0.5 + 2.0 * thr + 0.05 * rng.normal(size=T)
        vy = 0.3 * steer * vx
        r = 2.0 * steer
        omega = vx * (1 + 0.5 * thr ** 4) / R  # wheels spin up at high throttle
        parts.append(pd.DataFrame({"t": 0.05 * np.arange(T), "episode": ep, "vx": vx, "vy": vy,
                                   "r": r, "omega": omega, "delta_cmd": steer, "throttle_cmd": thr}))
    return pd.concat(parts, ignore_index=True)


def test_operating_variables_follow_their_definitions():
    d = driving()
    ops = operating_variables(d)
    np.testing.assert_allclose(ops.beta, np.degrees(np.arctan2(d.vy, d.vx)))
    np.testing.assert_allclose(ops.speed, np.hypot(d.vx, d.vy))
    np.testing.assert_allclose(ops.slip, (d.omega * R - d.vx) / np.maximum(d.vx.abs(), 0.2))
    np.testing.assert_allclose(ops.slip, 0.5 * d.throttle_cmd ** 4, atol=1e-12)
    assert list(ops.columns) == ["beta", "vx", "speed", "steering", "throttle", "slip", "yaw_rate"]


def test_an_error_only_at_high_throttle_shows_in_that_bin():
    d = driving()
    p = d[list(STATES)].copy()
    high = d.throttle_cmd > 0.7
    p.loc[high, "vx"] += 0.3  # the model is wrong only above 0.7 throttle
    t = error_by_region(d, p, ["throttle"], bins={"throttle": [0.0, 0.7, 1.0]},
                        rng=np.random.default_rng(0))
    vx = t[t.state == "vx"].set_index("bin")
    assert vx.loc["[0, 0.7)", "rmse"] == 0.0
    assert vx.loc["[0.7, 1]", "rmse"] == pytest.approx(0.3)
    assert vx.loc["[0.7, 1]", "count"] == high.sum()
    assert vx.loc["[0.7, 1]", ["ci_lo", "ci_hi"]].to_numpy() == pytest.approx([0.3, 0.3])
    assert (t[t.state == "vy"].rmse == 0).all()
    # quantile bins: the top throttle bin carries the error
    q = error_by_region(d, p, ["throttle"], bins=4, rng=np.random.default_rng(0))
    qv = q[q.state == "vx"]
    assert qv.rmse.idxmax() == qv.index[-1]


def test_bootstrap_is_seeded_and_wider_for_fewer_rows():
    d = driving(seed=1)
    rng = np.random.default_rng(5)
    p = d[list(STATES)] + 0.1 * rng.normal(size=(len(d), 4))
    a = error_by_region(d, p, ["speed"], rng=np.random.default_rng(3))
    b = error_by_region(d, p, ["speed"], rng=np.random.default_rng(3))
    pd.testing.assert_frame_equal(a, b)
    small = error_by_region(d.iloc[:200], p.iloc[:200], ["speed"], bins=1, rng=np.random.default_rng(3))
    big = error_by_region(d, p, ["speed"], bins=1, rng=np.random.default_rng(3))
    assert np.all((small.ci_hi - small.ci_lo).to_numpy() > (big.ci_hi - big.ci_lo).to_numpy())
    assert np.all((big.ci_lo <= big.rmse) & (big.rmse <= big.ci_hi))


def test_heatmap_puts_the_error_in_its_cell():
    d = driving()
    p = d[list(STATES)].copy()
    ops = operating_variables(d)
    cell = (ops.slip > 0.2) & (ops.throttle > 0.85)
    p.loc[cell, "omega"] += 10.0
    rmse, count = region_heatmap(d, p, "slip", "throttle", "omega", bins=([0, 0.2, 0.6], [0, 0.85, 1]))
    assert count.to_numpy().sum() == len(d)
    assert rmse.iat[1, 1] == pytest.approx(10.0) and np.nansum(rmse.to_numpy()) == pytest.approx(10.0)
    fig = heatmap_figure(rmse, count, "omega")
    assert fig.axes


def test_worst_segments_find_the_burst():
    d = driving()
    p = d[list(STATES)] + 0.01
    burst = (d.episode == 1) & (d.t >= 5.0) & (d.t < 6.0)
    p.loc[burst, "vy"] += 1.0
    w = worst_segments(d, p, window=20, n=3)
    first = w.iloc[0]
    assert first.episode == 1 and first.t_start == pytest.approx(5.0) and first.t_end == pytest.approx(5.95)
    assert first.rmse_vy == pytest.approx(1.01) and first.score > w.score.iloc[1]
    spans = sorted(zip(w.row_start, w.row_end))
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:]))  # no overlap
    assert isinstance(first.region, str) and "(p" in first.region
    fig = segments_figure(d, {"model": p}, w)
    assert len(fig.axes) == 4 * 3


def test_regions_reject_bad_input():
    d = driving(T=50, episodes=1)
    p = d[list(STATES)].copy()
    with pytest.raises(LabDataError, match="unknown operating variable"):
        error_by_region(d, p, ["tyre_temp"], rng=np.random.default_rng(0))
    with pytest.raises(LabDataError, match="no window of 60"):
        worst_segments(d, p, window=60)
    with pytest.raises(LabDataError, match="increasing"):
        error_by_region(d, p, ["speed"], bins={"speed": [1.0, 0.5]}, rng=np.random.default_rng(0))
    with pytest.raises(LabDataError, match="rng"):
        error_by_region(d, p, ["speed"], rng=0)
