"""Feedback around an optimal-control solution: the samples that make its RBF policy closed-loop.

Paper §III: "the policy is approximated as a closed-loop controller using an RBF network" fitted
to "a discretized representation of the optimal control policy and corresponding optimal
states". Along the optimal trajectory alone a network of a few dozen centres does not know what
to do a little off it, and the minimum-time turn leaves it within a second: a 0.01 spread of
the initial state ends a turn replayed in Σs far from the target. We add (our choice, not the
paper's) samples *around* the trajectory, labelled with what a controller that follows the
solution does there: time-varying LQR on the control-rate dynamics of the solution's model.

Steps of :func:`tracking_gains`:

1. the discrete dynamics ``x_k+1 = F(x_k, u_k)`` over one control step ``dt`` (commands held,
   the simulator's RK4, :func:`drift.vehicle.simulate.rk4_step`) and their Jacobians
   ``A_k = dF/dx``, ``B_k = dF/du`` at the solution's states and commands (CasADi AD);
2. the infinite-horizon gain at the final state (discrete algebraic Riccati equation, for the
   steady run after ``T``) and the backward Riccati recursion over the steps of the episode,
   ``P_k = Q + A^T P A - A^T P B (R + B^T P B)^-1 B^T P A``, ``K_k = (R + B^T P B)^-1 B^T P A``,
   with ``Q = diag(1 / x_scale^2)`` on the tracked states (deviations of one ``x_scale`` cost as
   much as ``1 / r_weight`` of full command);
3. :func:`neighbour_samples`: states ``x_k + delta`` (``delta ~ N(0, diag(spread^2))`` on the
   named states) labelled ``clip(u_k - K_k delta, u_lower, u_upper)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.linalg import solve_discrete_are

from drift.vehicle import CA, POSE, Model
from drift.vehicle.simulate import augmented_rhs, rk4_step


def step_jacobians(model: Model, states: np.ndarray, commands: np.ndarray, dt: float = 0.05,
                   substeps: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """``A (k, n, n)``, ``B (k, n, 2)``: Jacobians of one held-command control step of ``model``
    at ``states (k, n)`` (columns ``model.state_names + POSE``) and ``commands (k, 2)``."""
    import casadi

    n = len(model.state_names) + len(POSE)
    x, u = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
    f = lambda xx, uu: augmented_rhs(model, xx, casadi.vertcat(*uu), CA)
    x_next = rk4_step(f, x, [(u[0], u[1])] * int(substeps), dt / substeps)
    jac = casadi.Function("step_jacobians", [x, u], [casadi.jacobian(x_next, x),
                                          casadi.jacobian(x_next, u)])
    out = [jac(xk, uk) for xk, uk in zip(np.asarray(states, float), np.asarray(commands, float))]
    return (np.array([np.array(a, dtype=float) for a, _ in out]),
            np.array([np.array(b, dtype=float) for _, b in out]))


def tracking_gains(model: Model, states: np.ndarray, commands: np.ndarray, x_scale: np.ndarray,
                   tracked: Sequence[str], *, dt: float = 0.05, r_weight: float = 1.0,
                   substeps: int = 20) -> np.ndarray:
    """Time-varying LQR gains ``K (k, 2, n)`` along ``states (k + 1, n)`` / ``commands (k, 2)``
    (a held-command episode of ``model``, columns ``model.state_names + POSE``): the feedback
    ``u = u_k - K_k (x - x_k)`` (module docstring, steps 1-2). ``x_scale (n,)`` the typical
    deviation of each state (its units), ``tracked`` the names weighted in ``Q`` (states not
    named are free, e.g. the position), ``r_weight`` the weight of a unit command."""
    names = model.state_names + POSE
    if np.shape(states) != (len(commands) + 1, len(names)):
        raise ValueError(f"states must be ({len(commands) + 1}, {len(names)}), got "
                         f"{np.shape(states)}")
    unknown = [s for s in tracked if s not in names]
    if unknown:
        raise KeyError(f"tracked names {unknown} are not states {list(names)}")
    A, B = step_jacobians(model, states[:-1], commands, dt, substeps)
    Q = np.diag([1.0 / float(x_scale[i]) ** 2 if s in tracked else 0.0
                 for i, s in enumerate(names)])
    R = r_weight * np.eye(2)
    # the final step's linearisation stands for the steady run after the episode
    idx = [i for i, s in enumerate(names) if s in tracked]
    Af, Bf = A[-1][np.ix_(idx, idx)], B[-1][idx]
    P = np.zeros_like(Q)
    P[np.ix_(idx, idx)] = solve_discrete_are(Af, Bf, Q[np.ix_(idx, idx)], R)
    K = np.empty((len(commands), 2, len(names)))
    for k in range(len(commands) - 1, -1, -1):
        G = R + B[k].T @ P @ B[k]
        K[k] = np.linalg.solve(G, B[k].T @ P @ A[k])
        P = Q + A[k].T @ P @ (A[k] - B[k] @ K[k])
        P = 0.5 * (P + P.T)
    return K


def neighbour_samples(states: np.ndarray, commands: np.ndarray, gains: np.ndarray,
                      names: Sequence[str], spread: Mapping[str, float], per_step: int,
                      rng: np.random.Generator, u_lower=(-1.0, -1.0), u_upper=(1.0, 1.0)):
    """``(X (k per_step, n), U (k per_step, 2))``: states ``x_k + delta`` near the episode's
    ``states (k + 1, n)`` (columns ``names``; ``delta`` Gaussian with std ``spread[name]`` on
    the named states, 0 on the others) labelled with the tracking feedback
    ``clip(u_k - K_k delta)`` (module docstring, step 3)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("neighbour_samples needs rng=numpy.random.Generator (no global seeds)")
    unknown = [s for s in spread if s not in names]
    if unknown:
        raise KeyError(f"spread names {unknown} are not states {list(names)}")
    sd = np.array([float(spread.get(s, 0.0)) for s in names])
    k = len(commands)
    delta = rng.standard_normal((k, int(per_step), len(names))) * sd
    X = states[:k, None, :] + delta
    U = commands[:, None, :] - np.einsum("kij,kpj->kpi", gains, delta)
    U = np.clip(U, np.asarray(u_lower, float), np.asarray(u_upper, float))
    return X.reshape(-1, len(names)), U.reshape(-1, 2)
