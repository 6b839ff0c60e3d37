"""Moment matching of GP predictions under a Gaussian input, with exact reverse-mode derivatives.

For ``x ~ N(m, s)`` and E independent squared-exponential GPs ``f_a(x) = sum_i beta_ai k_a(x, X_i)``
(``k_a(x, x') = sf_a^2 exp(-(x - x')^T Lambda_a^-1 (x - x') / 2)``, ``Lambda_a = diag(l_a^2)``)
this module computes, exactly (Deisenroth 2010, ch. 2; as gp0.m / gp2.m):

* ``M[a] = E_x[mu_a(x)] = beta_a^T q_a``,
  ``q_ai = sf_a^2 |s Lambda_a^-1 + I|^(-1/2) exp(-zeta_i^T (Lambda_a + s)^-1 zeta_i / 2)``,
  ``zeta_i = X_i - m``;
* ``S[a, b] = beta_a^T Q_ab beta_b - M_a M_b (+ delta_ab (sf_a^2 - tr(iK_a Q_aa)))`` with
  ``Q_ab,ij = |R|^(-1/2) k_a(X_i, m) k_b(X_j, m) exp(z_ij^T R^-1 s z_ij / 2)``,
  ``R = s (Lambda_a^-1 + Lambda_b^-1) + I``, ``z_ij = Lambda_a^-1 zeta_i + Lambda_b^-1 zeta_j``.
  The bracket is the expected latent variance ``E_x[var_a(x)]`` (gp0); it is absent for a
  deterministic GP such as the RBF policy (gp2). The observation noise ``sn^2`` is *not* included,
  as in the reference;
* ``V[:, a] = s^-1 Cov[x, f_a(x)] = (Lambda_a + s)^-1 sum_i beta_ai q_ai zeta_i`` — the
  reference's convention (``V`` is ``inv(s) * Cov``, not the raw cross-covariance).

Derivatives are reverse mode: :func:`gp_moments` returns the moments and a function mapping
cotangents ``(M_bar, S_bar, V_bar)`` to the cotangents of every input (``X, beta, log l, log sf^2,
m, s``). Cotangents of ``s`` are returned symmetrised, ``(G + G^T)/2``, which equals the reference's
entry-wise derivative (it is symmetric). Derivations are in the comments, step by step.

Shapes: ``X (n, D)``, ``beta (n, E)``, ``log_l (D, E)``, ``log_sf2 (E,)``, ``m (D,)``, ``s (D, D)``,
``iK (E, n, n)`` or ``None``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from drift.mm import kernels
from drift.mm.checks import check_gaussian, sym


def threads() -> int:
    """Threads for the n x n work of the covariance pairs: env ``DRIFT_THREADS``, else 1. On this
    project's 2-core machine one thread was faster than two for every benchmark case, with the old
    kernels and the compiled ones alike (docs/benchmarks.md): the pairs of one step are too little
    work to pay for waking a second core. The kernels release the GIL, so ``DRIFT_THREADS=2`` does
    run them in parallel where a core is free; the split changes no bit."""
    env = os.environ.get("DRIFT_THREADS")
    if env:
        return max(1, int(env))
    return 1


_POOL: ThreadPoolExecutor | None = None


def _over_pairs(work, cost, min_size: int = 40_000) -> None:
    """Run ``work(slice)`` over the pairs, split across :func:`threads` threads when the problem
    is large enough to gain from it: contiguous ranges of pairs of about equal ``cost`` (one
    entry per pair: its number of entries computed). Each pair is computed whole by one thread,
    with the same operations whichever thread it is, so the split changes no result."""
    global _POOL
    npair = len(cost)
    k = min(threads(), npair)
    total = float(np.sum(cost))
    if k <= 1 or total < min_size:
        work(slice(0, npair))
        return
    if _POOL is None or _POOL._max_workers < k:
        _POOL = ThreadPoolExecutor(max_workers=k)
    # the i-th boundary before or after the pair where the cumulative cost passes i/k of the
    # total, whichever is nearer to it
    cum = np.concatenate([[0.0], np.cumsum(cost)])    # cum[j]: the cost of pairs 0 .. j-1
    target = total * np.arange(1, k) / k
    j = np.searchsorted(cum, target, side="left")     # cum[j-1] < target <= cum[j]
    inner = np.where(target - cum[j - 1] < cum[j] - target, j - 1, j)
    bounds = np.unique(np.concatenate([[0], inner, [npair]]))
    list(_POOL.map(work, [slice(int(lo), int(hi)) for lo, hi in zip(bounds[:-1], bounds[1:])]))


def _pair_index(E: int):
    """The pairs ``b <= a`` of E outputs, in the order ``(0,0), (1,0), (1,1), (2,0), ...``:
    integer arrays ``(pa, pb)``."""
    pa = np.array([a for a in range(E) for b in range(a + 1)], dtype=np.intp)
    pb = np.array([b for a in range(E) for b in range(a + 1)], dtype=np.intp)
    return pa, pb


@dataclass(frozen=True)
class GPMomentGrads:
    """Cotangents of the inputs of :func:`gp_moments` (same shapes as the inputs)."""

    X: np.ndarray
    beta: np.ndarray
    log_l: np.ndarray
    log_sf2: np.ndarray
    m: np.ndarray
    s: np.ndarray


@lru_cache(maxsize=64)
def _layout(off: tuple, latent: tuple):
    """The pairs of outputs with rows ``off`` (``latent[a]``: output a has the latent term):
    ``(pa, pb, oa, ob, cost)``, ``oa[p]`` / ``ob[p]`` the first row of pair p in the per-pair
    arrays of its a / b rows, ``cost`` the entries each pair computes (a diagonal pair with the
    latent term computes half of ``Q_aa``, see :func:`drift.mm.kernels.pair_latent`)."""
    n = np.diff(off)
    pa, pb = _pair_index(len(n))
    oa = np.concatenate([[0], np.cumsum(n[pa])])
    ob = np.concatenate([[0], np.cumsum(n[pb])])
    half = (pa == pb) & np.array(latent)[pa]
    cost = n[pa] * n[pb] * np.where(half, 0.5, 1.0)
    for arr in (oa, ob, cost):
        arr.flags.writeable = False
    return pa, pb, oa, ob, cost


def _moments(X, beta, off, log_l, log_sf2, m, s, biK, boff):
    """The moments of E outputs, output ``a`` on rows ``off[a] .. off[a+1]`` of the stacked
    training inputs ``X (N, D)`` and weights ``beta (N,)``; ``biK`` the flat stack of
    ``beta_a beta_a^T - iK_a`` of the outputs with the latent term (``boff[a]`` its start, -1 for
    none). Returns ``(M, S, V, vjp)``, ``vjp(M_bar, S_bar, V_bar) -> (g_X (N, D), g_beta (N,),
    g_log_l, g_log_sf2, g_m, g_s)``. The work is in :mod:`drift.mm.kernels`."""
    D = len(m)
    pa, pb, oa, ob, cost = _layout(tuple(off.tolist()), tuple((boff >= 0).tolist()))
    # 1. the mean, V and the factors of log Q_ab (zeta, A_a, P_a, T, the row/column terms), in
    # one workspace W that the next steps read and write
    M, V, W = kernels.sets_prepare(X, beta, off, log_l, log_sf2, m, s, pa, pb, oa, ob)

    # 2. the pairs b <= a: Q_ab entry by entry, reduced at once into the products the moments
    # and the backward sweep need (Q Z_b, Q^T Z_a, with the latent term the row sums of
    # G = (beta beta^T - iK) * Q_aa and G P_a); no n_a x n_b matrix is stored
    def fill(sl):
        kernels.sets_pairs(sl.start, sl.stop, W, D, off, pa, pb, oa, ob, beta, biK, boff)

    _over_pairs(fill, cost)
    # 3. S_ab = beta_a^T Q_ab beta_b - M_a M_b (+ sf2_a - tr(iK_a Q_aa): sum(G) + sf2_a)
    S = kernels.sets_covariance(W, D, beta, off, pa, pb, oa, ob, boff, log_sf2, M)

    def vjp(M_bar, S_bar, V_bar):
        return kernels.sets_backward(
            np.ascontiguousarray(M_bar, dtype=float), np.ascontiguousarray(S_bar, dtype=float),
            np.ascontiguousarray(V_bar, dtype=float), W, D, beta, off, log_l, log_sf2, pa, pb,
            oa, ob, boff, M)

    return M, S, V, vjp


def gp_moments(X, beta, log_l, log_sf2, m, s, iK=None, biK=None):
    """Mean, covariance and ``inv(s) Cov[x, f]`` of E SE-GPs at ``x ~ N(m, s)`` (gp0.m / gp2.m).

    ``iK`` (E, n, n), the inverse of ``K_a + sn_a^2 I``, adds the expected latent variance
    (gp0, dynamics model); ``iK=None`` propagates the posterior mean only (gp2, RBF policy).
    Returns ``(M (E,), S (E, E), V (D, E), vjp)`` with ``vjp(M_bar, S_bar, V_bar) -> GPMomentGrads``.
    ``biK (E, n, n) = beta_a beta_a^T - iK_a`` may be passed precomputed (it depends on the model
    only); then ``S_aa = sum(biK_a * Q_aa) + sf_a^2 - M_a^2``.

    Derivatives (reverse mode, in :func:`drift.mm.kernels.sets_backward`). With
    ``log Q_ab,ij = -log|R|/2 + ga_i + gb_j + (P_a T)_i . (P_b)_j``, ``P_a = zeta Lambda_a^-1``,
    ``T = R^-1 s``, ``ga_i = log k_a(X_i, m) + (P_a T P_a^T)_ii / 2`` (gb likewise):
    ``raw_p = beta_a^T Q beta_b [+ sf2 - tr(iK Q)]``, so ``Q_bar = w beta_a beta_b^T [- w iK]`` and
    the cotangent of the exponent is ``L_bar = Q_bar * Q``. Every product with ``L_bar`` is ``w``
    times a product of ``Q`` computed in the forward pass (``Q Z_b``, ``Q^T Z_a``, ``G``'s row
    sums and ``G P_a``), so the backward sweep never needs ``Q`` itself. Then ``T`` and ``log|R|``
    map to ``s`` and ``Sigma = Lambda_a^-1 + Lambda_b^-1`` (``dT = N ds N^T - T dSigma T``,
    ``N = R^-1``), and the mean and ``V`` terms through ``A = (Lambda + s)^-1`` (``dA = -A dB A``).
    """
    m, s = check_gaussian(m, s, "GP input", psd=False)
    n, D = X.shape
    E = beta.shape[1]
    X = np.asarray(X, dtype=float)
    beta = np.asarray(beta, dtype=float)
    if iK is not None and biK is None:
        biK = np.einsum("ia,ja->aij", beta, beta) - iK
    biK_flat = np.ascontiguousarray(biK).ravel() if iK is not None else np.empty(0)
    boff = np.arange(E) * (n * n) if iK is not None else np.full(E, -1)
    M, S, V, vjp_sets = _moments(np.tile(X, (E, 1)), np.ascontiguousarray(beta.T).ravel(),
                                 np.arange(E + 1) * n, np.ascontiguousarray(log_l, dtype=float),
                                 np.ascontiguousarray(log_sf2, dtype=float), m, s, biK_flat, boff)

    def vjp(M_bar=None, S_bar=None, V_bar=None) -> GPMomentGrads:
        g = vjp_sets(np.zeros(E) if M_bar is None else M_bar,
                     np.zeros((E, E)) if S_bar is None else S_bar,
                     np.zeros((D, E)) if V_bar is None else V_bar)
        return GPMomentGrads(X=g[0].reshape(E, n, D).sum(axis=0), beta=g[1].reshape(E, n).T,
                             log_l=g[2], log_sf2=g[3], m=g[4], s=sym(g[5]))

    return M, S, V, vjp


@dataclass(frozen=True)
class StackedSets:
    """The training sets of E outputs stacked for :func:`gp_moments_stacked`: output ``a`` on rows
    ``off[a] .. off[a+1]`` of ``X (N, D)`` and ``beta (N,)``; ``biK`` the flat stack of
    ``beta_a beta_a^T - iK_a`` of the outputs with the latent term, ``boff[a]`` its start (-1: no
    latent term). It depends on the model only: build it once per model (:meth:`from_sets`)."""

    X: np.ndarray
    beta: np.ndarray
    off: np.ndarray
    biK: np.ndarray
    boff: np.ndarray

    @classmethod
    def from_sets(cls, Xs, betas, iKs) -> "StackedSets":
        """From per-output ``Xs[a] (n_a, D)``, ``betas[a] (n_a,)``, ``iKs[a] (n_a, n_a)`` or None."""
        n = np.array([len(X) for X in Xs])
        boff = np.full(len(Xs), -1)
        biK, start = [], 0
        for a, iK in enumerate(iKs):
            if iK is not None:
                boff[a] = start
                biK.append((np.outer(betas[a], betas[a]) - iK).ravel())
                start += n[a] * n[a]
        return cls(X=np.ascontiguousarray(np.vstack(Xs), dtype=float),
                   beta=np.ascontiguousarray(np.concatenate(betas), dtype=float),
                   off=np.concatenate([[0], np.cumsum(n)]),
                   biK=np.concatenate(biK) if biK else np.empty(0), boff=boff)


def gp_moments_stacked(sets: StackedSets, log_l, log_sf2, m, s):
    """:func:`gp_moments_sets` on training sets stacked once (:class:`StackedSets`).
    Returns ``(M, S, V, vjp)``; ``vjp -> (m_bar, s_bar)``."""
    m, s = check_gaussian(m, s, "GP input", psd=False)
    M, S, V, vjp_sets = _moments(sets.X, sets.beta, sets.off,
                                 np.ascontiguousarray(log_l, dtype=float),
                                 np.ascontiguousarray(log_sf2, dtype=float), m, s, sets.biK,
                                 sets.boff)

    def vjp(M_bar, S_bar, V_bar):
        g = vjp_sets(M_bar, S_bar, V_bar)
        return g[4], sym(g[5])

    return M, S, V, vjp


def gp_moments_sets(Xs, betas, log_l, log_sf2, m, s, iKs):
    """:func:`gp_moments` for outputs with their *own* training sets (a list per output).

    ``Xs[a] (n_a, D)``, ``betas[a] (n_a,)``, ``iKs[a] (n_a, n_a)`` or ``None`` (no latent-variance
    term for that output). The cross matrices ``Q_ab`` are ``n_a x n_b``; nothing is padded. Used
    by the forward-transfer GP, whose outputs sum a simulator expansion and a residual expansion
    on different data. Returns ``(M, S, V, vjp)``; ``vjp -> (m_bar, s_bar)``. A caller that
    evaluates the same sets many times stacks them once (:func:`gp_moments_stacked`).
    """
    return gp_moments_stacked(StackedSets.from_sets(Xs, betas, iKs), log_l, log_sf2, m, s)
