"""Solve an :class:`~drift.ocp.problem.OCProblem` with a chosen transcription and IPOPT.

Steps of :func:`solve`:

1. decision variables: scaled states ``X / x_scale`` at the transcription's state
   nodes, controls at its control nodes, and ``T`` when the final time is free;
2. the transcription adds the defect constraints and returns the cost quadrature;
3. common constraints: ``x(0) = x0``, ``g(x(T)) = 0`` (or ``g(x(T), u(T)) = 0``, with the
   control node at ``T``), state and control bounds at every node, control-rate limits
   between successive control nodes;
4. cost: quadrature + ``phi(x(T), T)`` + the control-rate regulariser;
5. IPOPT (through CasADi ``Opti``) from the problem's initial guess; anything but
   an accepted ``return_status`` raises :class:`OCPSolveError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from drift.ocp.problem import OCProblem
from drift.ocp.transcription import LGR, Trapezoid

#: IPOPT statuses accepted by default.
ACCEPTED = ("Solve_Succeeded",)


class OCPSolveError(RuntimeError):
    """IPOPT did not solve the problem: carries ``return_status`` and ``iterations``."""

    def __init__(self, problem: str, return_status: str, iterations: int, detail: str = ""):
        self.return_status = return_status
        self.iterations = iterations
        msg = (f"optimal-control problem {problem!r} not solved: IPOPT return_status="
               f"{return_status!r} after {iterations} iterations")
        super().__init__(msg + (f" ({detail})" if detail else ""))


@dataclass(frozen=True)
class OCPSolution:
    """A solved trajectory and how it was obtained.

    ``t_final`` T (s); ``state_times (Nx,)`` / ``states (Nx, n)`` and ``control_times (Nu,)``
    / ``controls (Nu, m)`` are the transcription's nodes (columns in the problem's
    ``state_names`` / ``control_names`` order); ``objective`` the NLP cost; ``status`` IPOPT's
    ``return_status``; ``iterations``; ``solve_time_s`` wall time of the IPOPT call (s);
    ``build_time_s`` time to build the NLP (s).
    """

    problem: OCProblem
    transcription: Any
    t_final: float
    state_times: np.ndarray
    states: np.ndarray
    control_times: np.ndarray
    controls: np.ndarray
    objective: float
    status: str
    iterations: int
    solve_time_s: float
    build_time_s: float

    def sample(self, t) -> tuple[np.ndarray, np.ndarray]:
        """States ``(k, n)`` and controls ``(k, m)`` at times ``t (k,)`` in [0, T] (s).

        Interpolated with the transcription's own polynomials (collocation
        polynomials for LGR, piecewise quadratic / linear for the trapezoid);
        controls are clipped to their bounds.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise ValueError("sample needs a finite 1-D array of times (s)")
        slack = 1e-9 * self.t_final
        if np.any(t < -slack) or np.any(t > self.t_final + slack):
            raise ValueError(f"sample times must lie in [0, T = {self.t_final:.6g} s]; got "
                             f"[{t.min():.6g}, {t.max():.6g}]")
        x, u = self.transcription.interpolate(self, np.clip(t, 0.0, self.t_final))
        return x, np.clip(u, self.problem.u_lower, self.problem.u_upper)

    def column(self, name: str, t) -> np.ndarray:
        """One state or control (by name) at times ``t`` (s)."""
        x, u = self.sample(t)
        if name in self.problem.state_names:
            return x[:, self.problem.state_names.index(name)]
        return u[:, self.problem.index(name)]

    def control_steps(self, dt: float = 0.05) -> int:
        """Number of whole control intervals of ``dt`` (s) within ``[0, T]``."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        return int(np.floor(self.t_final / dt + 1e-9))

    def controls_at_rate(self, dt: float = 0.05, hold: str = "midpoint") -> np.ndarray:
        """Open-loop commands ``(steps, m)`` for zero-order-hold playback every ``dt`` s (20 Hz).

        Row ``k`` is held over ``[k dt, (k + 1) dt)``. ``hold="midpoint"`` takes the
        control at ``(k + 1/2) dt`` (second-order accurate in ``dt`` for a smooth
        control), ``"start"`` at ``k dt`` (what a 20 Hz policy sampling the state would see).
        """
        steps = self.control_steps(dt)
        if hold not in ("midpoint", "start"):
            raise ValueError(f"hold must be 'midpoint' or 'start', got {hold!r}")
        offset = 0.5 if hold == "midpoint" else 0.0
        return self.sample(dt * (np.arange(steps) + offset))[1]

    def summary(self) -> str:
        """One line: status, iterations, solve time."""
        return f"{self.status} in {self.iterations} iterations, {self.solve_time_s:.2f} s"


def solve(problem: OCProblem, transcription=None, *, max_iter: int = 3000, tol: float = 1e-8,
          print_level: int = 0, accept: tuple[str, ...] = ACCEPTED,
          ipopt_options: dict | None = None) -> OCPSolution:
    """Transcribe ``problem`` and solve it with IPOPT (see the module docstring).

    Parameters
    ----------
    problem : the optimal-control problem.
    transcription : :class:`~drift.ocp.transcription.LGR` (default ``LGR()``) or
        :class:`~drift.ocp.transcription.Trapezoid`.
    max_iter, tol : IPOPT iteration limit and convergence tolerance.
    print_level : IPOPT verbosity (0 = quiet).
    accept : IPOPT ``return_status`` values taken as success.
    ipopt_options : extra IPOPT options (e.g. ``{"mu_strategy": "adaptive"}``).

    Raises
    ------
    OCPSolveError : IPOPT ended with a status outside ``accept`` (infeasible, iteration
        limit, ...), or the solution is not finite.
    """
    import casadi

    if not isinstance(problem, OCProblem):
        raise TypeError(f"problem must be an OCProblem, got {type(problem).__name__}")
    transcription = LGR() if transcription is None else transcription
    if not isinstance(transcription, (LGR, Trapezoid)):
        raise TypeError(f"transcription must be LGR or Trapezoid, got {type(transcription).__name__}")
    t_build = time.perf_counter()
    n, m = problem.n_states, problem.n_controls
    sx, su = transcription.state_fractions(), transcription.control_fractions()
    opti = casadi.Opti()

    # 1. variables
    Xs = opti.variable(n, len(sx))
    X = casadi.diag(casadi.DM(problem.x_scale)) @ Xs
    U = opti.variable(m, len(su))
    if problem.free_time:
        T = opti.variable()
        opti.subject_to(opti.bounded(problem.t_bounds[0], T, problem.t_bounds[1]))
        opti.set_initial(T, problem.t_guess)
    else:
        T = problem.t_final

    # 2. dynamics and cost quadrature
    cost = transcription.discretize(opti, problem, T, X, U)

    # 3. boundary conditions, bounds, rate limits
    opti.subject_to(Xs[:, 0] == casadi.DM(problem.x0 / problem.x_scale))
    if problem.terminal_control:
        opti.subject_to(problem.terminal_constraint(X[:, -1], U[:, -1]) == 0)
    elif problem.terminal_constraint is not None:
        opti.subject_to(problem.terminal_constraint(X[:, -1]) == 0)
    for i in range(n):
        lo, hi = problem.x_lower[i] / problem.x_scale[i], problem.x_upper[i] / problem.x_scale[i]
        if np.isfinite(lo) and np.isfinite(hi):
            opti.subject_to(opti.bounded(lo, Xs[i, 1:], hi))
        elif np.isfinite(lo):
            opti.subject_to(Xs[i, 1:] >= lo)
        elif np.isfinite(hi):
            opti.subject_to(Xs[i, 1:] <= hi)
    for i in range(m):
        opti.subject_to(opti.bounded(problem.u_lower[i], U[i, :], problem.u_upper[i]))
    gaps = np.diff(su)
    dU = U[:, 1:] - U[:, :-1] if len(su) > 1 else None
    for i in range(m):
        if dU is not None and np.isfinite(problem.rate_max[i]):
            limit = problem.rate_max[i] * T * casadi.DM(gaps).T
            opti.subject_to(opti.bounded(-limit, dU[i, :], limit))

    # 4. cost
    if problem.terminal_cost is not None:
        cost = cost + problem.terminal_cost(X[:, -1], T)
    if dU is not None and problem.rate_weight.any():
        w = casadi.DM(problem.rate_weight)
        # sum_j w (du_j / dt_j)^2 dt_j = sum_j w du_j^2 / (T gap_j)
        cost = cost + casadi.sum2(casadi.mtimes(w.T, dU ** 2) / casadi.DM(gaps).T) / T
    opti.minimize(cost)

    # 5. initial guess and IPOPT
    xg = problem.initial_guess(sx * problem.horizon_guess)[0]
    ug = problem.initial_guess(su * problem.horizon_guess)[1]
    opti.set_initial(Xs, (xg / problem.x_scale).T)
    opti.set_initial(U, ug.T)
    opts = {"print_level": int(print_level), "max_iter": int(max_iter), "tol": float(tol),
            "sb": "yes"}
    opts.update(ipopt_options or {})
    opti.solver("ipopt", {"print_time": False}, opts)
    build_time = time.perf_counter() - t_build
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        values = sol.value
        stats = sol.stats()
    except RuntimeError as exc:
        stats = opti.stats()
        raise OCPSolveError(problem.name, str(stats.get("return_status", "unknown")),
                            int(stats.get("iter_count", -1)), str(exc).splitlines()[-1]) from None
    solve_time = time.perf_counter() - t0
    status = str(stats.get("return_status"))
    iterations = int(stats.get("iter_count", -1))
    if status not in accept:
        raise OCPSolveError(problem.name, status, iterations, f"accepted: {list(accept)}")
    T_val = float(values(T)) if problem.free_time else float(T)
    states = np.array(values(X), dtype=float).reshape(n, len(sx)).T
    controls = np.array(values(U), dtype=float).reshape(m, len(su)).T
    objective = float(values(cost))
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(controls)) and np.isfinite(T_val)):
        raise OCPSolveError(problem.name, status, iterations, "non-finite solution")
    return OCPSolution(problem=problem, transcription=transcription, t_final=T_val,
                       state_times=sx * T_val, states=states, control_times=su * T_val,
                       controls=controls, objective=objective, status=status,
                       iterations=iterations, solve_time_s=solve_time, build_time_s=build_time)
