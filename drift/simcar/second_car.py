"""A second simulated car and its recorder: 30 Hz motion capture, no wheel encoder, no time stamps.

The lab issue tried the lab "as a new user would" on a second car: a larger RC car (wheelbase
0.30 m against DART's 0.17 m) whose recorder writes, at a fixed 30 Hz and without time stamps,
the motion-capture pose, the world-frame velocities and a yaw rate computed from the wrapped yaw
(so it spikes by 2 pi x 30 rad/s where the yaw wraps), and the steering and throttle in
[-1, 1]; about 40 % of the driving is in reverse. This module makes such logs from the simulator
(generated data, never a real car): :data:`SECOND_CAR` (its parameters), :data:`RECORDER`
(its :class:`~drift.logs.LogFormat`, documented in ``docs/datasets.md``), :func:`drive`
(a closed-loop run with forward and reverse stretches) and :func:`record` (the run as the
recorder writes it).

Recorder (:func:`record`), per frame ``k`` at ``t_k = k / 30`` s:

1. the motion-capture point ``pose_point_forward_m`` ahead of the CoM: position (white noise
   ``pose_noise_m``) and yaw wrapped to (-pi, pi] (noise ``yaw_noise_rad``);
2. the point's world-frame velocity ``v_com + r x d`` (noise ``velocity_noise_mps``);
3. ``yaw_rate = (yaw_k - yaw_{k-1}) 30`` of the *wrapped* recorded yaw (0 in the first row):
   the wrap spikes of the issue;
4. the commands issued at ``t_k`` (held until ``t_{k+1}``), steering with + = right (the
   format's scale -1 turns it to + = left).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from drift.logs.formats import LogFormat
from drift.logs.raw import RawLog
from drift.logs.synthetic import wrap_angle
from drift.vehicle.model import Model
from drift.vehicle.params import VehicleParams
from drift.vehicle.simulate import Trajectory, simulate
from drift.vehicle.worlds import sigma_s

#: recorder rate (Hz)
RATE_HZ = 30.0

_MASS, _LF, _LR, _WIDTH = 2.6, 0.14, 0.16, 0.19
#: the second car: a larger RC car (plausible values of a 1:8-class car, not a measured one).
SECOND_CAR = replace(
    VehicleParams(), mass=_MASS, lf=_LF, lr=_LR,
    yaw_inertia=_MASS * ((_LF + _LR) ** 2 + _WIDTH ** 2) / 12.0, wheel_radius=0.045,
    wheel_inertia=1.5e-3, steer_left=0.42, steer_right=0.42, motor_force=30.0)

#: the recorder's format: no time stamps, no encoder, recorded velocities and yaw rate.
RECORDER = LogFormat(
    name="mocap30", car="second car (simulated; wheelbase 0.30 m)",
    columns={"x": "pos_x", "y": "pos_y", "yaw": "yaw", "vx_world": "vel_x", "vy_world": "vel_y",
             "yaw_rate": "yaw_rate", "steering": "steer", "throttle": "throttle"},
    scale={"steering": -1.0},
    pose_rate_hz=RATE_HZ, packet_rate_hz=RATE_HZ, onboard_every_row=True,
    pose_point_forward_m=0.05, pose_point_left_m=0.0, yaw_offset_rad=0.0,
    description="30 Hz motion-capture recorder: no time stamps, no wheel encoder, world-frame "
                "velocities, yaw rate from the wrapped yaw, commands in every row (+ steer = right)")


def nominal_model() -> Model:
    """The second car's nominal model: Σs's effects with :data:`SECOND_CAR`'s parameters."""
    return sigma_s(SECOND_CAR)


def drive(model: Model, rng: np.random.Generator, *, duration_s: float = 40.0,
          reverse_fraction: float = 0.4, max_speed: float = 2.5,
          brake_stops: bool = False) -> Trajectory:
    """A closed-loop run of ``model`` at 30 Hz: stretches of 1.5-3.5 s, each forward or (with
    probability ``reverse_fraction``) reverse at a throttle of 0.25-0.7, with a steering target
    drawn in [-1, 1] plus a 0.3-1 Hz sine; the commands are smoothed with a 0.15 s first-order
    filter; the throttle is cut back above ``max_speed`` (m/s), and the steering turns back
    towards the origin beyond 4 m. ``brake_stops``: before a reverse stretch that follows a
    forward one (or starts the run), the driver brakes for 0.6-1.4 s at a throttle of -0.3 to
    -0.7 and rests at neutral for 0.6-1.2 s, as an RC car's speed controller asks before it
    reverses (:class:`drift.vehicle.effects.BrakeReverse`)."""
    dt = 1.0 / RATE_HZ
    steps = int(round(duration_s * RATE_HZ))
    plan, t, last = [], 0.0, 1.0
    while t < duration_s:
        length = rng.uniform(1.5, 3.5)
        sign = -1.0 if rng.uniform() < reverse_fraction else 1.0
        stretch = (sign * rng.uniform(0.25, 0.7), rng.uniform(-1, 1), rng.uniform(0.2, 0.6),
                   rng.uniform(0.3, 1.0), rng.uniform(0, 2 * math.pi))
        if brake_stops and sign < 0 < last:
            brake, pause = rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.2)
            plan.append((t, t + brake, -rng.uniform(0.3, 0.7), *stretch[1:]))
            plan.append((t + brake, t + brake + pause, 0.0, *stretch[1:]))
            t += brake + pause
        plan.append((t, t + length, *stretch))
        t, last = t + length, sign
    starts = np.array([p[0] for p in plan])
    alpha = dt / 0.15
    smoothed = np.zeros(2)

    def policy(time, x):
        seg = plan[int(np.searchsorted(starts, time, side="right")) - 1]
        _, _, throttle, steer, amp, freq, phase = seg
        steer = steer + amp * math.sin(2 * math.pi * freq * time + phase)
        if math.hypot(x.x, x.y) > 4.0:      # far out: steer back towards the origin
            bearing = math.atan2(-x.y, -x.x) - x.psi
            steer = math.copysign(1.0, math.sin(bearing)) * math.copysign(1.0, x.vx)
        if abs(x.vx) > max_speed and throttle * x.vx > 0:
            throttle *= 0.3
        smoothed[:] += alpha * (np.clip([steer, throttle], -1, 1) - smoothed)
        return float(smoothed[0]), float(smoothed[1])

    return simulate(model, {"vx": 0.0, "vy": 0.0, "r": 0.0, "omega": 0.0}, policy, dt=dt,
                    steps=steps, substeps=20)


def record(traj: Trajectory, rng: np.random.Generator, *, pose_noise_m: float = 5e-4,
           yaw_noise_rad: float = 2e-3, velocity_noise_mps: float = 0.02,
           fmt: LogFormat = RECORDER, source: str = "generated by the second-car simulator"
           ) -> RawLog:
    """The raw log :data:`RECORDER` writes for ``traj`` (module docstring, steps 1-4)."""
    x, y, psi = traj.x, traj.y, traj.psi
    vx, vy, r = traj.vx, traj.vy, traj.r
    n = len(x)
    f = fmt.pose_point_forward_m
    dx, dy = f * np.cos(psi), f * np.sin(psi)
    c, s = np.cos(psi), np.sin(psi)
    vxw = c * vx - s * vy - r * dy + velocity_noise_mps * rng.standard_normal(n)
    vyw = s * vx + c * vy + r * dx + velocity_noise_mps * rng.standard_normal(n)
    yaw = wrap_angle(psi + yaw_noise_rad * rng.standard_normal(n))
    commands = np.vstack([traj.commands, traj.commands[-1:]])       # row k: command issued at t_k
    table = pd.DataFrame({
        "pos_x": x + dx + pose_noise_m * rng.standard_normal(n),
        "pos_y": y + dy + pose_noise_m * rng.standard_normal(n),
        "yaw": yaw, "vel_x": vxw, "vel_y": vyw,
        "yaw_rate": np.r_[0.0, np.diff(yaw) * fmt.pose_rate_hz],
        "steer": commands[:, 0] / fmt.factor("steering"),
        "throttle": commands[:, 1] / fmt.factor("throttle")})
    return RawLog(table=table[[fmt.column(r) for r in fmt.columns]], fmt=fmt, source=source)
