"""Steady-state cornering and drifting equilibria of a vehicle model.

A steady circle of radius ``R`` at speed ``V`` is a point where every state
derivative vanishes with ``r = direction V / R`` (paper Fig 5). Unknowns are the
ODE states (``vx, vy, r, omega`` plus effect states such as ``delta``) and the
two commands (steering, throttle); equations are ``f(x, u) = 0`` plus two
conditions, one for each of the two given quantities among radius, speed,
steering and throttle::

    radius and speed:   r = direction V / R,     vx^2 + vy^2 = V^2
    radius only:        R r = direction sqrt(vx^2 + vy^2)
    speed only:         vx^2 + vy^2 = V^2
    steering/throttle:  that command is fixed (one unknown fewer)

Residual and Jacobian come from CasADi evaluations of the same equations the
simulator uses. Several starting points are tried with
``scipy.optimize.root`` (Powell hybrid, then Levenberg-Marquardt, then Newton
polishing to ``tol``); among the converged, physical solutions (commands in
[-1, 1], ``vx > 0``, ``omega >= 0``, the requested turn direction) a solution
is on the drift branch when its rear axle is saturated (rear slip angle beyond
the point where the rear lateral curve reaches 90 % of its supremum), else on
the normal branch; the drift answer is the drift solution with the largest
sideslip, the normal answer the normal solution with the smallest.

The linearisation ``A = df/dx`` (CasADi AD) gives the eigenvalues. For a
rear-driven car (effect ``rear_drive``) the drift branch countersteers and is
unstable (one positive real eigenvalue), the classic result that a feedback
policy is needed to hold it. The 4WD DART car (all wheels spinning at one
speed) behaves differently: its spinning front wheels pull the nose into the
turn, so its drifts at R = 0.8 m steer into the turn and are stable at fixed
commands, as the DART logs show (a 20 s drift at constant full lock and full
throttle).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterable

import numpy as np
from scipy import optimize

from drift.vehicle.backend import CA, NP
from drift.vehicle.model import Model, State
from drift.vehicle.tires import steering_angle

BRANCHES = ("drift", "normal")


class NoEquilibriumError(RuntimeError):
    """No steady state satisfying the request was found."""


@dataclass(frozen=True)
class Equilibrium:
    """A steady circle: states, commands, geometry and the local linearisation.

    ``state``: ODE state (:class:`State`, units of ``model.state_names``);
    ``steering``, ``throttle``: commands in [-1, 1]; ``delta``: road-wheel angle
    (rad); ``radius`` (m) ``= V / |r|``; ``speed`` V (m/s); ``sideslip``
    ``beta = atan2(vy, vx)`` (rad); ``A`` (n, n) ``= df/dx`` and ``B`` (n, 2)
    ``= df/du`` at the point; ``eigenvalues`` of ``A`` (1/s); ``residual``
    ``max |f(x, u)|``.
    """

    model: Model
    branch: str
    state: State
    steering: float
    throttle: float
    delta: float
    radius: float
    speed: float
    sideslip: float
    A: np.ndarray
    B: np.ndarray
    eigenvalues: np.ndarray
    residual: float

    @property
    def stable(self) -> bool:
        """All eigenvalues in the open left half-plane."""
        return bool(np.all(self.eigenvalues.real < 0))

    @property
    def countersteer(self) -> bool:
        """Road wheels point out of the turn: ``delta`` and ``r`` of opposite sign."""
        return bool(self.delta * self.state.r < 0)

    @property
    def wheel_surface_speed(self) -> float:
        """``omega R`` (m/s), what the DART encoder measures."""
        return float(self.state.omega * self.model.params.wheel_radius)


def linearize(model: Model, x: State, u) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``A = df/dx`` (n, n) and ``B = df/du`` (n, 2) by CasADi AD.

    ``x`` holds ``model.state_names``; ``u`` = (steering, throttle).
    """
    import casadi

    n = len(model.state_names)
    xs, us = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    f = model.rhs_vector(xs, us, CA)
    jac = casadi.Function("linearization", [xs, us],
                          [casadi.jacobian(f, xs), casadi.jacobian(f, us)])
    A, B = jac(x.to_array(model.state_names), np.asarray(u, dtype=float))
    return np.array(A, dtype=float), np.array(B, dtype=float)


def solve_equilibrium(model: Model, radius: float | None = 0.8, speed: float | None = None,
                      throttle: float | None = None, steering: float | None = None,
                      branch: str = "drift", direction: int = -1,
                      guesses: Iterable[dict] | None = None, tol: float = 1e-10) -> Equilibrium:
    """Solve a steady circle of ``model`` (see the module docstring).

    Exactly two of ``radius`` (m), ``speed`` (m/s), ``throttle`` and
    ``steering`` (commands in [-1, 1]) must be given (``radius`` defaults to the
    paper's 0.8 m; pass ``radius=None`` to fix both commands). ``direction`` is
    +1 for counter-clockwise (``r > 0``) and -1 for clockwise, as in the DART
    drift logs. ``branch`` is ``"drift"`` (rear axle saturated, largest
    sideslip) or ``"normal"`` (rear unsaturated, smallest sideslip).
    ``guesses`` optionally replaces the built-in starting points: dicts with
    any of ``V`` (m/s), ``beta`` (rad, > 0 = velocity pointing out of the
    turn), ``slip_ratio`` (``omega R / V``), ``steering`` (> 0 = into the
    turn), ``throttle`` and ``radius`` (m). ``tol`` bounds the residual (state
    derivatives, with ``omega_dot`` expressed as ``R omega_dot`` in m/s^2).
    Raises :class:`NoEquilibriumError` when no start converges to a physical
    point of the requested branch.
    """
    import casadi

    given = {"radius": radius, "speed": speed, "throttle": throttle, "steering": steering}
    fixed = {k: float(v) for k, v in given.items() if v is not None}
    if len(fixed) != 2:
        raise ValueError(f"give exactly two of radius, speed, throttle, steering; got "
                         f"{sorted(fixed) or 'none'}")
    for k, v in fixed.items():
        if not np.isfinite(v):
            raise ValueError(f"{k} must be finite, got {v}")
    if "radius" in fixed and fixed["radius"] <= 0:
        raise ValueError(f"radius must be > 0 m, got {fixed['radius']}")
    if "speed" in fixed and fixed["speed"] <= 0:
        raise ValueError(f"speed must be > 0 m/s, got {fixed['speed']}")
    for k in ("throttle", "steering"):
        if k in fixed and abs(fixed[k]) > 1:
            raise ValueError(f"{k} = {fixed[k]} is outside [-1, 1]")
    if branch not in BRANCHES:
        raise ValueError(f"branch must be one of {BRANCHES}, got {branch!r}")
    if direction not in (-1, 1):
        raise ValueError(f"direction must be +1 (counter-clockwise) or -1 (clockwise), got {direction!r}")

    # 1. symbolic residual G(y), y = [states with omega as wheel surface speed, free commands]
    names = model.state_names
    n = len(names)
    free = [k for k in ("steering", "throttle") if k not in fixed]
    scale = np.ones(n + len(free))
    scale[names.index("omega")] = 1.0 / model.params.wheel_radius  # solve in m/s, not rad/s
    y = casadi.SX.sym("y", n + len(free))
    z = y * casadi.DM(scale)
    x = z[:n]
    cmd = {k: z[n + i] for i, k in enumerate(free)}
    cmd.update({k: fixed[k] for k in ("steering", "throttle") if k in fixed})
    eqs = [model.rhs_vector(x, (cmd["steering"], cmd["throttle"]), CA)
           * casadi.DM(1.0 / scale[:n])]
    vx, vy, r = x[0], x[1], x[2]
    if "radius" in fixed and "speed" in fixed:
        eqs += [r - direction * fixed["speed"] / fixed["radius"],
                vx ** 2 + vy ** 2 - fixed["speed"] ** 2]
    elif "radius" in fixed:
        eqs += [fixed["radius"] * r - direction * casadi.sqrt(vx ** 2 + vy ** 2)]
    elif "speed" in fixed:
        eqs += [vx ** 2 + vy ** 2 - fixed["speed"] ** 2]
    G = casadi.vertcat(*eqs)
    fun = casadi.Function("G", [y], [G, casadi.jacobian(G, y)])

    def residual(yy):
        g, j = fun(yy)
        return np.array(g, dtype=float).ravel(), np.array(j, dtype=float)

    # 2. starting points; keep distinct physical roots
    starts = list(guesses) if guesses is not None else _default_guesses(branch, fixed)
    solutions = []
    for guess in starts:
        y0 = _initial_vector(model, guess, fixed, free, direction) / scale
        root = _find_root(residual, y0, tol)
        if root is None:
            continue
        found = _candidate(model, root * scale, names, free, fixed, direction)
        if found is not None and not any(np.allclose(found[0], other[0], rtol=1e-6, atol=1e-8)
                                         for other in solutions):
            solutions.append(found)
    wanted = [c for c in solutions if c[3] == (branch == "drift")]
    if not wanted:
        raise NoEquilibriumError(
            f"no physical {branch} equilibrium found for {fixed}, direction={direction}: "
            f"{len(starts)} starting points gave {len(solutions)} physical steady state(s) "
            f"(commands in [-1, 1], vx > 0, omega >= 0, the requested turn direction), "
            f"{'none' if not solutions else 'but none'} with the rear axle "
            f"{'saturated' if branch == 'drift' else 'unsaturated'}")

    # 3. choose the branch, linearise
    key = lambda c: abs(c[2])
    x_star, u_star, beta, _ = (max if branch == "drift" else min)(wanted, key=key)
    state = State.from_array(names, x_star)
    A, Bu = linearize(model, state, u_star)
    deriv = model.rhs(state, u_star, NP).to_array(names)
    q = model.quantities(state, u_star, NP)
    speed_v = float(np.hypot(state.vx, state.vy))
    return Equilibrium(model=model, branch=branch, state=state, steering=float(u_star[0]),
                       throttle=float(u_star[1]), delta=float(q.delta),
                       radius=speed_v / abs(float(state.r)), speed=speed_v, sideslip=float(beta),
                       A=A, B=Bu, eigenvalues=np.linalg.eigvals(A),
                       residual=float(np.max(np.abs(deriv))))


def _find_root(residual, y0, tol):
    """Powell hybrid root, then Levenberg-Marquardt if it fails, then Newton polishing."""
    with np.errstate(all="ignore"):
        for method in ("hybr", "lm"):
            y = optimize.root(residual, y0, jac=True, method=method).x
            if not np.all(np.isfinite(y)):
                continue
            for _ in range(20):
                g, jac = residual(y)
                if not np.all(np.isfinite(g)):
                    break
                if np.max(np.abs(g)) <= tol:
                    return y
                try:
                    y = y - np.linalg.solve(jac, g)
                except np.linalg.LinAlgError:
                    break
    return None


def saturation_slip_angle(tire, fraction: float = 0.9) -> float:
    """Slip angle (rad) at which the lateral curve ``sin(c atan(b alpha))`` reaches
    ``fraction`` of its supremum (1 if ``c >= 1``, else ``sin(c pi / 2)``)."""
    b, c = float(tire.b), float(tire.c)
    top = 1.0 if c >= 1.0 else np.sin(c * np.pi / 2)
    return float(np.tan(np.arcsin(fraction * top) / c) / b)


def _default_guesses(branch: str, fixed: dict) -> list[dict]:
    speeds = [fixed["speed"]] if "speed" in fixed else [0.8, 1.5, 2.5]
    if branch == "drift":
        grid = itertools.product(speeds, np.radians([30.0, 50.0, 70.0]), [2.0, 4.0],
                                 [-0.5, 0.0, 0.5], [0.6])
    else:
        grid = itertools.product(speeds, np.radians([0.0, 8.0]), [1.02], [-0.3, 0.0, 0.3],
                                 [0.2])
    keys = ("V", "beta", "slip_ratio", "steering", "throttle")
    return [dict(zip(keys, g)) for g in grid]


def _initial_vector(model: Model, guess: dict, fixed: dict, free: list, direction: int):
    """Starting vector from a physical guess; ``beta`` is signed away from the turn centre."""
    p = model.params
    V = fixed.get("speed", guess.get("V", 1.0))
    R = fixed.get("radius", guess.get("radius", 0.8))
    beta = -direction * abs(guess.get("beta", 0.5))
    steer = fixed.get("steering", direction * guess.get("steering", 0.0))
    throttle = fixed.get("throttle", guess.get("throttle", 0.5))
    values = {"vx": V * np.cos(beta), "vy": V * np.sin(beta), "r": direction * V / R,
              "omega": guess.get("slip_ratio", 1.0) * V / p.wheel_radius}
    start = model.initial_state(values, (steer, throttle))
    if "delta" in model.state_names:
        start = start.replace(delta=float(steering_angle(NP, p, steer)))
    x0 = start.to_array(model.state_names)
    tail = [steer if k == "steering" else throttle for k in free]
    return np.concatenate([x0, tail])


def _candidate(model, zz, names, free, fixed, direction):
    """(x, u, beta, rear_saturated) if the root is a physical forward steady circle, else None.

    Rear saturated (drift) means ``|alpha_r|`` beyond the slip angle at which the
    rear lateral curve reaches 90 % of its supremum.
    """
    n = len(names)
    x = zz[:n]
    cmd = {k: zz[n + i] for i, k in enumerate(free)}
    cmd.update({k: fixed[k] for k in ("steering", "throttle") if k in fixed})
    u = np.array([cmd["steering"], cmd["throttle"]])
    vx, vy, r, omega = x[:4]
    if np.any(np.abs(u) > 1.0) or vx <= 0 or omega < 0 or r * direction <= 0:
        return None
    q = model.quantities(State.from_array(names, x), u, NP)
    saturated = abs(float(q.alpha_r)) > saturation_slip_angle(q.tire_r)
    return x, u, float(np.arctan2(vy, vx)), saturated


def solve_straight(model: Model, speed: float, tol: float = 1e-10) -> Equilibrium:
    """The steady straight run of ``model`` at ``speed`` (m/s): the commands that hold it.

    With the steering command 0 the road wheels point straight (the steering map and a servo
    state both give ``delta = 0``) and, with ``vy = r = 0``, every lateral force vanishes; the
    unknowns are the wheel speed ``omega`` and the throttle, solved from ``vx_dot = 0`` and
    ``omega_dot = 0`` (drive force against the tire forces and resistances). Returns an
    :class:`Equilibrium` with ``branch="straight"``, ``radius=inf``, ``sideslip=0`` and the
    linearisation (its eigenvalues say whether the straight run holds by itself at fixed
    commands). Raises :class:`NoEquilibriumError` when the throttle needed lies outside
    [-1, 1] or no root is found.
    """
    import casadi

    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a positive number of m/s, got {speed}")
    names = model.state_names
    R = model.params.wheel_radius
    y = casadi.SX.sym("y", 2)                     # wheel surface speed (m/s), throttle
    start = model.initial_state({"vx": speed, "vy": 0.0, "r": 0.0, "omega": 0.0})
    x = [y[0] / R if n == "omega" else float(getattr(start, n)) for n in names]
    f = model.rhs_vector(casadi.vertcat(*x), (0.0, y[1]), CA)
    G = casadi.vertcat(f[names.index("vx")], R * f[names.index("omega")])
    fun = casadi.Function("G", [y], [G, casadi.jacobian(G, y)])

    def residual(yy):
        g, j = fun(yy)
        return np.array(g, dtype=float).ravel(), np.array(j, dtype=float)

    root = _find_root(residual, np.array([speed, 0.3]), tol)
    if root is None or abs(root[1]) > 1.0 or root[0] < 0:
        raise NoEquilibriumError(f"no straight run at {speed} m/s with throttle in [-1, 1] "
                                 f"(root: {root})")
    state = start.replace(omega=float(root[0] / R))
    u = (0.0, float(root[1]))
    A, Bu = linearize(model, state, u)
    deriv = model.rhs(state, u, NP).to_array(names)
    return Equilibrium(model=model, branch="straight", state=state, steering=0.0,
                       throttle=u[1], delta=float(model.quantities(state, u, NP).delta),
                       radius=float("inf"), speed=float(speed), sideslip=0.0, A=A, B=Bu,
                       eigenvalues=np.linalg.eigvals(A), residual=float(np.max(np.abs(deriv))))
