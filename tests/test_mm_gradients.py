"""Gradients against central finite differences, properties of long roll-outs, mixing limits,
and the errors bad input gets."""

from __future__ import annotations

import numpy as np
import pytest

from mm_helpers import propagate_setup
from drift.domains import oned
from drift.mm.checks import MomentMatchingError
from drift.mm.loss import SaturatingCost, loss_sat
from drift.mm.policy import LinearPolicy, RBFPolicy
from drift.mm.propagate import GPDynamics, Plant, value_and_grad
from drift.mm.transfer import TransferDynamics, generalized_logistic


def _fd(f, p, h=1e-6, idx=None):
    idx = range(len(p)) if idx is None else idx
    out = []
    for i in idx:
        e = np.zeros_like(p)
        e[i] = h
        out.append((f(p + e) - f(p - e)) / (2 * h))
    return np.array(out)


def _oned_models(rng, n_real_episodes=2):
    sim, real = oned.sim_world(), oned.real_world()
    pol = LinearPolicy(A=np.array([[-0.5]]), b=np.array([0.1]), max_u=np.ones(1))
    eps = [sim.rollout(lambda x: sim.random_action(rng), 40, rng), sim.rollout(pol, 40, rng)]
    from drift.pilco import learn_model
    sim_gp = learn_model(eps, rng, restarts=1)
    rw_eps = [real.rollout(pol, 40, rng) for _ in range(n_real_episodes)]
    rw_gp = learn_model(rw_eps, rng, prior_mean=sim_gp, restarts=1)
    return sim, pol, sim_gp, rw_gp


@pytest.fixture(scope="module")
def models():
    return _oned_models(np.random.default_rng(3))


def test_value_gradient_matches_finite_differences_reference_case(load_reference):
    case = load_reference("propagate_value")["cases"][1]          # angles, gSat, partial difi
    plant, dyn, pol, cost, m0, S0, gamma = propagate_setup(case["inputs"], "gSat")
    J, g, _ = value_and_grad(pol, m0, S0, plant, dyn, cost, 8, gamma)
    p = pol.params
    f = lambda q: value_and_grad(pol.with_params(q), m0, S0, plant, dyn, cost, 8, gamma, grad=False)[0]
    idx = [0, 1, 2, 3, 7, 12, 20, 33, 41, 48, 55, len(p) - 1]
    np.testing.assert_allclose(g[idx], _fd(f, p, 1e-5, idx), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("kind", ["sim", "forward", "mixed"])
def test_value_gradient_matches_finite_differences_oned(models, kind):
    world, pol, sim_gp, rw_gp = models
    from drift.pilco import moment_dynamics
    dyn = {"sim": moment_dynamics(sim_gp), "forward": moment_dynamics(rw_gp),
           "mixed": moment_dynamics(sim_gp, rw_model=rw_gp, knownness="mean_input", B=40.0, x0=0.3)}[kind]
    J, g, _ = value_and_grad(pol, world.m0, world.S0, world.plant, dyn, world.cost, 30)
    f = lambda q: value_and_grad(pol.with_params(q), world.m0, world.S0, world.plant, dyn,
                                 world.cost, 30, grad=False)[0]
    # h = 1e-4: the 1-D GPs are ill-conditioned (long x length scale, tiny noise), so smaller steps
    # are dominated by rounding; at this step the differences agree with the adjoint to ~1e-6.
    np.testing.assert_allclose(g, _fd(f, pol.params, 1e-4), rtol=2e-5, atol=1e-7)


@pytest.mark.parametrize("knownness", ["expected_latent", "mean_input", "predictive"])
def test_mixed_moments_gradient_wrt_input(models, knownness):
    _, _, sim_gp, rw_gp = models
    from drift.pilco import moment_dynamics
    mix = moment_dynamics(sim_gp, rw_model=rw_gp, knownness=knownness, B=40.0, x0=0.2)
    m = np.array([1.5, -0.4])
    s = np.array([[0.04, 0.01], [0.01, 0.02]])
    rng = np.random.default_rng(0)
    wM, wS, wV = rng.normal(size=1), rng.normal(size=(1, 1)), rng.normal(size=(2, 1))
    obj = lambda m_, s_: (lambda r: wM @ r[0] + np.sum(wS * r[1]) + np.sum(wV * r[2]))(mix.moments(m_, s_))
    _, _, _, vjp = mix.moments(m, s)
    gm, gs = vjp(wM, wS, wV)
    scale = max(np.abs(gm).max(), np.abs(gs).max())
    np.testing.assert_allclose(gm, _fd(lambda q: obj(q, s), m, 1e-5), rtol=1e-4, atol=1e-5 * scale)
    for ds in (np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[1.0, 0.0], [0.0, 0.0]])):
        fd_s = (obj(m, s + 1e-5 * ds) - obj(m, s - 1e-5 * ds)) / 2e-5
        np.testing.assert_allclose(np.sum(gs * ds), fd_s, rtol=1e-4, atol=2e-5 * scale)


def test_generalized_logistic_and_derivative():
    x = np.linspace(-0.05, 0.1, 31)
    f, df = generalized_logistic(x, 1.5, 400.0, 0.02)
    np.testing.assert_allclose(f, (1 + 1.5 * np.exp(400 * (x - 0.02))) ** (-1 / 1.5), rtol=1e-12)
    fd = (generalized_logistic(x + 1e-7)[0] - generalized_logistic(x - 1e-7)[0]) / 2e-7
    np.testing.assert_allclose(df, fd, rtol=1e-5, atol=1e-9)
    f_big, _ = generalized_logistic(np.array([1e6, -1e6]))
    assert f_big[0] == 0.0 and f_big[1] == 1.0


def test_mixing_limits_are_exact(models):
    """p_rw = 0 gives the simulator's prediction exactly, p_rw = 1 the real world's."""
    _, _, sim_gp, rw_gp = models
    from drift.pilco import moment_dynamics
    m, s = np.array([1.0, -0.5]), np.diag([0.02, 0.03])
    sim_only = moment_dynamics(sim_gp, rw_model=rw_gp, x0=-1e6)
    rw_only = moment_dynamics(sim_gp, rw_model=rw_gp, x0=1e6)
    assert sim_only.p_rw(m, s) == 0.0 and rw_only.p_rw(m, s) == 1.0
    for mixed, pure in ((sim_only, moment_dynamics(sim_gp)), (rw_only, moment_dynamics(rw_gp))):
        for a, b in zip(mixed.moments(m, s)[:3], pure.moments(m, s)[:3]):
            np.testing.assert_array_equal(a, b)


def test_covariances_stay_symmetric_psd_over_60_steps(bench_reference):
    plant, dyn, pol, cost, m0, S0, gamma = propagate_setup(bench_reference["cases"][1]["inputs"])
    _, _, roll = value_and_grad(pol, m0, S0, plant, dyn, cost, 60, gamma, grad=False)
    for t, S in enumerate(roll.S):
        assert np.array_equal(S, S.T), t
        assert np.linalg.eigvalsh(S)[0] > -1e-12 * max(1.0, np.abs(S).max()), t
    assert np.all((roll.cost >= 0) & (roll.cost <= 1))


def test_forward_transfer_gp_equals_prior_far_from_real_data(models):
    _, _, sim_gp, rw_gp = models
    td = TransferDynamics.from_models(rw_gp)
    far = np.array([50.0, 0.9])
    s0 = np.zeros((2, 2))
    M, S, _, _ = td.moments(far, s0)
    np.testing.assert_allclose(M, sim_gp.predict_mean(far[None])[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(M, rw_gp.predict_mean(far[None])[0], rtol=1e-10, atol=1e-12)
    near = np.array([2.0, -0.5])
    mean, var = rw_gp.predict(near[None])
    M, S, _, _ = td.moments(near, s0)
    np.testing.assert_allclose(M, mean[0], rtol=1e-9)
    np.testing.assert_allclose(np.diag(S), var[0], rtol=1e-6, atol=1e-14)


# ----- bad input ------------------------------------------------------------------------------

def test_bad_inputs_are_named():
    X = np.random.default_rng(0).normal(size=(10, 2))
    dyn = GPDynamics.from_data(X, np.sin(X[:, :1]), np.array([[0.0], [0.0], [0.0], [np.log(0.1)]]))
    plant = Plant.simple(1)
    pol = LinearPolicy(A=np.array([[0.3]]), b=np.array([0.0]), max_u=np.ones(1))
    cost = SaturatingCost(W=np.eye(1), z=np.zeros(1))
    with pytest.raises(MomentMatchingError, match="initial state mean m contains a non-finite value nan at index"):
        value_and_grad(pol, np.array([np.nan]), np.eye(1), plant, dyn, cost, 5)
    with pytest.raises(MomentMatchingError, match="not positive semi-definite"):
        value_and_grad(pol, np.zeros(1), -np.eye(1), plant, dyn, cost, 5)
    with pytest.raises(MomentMatchingError, match="must have shape"):
        value_and_grad(pol, np.zeros(1), np.eye(2), plant, dyn, cost, 5)
    with pytest.raises(MomentMatchingError, match="not symmetric"):
        value_and_grad(pol, np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]), Plant.simple(2), dyn, cost, 5)
    with pytest.raises(MomentMatchingError, match="horizon H must be >= 1"):
        value_and_grad(pol, np.zeros(1), np.eye(1), plant, dyn, cost, 0)
    with pytest.raises(MomentMatchingError, match=r"plant.poli \(3,\) out of range"):
        Plant(D0=1, poli=(3,), dyni=(0,), difi=(0,))
    with pytest.raises(MomentMatchingError, match="dynamics shapes inconsistent"):
        GPDynamics.from_data(X, np.sin(X[:, :1]), np.zeros((3, 1)))
    with pytest.raises(MomentMatchingError, match="dynamics targets Y contains a non-finite value inf"):
        GPDynamics.from_data(X, np.full((10, 1), np.inf), np.zeros((4, 1)))
    with pytest.raises(MomentMatchingError, match="policy parameter vector must have length 2"):
        pol.with_params(np.zeros(3))
    with pytest.raises(MomentMatchingError, match="unknown squashing"):
        LinearPolicy(A=np.eye(1), b=np.zeros(1), max_u=np.ones(1), squash="tanh")
    with pytest.raises(MomentMatchingError, match="cost is for 1 states"):
        loss_sat(cost, np.zeros(2), np.eye(2))
    with pytest.raises(MomentMatchingError, match="Cholesky of the dynamics Gram matrix failed"):
        GPDynamics.from_data(np.zeros((3, 1)), np.zeros((3, 1)), np.array([[0.0], [0.0], [-40.0]]))
    with pytest.raises(MomentMatchingError, match="policy shapes inconsistent"):
        RBFPolicy(inputs=np.zeros((4, 2)), targets=np.zeros((3, 1)), hyp=np.zeros((4, 1)), max_u=1.0)


def test_propagated_noise_adds_the_noise_variance_and_keeps_the_gradient_exact(models):
    """WithNoise: each step's predicted change carries sn^2 on its diagonal (the variance grows
    by it), the mean is unchanged, and dJ/dp still matches finite differences."""
    from drift.mm.propagate import WithNoise
    from drift.pilco import moment_dynamics

    world, pol, sim_gp, _ = models
    plain = moment_dynamics(sim_gp)
    noisy = WithNoise.from_model(plain, sim_gp)
    np.testing.assert_allclose(noisy.noise_var, np.exp(2 * sim_gp.log_hyp[-1]))
    m, s = world.m0, world.S0
    r_plain = value_and_grad(pol, m, s, world.plant, plain, world.cost, 1, grad=False)[2]
    r_noisy = value_and_grad(pol, m, s, world.plant, noisy, world.cost, 1, grad=False)[2]
    np.testing.assert_allclose(r_noisy.M, r_plain.M, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.diag(r_noisy.S[1] - r_plain.S[1]), noisy.noise_var, rtol=1e-10)
    J, g, _ = value_and_grad(pol, world.m0, world.S0, world.plant, noisy, world.cost, 30)
    f = lambda q: value_and_grad(pol.with_params(q), world.m0, world.S0, world.plant, noisy,
                                 world.cost, 30, grad=False)[0]
    np.testing.assert_allclose(g, _fd(f, pol.params, 1e-4), rtol=2e-5, atol=1e-7)


@pytest.mark.parametrize("expl", [0.5, -0.2])
def test_the_exploration_term_adds_b_std_and_its_gradient_is_exact(load_reference, expl):
    """``expl = b``: J is the expected cost plus ``b sum_t gamma^t std[cost_t]`` (the reference's
    ``cost.expl``), the roll-out's own J stays the expected cost, and dJ/dp matches central
    finite differences on the reference case with angles and gSat."""
    case = load_reference("propagate_value")["cases"][1]
    plant, dyn, pol, cost, m0, S0, gamma = propagate_setup(case["inputs"], "gSat")
    J0, _, r0 = value_and_grad(pol, m0, S0, plant, dyn, cost, 8, gamma)
    J, g, r = value_and_grad(pol, m0, S0, plant, dyn, cost, 8, gamma, expl=expl)
    assert r.J == J0
    w = gamma ** np.arange(1, 9)
    sd = np.where(r.cost_var > 0, np.sqrt(r.cost_var), 0.0)
    assert np.count_nonzero(sd) >= 4
    np.testing.assert_allclose(J - J0, expl * np.sum(w * sd), rtol=1e-12)
    p = pol.params
    f = lambda q: value_and_grad(pol.with_params(q), m0, S0, plant, dyn, cost, 8, gamma,
                                 grad=False, expl=expl)[0]
    idx = [0, 1, 2, 3, 7, 12, 20, 33, 41, 48, 55, len(p) - 1]
    np.testing.assert_allclose(g[idx], _fd(f, p, 1e-5, idx), rtol=1e-5, atol=1e-7)
    # and the exploration term moves the gradient: it is not the expected cost's
    g0 = value_and_grad(pol, m0, S0, plant, dyn, cost, 8, gamma)[1]
    assert np.max(np.abs(g - g0)) > 1e-4 * np.max(np.abs(g0))


def test_a_non_finite_exploration_parameter_is_refused():
    case_plant = Plant(D0=1, angi=(), dyni=(0,), poli=(0,), difi=(0,))
    pol = LinearPolicy(A=np.array([[-0.5]]), b=np.array([0.1]), max_u=np.ones(1))
    with pytest.raises(MomentMatchingError, match="expl"):
        value_and_grad(pol, np.zeros(1), np.eye(1) * 0.01, case_plant, None,
                       SaturatingCost(np.eye(1), np.zeros(1)), 5, expl=float("nan"))
