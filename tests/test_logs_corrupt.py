"""Corrupted raw logs (property-based): each corruption is refused with a LogFormatError naming the
file, row and column, or converted with the event listed as a flagged segment; the raw file is
never modified."""

from __future__ import annotations

import hashlib
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drift.logs import DART, FLAGS, ConvertOptions, LogFormatError, convert, read_raw
from drift.logs.synthetic import steady_motion

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CLEAN = steady_motion(0.68, 0.78, -3.7, duration_s=2.5, throttle=0.9).table
HEADER = list(CLEAN.columns)
MAPPED = list(DART.columns.values())
N = len(CLEAN)
CLOCK = CLEAN["elapsed time sensors"].to_numpy()
PACKET_STARTS = np.flatnonzero(np.r_[CLOCK[0] != 0, (CLOCK[1:] != CLOCK[:-1])])
N_PACKETS = PACKET_STARTS.size


def _cells() -> list[list[str]]:
    """The clean log as CSV cells (strings, exactly as written to the file)."""
    lines = CLEAN.to_csv(index=False).splitlines()
    assert lines[0].split(",") == HEADER
    return [line.split(",") for line in lines[1:]]


def _text(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n"


def _convert_text(text: str, options: ConvertOptions = ConvertOptions()):
    """Write ``text`` to a temporary raw file, convert it; return (tidy or None, error or None).

    Asserts that the raw file's bytes are unchanged by reading and converting it.
    """
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "raw.csv"
        path.write_text(text)
        before = hashlib.sha256(path.read_bytes()).hexdigest()
        try:
            return convert(read_raw(path, DART), options=options), None
        except LogFormatError as exc:
            assert str(path) in str(exc) and exc.source == str(path)
            return None, exc
        finally:
            assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def _col(name: str) -> int:
    return HEADER.index(name)


def test_the_clean_log_converts():
    tidy, err = _convert_text(_text(HEADER, _cells()))
    assert err is None and len(tidy.data) > 40 and not tidy.segments


@SETTINGS
@given(row=st.integers(0, N - 1), column=st.sampled_from(MAPPED),
       value=st.sampled_from(["nan", "NaN", "inf", "-inf", "", "abc", "1e999", "0x1F"]))
def test_a_bad_number_names_its_row_and_column(row, column, value):
    cells = _cells()
    cells[row][_col(column)] = value
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None
    assert (err.row, err.column, err.line) == (row, column, row + 2)
    assert f"row {row} (line {row + 2})" in str(err) and f"column '{column}'" in str(err)


@SETTINGS
@given(column=st.sampled_from(MAPPED), how=st.sampled_from(["drop", "rename", "case"]))
def test_a_missing_or_misnamed_column_is_named(column, how):
    header, cells = list(HEADER), _cells()
    j = _col(column)
    if how == "drop":
        header.pop(j)
        for r in cells:
            r.pop(j)
    else:
        header[j] = column + "_2" if how == "rename" else column.swapcase()
    _, err = _convert_text(_text(header, cells))
    assert err is not None and err.column == column and err.row is None
    assert "missing column" in str(err)


@SETTINGS
@given(row=st.integers(1, N - 1), back=st.sampled_from([0.0, 1e-4, 0.01, 5.0]))
def test_repeated_or_backward_time_stamps_are_refused(row, back):
    cells = _cells()
    c = _col("vicon time")
    cells[row][c] = repr(float(cells[row - 1][c]) - back) if back else cells[row - 1][c]
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (row, "vicon time")
    assert ("repeats" if back == 0.0 else "goes back") in str(err)


@SETTINGS
@given(start=st.integers(1, N - 20), missing=st.integers(6, 15))
def test_a_pose_gap_over_the_limit_is_refused(start, missing):
    cells = _cells()
    del cells[start:start + missing]
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (start, "vicon time")
    assert "max_pose_gap_s" in str(err)


@SETTINGS
@given(start=st.integers(30, N - 40), missing=st.integers(1, 3))
def test_dropped_frames_under_the_limit_are_counted_not_hidden(start, missing):
    cells = _cells()
    del cells[start:start + missing]
    tidy, err = _convert_text(_text(HEADER, cells))
    assert err is None
    assert tidy.provenance["pose"]["dropped_frames"] == missing
    assert tidy.provenance["pose"]["rows"] == N - missing
    np.testing.assert_allclose(tidy.data.vy, 0.78, atol=2e-3)


@SETTINGS
@given(row=st.integers(1, N - 2), jump=st.floats(0.6, 2 * math.pi - 0.6), spike=st.booleans())
def test_a_yaw_jump_is_refused(row, jump, spike):
    cells = _cells()
    c = _col("vicon yaw")
    for k in ([row] if spike else range(row, N)):
        yaw = float(cells[k][c]) + jump
        cells[k][c] = repr(math.pi - (math.pi - yaw) % (2 * math.pi))
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (row, "vicon yaw")
    assert "yaw jumps" in str(err)


@SETTINGS
@given(row=st.integers(1, N - 2), jump=st.floats(0.25, 5.0), column=st.sampled_from(["vicon x", "vicon y"]))
def test_a_position_jump_is_refused(row, jump, column):
    cells = _cells()
    c = _col(column)
    cells[row][c] = repr(float(cells[row][c]) + jump)
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (row, column)


@SETTINGS
@given(first=st.integers(3, N_PACKETS - 8), length=st.integers(1, 4))
def test_a_deadman_drop_is_flagged_and_cuts_the_throttle(first, length):
    cells = _cells()
    c = _col("safety_value")
    rows = range(PACKET_STARTS[first], PACKET_STARTS[first + length])
    for k in rows:
        cells[k][c] = "0.0"
    tidy, err = _convert_text(_text(HEADER, cells))
    assert err is None
    (seg,) = tidy.segments
    assert seg.kind == "deadman" and "drop while driving" in seg.note
    assert seg.raw_rows == (rows[0], rows[-1])
    assert seg.t_end - seg.t_start == pytest.approx(0.1 * length, abs=1e-6)
    d = tidy.data
    inside = (d.t >= seg.t_start) & (d.t < seg.t_end)
    assert inside.sum() >= 2 * length - 1
    assert (d.throttle_cmd[inside] == 0.0).all() and (d.throttle_cmd[~inside] == 0.9).all()
    assert ((d["flag_mask"] & FLAGS["deadman"]) > 0).equals(inside)
    assert tidy.provenance["segments"][0]["kind"] == "deadman"


@SETTINGS
@given(packet=st.integers(1, N_PACKETS - 1), back=st.floats(0.0, 3.0))
def test_a_packet_clock_that_goes_back_is_refused(packet, back):
    cells = _cells()
    c = _col("elapsed time sensors")
    previous = float(cells[PACKET_STARTS[packet - 1]][c])
    end = PACKET_STARTS[packet + 1] if packet + 1 < N_PACKETS else N
    for k in range(PACKET_STARTS[packet], end):
        cells[k][c] = repr(previous - back - 1e-3)
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (PACKET_STARTS[packet], "elapsed time sensors")


@SETTINGS
@given(packet=st.integers(0, N_PACKETS - 1), offset=st.integers(1, 8),
       column=st.sampled_from(["steering", "throttle", "vel encoder", "W (IMU)", "safety_value"]))
def test_an_onboard_value_that_changes_inside_a_packet_is_refused(packet, offset, column):
    end = PACKET_STARTS[packet + 1] if packet + 1 < N_PACKETS else N
    row = PACKET_STARTS[packet] + offset
    if row >= end:
        row = end - 1
    if row == PACKET_STARTS[packet]:
        return  # a one-row packet has no inside
    cells = _cells()
    c = _col(column)
    cells[row][c] = "1.0" if float(cells[row][c]) != 1.0 else "0.0"
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (row, column)
    assert "without a new packet stamp" in str(err)


@SETTINGS
@given(packet=st.integers(0, N_PACKETS - 1),
       change=st.sampled_from([("steering", "1.5"), ("throttle", "-1.01"), ("safety_value", "0.5"),
                               ("vel encoder", "-0.0413")]))
def test_out_of_range_onboard_values_are_refused(packet, change):
    column, value = change
    end = PACKET_STARTS[packet + 1] if packet + 1 < N_PACKETS else N
    cells = _cells()
    for k in range(PACKET_STARTS[packet], end):
        cells[k][_col(column)] = value
    _, err = _convert_text(_text(HEADER, cells))
    assert err is not None and (err.row, err.column) == (PACKET_STARTS[packet], column)


@pytest.mark.parametrize("text, message", [
    ("", "file is empty"),
    ("\n\n", "file is empty"),
    (",".join(HEADER) + "\n", "no data rows"),
])
def test_an_empty_file_is_refused(text, message):
    _, err = _convert_text(text)
    assert err is not None and message in str(err)


@SETTINGS
@given(keep=st.integers(1, 25))
def test_a_truncated_log_is_refused_not_padded(keep):
    _, err = _convert_text(_text(HEADER, _cells()[:keep]))
    assert err is not None
    assert any(m in str(err) for m in ("too short", "on-board packet", "only one row"))


@SETTINGS
@given(vx=st.floats(0.2, 3.0), vy=st.floats(-1.0, 1.0), r=st.floats(-4.0, 4.0).filter(lambda r: abs(r) > 0.05),
       duration=st.floats(1.0, 4.0), jitter=st.floats(0.0, 0.002), seed=st.integers(0, 2**32 - 1),
       rate=st.sampled_from([10.0, 20.0, 25.0]))
def test_any_clean_log_converts_to_a_complete_consistent_dataset(vx, vy, r, duration, jitter, seed, rate):
    raw = steady_motion(vx, vy, r, duration_s=duration, throttle=0.7, steering=-0.3,
                        rng=np.random.default_rng(seed), stamp_jitter_s=jitter)
    tidy, err = _convert_text(raw.table.to_csv(index=False), ConvertOptions(rate_hz=rate))
    assert err is None
    d = tidy.data
    assert np.isfinite(d.drop(columns=["episode", "flag_mask"]).to_numpy()).all()
    np.testing.assert_allclose(np.diff(d.t), 1.0 / rate, atol=1e-12)
    # the grid covers the whole defined span (to the clock estimate's half frame): from the filter's
    # half-window after the first frame to the last wheel-speed sample (last packet - 0.05 s)
    clock = raw.table["elapsed time sensors"].to_numpy()
    n_packets = np.unique(clock[clock > 0]).size
    span_start = 0.105
    span_end = min((len(raw.table) - 1) / 100 - 0.105, 0.04 + 0.1 * (n_packets - 1) - 0.05)
    assert abs(len(d) - 1 - (span_end - span_start) * rate) < 1.0 + 0.01 * rate
    # cubic SG truncation error grows as (r h)^4: well under 1% of the speed here
    tol = 2e-3 * max(1.0, math.hypot(vx, vy))
    np.testing.assert_allclose(d.vx, vx, atol=tol)
    np.testing.assert_allclose(d.vy, vy, atol=tol)
    np.testing.assert_allclose(d.r, r, atol=2e-3)
    assert set(d.throttle_cmd) == {0.7} and set(d.delta_cmd) == {-0.3}
