"""Closed-loop excitation: a driver that keeps the car near the lab origin while it runs manoeuvres.

:class:`Excitation` is a :class:`drift.logs.Policy` (``u = driver(x)``, called
once per control step with the state estimate ``[vx, vy, r, omega]``) that
drives a sequence of manoeuvres drawn from a named :class:`Recipe`:

=================  ==========================================================
manoeuvre          what the driver does
=================  ==========================================================
``circle``         constant speed on a circle of radius 0.5-2 m, turning the
                   way whose centre is nearer the origin: yaw-rate target
                   ``v / R`` tracked by steering, speed by throttle
``steer_steps``    steering steps (held 0.4-1 s each) on top of the homing
                   steering, speed held
``steer_sine``     steering sine or chirp (0.2-2.5 Hz) on top of the homing
                   steering, speed held
``throttle_steps`` throttle steps (open loop, 0.5-1.2 s each), homing steering
``drift``          power-on drift attempt: (near) full lock and throttle
                   0.7-1 for 1.5-3 s, then a recovery at low throttle
``accel_brake``    full acceleration, then braking to a crawl, homing steering
``return``         when the car is far out: heading towards the origin
=================  ==========================================================

The driver only sees what the protocol gives it (the state estimate), so it
keeps its own dead-reckoned pose (``psi += r dt``, position from the body
velocities). Its *homing steering* is zero while the car is within
``home_radius_m`` of the origin and steers the heading towards the origin
beyond it; the steering manoeuvres are superimposed on it, so the car
criss-crosses the area around where it started. Beyond ``far_radius_m`` a
manoeuvre (other than a drift attempt) is cut short after at least 0.5 s and
a ``return`` leg follows. Speed is a PI controller on ``vx`` with a
feed-forward throttle; yaw rate a proportional controller with the kinematic
feed-forward ``delta = r l / v``. Every command is clipped to [-1, 1] and
the steering slews at most ``max_steer_step`` per control step; the throttle
is negative only while braking.

A recipe is a named manoeuvre mix (relative frequencies) with a speed range;
:data:`RECIPES` holds the built-in ones and :data:`DIFFERENT_MIX` the mix a
held-out set uses for "a different manoeuvre mix". Everything random is drawn
from the generator passed in, so a driver is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

MANOEUVRES: tuple[str, ...] = ("circle", "steer_steps", "steer_sine", "throttle_steps", "drift",
                               "accel_brake")

#: wheelbase of the DART car (m) and its centre steering gain (rad per unit command), for the
#: driver's feed-forward only (the feedback does the rest, so a model mismatch is harmless)
_WHEELBASE_M = 0.1735
_STEER_GAIN = 0.54


@dataclass(frozen=True)
class Recipe:
    """A named manoeuvre mix.

    ``weights``: manoeuvre name -> relative frequency (>= 0, at least one > 0);
    ``speed_m_s``: (low, high) range of the cruise speed targets (m/s);
    ``duration_s``: (low, high) range of a manoeuvre's length (s).
    """

    name: str
    weights: Mapping[str, float]
    speed_m_s: tuple[float, float] = (0.8, 2.5)
    duration_s: tuple[float, float] = (2.5, 5.0)
    description: str = ""

    def __post_init__(self) -> None:
        weights = {str(k): float(v) for k, v in dict(self.weights).items()}
        unknown = sorted(set(weights) - set(MANOEUVRES))
        if unknown:
            raise ValueError(f"recipe {self.name!r}: unknown manoeuvre(s) {unknown}; "
                             f"manoeuvres are {list(MANOEUVRES)}")
        if any(not (math.isfinite(w) and w >= 0) for w in weights.values()) or \
                not any(w > 0 for w in weights.values()):
            raise ValueError(f"recipe {self.name!r}: weights must be finite, >= 0, one > 0; "
                             f"got {weights}")
        for name in ("speed_m_s", "duration_s"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"recipe {self.name!r}: {name} must be 0 < low <= high, "
                                 f"got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))
        object.__setattr__(self, "weights", MappingProxyType(weights))

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict."""
        return {"name": self.name, "weights": dict(self.weights), "speed_m_s": list(self.speed_m_s),
                "duration_s": list(self.duration_s), "description": self.description}


RECIPES: Mapping[str, Recipe] = MappingProxyType({r.name: r for r in (
    Recipe("standard", {"circle": 2, "steer_steps": 2, "steer_sine": 2, "throttle_steps": 1.5,
                        "drift": 1, "accel_brake": 1}, (0.8, 2.5),
           description="every manoeuvre, mostly in the linear range of the tires"),
    Recipe("aggressive", {"circle": 1, "steer_steps": 1, "steer_sine": 1.5, "throttle_steps": 0.5,
                          "drift": 3, "accel_brake": 1.5}, (1.2, 3.0),
           description="faster, with many power-on drift attempts and hard accelerations"),
    Recipe("gentle", {"circle": 3, "steer_steps": 2, "steer_sine": 1, "throttle_steps": 2},
           (0.5, 1.5), description="slow circles and steps, no drifts (steady-state identification)"),
    Recipe("circles", {"circle": 1}, (0.6, 2.5), duration_s=(3.0, 6.0),
           description="constant circles only, several radii and speeds"),
)})

#: recipe used for a held-out set "with a different manoeuvre mix"
DIFFERENT_MIX: Mapping[str, str] = MappingProxyType(
    {"standard": "aggressive", "aggressive": "standard", "gentle": "aggressive",
     "circles": "standard"})


def get_recipe(name_or_recipe: str | Recipe) -> Recipe:
    """A built-in recipe by name, or the :class:`Recipe` itself."""
    if isinstance(name_or_recipe, Recipe):
        return name_or_recipe
    if isinstance(name_or_recipe, str) and name_or_recipe in RECIPES:
        return RECIPES[name_or_recipe]
    raise ValueError(f"unknown manoeuvre mix {name_or_recipe!r}; recipes are {sorted(RECIPES)}")


def _clip(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else float(value)


def _wrap(a: float) -> float:
    return math.pi - (math.pi - a) % (2 * math.pi)


@dataclass
class _Segment:
    name: str
    start: float
    duration: float
    params: dict[str, float] = field(default_factory=dict)


class Excitation:
    """Closed-loop excitation driver (module docstring), a :class:`drift.logs.Policy`.

    Parameters
    ----------
    recipe : recipe name or :class:`Recipe`.
    rng : ``numpy.random.Generator``; all manoeuvre parameters are drawn from it.
    dt : control interval (s) at which the driver is called.
    home_radius_m, far_radius_m : dead-reckoned distances (m) beyond which
        the homing steering acts, and a manoeuvre is cut short for a ``return``.
    max_steer_step : largest change of the steering command per control step
        (the driver's hand; ``None``: no limit). The default 0.3 (lock to lock
        in 0.33 s at 20 Hz) keeps steps step-like, but spares the adapter's
        0.21 s pose filter the ~15 ms yaw-rate jumps an instantaneous step of
        Σs makes: on the low-noise preset the true model's 10-step yaw-rate
        error on such logs falls from 0.11-0.29 to 0.07-0.10 rad/s.

    ``driver(x) -> (steering, throttle)`` with ``x = [vx, vy, r, omega]``.
    :attr:`schedule` lists the manoeuvres driven so far (name, start s,
    duration s, parameters).
    """

    def __init__(self, recipe: str | Recipe, rng: np.random.Generator, dt: float = 0.05, *,
                 home_radius_m: float = 1.5, far_radius_m: float = 3.0,
                 max_steer_step: float | None = 0.3):
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator (no global seeds)")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.recipe = get_recipe(recipe)
        self.rng, self.dt = rng, float(dt)
        self.home_radius_m, self.far_radius_m = float(home_radius_m), float(far_radius_m)
        if not (0 < self.home_radius_m < self.far_radius_m < math.inf):
            raise ValueError(f"need 0 < home_radius_m < far_radius_m, got {home_radius_m!r} and "
                             f"{far_radius_m!r}")
        if max_steer_step is not None and not (math.isfinite(max_steer_step) and max_steer_step > 0):
            raise ValueError(f"max_steer_step must be None or positive, got {max_steer_step!r}")
        self.max_steer_step = None if max_steer_step is None else float(max_steer_step)
        names = [n for n in MANOEUVRES if self.recipe.weights.get(n, 0.0) > 0]
        w = np.array([self.recipe.weights[n] for n in names])
        self._names, self._p = names, w / w.sum()
        self.t = 0.0
        self.pose = (0.0, 0.0, 0.0)      # dead-reckoned x, y (m), psi (rad)
        self._integral = 0.0
        self.schedule: list[_Segment] = []
        self._segment: _Segment | None = None
        self._last_steer = 0.0

    # -- manoeuvre schedule ------------------------------------------------------
    def _draw(self) -> _Segment:
        rng, rec, t = self.rng, self.recipe, self.t
        lo, hi = rec.speed_m_s
        dist = math.hypot(self.pose[0], self.pose[1])
        if dist > self.far_radius_m:
            return _Segment("return", t, 4.0, {"speed": 0.5 * (lo + hi)})
        name = self._names[int(rng.choice(len(self._names), p=self._p))]
        duration = float(rng.uniform(*rec.duration_s))
        speed = float(rng.uniform(lo, hi))
        p: dict[str, float] = {"speed": speed}
        if name == "circle":
            radius = float(rng.uniform(0.5, 2.0))
            speed = min(speed, math.sqrt(0.35 * 9.81 * radius))     # keep the circle inside the grip
            # turn the way whose centre lies nearer the origin, so the circle stays in the area
            x, y, psi = self.pose
            side = [math.hypot(x - d * radius * math.sin(psi), y + d * radius * math.cos(psi))
                    for d in (-1.0, 1.0)]
            p = {"speed": speed, "radius": radius, "direction": -1.0 if side[0] < side[1] else 1.0}
        elif name == "steer_steps":
            p["hold_lo"], p["hold_hi"], p["amplitude"] = 0.4, 1.0, float(rng.uniform(0.4, 1.0))
        elif name == "steer_sine":
            p["amplitude"] = float(rng.uniform(0.3, 0.9))
            p["chirp"] = float(rng.random() < 0.5)
            p["f0"] = float(rng.uniform(0.2, 1.0))
            p["f1"] = float(rng.uniform(1.0, 2.5)) if p["chirp"] else p["f0"]
            p["phase"] = float(rng.uniform(0, 2 * math.pi))
        elif name == "throttle_steps":
            p["hold_lo"], p["hold_hi"], p["top"] = 0.5, 1.2, float(rng.uniform(0.3, 0.8))
        elif name == "drift":
            duration = float(rng.uniform(1.5, 3.0)) + 1.0             # attempt, then 1 s recovery
            p = {"steer": float(rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.0)),
                 "throttle": float(rng.uniform(0.7, 1.0)), "attempt": duration - 1.0}
        elif name == "accel_brake":
            p = {"accel_s": float(rng.uniform(0.6, 1.2)), "throttle": float(rng.uniform(0.6, 1.0)),
                 "brake": float(rng.uniform(0.3, 0.6))}
            duration = p["accel_s"] + 2.0
        seg = _Segment(name, t, duration, p)
        if name in ("steer_steps", "throttle_steps"):
            seg.params["next_change"] = t
            seg.params["level"] = 0.0
        return seg

    # -- controllers -----------------------------------------------------------------
    def _speed(self, target: float, vx: float) -> float:
        """PI throttle for forward speed ``target`` (m/s), feed-forward ``0.05 + 0.06 v``."""
        error = target - vx
        self._integral = _clip(self._integral + error * self.dt, -1.0, 1.0)
        return _clip(0.05 + 0.06 * target + 0.3 * error + 0.3 * self._integral, 0.0, 1.0)

    def _yaw_rate(self, target: float, vx: float, r: float) -> float:
        """Steering for yaw rate ``target`` (rad/s): kinematic feed-forward plus P on the error."""
        ff = target * _WHEELBASE_M / max(vx, 0.3) / _STEER_GAIN
        return _clip(ff + 0.15 * (target - r), -1.0, 1.0)

    def _homing(self, vx: float, r: float) -> float:
        """Homing steering: 0 within ``home_radius_m``, else the heading towards the origin."""
        x, y, _ = self.pose
        if math.hypot(x, y) <= self.home_radius_m:
            return 0.0
        return self._heading(math.atan2(-y, -x), vx, r)

    def _heading(self, heading: float, vx: float, r: float) -> float:
        error = _wrap(heading - self.pose[2])
        return self._yaw_rate(_clip(1.5 * error, -2.0, 2.0), vx, r)

    # -- policy -----------------------------------------------------------------------
    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (4,) or not np.isfinite(x).all():
            raise ValueError(f"Excitation: state estimate must be 4 finite numbers "
                             f"[vx, vy, r, omega], got {x!r}")
        vx, vy, r = float(x[0]), float(x[1]), float(x[2])
        seg = self._segment
        if seg is not None and seg.name not in ("return", "drift") and \
                self.t - seg.start >= 0.5 and math.hypot(self.pose[0], self.pose[1]) > self.far_radius_m:
            seg.duration = self.t - seg.start              # too far out: cut short, a return follows
        if seg is None or self.t >= seg.start + seg.duration - 1e-9:
            seg = self._segment = self._draw()
            self.schedule.append(seg)
        u = self._command(seg, self.t - seg.start, vx, r)
        # dead reckoning for the next call
        px, py, psi = self.pose
        c, s = math.cos(psi), math.sin(psi)
        self.pose = (px + self.dt * (vx * c - vy * s), py + self.dt * (vx * s + vy * c),
                     psi + self.dt * r)
        self.t += self.dt
        steer = _clip(u[0], -1.0, 1.0)
        if self.max_steer_step is not None:            # the driver's hand: a slew-rate limit
            steer = _clip(steer, self._last_steer - self.max_steer_step,
                          self._last_steer + self.max_steer_step)
        self._last_steer = steer
        return np.array([steer, _clip(u[1], -1.0, 1.0)])

    def _command(self, seg: _Segment, tau: float, vx: float, r: float) -> tuple[float, float]:
        p, rng = seg.params, self.rng
        if seg.name == "circle":
            steer = self._yaw_rate(p["direction"] * p["speed"] / p["radius"], vx, r)
            return (steer, self._speed(p["speed"], vx))
        if seg.name == "return":
            if math.hypot(self.pose[0], self.pose[1]) < self.home_radius_m:
                seg.duration = tau                         # home: next manoeuvre on the next call
            heading = math.atan2(-self.pose[1], -self.pose[0])
            return (self._heading(heading, vx, r), self._speed(p["speed"], vx))
        if seg.name == "steer_steps":
            if self.t >= p["next_change"] - 1e-9:
                p["level"] = float(rng.uniform(-p["amplitude"], p["amplitude"]))
                p["next_change"] = self.t + float(rng.uniform(p["hold_lo"], p["hold_hi"]))
            return (self._homing(vx, r) + p["level"], self._speed(p["speed"], vx))
        if seg.name == "steer_sine":
            # chirp: instantaneous frequency sweeps linearly from f0 to f1 over the segment
            rate = (p["f1"] - p["f0"]) / max(seg.duration, 1e-9)
            phase = 2 * math.pi * (p["f0"] * tau + 0.5 * rate * tau * tau) + p["phase"]
            return (self._homing(vx, r) + p["amplitude"] * math.sin(phase),
                    self._speed(p["speed"], vx))
        if seg.name == "throttle_steps":
            if self.t >= p["next_change"] - 1e-9:
                p["level"] = float(rng.uniform(0.0, p["top"]))
                p["next_change"] = self.t + float(rng.uniform(p["hold_lo"], p["hold_hi"]))
            throttle = 0.0 if vx > self.recipe.speed_m_s[1] + 0.5 else p["level"]
            return (self._homing(vx, r), throttle)
        if seg.name == "drift":
            if tau < p["attempt"]:
                return (p["steer"], p["throttle"])
            self._integral = 0.0
            return (0.0, 0.15)
        if seg.name == "accel_brake":
            steer = self._homing(vx, r)
            if tau < p["accel_s"]:
                return (steer, p["throttle"])
            if vx > 0.4 and tau < p["accel_s"] + 1.2:
                return (steer, -p["brake"])
            self._integral = 0.0
            return (steer, 0.1)
        raise AssertionError(f"unhandled manoeuvre {seg.name!r}")

    def describe_schedule(self) -> list[dict[str, Any]]:
        """The manoeuvres driven so far: name, start (s), duration (s), parameters (JSON-ready)."""
        return [{"name": s.name, "start_s": round(s.start, 6), "duration_s": round(s.duration, 6),
                 "params": {k: v for k, v in s.params.items()
                            if k not in ("next_change", "level")}} for s in self.schedule]
