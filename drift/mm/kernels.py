"""Compiled inner loops of the moment matching (numba): the cross matrices ``Q_ab`` of
:mod:`drift.mm.gpmm`, entry by entry, fused with every product of them that the moments and the
backward sweep need, so that no ``n_a x n_b`` matrix is ever stored.

For one pair of outputs ``(a, b)`` and a row ``i`` of ``Q_ab``,
``log Q_ab,ij = ga_i + gb_j + (P_a T)_i . (P_b)_j`` (see :func:`drift.mm.gpmm.gp_moments`). The row
is built in a buffer of length ``n_b`` (in L1 cache), exponentiated by :func:`_exp_row`, then reduced
at once into the products:

* ``QZ[i, c] = sum_j Q_ij Z_b[j, c]`` (``Z_b = [beta_b, beta_b P_b]``: ``Q beta_b`` and ``Q diag(beta_b) P_b``);
* ``QtZaT[c, j] += Q_ij Z_a[i, c]`` (``Q^T Z_a``, off-diagonal pairs only);
* with the latent-variance term (``a == b``), ``G = (beta_a beta_a^T - iK_a) * Q_aa``: its row sums
  and ``G P_a``.

Why compiled. numpy's ``exp`` on float64 is glibc's scalar ``exp`` on AVX2 machines (≈ 5.7 ns an
entry measured here), and a roll-out of bench-car takes ≈ 16 M of them; the products then read
the stored ``Q`` again from memory, pair by pair. :func:`_exp_row` is a polynomial ``exp`` that the
compiler vectorises (measured max error ≤ 1 ulp against glibc on [−745, 709], 0 below ``-708``:
values under 1e-307 are flushed to zero, far below every sum they enter; inf above 709).

Summation order differs from the BLAS products these loops replace: results agree with the
numpy version of the same formulas to rounding (≈ 1e-15 relative), not bit for bit. Only the
sums over a row (:func:`_dot`, :func:`_sum`) may be reassociated (vectorised); everywhere else
the order is as written, so that the kernels compute the same bits whether compiled in this
process or loaded from the cache (``tests/test_mm_kernels.py``).
All loops release the GIL (``nogil``), so :func:`drift.mm.gpmm._over_pairs` can split pairs over
threads; each pair is still computed whole by one thread, in the same order, so the split
changes no result. Compiled code is cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# FMA contraction only, no reassociation: the range reduction of exp must not be reassociated,
# and a reassociated sum is vectorised as the compiler sees fit in each context (a function
# compiled on its own or inlined into a caller, freshly or loaded from the cache), which gave
# other last bits from one process to the next. Sums over a row are written with eight
# accumulators instead (_dot, _sum): a fixed order that the compiler vectorises as it is.
_EXACT = {"contract"}
_SUMS = _EXACT
_DOTS = {"contract", "reassoc", "nsz"}

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_X_MIN = -708.0
_X_MAX = 709.0
_BLOCK = 4                              # rows of Q per pass of pair_products
_SHIFT = 6755399441055744.0            # 1.5 * 2^52
_SHIFT_BITS = 0x4338000000000000        # its bits


@nb.njit(fastmath=_EXACT, cache=True, nogil=True)
def _exp_row(e, kb, n):
    """``e[:n] = exp(e[:n])`` in place; ``kb`` an int64 scratch array of length ``>= 2 n``.

    ``x = k ln 2 + r`` with ``k = round(x / ln 2)`` (Cody-Waite, two-part ln 2), ``exp(r)`` by its
    Taylor polynomial of degree 13 (``|r| <= ln 2 / 2``: truncation error < 2e-17), and ``2^k``
    built from its exponent bits. ``k`` is rounded by adding ``1.5 * 2^52`` (its low bits are then
    ``k``), since AVX2 has no vector conversion of float64 to int64. Three loops, each of which
    the compiler vectorises; the row is short (one row of ``Q``), so all of it stays in L1."""
    kf = kb.view(np.float64)
    for j in range(n):                       # 1. k (as the bits of t) and the polynomial
        x = e[j]
        xc = min(max(x, _X_MIN), _X_MAX)
        t = xc * _LOG2E + _SHIFT
        k = t - _SHIFT
        r = (xc - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        kf[j] = t
        kf[n + j] = p
    for j in range(n):                       # 2. the bits of 2^k
        kb[j] = (kb[j] - _SHIFT_BITS + 1023) << 52
    for j in range(n):                       # 3. exp(x) = 2^k exp(r); the ends of the range
        x = e[j]
        v = kf[n + j] * kf[j] + (x - x)      # (x - x): NaN stays NaN, 0 otherwise
        v = np.inf if x > _X_MAX else v
        e[j] = 0.0 if x < _X_MIN else v


def vexp(x):
    """``exp`` of an array with :func:`_exp_row` (a new array; for tests and benchmarks)."""
    x = np.ascontiguousarray(x, dtype=float)
    out = x.ravel().copy()
    _exp_flat(out)
    return out.reshape(x.shape)


@nb.njit(fastmath=_EXACT, cache=True, nogil=True)
def _exp_flat(out):
    """``exp`` in place, in rows of 256 (as the kernels use it: each row in L1 cache)."""
    kb = np.empty(512, np.int64)
    for i in range(0, out.shape[0], 256):
        row = out[i:i + 256]
        _exp_row(row, kb, row.shape[0])


@nb.njit(fastmath=_DOTS, cache=True, nogil=True)
def _dot(x, y, n):
    """``sum(x[:n] * y[:n])``, vectorised (see ``_DOTS``)."""
    s = 0.0
    for j in range(n):
        s += x[j] * y[j]
    return s


@nb.njit(fastmath=_DOTS, cache=True, nogil=True)
def _sum(x, n):
    """``sum(x[:n])``, vectorised (see ``_DOTS``)."""
    s = 0.0
    for j in range(n):
        s += x[j]
    return s


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def _row(e, kb, PT, ga, PbT, gb, i, n):
    """``e[j] = Q_ij`` for row ``i`` and ``j < n``: ``exp(ga_i + gb_j + PT[i] . PbT[:, j])``."""
    g = ga[i]
    for j in range(n):
        e[j] = g + gb[j]
    for d in range(PT.shape[1]):
        c = PT[i, d]
        for j in range(n):
            e[j] += c * PbT[d, j]
    _exp_row(e, kb, n)


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def pair_products(PT, ga, PbT, gb, ZbT, Za, QZ, QtZaT, transpose):
    """One pair without the latent term: ``QZ = Q Z_b`` ``(n_a, C)`` and, when ``transpose``,
    ``QtZaT = (Q^T Z_a)^T`` ``(C, n_b)``.

    ``PT (n_a, D)`` = ``P_a T``, ``ga (n_a,)``, ``PbT (D, n_b)`` = ``P_b^T``, ``gb (n_b,)``,
    ``ZbT (C, n_b)``, ``Za (n_a, C)`` (unused unless ``transpose``). Rows are taken four at a
    time, so that each pass over ``QtZaT`` adds four rows of ``Q``."""
    na = PT.shape[0]
    n = gb.shape[0]
    C = ZbT.shape[0]
    e = np.empty((_BLOCK, n))
    kb = np.empty(2 * n, np.int64)
    if transpose:
        QtZaT[:, :] = 0.0
    for i0 in range(0, na, _BLOCK):
        nr = min(_BLOCK, na - i0)
        for r in range(nr):
            row = e[r]
            _row(row, kb, PT, ga, PbT, gb, i0 + r, n)
            for c in range(C):
                QZ[i0 + r, c] = _dot(row, ZbT[c], n)
        if not transpose:
            continue
        if nr == _BLOCK:
            e0, e1, e2, e3 = e[0], e[1], e[2], e[3]
            for c in range(C):
                z0, z1, z2, z3 = Za[i0, c], Za[i0 + 1, c], Za[i0 + 2, c], Za[i0 + 3, c]
                acc = QtZaT[c]
                for j in range(n):
                    acc[j] += (e0[j] * z0 + e1[j] * z1) + (e2[j] * z2 + e3[j] * z3)
        else:
            for r in range(nr):
                row = e[r]
                for c in range(C):
                    z = Za[i0 + r, c]
                    acc = QtZaT[c]
                    for j in range(n):
                        acc[j] += row[j] * z


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def pair_latent(PT, ga, PaT, gb, beta, biK, Qb, Gr, GP):
    """One diagonal pair ``(a, a)`` with the latent term: ``Qb = Q beta_a``, ``Gr`` the row sums
    of ``G = biK_a * Q`` and ``GP = G P_a`` ``(n, D)``; returns ``sum(G)``.

    ``biK (n, n)`` = ``beta_a beta_a^T - iK_a`` (symmetric), ``PaT (D, n)`` = ``P_a^T``. ``Q_aa``
    is symmetric, so only its lower triangle is computed: row ``i``'s entries ``j < i`` are added
    to row ``i`` (a dot product) and to the rows ``j`` (accumulated as columns, ``acc``)."""
    n = gb.shape[0]
    D = PaT.shape[0]
    e = np.empty(n)
    kb = np.empty(2 * n, np.int64)
    acc = np.zeros((D + 2, n))                # the rows j < i: Q beta, sum G, G P (transposed)
    for i in range(n):
        _row(e, kb, PT, ga, PaT, gb, i, i + 1)
        bi = beta[i]
        qii = e[i]
        Qb[i] = _dot(e, beta, i) + qii * bi
        col = acc[0]
        for j in range(i):
            col[j] += e[j] * bi
        Ki = biK[i]
        for j in range(i + 1):
            e[j] *= Ki[j]
        gii = e[i]
        Gr[i] = _sum(e, i) + gii
        col = acc[1]
        for j in range(i):
            col[j] += e[j]
        for d in range(D):
            pid = PaT[d, i]
            prow = PaT[d]
            GP[i, d] = _dot(e, prow, i) + gii * pid
            col = acc[2 + d]
            for j in range(i):
                col[j] += e[j] * pid
    total = 0.0
    for i in range(n):
        Qb[i] += acc[0, i]
        Gr[i] += acc[1, i]
        total += Gr[i]
        for d in range(D):
            GP[i, d] += acc[2 + d, i]
    return total


@nb.njit(cache=True, nogil=True)
def _mat(a, b):
    """``a @ b`` for the small matrices of one step (loops: no BLAS call for D x D)."""
    n, k = a.shape
    m = b.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for j in range(k):
            aij = a[i, j]
            for l in range(m):
                out[i, l] += aij * b[j, l]
    return out


@nb.njit(cache=True, nogil=True)
def _sandwich(a, g, b):
    """``a^T g b`` for small square matrices."""
    return _mat(_mat(a.T.copy(), g), b)


@nb.njit(cache=True, nogil=True)
def _spd_inv_logdet(B):
    """``(inv(B), log|B|)`` of a small symmetric positive definite matrix by its Cholesky factor;
    a general inverse and determinant (LAPACK) when the factorisation fails (``B`` not positive
    definite to rounding)."""
    D = B.shape[0]
    L = np.zeros((D, D))
    for j in range(D):
        d = B[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return np.linalg.inv(B), np.linalg.slogdet(B)[1]
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, D):
            v = B[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    logdet = 0.0
    Li = np.zeros((D, D))                   # L^-1, lower triangular
    for j in range(D):
        logdet += 2.0 * np.log(L[j, j])
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, D):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * Li[k, j]
            Li[i, j] = v / L[i, i]
    inv = np.zeros((D, D))                  # L^-T L^-1
    for i in range(D):
        for j in range(i + 1):
            v = 0.0
            for k in range(i, D):
                v += Li[k, i] * Li[k, j]
            inv[i, j] = v
            inv[j, i] = v
    return inv, logdet


# ---- the moments, whole (see drift.mm.gpmm for the formulas) --------------------------------
# Every output a has its own training set, rows off[a] .. off[a+1] of the stacked arrays (a GP
# with one training set for all outputs, gp_moments, stacks it E times). Per-pair arrays are
# stacked likewise: pair p owns rows oa[p] .. oa[p] + n_a of the arrays with the rows of a
# (PT, ga, QZ, Gr, GP) and rows ob[p] .. ob[p] + n_b of those with the rows of b (PTb, gb, QtZaT).
# Transposed blocks ((D, n_a) and (D+1, n_a)) are stored flat, block a at D * off[a].


@nb.njit(cache=True, nogil=True)
def _offsets(N, D, E, npair, na, nb_):
    """Where each array of one evaluation lies in its workspace (see :func:`_views`)."""
    C = D + 1
    sizes = (N * D, E * D * D, N * D, N, N * D, D * N, N * C, C * N, N, npair * D, npair * D * D,
             npair * D * D, na * D, nb_ * D, na, nb_, na * C, C * nb_, na, na * D, npair)
    o = np.zeros(len(sizes) + 1, np.int64)
    for k in range(len(sizes)):
        o[k + 1] = o[k] + sizes[k]
    return o


@nb.njit(cache=True, nogil=True)
def _views(W, N, D, E, npair, na, nb_):
    """The arrays of one evaluation as views of its workspace ``W`` (one allocation, and one
    array handed back to Python instead of twenty: returning an array from compiled code costs
    about a microsecond): ``zeta, A, zA, q, P, PtT, Z, ZT, kq, Sig, Rinv, T, PT, PTb, ga, gb, QZ,
    QtZaT, Gr, GP, Gsum``; ``na`` / ``nb_`` are the rows of the per-pair arrays of the a / b
    sides of all pairs."""
    C = D + 1
    o = _offsets(N, D, E, npair, na, nb_)
    return (W[o[0]:o[1]].reshape((N, D)), W[o[1]:o[2]].reshape((E, D, D)),
            W[o[2]:o[3]].reshape((N, D)), W[o[3]:o[4]], W[o[4]:o[5]].reshape((N, D)),
            W[o[5]:o[6]], W[o[6]:o[7]].reshape((N, C)), W[o[7]:o[8]], W[o[8]:o[9]],
            W[o[9]:o[10]].reshape((npair, D)), W[o[10]:o[11]].reshape((npair, D, D)),
            W[o[11]:o[12]].reshape((npair, D, D)), W[o[12]:o[13]].reshape((na, D)),
            W[o[13]:o[14]].reshape((nb_, D)), W[o[14]:o[15]], W[o[15]:o[16]],
            W[o[16]:o[17]].reshape((na, C)), W[o[17]:o[18]], W[o[18]:o[19]],
            W[o[19]:o[20]].reshape((na, D)), W[o[20]:o[21]])


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def sets_prepare(X, beta, off, log_l, log_sf2, m, s, pa, pb, oa, ob):
    """Everything but the n_a x n_b pair work: ``M``, ``V`` and the factors of ``log Q_ab``.

    ``X (N, D)``, ``beta (N,)`` stacked; returns ``(zeta, A, zA, q, M, V, P, PtT, Z, ZT, Sig,
    Rinv, T, PT, PTb, ga, gb)``: ``A (E, D, D) = (Lambda_a + s)^-1``, ``zA = zeta A_a``,
    ``q (N,)``, ``P (N, D) = zeta Lambda_a^-1`` (``PtT`` its blocks transposed, flat),
    ``Z (N, D+1) = [beta, beta P]`` (``ZT`` transposed blocks, flat), per pair ``Sig (npair, D)``
    the diagonal of ``Lambda_a^-1 + Lambda_b^-1``, ``Rinv``, ``T = R^-1 s`` (symmetrised),
    ``PT = P_a T``, ``PTb = P_b T``, ``ga``, ``gb`` (the row and column terms of ``log Q_ab``;
    ``-log|R|/2`` is in ``ga``)."""
    N, D = X.shape
    E = off.shape[0] - 1
    npair = pa.shape[0]
    C = D + 1
    ell2 = np.exp(2.0 * log_l)
    W = np.zeros(_offsets(N, D, E, npair, oa[npair], ob[npair])[-1])
    (zeta, A, zA, q, P, PtT, Z, ZT, kq, Sig, Rinv, T, PT, PTb, ga, gb, QZ, QtZaT, Gr, GP,
     Gsum) = _views(W, N, D, E, npair, oa[npair], ob[npair])
    M = np.zeros(E)
    V = np.zeros((D, E))
    for a in range(E):
        B = s.copy()
        logdetL = 0.0
        for d in range(D):
            B[d, d] += ell2[d, a]
            logdetL += 2.0 * log_l[d, a]
        Ainv, logdetB = _spd_inv_logdet(B)
        Aa = 0.5 * (Ainv + Ainv.T)
        A[a] = Aa
        logc = log_sf2[a] - 0.5 * (logdetB - logdetL)
        o0, na = off[a], off[a + 1] - off[a]
        PtTa = PtT[D * o0:D * (o0 + na)].reshape((D, na))
        ZTa = ZT[C * o0:C * (o0 + na)].reshape((C, na))
        for r in range(na):
            i = o0 + r
            for d in range(D):
                zeta[i, d] = X[i, d] - m[d]
            quad = 0.0
            kk = 0.0
            for d in range(D):
                v = 0.0
                for k in range(D):
                    v += zeta[i, k] * Aa[k, d]
                zA[i, d] = v
                quad += v * zeta[i, d]
                pv = zeta[i, d] / ell2[d, a]
                P[i, d] = pv
                PtTa[d, r] = pv
                Z[i, d + 1] = beta[i] * pv
                ZTa[d + 1, r] = beta[i] * pv
                kk += pv * zeta[i, d]
            Z[i, 0] = beta[i]
            ZTa[0, r] = beta[i]
            kq[i] = log_sf2[a] - 0.5 * kk
            qi = np.exp(logc - 0.5 * quad)
            q[i] = qi
            wi = beta[i] * qi
            M[a] += wi
            for d in range(D):
                V[d, a] += zA[i, d] * wi
    eye = np.eye(D)
    for p in range(npair):
        a, b = pa[p], pb[p]
        for d in range(D):
            Sig[p, d] = 1.0 / ell2[d, a] + 1.0 / ell2[d, b]
        # R = I + s Sigma = Sh^-1 C Sh with C = I + Sh s Sh (symmetric), Sh = Sigma^(1/2):
        # R^-1 = Sh^-1 C^-1 Sh and |R| = |C|
        Cm = eye.copy()
        for i in range(D):
            for k in range(D):
                Cm[i, k] += np.sqrt(Sig[p, i]) * s[i, k] * np.sqrt(Sig[p, k])
        Ci, logdetR = _spd_inv_logdet(Cm)
        Ri = np.empty((D, D))
        for i in range(D):
            for k in range(D):
                Ri[i, k] = Ci[i, k] * np.sqrt(Sig[p, k]) / np.sqrt(Sig[p, i])
        Rinv[p] = Ri
        Tp = _mat(Ri, s)
        Tp = 0.5 * (Tp + Tp.T)
        T[p] = Tp
        half_logdetR = 0.5 * logdetR
        for side in range(2):
            c = a if side == 0 else b
            o0, nc = off[c], off[c + 1] - off[c]
            base = oa[p] if side == 0 else ob[p]
            for r in range(nc):
                i = o0 + r
                qq = 0.0
                for d in range(D):
                    v = 0.0
                    for k in range(D):
                        v += P[i, k] * Tp[k, d]
                    qq += v * P[i, d]
                    if side == 0:
                        PT[base + r, d] = v
                    else:
                        PTb[base + r, d] = v
                if side == 0:
                    ga[base + r] = kq[i] + 0.5 * qq - half_logdetR
                else:
                    gb[base + r] = kq[i] + 0.5 * qq
    return M, V, W


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def sets_pairs(p0, p1, W, D, off, pa, pb, oa, ob, beta, biK, boff):
    """The n_a x n_b work of pairs ``p0 .. p1 - 1``: ``QZ`` rows of pair p = ``Q_ab Z_b``;
    off-diagonal pairs also ``QtZaT`` (flat, block ``(D+1, n_b)`` at ``(D+1) ob[p]``) =
    ``(Q_ab^T Z_a)^T``; diagonal pairs of an output with the latent term (``boff[a] >= 0``: its
    ``biK_a = beta_a beta_a^T - iK_a`` flat at ``biK[boff[a]:]``) ``Gr``, ``GP`` and ``Gsum[p]``
    of ``G = biK_a * Q_aa``, and then ``QZ[:, 0]`` is ``Q beta_a``. ``W``: the workspace of
    :func:`sets_prepare` (inputs and outputs are its views)."""
    E, npair = off.shape[0] - 1, pa.shape[0]
    (_, _, _, _, _, PtT, Z, ZT, _, _, _, _, PT, _, ga, gb, QZ, QtZaT, Gr, GP,
     Gsum) = _views(W, off[E], D, E, npair, oa[npair], ob[npair])
    C = D + 1
    for p in range(p0, p1):
        a, b = pa[p], pb[p]
        na, nb_ = off[a + 1] - off[a], off[b + 1] - off[b]
        ra = slice(oa[p], oa[p] + na)
        PtTb = PtT[D * off[b]:D * off[b + 1]].reshape((D, nb_))
        ZTb = ZT[C * off[b]:C * off[b + 1]].reshape((C, nb_))
        Za = Z[off[a]:off[a + 1]]
        QtT = QtZaT[C * ob[p]:C * (ob[p] + nb_)].reshape((C, nb_))
        if a != b:
            pair_products(PT[ra], ga[ra], PtTb, gb[ob[p]:ob[p] + nb_], ZTb, Za, QZ[ra], QtT, True)
        elif boff[a] >= 0:
            biKa = biK[boff[a]:boff[a] + na * na].reshape((na, na))
            Gsum[p] = pair_latent(PT[ra], ga[ra], PtTb, gb[ob[p]:ob[p] + nb_], beta[off[a]:off[a + 1]],
                                  biKa, QZ[ra, 0], Gr[ra], GP[ra])
        else:
            pair_products(PT[ra], ga[ra], PtTb, gb[ob[p]:ob[p] + nb_], ZTb, Za, QZ[ra], QtT, False)


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def sets_covariance(W, D, beta, off, pa, pb, oa, ob, boff, log_sf2, M):
    """``S_ab = beta_a^T Q_ab beta_b - M_a M_b``; on the diagonal of an output with the latent
    term ``sum(G) + sf2_a - M_a^2`` (``G = (beta beta^T - iK) * Q_aa``). Symmetric."""
    E, npair = M.shape[0], pa.shape[0]
    views = _views(W, off[E], D, E, npair, oa[npair], ob[npair])
    QZ, Gsum = views[16], views[20]
    S = np.empty((E, E))
    for p in range(pa.shape[0]):
        a, b = pa[p], pb[p]
        if a == b and boff[a] >= 0:
            v = Gsum[p] + np.exp(log_sf2[a])
        else:
            v = 0.0
            for i in range(off[a + 1] - off[a]):
                v += beta[off[a] + i] * QZ[oa[p] + i, 0]
        S[a, b] = v - M[a] * M[b]
        S[b, a] = S[a, b]
    return S


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def _side_backward(r, L, PTs, base, o0, nrows, c, Tp, zeta, P, iL, g_zeta, g_iL, gT, cross):
    """One side (the rows of output ``c``) of a pair's backward sweep: with ``r`` the row (or
    column) sums of ``L_bar`` and ``L = L_bar P_b`` (or ``L_bar^T P_a``), the cotangents of
    ``P_c`` (``g_P = L T + r * P_c T``) into ``zeta`` and ``Lambda_c^-1``, and of ``T`` into
    ``gT`` (``P_a^T L_bar P_b`` only once, from the side with ``cross``). Returns ``sum(r)``."""
    total = 0.0
    D = PTs.shape[1]
    for i in range(nrows):
        total += r[i]
        for d in range(D):
            g = r[i] * PTs[base + i, d]
            for k in range(D):
                g += L[i, k] * Tp[k, d]
            z = zeta[o0 + i, d]
            pv = P[o0 + i, d]
            g_zeta[o0 + i, d] += -r[i] * pv + g * iL[d, c]
            g_iL[d, c] += -0.5 * r[i] * z * z + g * z
            for k in range(D):
                gT[d, k] += pv * ((L[i, k] if cross else 0.0) + 0.5 * r[i] * P[o0 + i, k])
    return total


@nb.njit(fastmath=_SUMS, cache=True, nogil=True)
def sets_backward(M_bar, S_bar, V_bar, W, D, beta, off, log_l, log_sf2, pa, pb, oa, ob, boff, M):
    """The vjp of the moments (the derivation is in :func:`drift.mm.gpmm.gp_moments`' comments):
    ``(g_X (N, D), g_beta (N,), g_log_l, g_log_sf2, g_m, g_s)``, ``g_s`` not yet symmetrised.
    ``W``: the workspace of :func:`sets_prepare` after :func:`sets_pairs`."""
    E = off.shape[0] - 1
    N = off[E]
    npair = pa.shape[0]
    (zeta, A, zA, q, P, _, _, _, _, Sig, Rinv, T, PT, PTb, _, _, QZ, QtZaT, Gr, GP,
     _) = _views(W, N, D, E, npair, oa[npair], ob[npair])
    C = D + 1
    ell2 = np.exp(2.0 * log_l)
    iL = 1.0 / ell2
    sf2 = np.exp(log_sf2)
    Mb = M_bar - (S_bar + S_bar.T) @ M                # S = raw - M M^T
    g_zeta = np.zeros((N, D))
    g_beta = np.zeros(N)
    g_iL = np.zeros((D, E))
    g_ell2 = np.zeros((D, E))
    g_logsf2 = np.zeros(E)
    g_s = np.zeros((D, D))
    nmax = 0
    for a in range(E):
        nmax = max(nmax, off[a + 1] - off[a])
    ra = np.empty(nmax)
    rb = np.empty(nmax)
    LPb = np.empty((nmax, D))
    LtPa = np.empty((nmax, D))
    gT = np.empty((D, D))
    # ---- covariance pairs: L_bar = Q_bar * Q, through the products of the forward pass ----
    for p in range(npair):
        a, b = pa[p], pb[p]
        w = S_bar[a, a] if a == b else S_bar[a, b] + S_bar[b, a]
        if w == 0.0:
            continue
        oa0, ob0 = off[a], off[b]
        na, nb_ = off[a + 1] - oa0, off[b + 1] - ob0
        qz = QZ[oa[p]:oa[p] + na]
        if a != b:
            qt = QtZaT[C * ob[p]:C * (ob[p] + nb_)].reshape((C, nb_))
            for i in range(na):
                wa = w * beta[oa0 + i]
                ra[i] = wa * qz[i, 0]
                for d in range(D):
                    LPb[i, d] = wa * qz[i, d + 1]
                g_beta[oa0 + i] += w * qz[i, 0]
            for j in range(nb_):
                wb = w * beta[ob0 + j]
                rb[j] = wb * qt[0, j]
                for d in range(D):
                    LtPa[j, d] = wb * qt[d + 1, j]
                g_beta[ob0 + j] += w * qt[0, j]
        else:
            latent = boff[a] >= 0
            for i in range(na):
                g_beta[oa0 + i] += 2.0 * w * qz[i, 0]     # d(beta^T Q beta) = 2 Q beta
                if latent:                              # G = (beta beta^T - iK) * Q_aa
                    ra[i] = w * Gr[oa[p] + i]
                    for d in range(D):
                        LPb[i, d] = w * GP[oa[p] + i, d]
                else:
                    wa = w * beta[oa0 + i]
                    ra[i] = wa * qz[i, 0]
                    for d in range(D):
                        LPb[i, d] = wa * qz[i, d + 1]
                rb[i] = ra[i]
                for d in range(D):
                    LtPa[i, d] = LPb[i, d]
            if latent:
                g_logsf2[a] += w * sf2[a]
        # log Q_ab = ga + gb + (P_a T) P_b^T: the cotangents of P_a, P_b, T and log|R|
        Tp = T[p]
        gT[:, :] = 0.0
        sra = _side_backward(ra, LPb, PT, oa[p], oa0, na, a, Tp, zeta, P, iL, g_zeta, g_iL, gT,
                             True)
        srb = _side_backward(rb, LtPa, PTb, ob[p], ob0, nb_, b, Tp, zeta, P, iL, g_zeta, g_iL, gT,
                             False)
        g_logsf2[a] += sra
        g_logsf2[b] += srb
        # T = (s Sigma + I)^-1 s: dT = N ds N^T - T dSigma T, N = (I + s Sigma)^-1;
        # log|R|: d = tr(R^-1 (ds Sigma + s dSigma))
        g_logdetR = -0.5 * sra
        Ri = Rinv[p]
        g_s += _sandwich(Ri, gT, Ri)
        TgT = _sandwich(Tp, gT, Tp)                   # T is symmetric
        for d in range(D):
            gsig = -TgT[d, d] + g_logdetR * Tp[d, d]
            g_iL[d, a] += gsig
            g_iL[d, b] += gsig
            for k in range(D):
                g_s[d, k] += g_logdetR * Ri[k, d] * Sig[p, k]
    # ---- mean and V: M_a = beta_a^T q_a, V_a = A_a zeta^T (beta_a * q_a) ----
    for a in range(E):
        Aa = A[a]
        AVb = np.zeros(D)
        for d in range(D):
            for k in range(D):
                AVb[d] += Aa[d, k] * V_bar[k, a]
        g_A = np.zeros((D, D))
        zw = np.zeros(D)
        rsum = 0.0
        for i in range(off[a], off[a + 1]):
            wi = beta[i] * q[i]
            wbar = Mb[a]
            for d in range(D):
                wbar += zeta[i, d] * AVb[d]
            g_beta[i] += wbar * q[i]
            rho = wbar * wi                           # q_bar * q
            rsum += rho
            for d in range(D):
                g_zeta[i, d] += wi * AVb[d] - rho * zA[i, d]
                zw[d] += wi * zeta[i, d]
                for k in range(D):
                    g_A[d, k] -= 0.5 * rho * zeta[i, d] * zeta[i, k]
        for d in range(D):
            for k in range(D):
                g_A[d, k] += V_bar[d, a] * zw[k]
        # log c = log sf2 - (log|Lambda + s| - log|Lambda|)/2 ;  A = B^-1: dA = -A dB A
        g_logsf2[a] += rsum
        g_B = -0.5 * rsum * Aa - _sandwich(Aa, g_A, Aa)  # A is symmetric
        for d in range(D):
            g_ell2[d, a] += 0.5 * rsum / ell2[d, a] + g_B[d, d]
        g_s += g_B
    # Lambda^-1 -> Lambda: d(1/L) = -dL / L^2;  Lambda = exp(2 log l)
    g_log_l = 2.0 * ell2 * (g_ell2 - g_iL * iL * iL)
    g_m = np.zeros(D)
    for i in range(N):
        for d in range(D):
            g_m[d] -= g_zeta[i, d]
    return g_zeta, g_beta, g_log_l, g_logsf2, g_m, g_s


# ---- the small closed forms of every step: sines of Gaussians, the saturating cost -----------


@nb.njit(cache=True, nogil=True)
def sin_forward(m, v, G, h, e):
    """:func:`drift.mm.squash.sin_moments`' forward pass: ``(M, V, C)`` and the intermediates
    ``(mz, vz, a, Em, Ep)`` of its vjp."""
    mz = G @ m + h
    vz = G @ v @ G.T
    K = e.shape[0]
    a = np.exp(-0.5 * np.diag(vz))
    M = e * a * np.sin(mz)
    Em = np.empty((K, K))
    Ep = np.empty((K, K))
    V = np.empty((K, K))
    for k in range(K):
        for j in range(K):
            half = -0.5 * (vz[k, k] + vz[j, j])
            Em[k, j] = np.exp(half + vz[k, j])
            Ep[k, j] = np.exp(half - vz[k, j])
            V[k, j] = (0.5 * e[k] * e[j] * (Em[k, j] * np.cos(mz[k] - mz[j])
                                            - Ep[k, j] * np.cos(mz[k] + mz[j])) - M[k] * M[j])
    V = 0.5 * (V + V.T)
    C = G.T * (e * a * np.cos(mz))[None, :]
    return M, V, C, mz, vz, a, Em, Ep


@nb.njit(cache=True, nogil=True)
def sin_backward(M_bar, V_bar, C_bar, G, e, M, mz, a, Em, Ep):
    """:func:`drift.mm.squash.sin_moments`' vjp: ``(m_bar, v_bar)`` (``v_bar`` symmetrised)."""
    K = e.shape[0]
    g_mz = np.zeros(K)
    g_vz = np.zeros((K, K))
    Mt = M_bar - (V_bar + V_bar.T) @ M
    for k in range(K):
        for j in range(K):
            W = 0.5 * V_bar[k, j] * e[k] * e[j]
            cd, cp = np.cos(mz[k] - mz[j]), np.cos(mz[k] + mz[j])
            sd, sp = np.sin(mz[k] - mz[j]), np.sin(mz[k] + mz[j])
            F = W * (Em[k, j] * cd - Ep[k, j] * cp)   # E2 = ee (Em cos(dm) - Ep cos(pm))
            g_vz[k, k] -= 0.5 * F
            g_vz[j, j] -= 0.5 * F
            g_vz[k, j] += W * (Em[k, j] * cd + Ep[k, j] * cp)
            g_mz[k] += W * (-Em[k, j] * sd + Ep[k, j] * sp)
            g_mz[j] += W * (Em[k, j] * sd + Ep[k, j] * sp)
    for k in range(K):                                # M = e a sin(mz); C = G^T (e a cos(mz))
        g_mz[k] += Mt[k] * e[k] * a[k] * np.cos(mz[k])
        g_vz[k, k] -= 0.5 * Mt[k] * M[k]
        cbar = 0.0
        for d in range(G.shape[1]):
            cbar += G[k, d] * C_bar[d, k]
        g_mz[k] -= cbar * e[k] * a[k] * np.sin(mz[k])
        g_vz[k, k] -= 0.5 * cbar * e[k] * a[k] * np.cos(mz[k])
    v_bar = G.T @ g_vz @ G
    return G.T @ g_mz, 0.5 * (v_bar + v_bar.T)


@nb.njit(cache=True, nogil=True)
def gauss_overlap(m, s, W, z):
    """:func:`drift.mm.loss._gauss_overlap`: ``(ok, g, dg/dm, dg/ds, u, Wt)``; ``ok`` False when
    ``I + s W`` is not positive definite."""
    D = m.shape[0]
    delta = m - z
    A = np.eye(D) + s @ W
    Wt = np.linalg.solve(A.T, W.T).T                 # W A^-1
    Wt = 0.5 * (Wt + Wt.T)
    sign, logdet = np.linalg.slogdet(A)
    u = Wt @ delta
    g = np.exp(-0.5 * logdet - 0.5 * (delta @ u))
    dgds = 0.5 * g * (np.outer(u, u) - Wt)
    return sign > 0, g, -g * u, dgds, u, Wt
