"""The particle diagnosis of the car learner (:mod:`drift.studies.car_particles`)."""

from __future__ import annotations

import numpy as np
import pytest

from drift.studies import car_particles as cp
from drift.studies import car_sim


@pytest.fixture(scope="module")
def small():
    from drift.pilco import learn_model

    cfg = car_sim.CarStudyConfig(H=20, max_points=80, n_basis=10)
    world = car_sim.sigma_c_world(cfg)
    policy = car_sim.ocp_policy(cfg, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    episodes = [world.rollout(policy, cfg.H, rng) for _ in range(4)]
    return cfg, world, policy, learn_model(episodes, rng, restarts=1, max_points=80)


def test_the_vectorised_policy_is_the_policy(small):
    _, world, policy, _ = small
    X = np.random.default_rng(2).normal(world.m0, 0.3, size=(9, len(world.m0)))
    np.testing.assert_allclose(cp.policy_actions(policy, X), np.array([policy(x) for x in X]),
                               rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="states must be"):
        cp.policy_actions(policy, X[:, :2])


@pytest.mark.parametrize("noise", [True, False])
def test_one_step_from_a_point_is_the_moment_matched_cost(small, noise):
    """From a (nearly) deterministic start, one step of the GP is exactly Gaussian, so the
    particles' mean cost must equal the moment-matched expected cost within its Monte Carlo
    error; leaving the learned noise out or in must matter as it does for moment matching."""
    from drift.mm.propagate import WithNoise, value_and_grad
    from drift.pilco import moment_dynamics

    _, world, policy, model = small
    S0 = np.eye(len(world.m0)) * 1e-10

    class W:                                   # the world with a point start
        plant, cost, m0 = world.plant, world.cost, world.m0
    W.S0 = S0
    dyn = moment_dynamics(model)
    if noise:
        dyn = WithNoise.from_model(dyn, model)
    J = value_and_grad(policy, world.m0, S0, world.plant, dyn, world.cost, 1, grad=False)[0]
    mean, se = cp.particle_cost(policy, model, W, 1, np.random.default_rng(3),
                                n_particles=20000, noise=noise)
    assert se > 0
    assert abs(mean - J) < 4 * se + 1e-9, (mean, se, J)
    other = cp.particle_cost(policy, model, W, 1, np.random.default_rng(3), n_particles=20000,
                             noise=not noise)[0]
    J_other = value_and_grad(policy, world.m0, S0, world.plant,
                             WithNoise.from_model(moment_dynamics(model), model) if not noise
                             else moment_dynamics(model), world.cost, 1, grad=False)[0]
    assert np.sign(other - mean) == np.sign(J_other - J)


def test_the_diagnosis_predicts_every_earlier_policy_both_ways():
    cfg = car_sim.CarStudyConfig(H=10, n_iter=2, opt_iter=2, max_points=40, n_basis=5, n_eval=1)
    d = cp._particle_diagnosis(0, cfg, "ocp", n_particles=50)
    assert d.moment.shape == d.particles.shape == (2, 3)
    lower = np.tril(np.ones((2, 3), bool), k=1)
    assert np.all(np.isfinite(d.moment[lower])) and np.all(np.isnan(d.moment[~lower]))
    assert np.all(np.isfinite(d.particles[lower])) and np.all(d.particles_se[lower] > 0)
    # the moment-matched column is the update diagnosis' own prediction
    u = car_sim._update_diagnosis(0, cfg, "ocp")
    np.testing.assert_array_equal(u.predicted, d.moment)
