"""The logging adapter against analytic ground truth: synthetic logs of known motion, rendered as the
DART recorder writes them, must convert back to that motion; the filter is checked against scipy."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.signal import savgol_filter

from drift.logs import (
    DART,
    FLAGS,
    ConvertOptions,
    LiveCar,
    LogFormat,
    LogFormatError,
    Policy,
    RawLog,
    convert,
    get_format,
    local_polynomial,
    read_raw,
    read_tidy,
    write_raw_csv,
    write_tidy,
)
from drift.logs.synthetic import render_dart, steady_motion, wrap_angle

DRIFT = dict(vx=0.68, vy=0.78, r=-3.7)  # the steady drift of the DART logs


def test_local_polynomial_equals_scipy_savgol_on_a_uniform_grid():
    rng = np.random.default_rng(0)
    dt, n, m, order = 0.01, 400, 10, 3
    t = 1000.0 + dt * np.arange(n)
    y = np.cumsum(rng.normal(size=(n, 2)), axis=0)
    inner = np.arange(m, n - m)
    value, deriv = local_polynomial(t, y, t[inner], (m + 0.5) * dt, order)
    for c in range(2):
        ref0 = savgol_filter(y[:, c], 2 * m + 1, order)
        ref1 = savgol_filter(y[:, c], 2 * m + 1, order, deriv=1, delta=dt)
        np.testing.assert_allclose(value[:, c], ref0[inner], rtol=0, atol=1e-9)
        np.testing.assert_allclose(deriv[:, c], ref1[inner], rtol=1e-9, atol=1e-7)


def test_local_polynomial_is_exact_for_a_cubic_on_irregular_times():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 2.0, 300))
    coef = np.array([0.3, -1.2, 0.7, 2.0])  # c0 + c1 t + c2 t^2 + c3 t^3
    y = np.polynomial.polynomial.polyval(t, coef)[:, None]
    tau = np.linspace(0.3, 1.7, 50)
    value, deriv = local_polynomial(t, y, tau, 0.1, 3)
    np.testing.assert_allclose(value[:, 0], np.polynomial.polynomial.polyval(tau, coef), atol=1e-10)
    dcoef = np.polynomial.polynomial.polyder(coef)
    np.testing.assert_allclose(deriv[:, 0], np.polynomial.polynomial.polyval(tau, dcoef), atol=1e-8)


def test_local_polynomial_refuses_a_window_with_too_few_samples():
    t = np.array([0.0, 0.01, 0.02, 0.5, 0.51, 0.52])
    with pytest.raises(ValueError, match="only 0 samples"):
        local_polynomial(t, np.zeros((6, 1)), np.array([0.25]), 0.1, 2)


@pytest.mark.parametrize("jitter", [0.0, 0.0015])
def test_steady_drift_is_recovered(jitter):
    raw = steady_motion(**DRIFT, duration_s=6.0, steering=-1.0, throttle=1.0, wheel_speed=3.18,
                        rng=np.random.default_rng(2), stamp_jitter_s=jitter)
    d = convert(raw).data
    assert len(d) >= 110
    # cubic Savitzky-Golay over 0.21 s on a circle at 3.7 rad/s: truncation error ~1e-4 m/s
    np.testing.assert_allclose(d.vx, DRIFT["vx"], atol=1e-3)
    np.testing.assert_allclose(d.vy, DRIFT["vy"], atol=1e-3)
    np.testing.assert_allclose(d.r, DRIFT["r"], atol=1e-3)
    np.testing.assert_allclose(d.r_imu, DRIFT["r"], atol=1e-12)
    step = DART.wheel_speed_step
    assert np.all(np.abs(d.wheel_speed - 3.18) <= step / 2 + 1e-12)
    np.testing.assert_allclose(d.omega, d.wheel_speed / DART.wheel_radius_m, rtol=1e-15)
    assert (d.delta_cmd == -1.0).all() and (d.throttle_cmd == 1.0).all()
    assert (d["flag_mask"] == 0).all()
    np.testing.assert_allclose(np.diff(d.t), 0.05, atol=1e-12)
    assert d.dtypes[["vx", "vy", "r", "omega", "x", "y", "psi"]].eq(np.float64).all()


def _analytic_pose(raw: RawLog, tidy_t0: float, t: np.ndarray, vx, vy, r, psi0=0.3, x0=0.5, y0=-0.2,
                   frame0: float = 1.7e9):
    """CoM pose of steady_motion at pose-clock times ``tidy_t0 + t``."""
    s = tidy_t0 + t - frame0
    psi = psi0 + r * s
    x = x0 + (vx * np.sin(psi) + vy * np.cos(psi) - vx * math.sin(psi0) - vy * math.cos(psi0)) / r
    y = y0 + (vy * np.sin(psi) - vx * np.cos(psi) - vy * math.sin(psi0) + vx * math.cos(psi0)) / r
    return x, y, psi


def test_pose_is_moved_to_the_centre_of_mass_and_the_yaw_unwrapped():
    raw = steady_motion(**DRIFT, duration_s=6.0)
    # the recorded yaw is wrapped: it crosses +-pi several times in 6 s at 3.7 rad/s
    assert np.abs(np.diff(raw.table["vicon yaw"])).max() > 6.0
    tidy = convert(raw)
    d = tidy.data
    x, y, psi = _analytic_pose(raw, tidy.provenance["t0_pose_clock_s"], d.t.to_numpy(), **DRIFT)
    np.testing.assert_allclose(d.psi, psi, atol=1e-6)
    # the cubic fit over 0.21 s flattens a 0.28 m circle by ~3e-5 m
    np.testing.assert_allclose(d.x, x, atol=1e-4)
    np.testing.assert_allclose(d.y, y, atol=1e-4)
    # the Vicon point itself is 0.0245 m away: without the shift the CoM would be missed by that
    lever = math.hypot(DART.pose_point_forward_m, DART.pose_point_left_m)
    unshifted = convert(RawLog(raw.table, _with(DART, pose_point_forward_m=0.0, pose_point_left_m=0.0),
                               "no offset")).data
    miss = np.hypot(unshifted.x - x, unshifted.y - y)
    np.testing.assert_allclose(miss, lever, rtol=1e-3)
    assert np.abs(unshifted.vy - DRIFT["vy"]).max() > 0.05  # r x lever = 0.08 m/s of body velocity


def _with(fmt: LogFormat, **changes) -> LogFormat:
    return LogFormat.from_dict({**fmt.to_dict(), **changes})


def test_packets_and_clock_offset_are_recovered():
    offset = 1.7e9 - 123.456
    raw = steady_motion(**DRIFT, duration_s=5.0, clock_offset_s=offset, first_packet_s=0.057)
    n_packets = raw.table["elapsed time sensors"].replace(0.0, np.nan).dropna().nunique()
    tidy = convert(raw)
    prov = tidy.provenance
    assert prov["packets"]["count"] == n_packets == 50
    assert prov["packets"]["placeholder_rows"] == 6  # frames at 0..0.05 s come before the first packet
    # a packet arrives in the first frame after its stamp: the estimate is within half a frame
    assert abs(prov["clock"]["offset_s"] - offset) <= 0.5 / DART.pose_rate_hz + 1e-6
    np.testing.assert_allclose(prov["packets"]["median_period_s"], 0.1, atol=1e-6)


def test_held_values_are_not_samples_measurements_interpolate_commands_hold():
    """A wheel speed step and a steering step in one packet: the wheel speed ramps linearly between
    its sample times (packet stamp minus half the counting window), the steering holds."""
    n, p = 601, 60
    t = 1.7e9 + np.arange(n) / 100.0
    packet_t = 1.7e9 + 0.005 + np.arange(p) / 10.0
    ws = np.where(np.arange(p) < 30, 1.0, 2.0) * DART.wheel_speed_step * 30
    steer = np.where(np.arange(p) < 30, 0.2, -0.4)
    raw = render_dart(t, np.zeros(n), np.zeros(n), np.zeros(n), packet_t, steer, np.full(p, 0.3), ws)
    tidy = convert(raw)
    d, t0 = tidy.data, tidy.provenance["t0_pose_clock_s"]
    offset_error = tidy.provenance["clock"]["offset_s"] - 1.7e9  # render_dart's default clock offset
    assert abs(offset_error) <= 0.005
    tau = t0 + d.t.to_numpy()
    est_packet_t = packet_t + offset_error
    expect_ws = np.interp(tau, est_packet_t - 0.05, ws)
    np.testing.assert_allclose(d.wheel_speed, expect_ws, atol=1e-9)
    held = np.searchsorted(est_packet_t, tau, side="right") - 1
    np.testing.assert_array_equal(d.delta_cmd, steer[held])
    ramp = (d.wheel_speed > ws[0] + 1e-6) & (d.wheel_speed < ws[-1] - 1e-6)
    assert 1 <= ramp.sum() <= 2  # the 0.1 s between two samples holds 1-2 rows at 20 Hz


def _packet_number(table: pd.DataFrame) -> np.ndarray:
    """Packet number of each row of a steady_motion log (-1 before the first packet)."""
    clock = table["elapsed time sensors"].to_numpy()
    first = clock[clock > 0][0]
    return np.where(clock > 0, np.round((clock - first) * DART.packet_rate_hz), -1).astype(int)


def test_deadman_drop_and_packet_gap_are_flagged():
    raw = steady_motion(**DRIFT, duration_s=6.0, throttle=0.8)
    table = raw.table.copy()
    k = _packet_number(table)
    table.loc[(k >= 20) & (k < 26), "safety_value"] = 0.0  # released from packet 20 to 25
    # packets 40-43 never arrive: their rows keep holding packet 39
    in_gap = (k >= 40) & (k < 44)
    hold = np.flatnonzero(in_gap)[0] - 1
    for col in ("elapsed time sensors", "vel encoder", "W (IMU)", "steering", "throttle", "safety_value"):
        table.loc[in_gap, col] = table[col].iloc[hold]
    tidy = convert(RawLog(table, DART, "gap test"))
    d = tidy.data
    kinds = {s.kind: s for s in tidy.segments}
    assert set(kinds) == {"deadman", "packet_gap"}
    dm = kinds["deadman"]
    assert "drop while driving" in dm.note and dm.rows is not None
    rows = slice(dm.rows[0], dm.rows[1] + 1)
    assert (d.throttle_cmd.iloc[rows] == 0.0).all()
    assert (d["flag_mask"].iloc[rows] & FLAGS["deadman"]).all()
    outside = (d["flag_mask"] & FLAGS["deadman"]) == 0
    assert (d.throttle_cmd[outside] == 0.8).all()
    assert d.t.iloc[rows].min() >= dm.t_start - 1e-9 and d.t.iloc[rows].max() < dm.t_end
    gap = kinds["packet_gap"]
    assert gap.t_end - gap.t_start == pytest.approx(0.5, abs=1e-6)
    assert dm.t_end - dm.t_start == pytest.approx(0.6, abs=1e-6)
    assert (d["flag_mask"].iloc[gap.rows[0]: gap.rows[1] + 1] & FLAGS["packet_gap"]).all()
    assert ((d["flag_mask"] & FLAGS["packet_gap"]) > 0).sum() == gap.rows[1] - gap.rows[0] + 1
    assert tidy.provenance["segments"][0]["kind"] == "deadman"


def test_convert_leaves_the_raw_table_untouched():
    raw = steady_motion(**DRIFT, duration_s=3.0)
    before = raw.table.copy(deep=True)
    convert(raw)
    pd.testing.assert_frame_equal(raw.table, before)


def test_a_declared_format_with_other_units_gives_the_same_dataset():
    """A lab that logs mm, degrees, ms, + = right steering and rad/s wheel speed: only a LogFormat."""
    raw = steady_motion(**DRIFT, duration_s=4.0, steering=0.25, throttle=0.6, wheel_speed=2.0)
    base = convert(raw).data
    names = {"pose_time": "t_s", "x": "x_mm", "y": "y_mm", "yaw": "yaw_deg", "steering": "steer_right",
             "throttle": "thr", "wheel_speed": "wheel_rad_s", "packet_time": "mcu_ms", "deadman": "arm",
             "yaw_rate_imu": "gyro_deg_s"}
    other = _with(DART, name="other-lab", columns=names,
                  scale={"x": 1e-3, "y": 1e-3, "yaw": math.pi / 180, "steering": -1.0,
                         "wheel_speed": DART.wheel_radius_m, "packet_time": 1e-3,
                         "yaw_rate_imu": math.pi / 180})
    role_of = {v: k for k, v in DART.columns.items()}
    table = pd.DataFrame({other.column(role_of[c]): raw.table[c] / other.factor(role_of[c])
                          for c in raw.table.columns})
    converted = convert(RawLog(table, other, "other lab")).data
    pd.testing.assert_frame_equal(converted, base, rtol=1e-9, atol=1e-9)


def test_a_format_without_packet_clock_detects_packets_by_value_changes():
    raw = steady_motion(0.9, 0.05, 1.2, duration_s=4.0, throttle=0.4)
    table = raw.table.copy()
    # vary the wheel speed so that every packet differs from the one before
    clock = table["elapsed time sensors"].to_numpy()
    k = np.unique(clock[clock > 0], return_inverse=True)[1]
    table.loc[clock > 0, "vel encoder"] = DART.wheel_speed_step * (20 + k % 2)
    cols = {r: c for r, c in DART.columns.items() if r != "packet_time"}
    fmt = _with(DART, name="no-clock", columns=cols, packet_time_missing=None)
    with_clock = convert(RawLog(table, DART, "with clock"))
    without = convert(RawLog(table.drop(columns="elapsed time sensors"), fmt, "without clock"))
    # rows before the first packet hold zeros and form one more "packet" without a clock
    assert without.provenance["packets"]["count"] == with_clock.provenance["packets"]["count"] + 1
    assert without.provenance["clock"]["offset_s"] == 0.0
    np.testing.assert_allclose(without.data.vx, 0.9, atol=1e-3)
    np.testing.assert_allclose(without.data.r, 1.2, atol=1e-3)


def test_log_format_round_trips_through_json(tmp_path):
    path = DART.to_json(tmp_path / "dart.json")
    assert LogFormat.from_json(path) == DART
    assert get_format(str(path)) == DART and get_format("dart") is DART
    with pytest.raises(ValueError, match="unknown log format"):
        get_format("no-such-format")


@pytest.mark.parametrize("change, message", [
    ({"columns": {**DART.columns, "speed": "v"}}, "unknown role"),
    ({"columns": {k: v for k, v in DART.columns.items() if k != "yaw"}}, "required role"),
    ({"columns": {**DART.columns, "deadman": "steering"}}, "more than one role"),
    ({"scale": {"x": 0.0}}, "non-zero"),
    ({"scale": {"nothing": 2.0}}, "no column"),
    ({"pose_rate_hz": -1.0}, "pose_rate_hz must be positive"),
])
def test_log_format_refuses_bad_declarations(change, message):
    with pytest.raises(ValueError, match=message):
        _with(DART, **change)


def test_convert_options_refuse_bad_values():
    with pytest.raises(ValueError, match="rate_hz"):
        ConvertOptions(rate_hz=0.0)
    with pytest.raises(ValueError, match="sg_order"):
        ConvertOptions(sg_order=0)


def test_control_rate_is_a_parameter():
    raw = steady_motion(**DRIFT, duration_s=4.0)
    d10 = convert(raw, options=ConvertOptions(rate_hz=10.0)).data
    d50 = convert(raw, options=ConvertOptions(rate_hz=50.0)).data
    np.testing.assert_allclose(np.diff(d10.t), 0.1, atol=1e-12)
    np.testing.assert_allclose(np.diff(d50.t), 0.02, atol=1e-12)
    assert 4.5 < len(d50) / len(d10) < 5.5
    np.testing.assert_allclose(d50.vy, DRIFT["vy"], atol=1e-3)


def test_too_short_a_log_is_refused():
    raw = steady_motion(**DRIFT, duration_s=0.2)
    with pytest.raises(LogFormatError, match="too short"):
        convert(raw)


def test_write_and_read_tidy_round_trip(tmp_path):
    raws = [steady_motion(**DRIFT, duration_s=3.0), steady_motion(1.0, 0.0, 0.5, duration_s=2.0)]
    raw_file = write_raw_csv(raws[0], tmp_path / "raw" / "run0.csv")
    digest = hashlib.sha256(raw_file.read_bytes()).hexdigest()
    first = convert(read_raw(raw_file, DART, surface="test floor"), episode=3)
    second = convert(raws[1], episode=4)
    csv_path, json_path = write_tidy([first, second], tmp_path / "out", "set")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["set.csv", "set.json"]
    table, meta = read_tidy(csv_path)
    pd.testing.assert_frame_equal(table, pd.concat([first.data, second.data], ignore_index=True),
                                  check_exact=True)
    ep = meta["episodes"][0]
    assert ep["sha256"] == digest and ep["surface"] == "test floor" and ep["episode"] == 3
    assert ep["source"] == "../raw/run0.csv"  # relative to the sidecar
    assert ep["format"] == json.loads(json.dumps(DART.to_dict()))
    assert ep["options"]["sg_window_s"] == 0.21 and ep["options"]["sg_order"] == 3
    assert meta["episodes"][1]["source"].startswith("synthetic steady motion")
    assert set(meta["columns"]) == set(table.columns)
    assert "Savitzky-Golay" in meta["processing"]
    assert first.provenance["source"] == str(raw_file)  # the in-memory provenance is not rewritten
    with pytest.raises(ValueError, match="repeat"):
        write_tidy([first, first], tmp_path / "out2")


class _SteadyCar:
    """A stand-in car for the protocol: drives a steady circle whatever the policy says."""

    def __init__(self):
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def run(self, policy: Policy, steps: int, dt: float) -> RawLog:
        u = policy(np.zeros(4))
        return steady_motion(1.0, 0.1, 1.0, duration_s=steps * dt + 0.3, steering=float(u[0]),
                             throttle=float(u[1]))


def test_a_live_car_returns_a_raw_log_that_goes_through_the_adapter():
    car = _SteadyCar()
    assert isinstance(car, LiveCar)
    policy = lambda x: np.array([0.1, 0.5])  # noqa: E731
    assert isinstance(policy, Policy)
    car.reset()
    tidy = convert(car.run(policy, steps=40, dt=0.05))
    assert car.resets == 1
    assert 40 <= len(tidy.data) <= 46
    assert (tidy.data.delta_cmd == 0.1).all() and (tidy.data.throttle_cmd == 0.5).all()


def test_wrap_angle_range():
    a = np.array([-math.pi, math.pi, 3 * math.pi, -3 * math.pi + 1e-9, 0.0, 7.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-9)
