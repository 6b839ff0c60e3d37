"""The adapter on the real DART logs (read from the dataset mirror through the registry).

Skipped when the mirror does not hold the files, except under CI (``CI`` set), where a missing mirror
is a failure.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from drift.data import FetchError, fetch, load_registry
from drift.data.registry import sha256_file
from drift.logs import DART, ConvertOptions, LogFormatError, convert_file


def _in_ci() -> bool:
    """CI run (``CI`` set to anything but '', '0', 'false'; the rule of conftest.in_ci)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


REGISTRY = load_registry()
DRIFTS = [p for p in REGISTRY if "/81_drifting_tapes_and_tiles/" in p]
VICON = [p for p, e in REGISTRY.items() if e.content == "vicon+onboard"]


def _local(rel: str):
    """Verified local path of a registered file (mirror or cache; never downloads in tests)."""
    try:
        return fetch(rel, download=False)
    except (FetchError, FileNotFoundError) as exc:
        if _in_ci():
            pytest.fail(f"CI needs the dataset mirror: {exc}")
        pytest.skip(f"dataset mirror not available: {exc}")


@pytest.fixture(scope="module")
def converted():
    """Every Vicon + on-board log converted at 20 Hz: {registry path: TidyLog}."""
    return {rel: convert_file(_local(rel), DART, episode=k) for k, rel in enumerate(VICON)}


def test_the_registry_lists_the_drift_and_vicon_logs():
    assert len(DRIFTS) == 2 and len(VICON) == 14


@pytest.mark.parametrize("rel", DRIFTS, ids=["drifting_clockwise", "drifting_some_more"])
def test_steady_drift_matches_the_measured_state(rel, converted):
    """Steady drift rows (throttle > 0.7, |r| > 2.5 rad/s): the dataset README's quick facts, +-10%."""
    d = converted[rel].data
    s = d[(d.throttle_cmd > 0.7) & (d.r.abs() > 2.5)]
    assert len(s) >= 140, f"only {len(s)} steady-drift rows (README: about 8-9 s)"
    vx, vy, r, ws = s.vx.mean(), s.vy.mean(), s.r.mean(), s.wheel_speed.mean()
    beta = np.degrees(np.arctan2(s.vy, s.vx)).mean()
    got = f"vx {vx:.3f} vy {vy:.3f} r {r:.3f} wheel {ws:.3f} beta {beta:.1f}"
    assert vx == pytest.approx(0.68, rel=0.10), got
    assert s.vx.median() == pytest.approx(0.56, rel=0.10), got  # vx oscillates: median below mean
    assert 0.75 * 0.9 <= abs(vy) <= 0.80 * 1.1, got
    assert r == pytest.approx(-3.7, rel=0.10), got
    assert ws == pytest.approx(3.2, rel=0.10), got
    assert beta == pytest.approx(50.0, rel=0.10), got
    assert (s.delta_cmd < -0.99).all()  # full right lock


@pytest.mark.parametrize("rel", DRIFTS, ids=["drifting_clockwise", "drifting_some_more"])
def test_converting_leaves_the_raw_file_as_registered(rel):
    path = _local(rel)
    convert_file(path, DART)
    assert sha256_file(path) == REGISTRY[rel].sha256


def test_every_vicon_log_converts_with_gyro_and_vicon_yaw_rates_agreeing(converted):
    """Sign conventions and clock alignment: the on-board gyro and the Vicon yaw rate correlate
    (README, on the raw 100 Hz rows: 0.89-0.98); no packet gaps, clock outliers, pose glitches
    (``pose_outlier``: no false alarm on real Vicon data) or cut-off last lines; the dead-man is
    released only before the run starts and after it ends."""
    for rel, tidy in converted.items():
        d = tidy.data
        corr = np.corrcoef(d.r, d.r_imu)[0, 1]
        assert corr > 0.97, f"{rel}: corr(r, r_imu) = {corr:.3f}"
        assert {s.kind for s in tidy.segments} == {"deadman"}, rel
        assert [s.note.split("(")[1].split(")")[0] for s in tidy.segments] == \
            ["before the first engage", "after the last release"], rel
        assert tidy.provenance["surface"] == REGISTRY[rel].surface
        assert tidy.provenance["registry_path"] == rel
        assert tidy.provenance["pose"]["dropped_frames"] == 0
        clock = tidy.provenance["clock"]
        assert clock["residual_median_abs_s"] < 0.005 and clock["residual_max_abs_s"] < 0.05, rel


def test_encoder_speed_matches_vicon_speed_without_sliding(converted):
    """Rubbery-floor circles and free driving: median wheel_speed / vx about 1.01-1.06 (README)."""
    for rel, tidy in converted.items():
        if "/80_circles_rubbery_floor/" not in rel and "/91_free_driving" not in rel:
            continue
        d = tidy.data[tidy.data.vx > 0.5]
        ratio = float(np.median(d.wheel_speed / d.vx))
        assert 0.98 <= ratio <= 1.08, f"{rel}: median wheel_speed/vx = {ratio:.3f}"


def test_gyro_lags_the_vicon_yaw_rate_by_about_40_ms():
    """The arrival-based clock alignment cannot see on-board delays (sensor, serial, radio): at 100 Hz
    the gyro's best correlation with the Vicon yaw rate is 30-50 ms late on the drift runs. This
    documents what the adapter leaves uncorrected (a latency term belongs in the vehicle model)."""
    for rel in DRIFTS:
        d = convert_file(_local(rel), DART, options=ConvertOptions(rate_hz=100.0)).data
        a, b = d.r.to_numpy(), d.r_imu.to_numpy()
        m = 15
        lags = np.arange(-m, m + 1)
        corr = [np.corrcoef(a[m:-m], b[m + k: len(b) - m + k])[0, 1] for k in lags]
        lag_ms = 10 * lags[int(np.argmax(corr))]
        assert 20 <= lag_ms <= 60, f"{rel}: gyro lag {lag_ms} ms"


@pytest.mark.parametrize("folder, missing, content", [
    ("30_step_steering_data", "vicon time", "onboard-only"),
    ("83_16_april_2025_slippery_floor", "vel encoder", "vicon-processed"),
])
def test_logs_in_another_layout_are_refused_by_name(folder, missing, content):
    rel = next(p for p in REGISTRY if f"/{folder}/" in p)
    with pytest.raises(LogFormatError) as info:
        convert_file(_local(rel), DART)
    assert info.value.column == missing
    assert f"lists this file as '{content}'" in str(info.value)
