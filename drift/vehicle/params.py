"""Vehicle parameters with units and bounds; defaults are the TU Delft DART car.

Sources (``../shared/datasets/dart-jetracer/README.md``, "Vehicle" section):
measured mass, wheelbase, axle loads, yaw inertia formula and wheel radius; the
source's fitted tire curves, motor force and steering map. Values the README
does not give are stated plausible values, each with its reason in the field's
``meaning``. Change a value with :func:`dataclasses.replace`; validation runs
again on the new object.

Notation (``design/SYSTEM.md`` §7): ``vx, vy, r, omega, delta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

#: gravitational acceleration (m/s^2), the value used by the DART fits.
GRAVITY = 9.81

# DART yaw inertia: uniform rectangle of the wheelbase times the 0.08 m width.
_DART_MASS = 1.580
_DART_WHEELBASE = 0.1735
_DART_JZ = _DART_MASS * (_DART_WHEELBASE ** 2 + 0.08 ** 2) / 12.0


@dataclass(frozen=True)
class Param:
    """Specification of one physical parameter.

    ``name``, ``unit`` (SI, ``"-"`` if dimensionless), ``default``, closed
    bounds ``lower <= value <= upper`` and a one-line physical ``meaning``;
    ``plausible``: the closed range ``(low, high)`` inside the bounds that the
    physics allows for a car of this kind (None: the bounds). The bounds keep a
    fit numerically valid; a fitted value outside the plausible range is a
    symptom (:func:`drift.lab.rank.implausible`), not an answer.
    """

    name: str
    unit: str
    default: float
    lower: float
    upper: float
    meaning: str
    plausible: tuple[float, float] | None = None

    def __post_init__(self):
        if not (self.lower <= self.default <= self.upper):
            raise ValueError(f"parameter {self.name!r}: default {self.default} outside "
                             f"[{self.lower}, {self.upper}]")
        if self.plausible is not None:
            lo, hi = self.plausible
            if not (self.lower <= lo <= self.default <= hi <= self.upper):
                raise ValueError(f"parameter {self.name!r}: plausible range {self.plausible} "
                                 f"must hold the default {self.default} and lie within the "
                                 f"bounds [{self.lower}, {self.upper}]")

    @property
    def plausible_range(self) -> tuple[float, float]:
        """``plausible``, or the bounds when none is given."""
        return self.plausible if self.plausible is not None else (self.lower, self.upper)

    def check(self, value: Any, owner: str = "") -> float:
        """Return ``value`` as a float, or raise ``ValueError`` naming the parameter."""
        where = f"{owner}.{self.name}" if owner else self.name
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise TypeError(f"parameter {where!r} must be a real number, got {value!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"parameter {where!r} must be finite, got {number}")
        if not (self.lower <= number <= self.upper):
            raise ValueError(f"parameter {where!r} = {number} {self.unit} is outside its bounds "
                             f"[{self.lower}, {self.upper}] ({self.meaning})")
        return number


def _p(default: float, unit: str, lower: float, upper: float, meaning: str):
    return field(default=default, metadata={"unit": unit, "lower": lower, "upper": upper,
                                            "meaning": meaning})


@dataclass(frozen=True)
class VehicleParams:
    """Base parameters of the single-track model (always active).

    Tire curves are per unit normal load (friction coefficients):
    ``mu_y(alpha) = D sin(C atan(B alpha))`` (the DART fitted form,
    ``F_y = m_axle g d sin(c atan(b alpha))``, with the sign of ``d`` folded
    into our slip-angle convention: positive ``alpha`` gives a positive, leftward
    force), and ``mu_x(kappa) = Dx sin(Cx atan(Bx kappa))`` for both axles.

    Steering map (command ``s`` in [-1, 1], + = left) to road-wheel angle
    ``delta`` (rad): ``g = tanh(k s)/tanh(k)``, ``delta = a g + b g^2`` with
    ``a = (left + right)/2``, ``b = (left - right)/2``, so ``delta(+1) = left``,
    ``delta(-1) = -right``; monotone when ``a > 2|b|``. This is our smooth
    stand-in for the source's asymmetric map (about +0.32 rad at +1 and -0.40
    rad at -1, centre gain about 0.5 rad per unit command).
    """

    mass: float = _p(_DART_MASS, "kg", 0.1, 20.0, "vehicle mass (DART, measured)")
    lf: float = _p(0.0805, "m", 0.01, 1.0, "CoM to front axle (DART, from axle loads 0.847/0.733 kg)")
    lr: float = _p(0.0930, "m", 0.01, 1.0, "CoM to rear axle (DART, from axle loads)")
    yaw_inertia: float = _p(_DART_JZ, "kg m^2", 1e-5, 1.0,
                            "yaw inertia Jz = m (l^2 + w^2)/12, w = 0.08 m (DART approximation)")
    wheel_radius: float = _p(0.0233, "m", 0.005, 0.2, "wheel radius (DART encoder conversion)")
    wheel_inertia: float = _p(4.0e-4, "kg m^2", 1e-6, 1e-1,
                              "lumped spin inertia of all wheels plus the motor rotor reflected "
                              "through the gearing (plausible: a 540-size rotor ~5e-6 kg m^2 "
                              "times a total reduction ~9 squared (the 39/11 differential and a "
                              "spur stage), plus 4 wheels ~3e-5); not in the README")
    steer_left: float = _p(0.32, "rad", 0.01, 1.2, "road-wheel angle at steering command +1 (DART map)")
    steer_right: float = _p(0.40, "rad", 0.01, 1.2,
                            "road-wheel angle magnitude at steering command -1 (DART map)")
    steer_shape: float = _p(1.3, "-", 0.01, 5.0,
                            "tanh shape k of the steering map; centre gain a k/tanh(k) ~ 0.54 rad "
                            "matches the DART map's ~0.52")
    motor_force: float = _p(25.36, "N", 0.0, 200.0,
                            "drive force at the wheels per unit throttle, at zero wheel speed "
                            "(DART fit a_m)")
    tire_b_front: float = _p(8.60, "1/rad", 0.1, 100.0, "front lateral stiffness factor B (DART fit)")
    tire_c_front: float = _p(0.841, "-", 0.1, 2.5, "front lateral shape factor C (DART fit)")
    tire_d_front: float = _p(0.841, "-", 0.01, 3.0, "front lateral peak friction D (DART fit |d|)")
    tire_b_rear: float = _p(11.55, "1/rad", 0.1, 100.0, "rear lateral stiffness factor B (DART fit)")
    tire_c_rear: float = _p(0.959, "-", 0.1, 2.5, "rear lateral shape factor C (DART fit)")
    tire_d_rear: float = _p(0.855, "-", 0.01, 3.0, "rear lateral peak friction D (DART fit |d|)")
    tire_b_long: float = _p(10.0, "-", 0.1, 100.0,
                            "longitudinal stiffness factor Bx (plausible: same order as the "
                            "lateral fits, ~2% slip at cruise as the encoder/Vx ratio 1.01-1.06 "
                            "suggests); not in the README")
    tire_c_long: float = _p(0.9, "-", 0.1, 2.5,
                            "longitudinal shape factor Cx (plausible: like the lateral fits, "
                            "monotone saturating slick tire)")
    tire_d_long: float = _p(0.85, "-", 0.01, 3.0,
                            "longitudinal peak friction Dx (plausible: mean of the lateral peaks, "
                            "same surface)")
    v_eps: float = _p(0.5, "m/s", 1e-3, 5.0,
                      "slip regularisation speed: slips divide by sqrt(v^2 + v_eps^2), so the "
                      "model is smooth from rest; large enough to keep RK4 at 5 ms stable")

    def __post_init__(self):
        for spec in self.specs():
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name), "params"))
        a = 0.5 * (self.steer_left + self.steer_right)
        b = 0.5 * (self.steer_left - self.steer_right)
        if not a > 2.0 * abs(b):
            raise ValueError(
                f"params.steer_left={self.steer_left} and params.steer_right={self.steer_right} "
                "make the steering map non-monotone (need (left+right)/2 > |left-right|)")

    @classmethod
    def specs(cls) -> tuple[Param, ...]:
        """Specifications (name, unit, default, bounds, meaning) of every field."""
        return tuple(Param(f.name, f.metadata["unit"], f.default, f.metadata["lower"],
                           f.metadata["upper"], f.metadata["meaning"]) for f in fields(cls))

    @property
    def wheelbase(self) -> float:
        """``l = lf + lr`` (m)."""
        return self.lf + self.lr

    def as_dict(self) -> dict[str, float]:
        """Field name -> value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def describe(self) -> str:
        """Plain-text table: name, value, unit, bounds, meaning."""
        return format_table(
            [(s.name, f"{getattr(self, s.name):.6g}", s.unit, f"[{s.lower:g}, {s.upper:g}]",
              s.meaning) for s in self.specs()],
            ("parameter", "value", "unit", "bounds", "meaning"))


#: the equation each base parameter enters (:mod:`drift.vehicle.model`'s docstring), for the
#: model card (:func:`drift.lab.model_io.model_card`): what a car's published value must mean.
EQUATIONS: Mapping[str, str] = {
    "mass": "m (vx_dot - r vy) = Fx_f cos(delta) - Fy_f sin(delta) + Fx_r - X_res; "
            "static loads Fz_f = m g lr / l, Fz_r = m g lf / l",
    "lf": "Fz_r = m g lf / l; Jz r_dot = lf (Fx_f sin(delta) + Fy_f cos(delta)) - lr Fy_r",
    "lr": "Fz_f = m g lr / l; Jz r_dot = lf (...) - lr Fy_r",
    "yaw_inertia": "Jz r_dot = lf (Fx_f sin(delta) + Fy_f cos(delta)) - lr Fy_r",
    "wheel_radius": "kappa = (omega R - v_lon) / vref; "
                    "J_w omega_dot = R (F_d - Fx_f - Fx_r) - T_res",
    "wheel_inertia": "J_w omega_dot = R (F_d - Fx_f - Fx_r) - T_res (all wheels and the rotor, "
                     "reflected to the wheels)",
    "steer_left": "delta = a g + b g^2, g = tanh(k s) / tanh(k), a = (left + right) / 2, "
                  "b = (left - right) / 2: delta(+1) = left",
    "steer_right": "the same map: delta(-1) = -right",
    "steer_shape": "the same map: k, g = tanh(k s) / tanh(k)",
    "motor_force": "F_d = F_motor throttle at zero wheel speed (per unit throttle, at the wheels; "
                   "motor_curve makes it F_d - |F_d| omega R / v_free, a back-EMF that scales with "
                   "the throttle: no resistance when coasting, which is rolling_resistance's)",
    "tire_b_front": "mu_y,f(alpha) = D sin(C atan(B alpha)), Fy_f = Fz_f mu_y,f",
    "tire_c_front": "mu_y,f(alpha) = D sin(C atan(B alpha))",
    "tire_d_front": "mu_y,f(alpha) = D sin(C atan(B alpha)): the front axle's peak friction",
    "tire_b_rear": "mu_y,r(alpha) = D sin(C atan(B alpha)), Fy_r = Fz_r mu_y,r",
    "tire_c_rear": "mu_y,r(alpha) = D sin(C atan(B alpha))",
    "tire_d_rear": "mu_y,r(alpha) = D sin(C atan(B alpha)): the rear axle's peak friction",
    "tire_b_long": "mu_x(kappa) = Dx sin(Cx atan(Bx kappa)), Fx = Fz mu_x (both axles)",
    "tire_c_long": "mu_x(kappa) = Dx sin(Cx atan(Bx kappa))",
    "tire_d_long": "mu_x(kappa) = Dx sin(Cx atan(Bx kappa)): the longitudinal peak friction",
    "v_eps": "vref = (v_lon^4 + v_eps^4)^(1/4), the slips' reference speed",
}


class Values(Mapping[str, Any]):
    """Immutable name -> value mapping with attribute access (``v.tau``).

    Holds numbers (validated) or, for symbolic evaluation, CasADi symbols.
    """

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[str, Any] = ()):
        object.__setattr__(self, "_items", dict(items))

    def __getattr__(self, name: str):
        try:
            return self._items[name]
        except KeyError:
            raise AttributeError(f"no parameter {name!r}; have {sorted(self._items)}") from None

    def __setattr__(self, name, value):
        raise AttributeError("Values is immutable")

    def __getitem__(self, name: str):
        return self._items[name]

    def __iter__(self):
        return iter(self._items)

    def __len__(self):
        return len(self._items)

    def __hash__(self):
        return hash(tuple(sorted(self._items.items())))

    def __eq__(self, other):
        return isinstance(other, Mapping) and dict(self) == dict(other)

    def __repr__(self):
        inner = ", ".join(f"{k}={v!r}" for k, v in self._items.items())
        return f"Values({inner})"

    def __reduce__(self):
        return (Values, (self._items,))


class Overlay:
    """Attribute view of ``base`` with some attributes replaced (symbolic parameters).

    ``Overlay(params, {"mass": m_sym}).mass`` is ``m_sym``; other attributes and
    properties come from ``params``. No validation: used only to evaluate the
    equations with symbols or trial values.
    """

    __slots__ = ("_base", "_over")

    def __init__(self, base, overrides: Mapping[str, Any]):
        object.__setattr__(self, "_base", base)
        object.__setattr__(self, "_over", dict(overrides))

    def __getattr__(self, name):
        over = object.__getattribute__(self, "_over")
        if name in over:
            return over[name]
        if name == "wheelbase":
            return self.lf + self.lr
        return getattr(object.__getattribute__(self, "_base"), name)


def format_table(rows, header) -> str:
    """Left-aligned plain-text table (no dependencies)."""
    rows = [tuple(str(c) for c in row) for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()
    out = [line([str(h) for h in header]), line(["-" * w for w in widths])]
    out += [line(r) for r in rows]
    return "\n".join(out)
