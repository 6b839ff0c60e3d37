"""Transcriptions: how a continuous optimal-control problem becomes a finite NLP.

Each transcription places state and control *nodes* on the normalised time
``s = t / T`` in [0, 1], adds the defect constraints ``x_dot = f(x, u)`` to a
CasADi ``Opti`` instance, returns the quadrature of the running cost, and
interpolates a solved trajectory at any time. Bounds, boundary conditions, the
control-rate terms and the solver are common to all (:mod:`drift.ocp.solve`).

* :class:`LGR` — Legendre–Gauss–Radau orthogonal collocation (the family of
  GPOPS-II) on ``K`` mesh intervals of degree ``N``. On interval ``k`` of
  length ``h_k`` the state is the Lagrange polynomial through ``N + 1`` points
  ``tau_0 = 0 < tau_1 < ... < tau_N = 1`` (``tau_1..tau_N`` the flipped Radau
  points, roots of ``P_N - P_{N-1}`` mapped to (0, 1]); the dynamics are
  collocated at ``tau_1..tau_N``::

      sum_i D[j, i] x_k,i = h_k f(x_k,j, u_k,j),   j = 1..N,   D[j, i] = l_i'(tau_j)

  the cost integral is the Radau quadrature ``sum_j h_k w_j L(x_k,j, u_k,j)``
  (exact for polynomials of degree ``2N - 2``), and ``x_k,N = x_k+1,0`` is one
  variable. Controls live on the collocation points (``K N`` nodes) and are
  interpolated by the degree ``N - 1`` polynomial through the interval's ``N``
  values. For a smooth solution the error falls exponentially with ``N``.
  With ``hold = h >= 1`` the controls are instead *held*: one value per run of
  ``h`` consecutive mesh intervals, constant over the run (a zero-order hold,
  ``K / h`` control values). On a uniform mesh of a fixed horizon ``T = (K / h)
  dt`` this is exactly what a policy sampled every ``dt`` applies, so the solution
  is a sequence of commands a 20 Hz controller can reproduce.
* :class:`Trapezoid` — trapezoidal direct collocation on ``M`` intervals:
  ``x_i+1 - x_i = h/2 (f_i + f_i+1)``, cost ``h/2 (L_i + L_i+1)``, controls
  piecewise linear and states piecewise quadratic (``x(t_i + tau) = x_i + f_i tau
  + tau^2 (f_i+1 - f_i) / (2 h)``, the interpolant consistent with the rule, as
  Betts 2010 §4.6.5). Second-order accurate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def lagrange_basis(nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Values ``B[q, i] = l_i(t_q)`` of the Lagrange basis on ``nodes (p,)`` at ``t (k,)``."""
    nodes = np.asarray(nodes, dtype=float)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    B = np.ones((len(t), len(nodes)))
    for i, ni in enumerate(nodes):
        for j, nj in enumerate(nodes):
            if j != i:
                B[:, i] *= (t - nj) / (ni - nj)
    return B


def radau_nodes(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flipped LGR nodes and matrices for one interval on [0, 1].

    Returns ``tau (N+1,)`` (``0`` then the ``N`` Radau points, the last one 1),
    ``D (N, N+1)`` with ``D[j, i] = l_i'(tau_j+1)`` (derivative of the state
    interpolant at the collocation points) and the Radau quadrature weights ``w
    (N,)`` (``sum w = 1``).
    """
    import casadi

    if not (isinstance(degree, (int, np.integer)) and 1 <= degree <= 20):
        raise ValueError(f"LGR degree must be an integer in 1..20, got {degree!r}")
    tau = np.concatenate([[0.0], np.asarray(casadi.collocation_points(int(degree), "radau"))])
    N = int(degree)
    D = np.zeros((N, N + 1))
    for i in range(N + 1):
        others = np.delete(tau, i)
        poly = np.poly1d(others, r=True) / np.prod(tau[i] - others)
        D[:, i] = poly.deriv()(tau[1:])
    w = np.empty(N)
    for j in range(N):
        others = np.delete(tau[1:], j)
        poly = np.poly1d(others, r=True) / np.prod(tau[j + 1] - others)
        integral = poly.integ()
        w[j] = integral(1.0) - integral(0.0)
    return tau, D, w


def _mesh(intervals: int, mesh) -> np.ndarray:
    if not (isinstance(intervals, (int, np.integer)) and intervals >= 1):
        raise ValueError(f"intervals must be a positive integer, got {intervals!r}")
    if mesh is None:
        return np.linspace(0.0, 1.0, int(intervals) + 1)
    mesh = np.asarray(mesh, dtype=float)
    if mesh.shape != (intervals + 1,) or mesh[0] != 0.0 or mesh[-1] != 1.0 or np.any(np.diff(mesh) <= 0):
        raise ValueError(f"mesh must be {intervals + 1} increasing fractions from 0 to 1, got {mesh}")
    return mesh


def _locate(edges: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Interval index of each normalised time ``s`` (the last interval owns ``s = 1``)."""
    return np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(edges) - 2)


@dataclass(frozen=True)
class LGR:
    """Legendre–Gauss–Radau collocation, ``intervals`` (K) mesh intervals of ``degree`` (N).

    ``mesh``: optional K+1 increasing fractions of the horizon from 0 to 1 (default uniform).
    ``hold``: 0 (default) for a control at every collocation point, or ``h >= 1`` to hold each
    control constant over runs of ``h`` mesh intervals (``K`` a multiple of ``h``; module
    docstring).
    """

    intervals: int = 10
    degree: int = 4
    mesh: tuple | None = None
    hold: int = 0
    name: str = "lgr"

    def __post_init__(self):
        edges = _mesh(self.intervals, self.mesh)
        object.__setattr__(self, "mesh", tuple(float(e) for e in edges))
        radau_nodes(self.degree)  # validates the degree
        if not (isinstance(self.hold, (int, np.integer)) and self.hold >= 0
                and (self.hold == 0 or self.intervals % self.hold == 0)):
            raise ValueError(f"hold must be 0 or a positive divisor of intervals={self.intervals}, "
                             f"got {self.hold!r}")

    @classmethod
    def held(cls, steps: int, degree: int = 4, per_step: int = 1) -> LGR:
        """Zero-order-hold controls on ``steps`` equal control steps, each ``per_step`` uniform
        mesh intervals of ``degree``: with a fixed horizon ``T = steps dt``, the commands of a
        ``dt`` controller."""
        return cls(int(steps) * int(per_step), degree, hold=int(per_step))

    @classmethod
    def graded(cls, intervals: int, degree: int, power: float = 1.5) -> LGR:
        """Mesh ``s_k = (k / K)^power``: short intervals at the start (``power > 1``), where a
        car starting from rest spins its wheels up within milliseconds."""
        if not (np.isfinite(power) and power > 0):
            raise ValueError(f"power must be a positive number, got {power}")
        return cls(intervals, degree, tuple(np.linspace(0.0, 1.0, intervals + 1) ** power))

    @property
    def edges(self) -> np.ndarray:
        return np.asarray(self.mesh)

    def state_fractions(self) -> np.ndarray:
        """Normalised times of the ``K N + 1`` state nodes."""
        tau, _, _ = radau_nodes(self.degree)
        e = self.edges
        inner = [e[k] + (e[k + 1] - e[k]) * tau[:-1] for k in range(self.intervals)]
        return np.concatenate(inner + [[1.0]])

    def control_fractions(self) -> np.ndarray:
        """Normalised times of the ``K N`` control (collocation) nodes, or with ``hold`` the
        starts of the ``K / hold`` runs (each value holds until the next one, the last to 1)."""
        tau, _, _ = radau_nodes(self.degree)
        e = self.edges
        if self.hold:
            return e[:-1:self.hold].copy()
        return np.concatenate([e[k] + (e[k + 1] - e[k]) * tau[1:] for k in range(self.intervals)])

    def _collocation_controls(self, U):
        """``U`` at the ``K N`` collocation points (the held value repeated with ``hold``)."""
        if not self.hold:
            return U
        return U[:, [k // self.hold for k in range(self.intervals) for _ in range(self.degree)]]

    def discretize(self, opti, problem, T, X, U):
        """Add the collocation defects to ``opti``; return the running-cost quadrature.

        ``X (n, K N + 1)``, ``U (m, K N)`` (``(m, K / hold)`` with ``hold``) CasADi matrices
        (unscaled), ``T`` the horizon (s).
        """
        import casadi

        K, N = self.intervals, self.degree
        _, D, w = radau_nodes(N)
        h = np.diff(self.edges)
        colloc = np.concatenate([k * N + 1 + np.arange(N) for k in range(K)])
        U = self._collocation_controls(U)
        F = problem.dynamics.map(K * N)(X[:, colloc], U)
        defects = []
        for k in range(K):
            Xk = X[:, k * N:k * N + N + 1]
            defects.append(casadi.mtimes(Xk, casadi.DM(D.T)) - T * h[k] * F[:, k * N:(k + 1) * N])
        opti.subject_to(casadi.vec(casadi.horzcat(*defects)) == 0)
        if problem.running_cost is None:
            return 0
        weights = np.concatenate([h[k] * w for k in range(K)])
        L = problem.running_cost.map(K * N)(X[:, colloc], U)
        return T * casadi.mtimes(L, casadi.DM(weights))

    def interpolate(self, solution, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (k, n) and controls (k, m) at times ``t (k,)`` (s) from the collocation polynomials."""
        tau, _, _ = radau_nodes(self.degree)
        N = self.degree
        s = np.asarray(t, dtype=float) / solution.t_final
        e = self.edges
        idx = _locate(e, s)
        x = np.empty((len(s), solution.states.shape[1]))
        u = np.empty((len(s), solution.controls.shape[1]))
        for k in np.unique(idx):
            sel = idx == k
            local = (s[sel] - e[k]) / (e[k + 1] - e[k])
            x[sel] = lagrange_basis(tau, local) @ solution.states[k * N:k * N + N + 1]
            if self.hold:
                u[sel] = solution.controls[k // self.hold]
            else:
                u[sel] = lagrange_basis(tau[1:], local) @ solution.controls[k * N:(k + 1) * N]
        return x, u


@dataclass(frozen=True)
class Trapezoid:
    """Trapezoidal direct collocation on ``intervals`` (M) uniform intervals."""

    intervals: int = 60
    name: str = "trapezoid"

    def __post_init__(self):
        _mesh(self.intervals, None)

    @property
    def edges(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.intervals + 1)

    def state_fractions(self) -> np.ndarray:
        return self.edges

    def control_fractions(self) -> np.ndarray:
        return self.edges

    def discretize(self, opti, problem, T, X, U):
        """Trapezoidal defects; return the trapezoidal cost quadrature."""
        import casadi

        M = self.intervals
        h = T / M
        F = problem.dynamics.map(M + 1)(X, U)
        opti.subject_to(casadi.vec(X[:, 1:] - X[:, :-1] - 0.5 * h * (F[:, 1:] + F[:, :-1])) == 0)
        if problem.running_cost is None:
            return 0
        L = problem.running_cost.map(M + 1)(X, U)
        return 0.5 * h * (casadi.sum2(L[:, 1:]) + casadi.sum2(L[:, :-1]))

    def interpolate(self, solution, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Piecewise quadratic states (from the node derivatives), piecewise linear controls."""
        M = self.intervals
        h = solution.t_final / M
        t = np.asarray(t, dtype=float)
        idx = _locate(self.edges, t / solution.t_final)
        tau = (t - idx * h)[:, None]
        X, U = solution.states, solution.controls
        F = np.array(solution.problem.dynamics.map(M + 1)(X.T, U.T), dtype=float).T
        x = X[idx] + F[idx] * tau + tau ** 2 * (F[idx + 1] - F[idx]) / (2.0 * h)
        u = U[idx] + (U[idx + 1] - U[idx]) * tau / h
        return x, u
