"""What the simulated car's sensors add to the truth: motion-capture noise, encoder steps, clock jitter.

:class:`SensorModel` is a frozen value; the two named presets are

========  ============  =============  ==========  ===========  ============  ===========
preset    pose noise    yaw noise      gyro noise  pose stamp   packet stamp  wheel speed
          (m, per axis) (rad)          (rad/s)     jitter (s)   jitter (s)    step (m/s)
========  ============  =============  ==========  ===========  ============  ===========
``LOW``   0.0005        0.002          0.02        0.001        0.0005        format's (0.0413)
``HIGH``  0.005         0.02           0.1         0.002        0.0005        format's (0.0413)
========  ============  =============  ==========  ===========  ============  ===========

Where the numbers come from (the DART dataset README, ``datasets/dart-jetracer``):

* **LOW**, motion-capture-like. The README gives no Vicon noise figure, but it
  bounds it: on the tape-and-tile circles the second difference of vx at
  20 Hz has a std of 0.0074 m/s after the adapter's filter. White velocity
  noise of std s gives ``sqrt(6) s`` in a second difference, so the filter's
  velocity noise is at most 0.003 m/s (the rest is real motion). Through the
  adapter's Savitzky-Golay derivative (cubic, 0.21 s) a pose noise of 0.5 mm
  per frame gives about 0.004 m/s (:meth:`SensorModel.estimate_std`): the
  same order, so 0.5 mm and the matching 0.002 rad are a fair,
  slightly pessimistic Vicon. The README says the pose stamps stay within
  2 ms of the uniform frame line: uniform jitter of +/-1 ms. The gyro
  correlates with the Vicon yaw rate at 0.89-0.98; most of that gap is its
  30-50 ms lag (adapter docstring), so the gyro noise itself is small
  (0.02 rad/s).
* **HIGH**, a worse lab (a cheaper tracking system, or odometry-grade pose):
  ten times the pose and yaw noise, a noisier gyro, +/-2 ms stamp jitter.
* **Encoder**: the DART encoder counts 10 detections per motor revolution
  over 0.1 s (ratio 11/39, R = 0.0233 m), a step of 0.0413 m/s of wheel
  surface speed, and cannot tell the direction (it reads |omega| R).
  ``wheel_quantum=None`` takes the step from the log format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np

from drift.logs.adapter import ConvertOptions, local_polynomial
from drift.logs.formats import LogFormat


@dataclass(frozen=True)
class SensorModel:
    """Noise and timing imperfections of the simulated car's recorder (module docstring: presets).

    Parameters
    ----------
    pose_noise_m : std of the motion-capture position noise, per axis and frame (m); white.
    yaw_noise_rad : std of the motion-capture yaw noise per frame (rad); white.
    wheel_quantum : encoder step of the wheel surface speed (m/s); ``None``: the
        format's ``wheel_speed_step``; ``0``: no quantization.
    imu_noise_rad_s : std of the on-board gyro yaw-rate noise per packet (rad/s).
    stamp_jitter_s : half-width of the uniform jitter of the pose time stamps (s);
        the frames themselves stay on the uniform grid, as motion capture does.
    packet_jitter_s : half-width of the uniform jitter of the packet time stamps (s).
    yaw_bias_rad : constant error of the recorded yaw (rad): the motion-capture
        body set up a little off the car's axis, so the adapter's body frame is
        turned by this angle (``vy`` picks up about ``-vx * bias``). Default 0.
    wheel_speed_scale : factor on the recorded wheel speed (an encoder or
        wheel-radius calibration error, e.g. 1.02 for 2 % high). Default 1.

    name : label written into the logs' source line.

    The two biases are the "small sensor bias" of a robustness test; the
    presets have none.
    """

    pose_noise_m: float = 0.0005
    yaw_noise_rad: float = 0.002
    wheel_quantum: float | None = None
    imu_noise_rad_s: float = 0.02
    stamp_jitter_s: float = 0.001
    packet_jitter_s: float = 0.0005
    yaw_bias_rad: float = 0.0
    wheel_speed_scale: float = 1.0
    name: str = "custom"

    def __post_init__(self) -> None:
        for name in ("pose_noise_m", "yaw_noise_rad", "imu_noise_rad_s", "stamp_jitter_s",
                     "packet_jitter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SensorModel.{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.yaw_bias_rad, (int, float)) and math.isfinite(self.yaw_bias_rad)
                and abs(self.yaw_bias_rad) < 0.5):
            raise ValueError(f"SensorModel.yaw_bias_rad must be finite and below 0.5 rad in size, "
                             f"got {self.yaw_bias_rad!r}")
        if not (isinstance(self.wheel_speed_scale, (int, float)) and
                math.isfinite(self.wheel_speed_scale) and 0.5 <= self.wheel_speed_scale <= 2.0):
            raise ValueError(f"SensorModel.wheel_speed_scale must be in [0.5, 2], got "
                             f"{self.wheel_speed_scale!r}")
        q = self.wheel_quantum
        if q is not None and not (isinstance(q, (int, float)) and math.isfinite(q) and q >= 0):
            raise ValueError(f"SensorModel.wheel_quantum must be None or a finite number >= 0 "
                             f"(m/s), got {q!r}")

    def quantum(self, fmt: LogFormat) -> float:
        """Encoder step in m/s for a recorder in format ``fmt`` (0: continuous)."""
        if self.wheel_quantum is None:
            return float(fmt.wheel_speed_step or 0.0)
        return float(self.wheel_quantum)

    def estimate_std(self, fmt: LogFormat, options: ConvertOptions = ConvertOptions()
                     ) -> dict[str, float]:
        """Std of the adapter's estimates of ``vx, vy`` (m/s), ``r``, ``omega`` (rad/s) from this noise.

        The adapter's velocity is a linear function of the pose samples in its
        window: the derivative of the local polynomial (``local_polynomial``),
        ``v = sum_i w_i p_i``, so white pose noise of std ``s`` gives
        ``s ||w||`` (rotation to the body frame keeps it, for both ``vx`` and
        ``vy``). ``w`` is computed here by feeding the filter unit impulses on
        the frame grid (frames half a frame off the evaluation time, as the
        simulated car records them). With the default 0.21 s window the
        window's edges then fall on frames, and rounding decides whether the
        adapter uses 20, 21 or 22 of them; the 22-frame gain is used here (the
        20-frame gain is 16 % higher). The wheel speed's rounding error is
        uniform over one step: ``q / sqrt(12)``, over the wheel radius.
        """
        rate = fmt.pose_rate_hz
        half = 0.5 * options.sg_window_s
        n_side = int(math.floor(half * rate + 0.5))
        t = (np.arange(-n_side, n_side) + 0.5) / rate
        _, weights = local_polynomial(t, np.eye(t.size), np.zeros(1), half, options.sg_order)
        gain = float(np.linalg.norm(weights))
        quantum = self.quantum(fmt)
        return {"vx": self.pose_noise_m * gain, "vy": self.pose_noise_m * gain,
                "r": self.yaw_noise_rad * gain,
                "omega": quantum / math.sqrt(12.0) / fmt.wheel_radius_m}

    def as_dict(self) -> dict[str, float | str | None]:
        """Plain JSON-ready dict of the fields."""
        return {"name": self.name, "pose_noise_m": self.pose_noise_m,
                "yaw_noise_rad": self.yaw_noise_rad, "wheel_quantum": self.wheel_quantum,
                "imu_noise_rad_s": self.imu_noise_rad_s, "stamp_jitter_s": self.stamp_jitter_s,
                "packet_jitter_s": self.packet_jitter_s, "yaw_bias_rad": self.yaw_bias_rad,
                "wheel_speed_scale": self.wheel_speed_scale}


#: motion-capture-like recorder (module docstring: where the numbers come from).
LOW = SensorModel(pose_noise_m=0.0005, yaw_noise_rad=0.002, imu_noise_rad_s=0.02,
                  stamp_jitter_s=0.001, packet_jitter_s=0.0005, name="low")
#: a worse recorder: ten times the pose noise.
HIGH = SensorModel(pose_noise_m=0.005, yaw_noise_rad=0.02, imu_noise_rad_s=0.1,
                   stamp_jitter_s=0.002, packet_jitter_s=0.0005, name="high")
#: presets by name.
SENSOR_PRESETS: Mapping[str, SensorModel] = MappingProxyType({"low": LOW, "high": HIGH})


def get_sensor(name_or_model: str | SensorModel) -> SensorModel:
    """A preset by name (``"low"``, ``"high"``) or the :class:`SensorModel` itself."""
    if isinstance(name_or_model, SensorModel):
        return name_or_model
    if isinstance(name_or_model, str) and name_or_model in SENSOR_PRESETS:
        return SENSOR_PRESETS[name_or_model]
    raise ValueError(f"unknown sensor noise level {name_or_model!r}; presets are "
                     f"{sorted(SENSOR_PRESETS)} (or pass a SensorModel)")
