"""The GP error diagnosis of the car learner (:mod:`drift.studies.car_gp_errors`)."""

from __future__ import annotations

import numpy as np
import pytest

from drift.studies import car_gp_errors as ge
from drift.studies import car_sim


@pytest.fixture(scope="module")
def small():
    from drift.pilco import learn_model

    cfg = car_sim.CarStudyConfig(H=20, max_points=50, n_basis=10)
    world = car_sim.sigma_c_world(cfg)
    policy = car_sim.ocp_policy(cfg, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    episodes = [world.rollout(policy, cfg.H, rng) for _ in range(4)]
    return cfg, world, policy, episodes, learn_model(episodes, rng, restarts=1, max_points=50)


def test_one_step_errors_are_the_gp_residuals(small):
    """The errors are ``x_{t+1} - x_t - mu`` at each transition's input, standardized by the
    predicted spread with or without the learned noise; on fresh executions of the same policy
    a fitted GP's standardized errors have a mean square of order 1 (not 0: not its data)."""
    cfg, world, policy, episodes, model = small
    ep = episodes[0]
    err, z = ge.transition_errors(model, [ep])
    X = np.hstack([ep.x[:-1], ep.u])
    mu, var = model.predict(X)
    np.testing.assert_array_equal(err, ep.x[1:] - ep.x[:-1] - mu)
    np.testing.assert_allclose(z, err / np.sqrt(var + model.noise_var), rtol=1e-15)
    _, z_latent = ge.transition_errors(model, [ep], noise=False)
    assert np.all(np.abs(z_latent) >= np.abs(z))
    fresh = [world.rollout(policy, cfg.H, np.random.default_rng(7)) for _ in range(3)]
    _, zf = ge.transition_errors(model, fresh)
    assert 0.1 < float(np.mean(zf ** 2)) < 10.0


def test_the_share_in_data_counts_the_kept_transitions(small):
    _, _, _, episodes, model = small
    shares = [ge.share_in_data(model, ep) for ep in episodes]
    n_data = sum(len(ep.u) for ep in episodes)
    # 4 episodes of 20 transitions, 50 kept: every kept point is one of theirs
    assert n_data == 80 and model.X.shape[0] == 50
    assert sum(s * len(ep.u) for s, ep in zip(shares, episodes)) == pytest.approx(50)
    assert all(0.0 <= s <= 1.0 for s in shares) and min(shares) < 1.0


def test_the_diagnosis_covers_every_earlier_policy():
    cfg = car_sim.CarStudyConfig(H=10, n_iter=2, opt_iter=2, max_points=15, n_basis=5, n_eval=2)
    d = ge._gp_error_diagnosis(0, cfg, "ocp")
    n = cfg.n_iter
    assert d.bias.shape == d.z2.shape == d.err.shape == (n, n + 1, 4)
    assert d.pred_cost.shape == (n, n + 1, cfg.H) and d.in_data.shape == (n, n + 1)
    seen = np.tril(np.ones((n, n + 1), bool), k=1)             # policy j <= k at update k
    data = np.tril(np.ones((n, n + 1), bool), k=0)             # policy j < k: its episode is data
    assert np.all(np.isfinite(d.bias[seen])) and np.all(np.isnan(d.bias[~seen]))
    assert np.all(np.isfinite(d.train_bias[data])) and np.all(np.isnan(d.train_bias[~data]))
    assert np.all(d.z2[seen] >= d.bias[seen] ** 2 - 1e-12)     # a mean square bounds its mean
    assert np.all((d.in_data[data] >= 0) & (d.in_data[data] <= 1))
    # update 1's model has only the first episode (10 transitions, under max_points): all kept
    assert d.in_data[0, 0] == 1.0
    # the per-step predicted costs sum to the update diagnosis' predicted cost
    u = car_sim._update_diagnosis(0, cfg, "ocp")
    np.testing.assert_allclose(d.pred_cost.sum(axis=2)[seen], u.predicted[seen], rtol=1e-12)
    # the stored state distributions give the per-step predicted costs back
    from drift.mm.loss import loss_sat

    world = car_sim.sigma_c_world(cfg)
    for k, j in ((1, 0), (2, 2)):
        E = [loss_sat(world.cost, d.pred_M[k - 1, j, t], d.pred_S[k - 1, j, t],
                      derivatives=False)["L"] for t in range(1, cfg.H + 1)]
        np.testing.assert_allclose(E, d.pred_cost[k - 1, j], rtol=1e-12)
    back = ge.GPErrorDiagnosis.from_data(d.to_data())
    np.testing.assert_array_equal(back.bias, d.bias)
    np.testing.assert_array_equal(back.pred_cost, d.pred_cost)


def test_two_episodes_per_update_are_refused():
    cfg = car_sim.CarStudyConfig(H=10, n_iter=1, opt_iter=1, n_basis=5, n_eval=1,
                                 episodes_per_update=2)
    with pytest.raises(ValueError, match="one episode per update"):
        ge._gp_error_diagnosis(0, cfg, "ocp")


def test_the_executed_moments_are_the_sample_mean_and_covariance(small):
    _, _, _, episodes, _ = small
    M, S = ge.executed_moments(episodes)
    X = np.array([ep.x for ep in episodes])
    np.testing.assert_allclose(M, X.mean(axis=0), rtol=1e-14)
    for t in (0, 7, len(M) - 1):
        np.testing.assert_allclose(S[t], np.cov(X[:, t].T), rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="at least 2 executions"):
        ge.executed_moments(episodes[:1])


def test_the_cost_error_splits_into_mean_and_spread(small):
    """Where only the mean differs the spread part is 0 and the mean part is the whole error;
    where only the covariance does, the other way round; the same prediction has no error."""
    cfg, world, _, episodes, _ = small
    M, S = ge.executed_moments(episodes)
    same = ge.split_cost_error(world.cost, M, S, M, S)
    assert all(np.all(same[k] == 0.0) for k in ("total", "mean", "spread", "rest"))
    shifted = ge.split_cost_error(world.cost, M + 0.3, S, M, S)
    np.testing.assert_allclose(shifted["mean"], shifted["total"], rtol=1e-12)
    assert np.all(shifted["spread"] == 0.0) and np.any(shifted["total"] != 0.0)
    wider = ge.split_cost_error(world.cost, M, 2.0 * S + 0.01 * np.eye(4), M, S)
    np.testing.assert_allclose(wider["spread"], wider["total"], rtol=1e-12)
    assert np.all(wider["mean"] == 0.0) and np.any(wider["total"] != 0.0)
