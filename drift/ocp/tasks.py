"""The car's optimal-control tasks on Σs (paper §V-B) and the open-loop replay check.

Both tasks use the vehicle equations through
:meth:`drift.vehicle.Model.casadi_function`, the same code the simulator
integrates, and the command bounds of the car (normalized steering and throttle
in [-1, 1]).

**Drift** (:func:`drift_task`, paper Fig 6 / Fig 9): from rest (all states 0)
into the steady drift on a circle of radius ``R`` (default 0.8 m, clockwise as
the DART drift logs). The target ``(vx_ss, vy_ss, r_ss)`` and the constant
throttle are the drift branch of :func:`drift.vehicle.solve_equilibrium` at
``radius=R, throttle=throttle`` (default full throttle, as in the DART drift
logs); "the throttle setting was kept constant" (paper §V-B), so only the
steering is free (the throttle is a control with equal bounds). Cost over the
horizon ``T`` (default 3 s)::

    J = integral_0^T [(vx - vx_ss)^2 + (vy - vy_ss)^2 + (r - r_ss)^2] dt
        + w_rate integral (d steering / dt)^2 dt

i.e. the exponent of the saturating cost eq 7 (with ``2 sigma^2 = 1``; its
quadratic form keeps IPOPT well scaled far from the target, where eq 7 is flat)
and a small steering-rate regulariser (finite differences of the control nodes,
``w_rate`` default 1e-3 (m/s)^2 s per (1/s)^2) that keeps the policy smooth.
Units mix m/s and rad/s exactly as in eq 7.

**Turning** (:func:`turning_task`, paper Fig 7): start driving straight at
``v0`` (default 2 m/s) with the wheels rolling (``omega = v0 / R_wheel``), pose
at the origin heading along +x; end, in minimum time, moving at ``v1`` (default
3 m/s) in the opposite world direction, the car turned around and driving
straight: terminal constraints ``vx = v1, vy = 0, r = 0, psi = turn pi``
(``turn = +1`` turns left, counter-clockwise; the world velocity is then
``(-v1, 0)``), with ``x, y, omega`` free. Both commands are free in [-1, 1];
cost ``J = T + w_rate integral |du/dt|^2 dt`` (``w_rate`` default 1e-3 s per
(1/s)^2 for each command). A car reversing at ``-v1`` without turning would also
meet a world-velocity-only condition; fixing ``psi`` excludes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.ocp.problem import OCProblem
from drift.ocp.solve import OCPSolution
from drift.vehicle import (
    CA,
    CORE,
    POSE,
    Equilibrium,
    Model,
    Trajectory,
    sigma_s,
    simulate,
    solve_equilibrium,
)
from drift.vehicle.model import pose_rates

CONTROLS = ("steering", "throttle")


def drift_target(model: Model | None = None, radius: float = 0.8, throttle: float = 1.0,
                 direction: int = -1) -> Equilibrium:
    """The steady drift the drift task aims at: drift branch of ``solve_equilibrium``."""
    model = sigma_s() if model is None else model
    return solve_equilibrium(model, radius=radius, throttle=throttle, branch="drift",
                             direction=direction)


def _omega_scale(model: Model) -> float:
    return 1.0 / model.params.wheel_radius  # solve for omega R (m/s) instead of omega (rad/s)


def drift_task(model: Model | None = None, radius: float = 0.8, horizon: float = 3.0,
               throttle: float = 1.0, direction: int = -1, rate_weight: float = 1e-3,
               steering_rate_max: float | None = None,
               target: Equilibrium | None = None) -> OCProblem:
    """Drift initiation from rest into the steady drift at ``radius`` (see the module docstring).

    Parameters
    ----------
    model : vehicle model (default Σs, :func:`drift.vehicle.sigma_s`).
    radius : drift circle radius R (m).
    horizon : fixed final time T (s).
    throttle : constant throttle command; the target drift is solved at it.
    direction : -1 clockwise (as the DART logs), +1 counter-clockwise.
    rate_weight : steering-rate regulariser weight ((m/s)^2 s per (1/s)^2).
    steering_rate_max : optional bound on |d steering / dt| (1/s).
    target : a precomputed target equilibrium (else solved here).

    Returns an :class:`OCProblem` with states ``model.state_names``, controls
    ``("steering", "throttle")``; ``info`` holds ``target`` (the :class:`Equilibrium`),
    ``radius``, ``throttle`` and ``target_names`` ``("vx", "vy", "r")``.
    """
    import casadi

    model = sigma_s() if model is None else model
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon must be a positive number of seconds, got {horizon}")
    if not (np.isfinite(throttle) and -1.0 <= throttle <= 1.0):
        raise ValueError(f"throttle must lie in [-1, 1], got {throttle}")
    eq = drift_target(model, radius, throttle, direction) if target is None else target
    names = model.state_names
    n = len(names)
    x, u = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    goal = [eq.state.vx, eq.state.vy, eq.state.r]
    err = casadi.vertcat(*[x[names.index(k)] - g for k, g in zip(("vx", "vy", "r"), goal)])
    L = casadi.Function("L", [x, u], [casadi.sumsqr(err)], ["x", "u"], ["L"])
    x0 = model.initial_state({k: 0.0 for k in CORE}, (0.0, throttle)).to_array(names)
    x_ss = eq.state.to_array(names)
    scale = np.ones(n)
    scale[names.index("omega")] = _omega_scale(model)
    rise = 1.0  # the guess reaches the target after 1 s

    def guess(t):
        a = np.clip(np.asarray(t) / rise, 0.0, 1.0)[:, None]
        xs = x0 + a * (x_ss - x0)
        us = np.column_stack([np.full(len(t), eq.steering), np.full(len(t), throttle)])
        return xs, us

    return OCProblem(
        dynamics=model.casadi_function(), state_names=names, control_names=CONTROLS, x0=x0,
        u_lower=[-1.0, throttle], u_upper=[1.0, throttle], running_cost=L, t_final=horizon,
        rate_weight=[rate_weight, 0.0],
        rate_max=[np.inf if steering_rate_max is None else steering_rate_max, np.inf],
        x_scale=scale, guess=guess, name=f"drift R={radius:g} m",
        info={"target": eq, "radius": float(radius), "throttle": float(throttle),
              "target_names": ("vx", "vy", "r"), "model": model})


def turning_task(model: Model | None = None, v0: float = 2.0, v1: float = 3.0, turn: int = 1,
                 rate_weight: float = 1e-3, t_bounds: tuple[float, float] = (0.3, 8.0),
                 t_guess: float = 2.0) -> OCProblem:
    """Minimum-time turn-around (paper Fig 7; see the module docstring).

    Parameters
    ----------
    model : vehicle model (default Σs).
    v0 : initial forward speed (m/s), wheels rolling without slip.
    v1 : final forward speed (m/s), heading reversed.
    turn : +1 turn left (``psi(T) = pi``), -1 turn right (``psi(T) = -pi``).
    rate_weight : weight of each command's rate regulariser (s per (1/s)^2).
    t_bounds, t_guess : bounds and guess of the free final time T (s).

    Returns an :class:`OCProblem` with states ``model.state_names + ("x", "y", "psi")``,
    controls ``("steering", "throttle")``, cost ``T`` + regulariser.
    """
    import casadi

    model = sigma_s() if model is None else model
    if turn not in (-1, 1):
        raise ValueError(f"turn must be +1 (left) or -1 (right), got {turn!r}")
    if not (v0 >= 0 and v1 > 0 and np.isfinite(v0) and np.isfinite(v1)):
        raise ValueError(f"speeds must be finite with v0 >= 0 and v1 > 0, got {v0}, {v1}")
    ode = model.casadi_function()
    names = model.state_names + POSE
    n_ode = len(model.state_names)
    n = len(names)
    x, u = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    pose = pose_rates(CA, x[0], x[1], x[2], x[n_ode + 2])
    f = casadi.Function("f", [x, u], [casadi.vertcat(ode(x[:n_ode], u), *pose)], ["x", "u"],
                        ["xdot"])
    T = casadi.SX.sym("T")
    phi = casadi.Function("phi", [x, T], [T], ["x", "T"], ["phi"])
    idx = names.index
    g = casadi.Function("g", [x], [casadi.vertcat(x[idx("vx")] - v1, x[idx("vy")], x[idx("r")],
                                                  x[idx("psi")] - turn * np.pi)], ["x"], ["g"])
    x0 = model.initial_state({"vx": v0, "vy": 0.0, "r": 0.0,
                              "omega": v0 / model.params.wheel_radius}).to_array(names)
    scale = np.ones(n)
    scale[idx("omega")] = _omega_scale(model)

    def guess(t):
        # a half circle of radius rho driven at a speed blending v0 -> v1
        a = np.clip(np.asarray(t) / t_guess, 0.0, 1.0)
        speed = v0 + (v1 - v0) * a
        psi = turn * np.pi * a
        rho = 0.5 * (v0 + v1) * t_guess / np.pi
        xs = np.zeros((len(t), n))
        xs[:, idx("vx")] = speed
        xs[:, idx("r")] = turn * np.pi / t_guess * (a < 1)
        xs[:, idx("omega")] = speed / model.params.wheel_radius
        xs[:, idx("x")] = rho * np.sin(psi * turn)
        xs[:, idx("y")] = turn * rho * (1.0 - np.cos(psi))
        xs[:, idx("psi")] = psi
        us = np.column_stack([np.full(len(t), 0.5 * turn), np.full(len(t), 0.8)])
        return xs, us

    return OCProblem(
        dynamics=f, state_names=names, control_names=CONTROLS, x0=x0, u_lower=[-1.0, -1.0],
        u_upper=[1.0, 1.0], terminal_cost=phi, terminal_constraint=g, t_bounds=t_bounds,
        t_guess=t_guess, rate_weight=[rate_weight, rate_weight], x_scale=scale, guess=guess,
        name=f"turn {v0:g} -> {v1:g} m/s", info={"v0": float(v0), "v1": float(v1), "turn": turn,
                                                 "model": model})


@dataclass(frozen=True)
class Replay:
    """Open-loop playback of a solution's commands on a model, compared with the collocation.

    ``trajectory``: the simulated :class:`~drift.vehicle.Trajectory` (20 Hz);
    ``collocated (T+1, n)``: the solution's states at ``trajectory.time`` (problem state
    order); ``gap (T+1, n)``: simulated minus collocated; ``max_gap``: state name -> max |gap|
    (units of the state).
    """

    trajectory: Trajectory
    state_names: tuple[str, ...]
    collocated: np.ndarray
    gap: np.ndarray

    @property
    def max_gap(self) -> dict[str, float]:
        return {k: float(np.max(np.abs(self.gap[:, i]))) for i, k in enumerate(self.state_names)}


def replay(solution: OCPSolution, model: Model | None = None, dt: float = 0.05,
           hold: str = "midpoint", substeps: int = 20) -> Replay:
    """Simulate ``solution.controls_at_rate(dt, hold)`` open loop with :func:`drift.vehicle.simulate`.

    ``model`` defaults to the task's own model (``problem.info["model"]``, else Σs). The
    problem's controls must be ``("steering", "throttle")`` and its states a subset of the
    model's states and pose. The gap measures the transcription error plus the
    zero-order hold of the commands.
    """
    problem = solution.problem
    if problem.control_names != CONTROLS:
        raise ValueError(f"replay needs controls {CONTROLS}, problem has {problem.control_names}")
    model = problem.info.get("model", sigma_s()) if model is None else model
    known = set(model.state_names) | set(POSE)
    unknown = [s for s in problem.state_names if s not in known]
    if unknown:
        raise KeyError(f"problem states {unknown} are not states of the model "
                       f"{sorted(known)}")
    commands = solution.controls_at_rate(dt, hold)
    x0 = dict(zip(problem.state_names, solution.states[0]))
    traj = simulate(model, x0, commands, dt=dt, substeps=substeps)
    sim = np.column_stack([getattr(traj, s) for s in problem.state_names])
    collocated = solution.sample(traj.time)[0]
    return Replay(trajectory=traj, state_names=problem.state_names, collocated=collocated,
                  gap=sim - collocated)


def equilibrium_family(model: Model, radii, branch: str = "drift", throttle: float | None = None,
                       speed: float | None = None, direction: int = -1) -> list[dict]:
    """Steady circles of ``model`` over ``radii`` (m) on one branch, one dict per radius.

    Exactly one of ``throttle`` (constant command) or ``speed`` (m/s) fixes the second
    condition of :func:`drift.vehicle.solve_equilibrium`. Each row: ``radius`` (m),
    ``found``, ``vx``, ``vy`` (m/s), ``r`` (rad/s), ``omega`` (rad/s), ``speed`` (m/s),
    ``sideslip_deg``, ``steering``, ``throttle``, ``delta_deg`` (road-wheel angle),
    ``max_re_eig`` (1/s, largest real part of the linearisation's eigenvalues) and
    ``stable``; a radius without an equilibrium on that branch has ``found=False`` and NaNs.
    Continuation: the solver's default starting points are tried first, then the previous
    radius's equilibrium (in the order of ``radii``).
    """
    from drift.vehicle import NoEquilibriumError

    if (throttle is None) == (speed is None):
        raise ValueError("give exactly one of throttle or speed")
    rows = []
    previous = None
    for R in np.asarray(radii, dtype=float):
        row = {"radius": float(R), "branch": branch}
        try:
            try:
                eq = solve_equilibrium(model, radius=float(R), throttle=throttle, speed=speed,
                                       branch=branch, direction=direction)
            except NoEquilibriumError:
                if previous is None:
                    raise
                eq = solve_equilibrium(model, radius=float(R), throttle=throttle, speed=speed,
                                       branch=branch, direction=direction, guesses=[previous])
        except NoEquilibriumError:
            rows.append({**row, "found": False, **{k: np.nan for k in (
                "vx", "vy", "r", "omega", "speed", "sideslip_deg", "steering", "throttle",
                "delta_deg", "max_re_eig")}, "stable": False})
            continue
        rows.append({**row, "found": True, "vx": float(eq.state.vx), "vy": float(eq.state.vy),
                     "r": float(eq.state.r), "omega": float(eq.state.omega),
                     "speed": eq.speed, "sideslip_deg": float(np.degrees(eq.sideslip)),
                     "steering": eq.steering, "throttle": eq.throttle,
                     "delta_deg": float(np.degrees(eq.delta)),
                     "max_re_eig": float(np.max(eq.eigenvalues.real)), "stable": eq.stable})
        previous = {"V": eq.speed, "beta": abs(eq.sideslip), "radius": float(R),
                    "slip_ratio": eq.wheel_surface_speed / eq.speed,
                    "steering": direction * eq.steering, "throttle": eq.throttle}
    return rows
