"""The whole roll-out of :func:`drift.mm.propagate.value_and_grad` as one compiled call, for the
common case: an RBF policy (gSin or gSat squashing), a dynamics GP (gp0, optionally with its
learned noise propagated, :class:`drift.mm.propagate.WithNoise`), gTrig on the angles and the
saturating cost.

Why. One step of :func:`drift.mm.propagate.propagate` is about a hundred numpy calls in each
direction (the blocks of the joint covariances, the sines, the policy, the cost, the index
bookkeeping), a few microseconds each: on short problems (bench-car-small) that bookkeeping, not
the covariance pairs, is most of the time. Here the same steps run inside one compiled function,
forward over the horizon, then backward, with no Python between them.

Same bits. Every operation is the one the Python path performs, in the same order: the compiled
kernels of :mod:`drift.mm.kernels` are called as they are, every matrix product goes through
:func:`_mm`, which calls the BLAS routine numpy's ``@`` picks (a dot product, a matrix-vector or
a matrix-matrix product, by the result's shape) on operands in numpy's memory layout (numpy's
``s[:, idx]`` is column-major, and a routine's bits depend on the layout), and the rest is
element-wise arithmetic written without fast-math flags, so no multiply-add is fused that numpy
computes in two roundings. ``tests/test_mm_fused.py`` checks bit equality with the Python path on the bench
problems and the car, and ``tests/test_store_canaries.py`` that no stored result changes.

What is not covered (forward-transfer and mixed dynamics, linear policies, several threads over
the covariance pairs) takes the Python path: :func:`plan` returns None for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numba import types
from numba.typed import List

from drift.mm import checks, kernels
from drift.mm.checks import MomentMatchingError

#: status codes of :func:`_rollout`
OK, NONFINITE_STATE, COST_NOT_PD, NONFINITE_INPUT = 0, 1, 2, 3
_SQUASH = {"gSin": 0, "gSat": 1}
_A1 = types.float64[::1]
_A2 = types.float64[:, ::1]


@dataclass(frozen=True)
class Sets:
    """E GP outputs with their training sets stacked, as :func:`drift.mm.gpmm._moments` takes
    them, with the pair layout of :func:`drift.mm.gpmm._layout`."""

    X: np.ndarray
    beta: np.ndarray
    off: np.ndarray
    log_l: np.ndarray
    log_sf2: np.ndarray
    biK: np.ndarray
    boff: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    oa: np.ndarray
    ob: np.ndarray

    @classmethod
    def of(cls, X, beta, off, log_l, log_sf2, biK, boff) -> "Sets":
        from drift.mm.gpmm import _layout

        pa, pb, oa, ob, _ = _layout(tuple(off.tolist()), tuple((boff >= 0).tolist()))
        return cls(X=X, beta=beta, off=off, log_l=np.ascontiguousarray(log_l, dtype=float),
                   log_sf2=np.ascontiguousarray(log_sf2, dtype=float), biK=biK, boff=boff,
                   pa=pa, pb=pb, oa=oa, ob=ob)

    def args(self) -> tuple:
        return (self.X, self.beta, self.off, self.log_l, self.log_sf2, self.biK, self.boff,
                self.pa, self.pb, self.oa, self.ob)


def _selector(d: int, idx) -> np.ndarray:
    from drift.mm.squash import _selector as sel

    return sel(d, idx)


def plan(policy, plant, dynamics, cost):
    """The arguments of :func:`_rollout` for this problem, or None when it is not one the
    compiled roll-out covers (or when the covariance pairs are to be split over threads)."""
    from drift.mm.gpmm import threads
    from drift.mm.loss import SaturatingCost
    from drift.mm.policy import POLICY_JITTER, RBFPolicy
    from drift.mm.propagate import GPDynamics, WithNoise

    if threads() > 1 or type(policy) is not RBFPolicy or type(cost) is not SaturatingCost:
        return None
    noise = np.zeros(0)
    if type(dynamics) is WithNoise:
        noise = np.ascontiguousarray(dynamics.noise_var, dtype=float)
        dynamics = dynamics.inner
    if type(dynamics) is not GPDynamics or policy.squash not in _SQUASH:
        return None
    U = policy.targets.shape[1]
    if (dynamics.beta.shape[1] != plant.D0 or dynamics.input_dim != len(plant.dyni) + U
            or policy.inputs.shape[1] != len(plant.poli) or len(cost.z) != plant.D0
            or (noise.size and noise.shape != (plant.D0,))):
        return None                 # the Python path raises the error that names the mismatch
    idx = [plant.angi, plant.poli, plant.dyni, plant.difi]
    if any(len(set(i)) != len(i) for i in idx):
        return None
    D0 = plant.D0
    K = len(plant.angi)
    # gTrig (gtrig): [sin, cos] of each angle, cos x = sin(x + pi/2)
    G1 = _selector(D0, plant.angi)
    Gt = np.ascontiguousarray(np.repeat(G1, 2, axis=0))
    ht = np.ascontiguousarray(np.tile([0.0, np.pi / 2], K), dtype=float)
    et = np.ascontiguousarray(np.repeat(np.broadcast_to(1.0, K), 2), dtype=float)
    # the policy as the stacked sets of gp_moments (policy.moments_deferred)
    X, beta = policy.inputs, policy.posterior[2]
    n, d = X.shape
    U = beta.shape[1]
    pol = Sets.of(np.tile(X, (U, 1)), np.ascontiguousarray(beta.T).ravel(),
                  np.arange(U + 1) * n, policy.hyp[:d], 2.0 * policy.hyp[d], np.empty(0),
                  np.full(U, -1))
    # squashing (gsin / gsat of squash_joint) of the entries d .. d+U of the joint input
    Gs1 = _selector(d + U, np.arange(d, d + U))
    e = np.broadcast_to(np.asarray(policy.max_u, float), U)
    if policy.squash == "gSin":
        Gs, hs, es = Gs1, np.zeros(U), np.ascontiguousarray(e)
        Asat = np.zeros((0, 0))
    else:
        Gs = np.vstack([Gs1, 3.0 * Gs1])
        hs, es = np.zeros(2 * U), np.concatenate([9 * e / 8, e / 8])
        Asat = np.hstack([np.eye(U), np.eye(U)])
    st = dynamics.stacked
    dyn = Sets.of(st.X, st.beta, st.off, dynamics.log_l, dynamics.log_sf2, st.biK, st.boff)
    as_idx = lambda t: np.array(t, dtype=np.int64)
    return (D0, as_idx(plant.angi), as_idx(plant.poli), as_idx(plant.dyni), as_idx(plant.difi),
            Gt, ht, et) + pol.args() + (float(POLICY_JITTER), _SQUASH[policy.squash],
                                         np.ascontiguousarray(Gs), np.ascontiguousarray(hs),
                                         np.ascontiguousarray(es, dtype=float),
                                         np.ascontiguousarray(Asat)) \
        + dyn.args() + (noise, cost.W, 2.0 * cost.W, cost.z)


def value_and_grad(plan_args, m0, S0, H: int, gamma: float, grad: bool, expl: float = 0.0):
    """The compiled roll-out: ``(M (H+1, D0), S (H+1, D0, D0), cost (H,), cost_var (H,), raw,
    risk (H,))`` with ``raw`` the policy's summed deferred cotangent (``policy.params_bar`` maps
    it), or None when ``grad`` is False, and ``risk`` the exploration terms
    ``gamma^t expl std[cost_t]`` (zeros when ``expl`` is 0; their gradient is in ``raw``).
    Raises :class:`MomentMatchingError` as the Python path does."""
    w = np.array([gamma**t for t in range(1, H + 1)], dtype=float)
    Ms, Ss, cost, cvar, raw, risk, status, step = _rollout(m0, S0, H, w, grad, float(expl),
                                                           *plan_args)
    if status == NONFINITE_STATE:
        raise MomentMatchingError(f"the predicted state became non-finite at step {step}")
    if status == COST_NOT_PD:
        raise MomentMatchingError("I + s W is not positive definite in the saturating cost "
                                  "(is the state covariance PSD?)")
    if status == NONFINITE_INPUT:
        raise MomentMatchingError(f"a moment-matching input became non-finite at step {step}")
    return Ms, Ss, cost, cvar, (raw if grad else None), risk


# ---- compiled pieces: no fast-math flags (numpy's rounding, operation by operation) ---------


@nb.njit(cache=True, nogil=True)
def _finite(a) -> bool:
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


#: the Python path's own helpers, compiled (the same operations)
_sym = nb.njit(cache=True, nogil=True)(checks.sym)
_blocks = nb.njit(cache=True, nogil=True)(checks.blocks)


@nb.njit(cache=True, nogil=True)
def _take(m, s, idx):
    """``(m[idx], s[np.ix_(idx, idx)])`` as new contiguous arrays."""
    k = idx.shape[0]
    mi = np.empty(k)
    si = np.empty((k, k))
    for a in range(k):
        mi[a] = m[idx[a]]
        for b in range(k):
            si[a, b] = s[idx[a], idx[b]]
    return mi, si


@nb.njit(cache=True, nogil=True)
def _mm(a, b):
    """``a @ b`` of two matrices with numpy's choice of BLAS routine (so with its bits): a dot
    product for a 1 x 1 result, a matrix-vector product where the result has one row or one
    column, a matrix product otherwise (an inner dimension of 1 is one product an entry, the
    same by any routine)."""
    m, p = a.shape[0], b.shape[1]
    if m == 1 and p == 1:
        out = np.empty((1, 1))
        out[0, 0] = np.dot(np.ascontiguousarray(a[0]), np.ascontiguousarray(b[:, 0]))
        return out
    if p == 1:
        return np.dot(a, np.ascontiguousarray(b[:, 0])).reshape((m, 1))
    if m == 1:
        return np.dot(np.ascontiguousarray(a[0]), b).reshape((1, p))
    return np.dot(a, b)


@nb.njit(cache=True, nogil=True)
def _cols(s, idx):
    """``s[:, idx]`` as a new array in numpy's layout of that result: column-major (numpy's
    advanced indexing of the second axis returns it so, and a product's BLAS routine, hence
    its bits, follows the layout)."""
    out = np.empty((idx.shape[0], s.shape[0]))
    for k in range(idx.shape[0]):
        for r in range(s.shape[0]):
            out[k, r] = s[r, idx[k]]
    return out.T


@nb.njit(cache=True, nogil=True)
def _gp_forward(X, beta, off, log_l, log_sf2, biK, boff, pa, pb, oa, ob, m, s):
    """:func:`drift.mm.gpmm._moments`' forward pass on one thread: ``(M, S, V, W)``."""
    D = m.shape[0]
    M, V, W = kernels.sets_prepare(X, beta, off, log_l, log_sf2, m, s, pa, pb, oa, ob)
    kernels.sets_pairs(0, pa.shape[0], W, D, off, pa, pb, oa, ob, beta, biK, boff)
    S = kernels.sets_covariance(W, D, beta, off, pa, pb, oa, ob, boff, log_sf2, M)
    return M, S, V, W


@nb.njit(cache=True, nogil=True)
def _rollout(m0, S0, H, w, want_grad, expl, D0, angi, poli, dyni, difi, Gt, ht, et,
             pX, pbeta, poff, plog_l, plog_sf2, pbiK, pboff, ppa, ppb, poa, pob, jitter,
             sq_kind, Gs, hs, es, Asat,
             dX, dbeta, doff, dlog_l, dlog_sf2, dbiK, dboff, dpa, dpb, doa, dob,
             noise, cW, cW2, cz):
    """``value_and_grad``'s loops, forward then backward (see
    :func:`drift.mm.propagate.propagate` for the steps, whose comments this code follows)."""
    K2 = Gt.shape[0]
    D1 = D0 + K2
    d = poli.shape[0]
    U = poff.shape[0] - 1
    D2 = D1 + U
    Dd = dyni.shape[0] + U
    Ddyn = doff.shape[0] - 1
    nP = pX.shape[0] // U
    ii = np.empty(Dd, np.int64)
    ii[:dyni.shape[0]] = dyni
    for k in range(U):
        ii[dyni.shape[0] + k] = D1 + k
    Ms = np.empty((H + 1, D0))
    Ss = np.empty((H + 1, D0, D0))
    cost = np.empty(H)
    cvar = np.empty(H)
    risk = np.zeros(H)
    dLm = np.empty((H, D0))
    dLs = np.empty((H, D0, D0))
    raw = np.zeros(nP * pX.shape[1] + pbeta.shape[0] + d * U + U)
    Ms[0] = m0
    Ss[0] = S0
    # per-step intermediates of the backward sweep
    L_s, L_Ct, L_tEm, L_tEp = List.empty_list(_A2), List.empty_list(_A2), List.empty_list(_A2), List.empty_list(_A2)
    L_tM, L_tmz, L_ta = List.empty_list(_A1), List.empty_list(_A1), List.empty_list(_A1)
    L_sa, L_sp, L_Cv = List.empty_list(_A2), List.empty_list(_A2), List.empty_list(_A2)
    L_Wp, L_Mp = List.empty_list(_A1), List.empty_list(_A1)
    L_Cj, L_qEm, L_qEp, L_Cu = List.empty_list(_A2), List.empty_list(_A2), List.empty_list(_A2), List.empty_list(_A2)
    L_qM, L_qmz, L_qa = List.empty_list(_A1), List.empty_list(_A1), List.empty_list(_A1)
    L_s2, L_Vd = List.empty_list(_A2), List.empty_list(_A2)
    L_Wd, L_Md = List.empty_list(_A1), List.empty_list(_A1)
    m, s = m0.copy(), S0.copy()
    for t in range(1, H + 1):
        # 1. angles -> [sin, cos]
        if K2 > 0:
            Mt, Vt, Ct, tmz, tvz, ta, tEm, tEp = kernels.sin_forward(m, s, Gt, ht, et)
            sCt = _mm(s, Ct)
            ma = np.concatenate((m, Mt))
            sa = _sym(_blocks(s, sCt, Vt))
        else:
            Mt = np.empty(0)
            Ct = np.empty((D0, 0))
            tmz, ta, tEm, tEp = np.empty(0), np.empty(0), np.empty((0, 0)), np.empty((0, 0))
            ma, sa = m.copy(), s.copy()
        # 2. policy: the RBF network's moments, jitter, squashing of the joint (squash_joint)
        mp, sp = _take(ma, sa, poli)
        if not (_finite(mp) and _finite(sp)):
            return Ms, Ss, cost, cvar, raw, risk, NONFINITE_INPUT, t
        Mv, Sv, Cv, Wp = _gp_forward(pX, pbeta, poff, plog_l, plog_sf2, pbiK, pboff, ppa, ppb,
                                     poa, pob, mp, sp)
        Sv = Sv + jitter * np.eye(U)
        mj = np.concatenate((mp, Mv))
        sC = _mm(sp, Cv)
        sj = _sym(_blocks(sp, sC, Sv))
        if not (_finite(mj) and _finite(sj)):
            return Ms, Ss, cost, cvar, raw, risk, NONFINITE_INPUT, t
        qMz, qVz, Cj, qmz, qvz, qa, qEm, qEp = kernels.sin_forward(mj, sj, Gs, hs, es)
        if sq_kind == 1:                      # gSat: y = A [9/8 sin x, 1/8 sin 3x]
            Mu0 = np.dot(Asat, qMz)
            Su0 = _sym(_mm(_mm(Asat, qVz), Asat.T))
            Cj = _mm(Cj, Asat.T)
        else:
            Mu0, Su0 = qMz, qVz
        Cu = Cj[:d] + _mm(Cv, Cj[d:].copy())
        qu = _mm(_cols(sa, poli), Cu)
        m2 = np.concatenate((ma, Mu0))
        s2 = _sym(_blocks(sa, qu, Su0))
        # 3. dynamics on [aug(dyni); u]
        mi, si = _take(m2, s2, ii)
        if not (_finite(mi) and _finite(si)):
            return Ms, Ss, cost, cvar, raw, risk, NONFINITE_INPUT, t
        Md, Sd, Vd, Wd = _gp_forward(dX, dbeta, doff, dlog_l, dlog_sf2, dbiK, dboff, dpa, dpb,
                                     doa, dob, mi, si)
        if noise.shape[0] > 0:
            Sd = Sd + np.diag(noise)
        s2ii = _cols(s2, ii)
        cd = _mm(s2ii, Vd)
        # 4. next state
        M = Md.copy()
        for k in range(difi.shape[0]):
            M[difi[k]] += m2[difi[k]]
        S = Sd.copy()
        for a in range(difi.shape[0]):
            for b in range(difi.shape[0]):
                S[difi[a], difi[b]] += s2[difi[a], difi[b]]
        for a in range(difi.shape[0]):
            for c in range(Ddyn):
                S[difi[a], c] += cd[difi[a], c]
        for c in range(Ddyn):
            for a in range(difi.shape[0]):
                S[c, difi[a]] += cd[difi[a], c]
        S = _sym(S)
        if not (_finite(M) and _finite(S)):
            return Ms, Ss, cost, cvar, raw, risk, NONFINITE_STATE, t
        # the saturating cost (loss_sat without its derivatives' derivatives)
        ok, g, dgdm, dgds, u, Wt = kernels.gauss_overlap(M, S, cW, cz)
        if not ok:
            return Ms, Ss, cost, cvar, raw, risk, COST_NOT_PD, t
        ok2, g2, dg2dm, dg2ds, u2, Wt2 = kernels.gauss_overlap(M, S, cW2, cz)
        if not ok2:
            return Ms, Ss, cost, cvar, raw, risk, COST_NOT_PD, t
        var = g2 - g * g
        cost[t - 1] = w[t - 1] * (1.0 - g)
        cvar[t - 1] = 0.0 if var < 1e-12 else var
        dLm[t - 1] = w[t - 1] * (-dgdm)
        dLs[t - 1] = w[t - 1] * (-dgds)
        if expl != 0.0 and not var < 1e-12:
            # the exploration term expl * std[cost] (value_and_grad's expl): d std = dS / (2 std)
            sd = np.sqrt(var)
            risk[t - 1] = w[t - 1] * expl * sd
            f = expl / (2.0 * sd)
            dLm[t - 1] = w[t - 1] * (-dgdm + f * (dg2dm - 2 * g * dgdm))
            dLs[t - 1] = w[t - 1] * (-dgds + f * (dg2ds - 2 * g * dgds))
        Ms[t] = M
        Ss[t] = S
        if want_grad:
            L_s.append(s)
            L_Ct.append(Ct)
            L_tM.append(Mt)
            L_tmz.append(tmz)
            L_ta.append(ta)
            L_tEm.append(tEm)
            L_tEp.append(tEp)
            L_sa.append(sa)
            L_sp.append(sp)
            L_Cv.append(Cv)
            L_Wp.append(Wp)
            L_Mp.append(Mv)
            L_Cj.append(Cj)
            L_qM.append(qMz)
            L_qmz.append(qmz)
            L_qa.append(qa)
            L_qEm.append(qEm)
            L_qEp.append(qEp)
            L_Cu.append(Cu)
            L_s2.append(s2)
            L_Vd.append(Vd)
            L_Wd.append(Wd)
            L_Md.append(Md)
        m, s = M, S
    if not want_grad:
        return Ms, Ss, cost, cvar, raw, risk, OK, 0
    Dp = pX.shape[1]
    Dy = dX.shape[1]
    m_bar = np.zeros(D0)
    s_bar = np.zeros((D0, D0))
    for t in range(H, 0, -1):
        k = t - 1
        m_bar = m_bar + dLm[k]
        s_bar = s_bar + dLs[k]
        s, Ct, sa, sp, Cv, Cj, Cu, s2, Vd = (L_s[k], L_Ct[k], L_sa[k], L_sp[k], L_Cv[k],
                                              L_Cj[k], L_Cu[k], L_s2[k], L_Vd[k])
        # 4.
        m2_bar = np.zeros(D2)
        s2_bar = np.zeros((D2, D2))
        for a in range(difi.shape[0]):
            m2_bar[difi[a]] += m_bar[difi[a]]
        for a in range(difi.shape[0]):
            for b in range(difi.shape[0]):
                s2_bar[difi[a], difi[b]] += s_bar[difi[a], difi[b]]
        cd_bar = np.zeros((D2, D0))
        for a in range(difi.shape[0]):
            for c in range(D0):
                cd_bar[difi[a], c] = s_bar[difi[a], c] + s_bar[c, difi[a]]
        # 3.
        X1 = _mm(cd_bar, Vd.T)
        for r in range(D2):
            for c in range(Dd):
                s2_bar[r, ii[c]] += X1[r, c]
        Vd_bar = _mm(_cols(s2, ii).T, cd_bar)
        g = kernels.sets_backward(m_bar.copy(), s_bar.copy(), Vd_bar.copy(), L_Wd[k], Dy, dbeta,
                                  doff, dlog_l, dlog_sf2, dpa, dpb, doa, dob, dboff, L_Md[k])
        mi_bar, si_bar = g[4], _sym(g[5])
        for a in range(Dd):
            m2_bar[ii[a]] += mi_bar[a]
        for a in range(Dd):
            for b in range(Dd):
                s2_bar[ii[a], ii[b]] += si_bar[a, b]
        # 2.
        ma_bar = m2_bar[:D1].copy()
        Mu_bar = m2_bar[D1:].copy()
        qu_bar = s2_bar[:D1, D1:] + s2_bar[D1:, :D1].T
        sa_bar = s2_bar[:D1, :D1].copy()
        Su_bar = s2_bar[D1:, D1:].copy()
        X2 = _mm(qu_bar, Cu.T)
        for r in range(D1):
            for c in range(d):
                sa_bar[r, poli[c]] += X2[r, c]
        Cu_bar = _mm(_cols(sa, poli).T, qu_bar)
        # squash_joint's vjp
        Cj_bar = np.concatenate((Cu_bar, _mm(Cv.T, Cu_bar)))
        Cv_bar = _mm(Cu_bar, Cj[d:].copy().T)
        if sq_kind == 1:
            mj_bar, sj_bar = kernels.sin_backward(
                np.dot(Asat.T, Mu_bar), _mm(_mm(Asat.T, Su_bar), Asat),
                _mm(Cj_bar, Asat), Gs, es, L_qM[k], L_qmz[k], L_qa[k], L_qEm[k], L_qEp[k])
        else:
            mj_bar, sj_bar = kernels.sin_backward(Mu_bar, Su_bar, Cj_bar, Gs, es, L_qM[k],
                                                  L_qmz[k], L_qa[k], L_qEm[k], L_qEp[k])
        Xj = sj_bar[:d, d:] + sj_bar[d:, :d].T
        Cv_bar = Cv_bar + _mm(sp, Xj)
        sq_bar = sj_bar[:d, :d] + _mm(Xj, Cv.T)
        gp = kernels.sets_backward(mj_bar[d:].copy(), sj_bar[d:, d:].copy(), Cv_bar.copy(),
                                   L_Wp[k], Dp, pbeta, poff, plog_l, plog_sf2, ppa, ppb, poa,
                                   pob, pboff, L_Mp[k])
        gX = gp[0][:nP].copy()                 # the E copies of the inputs summed (gp_moments)
        for a in range(1, U):
            gX = gX + gp[0][a * nP:(a + 1) * nP]
        gbeta = gp[1].reshape((U, nP)).T.copy()
        o = 0
        for v in gX.ravel():
            raw[o] += v
            o += 1
        for v in gbeta.ravel():
            raw[o] += v
            o += 1
        for v in gp[2].ravel():
            raw[o] += v
            o += 1
        for v in gp[3]:
            raw[o] += v
            o += 1
        mp_bar = gp[4] + mj_bar[:d]
        sp_bar = _sym(sq_bar + _sym(gp[5]))
        for a in range(d):
            ma_bar[poli[a]] += mp_bar[a]
        for a in range(d):
            for b in range(d):
                sa_bar[poli[a], poli[b]] += sp_bar[a, b]
        # 1.
        if K2 > 0:
            m_bar = ma_bar[:D0].copy()
            s_bar = sa_bar[:D0, :D0].copy()
            Xt = sa_bar[:D0, D0:] + sa_bar[D0:, :D0].T
            s_bar += _mm(Xt, Ct.T)
            mt_bar, st_bar = kernels.sin_backward(ma_bar[D0:].copy(), sa_bar[D0:, D0:].copy(),
                                                  _mm(s, Xt), Gt, et, L_tM[k], L_tmz[k],
                                                  L_ta[k], L_tEm[k], L_tEp[k])
            m_bar += mt_bar
            s_bar += st_bar
        else:
            m_bar, s_bar = ma_bar, sa_bar
        s_bar = _sym(s_bar)
    return Ms, Ss, cost, cvar, raw, risk, OK, 0
