"""Trajectories written as a lab recorder would write them: the adapter's inverse, for simulated cars.

:func:`render_dart` takes a centre-of-mass trajectory at the pose rate and the
on-board packets, and produces the :class:`~drift.logs.raw.RawLog` a DART-style
recorder would have written: pose of the motion-capture point (offset from the
CoM), yaw wrapped to (-pi, pi], packets held in the pose rows until the next
one arrives, placeholder rows before the first packet, the packet clock on the
car's own clock, and the wheel speed quantized to the encoder step. A
simulated car returns this from :meth:`~drift.logs.live.LiveCar.run`, so its
episodes go through the same adapter as the real car's.

:func:`steady_motion` renders the analytic trajectory of constant body
velocities (a circle, or a line when ``r = 0``), the ground truth the adapter
is tested against.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from drift.logs.formats import DART, LogFormat
from drift.logs.raw import RawLog


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to (-pi, pi]: ``pi - (pi - a) mod 2 pi``."""
    return math.pi - np.mod(math.pi - np.asarray(a, dtype=np.float64), 2 * math.pi)


def render_dart(t: np.ndarray, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
                packet_t: np.ndarray, steering: np.ndarray, throttle: np.ndarray,
                wheel_speed: np.ndarray, *, deadman: np.ndarray | None = None,
                yaw_rate_imu: np.ndarray | None = None, clock_offset_s: float = 1.7e9,
                fmt: LogFormat = DART, source: str = "synthetic log") -> RawLog:
    """The raw log a recorder in format ``fmt`` writes for this motion.

    Inputs: ``t`` [N] pose frame times (pose clock, s, increasing); ``x``,
    ``y`` [N] CoM position (m); ``psi`` [N] heading of the car's axis (rad,
    continuous); ``packet_t`` [P] packet stamps on the pose clock (s,
    increasing) with ``steering``, ``throttle`` (normalized), ``wheel_speed``
    (m/s surface speed averaged over the encoder window), ``deadman`` (0/1,
    default 1) and ``yaw_rate_imu`` (rad/s, default 0) per packet.
    ``clock_offset_s``: pose clock minus on-board clock.

    Steps: (1) motion-capture yaw ``psi_m = psi - yaw_offset_rad``, point
    ``= CoM + R(psi_m) (f, l)``, yaw column wrapped to (-pi, pi]; (2) packet j
    is held in every row with ``t >= packet_t[j]`` until packet j + 1 arrives;
    rows before the first packet get the placeholder clock value and zeros;
    (3) wheel speed rounded to ``fmt.wheel_speed_step``; (4) every value
    divided by the format's scale, so the adapter's scale gives it back.
    The format must have a ``packet_time`` column.
    """
    t, x, y, psi = (np.asarray(a, dtype=np.float64) for a in (t, x, y, psi))
    packet_t = np.asarray(packet_t, dtype=np.float64)
    p = packet_t.size
    if not fmt.has("packet_time"):
        raise ValueError(f"render_dart: format {fmt.name!r} has no packet_time column")
    per_packet = {
        "steering": np.asarray(steering, dtype=np.float64),
        "throttle": np.asarray(throttle, dtype=np.float64),
        "wheel_speed": np.asarray(wheel_speed, dtype=np.float64),
        "deadman": np.ones(p) if deadman is None else np.asarray(deadman, dtype=np.float64),
        "yaw_rate_imu": np.zeros(p) if yaw_rate_imu is None else np.asarray(yaw_rate_imu, dtype=np.float64),
    }
    for name, values in per_packet.items():
        if values.shape != (p,):
            raise ValueError(f"render_dart: {name} has shape {values.shape}, packet_t has ({p},)")
    for name, values in (("x", x), ("y", y), ("psi", psi)):
        if values.shape != t.shape:
            raise ValueError(f"render_dart: {name} has shape {values.shape}, t has {t.shape}")
    if fmt.wheel_speed_step:
        per_packet["wheel_speed"] = np.round(per_packet["wheel_speed"] / fmt.wheel_speed_step) * fmt.wheel_speed_step
    # 1: CoM -> motion-capture point
    psi_m = psi - fmt.yaw_offset_rad
    f, l = fmt.pose_point_forward_m, fmt.pose_point_left_m
    columns = {
        "pose_time": t,
        "x": x + f * np.cos(psi_m) - l * np.sin(psi_m),
        "y": y + f * np.sin(psi_m) + l * np.cos(psi_m),
        "yaw": wrap_angle(psi_m) if fmt.yaw_wrapped else psi_m,
    }
    # 2: zero-order hold of the packets into the pose rows
    held = np.searchsorted(packet_t, t, side="right") - 1
    before = held < 0
    held = np.maximum(held, 0)
    missing = fmt.packet_time_missing if fmt.packet_time_missing is not None else 0.0
    clock = packet_t - clock_offset_s
    columns["packet_time"] = np.where(before, missing * fmt.factor("packet_time"), clock[held])
    for role, values in per_packet.items():
        if fmt.has(role):
            columns[role] = np.where(before, 0.0, values[held])
    # 4: back to the recorder's units
    table = pd.DataFrame({fmt.column(role): columns[role] / fmt.factor(role)
                          for role in fmt.columns if role in columns})
    return RawLog(table=table, fmt=fmt, source=source)


def steady_motion(vx: float, vy: float, r: float, duration_s: float, *, fmt: LogFormat = DART,
                  steering: float = 0.0, throttle: float = 0.5, wheel_speed: float | None = None,
                  t0: float = 1.7e9, first_packet_s: float = 0.04, psi0: float = 0.3,
                  x0: float = 0.5, y0: float = -0.2, clock_offset_s: float = 1.7e9 - 30.0,
                  rng: np.random.Generator | None = None, stamp_jitter_s: float = 0.0) -> RawLog:
    """A raw log of motion with constant body velocities ``vx``, ``vy`` (m/s) and yaw rate ``r`` (rad/s).

    Analytic trajectory: ``psi = psi0 + r t``,
    ``x = x0 + (vx sin psi + vy cos psi) / r``, ``y = y0 + (vy sin psi - vx cos psi) / r``
    (the integral of ``R(psi) (vx, vy)``; a straight line for ``r = 0``).
    Pose frames at ``fmt.pose_rate_hz`` from ``t0``, time stamps jittered by
    ``stamp_jitter_s`` (uniform, via ``rng``) while the frames stay on the
    uniform grid, as motion capture does; packets at ``fmt.packet_rate_hz``
    from ``t0 + first_packet_s`` with constant commands and wheel speed
    (default ``hypot(vx, vy)``).
    """
    n = int(round(duration_s * fmt.pose_rate_hz)) + 1
    frame_t = np.arange(n) / fmt.pose_rate_hz
    psi = psi0 + r * frame_t
    if r == 0.0:
        x = x0 + (vx * math.cos(psi0) - vy * math.sin(psi0)) * frame_t
        y = y0 + (vx * math.sin(psi0) + vy * math.cos(psi0)) * frame_t
    else:
        x = x0 + (vx * np.sin(psi) + vy * np.cos(psi) - vx * math.sin(psi0) - vy * math.cos(psi0)) / r
        y = y0 + (vy * np.sin(psi) - vx * np.cos(psi) - vy * math.sin(psi0) + vx * math.cos(psi0)) / r
    stamps = t0 + frame_t
    if stamp_jitter_s:
        if rng is None:
            raise ValueError("steady_motion: stamp_jitter_s needs an rng (numpy.random.Generator)")
        stamps = stamps + rng.uniform(-stamp_jitter_s, stamp_jitter_s, n)
    packet_t = t0 + first_packet_s + np.arange(0.0, duration_s - first_packet_s, 1.0 / fmt.packet_rate_hz)
    p = packet_t.size
    speed = math.hypot(vx, vy) if wheel_speed is None else wheel_speed
    return render_dart(stamps, x, y, psi, packet_t, np.full(p, steering), np.full(p, throttle),
                       np.full(p, speed), yaw_rate_imu=np.full(p, r), clock_offset_s=clock_offset_s,
                       fmt=fmt, source=f"synthetic steady motion vx={vx} vy={vy} r={r}")
