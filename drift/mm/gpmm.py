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

import numpy as np

from drift.mm.checks import check_gaussian, sym


def threads() -> int:
    """Threads for the n x n work of the covariance pairs: env ``DRIFT_THREADS``, else the number
    of CPUs. Parallel learning runs and notebooks set ``DRIFT_THREADS=1`` in their worker
    processes. numpy's exp and matmul release the GIL, so the threads run in parallel."""
    env = os.environ.get("DRIFT_THREADS")
    if env:
        return max(1, int(env))
    return os.cpu_count() or 1


_POOL: ThreadPoolExecutor | None = None


def _over_pairs(work, npair: int, n: int, min_size: int = 40_000) -> None:
    """Run ``work(slice)`` over the pair axis, split across :func:`threads` threads when the
    problem is large enough to gain from it."""
    global _POOL
    k = min(threads(), npair)
    if k <= 1 or npair * n * n < min_size:
        work(slice(0, npair))
        return
    if _POOL is None or _POOL._max_workers < k:
        _POOL = ThreadPoolExecutor(max_workers=k)
    bounds = np.linspace(0, npair, k + 1).astype(int)
    list(_POOL.map(work, [slice(bounds[i], bounds[i + 1]) for i in range(k)]))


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
    A = np.empty((E, D, D))                           # (Lambda_a + s)^-1
    q = np.empty((n, E))
    logc = np.empty(E)
    zA = np.empty((E, n, D))                          # zeta A_a
    for a in range(E):
        B = s + np.diag(ell2[:, a])
        A[a] = np.linalg.inv(B)
        A[a] = 0.5 * (A[a] + A[a].T)
        _, logdetB = np.linalg.slogdet(B)
        # |s Lambda^-1 + I| = |Lambda + s| / |Lambda|
        logc[a] = log_sf2[a] - 0.5 * (logdetB - np.sum(np.log(ell2[:, a])))
        zA[a] = zeta @ A[a]
        q[:, a] = np.exp(logc[a] - 0.5 * np.einsum("nd,nd->n", zA[a], zeta))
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
    pa = [a for a in range(E) for b in range(a + 1)]
    pb = [b for a in range(E) for b in range(a + 1)]
    npair = len(pa)
    Sig = iL[:, pa].T + iL[:, pb].T                   # (npair, D) diag of Lambda_a^-1 + Lambda_b^-1
    R = s[None, :, :] * Sig[:, None, :] + eye         # s Sigma + I
    Rinv = np.linalg.inv(R)
    T = Rinv @ s
    T = 0.5 * (T + np.swapaxes(T, 1, 2))
    logdetR = np.linalg.slogdet(R)[1]
    PT = P[pa] @ T                                    # (npair, n, D)
    ga = kq[pa] + 0.5 * np.einsum("pnd,pnd->pn", PT, P[pa]) - 0.5 * logdetR[:, None]
    gb = kq[pb] + 0.5 * np.einsum("pnd,pnd->pn", P[pb] @ T, P[pb])
    ones = np.ones((npair, n, 1))
    Aaug = np.concatenate([PT, ga[:, :, None], ones], axis=2)
    Baug = np.concatenate([P[pb], ones, gb[:, :, None]], axis=2)
    Q = np.empty((npair, n, n))
    Bt = np.swapaxes(Baug, 1, 2)

    def fill(sl):                                     # the n x n work of a slice of pairs
        np.matmul(Aaug[sl], Bt[sl], out=Q[sl])
        np.exp(Q[sl], out=Q[sl])

    _over_pairs(fill, npair, n)
    Qb = np.einsum("pij,jp->pi", Q, beta[:, pb])      # Q_ab beta_b
    raw = np.einsum("ip,pi->p", beta[:, pa], Qb)
    diag_pairs = [p for p in range(npair) if pa[p] == pb[p]]
    off_pairs = [p for p in range(npair) if pa[p] != pb[p]]
    if iK is not None:
        # with the latent term, S_aa = sum((beta beta^T - iK) * Q) + sf2: keep G = biK * Q, the
        # only n x n quantity the backward sweep needs for a diagonal pair (L_bar = w G)
        if biK is None:
            biK = np.einsum("ia,ja->aij", beta, beta) - iK
        for p in diag_pairs:
            a = pa[p]
            np.multiply(biK[a], Q[p], out=Q[p])
            raw[p] = Q[p].sum() + sf2[a]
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
        # it is a product with Q, so no n x n temporary is formed except for the trace term.
        wgt = np.where(np.array(pa) == np.array(pb), S_bar[pa, pb], S_bar[pa, pb] + S_bar[pb, pa])
        Pa, Pb = P[pa], P[pb]
        ra = np.empty((npair, n))                     # row sums of L_bar
        rb = np.empty((npair, n))                     # column sums of L_bar
        LPb = np.empty((npair, n, D))                 # L_bar P_b
        LtPa = np.empty((npair, n, D))                # L_bar^T P_a
        od, dg = off_pairs, diag_pairs
        if od:
            Za = np.concatenate([beta[:, [pa[p] for p in od]].T[:, :, None],
                                 beta[:, [pa[p] for p in od]].T[:, :, None] * Pa[od]], axis=2)
            Zb = np.concatenate([beta[:, [pb[p] for p in od]].T[:, :, None],
                                 beta[:, [pb[p] for p in od]].T[:, :, None] * Pb[od]], axis=2)
            QZb = np.empty((len(od), n, D + 1))
            QtZa = np.empty((len(od), n, D + 1))
            Qo = Q[od]
            Qot = np.swapaxes(Qo, 1, 2)

            def products(sl):
                np.matmul(Qo[sl], Zb[sl], out=QZb[sl])
                np.matmul(Qot[sl], Za[sl], out=QtZa[sl])

            _over_pairs(products, len(od), n)
            wa = wgt[od][:, None] * beta[:, [pa[p] for p in od]].T
            wb = wgt[od][:, None] * beta[:, [pb[p] for p in od]].T
            ra[od] = wa * QZb[:, :, 0]
            rb[od] = wb * QtZa[:, :, 0]
            LPb[od] = wa[:, :, None] * QZb[:, :, 1:]
            LtPa[od] = wb[:, :, None] * QtZa[:, :, 1:]
            np.add.at(g_beta.T, [pa[p] for p in od], wgt[od][:, None] * QZb[:, :, 0])
            np.add.at(g_beta.T, [pb[p] for p in od], wgt[od][:, None] * QtZa[:, :, 0])
        for p in dg:                                  # Q_aa (and L_bar) are symmetric
            a = pa[p]
            wp = wgt[p]
            g_beta[:, a] += 2.0 * wp * Qb[p]           # d(beta^T Q beta) = 2 Q beta
            if iK is not None:
                G = Q[p]                              # (beta beta^T - iK) * Q_aa
                ra[p] = wp * G.sum(axis=1)
                LPb[p] = wp * (G @ P[a])
                g_logsf2[a] += wp * sf2[a]
            else:
                ra[p] = wp * beta[:, a] * Qb[p]
                LPb[p] = wp * beta[:, a][:, None] * (Q[p] @ (beta[:, a][:, None] * P[a]))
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
        z2 = zeta**2
        for p in range(npair):
            for c, rc, gPc, Pc in ((pa[p], ra[p], g_Pa[p], Pa[p]), (pb[p], rb[p], g_Pb[p], Pb[p])):
                g_logsf2[c] += rc.sum()
                g_zeta += -(rc[:, None] * Pc) + gPc * iL[:, c][None, :]
                g_iL[:, c] += -0.5 * (rc @ z2) + np.einsum("nd,nd->d", gPc, zeta)
        # T = (s Sigma + I)^-1 s :  dT = N ds N^T - T dSigma T,  N = (I + s Sigma)^-1
        Nt = np.swapaxes(Rinv, 1, 2)
        g_s += np.sum(Nt @ g_T @ Rinv, axis=0)
        g_Sig = -np.einsum("pii->pi", T @ g_T @ T)
        # log|R|: d = tr(R^-1 (ds Sigma + s dSigma))
        g_s += np.sum(g_logdetR[:, None, None] * (Nt * Sig[:, None, :]), axis=0)
        g_Sig = g_Sig + g_logdetR[:, None] * np.einsum("pii->pi", T)
        np.add.at(g_iL.T, pa, g_Sig)
        np.add.at(g_iL.T, pb, g_Sig)
        # ---- mean and V ----
        for a in range(E):
            Aa = A[a]
            AVb = Aa @ V_bar[:, a]                    # (D,)
            wbar = M_bar[a] + zeta @ AVb              # (n,)
            g_zeta += np.outer(w[:, a], AVb)
            g_A = np.outer(V_bar[:, a], zeta.T @ w[:, a])
            g_beta[:, a] += wbar * q[:, a]
            rho = wbar * w[:, a]                      # qbar * q
            rsum = rho.sum()
            g_zeta += -rho[:, None] * zA[a]
            g_A += -0.5 * (zeta * rho[:, None]).T @ zeta
            # log c = log sf2 - (log|Lambda + s| - log|Lambda|)/2
            g_logsf2[a] += rsum
            g_B = -0.5 * rsum * Aa                    # d log|B| / dB = B^-1 = A
            g_ell2[:, a] += 0.5 * rsum / ell2[:, a]
            # A = B^-1: dA = -A dB A
            g_B += -Aa @ g_A @ Aa
            g_s += g_B
            g_ell2[:, a] += np.diag(g_B)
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
