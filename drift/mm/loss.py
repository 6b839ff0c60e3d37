"""The saturating cost in expectation under a Gaussian state (paper eq 7; as lossSat.m).

``cost(x) = 1 - exp(-(x - z)^T W (x - z) / 2)`` with ``W`` already holding ``1/width^2``.
For ``x ~ N(m, s)``, with ``delta = m - z``, ``A = I + s W`` and ``Wt = W A^-1`` (symmetric):

* ``E[cost] = L = 1 - g``, ``g = |A|^(-1/2) exp(-delta^T Wt delta / 2)``;
* ``Var[cost] = S = g2 - g^2``, ``g2`` the same expression with ``W -> 2W`` (``S`` is set to 0
  below 1e-12, as the reference does);
* ``C = inv(s) Cov[x, cost] = dL/dm = g Wt delta`` (Stein's lemma).

Derivatives are closed-form (the state dimension is small): with ``u = Wt delta``,
``dg/dm = -g u`` and ``dg/ds = g (uu^T - Wt) / 2`` (entry-wise, symmetric).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.mm import kernels
from drift.mm.checks import MomentMatchingError, check_finite, check_gaussian


@dataclass(frozen=True)
class SaturatingCost:
    """Saturating cost ``1 - exp(-(x - z)^T W (x - z) / 2)``; ``W (D, D)`` PSD, ``z (D,)``."""

    W: np.ndarray
    z: np.ndarray

    def __post_init__(self):
        W = check_finite("cost weight W", self.W)
        z = check_finite("cost target z", self.z)
        if W.ndim != 2 or W.shape[0] != W.shape[1] or z.shape != (W.shape[0],):
            raise MomentMatchingError(f"cost W must be (D, D) and z (D,), got {W.shape}, {z.shape}")
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "z", z)

    @classmethod
    def from_widths(cls, z, widths, dims=None, D=None):
        """``W = diag(1/width^2)`` on the state entries ``dims`` (all when None)."""
        z = np.asarray(z, dtype=float)
        D = len(z) if D is None else D
        dims = np.arange(D) if dims is None else np.asarray(dims)
        W = np.zeros((D, D))
        W[dims, dims] = 1.0 / np.asarray(widths, dtype=float) ** 2
        return cls(W=W, z=z)


def _gauss_overlap(m, s, W, z):
    """``g = E[exp(-(x-z)^T W (x-z)/2)]``, ``dg/dm``, ``dg/ds`` and the helpers ``u, Wt``."""
    ok, g, dgdm, dgds, u, Wt = kernels.gauss_overlap(m, np.ascontiguousarray(s), W, z)
    if not ok:
        raise MomentMatchingError("I + s W is not positive definite in the saturating cost "
                                  "(is the state covariance PSD?)")
    return g, dgdm, dgds, u, Wt


def loss_sat(cost: SaturatingCost, m, s, *, derivatives: bool = True) -> dict:
    """Expected saturating cost, its variance and ``inv(s) Cov[x, cost]`` with derivatives.

    Returns a dict with ``L, dLdm (D,), dLds (D, D), S, dSdm, dSds, C (D,), dCdm (D, D),
    dCds (D, D, D)`` (derivatives wrt ``s`` entry-wise; symmetric in the last two axes).
    """
    m, s = check_gaussian(m, s, "cost input", psd=False)
    W, z = cost.W, cost.z
    if len(m) != len(z):
        raise MomentMatchingError(f"cost is for {len(z)} states, got a state of dimension {len(m)}")
    g, dgdm, dgds, u, Wt = _gauss_overlap(m, s, W, z)
    out = {"L": 1.0 - g, "dLdm": -dgdm, "dLds": -dgds}
    g2, dg2dm, dg2ds, _, _ = _gauss_overlap(m, s, 2.0 * W, z)
    S = g2 - g * g
    if S < 1e-12:
        out.update(S=0.0, dSdm=np.zeros_like(m), dSds=np.zeros_like(s))
    else:
        out.update(S=S, dSdm=dg2dm - 2 * g * dgdm, dSds=dg2ds - 2 * g * dgds)
    C = g * u
    out["C"] = C
    if derivatives:
        out["dCdm"] = g * (Wt - np.outer(u, u))
        # dC_k/ds_ab = u_k dg/ds_ab - g Wt_ka u_b
        out["dCds"] = u[:, None, None] * dgds[None] - g * Wt[:, :, None] * u[None, None, :]
    return out
