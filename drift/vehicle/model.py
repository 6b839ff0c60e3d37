"""Single-track ("bicycle") car model with switchable physical effects.

The equations are written once, for one state, with the math backend passed in
(:data:`~drift.vehicle.backend.NP` or :data:`~drift.vehicle.backend.CA`), so the
numpy simulator, the equilibrium solver and a CasADi optimal-control problem
share them.

States (paper §V-B, Fig 5; notation of ``design/SYSTEM.md`` §7):

=========  =======  ==========================================================
name       unit     meaning
=========  =======  ==========================================================
``vx``     m/s      body-frame forward velocity of the CoM
``vy``     m/s      body-frame lateral velocity of the CoM (+ = left)
``r``      rad/s    yaw rate (+ = counter-clockwise, seen from above)
``omega``  rad/s    wheel spin speed; the DART car is 4WD, and we lump all
                    four wheels into one speed (a locked drivetrain: the
                    encoder measures one drivetrain speed)
``delta``  rad      road-wheel steering angle, a state only with ``servo_lag``
=========  =======  ==========================================================

Inputs: normalized steering command in [-1, 1] (+ = left) and throttle in
[-1, 1]. Pose ``(x, y, psi)`` (m, m, rad) is integrated by the simulator.

Equations (base model; effects modify the named stages, see
:mod:`drift.vehicle.effects`). Contact-point velocities in each wheel's frame::

    v_lon_f =  vx cos(delta) + (vy + lf r) sin(delta)     v_lon_r = vx
    v_lat_f = -vx sin(delta) + (vy + lf r) cos(delta)     v_lat_r = vy - lr r

slips with the regularised speed ``vref = (v_lon^4 + v_eps^4)^(1/4)``::

    kappa = (omega R - v_lon) / vref,    alpha = -atan(v_lat / vref)

(``alpha = delta - atan((vy + lf r)/vx)`` at the front for ``vx >> v_eps``),
tire forces ``F = Fz mu(kappa, alpha)`` with static loads
``Fz_f = m g lr / l``, ``Fz_r = m g lf / l`` and drive force
``F_d = F_motor throttle``; then::

    m (vx_dot - r vy) = Fx_f cos(delta) - Fy_f sin(delta) + Fx_r - X_res
    m (vy_dot + r vx) = Fx_f sin(delta) + Fy_f cos(delta) + Fy_r - Y_res
    Jz r_dot          = lf (Fx_f sin(delta) + Fy_f cos(delta)) - lr Fy_r
    J_w omega_dot     = R (F_d - Fx_f - Fx_r) - T_res

At rest with zero inputs every force is exactly zero; with zero steering and
``vy = r = 0`` the lateral forces vanish, so straight driving stays straight.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any, Iterable, Mapping, NamedTuple

import numpy as np

from drift.vehicle.backend import CA, NP, Backend, smooth_speed
from drift.vehicle.effects import Effect, get_effect
from drift.vehicle.params import GRAVITY, Overlay, Param, Values, VehicleParams, format_table
from drift.vehicle.tires import TireCurves, pure_slip, steering_angle

#: the four states every model has, in this order.
CORE = ("vx", "vy", "r", "omega")
#: pose integrated alongside by the simulator.
POSE = ("x", "y", "psi")


class State:
    """Named vehicle state (or its time derivative): ``x.vx``, ``x.omega``, ``x.delta``.

    Values are floats, numpy arrays, complex numbers or CasADi symbols. Immutable;
    :meth:`replace` returns a new state. Which names a model uses is
    ``model.state_names``.
    """

    __slots__ = ("_values",)

    def __init__(self, **values: Any):
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name: str):
        try:
            return object.__getattribute__(self, "_values")[name]
        except KeyError:
            have = sorted(object.__getattribute__(self, "_values"))
            raise AttributeError(f"state has no {name!r}; it has {have}") from None

    def __setattr__(self, name, value):
        raise AttributeError("State is immutable; use replace()")

    def __reduce__(self):
        return (_make_state, (self._values,))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._values)

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)

    def replace(self, **values: Any) -> "State":
        return State(**{**self._values, **values})

    def to_array(self, names: Iterable[str] | None = None) -> np.ndarray:
        """float64 (or complex) array of the values in ``names`` order."""
        names = self.names if names is None else tuple(names)
        return np.array([self._values[n] for n in names])

    @classmethod
    def from_array(cls, names: Iterable[str], array) -> "State":
        """State from a vector (numpy array, list or CasADi column) in ``names`` order."""
        names = tuple(names)
        return cls(**{n: array[i] for i, n in enumerate(names)})

    def __eq__(self, other):
        return isinstance(other, State) and self._values.keys() == other._values.keys() and all(
            np.array_equal(self._values[k], other._values[k]) for k in self._values)

    __hash__ = None

    def __repr__(self):
        inner = ", ".join(f"{k}={v!r}" for k, v in self._values.items())
        return f"State({inner})"


def _make_state(values):
    return State(**values)


class Input(NamedTuple):
    """Normalized commands: ``steering`` in [-1, 1] (+ = left), ``throttle`` in [-1, 1]."""

    steering: Any
    throttle: Any


@dataclass(frozen=True)
class EnabledEffect:
    """An effect with its parameter values, as held by a :class:`Model`."""

    effect: Effect
    values: Values

    @property
    def name(self) -> str:
        return self.effect.name


def vehicle_rhs(x: State, u: Input, p, effects: Iterable[EnabledEffect], B: Backend):
    """Time derivative of the state, for one state (paper §V-B model).

    ``x``: :class:`State` with ``vx, vy, r, omega`` (+ effect states); ``u``:
    :class:`Input`; ``p``: :class:`VehicleParams` (or an overlay with symbols);
    ``effects``: enabled effects in order; ``B``: backend.
    Returns ``(derivatives, q)``: a dict name -> derivative (units of the state
    per second) and the namespace of intermediate quantities (slips, loads,
    forces, see :mod:`drift.vehicle.effects`).
    """
    effects = tuple(effects)
    q = SimpleNamespace(x=x, u=u, p=p)

    def run(hook: str, attr: str):
        for e in effects:
            setattr(q, attr, getattr(e.effect, hook)(e.values, q, B))

    # 1. commands -> effective throttle and road-wheel angle
    q.throttle = u.throttle
    run("throttle", "throttle")
    q.delta_cmd = steering_angle(B, p, u.steering)
    q.delta = q.delta_cmd
    run("steering_angle", "delta")
    cd, sd = B.cos(q.delta), B.sin(q.delta)

    # 2. contact-point velocities in the wheel frames, slips
    vy_front = x.vy + p.lf * x.r
    q.v_lon_f = x.vx * cd + vy_front * sd
    q.v_lat_f = -x.vx * sd + vy_front * cd
    q.v_lon_r = x.vx
    q.v_lat_r = x.vy - p.lr * x.r
    q.vref_f = smooth_speed(B, q.v_lon_f, p.v_eps)
    q.vref_r = smooth_speed(B, q.v_lon_r, p.v_eps)
    surface = x.omega * p.wheel_radius
    q.kappa_f = (surface - q.v_lon_f) / q.vref_f
    q.kappa_r = (surface - q.v_lon_r) / q.vref_r
    q.alpha_f = -B.atan(q.v_lat_f / q.vref_f)
    q.alpha_r = -B.atan(q.v_lat_r / q.vref_r)
    for e in effects:
        q.kappa_f, q.alpha_f, q.kappa_r, q.alpha_r = e.effect.slips(e.values, q, B)

    # 3. tire curves and force coefficients per unit load
    q.tire_f = TireCurves(p.tire_b_front, p.tire_c_front, p.tire_d_front,
                          p.tire_b_long, p.tire_c_long, p.tire_d_long)
    q.tire_r = TireCurves(p.tire_b_rear, p.tire_c_rear, p.tire_d_rear,
                          p.tire_b_long, p.tire_c_long, p.tire_d_long)
    for e in effects:
        q.tire_f, q.tire_r = e.effect.tires(e.values, q, B)
    q.mu_f = pure_slip(B, q.tire_f, q.kappa_f, q.alpha_f)
    q.mu_r = pure_slip(B, q.tire_r, q.kappa_r, q.alpha_r)
    for e in effects:
        q.mu_f, q.mu_r = e.effect.tire_coefficients(e.values, q, B)

    # 4. normal loads
    wheelbase = p.lf + p.lr
    q.fz_f = p.mass * GRAVITY * p.lr / wheelbase
    q.fz_r = p.mass * GRAVITY * p.lf / wheelbase
    for e in effects:
        q.fz_f, q.fz_r = e.effect.normal_loads(e.values, q, B)

    # 5. forces
    q.fx_f, q.fy_f = q.fz_f * q.mu_f[0], q.fz_f * q.mu_f[1]
    q.fx_r, q.fy_r = q.fz_r * q.mu_r[0], q.fz_r * q.mu_r[1]
    q.drive = p.motor_force * q.throttle
    run("drive_force", "drive")
    q.res_x, q.res_y, q.res_torque = 0.0, 0.0, 0.0
    for e in effects:
        fx, fy, torque = e.effect.resistance(e.values, q, B)
        q.res_x, q.res_y, q.res_torque = q.res_x + fx, q.res_y + fy, q.res_torque + torque

    # 6. rigid body and wheel
    fy_front_body = q.fx_f * sd + q.fy_f * cd
    q.force_x = q.fx_f * cd - q.fy_f * sd + q.fx_r - q.res_x
    q.force_y = fy_front_body + q.fy_r - q.res_y
    q.moment_z = p.lf * fy_front_body - p.lr * q.fy_r
    deriv = {
        "vx": q.force_x / p.mass + x.r * x.vy,
        "vy": q.force_y / p.mass - x.r * x.vx,
        "r": q.moment_z / p.yaw_inertia,
        "omega": (p.wheel_radius * (q.drive - q.fx_f - q.fx_r) - q.res_torque) / p.wheel_inertia,
    }
    for e in effects:
        own = e.effect.derivatives(e.values, q, B)
        stray = set(own) - set(e.effect.states)
        if stray:
            raise ValueError(f"effect {e.name!r} returned derivatives {sorted(stray)} of states "
                             f"it does not declare (states={e.effect.states})")
        deriv.update(own)
    return deriv, q


def pose_rates(B: Backend, vx, vy, r, psi):
    """World-frame pose derivatives ``(x_dot, y_dot, psi_dot)`` (m/s, m/s, rad/s)."""
    c, s = B.cos(psi), B.sin(psi)
    return vx * c - vy * s, vx * s + vy * c, r


@dataclass(frozen=True)
class Model:
    """Base parameters plus a tuple of enabled effects (immutable).

    ``Model()`` is the bare single-track model of the DART car.
    :meth:`with_effect` / :meth:`without_effect` return new models;
    :meth:`rhs` evaluates the equations with a chosen backend.
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    effects: tuple[EnabledEffect, ...] = ()

    def __post_init__(self):
        if not isinstance(self.params, VehicleParams):
            raise TypeError(f"Model.params must be VehicleParams, got {type(self.params).__name__}")
        effects = tuple(self.effects)
        object.__setattr__(self, "effects", effects)
        seen: set[str] = set()
        states = list(CORE)
        for e in effects:
            if not isinstance(e, EnabledEffect):
                raise TypeError(f"Model.effects must hold EnabledEffect, got {e!r}")
            if e.name in seen:
                raise ValueError(f"effect {e.name!r} enabled twice")
            seen.add(e.name)
            for s in e.effect.states:
                if s in states or s in POSE:
                    raise ValueError(f"effect {e.name!r} declares state {s!r}, which already exists")
                states.append(s)
            e.effect.check(e.values, self.params)

    # -- effects ----------------------------------------------------------------
    @property
    def effect_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.effects)

    def has_effect(self, name: str) -> bool:
        return name in self.effect_names

    def effect(self, name: str) -> EnabledEffect:
        """The enabled effect called ``name``; ``KeyError`` naming it otherwise."""
        for e in self.effects:
            if e.name == name:
                return e
        raise KeyError(f"effect {name!r} is not enabled in this model; enabled: "
                       f"{list(self.effect_names)}")

    def with_effect(self, effect: str | Effect, **values: float) -> "Model":
        """New model with ``effect`` enabled (or its parameters updated).

        ``effect`` is a name from :data:`~drift.vehicle.effects.EFFECTS` or a
        user :class:`~drift.vehicle.effects.Effect` object. Unset parameters keep
        their current value if the effect is already enabled, else the default.
        """
        obj = get_effect(effect)
        effects = list(self.effects)
        for i, e in enumerate(effects):
            if e.name == obj.name:
                effects[i] = EnabledEffect(obj, obj.values({**e.values, **values}))
                return replace(self, effects=tuple(effects))
        return replace(self, effects=tuple(effects) + (EnabledEffect(obj, obj.values(values)),))

    def without_effect(self, name: str) -> "Model":
        """New model with the effect called ``name`` removed."""
        self.effect(name)
        return replace(self, effects=tuple(e for e in self.effects if e.name != name))

    # -- states -------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        """ODE state names: :data:`CORE` then each effect's states, in effect order."""
        return CORE + tuple(s for e in self.effects for s in e.effect.states)

    @property
    def delay(self) -> float:
        """Total actuation delay (s) of the enabled effects."""
        return float(sum(e.effect.delay(e.values) for e in self.effects))

    def initial_state(self, x0: State | Mapping[str, float], u0=(0.0, 0.0)) -> State:
        """Complete ``x0`` (core states required) with effect states and pose defaults.

        Missing effect states take the effect's ``initial_state``; missing pose
        is 0. Raises ``KeyError`` for missing core states or unknown names and
        ``ValueError`` for non-finite values.
        """
        given = x0.as_dict() if isinstance(x0, State) else dict(x0)
        allowed = set(self.state_names) | set(POSE)
        unknown = sorted(set(given) - allowed)
        if unknown:
            raise KeyError(f"x0 has unknown state(s) {unknown}; this model's states are "
                           f"{list(self.state_names) + list(POSE)}")
        missing = [n for n in CORE if n not in given]
        if missing:
            raise KeyError(f"x0 lacks core state(s) {missing}")
        core = State(**{n: given[n] for n in CORE})
        values = dict(given)
        for e in self.effects:
            for name, value in e.effect.initial_state(e.values, core, Input(*u0)).items():
                values.setdefault(name, value)
        for n in POSE:
            values.setdefault(n, 0.0)
        out = {}
        for n in self.state_names + POSE:
            if n not in values:
                raise KeyError(f"x0 lacks state {n!r} and its effect gives no initial value")
            try:
                value = float(values[n])
            except (TypeError, ValueError):
                raise TypeError(f"x0.{n} must be a real number, got {values[n]!r}") from None
            if not np.isfinite(value):
                raise ValueError(f"x0.{n} is not finite ({value})")
            out[n] = value
        return State(**out)

    # -- parameters ---------------------------------------------------------------
    def parameter_specs(self) -> dict[str, Param]:
        """Flat name -> spec: base fields (``"mass"``) and ``"effect.param"`` names."""
        specs = {s.name: s for s in VehicleParams.specs()}
        for e in self.effects:
            specs.update({f"{e.name}.{p.name}": p for p in e.effect.params})
        return specs

    def parameters(self) -> dict[str, float]:
        """Flat name -> current value (same names as :meth:`parameter_specs`)."""
        values = self.params.as_dict()
        for e in self.effects:
            values.update({f"{e.name}.{k}": v for k, v in e.values.items()})
        return values

    def with_parameters(self, values: Mapping[str, float]) -> "Model":
        """New model with some flat-named parameters changed (validated)."""
        base, per_effect = _split_names(self, values)
        model = replace(self, params=replace(self.params, **base)) if base else self
        for name, vals in per_effect.items():
            model = model.with_effect(model.effect(name).effect, **vals)
        return model

    def _resolved(self, theta: Mapping[str, Any] | None):
        if not theta:
            return self.params, self.effects
        base, per_effect = _split_names(self, theta)
        params = Overlay(self.params, base) if base else self.params
        effects = tuple(EnabledEffect(e.effect, Values({**e.values, **per_effect.get(e.name, {})}))
                        for e in self.effects)
        return params, effects

    # -- equations ------------------------------------------------------------------
    def rhs(self, x: State, u, backend: Backend = NP, theta: Mapping[str, Any] | None = None
            ) -> State:
        """State derivative ``x_dot = f(x, u)`` as a :class:`State` (``state_names``).

        ``u`` is an :class:`Input` or a pair ``(steering, throttle)``. ``theta``
        optionally overrides flat-named parameters with numbers or CasADi
        symbols, without validation (for derivatives with respect to them).
        """
        u = self._check_point(x, u, backend)
        params, effects = self._resolved(theta)
        deriv, _ = vehicle_rhs(x, u, params, effects, backend)
        return State(**{n: deriv[n] for n in self.state_names})

    def _check_point(self, x, u, backend: Backend) -> Input:
        """Names always; finiteness for numeric (numpy) evaluation. Returns ``Input``."""
        if not isinstance(x, State):
            raise TypeError(f"x must be a State, got {type(x).__name__}")
        missing = [n for n in self.state_names if n not in x.names]
        if missing:
            raise KeyError(f"state lacks {missing} (model states: {list(self.state_names)})")
        if len(u) != 2:
            raise ValueError(f"u must be (steering, throttle), got {len(u)} values")
        u = Input(*u)
        if backend is NP:
            for n in self.state_names:
                if not np.all(np.isfinite(getattr(x, n))):
                    raise ValueError(f"state {n} is not finite: {getattr(x, n)!r}")
            for n, value in zip(Input._fields, u):
                if not np.all(np.isfinite(value)):
                    raise ValueError(f"input {n} is not finite: {value!r}")
        return u

    def quantities(self, x: State, u, backend: Backend = NP,
                   theta: Mapping[str, Any] | None = None) -> SimpleNamespace:
        """All intermediate quantities (slips, loads, tire forces, drive) at ``(x, u)``."""
        u = self._check_point(x, u, backend)
        params, effects = self._resolved(theta)
        return vehicle_rhs(x, u, params, effects, backend)[1]

    def rhs_vector(self, x, u, backend: Backend = NP, theta=None):
        """``f`` on vectors: ``x`` in ``state_names`` order (n,), ``u`` = (steering, throttle)."""
        state = State.from_array(self.state_names, x)
        d = self.rhs(state, (u[0], u[1]), backend, theta)
        return backend.stack([getattr(d, n) for n in self.state_names])

    def casadi_function(self, theta_names: Iterable[str] = (), sym: str = "SX"):
        """CasADi ``Function('f', [x, u(, theta)], [x_dot])`` of the same equations.

        ``x``: (n, 1) in ``state_names`` order, ``u``: (2, 1), ``theta``: values of
        ``theta_names`` (flat parameter names) when given. ``sym`` is ``"SX"`` or
        ``"MX"``.
        """
        import casadi

        kind = {"SX": casadi.SX, "MX": casadi.MX}[sym]
        n = len(self.state_names)
        x, u = kind.sym("x", n), kind.sym("u", 2)
        theta_names = tuple(theta_names)
        specs = self.parameter_specs()
        for name in theta_names:
            if name not in specs:
                raise KeyError(f"unknown parameter {name!r}; known: {sorted(specs)}")
        if theta_names:
            th = kind.sym("theta", len(theta_names))
            theta = {name: th[i] for i, name in enumerate(theta_names)}
            return casadi.Function("f", [x, u, th], [self.rhs_vector(x, u, CA, theta)],
                                   ["x", "u", "theta"], ["xdot"])
        return casadi.Function("f", [x, u], [self.rhs_vector(x, u, CA)], ["x", "u"], ["xdot"])

    # -- presentation --------------------------------------------------------------
    def describe(self) -> str:
        """Plain-text table of every parameter (base and effects) with units."""
        specs, values = self.parameter_specs(), self.parameters()
        rows = [(name, f"{values[name]:.6g}", s.unit, f"[{s.lower:g}, {s.upper:g}]", s.meaning)
                for name, s in specs.items()]
        head = f"effects: {', '.join(self.effect_names) or '(none)'}"
        return head + "\n" + format_table(rows, ("parameter", "value", "unit", "bounds", "meaning"))


def _split_names(model: Model, values: Mapping[str, Any]):
    """Split flat parameter names into base-field and per-effect dicts (``KeyError`` if unknown)."""
    specs = model.parameter_specs()
    base: dict[str, Any] = {}
    per_effect: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        if name not in specs:
            raise KeyError(f"unknown parameter {name!r} for a model with effects "
                           f"{list(model.effect_names)}; known: {sorted(specs)}")
        if "." in name:
            eff, par = name.split(".", 1)
            per_effect.setdefault(eff, {})[par] = value
        else:
            base[name] = value
    return base, per_effect
