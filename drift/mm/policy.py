"""Policies under a Gaussian state: the RBF network (a deterministic GP, as congp.m + gp2.m),
the linear policy, and squashing of the action to its bounds (as conCat.m).

A policy maps ``x ~ N(m, s)`` to the action moments ``(M, S, C)`` with ``C = inv(s) Cov[x, u]``,
and returns ``vjp(M_bar, S_bar, C_bar) -> (m_bar, s_bar, p_bar)`` where ``p_bar`` is the cotangent
of the flat parameter vector ``policy.params``.

Parameter order of :class:`RBFPolicy` is the reference's ``unwrap(policy.p)``:
``[hyp(:); inputs(:); targets(:)]`` (fields alphabetical, each flattened column-major), with
``hyp`` the ``(d+2, U)`` log-hyperparameters whose rows ``d`` and ``d+1`` (log sf, log sn) are
fixed to ``log 1`` and ``log 0.01`` (their gradient is exactly 0), as congp.m.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from drift.mm.checks import MomentMatchingError, blocks, check_finite, sym
from drift.mm.gpmm import GPMomentGrads, gp_moments
from drift.mm.squash import SQUASHERS

POLICY_JITTER = 1e-6          # added to the RBF policy's output covariance, as gp2.m
RBF_LOG_SF = 0.0              # congp.m: sf = 1
RBF_LOG_SN = np.log(0.01)     # congp.m: sn = 0.01


def se_gram(X, log_l, log_sf2):
    """``K_ij = sf^2 exp(-sum_d (X_id - X_jd)^2 / (2 l_d^2))``; ``X (n, D)``, ``log_l (D,)``."""
    Z = X / np.exp(log_l)
    sq = np.sum(Z**2, axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * Z @ Z.T, 0.0)
    return np.exp(log_sf2 - 0.5 * d2)


def se_posterior(X, Y, hyp, what: str = "GP"):
    """Gram matrices and posterior weights of E zero-mean SE-GPs with ``hyp (D+2, E)``.

    Returns ``Kse (E, n, n)`` (without noise), ``iK (E, n, n) = (Kse + sn^2 I)^-1`` and
    ``beta (n, E) = iK Y``; a failed Cholesky is an error naming ``what`` and the output.
    """
    n, D = X.shape
    E = Y.shape[1]
    Kse = np.empty((E, n, n))
    iK = np.empty((E, n, n))
    beta = np.empty((n, E))
    for a in range(E):
        Kse[a] = se_gram(X, hyp[:D, a], 2.0 * hyp[D, a])
        try:
            Lc = np.linalg.cholesky(Kse[a] + np.exp(2.0 * hyp[D + 1, a]) * np.eye(n))
        except np.linalg.LinAlgError as exc:
            raise MomentMatchingError(f"Cholesky of the {what} Gram matrix failed for output {a} "
                                      f"(duplicated inputs with tiny noise?)") from exc
        iL = np.linalg.inv(Lc)
        iK[a] = iL.T @ iL
        beta[:, a] = iK[a] @ Y[:, a]
    return Kse, iK, beta


def gp2_moments(X, Y, hyp, m, s, jitter=POLICY_JITTER, posterior=None):
    """Moments of a deterministic GP's posterior mean at ``x ~ N(m, s)``, as gp2.m.

    ``beta = (K + sn^2 I)^-1 Y``; ``S = Cov_x[mu(x)] + jitter I``. ``hyp (D+2, E)``.
    ``posterior``: the ``(Kse, iK, beta)`` of :func:`se_posterior` for these X, Y, hyp, when the
    caller has it (a policy evaluated at every step of a roll-out computes it once).
    Returns ``(M, S, V, vjp)``; ``vjp(M_bar, S_bar, V_bar) -> dict(m, s, X, Y, hyp)``.
    """
    n, D = X.shape
    E = Y.shape[1]
    if hyp.shape != (D + 2, E):
        raise MomentMatchingError(f"hyp must have shape {(D + 2, E)}, got {hyp.shape}")
    log_l = hyp[:D]
    log_sf2 = 2.0 * hyp[D]
    if posterior is None:
        X = check_finite("policy/GP inputs X", X)
        Y = check_finite("policy/GP targets Y", Y)
        hyp = check_finite("hyperparameters hyp", hyp)
        posterior = se_posterior(X, Y, hyp, "policy/GP")
    beta = posterior[2]
    M, S, V, vjp_mm = gp_moments(X, beta, log_l, log_sf2, m, s, iK=None)
    S = S + jitter * np.eye(E)

    def vjp(M_bar=None, S_bar=None, V_bar=None):
        g = vjp_mm(M_bar, S_bar, V_bar)
        out = gp2_params_bar(g, X, hyp, posterior)
        out.update(m=g.m, s=g.s)
        return out

    return M, S, V, vjp


def gp2_params_bar(g, X, hyp, posterior) -> dict:
    """The cotangents of a deterministic GP's ``X``, ``Y`` and ``hyp`` from those of
    :func:`drift.mm.gpmm.gp_moments`' inputs ``g`` (``X, beta, log_l, log_sf2``), through the
    posterior ``beta = (K + sn^2 I)^-1 Y``. Linear in ``g``: the cotangents of many evaluations
    can be summed first and mapped once. Returns ``dict(X, Y, hyp)``."""
    n, D = X.shape
    Kse, iKn, beta = posterior
    E = beta.shape[1]
    log_l = hyp[:D]
    sn2 = np.exp(2.0 * hyp[D + 1])
    gX = g.X.copy()
    gY = np.empty((n, E))
    ghyp = np.zeros((D + 2, E))
    ghyp[:D] = g.log_l
    ghyp[D] = 2.0 * g.log_sf2
    for a in range(E):
        # beta = Kn^-1 y:  y_bar = Kn^-1 beta_bar,  Kn_bar = -y_bar beta^T
        ybar = iKn[a] @ g.beta[:, a]
        gY[:, a] = ybar
        Kbar = -np.outer(ybar, beta[:, a])
        ghyp[D + 1, a] = 2.0 * sn2[a] * np.trace(Kbar)
        G = Kbar * Kse[a]
        ghyp[D, a] += 2.0 * G.sum()
        Gs = G + G.T
        il2 = np.exp(-2.0 * log_l[:, a])
        gX += -(Gs.sum(axis=1)[:, None] * X - Gs @ X) * il2[None, :]
        r, c = G.sum(axis=1), G.sum(axis=0)
        ghyp[:D, a] += (r @ X**2 + c @ X**2 - 2.0 * np.einsum("id,ij,jd->d", X, G, X)) * il2
    return {"X": gX, "Y": gY, "hyp": ghyp}


def squash_joint(m, s, Mv, Sv, Cv, squash, max_u, vjp_inner):
    """Squash ``v`` (U) given ``x`` (d): the joint Gaussian of ``(x, v)`` through gSin/gSat.

    Returns ``(M, S, C, vjp)``: ``C = [I, Cv] Cj = inv(s) Cov[x, u]`` (as conCat.m), and
    ``vjp(M_bar, S_bar, C_bar)`` maps to ``(m_bar, s_bar)`` plus whatever ``vjp_inner`` returns
    for the inner moments (its third result).
    """
    d = len(m)
    U = len(Mv)
    mj = np.concatenate([m, Mv])
    sC = s @ Cv
    sj = blocks(s, sC, Sv)
    sj = sym(sj)
    Mu, Su, Cj, vjp_sq = SQUASHERS[squash](mj, sj, np.arange(d, d + U), max_u)
    C = Cj[:d] + Cv @ Cj[d:]

    def vjp(M_bar=None, S_bar=None, C_bar=None):
        C_bar = np.zeros((d, U)) if C_bar is None else np.asarray(C_bar, dtype=float)
        Cj_bar = np.vstack([C_bar, Cv.T @ C_bar])
        Cv_bar = C_bar @ Cj[d:].T
        mj_bar, sj_bar = vjp_sq(M_bar, S_bar, Cj_bar)
        X_bar = sj_bar[:d, d:] + sj_bar[d:, :d].T
        Cv_bar = Cv_bar + s @ X_bar
        s_bar = sj_bar[:d, :d] + X_bar @ Cv.T
        m_bar_i, s_bar_i, p_bar = vjp_inner(mj_bar[d:], sj_bar[d:, d:], Cv_bar)
        return m_bar_i + mj_bar[:d], sym(s_bar + s_bar_i), p_bar

    return Mu, Su, C, vjp


@dataclass(frozen=True)
class RBFPolicy:
    """RBF network policy ``u = squash(sum_i beta_i k(x, c_i))``, as conCat(@congp, @gSin).

    ``inputs (n_basis, d)`` centres, ``targets (n_basis, U)``, ``hyp (d+2, U)`` (rows ``d``,
    ``d+1`` are forced to ``log 1``, ``log 0.01``), ``max_u (U,)`` action bounds,
    ``squash`` in ``{"gSin", "gSat"}``.
    """

    inputs: np.ndarray
    targets: np.ndarray
    hyp: np.ndarray
    max_u: np.ndarray
    squash: str = "gSin"
    posterior: tuple = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        X = check_finite("policy inputs", self.inputs)
        Y = check_finite("policy targets", self.targets)
        hyp = check_finite("policy hyp", self.hyp).copy()
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or Y.shape[0] != X.shape[0] or hyp.shape != (X.shape[1] + 2, Y.shape[1]):
            raise MomentMatchingError(
                f"policy shapes inconsistent: inputs {X.shape}, targets {Y.shape}, hyp {hyp.shape}")
        hyp[X.shape[1]] = RBF_LOG_SF
        hyp[X.shape[1] + 1] = RBF_LOG_SN
        if self.squash not in SQUASHERS:
            raise MomentMatchingError(f"unknown squashing {self.squash!r}; use {sorted(SQUASHERS)}")
        object.__setattr__(self, "inputs", X)
        object.__setattr__(self, "targets", Y)
        object.__setattr__(self, "hyp", hyp)
        object.__setattr__(self, "max_u", np.broadcast_to(
            np.asarray(self.max_u, dtype=float).ravel(), (Y.shape[1],)).copy())
        # derived from the parameters, like a GP's posterior: (Kse, iK, beta) of the network
        object.__setattr__(self, "posterior", se_posterior(X, Y, hyp, "RBF policy"))

    @property
    def params(self) -> np.ndarray:
        """Flat parameters in the reference order ``[hyp(:); inputs(:); targets(:)]``."""
        return np.concatenate([self.hyp.ravel(order="F"), self.inputs.ravel(order="F"),
                               self.targets.ravel(order="F")])

    def with_params(self, p) -> "RBFPolicy":
        p = check_finite("policy parameters", p)
        nh, ni = self.hyp.size, self.inputs.size
        if p.shape != (nh + ni + self.targets.size,):
            raise MomentMatchingError(f"policy parameter vector must have length "
                                      f"{nh + ni + self.targets.size}, got {p.shape}")
        return replace(self, hyp=p[:nh].reshape(self.hyp.shape, order="F"),
                       inputs=p[nh:nh + ni].reshape(self.inputs.shape, order="F"),
                       targets=p[nh + ni:].reshape(self.targets.shape, order="F"))

    def unsquashed_moments(self, m, s):
        """congp.m: the RBF network's output moments before squashing, with the vjp."""
        Mv, Sv, Cv, vjp_gp = gp2_moments(self.inputs, self.targets, self.hyp, m, s,
                                         posterior=self.posterior)
        d = self.inputs.shape[1]

        def vjp(M_bar, S_bar, C_bar):
            g = vjp_gp(M_bar, S_bar, C_bar)
            ghyp = g["hyp"].copy()
            ghyp[d:] = 0.0                          # sf, sn fixed by congp
            p_bar = np.concatenate([ghyp.ravel(order="F"), g["X"].ravel(order="F"),
                                    g["Y"].ravel(order="F")])
            return g["m"], g["s"], p_bar

        return Mv, Sv, Cv, vjp

    def moments(self, m, s):
        """conCat.m: squashed action moments ``(M, S, C)`` and ``vjp -> (m_bar, s_bar, p_bar)``."""
        Mv, Sv, Cv, vjp_v = self.unsquashed_moments(m, s)
        return squash_joint(m, s, Mv, Sv, Cv, self.squash, self.max_u, vjp_v)

    def moments_deferred(self, m, s):
        """:meth:`moments` whose vjp returns, instead of ``p_bar``, the cotangent of the network's
        moment-matching inputs (``X, beta, log_l, log_sf2`` flat): a roll-out sums these over its
        steps and maps the sum through the posterior once (:meth:`params_bar`)."""
        d, U = self.inputs.shape[1], self.targets.shape[1]
        Mv, Sv, Cv, vjp_mm = gp_moments(self.inputs, self.posterior[2], self.hyp[:d],
                                        2.0 * self.hyp[d], m, s, iK=None)
        Sv = Sv + POLICY_JITTER * np.eye(U)

        def vjp_v(M_bar, S_bar, C_bar):
            g = vjp_mm(M_bar, S_bar, C_bar)
            return g.m, g.s, np.concatenate([g.X.ravel(), g.beta.ravel(), g.log_l.ravel(),
                                             g.log_sf2])

        return squash_joint(m, s, Mv, Sv, Cv, self.squash, self.max_u, vjp_v)

    def params_bar(self, raw) -> np.ndarray:
        """``p_bar`` (the order of :attr:`params`) from a sum of :meth:`moments_deferred`'s
        cotangents."""
        (n, d), U = self.inputs.shape, self.targets.shape[1]
        sizes = np.cumsum([n * d, n * U, d * U])
        gX, gb, gl, gs = np.split(np.asarray(raw, dtype=float), sizes)
        g = GPMomentGrads(X=gX.reshape(n, d), beta=gb.reshape(n, U), log_l=gl.reshape(d, U),
                          log_sf2=gs, m=None, s=None)
        out = gp2_params_bar(g, self.inputs, self.hyp, self.posterior)
        ghyp = out["hyp"]
        ghyp[d:] = 0.0                              # sf, sn fixed by congp
        return np.concatenate([ghyp.ravel(order="F"), out["X"].ravel(order="F"),
                               out["Y"].ravel(order="F")])

    def __call__(self, x) -> np.ndarray:
        """Deterministic action at a state ``x (d,)``."""
        M, _, _, _ = self.moments(np.asarray(x, float), np.zeros((len(x), len(x))))
        return M


@dataclass(frozen=True)
class LinearPolicy:
    """Linear policy ``u = squash(A x + b)`` (paper §V-A: ``u = Ax + b`` squashed to ``|u| <= max_u``).

    ``A (U, d)``, ``b (U,)``; parameters ``[A(:) column-major; b]``.
    """

    A: np.ndarray
    b: np.ndarray
    max_u: np.ndarray
    squash: str = "gSin"

    def __post_init__(self):
        A = np.atleast_2d(check_finite("linear policy A", self.A))
        b = np.atleast_1d(check_finite("linear policy b", self.b))
        if b.shape != (A.shape[0],):
            raise MomentMatchingError(f"linear policy b must have shape {(A.shape[0],)}, got {b.shape}")
        if self.squash not in SQUASHERS:
            raise MomentMatchingError(f"unknown squashing {self.squash!r}; use {sorted(SQUASHERS)}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "max_u", np.broadcast_to(
            np.asarray(self.max_u, dtype=float).ravel(), b.shape).copy())

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self.A.ravel(order="F"), self.b])

    def with_params(self, p) -> "LinearPolicy":
        p = check_finite("policy parameters", p)
        if p.shape != (self.A.size + self.b.size,):
            raise MomentMatchingError(f"policy parameter vector must have length "
                                      f"{self.A.size + self.b.size}, got {p.shape}")
        return replace(self, A=p[:self.A.size].reshape(self.A.shape, order="F"),
                       b=p[self.A.size:].copy())

    def moments(self, m, s):
        A, b = self.A, self.b
        Mv = A @ m + b
        Sv = sym(A @ s @ A.T)
        Cv = A.T.copy()

        def vjp_v(M_bar, S_bar, C_bar):
            S_bar = np.asarray(S_bar, dtype=float)
            A_bar = np.outer(M_bar, m) + (S_bar + S_bar.T) @ A @ s + np.asarray(C_bar).T
            p_bar = np.concatenate([A_bar.ravel(order="F"), np.asarray(M_bar, dtype=float)])
            return A.T @ M_bar, sym(A.T @ S_bar @ A), p_bar

        return squash_joint(m, s, Mv, Sv, Cv, self.squash, self.max_u, vjp_v)

    def __call__(self, x) -> np.ndarray:
        M, _, _, _ = self.moments(np.asarray(x, float), np.zeros((len(x), len(x))))
        return M
