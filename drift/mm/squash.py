"""Moments of sines of Gaussian variables: gSin, gSat (action squashing) and gTrig (angles).

All three are one primitive, :func:`sin_moments`, for ``y_k = e_k sin(g_k^T x + h_k)`` with
``x ~ N(m, v)``. With ``z = G x + h ~ N(mz, vz)``:

* ``E[y_k] = e_k exp(-vz_kk / 2) sin(mz_k)``;
* ``E[y_k y_l] = e_k e_l / 2 [exp(-(vz_kk + vz_ll)/2 + vz_kl) cos(mz_k - mz_l)
  - exp(-(vz_kk + vz_ll)/2 - vz_kl) cos(mz_k + mz_l)]``;
* ``inv(v) Cov[x, y_k] = g_k e_k exp(-vz_kk / 2) cos(mz_k)`` (Stein's lemma), so no inverse of
  ``v`` is needed and a singular ``v`` is fine.

gSin is ``G`` = rows of the identity, ``h = 0`` (as gSin.m); gSat is
``e (9 sin x + sin 3x) / 8`` (as gSat.m), i.e. two sines summed; gTrig is ``[e sin x, e cos x]``
interleaved per angle with ``cos x = sin(x + pi/2)`` (as gTrig.m).
Every function returns ``(M, V, C, vjp)`` where ``C = inv(v) Cov[x, y]`` (d, K) and
``vjp(M_bar, V_bar, C_bar) -> (m_bar, v_bar)`` (``v_bar`` symmetrised).
"""

from __future__ import annotations

import numpy as np

from drift.mm import kernels
from drift.mm.checks import MomentMatchingError, check_gaussian, sym


def sin_moments(m, v, G, h, e):
    """Moments of ``y = e * sin(G x + h)`` for ``x ~ N(m, v)``; see the module docstring.

    Shapes: ``m (d,)``, ``v (d, d)``, ``G (K, d)``, ``h (K,)``, ``e (K,)``.
    """
    m, v = check_gaussian(m, v, "squashing input", psd=False)
    G = np.ascontiguousarray(G, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    e = np.ascontiguousarray(e, dtype=float)
    M, V, C, mz, vz, a, Em, Ep = kernels.sin_forward(m, v, np.ascontiguousarray(G), h, e)

    def vjp(M_bar=None, V_bar=None, C_bar=None):
        K = len(e)
        M_bar = np.zeros(K) if M_bar is None else np.asarray(M_bar, dtype=float)
        V_bar = np.zeros((K, K)) if V_bar is None else np.asarray(V_bar, dtype=float)
        C_bar = np.zeros(G.T.shape) if C_bar is None else np.asarray(C_bar, dtype=float)
        return kernels.sin_backward(M_bar, V_bar, C_bar, G, e, M, mz, a, Em, Ep)

    return M, V, C, vjp


def _selector(d: int, idx) -> np.ndarray:
    idx = np.asarray(idx, dtype=int).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= d):
        raise MomentMatchingError(f"squashing indices {idx.tolist()} out of range for dimension {d}")
    G = np.zeros((idx.size, d))
    G[np.arange(idx.size), idx] = 1.0
    return G


def gsin(m, v, idx, e):
    """``e * sin(x[idx])`` moments, as gSin.m. ``idx`` 0-based."""
    G = _selector(len(m), idx)
    return sin_moments(m, v, G, np.zeros(len(G)), np.broadcast_to(np.asarray(e, float), len(G)))


def gsat(m, v, idx, e):
    """``e * (9 sin x + sin 3x) / 8`` moments of ``x[idx]``, as gSat.m. ``idx`` 0-based."""
    G1 = _selector(len(m), idx)
    K = len(G1)
    e = np.broadcast_to(np.asarray(e, float), K)
    G = np.vstack([G1, 3.0 * G1])
    Mz, Vz, Cz, vjp_z = sin_moments(m, v, G, np.zeros(2 * K), np.concatenate([9 * e / 8, e / 8]))
    A = np.hstack([np.eye(K), np.eye(K)])             # y = A y_pair
    M = A @ Mz
    V = sym(A @ Vz @ A.T)
    C = Cz @ A.T

    def vjp(M_bar=None, V_bar=None, C_bar=None):
        return vjp_z(None if M_bar is None else A.T @ M_bar,
                     None if V_bar is None else A.T @ V_bar @ A,
                     None if C_bar is None else np.asarray(C_bar) @ A)

    return M, V, C, vjp


def gtrig(m, v, idx, e):
    """``[e sin x, e cos x]`` of ``x[idx]``, interleaved per angle, as gTrig.m. ``idx`` 0-based."""
    G1 = _selector(len(m), idx)
    K = len(G1)
    e = np.broadcast_to(np.asarray(e, float), K)
    G = np.repeat(G1, 2, axis=0)
    h = np.tile([0.0, np.pi / 2], K)
    return sin_moments(m, v, G, h, np.repeat(e, 2))


SQUASHERS = {"gSin": gsin, "gSat": gsat}
