"""Named, parameterized physical effects that can be switched on and off.

A model is base parameters plus a tuple of enabled effects
(:class:`~drift.vehicle.model.Model`). Each effect is a stateless object with a
``name``, its parameter specifications (:class:`~drift.vehicle.params.Param`:
name, unit, default, bounds, meaning) and one or more *hooks*. The equations in
:func:`drift.vehicle.model.vehicle_rhs` compute a fixed sequence of named
intermediate quantities; at each stage every enabled effect's hook receives the
quantities computed so far (``q``) and returns the new value of that stage.
Hooks run in the order the effects were enabled. Stages, in order:

========================  =====================================================
hook                      returns (``q`` attribute it replaces)
========================  =====================================================
``throttle``              effective throttle ``q.throttle`` (-)
``steering_angle``        road-wheel angle ``q.delta`` (rad); ``q.delta_cmd``
                          is the angle the steering map gives the command
``slips``                 ``(q.kappa_f, q.alpha_f, q.kappa_r, q.alpha_r)``,
                          longitudinal slips (-) and slip angles (rad)
``tires``                 ``(q.tire_f, q.tire_r)``, :class:`TireCurves`
``tire_coefficients``     ``(q.mu_f, q.mu_r)``, each ``(mu_x, mu_y)`` per unit
                          load, from ``q.kappa_f, q.alpha_f, q.kappa_r,
                          q.alpha_r``
``normal_loads``          ``(q.fz_f, q.fz_r)`` axle normal loads (N)
``drive_force``           motor drive force at the wheels ``q.drive`` (N)
``resistance``            *added up*: ``(Fx, Fy, T)``, body-frame forces (N)
                          opposing motion and a torque on the wheel (N m)
``derivatives``           time derivatives of the effect's own ``states``
========================  =====================================================

Also available in ``q``: ``q.x`` (the :class:`~drift.vehicle.model.State`),
``q.u`` (the commands), ``q.p`` (vehicle parameters), the wheel-frame contact
velocities ``q.v_lon_f, q.v_lat_f, q.v_lon_r, q.v_lat_r`` and their regularised
magnitudes ``q.vref_f, q.vref_r`` (m/s), and from the ``drive_force`` stage
on the tire forces ``q.fx_f, q.fy_f, q.fx_r, q.fy_r`` (N, wheel frames). Two
hooks act outside the ODE:
``delay`` (seconds of actuation delay, applied by the simulator) and
``initial_state`` (values of the effect's states when the caller gives none).

Hooks must use only the backend ``B`` for math (no ``if`` on values), so the same
code runs with numpy and CasADi.

Extension point: a user-defined effect subclasses :class:`Effect` and is passed
as an object, without editing the library::

    from drift.vehicle import Effect, Param, sigma_s

    class DrivetrainFriction(Effect):
        '''Coulomb friction torque in the drivetrain, T = T0 tanh(omega / omega0).'''

        name = "drivetrain_friction"
        params = (Param("torque", "N m", 0.005, 0.0, 0.5, "Coulomb drivetrain torque"),
                  Param("omega0", "rad/s", 5.0, 0.1, 100.0, "smoothing wheel speed"))

        def resistance(self, v, q, B):
            return 0.0, 0.0, v.torque * B.tanh(q.x.omega / v.omega0)

    model = sigma_s().with_effect(DrivetrainFriction(), torque=0.01)
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from drift.vehicle.backend import smooth_abs
from drift.vehicle.params import GRAVITY, Param, Values, format_table
from drift.vehicle.tires import TireCurves, magic


def plausible_text(effect, p: Param) -> str:
    """The plausible range of ``p`` as text: the numbers, or the rule of an effect whose range
    scales with the car (:meth:`Effect.plausible` overridden)."""
    rule = getattr(effect, "PLAUSIBLE_RULES", {}).get(p.name)
    return rule or f"[{p.plausible_range[0]:g}, {p.plausible_range[1]:g}]"


class Effect:
    """Base class of a physical effect; every hook defaults to "no change".

    Subclasses set ``name`` (identifier), ``params`` (tuple of
    :class:`~drift.vehicle.params.Param`), optionally ``states`` (names of the
    internal ODE states the effect adds) and override hooks (see the module
    docstring for the order and meaning of each).
    """

    name: str = ""
    params: tuple[Param, ...] = ()
    states: tuple[str, ...] = ()

    # -- parameters -----------------------------------------------------------
    def values(self, given: Mapping[str, Any] | None = None) -> Values:
        """Defaults overridden by ``given``, validated against the bounds.

        Raises ``KeyError`` for a name the effect does not have and
        ``ValueError``/``TypeError`` for a value out of bounds or not a number.
        """
        given = dict(given or {})
        known = {p.name: p for p in self.params}
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise KeyError(f"effect {self.name!r} has no parameter(s) {unknown}; "
                           f"its parameters are {sorted(known)}")
        return Values({p.name: p.check(given.get(p.name, p.default), self.name)
                       for p in self.params})

    def check(self, v: Values, params) -> None:
        """Cross-check ``v`` against the vehicle parameters; raise ``ValueError``."""

    def plausible(self, params) -> dict[str, tuple[float, float]]:
        """Parameter name -> the range the physics allows (:attr:`Param.plausible_range`) for
        a car with the vehicle parameters ``params`` (an effect whose range scales with the car
        overrides this)."""
        return {p.name: p.plausible_range for p in self.params}

    def describe(self) -> str:
        """Plain-text table of the effect's parameters."""
        doc = (type(self).__doc__ or "").strip().splitlines()
        head = f"{self.name}: {doc[0] if doc else ''}"
        if not self.params:
            return head + "\n(no parameters)"
        rows = [(p.name, f"{p.default:g}", p.unit, f"[{p.lower:g}, {p.upper:g}]",
                 plausible_text(self, p), p.meaning) for p in self.params]
        return head + "\n" + format_table(rows, ("parameter", "default", "unit", "bounds",
                                                 "plausible", "meaning"))

    def __repr__(self):
        return f"<effect {self.name}>"

    # Effects are stateless: two objects of the same class are the same effect
    # (so models compare equal after pickling, e.g. across worker processes).
    def __eq__(self, other):
        return type(self) is type(other) and self.name == other.name

    def __hash__(self):
        return hash((type(self).__qualname__, self.name))

    # -- hooks inside the ODE (identity by default) -----------------------------
    def throttle(self, v, q, B):
        return q.throttle

    def steering_angle(self, v, q, B):
        return q.delta

    def slips(self, v, q, B):
        return q.kappa_f, q.alpha_f, q.kappa_r, q.alpha_r

    def tires(self, v, q, B):
        return q.tire_f, q.tire_r

    def tire_coefficients(self, v, q, B):
        return q.mu_f, q.mu_r

    def normal_loads(self, v, q, B):
        return q.fz_f, q.fz_r

    def drive_force(self, v, q, B):
        return q.drive

    def resistance(self, v, q, B):
        return 0.0, 0.0, 0.0

    def derivatives(self, v, q, B) -> dict:
        return {}

    # -- hooks outside the ODE --------------------------------------------------
    def delay(self, v) -> float:
        """Actuation delay (s) this effect adds; applied by the simulator."""
        return 0.0

    def initial_state(self, v, x, u) -> dict:
        """Initial values of ``states`` given the core state ``x`` and first command ``u``."""
        return {}


class ServoLag(Effect):
    """Steering servo: first-order lag with a rate limit.

    ``delta_dot = rate tanh((delta_cmd - delta) / (tau rate))`` (rad/s), where
    ``delta_cmd`` is the steering map of the command. For small errors this is
    the first-order lag ``(delta_cmd - delta)/tau``; large steps are slewed at
    no more than ``rate``. Adds the state ``delta`` (rad), which then is the
    road-wheel angle. Plausible range (hobby servos 0.03-0.2 s, 3-15 rad/s): ``tau``
    0.02-0.3 s, ``rate`` above 1 rad/s (at its upper bound: no rate limit seen)
    (DART's own fit uses a first-order steering filter; 0.1 s is our default).
    Initial ``delta`` is 0 (wheels straight) unless the caller gives it.
    """

    name = "servo_lag"
    params = (Param("tau", "s", 0.1, 0.005, 2.0, "time constant of the steering servo",
                    plausible=(0.02, 0.3)),
              Param("rate", "rad/s", 8.0, 0.1, 100.0, "maximum steering slew rate",
                    plausible=(1.0, 100.0)))     # the upper bound: no rate limit in the logs
    states = ("delta",)

    def steering_angle(self, v, q, B):
        return q.x.delta

    def derivatives(self, v, q, B):
        error = q.delta_cmd - q.x.delta
        return {"delta": v.rate * B.tanh(error / (v.tau * v.rate))}

    def initial_state(self, v, x, u):
        return {"delta": 0.0}


class Latency(Effect):
    """Actuation delay: the commands act ``delay`` seconds after they are issued.

    ``u_applied(t) = u_cmd(t - delay)``, with the commands before ``t = 0`` equal
    to zero. Handled by the simulator (a command history), not in the ODE, and
    rounded to the nearest inner integration step. Plausible range 0-0.25 s (a
    10 Hz on-board loop and radio link give about 0.05-0.1 s).
    """

    name = "latency"
    params = (Param("delay", "s", 0.05, 0.0, 1.0, "time from command to actuation",
                    plausible=(0.0, 0.25)),)

    def delay(self, v):
        return v.delay


class CombinedSlip(Effect):
    """Friction-circle coupling of longitudinal and lateral tire force.

    With the longitudinal slip ``kappa`` and the lateral slip
    ``sigma = tan(alpha) = -v_lat / vref`` (both are contact-patch sliding
    velocities over the same reference speed), the combined slip is
    ``s = sqrt(kappa^2 + (w sigma)^2 + 1e-12)`` and each direction takes its share
    of the curve at the combined slip::

        mu_x = mu_x0(s) kappa / s,      mu_y = mu_y0(atan(s / w)) w sigma / s

    (``mu_x0, mu_y0``: the pure-slip curves). With ``sigma = 0`` or
    ``kappa = 0`` this is pure slip. For a fully sliding tire and ``w = 1`` the
    force opposes the sliding velocity of the contact patch (Coulomb) and its
    magnitude stays below the curves' peaks: a spinning wheel loses lateral grip,
    the mechanism of a power-on drift (the theoretical-slip models of the
    drifting literature). ``w`` (dimensionless) weights lateral against
    longitudinal slip (an anisotropic friction ellipse in slip space);
    plausible 0.3-3.
    """

    name = "combined_slip"
    params = (Param("slip_weight", "-", 1.0, 0.1, 10.0,
                    "weight of lateral slip tan(alpha) against longitudinal slip in the combined slip",
                    plausible=(0.3, 3.0)),)

    def tire_coefficients(self, v, q, B):
        w = v.slip_weight

        def coupled(tire: TireCurves, kappa, alpha):
            sigma = B.tan(alpha)
            s = B.sqrt(kappa * kappa + (w * sigma) * (w * sigma) + 1e-12)
            mu_x = magic(B, tire.bx, tire.cx, tire.dx, s) * kappa / s
            mu_y = magic(B, tire.b, tire.c, tire.d, B.atan(s / w)) * (w * sigma) / s
            return mu_x, mu_y

        return coupled(q.tire_f, q.kappa_f, q.alpha_f), coupled(q.tire_r, q.kappa_r, q.alpha_r)


class LoadTransfer(Effect):
    """Quasi-static longitudinal load transfer from the CoM height.

    ``dFz = (h / l) X`` moves load from the front to the rear axle, with ``X``
    the body-x sum of the tire forces (N) and ``l = lf + lr``. Because the tire
    forces are proportional to the normal loads (``F = Fz mu``) this is solved in
    closed form: with ``a_f = mu_xf cos(delta) - mu_yf sin(delta)`` and
    ``a_r = mu_xr`` (body-x force per unit load),
    ``dFz = (h/l)(Fz_f0 a_f + Fz_r0 a_r) / (1 - (h/l)(a_r - a_f))``,
    ``Fz_f = Fz_f0 - dFz``, ``Fz_r = Fz_r0 + dFz``. Resistances (small, not
    load-proportional) are left out of ``X``. Plausible CoM height for this car
    0.03-0.06 m.
    """

    name = "load_transfer"
    params = (Param("cog_height", "m", 0.04, 0.0, 0.1,
                    "CoM height above ground (plausible 0.04: 0.023 m wheels, chassis and the "
                    "computer on top; not in the README)"),)

    def check(self, v, params):
        # Keep the closed form's denominator >= 0.1 for any force direction.
        peak = max(params.tire_d_front, params.tire_d_rear, params.tire_d_long)
        if 2.0 * peak * v.cog_height / params.wheelbase > 0.9:
            raise ValueError(f"effect 'load_transfer': cog_height={v.cog_height} m is too high "
                             f"for wheelbase {params.wheelbase} m and peak friction {peak} "
                             "(need 2 D h / l <= 0.9)")

    def normal_loads(self, v, q, B):
        ratio = v.cog_height / (q.p.lf + q.p.lr)
        (mu_xf, mu_yf), (mu_xr, _) = q.mu_f, q.mu_r
        a_f = mu_xf * B.cos(q.delta) - mu_yf * B.sin(q.delta)
        a_r = mu_xr
        d_fz = ratio * (q.fz_f * a_f + q.fz_r * a_r) / (1.0 - ratio * (a_r - a_f))
        return q.fz_f - d_fz, q.fz_r + d_fz


class MotorCurve(Effect):
    """Back-EMF: the drive force falls linearly with wheel speed.

    ``F = F0 - |F0| omega R / v_free`` (N), with ``F0`` the force before this
    effect and ``|.|`` smoothed (``sqrt(F0^2 + 1e-6) - 1e-3``). This is the
    average of a PWM-driven DC motor that coasts in the off phase: current flows
    only for the duty fraction and the EMF opposes it, so the force is zero at
    the free speed ``v_free`` (m/s at the wheel surface), and braking against
    the motion (plugging) is stronger at speed. At full throttle it equals the
    DART fit ``(25.36 - 4.815 v)`` with ``v_free = 25.36 / 4.815 = 5.267`` m/s.
    Plausible range 2-20 m/s for this class of car.
    """

    name = "motor_curve"
    params = (Param("v_free", "m/s", 25.36 / 4.815, 0.5, 50.0,
                    "wheel surface speed at which the motor force vanishes (no-load speed)",
                    plausible=(2.0, 20.0)),)

    def drive_force(self, v, q, B):
        f0 = q.drive
        return f0 - smooth_abs(B, f0, 1e-3) * q.x.omega * q.p.wheel_radius / v.v_free


class MotorDeadband(Effect):
    """Throttle deadband of the speed controller.

    ``throttle_eff = throttle - t0 tanh(throttle / t0)`` (dimensionless): about 0
    for ``|throttle| < t0``, ``throttle - t0 sign(throttle)`` above. With the
    default ``t0 = 0.1638`` (DART fit ``c = -0.1638``) the motor force at full
    throttle is ``0.836 F_motor``, as in the DART motor fit. Plausible 0-0.4.
    """

    name = "motor_deadband"
    params = (Param("threshold", "-", 0.1638, 1e-3, 0.9,
                    "throttle below which the motor gives no force",
                    plausible=(1e-3, 0.4)),)

    def throttle(self, v, q, B):
        t0 = v.threshold
        return q.throttle - t0 * B.tanh(q.throttle / t0)


class RollingResistance(Effect):
    """Rolling resistance with viscous and aerodynamic drag on the body.

    ``Fx = c_roll tanh(vx / v_roll) + c_visc vx + c_drag V vx`` and
    ``Fy = c_drag V vy`` (N, opposing motion), ``V = sqrt(vx^2 + vy^2 + 1e-6)``.
    The rolling and viscous terms are the DART fit
    ``1.266 tanh(7.666 v) + 0.7393 v`` (``v_roll = 1/7.666`` m/s). The DART fit's
    quadratic term is negative (-0.1123 v^2: a fit valid below ~3 m/s that would
    propel the car above 6.6 m/s); we use a positive aerodynamic drag instead,
    ``c_drag = rho Cd A / 2 ~ 0.01`` N s^2/m^2 (A ~ 0.02 m^2, Cd ~ 0.8). Plausible: ``c_roll``
    up to 0.15 m g and ``c_visc`` up to 0.2 m g per m/s (small cars on a hard floor roll at
    0.01-0.1 of their weight), ``v_roll`` 0.01-1 m/s, ``c_drag`` up to 0.1 (A up to 0.1 m^2).
    """

    name = "rolling_resistance"
    params = (Param("c_roll", "N", 1.266, 0.0, 20.0, "rolling (Coulomb) resistance force"),
              Param("v_roll", "m/s", 1.0 / 7.666, 1e-3, 5.0, "speed scale of the rolling term's tanh",
                    plausible=(0.01, 1.0)),
              Param("c_visc", "N s/m", 0.7393, 0.0, 20.0, "viscous resistance coefficient"),
              Param("c_drag", "N s^2/m^2", 0.01, 0.0, 5.0, "aerodynamic drag coefficient rho Cd A / 2",
                    plausible=(0.0, 0.1)))
    #: plausible ``c_roll / (m g)`` (a rolling-resistance coefficient) and ``c_visc / (m g)``
    #: (1/(m/s)): small cars on a hard floor roll at 0.01-0.1 of their weight.
    ROLL_OF_WEIGHT, VISC_OF_WEIGHT = 0.15, 0.2
    PLAUSIBLE_RULES = {"c_roll": f"[0, {ROLL_OF_WEIGHT:g} m g]",
                       "c_visc": f"[0, {VISC_OF_WEIGHT:g} m g s/m]"}

    def plausible(self, params) -> dict[str, tuple[float, float]]:
        g = params.mass * GRAVITY
        return {**super().plausible(params), "c_roll": (0.0, self.ROLL_OF_WEIGHT * g),
                "c_visc": (0.0, self.VISC_OF_WEIGHT * g)}

    def resistance(self, v, q, B):
        vx, vy = q.x.vx, q.x.vy
        speed = B.sqrt(vx * vx + vy * vy + 1e-6)
        fx = v.c_roll * B.tanh(vx / v.v_roll) + v.c_visc * vx + v.c_drag * speed * vx
        fy = v.c_drag * speed * vy
        return fx, fy, 0.0


class FrictionChange(Effect):
    """Surface friction change: all tire peak coefficients scaled by ``mu_scale``.

    ``D -> mu_scale D`` for the lateral curves of both axles and the
    longitudinal curve (``B``, ``C`` unchanged: the curves keep their shape and
    saturate lower). The default 0.5 is a low-friction floor: in the DART
    tape-and-tile drift logs the total horizontal force ``m V |r|`` is about
    6 N, about 0.4 of ``m g``, against peaks of about 0.85 fitted on the lab
    floor. Plausible 0.1 (ice) to 1.2.
    """

    name = "friction_change"
    params = (Param("mu_scale", "-", 0.5, 0.05, 2.0,
                    "surface friction relative to the fitted tire curves",
                    plausible=(0.1, 1.2)),)

    def tires(self, v, q, B):
        def scaled(t: TireCurves):
            return t._replace(d=v.mu_scale * t.d, dx=v.mu_scale * t.dx)

        return scaled(q.tire_f), scaled(q.tire_r)


class RearDrive(Effect):
    """Rear-wheel drive: the front wheels roll freely.

    The front longitudinal slip is zero (``kappa_f = 0``: no drive or brake
    force at the front, so the front keeps its full lateral grip) and the
    lumped wheel speed ``omega`` is the rear axle's. The DART car is 4WD (its
    source fits longitudinal force on both axles); many drifting cars, and the
    classic analyses of power-on drift, are rear-driven. No parameters.
    """

    name = "rear_drive"

    def slips(self, v, q, B):
        return 0.0 * q.kappa_f, q.alpha_f, q.kappa_r, q.alpha_r


class KineticFriction(Effect):
    """Friction that falls past the peak: a sliding contact patch grips less (kinetic friction).

    With the sliding speed of each contact patch ``v_s = vref sqrt(kappa^2 + tan(alpha)^2)``
    (m/s: the speed of the patch over the ground, from the slips of the ``slips`` stage), both
    force coefficients of that axle are scaled by::

        f = k + (1 - k) / (1 + (v_s / v_slide)^2)

    so the force keeps its direction (along the patch's slip velocity with ``combined_slip``)
    and falls from the curves' value at small sliding speed (``f = 1`` to second order) to the
    fraction ``k`` (kinetic over peak friction) when the patch slides much faster than
    ``v_slide``. The magic-formula curves at C < 1 never fall past their peak; rubber on a smooth
    floor does (the Stribeck-like fall of kinetic friction): a wheel spinning at 3 m/s under a
    car moving at 1 m/s drives it less than the peak. Plausible ``k`` 0.3-1, ``v_slide``
    0.2-3 m/s. Off in every built-in world.
    """

    name = "kinetic_friction"
    params = (Param("kinetic_ratio", "-", 0.6, 0.05, 1.0,
                    "friction of a fast-sliding patch relative to the curves (kinetic / peak)",
                    plausible=(0.3, 1.0)),
              Param("v_slide", "m/s", 1.0, 0.02, 20.0,
                    "sliding speed of the contact patch at which the friction is half-way down",
                    plausible=(0.2, 3.0)))

    def tire_coefficients(self, v, q, B):
        def scaled(mu, kappa, alpha, vref):
            sigma = B.tan(alpha)
            slide = vref * B.sqrt(kappa * kappa + sigma * sigma + 1e-12) / v.v_slide
            f = v.kinetic_ratio + (1.0 - v.kinetic_ratio) / (1.0 + slide * slide)
            return mu[0] * f, mu[1] * f

        return (scaled(q.mu_f, q.kappa_f, q.alpha_f, q.vref_f),
                scaled(q.mu_r, q.kappa_r, q.alpha_r, q.vref_r))


class MotorLag(Effect):
    """Drivetrain/motor time constant: the effective throttle follows the command with a lag.

    ``throttle_lag_dot = (throttle_in - throttle_lag) / tau`` (1/s), where ``throttle_in`` is
    the effective throttle of the effects before this one (the command if none), and
    ``throttle_lag`` (dimensionless) is then the effective throttle: the motor current and the
    speed controller's ramp do not follow a throttle step at once. The DART authors' own model
    filters the throttle with a time constant of about 0.084 s (the default). Plausible
    0.01-0.5 s. Adds the state ``throttle_lag``, 0 at the start unless the caller gives it (the
    first command in :meth:`initial_state`). Off in every built-in world.
    """

    name = "motor_lag"
    params = (Param("tau", "s", 0.084, 0.005, 2.0,
                    "time constant of the motor's response to throttle",
                    plausible=(0.01, 0.5)),)
    states = ("throttle_lag",)

    def throttle(self, v, q, B):
        q.motor_lag_input = q.throttle
        return q.x.throttle_lag

    def derivatives(self, v, q, B):
        return {"throttle_lag": (q.motor_lag_input - q.x.throttle_lag) / v.tau}

    def initial_state(self, v, x, u):
        return {"throttle_lag": u.throttle}


class BrakeReverse(Effect):
    """The speed controller's brake and reverse (an RC car's ESC).

    A hobby speed controller does not drive backwards when the throttle goes below neutral
    while the car rolls forward: it **brakes**, with a force that opposes the wheel's motion
    and vanishes at standstill; it **reverses** only after the throttle has rested at neutral
    with the car stopped for about :attr:`NEUTRAL_PAUSE_S` seconds. With ``u`` the throttle
    command, ``t`` the effective throttle of the effects before this one, ``F`` the drive force
    before this one (N), ``v_w = omega R`` (m/s, wheel surface speed) and the state
    ``reverse_armed`` ``a`` (0: brake, 1: reverse)::

        a_dot = n(u) s(v_w) (1 - a) / 0.2 - f(u) a / 0.05
        F_new = (1 - b(t)) F + b(t) (a reverse_ratio F
                                     + (1 - a) brake_ratio F_motor t tanh(v_w / 0.3))

    with the smooth switches ``n(u) = exp(-(u / 0.05)^2)`` (throttle at neutral),
    ``s(v) = 1 / (1 + (v / 0.2)^2)`` (wheel stopped),
    ``f(u) = (1 + tanh((u - 0.1) / 0.02)) / 2`` (forward throttle: disarms reverse within
    0.05 s) and ``b(t) = (1 - tanh(t / 0.02)) / 2`` (throttle below neutral). ``brake_ratio``
    (dimensionless) is the brake force at full brake over the motor force ``F_motor``,
    ``reverse_ratio`` the reverse drive over the forward one (ESCs limit reverse to 25-100 %).
    Plausible ``brake_ratio`` 0.2-3, ``reverse_ratio`` 0.2-1.2. The neutral pause (0.2 s, as
    hobby ESCs' firmware) is fixed, not fitted: the logs barely determine it (on the second
    car's generated logs the 5-step error changes by 0.3 % between 0.01 and 0.5 s, so a fit
    drifts to a bound); subclass to change it. Adds the state ``reverse_armed``, at the start
    (of a run, or of a fitted window) 1 when the car already rolls backwards or rests stopped at
    neutral (armed, or about to be: the best guess without the command history), else 0. Off
    in every built-in world.
    """

    name = "brake_reverse"
    params = (Param("brake_ratio", "-", 1.0, 0.0, 5.0,
                    "brake force at full brake command over the motor force", plausible=(0.2, 3.0)),
              Param("reverse_ratio", "-", 0.6, 0.0, 2.0,
                    "reverse drive force over the forward drive force", plausible=(0.2, 1.2)))
    states = ("reverse_armed",)
    #: throttle band of neutral (-), the wheel speed of "stopped" (m/s), the speed over which the
    #: brake force builds up (m/s), the disarm time (s) and the neutral pause (s): fixed.
    NEUTRAL, STOPPED, BRAKE_SPEED, DISARM_S, NEUTRAL_PAUSE_S = 0.05, 0.2, 0.3, 0.05, 0.2

    def drive_force(self, v, q, B):
        wheel = q.x.omega * q.p.wheel_radius
        below = 0.5 * (1.0 - B.tanh(q.throttle / 0.02))
        a = q.x.reverse_armed
        brake = v.brake_ratio * q.p.motor_force * q.throttle * B.tanh(wheel / self.BRAKE_SPEED)
        return (1.0 - below) * q.drive + below * (a * v.reverse_ratio * q.drive + (1.0 - a) * brake)

    def derivatives(self, v, q, B):
        u = q.u.throttle
        wheel = q.x.omega * q.p.wheel_radius
        neutral = B.exp(-(u / self.NEUTRAL) ** 2)
        stopped = 1.0 / (1.0 + (wheel / self.STOPPED) ** 2)
        forward = 0.5 * (1.0 + B.tanh((u - 2.0 * self.NEUTRAL) / 0.02))
        a = q.x.reverse_armed
        return {"reverse_armed": neutral * stopped * (1.0 - a) / self.NEUTRAL_PAUSE_S
                - forward * a / self.DISARM_S}

    def initial_state(self, v, x, u):
        vx, throttle = np.asarray(x.vx, dtype=float), np.asarray(u.throttle, dtype=float)
        resting = (np.abs(throttle) < self.NEUTRAL) & (np.abs(vx) < self.STOPPED)
        armed = np.where((vx < -0.02) | resting, 1.0, 0.0)          # per window when arrays
        return {"reverse_armed": armed if armed.ndim else float(armed)}


#: Built-in effects by name (read-only). User effects need not be registered:
#: pass the object to :meth:`Model.with_effect`.
EFFECTS: Mapping[str, Effect] = MappingProxyType({e.name: e for e in (
    ServoLag(), Latency(), CombinedSlip(), LoadTransfer(), MotorCurve(), MotorDeadband(),
    RollingResistance(), FrictionChange(), RearDrive(), KineticFriction(), MotorLag(),
    BrakeReverse())})


def get_effect(name_or_effect) -> Effect:
    """The effect object for a registered name, or the object itself."""
    if isinstance(name_or_effect, Effect):
        if not name_or_effect.name or not str(name_or_effect.name).isidentifier():
            raise ValueError(f"effect {name_or_effect!r} needs an identifier as its name")
        return name_or_effect
    if isinstance(name_or_effect, str):
        try:
            return EFFECTS[name_or_effect]
        except KeyError:
            raise KeyError(f"unknown effect {name_or_effect!r}; known effects: "
                           f"{sorted(EFFECTS)} (or pass an Effect object)") from None
    raise TypeError(f"expected an effect name or Effect object, got {name_or_effect!r}")


def describe_effects(effects: Mapping[str, Effect] = EFFECTS) -> str:
    """Plain-text listing of effects and their parameters (for ``python -m drift effects``)."""
    return "\n\n".join(e.describe() for e in effects.values())
