"""The refinement of an RBF network's parameters by least squares
(:func:`drift.ocp.refine_network`)."""

from __future__ import annotations

import numpy as np
import pytest

from drift.mm.policy import RBFPolicy
from drift.ocp import policy_actions, refine_network
from drift.ocp.rbf_init import _refine_residuals


def _network(rng, n=8, d=2, a=1, scale=1.0):
    return RBFPolicy(inputs=rng.uniform(-1, 1, (n, d)), targets=scale * rng.standard_normal((n, a)),
                     hyp=np.vstack([np.log(np.full((d, a), 0.6)), np.zeros((2, a))]),
                     max_u=np.ones(a), squash="gSin")


def test_refining_recovers_a_network_from_its_commands():
    rng = np.random.default_rng(0)
    truth = _network(rng, a=2)
    X = rng.uniform(-1.2, 1.2, (300, 2))
    U = policy_actions(truth, X)
    # a start near the truth (the fit is local: from far away it can end in another minimum)
    start = RBFPolicy(inputs=truth.inputs + 0.05 * rng.standard_normal(truth.inputs.shape),
                      targets=0.8 * truth.targets, hyp=truth.hyp + 0.1, max_u=truth.max_u)
    before = np.sqrt(np.mean((policy_actions(start, X) - U) ** 2))
    refined = refine_network(start, X, U, max_nfev=200)
    after = np.sqrt(np.mean((policy_actions(refined, X) - U) ** 2))
    assert before > 0.05
    assert after < 1e-3 * before
    # held-out states: the network itself is recovered, not only its samples
    Xh = rng.uniform(-1, 1, (100, 2))
    assert np.sqrt(np.mean((policy_actions(refined, Xh) - policy_actions(truth, Xh)) ** 2)) < 0.1 * before
    assert refined.inputs.shape == truth.inputs.shape and refined.hyp.shape == truth.hyp.shape


def test_the_jacobian_is_the_residuals_derivative():
    rng = np.random.default_rng(3)
    nb, d, a, k = 5, 3, 2, 20
    X, Y = rng.standard_normal((k, d)), rng.uniform(-0.5, 0.5, (k, a))
    sw, max_u = rng.uniform(0.5, 1.0, k), np.array([1.0, 2.0])
    theta = 0.5 * rng.standard_normal(nb * d + d * a + nb * a)
    _, J = _refine_residuals(theta, X, Y, sw, max_u, nb, d, a)
    h = 1e-6
    for i in range(theta.size):
        e = np.zeros_like(theta)
        e[i] = h
        fd = (_refine_residuals(theta + e, X, Y, sw, max_u, nb, d, a)[0]
              - _refine_residuals(theta - e, X, Y, sw, max_u, nb, d, a)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=0, atol=1e-7)


def test_zero_weights_leave_samples_out():
    rng = np.random.default_rng(1)
    truth = _network(rng)
    X = rng.uniform(-1, 1, (120, 2))
    U = policy_actions(truth, X)
    bad = U.copy()
    bad[:20] = 0.9                                   # wrong commands, weighted 0
    w = np.ones(len(X))
    w[:20] = 0.0
    refined = refine_network(truth, X, bad, weights=w, max_nfev=50)
    np.testing.assert_allclose(policy_actions(refined, X[20:]), U[20:], atol=1e-3)


def test_bad_samples_are_named():
    rng = np.random.default_rng(2)
    net = _network(rng)
    X = rng.uniform(-1, 1, (50, 2))
    U = policy_actions(net, X)
    with pytest.raises(ValueError, match="X \\(k, 2\\) and U \\(k, 1\\)"):
        refine_network(net, X[:, :1], U)
    with pytest.raises(ValueError, match="at least as many samples"):
        refine_network(net, X[:3], U[:3])
    Xn = X.copy()
    Xn[4, 1] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        refine_network(net, Xn, U)
    with pytest.raises(ValueError, match="weights"):
        refine_network(net, X, U, weights=-np.ones(len(X)))
    with pytest.raises(ValueError, match="max_nfev"):
        refine_network(net, X, U, max_nfev=0)
