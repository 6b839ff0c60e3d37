"""Moment matching against Monte Carlo (2e5 samples): dynamics GP (gp0), RBF policy with
squashing (conCat), forward-transfer GP and the reverse-transfer mixture. Tolerance: 5 standard
errors, estimated by batch means (20 batches), plus 1e-9 for rounding."""

from __future__ import annotations

import numpy as np
import pytest

from drift.mm.policy import RBFPolicy, se_gram
from drift.mm.propagate import GPDynamics
from drift.mm.transfer import MixedDynamics, TransferDynamics

N = 200_000
BATCHES = 20


def _batch_stats(x, y):
    """Per batch: mean of y, covariance of y, inv(s) Cov[x, y] computed with the true s later."""
    out = []
    for xb, yb in zip(np.array_split(x, BATCHES), np.array_split(y, BATCHES)):
        out.append((yb.mean(0), np.cov(yb.T).reshape(y.shape[1], y.shape[1]),
                    ((xb - xb.mean(0)).T @ (yb - yb.mean(0))) / len(xb)))
    return out


def _assert_mc(stat_batches, value, name, k=5.0):
    arr = np.array(stat_batches)
    est = arr.mean(0)
    se = arr.std(0, ddof=1) / np.sqrt(len(arr))
    bad = np.abs(est - value) > k * se + 1e-9
    assert not np.any(bad), f"{name}: moment matching {value} vs Monte Carlo {est} (se {se})"


def _gp(rng, n, D, E, scale=1.0):
    X = rng.normal(size=(n, D)) * scale
    Y = np.column_stack([np.sin(X @ rng.normal(size=D)) + 0.1 * rng.normal(size=n) for _ in range(E)])
    hyp = np.vstack([np.log(rng.uniform(0.6, 1.5, size=(D, E))), np.log(rng.uniform(0.5, 1.2, (1, E))),
                     np.full((1, E), np.log(0.1))])
    return X, Y, hyp


def _predict(dyn: GPDynamics, x):
    """Posterior mean (N, E) and latent variance (N, E) at deterministic inputs."""
    E = dyn.beta.shape[1]
    mu, var = np.empty((len(x), E)), np.empty((len(x), E))
    for a in range(E):
        k = np.exp(dyn.log_sf2[a] - 0.5 * np.sum(((x[:, None, :] - dyn.X[None]) / np.exp(dyn.log_l[:, a])) ** 2, -1))
        mu[:, a] = k @ dyn.beta[:, a]
        var[:, a] = np.exp(dyn.log_sf2[a]) - np.einsum("ni,ij,nj->n", k, dyn.iK[a], k)
    return mu, var


def _check_moments(x, y, latent_var, m, s, M, S, C, name):
    s_inv = np.linalg.inv(s)
    batches = []
    for xb, yb, vb in zip(*(np.array_split(a, BATCHES) for a in (x, y, latent_var))):
        cov = np.cov(yb.T).reshape(y.shape[1], y.shape[1]) + np.diag(vb.mean(0))
        cxy = ((xb - xb.mean(0)).T @ (yb - yb.mean(0))) / (len(xb) - 1)
        batches.append((yb.mean(0), cov, s_inv @ cxy))
    _assert_mc([b[0] for b in batches], M, name + " M")
    _assert_mc([b[1] for b in batches], S, name + " S")
    _assert_mc([b[2] for b in batches], C, name + " C")


@pytest.fixture
def rng():
    return np.random.default_rng(20240501)


def test_gp0_against_monte_carlo(rng):
    X, Y, hyp = _gp(rng, 25, 3, 2)
    dyn = GPDynamics.from_data(X, Y, hyp)
    m = np.array([0.3, -0.2, 0.1])
    A = rng.normal(size=(3, 3)) * 0.4
    s = A @ A.T + 0.05 * np.eye(3)
    M, S, V, _ = dyn.moments(m, s)
    x = rng.multivariate_normal(m, s, size=N)
    mu, var = _predict(dyn, x)
    _check_moments(x, mu, var, m, s, M, S, V, "gp0")


def test_rbf_policy_against_monte_carlo(rng):
    """Two exact checks: the RBF network's output moments (congp) against samples of its mean
    function, and the squashing step (conCat: the joint Gaussian of (x, v) through gSin) against
    samples of that joint Gaussian. The composition is a Gaussian approximation, as in PILCO."""
    d = 3
    pol = RBFPolicy(inputs=rng.normal(size=(12, d)), targets=rng.normal(size=(12, 1)),
                    hyp=np.vstack([np.log(np.full((d, 1), 0.9)), [[0.0]], [[np.log(0.01)]]]),
                    max_u=np.array([1.5]))
    m = np.array([0.1, 0.2, -0.3])
    s = np.diag([0.2, 0.1, 0.3])
    Mv, Sv, Cv, _ = pol.unsquashed_moments(m, s)
    x = rng.multivariate_normal(m, s, size=N)
    K = se_gram(pol.inputs, pol.hyp[:d, 0], 0.0) + 1e-4 * np.eye(12)
    beta = np.linalg.solve(K, pol.targets[:, 0])
    k = np.exp(-0.5 * np.sum(((x[:, None, :] - pol.inputs[None]) / np.exp(pol.hyp[:d, 0])) ** 2, -1))
    v = (k @ beta)[:, None]
    # the reference adds a fixed 1e-6 to the unsquashed variance (gp2.m)
    _check_moments(x, v, np.full_like(v, 1e-6), m, s, Mv, Sv, Cv, "policy, unsquashed")
    M, S, C, _ = pol.moments(m, s)
    joint_m = np.concatenate([m, Mv])
    sC = s @ Cv
    joint_s = np.block([[s, sC], [sC.T, Sv]])
    xv = rng.multivariate_normal(joint_m, joint_s, size=N)
    u = 1.5 * np.sin(xv[:, d:])
    _check_moments(xv[:, :d], u, np.zeros_like(u), m, s, M, S, C, "policy, squashed")


def _transfer_setup(rng):
    D, E = 2, 2
    Xs, Ys, hs = _gp(rng, 30, D, E)
    sim = GPDynamics.from_data(Xs, Ys, hs)
    Xr = rng.normal(size=(12, D)) * 0.6
    mu_sim_r, _ = _predict(sim, Xr)
    Yr = mu_sim_r + 0.3 * np.column_stack([Xr[:, 0] ** 2, -Xr[:, 1]]) + 0.05 * rng.normal(size=(12, E))
    hr = np.vstack([np.log(np.full((D, E), 0.8)), np.log(np.full((1, E), 0.4)), np.full((1, E), np.log(0.05))])
    res = GPDynamics.from_data(Xr, Yr - mu_sim_r, hr)
    comp = lambda g, iK: dict(X=g.X, beta=g.beta, log_l=g.log_l, log_sf2=g.log_sf2, **({"iK": g.iK} if iK else {}))
    td = TransferDynamics.from_components(comp(sim, False), comp(res, True), np.full(E, 0.05**2))
    return sim, res, td


def test_forward_transfer_against_monte_carlo(rng):
    sim, res, td = _transfer_setup(rng)
    m = np.array([0.2, -0.1])
    s = np.array([[0.15, 0.03], [0.03, 0.08]])
    M, S, V, _ = td.moments(m, s)
    x = rng.multivariate_normal(m, s, size=N)
    mu_s, _ = _predict(sim, x)
    mu_r, var_r = _predict(res, x)
    _check_moments(x, mu_s + mu_r, var_r, m, s, M, S, V, "forward transfer")
    lv, _ = td.latent_variance(m, s)
    _assert_mc([b.mean(0) for b in np.array_split(var_r, BATCHES)], lv, "E[var_rw]")


@pytest.mark.parametrize("knownness", ["expected_latent", "mean_input", "predictive"])
def test_mixture_against_monte_carlo(rng, knownness):
    """Eqs 1-3 are the moments of the two-component mixture with weight p_rw (fixed for the
    input distribution): sample the component, then the component's prediction."""
    sim, res, td = _transfer_setup(rng)
    mix = MixedDynamics(sim=sim, rw=td, B=30.0, x0=0.05, knownness=knownness)
    m = np.array([0.1, 0.0])
    s = np.array([[0.05, 0.01], [0.01, 0.04]])
    p = mix.p_rw(m, s)
    assert 0.0 <= p <= 1.0
    M, S, V, _ = mix.moments(m, s)
    x = rng.multivariate_normal(m, s, size=N)
    mu_s, var_s = _predict(sim, x)
    mu_r, var_r = _predict(res, x)
    use_rw = rng.uniform(size=N) < p
    # a draw of the latent function value of the chosen component (adds its latent variance)
    f = np.where(use_rw[:, None], mu_s + mu_r + np.sqrt(var_r) * rng.normal(size=mu_r.shape),
                 mu_s + np.sqrt(np.maximum(var_s, 0)) * rng.normal(size=mu_s.shape))
    _check_moments(x, f, np.zeros_like(f), m, s, M, S, V, f"mixture ({knownness}, p={p:.2f})")
