"""Math backends: the vehicle equations are written once and evaluated with either.

A backend is a small namespace of the elementary functions the equations use.
``NP`` evaluates them with numpy (floats, arrays, or complex numbers for the
complex-step derivative test); ``CA`` evaluates them with CasADi (``SX``/``MX``
symbols for automatic differentiation and optimal control, or ``DM`` numbers).

Only analytic functions are offered on purpose: the equations contain no
``abs``, ``max`` or branches, so they are smooth everywhere (IPOPT-friendly) and
complex-step differentiation of the numpy path is exact to rounding.
Non-smooth corners are replaced by named smooth forms (:func:`smooth_abs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class Backend:
    """Elementary functions used by the vehicle equations.

    Attributes are plain callables acting element-wise. ``name`` is ``"numpy"``
    or ``"casadi"``.
    """

    name: str
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    tan: Callable[[Any], Any]
    atan: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    stack: Callable[[Any], Any]  # sequence of scalars (or equal-shape arrays) -> column


def _np_stack(items):
    items = list(items)
    if all(np.ndim(v) == 0 for v in items):
        return np.array(items)
    return np.stack(np.broadcast_arrays(*items))


def _numpy_backend() -> Backend:
    return Backend(name="numpy", sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan,
                   tanh=np.tanh, sqrt=np.sqrt, exp=np.exp, log=np.log,
                   stack=_np_stack)


def _casadi_backend() -> Backend:
    import casadi

    return Backend(name="casadi", sin=casadi.sin, cos=casadi.cos, tan=casadi.tan,
                   atan=casadi.atan, tanh=casadi.tanh, sqrt=casadi.sqrt,
                   exp=casadi.exp, log=casadi.log,
                   stack=lambda items: casadi.vertcat(*items))


#: numpy backend (floats, arrays, complex numbers).
NP = _numpy_backend()
#: CasADi backend (SX, MX, DM).
CA = _casadi_backend()


def smooth_abs(B: Backend, x, eps: float):
    """Smooth absolute value ``sqrt(x^2 + eps^2) - eps``.

    Exactly 0 at ``x = 0``, within ``eps`` of ``|x|`` everywhere, infinitely
    differentiable. ``eps`` has the unit of ``x``.
    """
    return B.sqrt(x * x + eps * eps) - eps


def smooth_speed(B: Backend, v, eps: float):
    """Regularised speed magnitude ``(v^4 + eps^4)^(1/4)`` (m/s), the slip denominator.

    Equals ``eps`` at rest and ``|v|`` to within ``eps^4 / (4 v^4)`` relative
    (1.6 % at ``v = 2 eps``, 0.1 % at ``v = 4 eps``), so slips divided by it
    stay finite and smooth when the car starts from rest while barely changing
    them at driving speed (``sqrt(v^2 + eps^2)`` would change them by
    ``eps^2 / (2 v^2)``, 12 % at ``v = 2 eps``).
    """
    v2 = v * v
    return B.sqrt(B.sqrt(v2 * v2 + eps ** 4))
