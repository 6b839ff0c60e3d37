"""Raw log -> tidy dataset at the control rate: the hardware logging adapter.

``convert(raw)`` turns a :class:`~drift.logs.raw.RawLog` (pose at the
motion-capture rate, on-board packets at their own rate and clock, held in the
pose rows) into a :class:`TidyLog`: one row per control step (``rate_hz``,
default 20 Hz) with

==================  ======  ====================================================
column              unit    meaning
==================  ======  ====================================================
``t``               s       time since the episode's first row (pose clock)
``episode``         -       episode number
``x``, ``y``        m       centre-of-mass position, lab frame
``psi``             rad     heading of the car's axis, unwrapped (continuous)
``vx``, ``vy``      m/s     centre-of-mass velocity in the body frame (x forward, y left)
``r``               rad/s   yaw rate from the pose, + counter-clockwise
``omega``           rad/s   wheel angular speed = ``wheel_speed / wheel_radius_m`` (only
                            when the format records a wheel speed: never invented)
``wheel_speed``     m/s     wheel surface speed omega R, as the encoder measures it (idem)
``r_imu``           rad/s   on-board gyro yaw rate (only when the format records it)
``delta_cmd``       1       normalized steering command, + = left (not an angle)
``throttle_cmd``    1       throttle as applied: command x dead-man (0 while released)
``flag_mask``       -       bit mask of the flagged segments covering the row (:data:`FLAGS`)
==================  ======  ====================================================

Processing steps (the code's comments carry the same numbers):

1. **Validate** the raw values (:func:`validate`): every used column finite;
   pose time stamps strictly increasing, no pose gap over ``max_pose_gap_s``
   (without a ``pose_time`` column, frame k is at ``k / pose_rate_hz``, the format's
   declared rate, and the provenance says so);
   for a format with ``pose_frames_uniform``, frame numbers are counted from
   the rounded stamp intervals and the frame times rebuilt as the
   least-squares line through stamp against frame number (a stamp further
   than ``max_stamp_jitter_s`` from it is an error);
   no pose step faster than ``max_pose_speed_mps`` nor a yaw step (after
   unwrapping) over ``max_yaw_step_rad``; commands in [-1, 1]; dead-man 0/1;
   wheel speed >= 0 for an unsigned encoder; packet clock as below; the
   control rate not above the log's pose rate. A violation is a
   :class:`LogFormatError` naming file, row and column.
2. **Unwrap the yaw** (``numpy.unwrap``, steps over pi are wraps).
3. **Shift the pose to the centre of mass**: with the motion-capture point at
   (f, l) = (``pose_point_forward_m``, ``pose_point_left_m``) in the
   motion-capture body frame of yaw psi_m,
   ``x_com = x - (f cos psi_m - l sin psi_m)``, ``y_com = y - (f sin psi_m + l cos psi_m)``
   (the DART source's ``process_vicon_data_kinematics``); the car's heading is
   ``psi = psi_m + yaw_offset_rad``.
4. **Detect the on-board packets**: a packet starts at a row where the packet
   clock changes (or, without a packet clock, where any on-board column
   changes, or at every row for a format with ``onboard_every_row``); the rows
   that repeat it are zero-order-hold copies, not samples.
   Rows before the first packet (packet clock at ``packet_time_missing``)
   are placeholders and carry no data.
5. **Align the clocks**: packet j, first seen in pose row i, arrived between
   pose stamps t[i-1] and t[i]. The on-board -> pose clock offset is the
   median over packets of ``(t[i-1] + t[i]) / 2 - stamp_j``; packet times on
   the pose clock are ``stamp_j + offset`` (the residual spread, and the clock
   drift fitted to it, go into the provenance; a packet whose residual
   exceeds ``max_clock_residual_s`` is flagged). Without a packet clock the
   packet time is its arrival time t[i]. Transport latency cannot be told
   apart from the offset and is taken as zero: on the DART logs the gyro's
   yaw rate then lags the Vicon yaw rate by 30-50 ms (cross-correlation at
   100 Hz), a delay left to the vehicle model's latency term.
6. **Differentiate the pose**: at each control time tau, a polynomial of
   order ``sg_order`` is fitted by least squares to the CoM pose samples with
   ``|t - tau| <= sg_window_s / 2`` (on their actual time stamps) and
   evaluated with its first derivative at tau: the Savitzky-Golay filter,
   which on a uniform grid it equals exactly (``scipy.signal.savgol_filter``;
   tested). Defaults: cubic over 0.21 s (21 frames at 100 Hz), -3 dB near
   6 Hz, under the 10 Hz Nyquist frequency of the 20 Hz output.
   ``x, y, psi`` are the fitted values; ``vx = cos(psi) xdot + sin(psi) ydot``,
   ``vy = -sin(psi) xdot + cos(psi) ydot`` (rotation by -psi), ``r = psidot``.
   **Recorded velocities and yaw rate** (formats with ``vx_world, vy_world``,
   ``vx_body, vy_body`` or ``yaw_rate``) replace the derivatives: the yaw rate's
   wrap spikes (``|yaw_rate| > pi pose_rate_hz``: a yaw difference taken
   across the +/-pi wrap) are unwrapped by the multiple of ``2 pi pose_rate_hz``
   (``yaw_rate_wrap``); a sample further than ``max_yaw_rate_error`` from the
   pose's yaw rate (the same filter at the frame) is skipped (``yaw_rate_spike``;
   a glitch longer than the filter window leaves output rows without enough
   recorded samples, and there the pose's yaw rate is used: the log is kept);
   the point velocity is shifted to the CoM (``v - r x d``, ``d`` the point's
   offset) and rotated into the body frame at each frame; then both are smoothed
   with the same local polynomial (its value at tau).
7. **Resample the on-board signals** to the control times: commands and the
   dead-man zero-order hold (the latest packet at or before tau, as the car
   holds them); measurements interpolate linearly between their sample times:
   the gyro at the packet time, the wheel speed at the packet time minus half
   its counting window (``wheel_speed_window_s``: it is an average over that
   window).
8. **Control grid**: ``tau_k = t0 + k / rate_hz`` over the span where every
   output is defined: from ``max(first pose + window/2, first packet)`` to
   ``min(last pose - window/2, last wheel-speed sample)`` (the last pose only,
   without a wheel speed). Rows outside it are
   counted in the provenance ("trimmed"), never silently lost.
9. **Flag segments** (listed in the provenance with raw rows, times and output
   rows, and set in ``flag_mask``): dead-man released (``deadman``), on-board
   packet gaps over ``max_packet_gap_s`` (``packet_gap``: commands and
   measurements there are stale holds/interpolations), clock residual
   outliers (``clock``), pose glitches (``pose_outlier``: a frame step of x,
   y or the unwrapped yaw that departs from the running median of the steps
   around it by more than ``outlier_factor`` times the log's own 99th
   percentile step of that signal, and by more than ``outlier_floor_m`` /
   ``outlier_floor_rad``; the rows whose filter window holds such a frame
   are flagged, the frames are kept as recorded; a yaw step the signal keeps
   flags the rest of the log, whose heading it offsets), a file whose last
   line has no newline (``truncated``: the last row may be cut short), and the
   recorded yaw rate's unwrapped wrap spikes (``yaw_rate_wrap``) and skipped
   samples (``yaw_rate_spike``), each on the rows whose filter window holds one.

Nothing here invents a sample outside the measured span or drops one without
saying so, and the raw table is never modified.
"""

from __future__ import annotations

import errno
import io
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

import drift
from drift.logs.formats import LogFormat
from drift.logs.raw import RawLog, missing_column_error

# bit of the ``flag_mask`` column per segment kind
FLAGS: dict[str, int] = {"deadman": 1, "packet_gap": 2, "clock": 4, "pose_outlier": 8,
                         "truncated": 16, "yaw_rate_wrap": 32, "yaw_rate_spike": 64}

COLUMN_UNITS: dict[str, str] = {
    "t": "s since the episode's first row",
    "episode": "episode number",
    "x": "m, centre of mass, lab frame",
    "y": "m, centre of mass, lab frame",
    "psi": "rad, heading of the car's axis, unwrapped",
    "vx": "m/s, body frame, forward",
    "vy": "m/s, body frame, left",
    "r": "rad/s, yaw rate from the pose, + counter-clockwise",
    "omega": "rad/s, wheel angular speed (wheel_speed / wheel radius)",
    "wheel_speed": "m/s, wheel surface speed omega R",
    "r_imu": "rad/s, on-board gyro yaw rate",
    "delta_cmd": "1, normalized steering command in [-1, 1], + = left",
    "throttle_cmd": "1, throttle as applied (command x dead-man)",
    "flag_mask": "bit mask of flagged segments: " + ", ".join(f"{v} = {k}" for k, v in FLAGS.items()),
}


@dataclass(frozen=True)
class ConvertOptions:
    """Processing parameters (module docstring, steps 1-9). Times in s, rates in Hz."""

    rate_hz: float = 20.0
    sg_window_s: float = 0.21
    sg_order: int = 3
    max_pose_gap_s: float = 0.05
    max_packet_gap_s: float = 0.25
    max_pose_speed_mps: float = 20.0
    max_yaw_step_rad: float = 0.5
    max_clock_residual_s: float = 0.05
    max_stamp_jitter_s: float = 0.004
    # pose glitches (step 9). On the 14 DART Vicon logs the largest departure of a frame step
    # from its running median is 0.5 (x, y) and 1.45 (yaw) times the log's 99th-percentile step.
    outlier_factor: float = 4.0
    outlier_floor_m: float = 0.005
    outlier_floor_rad: float = 0.02
    # recorded yaw rate (step 6): a sample further than this from the pose's yaw rate is skipped
    max_yaw_rate_error: float = 3.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "sg_window_s", "max_pose_gap_s", "max_packet_gap_s",
                     "max_pose_speed_mps", "max_yaw_step_rad", "max_clock_residual_s",
                     "max_stamp_jitter_s", "outlier_factor", "outlier_floor_m",
                     "outlier_floor_rad", "max_yaw_rate_error"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ConvertOptions.{name} must be a positive number, got {value!r}")
        if not (isinstance(self.sg_order, int) and 1 <= self.sg_order <= 5):
            raise ValueError(f"ConvertOptions.sg_order must be an integer in 1..5, got {self.sg_order!r}")


@dataclass(frozen=True)
class Segment:
    """A flagged stretch of an episode.

    ``kind``: a key of :data:`FLAGS`. ``t_start``/``t_end``: s on the episode
    clock (``t``; may lie outside the output span). ``raw_rows``: first and
    last raw row involved. ``rows``: first and last output row covered, or
    ``None`` when no output row falls inside. ``note``: what happened.
    """

    kind: str
    t_start: float
    t_end: float
    raw_rows: tuple[int, int]
    rows: tuple[int, int] | None
    note: str


@dataclass(frozen=True)
class TidyLog:
    """One converted episode: the tidy table, its flagged segments and its provenance (JSON-ready)."""

    data: pd.DataFrame
    segments: tuple[Segment, ...]
    provenance: dict[str, Any] = field(repr=False)


@dataclass(frozen=True)
class _Checked:
    """Validated raw signals in the role units (arrays over raw rows, float64)."""

    t: np.ndarray          # [N] pose frame times, s (rebuilt when the format has uniform frames)
    pose_clock: dict[str, Any]  # how t was obtained
    x: np.ndarray          # [N] m
    y: np.ndarray          # [N] m
    yaw: np.ndarray        # [N] rad, unwrapped motion-capture yaw
    onboard: dict[str, np.ndarray]  # role -> [N]
    pose_signals: dict[str, np.ndarray]  # recorded velocity / yaw-rate role -> [N]
    starts: np.ndarray     # [P] first raw row of each packet
    stamps: np.ndarray     # [P] packet clock stamps (arrival times without a packet clock)
    placeholder_rows: int


def _values(raw: RawLog, role: str) -> np.ndarray:
    """Column of ``role`` in the role's unit, float64 [N]; a non-numeric column is an error."""
    name = raw.fmt.column(role)
    try:
        column = np.asarray(raw.table[name], dtype=np.float64)
    except (TypeError, ValueError):
        raise raw.error("column is not numeric", column=name) from None
    return column * raw.fmt.factor(role)


def _shown(raw: RawLog, role: str, row: int) -> str:
    """The raw value of ``role`` in ``row`` as the file holds it (a float shown as Python writes it)."""
    value = raw.table[raw.fmt.column(role)].iloc[row]
    return repr(float(value)) if isinstance(value, (int, float, np.number)) else repr(value)


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _pose_clock(raw: RawLog, t: np.ndarray, options: ConvertOptions) -> tuple[np.ndarray, dict[str, Any]]:
    """Step 1, pose time: stamps strictly increasing, no gap; uniform frames rebuilt if the format says."""
    fmt = raw.fmt
    dt = np.diff(t)
    if (dt <= 0).any():
        row = _first(dt <= 0) + 1
        what = "repeats" if dt[row - 1] == 0 else "goes back from"
        raise raw.error(f"time stamp {float(t[row])!r} {what} the previous row's {float(t[row - 1])!r} "
                        f"(stamps must increase strictly)", row=row, role="pose_time")
    if (dt > options.max_pose_gap_s).any():
        row = _first(dt > options.max_pose_gap_s) + 1
        raise raw.error(f"pose gap of {dt[row - 1]:.4f} s before this row exceeds max_pose_gap_s = "
                        f"{options.max_pose_gap_s} s", row=row, role="pose_time")
    stamps = {"stamp_dt_median_s": float(np.median(dt)), "stamp_dt_max_s": float(dt.max())}
    stamped_hz = 1.0 / float(np.median(dt))
    if not 1 / MAX_RATE_RATIO <= stamped_hz / fmt.pose_rate_hz <= MAX_RATE_RATIO:
        raise raw.error(f"the format declares pose_rate_hz = {fmt.pose_rate_hz:g} Hz, but the "
                        f"time stamps give {stamped_hz:.4g} Hz (median interval "
                        f"{np.median(dt):.4g} s): the declared rate is wrong; give the "
                        f"recorder's rate in the format", role="pose_time")
    if not fmt.pose_frames_uniform:
        return t, {"method": "raw time stamps", **stamps}
    frame = np.r_[0, np.cumsum(np.maximum(np.round(dt * fmt.pose_rate_hz), 1))]
    line = np.polyfit(frame, t - t[0], 1)      # relative to t[0]: epoch stamps lose digits
    frame_t = t[0] + np.polyval(line, frame)
    jitter = np.abs(t - frame_t)
    if (jitter > options.max_stamp_jitter_s).any():
        row = _first(jitter > options.max_stamp_jitter_s)
        raise raw.error(f"time stamp is {jitter[row]:.4f} s off the uniform frame grid "
                        f"(max_stamp_jitter_s = {options.max_stamp_jitter_s}); the format says "
                        f"its frames are uniform", row=row, role="pose_time")
    return frame_t, {"method": "uniform frames: least-squares line through stamp vs frame number",
                     **stamps, "fitted_rate_hz": float(1.0 / line[0]),
                     "dropped_frames": int(frame[-1] - (len(t) - 1)),
                     "stamp_jitter_max_abs_s": float(jitter.max()),
                     "stamp_jitter_rms_s": float(np.sqrt(np.mean(jitter ** 2)))}


def _unwrapped_yaw(raw: RawLog, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                   options: ConvertOptions) -> np.ndarray:
    """Step 1, pose jumps, and step 2: no position step faster than the limit; yaw unwrapped, no jump."""
    speed = np.hypot(np.diff(x), np.diff(y)) / np.diff(t)
    if (speed > options.max_pose_speed_mps).any():
        row = _first(speed > options.max_pose_speed_mps) + 1
        role = "x" if abs(x[row] - x[row - 1]) >= abs(y[row] - y[row - 1]) else "y"
        raise raw.error(f"pose jumps at {speed[row - 1]:.1f} m/s from the previous row "
                        f"(max_pose_speed_mps = {options.max_pose_speed_mps})", row=row, role=role)
    if raw.fmt.yaw_wrapped and (np.abs(yaw) > math.pi + 1e-9).any():
        row = _first(np.abs(yaw) > math.pi + 1e-9)
        raise raw.error(f"yaw {float(yaw[row])!r} rad is outside [-pi, pi] although the format wraps it",
                        row=row, role="yaw")
    unwrapped = np.unwrap(yaw)
    step = np.abs(np.diff(unwrapped))
    if (step > options.max_yaw_step_rad).any():
        row = _first(step > options.max_yaw_step_rad) + 1
        raise raw.error(f"yaw jumps by {step[row - 1]:.3f} rad from the previous row after unwrapping "
                        f"(max_yaw_step_rad = {options.max_yaw_step_rad})", row=row, role="yaw")
    return unwrapped


def _packets(raw: RawLog, t: np.ndarray, values: dict[str, np.ndarray],
             data_roles: list[str]) -> tuple[np.ndarray, np.ndarray, int]:
    """Step 4: (first row of each packet [P], packet stamps [P], number of placeholder rows).

    With a packet clock: placeholder rows first (clock at ``packet_time_missing``), then a new
    packet wherever the clock changes; it may not go back, and the on-board values may change only
    with it. Without one: a new packet wherever an on-board value changes, stamped with its pose time.
    """
    fmt = raw.fmt
    if fmt.onboard_every_row:
        return np.arange(len(t)), t.copy(), 0
    if not fmt.has("packet_time"):
        block = np.column_stack([values[r] for r in data_roles])
        starts = np.flatnonzero(np.r_[True, (block[1:] != block[:-1]).any(axis=1)])
        return starts, t[starts], 0
    clock = values["packet_time"]
    placeholder = 0
    if fmt.packet_time_missing is not None:
        is_missing = clock == fmt.packet_time_missing * fmt.factor("packet_time")
        if is_missing.all():
            raise raw.error("no on-board packet: the packet clock never leaves its placeholder "
                            f"value {fmt.packet_time_missing!r}", role="packet_time")
        placeholder = int(np.argmin(is_missing))
        if is_missing[placeholder:].any():
            row = placeholder + _first(is_missing[placeholder:])
            raise raw.error("packet clock returns to its placeholder value after packets have "
                            "arrived", row=row, role="packet_time")
    change = np.r_[True, clock[1:] != clock[:-1]]
    change[:placeholder] = False
    change[placeholder] = True
    back = change[1:] & (clock[1:] < clock[:-1])   # back[i] is about row i + 1
    back[:placeholder] = False                       # placeholders and the first packet
    if back.any():
        row = _first(back) + 1
        raise raw.error(f"packet clock goes back from {float(clock[row - 1])!r} to {float(clock[row])!r}",
                        row=row, role="packet_time")
    for role in data_roles:
        v = values[role]
        moved = np.r_[False, v[1:] != v[:-1]] & ~change
        moved[: placeholder + 1] = False
        if moved.any():
            raise raw.error("value changes without a new packet stamp (the on-board columns must "
                            "be held between packets)", row=_first(moved), role=role)
    return np.flatnonzero(change), clock[np.flatnonzero(change)], placeholder


def _check_ranges(raw: RawLog, values: dict[str, np.ndarray], data_roles: list[str],
                  placeholder: int) -> None:
    """Step 1, on-board ranges over the rows that hold packets: commands in [-1, 1], dead-man 0/1,
    wheel speed >= 0 for an unsigned encoder."""
    for role in data_roles:
        v = values[role][placeholder:]
        if role in ("steering", "throttle"):
            bad, problem = np.abs(v) > 1.0 + 1e-9, "is outside the normalized range [-1, 1]"
        elif role == "deadman":
            bad, problem = (v != 0.0) & (v != 1.0), "is not 0 or 1"
        elif role == "wheel_speed" and raw.fmt.wheel_speed_unsigned:
            bad, problem = v < 0, "is negative, but the format's encoder cannot read negative speeds"
        else:
            continue
        if bad.any():
            row = placeholder + _first(bad)
            raise raw.error(f"value {_shown(raw, role, row)} {problem}", row=row, role=role)


def validate(raw: RawLog, options: ConvertOptions = ConvertOptions()) -> _Checked:
    """Step 1 (with 2 and 4): check every raw value the conversion uses; raise :class:`LogFormatError`.

    Returns the signals in role units with the yaw unwrapped and the packets
    detected. The checks are listed in the module docstring.
    """
    fmt = raw.fmt
    missing = missing_column_error(raw.source, fmt, [str(c) for c in raw.table.columns])
    if missing is not None:
        raise missing
    if len(raw.table) == 0:
        raise raw.error("no data rows")
    values = {role: _values(raw, role) for role in fmt.columns}
    for role, v in values.items():
        if not np.isfinite(v).all():
            row = _first(~np.isfinite(v))
            raise raw.error(f"value {_shown(raw, role, row)} is not finite", row=row, role=role)
    if len(raw.table) < 2:
        raise raw.error("only one row; a log needs at least two pose frames")
    if fmt.has("pose_time"):
        t, pose_clock = _pose_clock(raw, values["pose_time"], options)
    else:
        t = np.arange(len(raw.table)) / fmt.pose_rate_hz
        pose_clock = {"method": f"no time stamps: frame k at k / {fmt.pose_rate_hz:g} Hz, the "
                                f"format's declared rate", "stamp_dt_median_s": 1.0 / fmt.pose_rate_hz,
                      "stamp_dt_max_s": 1.0 / fmt.pose_rate_hz}
    yaw = _unwrapped_yaw(raw, t, values["x"], values["y"], values["yaw"], options)
    data_roles = [r for r in fmt.onboard_roles if r != "packet_time"]
    starts, stamps, placeholder = _packets(raw, t, values, data_roles)
    if starts.size < 2:
        raise raw.error(f"only {starts.size} on-board packet(s); a log needs at least two")
    _check_ranges(raw, values, data_roles, placeholder)
    pose_signals = {r: values[r] for r in ("vx_world", "vy_world", "vx_body", "vy_body", "yaw_rate")
                    if fmt.has(r)}
    return _Checked(t=t, pose_clock=pose_clock, x=values["x"], y=values["y"], yaw=yaw,
                    onboard={r: values[r] for r in data_roles}, pose_signals=pose_signals,
                    starts=starts, stamps=stamps,
                    placeholder_rows=placeholder)


def local_polynomial(t: np.ndarray, values: np.ndarray, tau: np.ndarray, half_width: float,
                     order: int) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky-Golay smoothing and first derivative on arbitrary sample times.

    For each evaluation time ``tau_k`` fit ``p(s) = sum_j c_j s^j`` (j <= order,
    ``s = (t_i - tau_k) / half_width``) by unweighted least squares to the
    samples with ``|t_i - tau_k| <= half_width``; return ``p(0) = c_0`` and
    ``p'(tau_k) = c_1 / half_width``. On a uniform grid with ``tau_k`` on a
    sample this is ``scipy.signal.savgol_filter(values, 2m + 1, order)``.

    Shapes: ``t`` [N] increasing, ``values`` [N, C], ``tau`` [K];
    returns (value [K, C], derivative [K, C], per unit of ``t``). Raises
    ``ValueError`` if a window holds fewer than ``order + 1`` samples.
    """
    lo = np.searchsorted(t, tau - half_width, side="left")
    hi = np.searchsorted(t, tau + half_width, side="right")
    count = hi - lo
    if (count < order + 1).any():
        k = int(np.flatnonzero(count < order + 1)[0])
        raise ValueError(f"only {count[k]} samples within +/-{half_width} s of t = {tau[k]}, "
                         f"a polynomial of order {order} needs {order + 1}")
    width = int(count.max())
    offsets = np.arange(width)
    idx = np.minimum(lo[:, None] + offsets, len(t) - 1)          # [K, W]
    inside = offsets < count[:, None]                              # [K, W]
    s = np.where(inside, (t[idx] - tau[:, None]) / half_width, 0.0)
    basis = s[..., None] ** np.arange(order + 1) * inside[..., None]   # [K, W, order+1]
    gram = np.einsum("kwi,kwj->kij", basis, basis)                 # [K, order+1, order+1]
    rhs = np.einsum("kwi,kwc->kic", basis, values[idx])            # [K, order+1, C]
    coef = np.linalg.solve(gram, rhs)
    return coef[:, 0, :], coef[:, 1, :] / half_width


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index pairs of the runs of True in a 1-D boolean array."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def _rows_within(tau: np.ndarray, t_start: float, t_end: float) -> tuple[int, int] | None:
    """First and last index of ``tau`` in [t_start, t_end), or None."""
    lo = int(np.searchsorted(tau, t_start, side="left"))
    hi = int(np.searchsorted(tau, t_end, side="left")) - 1
    return (lo, hi) if hi >= lo else None


def _align_clocks(raw: RawLog, chk: _Checked,
                  options: ConvertOptions) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Step 5: packet times on the pose clock [P], late-packet mask [P], and the alignment's record."""
    starts, stamps, t = chk.starts, chk.stamps, chk.t
    late = np.zeros(starts.size, dtype=bool)
    if not raw.fmt.has("packet_time"):
        return stamps, late, {"method": "no packet clock: packet time = pose time of its first row",
                              "offset_s": 0.0}
    seen = starts > 0                                   # a packet in row 0 has no arrival bracket
    arrival = 0.5 * (t[starts[seen] - 1] + t[starts[seen]])
    offset = float(np.median(arrival - stamps[seen]))
    residual = arrival - (stamps[seen] + offset)
    late[seen] = np.abs(residual) > options.max_clock_residual_s
    drift_ppm = float(np.polyfit(stamps[seen], residual, 1)[0]) * 1e6 if seen.sum() >= 3 else 0.0
    return stamps + offset, late, {
        "method": "median arrival-bracket midpoint minus packet stamp", "offset_s": offset,
        "packets_used": int(seen.sum()), "residual_median_abs_s": float(np.median(np.abs(residual))),
        "residual_max_abs_s": float(np.max(np.abs(residual))), "drift_ppm": drift_ppm}


#: frame steps in the running median that a pose step is compared with (step 9)
OUTLIER_MEDIAN_STEPS = 9


def pose_outliers(values: np.ndarray, factor: float, floor: float) -> list[tuple[int, int, bool]]:
    """Step 9, pose glitches of one signal ``values`` [N] (x, y or the unwrapped yaw).

    A frame step ``d_j = values[j + 1] - values[j]`` is an outlier when its departure
    ``e_j = d_j - median(d_{j-4..j+4})`` exceeds ``max(factor q99(|d|), floor)``, with
    ``q99(|d|)`` the 99th percentile of the log's own step sizes: the threshold follows the
    log's motion (a fast log moves further per frame), and a glitch in under 1 % of the frames
    does not move it. Consecutive outlier steps form one glitch until their departures sum
    back to within the threshold (a spike: out and back), else the glitch is a step the
    signal keeps. Returns ``(first frame, last frame, returned)`` per glitch, frames as rows.
    """
    from scipy.ndimage import median_filter

    d = np.diff(values)
    if d.size < 2:
        return []
    departure = d - median_filter(d, size=OUTLIER_MEDIAN_STEPS, mode="nearest")
    threshold = max(factor * float(np.quantile(np.abs(d), 0.99)), floor)
    glitches, first, offset, last = [], None, 0.0, None
    for j in np.flatnonzero(np.abs(departure) > threshold):
        first = j if first is None else first
        offset, last = offset + departure[j], j
        if j > first and abs(offset) <= threshold:
            glitches.append((int(first), int(j + 1), True))
            first, offset = None, 0.0
    if first is not None:
        glitches.append((int(first), int(last + 1), False))
    return glitches


def _raw_segments(raw: RawLog, chk: _Checked, packet_t: np.ndarray, tau: np.ndarray,
                  options: ConvertOptions) -> list[Segment]:
    """Step 9, segments of raw frames: pose glitches and an unterminated last line, each
    mapped to the output rows whose filter window holds one of its frames."""
    t, half, segments = chk.t, 0.5 * options.sg_window_s, []

    def add(kind: str, first: int, last: int, t_from: float, note: str) -> None:
        segments.append(Segment(kind=kind, t_start=float(t[first] - tau[0]),
                                t_end=float(t[last] - tau[0]), raw_rows=(int(first), int(last)),
                                rows=_rows_within(tau, t_from, np.nextafter(t[last] + half, np.inf)),
                                note=note))

    signals = (("x", chk.x, options.outlier_floor_m, "m"), ("y", chk.y, options.outlier_floor_m, "m"),
               ("yaw", chk.yaw, options.outlier_floor_rad, "rad"))
    for role, values, floor, unit in signals:
        for first, last, returned in pose_outliers(values, options.outlier_factor, floor):
            step = float(values[last] - values[first])
            what = (f"{raw.fmt.column(role)} leaves its course at raw row {first + 1} and comes "
                    f"back at row {last}" if returned else
                    f"{raw.fmt.column(role)} steps by {step:+.4g} {unit} at raw row {first + 1} "
                    f"and keeps the step")
            if role == "yaw" and not returned:   # the heading stays off: vx, vy rotate by it
                last = len(t) - 1
                what += " (psi, vx and vy carry it to the end of the log)"
            add("pose_outlier", first, last, t[first] - half,
                f"{what}: a frame step off the running median of the steps by more than "
                f"max({options.outlier_factor:g} x the log's 99th-percentile step, {floor:g} {unit}), "
                f"a motion-capture glitch; the frames are kept as recorded")
    if raw.unterminated:
        last = len(t) - 1
        t_from = t[last] - half
        if chk.starts[-1] == last and chk.starts.size >= 2:   # the last packet starts there
            t_from = min(t_from, packet_t[-2] - 0.5 * raw.fmt.wheel_speed_window_s)
        add("truncated", last, last, t_from,
            "the file's last line has no newline: the file may be cut short inside its last row")
    return segments


def _segments(chk: _Checked, packet_t: np.ndarray, late: np.ndarray, deadman: np.ndarray | None,
              tau: np.ndarray, options: ConvertOptions) -> list[Segment]:
    """Step 9: flagged segments from the raw packets (dead-man runs, gaps, late packets), mapped to rows."""
    starts = chk.starts
    ends = np.r_[starts[1:] - 1, len(chk.t) - 1]                     # last raw row of each packet
    packet_end_t = np.r_[packet_t[1:], chk.t[-1]]
    segments: list[Segment] = []

    def add(kind: str, first: int, last: int, t_start: float, t_end: float, note: str) -> None:
        segments.append(Segment(kind=kind, t_start=float(t_start - tau[0]), t_end=float(t_end - tau[0]),
                                raw_rows=(int(starts[first]), int(ends[last])),
                                rows=_rows_within(tau, t_start, t_end), note=note))

    if deadman is not None:
        for first, last in _runs(deadman == 0):
            where = ("before the first engage" if first == 0 else
                     "after the last release" if last == starts.size - 1 else "drop while driving")
            add("deadman", first, last, packet_t[first], packet_end_t[last],
                f"dead-man released ({where}): throttle_cmd is 0")
    for j in np.flatnonzero(np.diff(packet_t) > options.max_packet_gap_s):
        add("packet_gap", j, j, packet_t[j], packet_t[j + 1],
            f"no on-board packet for {packet_t[j + 1] - packet_t[j]:.3f} s "
            f"(max_packet_gap_s = {options.max_packet_gap_s})")
    for j in np.flatnonzero(late):
        add("clock", j, j, packet_t[j], packet_end_t[j],
            f"packet arrival disagrees with its stamp by more than {options.max_clock_residual_s} s")
    return segments


def convert(raw: RawLog, *, episode: int = 0, options: ConvertOptions = ConvertOptions()) -> TidyLog:
    """Convert one raw log into a tidy episode at ``options.rate_hz`` (steps 1-9 of the module docstring).

    Raises :class:`LogFormatError` for a log that breaks its format or is too
    short for two control steps.
    """
    fmt = raw.fmt
    # 1, 2, 4: validate, unwrap the yaw, detect the packets
    chk = validate(raw, options)
    t = chk.t
    pose_rate = 1.0 / chk.pose_clock["stamp_dt_median_s"]
    if options.rate_hz > pose_rate * (1 + 1e-3):
        raise raw.error(f"control rate {options.rate_hz:g} Hz is above the log's pose rate "
                        f"({pose_rate:.4g} Hz): rows between the frames would be invented")
    # 3: motion-capture point -> centre of mass, in the motion-capture body frame
    f, l = fmt.pose_point_forward_m, fmt.pose_point_left_m
    x_com = chk.x - (f * np.cos(chk.yaw) - l * np.sin(chk.yaw))
    y_com = chk.y - (f * np.sin(chk.yaw) + l * np.cos(chk.yaw))
    psi = chk.yaw + fmt.yaw_offset_rad
    # 5: clock alignment (packet clock -> pose clock)
    packet_t, late, clock = _align_clocks(raw, chk, options)
    has_wheel = fmt.has("wheel_speed")
    wheel_t = packet_t - 0.5 * fmt.wheel_speed_window_s

    # 8: control grid over the span where every output is defined
    half = 0.5 * options.sg_window_s
    t_lo = max(t[0] + half, packet_t[0])
    t_hi = min(t[-1] - half, wheel_t[-1]) if has_wheel else t[-1] - half
    n_rows = int(math.floor((t_hi - t_lo) * options.rate_hz + 1e-9)) + 1 if t_hi >= t_lo else 0
    if n_rows < 2:
        raise raw.error(f"too short: the span with pose (+/-{half} s of filter window) and on-board "
                        f"data, {max(t_hi - t_lo, 0.0):.3f} s, holds fewer than two control steps "
                        f"at {options.rate_hz} Hz")
    t_out = np.arange(n_rows) / options.rate_hz
    tau = t_lo + t_out

    # 6: Savitzky-Golay fit on the pose frame times, body-frame velocities
    try:
        fit, rate = local_polynomial(t, np.column_stack([x_com, y_com, psi]), tau, half, options.sg_order)
    except ValueError as exc:
        raise raw.error(f"pose too sparse for the differentiation filter: {exc}",
                        role="pose_time") from None
    x_k, y_k, psi_k = fit.T
    xdot, ydot, r_k = rate.T
    vx = np.cos(psi_k) * xdot + np.sin(psi_k) * ydot
    vy = -np.sin(psi_k) * xdot + np.cos(psi_k) * ydot
    recorded, recorded_segments = {}, []
    if chk.pose_signals:
        vx, vy, r_k, recorded, recorded_segments = _recorded_motion(
            raw, chk, psi, tau, (vx, vy, r_k), options)

    # 7: on-board signals: commands held, measurements interpolated
    held = np.searchsorted(packet_t, tau, side="right") - 1          # latest packet at or before tau
    per_packet = {role: v[chk.starts] for role, v in chk.onboard.items()}
    deadman = per_packet.get("deadman")
    gate = deadman[held] if deadman is not None else 1.0
    columns: dict[str, np.ndarray] = {
        "t": t_out, "episode": np.full(n_rows, episode, dtype=np.int64),
        "x": x_k, "y": y_k, "psi": psi_k, "vx": vx, "vy": vy, "r": r_k}
    if has_wheel:                       # no encoder: no wheel-speed columns (never invented)
        wheel_speed = np.interp(tau, wheel_t, per_packet["wheel_speed"])
        columns["omega"] = wheel_speed / fmt.wheel_radius_m
        columns["wheel_speed"] = wheel_speed
    if "yaw_rate_imu" in per_packet:
        columns["r_imu"] = np.interp(tau, packet_t, per_packet["yaw_rate_imu"])
    columns["delta_cmd"] = per_packet["steering"][held] + 0.0     # + 0.0 turns a recorded -0.0 into 0.0
    columns["throttle_cmd"] = per_packet["throttle"][held] * gate + 0.0

    # 9: flagged segments
    segments = (_segments(chk, packet_t, late, deadman, tau, options)
                + _raw_segments(raw, chk, packet_t, tau, options) + recorded_segments)
    flag_mask = np.zeros(n_rows, dtype=np.int64)
    for seg in segments:
        if seg.rows is not None:
            flag_mask[seg.rows[0]: seg.rows[1] + 1] |= FLAGS[seg.kind]
    columns["flag_mask"] = flag_mask

    used = (t >= tau[0] - half) & (t <= tau[-1] + half)
    provenance = {
        "episode": episode, "source": raw.source, "from_file": raw.first_line is not None,
        "sha256": raw.sha256, "bytes": raw.bytes, "registry_path": raw.registry_path,
        "car": fmt.car, "surface": raw.surface, "format": fmt.to_dict(), "options": asdict(options),
        "t0_pose_clock_s": float(tau[0]), "rows": n_rows, "duration_s": float(t_out[-1]),
        "rate_hz": options.rate_hz,
        "pose": {"rows": int(len(t)), **chk.pose_clock},
        "packets": {"count": int(chk.starts.size), "placeholder_rows": chk.placeholder_rows,
                    "median_period_s": float(np.median(np.diff(packet_t))),
                    "max_period_s": float(np.max(np.diff(packet_t)))},
        "clock": clock,
        "measured": {"wheel_speed": has_wheel,
                     "velocity": (f"recorded ({fmt.velocity_frame} frame)" if fmt.velocity_frame
                                  else "differentiated pose"),
                     "yaw_rate": "recorded" if fmt.has("yaw_rate") else "differentiated pose",
                     **recorded},
        "trimmed": {
            "note": "raw data outside the control grid (filter half-window, on-board span)",
            "pose_rows_before": int(np.argmax(used)),
            "pose_rows_after": int(len(t) - 1 - np.flatnonzero(used)[-1]),
            "packets_before_first_hold": int(held[0]),
            "packets_after_last_hold": int(chk.starts.size - 1 - held[-1]),
        },
        "segments": [asdict(s) for s in segments],
    }
    return TidyLog(data=pd.DataFrame(columns), segments=tuple(segments), provenance=provenance)


def _recorded_motion(raw: RawLog, chk: _Checked, psi: np.ndarray, tau: np.ndarray,
                     derived: tuple[np.ndarray, np.ndarray, np.ndarray], options: ConvertOptions):
    """Step 6 with recorded velocities and yaw rate: ``(vx, vy, r, record, segments)`` at ``tau``.

    ``derived``: the pose derivatives' ``(vx, vy, r)`` at ``tau``, kept for what the format
    does not record. The yaw rate's wrap spikes are unwrapped, samples that disagree with the
    pose's yaw rate skipped (both flagged); the point velocity is shifted to the CoM and rotated
    into the body frame per frame; both are smoothed with the filter of the pose.
    """
    fmt, t, sig = raw.fmt, chk.t, chk.pose_signals
    half, order = 0.5 * options.sg_window_s, options.sg_order
    vx, vy, r_k = derived
    _, r_pose = local_polynomial(t, psi[:, None], t, half, order)   # the pose's yaw rate per frame
    r_pose = r_pose[:, 0]
    record: dict[str, Any] = {}
    segments: list[Segment] = []
    r_frames = r_pose
    if "yaw_rate" in sig:
        r_raw = sig["yaw_rate"]
        turn = 2 * math.pi * fmt.pose_rate_hz           # yaw rate of one full turn per frame
        wraps = np.round(r_raw / turn)
        r_rec = r_raw - wraps * turn
        spike = np.abs(r_rec - r_pose) > options.max_yaw_rate_error
        wraps = np.where(spike, 0.0, wraps)      # a glitch is not a wrap, whatever its size
        record.update(yaw_rate_wraps=int(np.count_nonzero(wraps)),
                      yaw_rate_spikes=int(np.count_nonzero(spike)),
                      yaw_rate_max_abs_raw=float(np.max(np.abs(r_raw))))
        for kind, mask, note in (
                ("yaw_rate_wrap", wraps != 0,
                 f"recorded yaw rate {fmt.column('yaw_rate')} taken across the +/-pi wrap of the "
                 f"yaw (|value| > pi x {fmt.pose_rate_hz:g} Hz): unwrapped by a multiple of "
                 f"2 pi x {fmt.pose_rate_hz:g} rad/s"),
                ("yaw_rate_spike", spike,
                 f"recorded yaw rate {fmt.column('yaw_rate')} more than "
                 f"{options.max_yaw_rate_error:g} rad/s off the pose's yaw rate: the sample is "
                 f"skipped")):
            for first, last in _runs(mask):
                segments.append(Segment(
                    kind=kind, t_start=float(t[first] - tau[0]), t_end=float(t[last] - tau[0]),
                    raw_rows=(int(first), int(last)),
                    rows=_rows_within(tau, t[first] - half, np.nextafter(t[last] + half, np.inf)),
                    note=note))
        keep = ~spike
        r_frames = np.where(keep, r_rec, r_pose)
        # a glitch longer than the filter's window leaves control times with too few recorded
        # samples: there the pose's yaw rate stands in (rows flagged yaw_rate_spike above)
        count = (np.searchsorted(t[keep], tau + half, side="right")
                 - np.searchsorted(t[keep], tau - half, side="left"))
        enough = count >= order + 1
        r_k = np.array(r_k, dtype=float, copy=True)
        if enough.any():
            r_k[enough] = local_polynomial(t[keep], r_rec[keep, None], tau[enough], half,
                                           order)[0][:, 0]
        record.update(yaw_rate_from_pose_rows=int(np.count_nonzero(~enough)))
    frame = fmt.velocity_frame
    if frame is not None:
        psi_m = chk.yaw
        if frame == "world":
            vxw, vyw = sig["vx_world"], sig["vy_world"]
        else:                             # motion-capture body frame -> lab frame
            vxw = np.cos(psi_m) * sig["vx_body"] - np.sin(psi_m) * sig["vy_body"]
            vyw = np.sin(psi_m) * sig["vx_body"] + np.cos(psi_m) * sig["vy_body"]
        _check_velocity_frame(raw, chk, vxw, vyw, half, order)
        f, l = fmt.pose_point_forward_m, fmt.pose_point_left_m
        dx, dy = f * np.cos(psi_m) - l * np.sin(psi_m), f * np.sin(psi_m) + l * np.cos(psi_m)
        vxw, vyw = vxw + r_frames * dy, vyw - r_frames * dx     # v_com = v_point - r x d
        body = np.column_stack([np.cos(psi) * vxw + np.sin(psi) * vyw,
                                -np.sin(psi) * vxw + np.cos(psi) * vyw])
        vx, vy = local_polynomial(t, body, tau, half, order)[0].T
    return vx, vy, r_k, record, segments


#: a pose rate the stamps give that is further than this factor from the declared one is a
#: wrong declaration (not jitter, which the frame grid absorbs).
MAX_RATE_RATIO = 1.25

#: recorded velocities further than this from the pose's (RMS over the frames, as a fraction of
#: the pose speed's RMS) are in another frame than the format declares, or wrong.
MAX_VELOCITY_MISMATCH = 0.3


def _check_velocity_frame(raw: RawLog, chk: _Checked, vxw: np.ndarray, vyw: np.ndarray,
                          half: float, order: int) -> None:
    """``LogFormatError`` when the recorded velocities of the motion-capture point, read in the
    declared frame and turned into the lab frame (``vxw, vyw``, m/s per frame), disagree with
    the pose's differences (the point's filtered derivative) by more than
    :data:`MAX_VELOCITY_MISMATCH` of the speed; the message says how well the other frame would
    fit. A car that hardly moves (pose speed RMS below 0.1 m/s) is not judged."""
    fmt, t = raw.fmt, chk.t
    _, v_pose = local_polynomial(t, np.column_stack([chk.x, chk.y]), t, half, order)
    speed = float(np.sqrt(np.mean(np.sum(v_pose ** 2, axis=1))))
    if not speed > 0.1:
        return
    off = float(np.sqrt(np.mean((vxw - v_pose[:, 0]) ** 2 + (vyw - v_pose[:, 1]) ** 2))) / speed
    if off <= MAX_VELOCITY_MISMATCH:
        return
    declared = fmt.velocity_frame
    c, s_ = np.cos(chk.yaw), np.sin(chk.yaw)
    if declared == "world":        # the same numbers read as body-frame velocities
        a, b = c * vxw - s_ * vyw, s_ * vxw + c * vyw
    else:                          # undo the rotation: the recorded numbers as world-frame
        a, b = c * vxw + s_ * vyw, -s_ * vxw + c * vyw
    other = float(np.sqrt(np.mean((a - v_pose[:, 0]) ** 2 + (b - v_pose[:, 1]) ** 2))) / speed
    pair = [fmt.column(r) for r in ("vx_" + declared, "vy_" + declared)]
    other_frame = "body" if declared == "world" else "world"
    raise raw.error(f"the recorded velocities {pair}, declared {declared}-frame, disagree with "
                    f"the pose's: RMS difference {off:.0%} of the pose speed (RMS {speed:.3g} "
                    f"m/s; at most {MAX_VELOCITY_MISMATCH:.0%} is accepted); read as "
                    f"{other_frame}-frame they would differ by {other:.0%}: check the format's "
                    f"roles (vx_{declared}, vy_{declared} or vx_{other_frame}, vy_{other_frame})")

#: the sidecar's schema; version 2 records the CSV's SHA-256 (``csv_sha256``).
SCHEMA = "drift.logs tidy dataset, version 2"
#: sidecars written before the CSV's hash was recorded: read, but the pair cannot be checked.
SCHEMA_UNCHECKED = "drift.logs tidy dataset, version 1"


def sidecar(logs: Sequence[TidyLog]) -> dict[str, Any]:
    """The JSON sidecar of a dataset made of ``logs``: columns, flags, processing, every episode's provenance."""
    steps = __doc__.split("carry the same numbers):", 1)[1].split("Nothing here", 1)[0]
    steps = steps.replace("**", "").replace("``", "")
    return {
        "schema": SCHEMA,
        "generated_by": f"drift {drift.__version__}, drift.logs.adapter.convert",
        "columns": {name: COLUMN_UNITS[name] for name in logs[0].data.columns},
        "flags": dict(FLAGS),
        "processing": " ".join(steps.split()),
        "episodes": [dict(log.provenance) for log in logs],
    }


def dataset_name(raw_paths: Sequence[str | os.PathLike[str]]) -> str:
    """The default name (file stem) of the dataset converted from ``raw_paths``: the input's
    stem for one file, ``<first>_to_<last>`` for several (so that datasets converted one log at a
    time have names of their own, and ``--heldout run_2.csv`` names one of them)."""
    stems = [Path(p).stem for p in raw_paths]
    if not stems:
        raise ValueError("dataset_name: no raw file")
    return stems[0] if len(stems) == 1 else f"{stems[0]}_to_{stems[-1]}"


def write_tidy(logs: Sequence[TidyLog], out_dir: str | os.PathLike[str],
               name: str = "dataset") -> tuple[Path, Path]:
    """Write ``out_dir/<name>.csv`` (all episodes) and ``out_dir/<name>.json`` (sidecar) as one unit.

    The CSV holds float64 values in round-trip precision; the sidecar holds the
    CSV's SHA-256 (``csv_sha256``), which :func:`read_tidy` checks, and both are
    replaced together (:func:`drift.paths.atomic_write_files`: either both or
    neither). Raises ``ValueError`` for no logs, repeated episode numbers,
    episodes with different columns, or an output file that is one of the
    episodes' raw files (the raw file is never written).
    """
    import hashlib

    from drift.paths import atomic_write_files
    if not logs:
        raise ValueError("write_tidy: no episodes to write")
    episodes = [int(log.data["episode"].iloc[0]) for log in logs]
    if len(set(episodes)) != len(episodes):
        raise ValueError(f"write_tidy: episode numbers repeat: {episodes}")
    columns = list(logs[0].data.columns)
    for log in logs[1:]:
        if list(log.data.columns) != columns:
            raise ValueError(f"write_tidy: episode {int(log.data['episode'].iloc[0])} has columns "
                             f"{list(log.data.columns)}, episode {episodes[0]} has {columns}")
    out_dir = Path(out_dir)
    meta = sidecar(logs)
    for episode in meta["episodes"]:
        if episode["from_file"]:  # written relative to the sidecar, so the dataset can move
            episode["source"] = Path(os.path.relpath(Path(episode["source"]).resolve(),
                                                     out_dir.resolve())).as_posix()
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "is a file, not a directory", str(out_dir))
    csv_path, json_path = out_dir / f"{name}.csv", out_dir / f"{name}.json"
    for log in logs:
        source = Path(log.provenance["source"])
        if log.provenance["from_file"] and source.exists():
            for target in (csv_path, json_path):
                if target.exists() and os.path.samefile(source, target):
                    raise ValueError(f"{target}: the output would overwrite the raw input "
                                     f"{log.provenance['source']}; choose another --out or --name")
    foreign = _not_a_previous_pair(csv_path, json_path)
    if foreign is not None:
        raise ValueError(f"{foreign}: exists and is not part of a dataset written by drift logs "
                         f"convert ({csv_path.name} with its sidecar {json_path.name}, which "
                         f"records the CSV's hash), so it is left as it is; choose another --out "
                         f"or --name")
    table = pd.concat([log.data for log in logs], ignore_index=True)
    csv_bytes = table.to_csv(index=False).encode("utf-8")
    meta = {"csv_sha256": hashlib.sha256(csv_bytes).hexdigest(), **meta}
    atomic_write_files({csv_path: csv_bytes,
                        json_path: (json.dumps(meta, indent=2) + "\n").encode("utf-8")})
    return csv_path, json_path


def _not_a_previous_pair(csv_path: Path, json_path: Path) -> Path | None:
    """The file among ``csv_path``, ``json_path`` that a new dataset would replace although no
    earlier :func:`write_tidy` wrote it (None when both are absent or are such a pair). A pair
    is recognised by its sidecar: a JSON object of this schema whose ``csv_sha256`` is the
    CSV's hash (a version-1 sidecar, which records none, with any CSV beside it)."""
    import hashlib

    if not csv_path.exists() and not json_path.exists():
        return None
    try:
        meta = json.loads(json_path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return json_path if json_path.exists() else csv_path
    if not isinstance(meta, dict) or meta.get("schema") not in (SCHEMA, SCHEMA_UNCHECKED):
        return json_path
    if not csv_path.exists() or meta.get("schema") == SCHEMA_UNCHECKED:
        return None
    try:
        same = hashlib.sha256(csv_path.read_bytes()).hexdigest() == meta.get("csv_sha256")
    except OSError:
        return csv_path
    return None if same else csv_path

def read_tidy(csv_path: str | os.PathLike[str]) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a dataset written by :func:`write_tidy`: (table, sidecar). The sidecar sits beside the CSV.

    The pair is checked: ``ValueError`` when the sidecar is not valid JSON, lacks
    the CSV's hash or records another hash than the CSV's (the two files are not
    from one conversion). A version-1 sidecar (:data:`SCHEMA_UNCHECKED`, written
    before the hash was recorded) is read unchecked: convert again for a pair
    that can be checked.
    """
    import hashlib

    csv_path = Path(csv_path)
    json_path = csv_path.with_suffix(".json")
    try:
        meta = json.loads(json_path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{json_path}: the sidecar of {csv_path.name} is not valid JSON: {exc}") from None
    data = csv_path.read_bytes()
    if not isinstance(meta, dict):
        raise ValueError(f"{json_path}: the sidecar of {csv_path.name} is not a JSON object")
    recorded = meta.get("csv_sha256")
    if recorded is None and meta.get("schema") == SCHEMA_UNCHECKED:
        recorded = hashlib.sha256(data).hexdigest()       # nothing to check it against
    if recorded is None:
        raise ValueError(f"{json_path}: the sidecar records no csv_sha256, so it cannot be matched "
                         f"with {csv_path.name}; convert the raw logs again")
    actual = hashlib.sha256(data).hexdigest()
    if recorded != actual:
        raise ValueError(f"{csv_path}: does not match its sidecar {json_path.name} (sidecar: "
                         f"sha256 {recorded[:12]}..., CSV: {actual[:12]}...): the pair was not "
                         f"written together; convert the raw logs again")
    table = pd.read_csv(io.BytesIO(data), dtype={"episode": np.int64, "flag_mask": np.int64})
    return table, meta


def convert_file(path: str | os.PathLike[str], fmt: LogFormat, *, episode: int = 0,
                 surface: str | None = None, options: ConvertOptions = ConvertOptions()) -> TidyLog:
    """:func:`drift.logs.raw.read_raw` then :func:`convert`."""
    from drift.logs.raw import read_raw
    return convert(read_raw(path, fmt, surface=surface), episode=episode, options=options)
