"""An optimal-control problem stated on its own, apart from any transcription or solver.

The problem (paper §III: the step GPOPS solves on Σs) is::

    minimize    phi(x(T), T) + integral_0^T L(x(t), u(t)) dt
                + sum_j w . ((u_{j+1} - u_j) / (t_{j+1} - t_j))^2 (t_{j+1} - t_j)
    subject to  x_dot = f(x, u),           x(0) = x0
                x_lower <= x(t) <= x_upper, u_lower <= u(t) <= u_upper
                g(x(T)) = 0  or  g(x(T), u(T)) = 0   (terminal equality constraints)
                |u_{j+1} - u_j| <= rate_max (t_{j+1} - t_j)
                T fixed, or T in [T_min, T_max] (free final time)

The last sum is a control-rate regulariser and the rate limit acts on successive
control nodes ``u_j`` of whatever transcription is used (a finite difference of
the discretized control); both are off by default. A terminal constraint that also
takes the control acts on the control at ``t = T`` (both transcriptions have a
control node there): ``g(x(T), u(T)) = 0`` can pin the final commands, e.g. to the
ones that hold a steady state after ``T``.

``f``, ``L``, ``phi`` and ``g`` are CasADi functions: ``f(x, u) -> x_dot``
(the same equations as the simulator, e.g.
:meth:`drift.vehicle.Model.casadi_function`), ``L(x, u) -> scalar``,
``phi(x, T) -> scalar``, ``g(x) -> (p,)`` or ``g(x, u) -> (p,)``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class OCPDefinitionError(ValueError):
    """The optimal-control problem is inconsistent (names the field)."""


def _vector(name: str, value, size: int, allow_inf: bool = False) -> np.ndarray:
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (size,):
        raise OCPDefinitionError(f"{name} must have {size} entries, got shape {np.shape(value)}")
    if np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise OCPDefinitionError(f"{name} must be {'not NaN' if allow_inf else 'finite'}, got {arr}")
    return arr


def _check_function(name: str, fun, n_in: int, shapes: list[tuple[int, int]], n_out: int | None):
    import casadi

    if fun is None:
        return
    if not isinstance(fun, casadi.Function):
        raise OCPDefinitionError(f"{name} must be a casadi.Function, got {type(fun).__name__}")
    if fun.n_in() != n_in:
        raise OCPDefinitionError(f"{name} must take {n_in} inputs, takes {fun.n_in()}")
    for i, shape in enumerate(shapes):
        got = (fun.size1_in(i), fun.size2_in(i))
        if got != shape:
            raise OCPDefinitionError(f"{name} input {i} ({fun.name_in(i)}) must be {shape}, got {got}")
    if n_out is not None and (fun.size1_out(0), fun.size2_out(0)) != (n_out, 1):
        raise OCPDefinitionError(f"{name} output must be ({n_out}, 1), got "
                                 f"{(fun.size1_out(0), fun.size2_out(0))}")


@dataclass(frozen=True)
class OCProblem:
    """A continuous-time optimal-control problem (see the module docstring).

    Parameters
    ----------
    dynamics : casadi.Function ``f(x (n,1), u (m,1)) -> x_dot (n,1)``, units of the states per s.
    state_names, control_names : names of the ``n`` states and ``m`` controls, in vector order.
    x0 : (n,) fixed initial state.
    x_lower, x_upper : (n,) state bounds (``-inf``/``inf`` allowed); default unbounded.
    u_lower, u_upper : (m,) control bounds (finite); equal bounds fix a control.
    running_cost : ``L(x, u) -> (1,1)``, or None (no integral term).
    terminal_cost : ``phi(x (n,1), T (1,1)) -> (1,1)``, or None.
    terminal_constraint : ``g(x (n,1)) -> (p,1)``, imposed ``g(x(T)) = 0``, or
        ``g(x (n,1), u (m,1)) -> (p,1)``, imposed ``g(x(T), u(T)) = 0``; or None.
    t_final : fixed horizon T (s), or None for a free final time in ``t_bounds``.
    t_bounds : (T_min, T_max) (s) for a free final time.
    t_guess : initial guess of a free T (s).
    rate_weight : (m,) weights ``w`` of the control-rate regulariser (units of L per
        (control/s)^2 s); zeros switch it off.
    rate_max : (m,) bounds on ``|du/dt|`` (control units per s) between control nodes; inf = none.
    x_scale : (n,) positive typical magnitudes of the states: the transcription solves for
        ``x / x_scale``, so that states of very different size (a wheel speed of 100 rad/s
        next to velocities of 1 m/s) are equally well conditioned for IPOPT; default ones.
    guess : optional ``guess(t (k,) s) -> (x (k, n), u (k, m))`` initial trajectory; default
        ``x0`` held constant and controls at the middle of their bounds.
    name : label used in error messages.
    info : free-form description of where the problem came from (e.g. the target
        equilibrium of a car task); not used by the solver.
    """

    dynamics: Any
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    x0: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    x_lower: np.ndarray | None = None
    x_upper: np.ndarray | None = None
    running_cost: Any = None
    terminal_cost: Any = None
    terminal_constraint: Any = None
    t_final: float | None = None
    t_bounds: tuple[float, float] | None = None
    t_guess: float | None = None
    rate_weight: np.ndarray | None = None
    rate_max: np.ndarray | None = None
    x_scale: np.ndarray | None = None
    guess: Callable | None = field(default=None, compare=False)
    name: str = "ocp"
    info: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        states, controls = tuple(self.state_names), tuple(self.control_names)
        n, m = len(states), len(controls)
        if n == 0 or m == 0:
            raise OCPDefinitionError("a problem needs at least one state and one control")
        for kind, names in (("state", states), ("control", controls)):
            if len(set(names)) != len(names):
                raise OCPDefinitionError(f"duplicated {kind} names in {names}")
        set_(self, "state_names", states)
        set_(self, "control_names", controls)
        _check_function("dynamics", self.dynamics, 2, [(n, 1), (m, 1)], n)
        _check_function("running_cost", self.running_cost, 2, [(n, 1), (m, 1)], 1)
        _check_function("terminal_cost", self.terminal_cost, 2, [(n, 1), (1, 1)], 1)
        g = self.terminal_constraint
        with_u = g is not None and getattr(g, "n_in", lambda: 1)() == 2
        _check_function("terminal_constraint", g, 2 if with_u else 1,
                        [(n, 1), (m, 1)] if with_u else [(n, 1)], None)
        set_(self, "x0", _vector("x0", self.x0, n))
        inf = np.full(n, np.inf)
        set_(self, "x_lower", _vector("x_lower", -inf if self.x_lower is None else self.x_lower,
                                      n, allow_inf=True))
        set_(self, "x_upper", _vector("x_upper", inf if self.x_upper is None else self.x_upper,
                                      n, allow_inf=True))
        set_(self, "u_lower", _vector("u_lower", self.u_lower, m))
        set_(self, "u_upper", _vector("u_upper", self.u_upper, m))
        if np.any(self.x_lower > self.x_upper) or np.any(self.u_lower > self.u_upper):
            raise OCPDefinitionError("a lower bound exceeds its upper bound")
        outside = (self.x0 < self.x_lower) | (self.x0 > self.x_upper)
        if outside.any():
            bad = [states[i] for i in np.flatnonzero(outside)]
            raise OCPDefinitionError(f"x0 violates the state bounds for {bad}")
        set_(self, "rate_weight", _vector("rate_weight", np.zeros(m) if self.rate_weight is None
                                          else self.rate_weight, m))
        set_(self, "rate_max", _vector("rate_max", np.full(m, np.inf) if self.rate_max is None
                                       else self.rate_max, m, allow_inf=True))
        set_(self, "x_scale", _vector("x_scale", np.ones(n) if self.x_scale is None
                                      else self.x_scale, n))
        if np.any(self.x_scale <= 0):
            raise OCPDefinitionError(f"x_scale must be positive, got {self.x_scale}")
        if np.any(self.rate_weight < 0) or np.any(self.rate_max <= 0):
            raise OCPDefinitionError("rate_weight must be >= 0 and rate_max > 0")
        if self.running_cost is None and self.terminal_cost is None and not self.rate_weight.any():
            raise OCPDefinitionError("the problem has no cost (running, terminal or rate)")
        if self.t_final is not None:
            if self.t_bounds is not None:
                raise OCPDefinitionError("give t_final (fixed horizon) or t_bounds (free), not both")
            if not (np.isfinite(self.t_final) and self.t_final > 0):
                raise OCPDefinitionError(f"t_final must be a positive number of seconds, got "
                                         f"{self.t_final}")
            set_(self, "t_final", float(self.t_final))
        else:
            if self.t_bounds is None:
                raise OCPDefinitionError("a free final time needs t_bounds=(T_min, T_max)")
            lo, hi = (float(v) for v in self.t_bounds)
            if not (0 < lo < hi < np.inf):
                raise OCPDefinitionError(f"t_bounds must satisfy 0 < T_min < T_max < inf, got "
                                         f"{self.t_bounds}")
            set_(self, "t_bounds", (lo, hi))
            tg = 0.5 * (lo + hi) if self.t_guess is None else float(self.t_guess)
            if not lo <= tg <= hi:
                raise OCPDefinitionError(f"t_guess {tg} is outside t_bounds {self.t_bounds}")
            set_(self, "t_guess", tg)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    @property
    def terminal_control(self) -> bool:
        """Whether the terminal constraint also takes the final control ``u(T)``."""
        return self.terminal_constraint is not None and self.terminal_constraint.n_in() == 2

    @property
    def free_time(self) -> bool:
        return self.t_final is None

    @property
    def horizon_guess(self) -> float:
        """Fixed T, or the guess of a free T (s)."""
        return self.t_final if self.t_final is not None else self.t_guess

    def initial_guess(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Guess ``(x (k, n), u (k, m))`` at times ``t (k,)`` (s), checked for shape and NaN."""
        t = np.asarray(t, dtype=float)
        if self.guess is None:
            x = np.tile(self.x0, (len(t), 1))
            u = np.tile(0.5 * (self.u_lower + self.u_upper), (len(t), 1))
        else:
            x, u = self.guess(t)
            x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        if x.shape != (len(t), self.n_states) or u.shape != (len(t), self.n_controls):
            raise OCPDefinitionError(f"guess must return x {(len(t), self.n_states)} and u "
                                     f"{(len(t), self.n_controls)}, got {x.shape}, {u.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            raise OCPDefinitionError("guess returned non-finite values")
        return x, np.clip(u, self.u_lower, self.u_upper)

    def index(self, name: str) -> int:
        """Position of a state or control called ``name``; ``KeyError`` naming both lists."""
        if name in self.state_names:
            return self.state_names.index(name)
        if name in self.control_names:
            return self.control_names.index(name)
        raise KeyError(f"{name!r} is neither a state {list(self.state_names)} nor a control "
                       f"{list(self.control_names)} of problem {self.name!r}")
