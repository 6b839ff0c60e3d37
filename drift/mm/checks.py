"""Input validation shared by the moment-matching code: clear errors, never a silent NaN."""

from __future__ import annotations

import numpy as np


class MomentMatchingError(ValueError):
    """A Gaussian input or an intermediate result is malformed (wrong shape, NaN, not PSD)."""


def sym(a: np.ndarray) -> np.ndarray:
    """Symmetric part ``(a + a^T) / 2`` of a square matrix."""
    return 0.5 * (a + a.T)


def blocks(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The joint covariance ``[[a, b], [b^T, c]]`` from its blocks."""
    k, j = a.shape[0], c.shape[0]
    out = np.empty((k + j, k + j))
    out[:k, :k] = a
    out[:k, k:] = b
    out[k:, :k] = b.T
    out[k:, k:] = c
    return out


def check_finite(name: str, a) -> np.ndarray:
    """Return ``a`` as a float64 array, raising if it holds NaN or inf (naming the first entry)."""
    a = np.asarray(a, dtype=float)
    # the sum is finite when every entry is (one reduction); only then look entry by entry
    if not (np.isfinite(np.add.reduce(a, axis=None)) or np.all(np.isfinite(a))):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise MomentMatchingError(f"{name} contains a non-finite value {float(a[tuple(bad)])!r} "
                                  f"at index {tuple(int(i) for i in bad)}")
    return a


def check_gaussian(m, s, name: str = "input", psd_tol: float = 1e-9, psd: bool = True):
    """Validate a Gaussian ``N(m, s)``: ``m (D,)``, ``s (D, D)`` finite, symmetric and PSD.

    Raises :class:`MomentMatchingError` naming the problem; returns float64 ``(m, s)``.
    ``psd=False`` skips the symmetry and eigenvalue checks (used inside a roll-out, whose input
    was checked once and whose steps preserve symmetry and positive semi-definiteness).
    """
    m = check_finite(f"{name} mean m", m)
    s = check_finite(f"{name} covariance s", s)
    if m.ndim != 1:
        raise MomentMatchingError(f"{name} mean m must be 1-D, got shape {m.shape}")
    D = m.shape[0]
    if s.shape != (D, D):
        raise MomentMatchingError(f"{name} covariance s must have shape {(D, D)}, got {s.shape}")
    if not psd:
        return m, s
    scale = max(1.0, float(np.max(np.abs(s)))) if D else 1.0
    if D and np.max(np.abs(s - s.T)) > 1e-8 * scale:
        raise MomentMatchingError(f"{name} covariance s is not symmetric "
                                  f"(max |s - s^T| = {np.max(np.abs(s - s.T)):.3g})")
    if D:
        lam = np.linalg.eigvalsh(sym(s))
        if lam[0] < -psd_tol * scale:
            raise MomentMatchingError(f"{name} covariance s is not positive semi-definite "
                                      f"(smallest eigenvalue {lam[0]:.3g})")
    return m, s
