"""An RBF-network policy initialised from an optimal-control solution (paper §III, Algorithm 1 line 3).

"The centers and targets of the RBF network are found by applying the k-means
algorithm to a discretized representation of the optimal control policy and
corresponding optimal states from the simple model. The length scale
parameters are then found using evidence maximization." Here, in steps
(:func:`rbf_from_solution`):

1. discretize the solution at the control rate (default 20 Hz): states
   ``X (k, d)`` (columns ``state_names``) and actions ``u (k, a)`` (``action_names``);
2. map the actions to the pre-squash space of gSin, ``v = asin(u / max_u)``
   (``u / max_u`` clipped to ``[-1 + clip, 1 - clip]``: a command at its bound
   has no finite preimage), ``max_u`` the largest command magnitude the problem
   allows;
3. k-means (``scipy.cluster.vq.kmeans2``, k-means++ start from the given
   generator) on the standardised joint samples ``[X, v]`` gives ``n_basis``
   centres; their state part are the RBF centres ``c_i``;
4. length scales by evidence maximization: :func:`drift.gp.fit` of ``v`` on ``X``
   (one SE-ARD GP per action); its length scales become the policy's ``hyp``
   (the policy's sf = 1 and sn = 0.01 are fixed, as congp.m);
5. targets such that the network reproduces the actions at the samples: the
   policy's pre-squash output is ``mu(x) = k(x, C) beta``, ``beta = (K_CC + sn^2
   I)^-1 targets``, so ``beta`` solves the ridge problem ``min |K_XC beta - v|^2
   + lam |beta|^2`` (``lam = ridge * mean diag(K_XC^T K_XC)``) and ``targets =
   (K_CC + sn^2 I) beta``.

:func:`rbf_from_samples` can fit steps 4–5 to other samples than the ones k-means
clusters (``fit=(X, U, weights)``, a weighted least squares in step 5): the car
priors cluster the discretized trajectory and fit the network to the optimal
commands at the 20 Hz states plus feedback samples around them
(:mod:`drift.ocp.feedback`).

The result is :class:`drift.mm.policy.RBFPolicy` ``(inputs=C, targets, hyp,
max_u, squash="gSin")``, ready for PILCO.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.cluster.vq import kmeans2

from drift.gp import fit as gp_fit
from drift.mm.policy import RBF_LOG_SN, RBFPolicy, se_gram
from drift.ocp.solve import OCPSolution


@dataclass(frozen=True)
class PolicySamples:
    """The discretized optimal-control policy: times ``t (k,)`` s, states ``X (k, d)``,
    actions ``U (k, a)`` and their pre-squash values ``V (k, a)``."""

    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    V: np.ndarray


def _names(solution: OCPSolution, names: Sequence[str], kind: str) -> list[int]:
    pool = solution.problem.state_names if kind == "state" else solution.problem.control_names
    names = tuple(names)
    if not names:
        raise ValueError(f"give at least one {kind} name")
    unknown = [n for n in names if n not in pool]
    if unknown:
        raise KeyError(f"unknown {kind} name(s) {unknown}; the problem's {kind}s are {list(pool)}")
    return [pool.index(n) for n in names]


def action_bounds(solution: OCPSolution, action_names: Sequence[str]) -> np.ndarray:
    """``max_u (a,)``: the largest command magnitude the problem allows for each action."""
    idx = _names(solution, action_names, "control")
    p = solution.problem
    max_u = np.maximum(np.abs(p.u_lower[idx]), np.abs(p.u_upper[idx]))
    if np.any(max_u <= 0):
        raise ValueError(f"actions {list(action_names)} have zero bounds {max_u}")
    return max_u


def discretize(solution: OCPSolution, state_names: Sequence[str], action_names: Sequence[str],
               dt: float = 0.05, clip: float = 1e-3) -> PolicySamples:
    """Steps 1–2: states and actions at ``t = 0, dt, ..., <= T`` and ``v = asin(u / max_u)``."""
    ix, iu = _names(solution, state_names, "state"), _names(solution, action_names, "control")
    if not 0 < clip < 1:
        raise ValueError(f"clip must lie in (0, 1), got {clip}")
    t = dt * np.arange(solution.control_steps(dt) + 1)
    x, u = solution.sample(t)
    X, U = x[:, ix], u[:, iu]
    max_u = action_bounds(solution, action_names)
    V = np.arcsin(np.clip(U / max_u, -1.0 + clip, 1.0 - clip))
    return PolicySamples(t=t, X=X, U=U, V=V)


def rbf_from_solution(solution: OCPSolution, state_names: Sequence[str],
                      action_names: Sequence[str], n_basis: int, rng: np.random.Generator, *,
                      dt: float = 0.05, ridge: float = 1e-6, clip: float = 1e-3,
                      gp_restarts: int = 2,
                      extra: tuple[np.ndarray, np.ndarray] | None = None) -> RBFPolicy:
    """RBF policy reproducing ``solution``'s actions along its states (module docstring).

    Parameters
    ----------
    solution : a solved optimal-control problem.
    state_names : policy inputs (problem state names), ``d`` of them.
    action_names : policy outputs (problem control names), ``a`` of them.
    n_basis : number of RBF centres (at most the number of samples, ``floor(T/dt) + 1``).
    rng : generator for k-means++ and the GP restarts.
    dt : discretization step (s), the control rate.
    ridge : relative ridge of the target least squares (dimensionless).
    clip : margin keeping ``|u / max_u| <= 1 - clip`` before the arcsine.
    gp_restarts : optimizer starts of the evidence maximization.
    extra : optional more samples ``(X (k2, d), U (k2, a))`` (states and actions in the same
        columns and units, e.g. states visited by the closed-loop policy on Σs labelled with
        re-solved optimal actions), appended to the discretized solution before step 3.

    Returns :class:`drift.mm.policy.RBFPolicy` with ``inputs (n_basis, d)``, ``targets
    (n_basis, a)``, ``hyp (d+2, a)``, ``max_u (a,)``, gSin squashing.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rbf_from_solution needs rng=numpy.random.Generator (no global seeds)")
    # 1-2. discretize, pre-squash actions
    samples = discretize(solution, state_names, action_names, dt, clip)
    X, V = samples.X, samples.V
    if extra is not None:
        X2 = np.atleast_2d(np.asarray(extra[0], dtype=float))
        U2 = np.atleast_2d(np.asarray(extra[1], dtype=float))
        if X2.shape[1:] != (X.shape[1],) or U2.shape != (len(X2), V.shape[1]):
            raise ValueError(f"extra must be (X (k2, {X.shape[1]}), U (k2, {V.shape[1]})), got "
                             f"{X2.shape} and {U2.shape}")
        if not (np.all(np.isfinite(X2)) and np.all(np.isfinite(U2))):
            raise ValueError("extra samples are not finite")
        max_u = action_bounds(solution, action_names)
        X = np.vstack([X, X2])
        V = np.vstack([V, np.arcsin(np.clip(U2 / max_u, -1.0 + clip, 1.0 - clip))])
    return _fit_network(X, V, action_bounds(solution, action_names), n_basis, rng, ridge=ridge,
                        gp_restarts=gp_restarts, where=f"at dt={dt} s plus any extra")


def rbf_from_samples(X, U, max_u, n_basis: int, rng: np.random.Generator, *, ridge: float = 1e-6,
                     clip: float = 1e-3, gp_restarts: int = 2, fit=None) -> RBFPolicy:
    """Steps 2–5 on given samples: states ``X (k, d)`` (any features the policy will see, e.g.
    PILCO's state built from the solution's states) and actions ``U (k, a)`` with bounds
    ``max_u (a,)``. :func:`rbf_from_solution` is this on the discretized solution.

    ``fit``: optional ``(X_fit (k2, d), U_fit (k2, a), weights (k2,))``: the samples the
    length scales (step 4) and the targets (step 5, least squares weighted by ``weights``
    >= 0) are fitted to instead of ``(X, U)``, which then only place the centres (step 3).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rbf_from_samples needs rng=numpy.random.Generator (no global seeds)")
    X = np.atleast_2d(np.asarray(X, dtype=float))
    U = np.asarray(U, dtype=float).reshape(len(X), -1)
    max_u = np.asarray(max_u, dtype=float).ravel()
    if max_u.shape != (U.shape[1],) or np.any(max_u <= 0):
        raise ValueError(f"max_u must hold {U.shape[1]} positive bounds, got {max_u}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise ValueError("samples X, U are not finite")
    if not 0 < clip < 1:
        raise ValueError(f"clip must lie in (0, 1), got {clip}")
    V = np.arcsin(np.clip(U / max_u, -1.0 + clip, 1.0 - clip))
    if fit is not None:
        Xf = np.atleast_2d(np.asarray(fit[0], dtype=float))
        Uf = np.asarray(fit[1], dtype=float).reshape(len(Xf), -1)
        wf = np.asarray(fit[2], dtype=float).ravel()
        if Xf.shape[1:] != X.shape[1:] or Uf.shape[1] != U.shape[1] or wf.shape != (len(Xf),):
            raise ValueError(f"fit must be (X (k2, {X.shape[1]}), U (k2, {U.shape[1]}), weights "
                             f"(k2,)), got {Xf.shape}, {Uf.shape}, {wf.shape}")
        if not (np.all(np.isfinite(Xf)) and np.all(np.isfinite(Uf)) and np.all(wf >= 0)):
            raise ValueError("fit samples must be finite, their weights >= 0")
        fit = (Xf, np.arcsin(np.clip(Uf / max_u, -1.0 + clip, 1.0 - clip)), wf)
    return _fit_network(X, V, max_u, n_basis, rng, ridge=ridge, gp_restarts=gp_restarts,
                        where="given", fit=fit)


def _fit_network(X, V, max_u, n_basis, rng, *, ridge, gp_restarts, where, fit=None) -> RBFPolicy:
    """Steps 3–5: k-means centres on ``(X, V)``, evidence length scales and ridge targets on
    ``fit = (X_fit, V_fit, weights)`` (default ``(X, V)``, equal weights)."""
    k, d = X.shape
    if not (isinstance(n_basis, (int, np.integer)) and 1 <= n_basis <= k):
        raise ValueError(f"n_basis must be an integer in 1..{k} (the number of samples, "
                         f"{where}), got {n_basis!r}")
    if not (np.isfinite(ridge) and ridge >= 0):
        raise ValueError(f"ridge must be a finite number >= 0, got {ridge}")

    # 3. k-means on the standardised joint (state, action) samples
    Z = np.hstack([X, V])
    mu, sd = Z.mean(axis=0), Z.std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    centres, _ = kmeans2((Z - mu) / sd, int(n_basis), iter=50, minit="++", missing="raise",
                         rng=rng)
    C = (centres * sd + mu)[:, :d]
    if len(np.unique(np.round(C, 12), axis=0)) < n_basis:
        raise ValueError(f"k-means gave coincident centres for n_basis={n_basis}; use fewer")

    # 4. length scales by evidence maximization (GP of v on X)
    X, V, w = (X, V, np.ones(len(X))) if fit is None else fit
    gp = gp_fit(X, V, rng=rng, restarts=gp_restarts)
    hyp = np.asarray(gp.log_hyp, dtype=float).copy()

    # 5. targets: (weighted) ridge least squares of the network output on the samples
    sn2 = np.exp(2.0 * RBF_LOG_SN)
    targets = np.empty((n_basis, V.shape[1]))
    for a in range(V.shape[1]):
        ell = np.exp(hyp[:d, a])
        Kxc = np.exp(-0.5 * np.sum(((X[:, None, :] - C[None, :, :]) / ell) ** 2, axis=2))
        Kcc = se_gram(C, hyp[:d, a], 0.0) + sn2 * np.eye(n_basis)
        G = Kxc.T @ (w[:, None] * Kxc)
        lam = ridge * np.mean(np.diag(G))
        beta = np.linalg.solve(G + lam * np.eye(n_basis), Kxc.T @ (w * V[:, a]))
        targets[:, a] = Kcc @ beta
    return RBFPolicy(inputs=C, targets=targets, hyp=hyp, max_u=max_u, squash="gSin")


def policy_actions(policy: RBFPolicy, X: np.ndarray) -> np.ndarray:
    """Deterministic actions ``(k, a)`` of ``policy`` at states ``X (k, d)``."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    return np.array([policy(x) for x in X])


def as_controller(policy: RBFPolicy, state_names: Sequence[str], action_names: Sequence[str],
                  fixed: Mapping[str, float] | None = None,
                  command_names: Sequence[str] = ("steering", "throttle")) -> Callable:
    """``controller(t, state) -> commands`` for :func:`drift.vehicle.simulate`.

    The policy reads ``state_names`` from the simulator's :class:`~drift.vehicle.State`
    and sets ``action_names``; the other commands take their value in ``fixed``
    (e.g. ``{"throttle": 1.0}`` for the drift task's constant throttle).
    """
    fixed = dict(fixed or {})
    missing = [c for c in command_names if c not in action_names and c not in fixed]
    if missing:
        raise KeyError(f"commands {missing} are neither policy actions nor fixed")
    where = [action_names.index(c) if c in action_names else None for c in command_names]
    names = tuple(state_names)

    def controller(t, state):
        u = policy(state.to_array(names))
        return np.array([u[w] if w is not None else fixed[c]
                         for w, c in zip(where, command_names)])

    return controller


def refine_network(policy: RBFPolicy, X, U, *, weights=None, clip: float = 1e-3,
                   max_nfev: int = 300) -> RBFPolicy:
    """Step 6, a refinement beyond the paper's recipe: every parameter of ``policy`` (its
    centres, length scales and weights) fitted by least squares to commands ``U (k, a)`` at
    states ``X (k, d)``, from ``policy`` as the start (``scipy.optimize.least_squares``, the
    Jacobian exact). The residual is the squashed command's error, ``max_u sin(mu(x)) - u``,
    weighted by ``sqrt(weights)``; commands are clipped as in step 2. Steps 3–5 fix the centres
    by k-means and the length scales by the evidence of a GP that ignores the network's own
    basis, so the fitted network can miss a feedback law that it can represent; this fits it
    to the law. Raises ``ValueError`` on bad samples and on a fit that does not finish with
    finite parameters."""
    from scipy.optimize import least_squares

    C0 = np.asarray(policy.inputs, dtype=float)
    nb, d = C0.shape
    X = np.atleast_2d(np.asarray(X, dtype=float))
    U = np.asarray(U, dtype=float)
    if U.ndim == 1:
        U = U[:, None]
    a = policy.targets.shape[1]
    if X.shape[1:] != (d,) or U.shape != (len(X), a):
        raise ValueError(f"refine_network needs X (k, {d}) and U (k, {a}), got {X.shape}, "
                         f"{U.shape}")
    if len(X) < nb:
        raise ValueError(f"refine_network needs at least as many samples as centres ({nb}), "
                         f"got {len(X)}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise ValueError("samples X, U are not finite")
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=float).ravel()
    if w.shape != (len(X),) or not np.all(np.isfinite(w) & (w >= 0)):
        raise ValueError(f"weights must be {len(X)} finite numbers >= 0")
    if not (isinstance(max_nfev, (int, np.integer)) and max_nfev >= 1):
        raise ValueError(f"max_nfev must be a positive integer, got {max_nfev!r}")
    max_u = np.asarray(policy.max_u, dtype=float)
    Y = np.clip(U, -max_u * (1.0 - clip), max_u * (1.0 - clip))
    sw = np.sqrt(w)
    sn2 = np.exp(2.0 * RBF_LOG_SN)
    beta0 = np.asarray(policy.posterior[2], dtype=float).reshape(nb, a)
    theta0 = np.concatenate([C0.ravel(), policy.hyp[:d].ravel(), beta0.ravel()])

    parts = lambda t: _refine_residuals(t, X, Y, sw, max_u, nb, d, a)
    fitted = least_squares(lambda t: parts(t)[0], theta0, jac=lambda t: parts(t)[1],
                           max_nfev=max_nfev, x_scale="jac")
    if not np.all(np.isfinite(fitted.x)):
        raise ValueError(f"refine_network: the least-squares fit ended with non-finite "
                         f"parameters ({fitted.message})")
    C, log_l, beta = _unpack(fitted.x, nb, d, a)
    hyp = np.array(policy.hyp, dtype=float, copy=True)
    hyp[:d] = log_l
    targets = np.empty((nb, a))
    for j in range(a):
        targets[:, j] = (se_gram(C, log_l[:, j], 0.0) + sn2 * np.eye(nb)) @ beta[:, j]
    return RBFPolicy(inputs=C, targets=targets, hyp=hyp, max_u=max_u, squash=policy.squash)


def _unpack(theta, nb, d, a):
    """Centres ``(nb, d)``, log length scales ``(d, a)`` and weights ``(nb, a)`` of a flat
    parameter vector of :func:`refine_network`."""
    C = theta[:nb * d].reshape(nb, d)
    log_l = theta[nb * d:nb * d + d * a].reshape(d, a)
    beta = theta[nb * d + d * a:].reshape(nb, a)
    return C, log_l, beta


def _refine_residuals(theta, X, Y, sw, max_u, nb, d, a):
    """The residuals ``(a k,)`` of :func:`refine_network` and their Jacobian ``(a k, p)``."""
    C, log_l, beta = _unpack(theta, nb, d, a)
    r = np.empty((a, len(X)))
    J = np.zeros((a, len(X), theta.size))
    for j in range(a):
        ell = np.exp(log_l[:, j])
        dif = (X[:, None, :] - C[None]) / ell                 # (k, nb, d)
        K = np.exp(-0.5 * np.sum(dif ** 2, axis=2))            # (k, nb)
        v = K @ beta[:, j]
        r[j] = sw * (max_u[j] * np.sin(v) - Y[:, j])
        g = (sw * max_u[j] * np.cos(v))[:, None]
        Kb = K * beta[:, j]
        J[j, :, :nb * d] = g * (Kb[:, :, None] * dif / ell).reshape(len(X), -1)
        J[j, :, nb * d + j:nb * d + d * a:a] = g * np.einsum("kn,knd->kd", Kb, dif ** 2)
        J[j, :, nb * d + d * a + j::a] = g * K
    return r.ravel(), J.reshape(a * len(X), -1)
