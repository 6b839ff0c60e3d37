"""Helpers for the moment-matching tests: reference cases as arrays, Jacobians from vjps."""

from __future__ import annotations

import numpy as np

from drift.mm.loss import SaturatingCost
from drift.mm.policy import RBFPolicy
from drift.mm.propagate import GPDynamics, Plant


def arrays(d: dict) -> dict:
    return {k: np.asarray(v, dtype=float) for k, v in d.items()
            if not isinstance(v, str) and not (isinstance(v, list) and v and isinstance(v[0], str))}


def col(a: np.ndarray) -> np.ndarray:
    """MATLAB column stored as a flat list -> a (n, 1) matrix."""
    return a[:, None] if a.ndim == 1 else a


def assert_close(actual, expected, rtol, what=""):
    """Norm-wise relative comparison: ``max|a - e| <= rtol * max(max|e|, tiny)``."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float).reshape(actual.shape)
    scale = max(float(np.max(np.abs(expected))) if expected.size else 0.0, 1e-300)
    err = float(np.max(np.abs(actual - expected))) if expected.size else 0.0
    assert err <= rtol * scale, f"{what}: max abs error {err:.3g} > {rtol:g} * {scale:.3g}"


def sym_last2(a: np.ndarray) -> np.ndarray:
    """Symmetric part over the last two axes. The reference's entry-wise derivatives with respect
    to a covariance are defined only through their action on symmetric perturbations (some are
    stored one-sided, e.g. gSin's dV/dv), so derivatives wrt covariances are compared this way."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def jacobian(vjp, out_shapes: dict, pick):
    """Full Jacobians from a vjp: for each output name and each entry, a unit cotangent.

    ``vjp(**{name + '_bar': array})`` is called; ``pick(result)`` returns a dict of input
    cotangents. Returns ``{(out, inp): array of shape out_shape + inp_shape}``.
    """
    J = {}
    for name, shape in out_shapes.items():
        rows = []
        for idx in np.ndindex(*shape):
            bar = np.zeros(shape)
            bar[idx] = 1.0
            rows.append(pick(vjp(**{name + "_bar": bar})))
        for inp in rows[0]:
            J[(name, inp)] = np.array([r[inp] for r in rows]).reshape(shape + rows[0][inp].shape)
    return J


def propagate_setup(inputs: dict, squash: str = "gSin"):
    """Plant, dynamics, policy, cost, m0, S0, gamma of a propagate_value/bench case."""
    I = arrays(inputs)
    idx = lambda k: tuple(int(i) - 1 for i in np.atleast_1d(I[k]))
    m0 = np.atleast_1d(I["m0"])
    plant = Plant(D0=len(m0), angi=idx("plant_angi_matlab"), dyni=idx("plant_dyni_matlab"),
                  poli=idx("plant_poli_matlab"), difi=idx("plant_difi_matlab"))
    dyn = GPDynamics.from_data(I["dyn_X"], I["dyn_Y"], I["dyn_hyp"])
    pol = RBFPolicy(I["policy_inputs"], col(I["policy_targets"]), col(I["policy_hyp"]),
                    np.atleast_1d(I["maxU"]), squash)
    cost = SaturatingCost(I["cost_W"], np.atleast_1d(I["cost_z"]))
    return plant, dyn, pol, cost, m0, I["S0"], float(I["gamma"])
