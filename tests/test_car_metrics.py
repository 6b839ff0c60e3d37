"""Counter-steering measurement (drift.studies.car_metrics) on sequences with a known answer."""

import numpy as np
import pytest

from drift.studies.car_metrics import counter_steer, counter_steer_table


def test_one_interval_of_counter_steer_against_a_right_hand_drift():
    # r_ss < 0 (clockwise drift): into the turn is steering < 0, counter-steering is > 0
    d = np.full(60, -0.4)
    d[14:30] = 0.3                        # 0.70 s .. 1.45 s
    c = counter_steer(d, turn_sign=-1.0)
    assert c.seconds == pytest.approx(16 * 0.05)
    assert (c.first, c.last) == pytest.approx((0.70, 1.45))
    assert c.intervals == 1 and c.longest == pytest.approx(0.8)


def test_chatter_counts_as_many_short_intervals_and_the_threshold_ignores_hovering():
    d = np.full(40, -0.5)
    d[[5, 9, 13]] = 0.2                  # three one-step blips
    d[20:30] = 0.03                      # below the 0.05 threshold: not counter-steering
    c = counter_steer(d, turn_sign=-2.9)
    assert c.intervals == 3 and c.longest == pytest.approx(0.05)
    assert c.seconds == pytest.approx(0.15)


def test_sign_convention_flips_with_the_turn_and_window_restricts():
    d = np.full(20, 0.5)                  # steering > 0 everywhere
    assert counter_steer(d, turn_sign=+1.0).seconds == 0.0          # into a left-hand drift
    assert np.isnan(counter_steer(d, turn_sign=+1.0).first)
    assert counter_steer(d, turn_sign=-1.0).seconds == pytest.approx(1.0)
    assert counter_steer(d, turn_sign=-1.0, window=(0.5, 0.75)).seconds == pytest.approx(0.25)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="NaN"):
        counter_steer([0.1, np.nan], -1.0)
    with pytest.raises(ValueError, match="empty"):
        counter_steer([], -1.0)
    with pytest.raises(ValueError, match="turn_sign"):
        counter_steer([0.1], 0.0)


def test_table_has_one_row_per_episode():
    class Ep:
        def __init__(self, u):
            self.u = np.asarray(u, float).reshape(-1, 1)

    t = counter_steer_table({"a": [Ep([0.2, -0.2]), Ep([-0.2, -0.2])], "b": [Ep([0.3, 0.3])]}, -1.0)
    assert list(t["group"]) == ["a", "a", "b"]
    assert list(t["seconds"]) == pytest.approx([0.05, 0.0, 0.1])


def test_summary_per_group():
    from drift.studies.car_metrics import counter_steer_summary

    class Ep:
        def __init__(self, u):
            self.u = np.asarray(u, float).reshape(-1, 1)

    s = counter_steer_summary({"a": [Ep([0.2, 0.2, -0.2, 0.2]), Ep([-0.2] * 4)]}, -1.0).iloc[0]
    assert s["episodes"] == 2 and s["episodes_with_counter_steer"] == 1
    assert s["counter_steer_s_mean"] == pytest.approx(0.075)
    assert s["intervals_mean"] == pytest.approx(1.0) and s["longest_interval_s_mean"] == pytest.approx(0.05)


def test_drift_phases_detects_each_phase_and_its_absence():
    from drift.studies.car_metrics import drift_phases

    H = 60                                   # 3 s at 20 Hz; the drift turns clockwise (r < 0)
    paper = np.r_[np.full(8, -0.8), np.full(6, 0.4), np.full(H - 14, -0.37)]
    p = drift_phases(paper, -1.0)
    assert p.turn_in and p.counter_steer and p.constant and p.all
    no_counter = np.r_[np.full(8, -0.8), np.full(H - 8, -0.37)]
    assert not drift_phases(no_counter, -1.0).counter_steer
    long_counter = np.r_[np.full(8, -0.8), np.full(25, 0.4), np.full(H - 33, -0.37)]
    assert not drift_phases(long_counter, -1.0).counter_steer      # 1.25 s is not brief
    wrong_way_first = np.r_[np.full(8, 0.8), np.full(6, -0.8), np.full(H - 14, -0.37)]
    assert not drift_phases(wrong_way_first, -1.0).turn_in
    chatter = paper.copy()
    chatter[-20:] = np.where(np.arange(20) % 2, 1.0, -1.0)        # bang-bang in the last second
    q = drift_phases(chatter, -1.0)
    assert not q.constant and not q.all and q.final_std > 0.9
    # the same sequence mirrored is the same description of an anticlockwise drift
    assert drift_phases(-paper, 1.0).all
