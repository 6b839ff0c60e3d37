"""The car's optimal-control tasks on Σs (paper §V-B) and the open-loop replay check.

Both tasks use the vehicle equations through
:meth:`drift.vehicle.Model.casadi_function`, the same code the simulator
integrates, and the command bounds of the car (normalized steering and throttle
in [-1, 1]). The default model is Σs, Σc without its stochasticity
(:func:`drift.vehicle.sigma_s_world`): the servo lag is in it, so the steering
angle ``delta`` is a state and the solutions command steering the servo can
follow.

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
``v0`` (default 2 m/s) with the wheels rolling (``omega = v0 / R_wheel``), the
servo straight, pose at the origin heading along +x; end, in minimum time, in
the *steady straight run* at ``v1`` (default 3 m/s) the opposite way
(:func:`drift.vehicle.solve_straight`): the terminal state is that equilibrium
(``vx = v1, vy = r = 0``, the wheel speed and servo angle that hold it) with
``psi = turn pi`` (``turn = +1`` turns left, counter-clockwise; the world
velocity is then ``(-v1, 0)``), ``x, y`` free, and the final commands are the
ones that hold it (steering 0, the straight run's throttle). So the problem
defines the whole episode: after ``T`` the final commands, held, keep the car
at the target; the paper's "maintaining a velocity of 3 m/s in the opposite
direction". Both commands are free in [-1, 1] before ``T``; cost
``J = T + w_rate integral |du/dt|^2 dt`` (``w_rate`` default 1e-3 s per
(1/s)^2 for each command). A car reversing at ``-v1`` without turning would
also meet a world-velocity-only condition; fixing ``psi`` excludes it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from drift.ocp.problem import OCProblem
from drift.ocp.solve import OCPSolution, OCPSolveError, solve
from drift.ocp.transcription import LGR
from drift.vehicle import (
    CA,
    CORE,
    POSE,
    Equilibrium,
    Model,
    Trajectory,
    sigma_s_world,
    simulate,
    solve_equilibrium,
    solve_straight,
)
from drift.vehicle.model import pose_rates

CONTROLS = ("steering", "throttle")


def sigma_s_model() -> Model:
    """Σs's model, the default of the tasks: Σc's nominal model (servo lag included)."""
    return sigma_s_world().model


def drift_target(model: Model | None = None, radius: float = 0.8, throttle: float = 1.0,
                 direction: int = -1) -> Equilibrium:
    """The steady drift the drift task aims at: drift branch of ``solve_equilibrium``."""
    model = sigma_s_model() if model is None else model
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
    model : vehicle model (default Σs, :func:`sigma_s_model`).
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

    model = sigma_s_model() if model is None else model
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
                 t_guess: float = 2.0, t_final: float | None = None) -> OCProblem:
    """Minimum-time turn-around into the steady straight run (paper Fig 7; module docstring).

    Parameters
    ----------
    model : vehicle model (default Σs).
    v0 : initial forward speed (m/s), wheels rolling without slip.
    v1 : forward speed (m/s) of the straight run at the end, heading reversed.
    turn : +1 turn left (``psi(T) = pi``), -1 turn right (``psi(T) = -pi``).
    rate_weight : weight of each command's rate regulariser (s per (1/s)^2).
    t_bounds, t_guess : bounds and guess of the free final time T (s).
    t_final : a fixed final time T (s) instead (then ``t_bounds`` is not used).

    Returns an :class:`OCProblem` with states ``model.state_names + ("x", "y", "psi")``,
    controls ``("steering", "throttle")``, cost ``T`` + regulariser, the terminal
    constraint on ``(x(T), u(T))``; ``info`` holds ``straight`` (the final
    :class:`~drift.vehicle.Equilibrium`) and ``final_commands``.
    """
    import casadi

    model = sigma_s_model() if model is None else model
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
    x0 = model.initial_state({"vx": v0, "vy": 0.0, "r": 0.0,
                              "omega": v0 / model.params.wheel_radius}).to_array(names)
    scale = np.ones(n)
    scale[idx("omega")] = _omega_scale(model)
    run = solve_straight(model, v1)
    x_run = run.state.to_array(model.state_names)
    u_run = np.array([run.steering, run.throttle])
    # steady straight run at T (omega in m/s at the wheel surface), heading reversed, and the
    # commands that hold it
    g = casadi.Function("g", [x, u], [casadi.vertcat(
        (x[:n_ode] - x_run) / scale[:n_ode], x[idx("psi")] - turn * np.pi, u - u_run)],
        ["x", "u"], ["g"])

    def guess(t):
        # a half circle of radius rho driven at a speed blending v0 -> v1
        a = np.clip(np.asarray(t) / t_guess, 0.0, 1.0)
        speed = v0 + (v1 - v0) * a
        psi = turn * np.pi * a
        rho = 0.5 * (v0 + v1) * t_guess / np.pi
        xs = np.zeros((len(t), n))
        xs[:, idx("vx")] = speed
        xs[:, idx("r")] = turn * np.pi / t_guess * (a < 1)
        xs[:, idx("omega")] = speed / v1 * run.state.omega
        xs[:, idx("x")] = rho * np.sin(psi * turn)
        xs[:, idx("y")] = turn * rho * (1.0 - np.cos(psi))
        xs[:, idx("psi")] = psi
        us = np.column_stack([np.full(len(t), 0.5 * turn), np.full(len(t), 0.8)])
        return xs, us

    return OCProblem(
        dynamics=f, state_names=names, control_names=CONTROLS, x0=x0, u_lower=[-1.0, -1.0],
        u_upper=[1.0, 1.0], terminal_cost=phi, terminal_constraint=g,
        t_bounds=None if t_final is not None else t_bounds, t_final=t_final,
        t_guess=None if t_final is not None else t_guess, rate_weight=[rate_weight, rate_weight], x_scale=scale, guess=guess,
        name=f"turn {v0:g} -> {v1:g} m/s",
        info={"v0": float(v0), "v1": float(v1), "turn": turn, "model": model, "straight": run,
              "final_commands": u_run})


def solve_min_time_held(problem: OCProblem, dt: float = 0.05, *, degree: int = 3,
                        per_step: int = 1, smooth: LGR | None = None, tries: int = 4,
                        **solve_options) -> OCPSolution:
    """A free-final-time ``problem`` solved in minimum time with its commands held over control
    steps of ``dt`` (s): the commands of a ``dt`` controller, which a policy can reproduce.

    1. ``problem`` as given (smooth controls, ``smooth`` transcription, default ``LGR(20, 3)``)
       gives the minimum time ``T*``;
    2. the same problem with the fixed horizon ``T = K dt`` for ``K = ceil(T* / dt)``, ``K + 1``,
       ... (at most ``tries``), each transcribed by :meth:`LGR.held` ``(K, degree, per_step)``
       from step 1's solution stretched to ``T``; the first horizon IPOPT solves is returned.
       Held commands can only be slower than smooth ones, so it is the minimum time on the
       ``dt`` grid.

    Raises :class:`~drift.ocp.OCPSolveError` when no horizon of the ``tries`` is solved.
    """
    if not problem.free_time:
        raise ValueError(f"problem {problem.name!r} has a fixed final time; nothing to minimize")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    first = solve(problem, LGR(20, 3) if smooth is None else smooth, **solve_options)
    k0 = int(np.ceil(first.t_final / dt - 1e-9))
    error = None
    for k in range(k0, k0 + int(tries)):
        horizon = k * dt
        stretch = first.t_final / horizon
        fixed = replace(problem, t_final=horizon, t_bounds=None, t_guess=None,
                        guess=lambda t, a=stretch: first.sample(np.clip(np.asarray(t) * a, 0.0,
                                                                        first.t_final)),
                        name=f"{problem.name} (held every {dt:g} s, T = {horizon:g} s)")
        try:
            return solve(fixed, LGR.held(k, degree, per_step), **solve_options)
        except OCPSolveError as exc:
            error = exc
    raise error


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


def episode(solution: OCPSolution, dt: float = 0.05, steps: int | None = None,
            hold: str = "midpoint", moving: tuple[str, ...] = ("x", "y"), tol: float = 1e-6):
    """The solution as the episode of a ``dt`` controller: ``(t, x, u)``.

    ``t (steps + 1,)`` = ``k dt`` (s); ``x (steps + 1, n)`` the solution's states there;
    ``u (steps, m)`` the commands held over ``[t_k, t_k+1)`` (``hold`` as
    :meth:`OCPSolution.controls_at_rate`; with held controls of step ``dt`` both give the held
    values). ``steps`` defaults to the whole steps within ``[0, T]``; past ``T`` the final
    commands ``u(T)`` are held and the state is the final one, the ``moving`` states (positions)
    advanced at their final rates. That is the solution only if ``x(T)`` is a steady state under
    ``u(T)``, as the turning task's terminal condition makes it: otherwise (a state derivative
    other than the ``moving`` ones above ``tol``, in units of ``x_scale`` per s) ``ValueError``.
    """
    problem = solution.problem
    steps = solution.control_steps(dt) if steps is None else int(steps)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if hold not in ("midpoint", "start"):
        raise ValueError(f"hold must be 'midpoint' or 'start', got {hold!r}")
    T = solution.t_final
    t = dt * np.arange(steps + 1)
    x = solution.sample(np.minimum(t, T))[0]
    tc = dt * (np.arange(steps) + (0.5 if hold == "midpoint" else 0.0))
    u = solution.sample(np.minimum(tc, T))[1]
    after = t > T * (1 + 1e-9)
    if after.any():
        xT, uT = solution.states[-1], solution.sample([T])[1][0]
        rate = np.array(problem.dynamics(xT, uT), dtype=float).ravel()
        move = np.array([name in moving for name in problem.state_names])
        unsteady = (np.abs(rate) / problem.x_scale > tol) & ~move
        if unsteady.any():
            bad = {problem.state_names[i]: float(rate[i]) for i in np.flatnonzero(unsteady)}
            raise ValueError(f"{problem.name!r}: holding u(T) = {uT} does not hold x(T) (rates "
                             f"{bad}); the solution does not define the episode past T = {T:g} s")
        x[after] = xT + np.outer(t[after] - T, np.where(move, rate, 0.0))
        u[tc >= T] = uT
    return t, x, u


def replay(solution: OCPSolution, model: Model | None = None, dt: float = 0.05,
           hold: str = "midpoint", substeps: int = 20, steps: int | None = None) -> Replay:
    """Simulate the solution's commands at ``dt`` open loop with :func:`drift.vehicle.simulate`.

    The commands and the compared states are :func:`episode`'s (``steps`` control steps,
    default those within ``[0, T]``; past ``T`` the final commands held). ``model`` defaults to
    the task's own model (``problem.info["model"]``, else Σs). The problem's controls must be
    ``("steering", "throttle")`` and its states a subset of the model's states and pose. The
    gap measures the transcription error plus the zero-order hold of the commands.
    """
    problem = solution.problem
    if problem.control_names != CONTROLS:
        raise ValueError(f"replay needs controls {CONTROLS}, problem has {problem.control_names}")
    if model is None:
        model = problem.info["model"] if "model" in problem.info else sigma_s_model()
    known = set(model.state_names) | set(POSE)
    unknown = [s for s in problem.state_names if s not in known]
    if unknown:
        raise KeyError(f"problem states {unknown} are not states of the model "
                       f"{sorted(known)}")
    _, collocated, commands = episode(solution, dt, steps, hold)
    x0 = dict(zip(problem.state_names, solution.states[0]))
    traj = simulate(model, x0, commands, dt=dt, substeps=substeps)
    sim = np.column_stack([getattr(traj, s) for s in problem.state_names])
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
