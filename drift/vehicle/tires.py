"""Tire curves and the steering map (backend-generic, one point at a time).

All forces here are per unit normal load (friction coefficients, dimensionless);
the model multiplies by the axle normal load ``Fz`` (N).
"""

from __future__ import annotations

from typing import NamedTuple

from drift.vehicle.backend import Backend


class TireCurves(NamedTuple):
    """Magic-formula coefficients of one axle.

    Lateral ``mu_y(alpha) = d sin(c atan(b alpha))`` (alpha in rad, b in 1/rad),
    longitudinal ``mu_x(kappa) = dx sin(cx atan(bx kappa))`` (kappa
    dimensionless). ``d``/``dx`` are peak friction coefficients.
    """

    b: object
    c: object
    d: object
    bx: object
    cx: object
    dx: object


def magic(B: Backend, b, c, d, slip):
    """Simplified Pacejka magic formula ``d sin(c atan(b slip))`` (odd in ``slip``)."""
    return d * B.sin(c * B.atan(b * slip))


def pure_slip(B: Backend, tire: TireCurves, kappa, alpha):
    """Uncoupled coefficients ``(mu_x(kappa), mu_y(alpha))`` of one axle."""
    return magic(B, tire.bx, tire.cx, tire.dx, kappa), magic(B, tire.b, tire.c, tire.d, alpha)


def steering_angle(B: Backend, p, command):
    """Road-wheel angle ``delta`` (rad) of a normalized steering command in [-1, 1].

    ``g = tanh(k s)/tanh(k)``, ``delta = a g + b g^2``, ``a = (left + right)/2``,
    ``b = (left - right)/2`` (see :class:`~drift.vehicle.params.VehicleParams`).
    ``delta(0) = 0``, ``delta(+1) = p.steer_left``, ``delta(-1) = -p.steer_right``.
    """
    k = p.steer_shape
    g = B.tanh(k * command) / B.tanh(k)
    a = 0.5 * (p.steer_left + p.steer_right)
    b = 0.5 * (p.steer_left - p.steer_right)
    return a * g + b * g * g
