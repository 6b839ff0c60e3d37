"""Raw log formats: a declarative description of how a lab recorder writes its logs.

Adding a format
---------------
A new recorder is described by a :class:`LogFormat` value, not by code: which
column holds which signal (its *role*), the factor that turns the column into
the unit the adapter works in, the nominal rates, where the motion-capture
point sits on the car, and the car's wheel radius. Pass it to
:func:`drift.logs.read_raw` / :func:`drift.logs.convert_file`, or save it as
JSON (:meth:`LogFormat.to_json`) and give the file to the command line:
``python -m drift logs convert RAW --format my_lab.json --out DIR``.

Roles (``columns`` maps role -> column name in the raw file):

=================  ========  ==========================================================
role               unit      meaning
=================  ========  ==========================================================
``x``, ``y``       m         position of the motion-capture point, lab frame
``yaw``            rad       heading of the motion-capture body, + counter-clockwise
``steering``       1         normalized steering command in [-1, 1], + = left
``throttle``       1         normalized throttle command in [-1, 1], before the dead-man
``pose_time``      s         optional: motion-capture time stamp of the row (one row per
                             frame). Without it the frames are taken at the declared
                             ``pose_rate_hz``: frame k at k / pose_rate_hz.
``vx_world``,      m/s       optional pair: velocity of the motion-capture point as the
``vy_world``                 recorder gives it, lab frame. Used instead of
                             differentiating the pose (then shifted to the CoM).
``vx_body``,       m/s       optional pair: the same in the motion-capture body frame
``vy_body``                  (x along the motion-capture yaw); not with the world pair.
``yaw_rate``       rad/s     optional: the recorder's yaw rate (e.g. the motion-capture
                             system's), used instead of differentiating the yaw. Wrap
                             spikes (a yaw difference taken across the +/-pi wrap:
                             |yaw_rate| > pi pose_rate_hz) are unwrapped and flagged;
                             samples that disagree with the pose are flagged and skipped.
``wheel_speed``    m/s       optional: wheel surface speed omega R from an encoder (an
                             angular speed column in rad/s is given the scale
                             ``wheel_radius_m``). Without it the tidy dataset has no
                             ``omega``/``wheel_speed`` columns and the lab leaves the
                             wheel speed out of fitting and scoring (it is never invented).
``packet_time``    s         optional: on-board clock stamp of the packet held in the
                             row; a change marks a new packet. Without it, a new
                             packet is a row where any on-board column changes (or every
                             row, with ``onboard_every_row``).
``deadman``        1         optional: dead-man switch, 1 = throttle applied, 0 = cut
``yaw_rate_imu``   rad/s     optional: on-board gyro yaw rate, + counter-clockwise
=================  ========  ==========================================================

``scale`` maps a role to the factor that multiplies the raw column to give the
unit above (e.g. ``{"x": 0.001}`` for millimetres, ``{"yaw": pi/180}`` for
degrees, ``{"steering": -1.0}`` for a recorder whose + is right). Roles not
listed have scale 1.

Pose (``x, y, yaw``, ``pose_time`` and the recorded velocity and yaw-rate roles) is
sampled at ``pose_rate_hz`` (nominal: it counts frames when ``pose_frames_uniform``, and it
is the only clock when there is no ``pose_time``; the real rates are measured from the log
and recorded in the provenance); the on-board columns
(``steering``, ``throttle``, ``wheel_speed``, ``packet_time``, ``deadman``,
``yaw_rate_imu``) arrive in packets at ``packet_rate_hz`` and are held
(zero-order) in the pose rows until the next packet. The motion-capture point
sits ``pose_point_forward_m`` ahead of and ``pose_point_left_m`` left of the
centre of mass, in the motion-capture body frame; the car's axis points
``yaw_offset_rad`` counter-clockwise of the motion-capture yaw. ``wheel_radius_m`` is
required with a ``wheel_speed`` column (it gives ``omega``) and refused without one;
``drift diagnose`` refuses a dataset whose wheel radius is not the model's.

Example: a lab that logs millimetres and degrees, with no dead-man::

    LogFormat(
        name="my-lab", car="my-car",
        columns={"pose_time": "t", "x": "px_mm", "y": "py_mm", "yaw": "yaw_deg",
                 "steering": "steer", "throttle": "thr", "wheel_speed": "omega_rad_s"},
        scale={"x": 1e-3, "y": 1e-3, "yaw": math.pi / 180, "wheel_speed": 0.05},
        pose_rate_hz=120.0, packet_rate_hz=50.0,
        pose_point_forward_m=0.0, pose_point_left_m=0.0, yaw_offset_rad=0.0,
        wheel_radius_m=0.05)

A recorder without wheel encoder or time stamps, at a fixed 30 Hz, that logs world-frame
velocities and a yaw rate with commands in every row (the simulated second car of
:mod:`drift.simcar.second_car`, whose format is ``drift.simcar.second_car.RECORDER``)::

    LogFormat(
        name="mocap30", car="second car",
        columns={"x": "pos_x", "y": "pos_y", "yaw": "yaw", "vx_world": "vel_x",
                 "vy_world": "vel_y", "yaw_rate": "yaw_rate", "steering": "steer",
                 "throttle": "throttle"},
        pose_rate_hz=30.0, packet_rate_hz=30.0, onboard_every_row=True,
        pose_point_forward_m=0.0, pose_point_left_m=0.0, yaw_offset_rad=0.0)
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

POSE_ROLES: tuple[str, ...] = ("x", "y", "yaw")
#: optional roles sampled with the pose frames (module docstring).
POSE_OPTIONAL: tuple[str, ...] = ("pose_time", "vx_world", "vy_world", "vx_body", "vy_body",
                                  "yaw_rate")
ONBOARD_REQUIRED: tuple[str, ...] = ("steering", "throttle")
ONBOARD_OPTIONAL: tuple[str, ...] = ("wheel_speed", "packet_time", "deadman", "yaw_rate_imu")
REQUIRED_ROLES: tuple[str, ...] = POSE_ROLES + ONBOARD_REQUIRED
ROLES: tuple[str, ...] = POSE_ROLES + POSE_OPTIONAL + ONBOARD_REQUIRED + ONBOARD_OPTIONAL
#: recorded velocity pairs (frame -> (x role, y role)).
VELOCITY_PAIRS: dict[str, tuple[str, str]] = {"world": ("vx_world", "vy_world"),
                                              "body": ("vx_body", "vy_body")}
#: m: the motion-capture point lies at most this far from the centre of mass (a car-sized bound).
MAX_POSE_POINT_M = 10.0


#: the fields of a :class:`LogFormat` without a default.
REQUIRED_FIELDS: tuple[str, ...] = ("name", "columns", "pose_rate_hz")
#: the defaults of the fields a recorder may not have (``packet_rate_hz`` None: the pose rate).
DEFAULTS: Mapping[str, Any] = MappingProxyType({
    "car": "", "packet_rate_hz": None, "pose_point_forward_m": 0.0, "pose_point_left_m": 0.0,
    "yaw_offset_rad": 0.0})


class LogFormatError(ValueError):
    """A raw log that does not follow its format.

    The message names the file (``source``), the data row (0-based, with the
    file line when the log came from a file) and the column; the same values
    are attributes for programs.
    """

    def __init__(self, source: str, problem: str, *, row: int | None = None,
                 column: str | None = None, line: int | None = None):
        self.source, self.problem, self.row, self.column, self.line = source, problem, row, column, line
        where = [source]
        if row is not None:
            where.append(f"row {row}" + (f" (line {line})" if line is not None else ""))
        if column is not None:
            where.append(f"column '{column}'")
        super().__init__(", ".join(where) + ": " + problem)


@dataclass(frozen=True)
class LogFormat:
    """Declarative description of a raw log format (module docstring: roles, units, example).

    Lengths in m, angles in rad, rates in Hz, times in s.
    ``wheel_speed_window_s``: the wheel speed in a packet is an average over
    this window ending at the packet stamp (0 for an instantaneous value).
    ``wheel_speed_step``: quantization step of the wheel speed in m/s (``None``
    if continuous); ``wheel_speed_unsigned``: the sensor cannot read negative
    speeds, so a negative value is corrupt. ``packet_time_missing``: the value
    of the packet clock in rows recorded before the first packet arrived
    (``None``: no such placeholder). ``yaw_wrapped``: the recorder wraps the
    yaw to (-pi, pi]. ``pose_frames_uniform``: the motion-capture frames are
    taken at a fixed rate and the time stamps jitter only by transport, so the
    adapter rebuilds the frame times from the stamps (a straight line through
    stamp against frame number, frames counted from the rounded intervals).
    ``wheel_radius_m``: m, required with a ``wheel_speed`` column, ``None`` without
    (nothing to convert). ``onboard_every_row``: the recorder writes the on-board values
    with every pose row (one loop at ``pose_rate_hz``), so each row is a packet.

    Required: ``name``, ``columns`` (the five roles ``x, y, yaw, steering, throttle`` at least)
    and ``pose_rate_hz``. Every other field has a default (:data:`DEFAULTS`, in
    ``docs/datasets.md``): ``car`` "" (unnamed), ``packet_rate_hz`` the pose rate (a recorder
    without on-board packets writes its commands with the pose rows), the motion-capture point
    at the centre of mass and the yaw offset 0 (``pose_point_forward_m``,
    ``pose_point_left_m``, ``yaw_offset_rad``: an unknown marker offset is 0 by assumption).
    """

    name: str
    columns: Mapping[str, str]
    pose_rate_hz: float
    car: str = ""
    packet_rate_hz: float | None = None
    pose_point_forward_m: float = 0.0
    pose_point_left_m: float = 0.0
    yaw_offset_rad: float = 0.0
    wheel_radius_m: float | None = None
    scale: Mapping[str, float] = field(default_factory=dict)
    wheel_speed_window_s: float = 0.0
    wheel_speed_step: float | None = None
    wheel_speed_unsigned: bool = False
    packet_time_missing: float | None = None
    yaw_wrapped: bool = True
    pose_frames_uniform: bool = False
    onboard_every_row: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if self.packet_rate_hz is None:
            object.__setattr__(self, "packet_rate_hz", self.pose_rate_hz)
        self._check_types()
        columns = dict(self.columns)
        scale = {k: float(v) for k, v in dict(self.scale).items()}
        unknown = sorted(set(columns) - set(ROLES))
        if unknown:
            raise ValueError(f"LogFormat {self.name!r}: unknown role(s) {unknown}; roles are {list(ROLES)}")
        missing = [r for r in REQUIRED_ROLES if r not in columns]
        if missing:
            raise ValueError(f"LogFormat {self.name!r}: no column given for required role(s) "
                             f"{missing}; roles are {list(ROLES)} (module drift.logs.formats: "
                             f"only x, y, yaw, steering and throttle are required)")
        for frame, pair in VELOCITY_PAIRS.items():
            if (pair[0] in columns) != (pair[1] in columns):
                raise ValueError(f"LogFormat {self.name!r}: recorded {frame}-frame velocities "
                                 f"need both roles {list(pair)}; got only "
                                 f"{[r for r in pair if r in columns]}")
        if all(r in columns for pair in VELOCITY_PAIRS.values() for r in pair):
            raise ValueError(f"LogFormat {self.name!r}: give recorded velocities in one frame, "
                             f"world (vx_world, vy_world) or body (vx_body, vy_body), not both")
        if "wheel_speed" in columns and self.wheel_radius_m is None:
            raise ValueError(f"LogFormat {self.name!r}: wheel_radius_m is needed with a "
                             f"wheel_speed column (omega = wheel_speed / wheel_radius_m)")
        if "wheel_speed" not in columns and self.wheel_radius_m is not None:
            raise ValueError(f"LogFormat {self.name!r}: wheel_radius_m = {self.wheel_radius_m} "
                             f"is given but there is no wheel_speed column: nothing uses it (a "
                             f"wrong guess would only mislead); leave it out (None)")
        if "pose_time" not in columns and self.pose_frames_uniform:
            raise ValueError(f"LogFormat {self.name!r}: pose_frames_uniform rebuilds frame times "
                             f"from time stamps, but there is no pose_time column (without one "
                             f"the frames are at the declared pose_rate_hz anyway)")
        if self.onboard_every_row and "packet_time" in columns:
            raise ValueError(f"LogFormat {self.name!r}: onboard_every_row and a packet_time column "
                             f"contradict each other (the packet clock marks the packets)")
        names = list(columns.values())
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"LogFormat {self.name!r}: column(s) {repeated} serve more than one role")
        bad_scale = sorted(set(scale) - set(columns))
        if bad_scale:
            raise ValueError(f"LogFormat {self.name!r}: scale given for role(s) {bad_scale} "
                             f"that have no column")
        for role, factor in scale.items():
            if not math.isfinite(factor) or factor == 0.0:
                raise ValueError(f"LogFormat {self.name!r}: scale of {role!r} must be finite and "
                                 f"non-zero, got {factor}")
        for name in ("pose_rate_hz", "packet_rate_hz", "wheel_radius_m"):
            value = getattr(self, name)
            if value is None and name == "wheel_radius_m":
                continue
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"LogFormat {self.name!r}: {name} must be positive, got {value}")
        for name in ("pose_point_forward_m", "pose_point_left_m", "yaw_offset_rad", "wheel_speed_window_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"LogFormat {self.name!r}: {name} must be finite")
        if self.wheel_speed_window_s < 0:
            raise ValueError(f"LogFormat {self.name!r}: wheel_speed_window_s must be >= 0")
        object.__setattr__(self, "columns", MappingProxyType(columns))
        object.__setattr__(self, "scale", MappingProxyType(scale))

    def _check_types(self) -> None:
        """``ValueError`` naming the field whose value is not of its type (a format file by hand:
        ``"pose_rate_hz": true``, ``"columns": {"x": 5}``) or, for an angle or an offset, far
        outside what a car can have."""
        def real(value) -> bool:
            return isinstance(value, numbers.Real) and not isinstance(value, bool)

        where = f"LogFormat {self.name!r}" if isinstance(self.name, str) else "LogFormat"
        for name in ("name", "car", "description"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{where}: {name} must be a string, got {getattr(self, name)!r}")
        for name in ("columns", "scale"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{where}: {name} must be an object (role -> "
                                 f"{'column name' if name == 'columns' else 'factor'}), got "
                                 f"{getattr(self, name)!r}")
        for role, column in self.columns.items():
            if not isinstance(column, str) or not column:
                raise ValueError(f"{where}: columns[{role!r}] must be a column name (a "
                                 f"non-empty string), got {column!r}")
        for role, factor in self.scale.items():
            if not real(factor):
                raise ValueError(f"{where}: scale[{role!r}] must be a number, got {factor!r}")
        optional = ("wheel_radius_m", "wheel_speed_step", "packet_time_missing")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", "float | None") or f.name in optional:
                if not (real(value) or (value is None and f.name in optional)):
                    raise ValueError(f"{where}: {f.name} must be a number"
                                     + (" or null" if f.name in optional else "")
                                     + f", got {value!r}")
            elif f.type == "bool" and not isinstance(value, bool):
                raise ValueError(f"{where}: {f.name} must be true or false, got {value!r}")
        if real(self.yaw_offset_rad) and not abs(self.yaw_offset_rad) <= math.pi:
            raise ValueError(f"{where}: yaw_offset_rad must be within [-pi, pi], got "
                             f"{self.yaw_offset_rad!r}")
        for name in ("pose_point_forward_m", "pose_point_left_m"):
            if real(getattr(self, name)) and not abs(getattr(self, name)) <= MAX_POSE_POINT_M:
                raise ValueError(f"{where}: {name} must be within +/-{MAX_POSE_POINT_M:g} m of "
                                 f"the centre of mass, got {getattr(self, name)!r}")

    def column(self, role: str) -> str:
        """Raw column name of ``role``."""
        return self.columns[role]

    def factor(self, role: str) -> float:
        """Factor from the raw column of ``role`` to the role's unit (1 unless ``scale`` says)."""
        return self.scale.get(role, 1.0)

    def has(self, role: str) -> bool:
        """Whether the format records ``role``."""
        return role in self.columns

    @property
    def onboard_roles(self) -> tuple[str, ...]:
        """On-board roles this format records, in :data:`ROLES` order."""
        return tuple(r for r in ONBOARD_REQUIRED + ONBOARD_OPTIONAL if r in self.columns)

    @property
    def velocity_frame(self) -> str | None:
        """``"world"`` or ``"body"`` when the format records velocities, else None."""
        for frame, pair in VELOCITY_PAIRS.items():
            if pair[0] in self.columns:
                return frame
        return None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict of every field."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["columns"], out["scale"] = dict(self.columns), dict(self.scale)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LogFormat":
        """Inverse of :meth:`to_dict`; unknown keys are refused."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"LogFormat: unknown field(s) {unknown}; fields are {sorted(known)}")
        missing = [f for f in REQUIRED_FIELDS if f not in data]
        if missing:
            raise ValueError(f"LogFormat: no value for the required field(s) {missing}; required "
                             f"are only {list(REQUIRED_FIELDS)}, the others have defaults "
                             f"({', '.join(f'{k}={v!r}' for k, v in DEFAULTS.items())}; "
                             f"docs/datasets.md, 'Adding a log format')")
        return cls(**data)

    def __reduce__(self):
        # the mapping fields are read-only proxies, which do not pickle: rebuild from the dict
        return (LogFormat.from_dict, (self.to_dict(),))

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write the format as JSON (atomically)."""
        from drift.paths import atomic_write_text
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> "LogFormat":
        """Read a format written by :meth:`to_json` (or by hand; without a ``name`` the file's
        stem names it)."""
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
        if isinstance(data, dict):
            data.setdefault("name", Path(path).stem)
        return cls.from_dict(data)


# The DART recorder (ROS_packages/racecar_pkg/src/record_sensors_and_vicon.py), as documented in
# ../shared/datasets/dart-jetracer/README.md: one row per Vicon message (~100 Hz), the latest
# on-board packet (~10 Hz) held in each row. The Vicon point is 0.115 m ahead of the rear axle and
# the COM 0.0930 m ahead of it, so the point is 0.022 m ahead of the COM, and -0.01 m to its left.
# Encoder: 10 detections per motor revolution, ratio 11/39, R = 0.0233 m, counted over 0.1 s, so
# one count is 2 pi R (11/39) / (10 * 0.1 s) = 0.0413 m/s.
DART_WHEEL_RADIUS_M = 0.0233
DART = LogFormat(
    name="dart",
    car="dart-jetracer (TU Delft DART, 1.58 kg, 1:10 class)",
    columns={
        "pose_time": "vicon time",
        "x": "vicon x",
        "y": "vicon y",
        "yaw": "vicon yaw",
        "steering": "steering",
        "throttle": "throttle",
        "wheel_speed": "vel encoder",
        "packet_time": "elapsed time sensors",
        "deadman": "safety_value",
        "yaw_rate_imu": "W (IMU)",
    },
    pose_rate_hz=100.0,
    packet_rate_hz=10.0,
    pose_point_forward_m=0.115 - 0.0930,
    pose_point_left_m=-0.01,
    yaw_offset_rad=0.00769,
    wheel_radius_m=DART_WHEEL_RADIUS_M,
    wheel_speed_window_s=0.1,
    wheel_speed_step=2 * math.pi * DART_WHEEL_RADIUS_M * (11 / 39) / (10 * 0.1),
    wheel_speed_unsigned=True,
    packet_time_missing=0.0,
    yaw_wrapped=True,
    # Vicon cameras expose at a fixed 100 Hz; in every DART file the stamps stay within 2 ms of a
    # straight line through stamp vs. frame number (no dropped frames), and the rebuilt frame times
    # give visibly smoother velocities than the raw stamps (second-difference std of vx at 20 Hz
    # 0.0117 -> 0.0074 m/s on the tape-and-tiles circles).
    pose_frames_uniform=True,
    description="DART recorder CSV: Vicon pose ~100 Hz, on-board packets ~10 Hz held in the rows",
)

FORMATS: Mapping[str, LogFormat] = MappingProxyType({DART.name: DART})


def get_format(name_or_path: str | os.PathLike[str]) -> LogFormat:
    """A built-in format by name (``"dart"``) or a format JSON file by path."""
    key = str(name_or_path)
    if key in FORMATS:
        return FORMATS[key]
    if Path(key).is_file():
        try:
            return LogFormat.from_json(key)
        except (OSError, ValueError, TypeError) as exc:    # unreadable, not JSON, wrong fields
            raise ValueError(f"format file {key}: {' '.join(str(exc).split())}") from None
    raise ValueError(f"unknown log format {key!r}: not a built-in ({sorted(FORMATS)}) "
                     f"and not a format JSON file")
