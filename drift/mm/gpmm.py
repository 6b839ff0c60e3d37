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
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from drift.mm.checks import check_gaussian, sym


def threads() -> int:
    """Threads for the n x n work of the covariance pairs: env ``DRIFT_THREADS``, else the number
    of CPUs. Parallel learning runs and notebooks set ``DRIFT_THREADS=1`` in their worker
    processes. numpy's exp and matmul release the GIL, so the threads run in parallel."""
    env = os.environ.get("DRIFT_THREADS")
    if env:
        return max(1, int(env))
    return _CPUS


_CPUS = os.cpu_count() or 1


_POOL: ThreadPoolExecutor | None = None


def _over_pairs(work, npair: int, n: int, min_size: int = 40_000) -> None:
    """Run ``work(slice)`` over the pair axis, split across :func:`threads` threads when the
    problem is large enough to gain from it. Each pair is computed whole by one thread, with the
    same operations whichever thread it is, so the split changes no result."""
    global _POOL
    k = min(threads(), npair)
    if k <= 1 or npair * n * n < min_size:
        work(slice(0, npair))
        return
    if _POOL is None or _POOL._max_workers < k:
        _POOL = ThreadPoolExecutor(max_workers=k)
    bounds = np.linspace(0, npair, k + 1).astype(int)
    list(_POOL.map(work, [slice(bounds[i], bounds[i + 1]) for i in range(k)]))


class _BufferPool:
    """Reuse of large arrays between calls: the ``(npair, n, n)`` scratch array of the
    covariance pairs of :func:`gp_moments`.

    A policy optimizer evaluates the same shapes thousands of times (every step of every
    roll-out). Fresh arrays of that size are new pages for the operating system, and touching
    them (page faults) costs time: ``exp`` into a fresh 3.2 MB array measured 3.0 ms, into a
    reused one 2.2 ms; a scratch array used again at the next step is also still in cache.
    :meth:`take` an array, :meth:`give` it back when done; the pool keeps the arrays of the
    ``max_shapes`` most recent shapes, at most ``max_bytes`` in all. Values are written before
    they are read, so reuse changes no result."""

    def __init__(self, min_bytes: int = 1 << 20, max_bytes: int = 1 << 30, max_shapes: int = 8):
        self.min_bytes, self.max_bytes, self.max_shapes = min_bytes, max_bytes, max_shapes
        self._free: dict[tuple, list[np.ndarray]] = {}    # shape -> arrays, most recent shape last
        self._bytes = 0
        self._lock = threading.Lock()

    def take(self, shape: tuple) -> np.ndarray:
        """An uninitialised float array of ``shape`` (a kept one when there is one)."""
        if 8 * int(np.prod(shape)) < self.min_bytes:
            return np.empty(shape)
        with self._lock:
            free = self._free.pop(shape, [])
            buf = free.pop() if free else None
            if buf is not None:
                self._bytes -= buf.nbytes
            self._free[shape] = free
            while len(self._free) > self.max_shapes:
                old = self._free.pop(next(iter(self._free)))
                self._bytes -= sum(b.nbytes for b in old)
        return np.empty(shape) if buf is None else buf

    def give(self, buf: np.ndarray) -> None:
        """Keep ``buf`` for a later :meth:`take` (unless it is small or the pool is full)."""
        with self._lock:
            if buf.nbytes < self.min_bytes or self._bytes + buf.nbytes > self.max_bytes:
                return
            self._free.setdefault(buf.shape, []).append(buf)
            self._bytes += buf.nbytes

    def clear(self) -> None:
        """Drop every kept array (the memory goes back to the allocator)."""
        with self._lock:
            self._free.clear()
            self._bytes = 0


_PAIR_BUFFERS = _BufferPool()


def release_buffers() -> None:
    """Empty the pool of pair arrays (see :class:`_BufferPool`); the next call allocates anew.
    The benchmark's traced run starts with it, so that its memory peak counts every array."""
    _PAIR_BUFFERS.clear()


@lru_cache(maxsize=16)
def _pair_index(E: int):
    """The pairs ``b <= a`` of E outputs, in the order ``(0,0), (1,0), (1,1), (2,0), ...``:
    ``(pa, pb, diag, off, pos)``: ``pa``, ``pb``, ``diag``, ``off`` integer arrays (read-only;
    ``diag``, ``off``: the pairs with ``a == b`` and ``a != b``), ``pos[p]`` the place of pair
    ``p`` in ``diag`` or ``off``."""
    pa = np.array([a for a in range(E) for b in range(a + 1)], dtype=np.intp)
    pb = np.array([b for a in range(E) for b in range(a + 1)], dtype=np.intp)
    diag, off = np.flatnonzero(pa == pb), np.flatnonzero(pa != pb)
    pos = [0] * len(pa)
    for group in (diag, off):
        for j, p in enumerate(group.tolist()):
            pos[p] = j
    for arr in (pa, pb, diag, off):
        arr.flags.writeable = False
    return pa, pb, diag, off, tuple(pos)


@dataclass(frozen=True)
class GPMomentGrads:
    """Cotangents of the inputs of :func:`gp_moments` (same shapes as the inputs)."""

    X: np.ndarray
    beta: np.ndarray
    log_l: np.ndarray
    log_sf2: np.ndarray
    m: np.ndarray
    s: np.ndarray


def gp_moments(X, beta, log_l, log_sf2, m, s, iK=None, biK=None):
    """Mean, covariance and ``inv(s) Cov[x, f]`` of E SE-GPs at ``x ~ N(m, s)`` (gp0.m / gp2.m).

    ``iK`` (E, n, n), the inverse of ``K_a + sn_a^2 I``, adds the expected latent variance
    (gp0, dynamics model); ``iK=None`` propagates the posterior mean only (gp2, RBF policy).
    Returns ``(M (E,), S (E, E), V (D, E), vjp)`` with ``vjp(M_bar, S_bar, V_bar) -> GPMomentGrads``.
    ``biK (E, n, n) = beta_a beta_a^T - iK_a`` may be passed precomputed (it depends on the model
    only); then ``S_aa = sum(biK_a * Q_aa) + sf_a^2 - M_a^2``.
    """
    m, s = check_gaussian(m, s, "GP input", psd=False)
    n, D = X.shape
    E = beta.shape[1]
    ell2 = np.exp(2.0 * log_l)                       # (D, E) squared length scales Lambda
    iL = 1.0 / ell2                                   # (D, E) Lambda^-1
    sf2 = np.exp(log_sf2)                             # (E,)
    zeta = X - m                                      # (n, D)
    eye = np.eye(D)

    # ---- 1. mean and input-output covariance: q_ai, M_a, V_a ---------------------------------
    B = s + eye * ell2.T[:, None, :]                  # (E, D, D) Lambda_a + s
    A = np.linalg.inv(B)                              # (Lambda_a + s)^-1
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    logdetB = np.linalg.slogdet(B)[1]
    # |s Lambda^-1 + I| = |Lambda + s| / |Lambda|
    logdetL = np.array([np.sum(np.log(ell2[:, a])) for a in range(E)])
    logc = log_sf2 - 0.5 * (logdetB - logdetL)
    zA = zeta @ A                                     # (E, n, D): zeta A_a
    q = np.exp(logc[:, None] - 0.5 * np.einsum("end,nd->en", zA, zeta)).T   # (n, E)
    w = beta * q                                      # (n, E)
    M = w.sum(axis=0)
    V = np.einsum("end,ne->de", zA, w)                # A_a zeta^T w_a

    # ---- 2. covariance: Q_ab for b <= a -------------------------------------------------------
    # log Q_ab,ij = -log|R|/2 + ga_i + gb_j + (P_a T)_i . (P_b)_j, with P_a = zeta Lambda_a^-1,
    # T = R^-1 s, ga_i = log k_a(X_i, m) + (P_a T P_a^T)_ii / 2 (gb likewise). The whole n x n
    # exponent is one matrix product of [P_a T, ga - log|R|/2, 1] and [P_b, 1, gb]; all pairs are
    # stacked so that one batched product and one exp do the work.
    P = zeta[None, :, :] * iL.T[:, None, :]           # (E, n, D): zeta Lambda_a^-1
    kq = log_sf2[:, None] - 0.5 * np.einsum("end,nd->en", P, zeta)   # (E, n) log k_a(X_i, m)
    pa, pb, diag_pairs, off_pairs, pos = _pair_index(E)
    npair = len(pa)
    pal, pbl = pa.tolist(), pb.tolist()               # the same, for loops
    Sig = iL[:, pa].T + iL[:, pb].T                   # (npair, D) diag of Lambda_a^-1 + Lambda_b^-1
    R = s[None, :, :] * Sig[:, None, :] + eye         # s Sigma + I
    Rinv = np.linalg.inv(R)
    T = Rinv @ s
    T = 0.5 * (T + np.swapaxes(T, 1, 2))
    logdetR = np.linalg.slogdet(R)[1]
    Pa, Pb = P[pa], P[pb]                             # (npair, n, D)
    PT = Pa @ T
    ga = kq[pa] + 0.5 * np.einsum("pnd,pnd->pn", PT, Pa) - 0.5 * logdetR[:, None]
    gb = kq[pb] + 0.5 * np.einsum("pnd,pnd->pn", Pb @ T, Pb)
    ones = np.ones((npair, n, 1))
    Aaug = np.concatenate([PT, ga[:, :, None], ones], axis=2)
    Baug = np.concatenate([Pb, ones, gb[:, :, None]], axis=2)
    Bt = np.swapaxes(Baug, 1, 2)
    # with the latent term, S_aa = sum((beta beta^T - iK) * Q) + sf2 (G = biK * Q)
    if iK is not None and biK is None:
        biK = np.einsum("ia,ja->aij", beta, beta) - iK
    # The backward sweep needs Q only through products that do not depend on the cotangents:
    # Q_ab [beta_b, beta_b P_b] and Q_ab^T [beta_a, beta_a P_a] for a != b; for a == b the row
    # sums of G and G P_a (with the latent term) or Q_aa diag(beta_a) P_a (without). They are
    # computed here, pair by pair while Q_ab is in cache, so no n x n array outlives this call:
    # Q is a scratch array, the same memory at every step of a roll-out.
    od_l, dg_l = off_pairs.tolist(), diag_pairs.tolist()
    ao, bo = pa[off_pairs], pb[off_pairs]
    Za = np.concatenate([beta[:, ao].T[:, :, None], beta[:, ao].T[:, :, None] * P[ao]], axis=2)
    Zb = np.concatenate([beta[:, bo].T[:, :, None], beta[:, bo].T[:, :, None] * P[bo]], axis=2)
    QZb = np.empty((len(od_l), n, D + 1))
    QtZa = np.empty((len(od_l), n, D + 1))
    Gr = np.empty((len(dg_l), n))                     # row sums of G = biK * Q_aa
    GP = np.empty((len(dg_l), n, D))                  # G P_a, or Q_aa diag(beta_a) P_a
    Qb = np.empty((npair, n))                         # Q_ab beta_b
    Gsum = np.empty(npair)
    Q = _PAIR_BUFFERS.take((npair, n, n))             # scratch: given back below

    def fill(sl):                                     # the n x n work of a slice of pairs
        np.matmul(Aaug[sl], Bt[sl], out=Q[sl])
        np.exp(Q[sl], out=Q[sl])
        np.einsum("pij,jp->pi", Q[sl], beta[:, pb[sl]], out=Qb[sl])
        for p in range(sl.start, sl.stop):
            a = pal[p]
            if a != pbl[p]:
                j = pos[p]
                np.matmul(Q[p], Zb[j], out=QZb[j])
                np.matmul(Q[p].T, Za[j], out=QtZa[j])
            elif iK is not None:
                j = pos[p]
                np.multiply(biK[a], Q[p], out=Q[p])
                Gsum[p] = Q[p].sum()
                Gr[j] = Q[p].sum(axis=1)
                GP[j] = Q[p] @ P[a]
            else:
                GP[pos[p]] = Q[p] @ (beta[:, a][:, None] * P[a])

    try:
        _over_pairs(fill, npair, n)
    finally:
        _PAIR_BUFFERS.give(Q)                         # the vjp below does not use Q
    raw = np.einsum("ip,pi->p", beta[:, pa], Qb)
    if iK is not None:
        for p in diag_pairs.tolist():
            raw[p] = Gsum[p] + sf2[pal[p]]
    S = np.empty((E, E))
    S[pa, pb] = raw
    S[pb, pa] = raw
    S = S - np.outer(M, M)
    S = 0.5 * (S + S.T)

    def vjp(M_bar=None, S_bar=None, V_bar=None) -> GPMomentGrads:
        M_bar = np.zeros(E) if M_bar is None else np.asarray(M_bar, dtype=float).copy()
        S_bar = np.zeros((E, E)) if S_bar is None else np.asarray(S_bar, dtype=float)
        V_bar = np.zeros((D, E)) if V_bar is None else np.asarray(V_bar, dtype=float)
        g_zeta = np.zeros((n, D))
        g_beta = np.zeros((n, E))
        g_iL = np.zeros((D, E))                       # cotangent of Lambda^-1 (diag)
        g_ell2 = np.zeros((D, E))                     # cotangent of Lambda (diag)
        g_logsf2 = np.zeros(E)
        g_s = np.zeros((D, D))

        # S = raw - M M^T: M_bar += -(S_bar + S_bar^T) M
        M_bar -= (S_bar + S_bar.T) @ M
        # ---- covariance pairs ----
        # raw_p = beta_a^T Q beta_b [+ sf2 - tr(iK Q)], so Q_bar = w beta_a beta_b^T [- w iK] and
        # L_bar = Q_bar * Q. The first part is diag(beta_a) Q diag(beta_b) * w: every product with
        # it is w times a product with Q, computed in the forward pass (QZb, QtZa, Gr, GP).
        wgt = np.where(pa == pb, S_bar[pa, pb], S_bar[pa, pb] + S_bar[pb, pa])
        ra = np.empty((npair, n))                     # row sums of L_bar
        rb = np.empty((npair, n))                     # column sums of L_bar
        LPb = np.empty((npair, n, D))                 # L_bar P_b
        LtPa = np.empty((npair, n, D))                # L_bar^T P_a
        od = off_pairs
        if od_l:
            wa = wgt[od][:, None] * beta[:, ao].T
            wb = wgt[od][:, None] * beta[:, bo].T
            ra[od] = wa * QZb[:, :, 0]
            rb[od] = wb * QtZa[:, :, 0]
            LPb[od] = wa[:, :, None] * QZb[:, :, 1:]
            LtPa[od] = wb[:, :, None] * QtZa[:, :, 1:]
            np.add.at(g_beta.T, ao, wgt[od][:, None] * QZb[:, :, 0])
            np.add.at(g_beta.T, bo, wgt[od][:, None] * QtZa[:, :, 0])
        for j, p in enumerate(dg_l):                  # Q_aa (and L_bar) are symmetric
            a = pal[p]
            wp = wgt[p]
            g_beta[:, a] += 2.0 * wp * Qb[p]           # d(beta^T Q beta) = 2 Q beta
            if iK is not None:                        # G = (beta beta^T - iK) * Q_aa
                ra[p] = wp * Gr[j]
                LPb[p] = wp * GP[j]
                g_logsf2[a] += wp * sf2[a]
            else:
                ra[p] = wp * beta[:, a] * Qb[p]
                LPb[p] = wp * beta[:, a][:, None] * GP[j]
            rb[p] = ra[p]
            LtPa[p] = LPb[p]
        g_logdetR = -0.5 * ra.sum(axis=1)             # (npair,)
        g_Pa = LPb @ T                                # bilinear term (P_a T) P_b^T
        g_Pb = LtPa @ T
        g_T = np.matmul(np.swapaxes(Pa, 1, 2), LPb)
        # ga = kq_a + P_a T P_a^T / 2 ; gb likewise
        g_Pa += ra[:, :, None] * PT
        g_Pb += rb[:, :, None] * (Pb @ T)
        g_T += 0.5 * (np.matmul(np.swapaxes(Pa * ra[:, :, None], 1, 2), Pa)
                      + np.matmul(np.swapaxes(Pb * rb[:, :, None], 1, 2), Pb))
        # kq_a = log sf2_a - zeta^T Lambda_a^-1 zeta / 2 ;  P_a = zeta Lambda_a^-1
        # The terms of all pairs at once; they are added one pair after another (a then b), so
        # that every sum has the same order as a loop over the pairs.
        z2 = zeta**2
        rs = (ra.sum(axis=1), rb.sum(axis=1))
        dz = (-(ra[:, :, None] * Pa) + g_Pa * iL.T[pa][:, None, :],
              -(rb[:, :, None] * Pb) + g_Pb * iL.T[pb][:, None, :])
        di = (-0.5 * (ra[:, None, :] @ z2)[:, 0] + np.einsum("pnd,nd->pd", g_Pa, zeta),
              -0.5 * (rb[:, None, :] @ z2)[:, 0] + np.einsum("pnd,nd->pd", g_Pb, zeta))
        for p in range(npair):
            for k, c in ((0, pal[p]), (1, pbl[p])):
                g_logsf2[c] += rs[k][p]
                g_zeta += dz[k][p]
                g_iL[:, c] += di[k][p]
        # T = (s Sigma + I)^-1 s :  dT = N ds N^T - T dSigma T,  N = (I + s Sigma)^-1
        Nt = np.swapaxes(Rinv, 1, 2)
        g_s += np.sum(Nt @ g_T @ Rinv, axis=0)
        g_Sig = -np.einsum("pii->pi", T @ g_T @ T)
        # log|R|: d = tr(R^-1 (ds Sigma + s dSigma))
        g_s += np.sum(g_logdetR[:, None, None] * (Nt * Sig[:, None, :]), axis=0)
        g_Sig = g_Sig + g_logdetR[:, None] * np.einsum("pii->pi", T)
        np.add.at(g_iL.T, pa, g_Sig)
        np.add.at(g_iL.T, pb, g_Sig)
        # ---- mean and V (all outputs at once; sums over the outputs in the order a = 0..E-1) ----
        Vt = V_bar.T                                  # (E, D)
        AVb = (A @ Vt[:, :, None])[:, :, 0]           # (E, D): A_a V_bar_a
        wbar = M_bar[:, None] + (zeta[None] @ AVb[:, :, None])[:, :, 0]   # (E, n)
        wT = w.T                                      # (E, n)
        dz_w = wT[:, :, None] * AVb[:, None, :]       # outer(w_a, A_a V_bar_a)
        g_A = Vt[:, :, None] * (wT[:, None, :] @ zeta)   # outer(V_bar_a, zeta^T w_a)
        g_beta += (wbar * q.T).T
        rho = wbar * wT                               # qbar * q
        rsum = rho.sum(axis=1)
        dz_r = -rho[:, :, None] * zA
        g_A += -0.5 * np.swapaxes(zeta[None] * rho[:, :, None], 1, 2) @ zeta
        # log c = log sf2 - (log|Lambda + s| - log|Lambda|)/2
        g_logsf2 += rsum
        g_B = -0.5 * rsum[:, None, None] * A          # d log|B| / dB = B^-1 = A
        g_ell2 += (0.5 * rsum[:, None] / ell2.T).T
        # A = B^-1: dA = -A dB A
        g_B += -A @ g_A @ A
        g_ell2 += np.einsum("aii->ia", g_B)
        for a in range(E):
            g_zeta += dz_w[a]
            g_zeta += dz_r[a]
            g_s += g_B[a]
        # Lambda^-1 -> Lambda: d(1/L) = -dL / L^2;  Lambda = exp(2 log l)
        g_ell2 += -g_iL * iL**2
        g_log_l = 2.0 * ell2 * g_ell2
        return GPMomentGrads(X=g_zeta, beta=g_beta, log_l=g_log_l, log_sf2=g_logsf2,
                             m=-g_zeta.sum(axis=0), s=sym(g_s))

    return M, S, V, vjp


def gp_moments_sets(Xs, betas, log_l, log_sf2, m, s, iKs):
    """:func:`gp_moments` for outputs with their *own* training sets (a list per output).

    ``Xs[a] (n_a, D)``, ``betas[a] (n_a,)``, ``iKs[a] (n_a, n_a)`` or ``None`` (no latent-variance
    term for that output). The cross matrices ``Q_ab`` are ``n_a x n_b``; nothing is padded. Used
    by the forward-transfer GP, whose outputs sum a simulator expansion and a residual expansion
    on different data. Returns ``(M, S, V, vjp)``; ``vjp -> (m_bar, s_bar)``.
    """
    m, s = check_gaussian(m, s, "GP input", psd=False)
    E = len(Xs)
    D = len(m)
    ell2 = np.exp(2.0 * log_l)
    iL = 1.0 / ell2
    sf2 = np.exp(log_sf2)
    eye = np.eye(D)
    zetas = [X - m for X in Xs]
    # mean and V, per output (as gp_moments)
    A, q, zA = [], [], []
    M = np.empty(E)
    V = np.empty((D, E))
    for a in range(E):
        B = s + np.diag(ell2[:, a])
        Aa = np.linalg.inv(B)
        Aa = 0.5 * (Aa + Aa.T)
        logc = log_sf2[a] - 0.5 * (np.linalg.slogdet(B)[1] - np.sum(np.log(ell2[:, a])))
        za = zetas[a] @ Aa
        qa = np.exp(logc - 0.5 * np.einsum("nd,nd->n", za, zetas[a]))
        A.append(Aa)
        q.append(qa)
        zA.append(za)
        M[a] = betas[a] @ qa
        V[:, a] = za.T @ (betas[a] * qa)
    P = [zetas[a] * iL[:, a] for a in range(E)]
    kq = [log_sf2[a] - 0.5 * np.einsum("nd,nd->n", P[a], zetas[a]) for a in range(E)]
    S = np.empty((E, E))
    pairs = []
    for a in range(E):
        for b in range(a + 1):
            Sig = iL[:, a] + iL[:, b]
            R = s * Sig[None, :] + eye
            Rinv = np.linalg.inv(R)
            T = Rinv @ s
            T = 0.5 * (T + T.T)
            logdetR = np.linalg.slogdet(R)[1]
            PT, PbT = P[a] @ T, P[b] @ T
            ga = kq[a] + 0.5 * np.einsum("nd,nd->n", PT, P[a]) - 0.5 * logdetR
            gb = kq[b] + 0.5 * np.einsum("nd,nd->n", PbT, P[b])
            Q = np.exp(ga[:, None] + gb[None, :] + PT @ P[b].T)
            val = betas[a] @ (Q @ betas[b])
            if a == b and iKs[a] is not None:
                val += sf2[a] - np.einsum("ij,ij->", iKs[a], Q)
            S[a, b] = S[b, a] = val
            pairs.append((a, b, Sig, Rinv, T, PT, PbT, Q))
    S = S - np.outer(M, M)
    S = 0.5 * (S + S.T)

    def vjp(M_bar, S_bar, V_bar):
        M_bar = np.asarray(M_bar, dtype=float) - (S_bar + S_bar.T) @ M
        g_zeta = [np.zeros_like(z) for z in zetas]
        g_s = np.zeros((D, D))
        for (a, b, Sig, Rinv, T, PT, PbT, Q) in pairs:
            w = S_bar[a, a] if a == b else S_bar[a, b] + S_bar[b, a]
            if w == 0.0:
                continue
            # L_bar = w diag(beta_a) Q diag(beta_b) [- w iK * Q]  (see gp_moments)
            Zb = np.column_stack([betas[b], betas[b][:, None] * P[b]])
            Za = np.column_stack([betas[a], betas[a][:, None] * P[a]])
            QZb, QtZa = Q @ Zb, Q.T @ Za
            wa, wb = w * betas[a], w * betas[b]
            ra, rb = wa * QZb[:, 0], wb * QtZa[:, 0]
            LPb, LtPa = wa[:, None] * QZb[:, 1:], wb[:, None] * QtZa[:, 1:]
            if a == b and iKs[a] is not None:
                L2 = -w * (iKs[a] * Q)
                r2 = L2.sum(axis=1)
                ra, rb = ra + r2, rb + r2
                LPb, LtPa = LPb + L2 @ P[b], LtPa + L2.T @ P[a]
            g_Pa = LPb @ T + ra[:, None] * PT
            g_Pb = LtPa @ T + rb[:, None] * PbT
            g_T = P[a].T @ LPb + 0.5 * ((P[a] * ra[:, None]).T @ P[a] + (P[b] * rb[:, None]).T @ P[b])
            g_zeta[a] += -(ra[:, None] * P[a]) + g_Pa * iL[:, a]
            g_zeta[b] += -(rb[:, None] * P[b]) + g_Pb * iL[:, b]
            g_s += Rinv.T @ g_T @ Rinv - 0.5 * ra.sum() * (Rinv.T * Sig[None, :])
        for a in range(E):
            AVb = A[a] @ V_bar[:, a]
            w_a = betas[a] * q[a]
            wbar = M_bar[a] + zetas[a] @ AVb
            rho = wbar * w_a
            g_zeta[a] += np.outer(w_a, AVb) - rho[:, None] * zA[a]
            g_A = np.outer(V_bar[:, a], zetas[a].T @ w_a) - 0.5 * (zetas[a] * rho[:, None]).T @ zetas[a]
            g_s += -0.5 * rho.sum() * A[a] - A[a] @ g_A @ A[a]
        return -sum(g.sum(axis=0) for g in g_zeta), sym(g_s)

    return M, S, V, vjp
