"""The car domains as PILCO worlds (drift.domains.car) and the GP data subset (drift.gp.subset)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from drift.domains.car import CarWorld, DriftTarget, DriftTask, TurnTask
from drift.gp import GPModel, fit, fit_subset, greedy_variance_subset, subset_accuracy
from drift.mm.loss import loss_sat
from drift.vehicle import sigma_c, sigma_s


@pytest.fixture(scope="module")
def target():
    return DriftTarget.from_model(sigma_s(), radius=0.8, throttle=0.7)


def test_drift_target_is_a_clockwise_circle_of_the_radius(target):
    speed = np.hypot(target.vx, target.vy)
    assert target.r < 0
    assert speed / abs(target.r) == pytest.approx(0.8, rel=1e-8)
    assert target.vy > 0.3                       # sliding sideways: the drift branch


def test_stage_cost_is_the_pilco_cost_at_a_point(target):
    """The cost the world charges equals the cost model PILCO optimizes (zero variance)."""
    task = DriftTask(target, sigma=1.3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = target.z + rng.normal(size=4)
        assert task.stage_cost(x) == pytest.approx(loss_sat(task.cost, x, np.zeros((4, 4)))["L"],
                                                   abs=1e-12)
    turn = TurnTask()
    for _ in range(5):
        x = turn.m0 + rng.normal(size=6) * 2
        assert turn.stage_cost(x) == pytest.approx(loss_sat(turn.cost, x, np.zeros((6, 6)))["L"],
                                                   abs=1e-12)
    assert task.stage_cost(target.z) == 0.0


def test_turn_cost_rewards_turning_around_not_reversing():
    """Driving forward at 3 m/s the opposite way costs nothing; reversing at 3 m/s without
    turning (the same world-frame velocity) costs almost the maximum."""
    turn = TurnTask()
    turned = np.array([3.0, 0.0, 0.0, 3.0, -3.0, 0.0])
    reversing = np.array([-3.0, 0.0, 0.0, -3.0, -3.0, 0.0])
    assert turn.stage_cost(turned) == 0.0
    assert turn.stage_cost(reversing) > 0.99
    assert turn.stage_cost(turn.m0) > 0.99        # the start: 5 m/s from the target, flat


def test_rollout_shapes_determinism_and_pickling(target):
    world = CarWorld(sigma_c(), DriftTask(target))
    policy = lambda x: np.array([target.steering])
    a = world.rollout(policy, 10, np.random.default_rng(3))
    b = pickle.loads(pickle.dumps(world)).rollout(policy, 10, np.random.default_rng(3))
    assert a.x.shape == (11, 4) and a.u.shape == (10, 1) and a.cost.shape == (10,)
    np.testing.assert_array_equal(a.x, b.x)
    assert np.all(a.u == target.steering)
    assert a.x[-1, 0] > 1.0                      # the throttle is held: the car accelerates
    np.testing.assert_allclose(a.x[:, 3], a.traj.omega * world.wheel_radius)


def test_turn_world_velocity_follows_the_heading():
    world = CarWorld(sigma_c(), TurnTask())
    ep = world.rollout(lambda x: np.array([1.0, 0.3]), 20, np.random.default_rng(0))
    assert ep.x.shape == (21, 6) and ep.u.shape == (20, 2)
    psi = ep.traj.psi
    speed_body = np.hypot(ep.x[:, 0], ep.x[:, 1])
    np.testing.assert_allclose(np.hypot(ep.x[:, 4], ep.x[:, 5]), speed_body, rtol=1e-12)
    np.testing.assert_allclose(ep.x[:, 4], ep.x[:, 0] * np.cos(psi) - ep.x[:, 1] * np.sin(psi))
    assert ep.x[0, 4] == pytest.approx(2.0, abs=0.05)


def test_greedy_subset_prefers_new_points_over_repeats():
    rng = np.random.default_rng(0)
    X = np.vstack([np.repeat([[0.0, 0.0]], 50, axis=0), rng.uniform(-3, 3, size=(20, 2))])
    hyp = np.array([[0.0], [0.0], [0.0], [np.log(0.1)]])
    idx = greedy_variance_subset(X, hyp, 21)
    assert len(set(idx.tolist())) == 21
    assert np.sum(idx < 50) == 1                 # the 50 repeats count once
    assert np.array_equal(greedy_variance_subset(X, hyp, 100), np.arange(70))
    with pytest.raises(ValueError, match="n_max"):
        greedy_variance_subset(X, hyp, 0)


def test_subset_gp_is_about_as_accurate_as_the_dense_gp():
    rng = np.random.default_rng(1)
    f = lambda X: np.column_stack([np.sin(X[:, 0]) * np.cos(X[:, 1]), 0.5 * X[:, 0] - X[:, 1] ** 2 / 4])
    # a trajectory-like sample: most points dwell near one spot, a few explore
    X = np.vstack([rng.normal([1.0, -0.5], 0.05, size=(300, 2)), rng.uniform(-3, 3, size=(200, 2))])
    Y = f(X) + 0.01 * rng.standard_normal((500, 2))
    Xt = rng.uniform(-3, 3, size=(300, 2))
    Yt = f(Xt)
    dense = fit(X, Y, rng=np.random.default_rng(0), restarts=1)
    sub = fit_subset(X, Y, rng=np.random.default_rng(0), n_max=150, restarts=1)
    assert isinstance(sub, GPModel) and len(sub.X) == 150
    acc = subset_accuracy(dense, sub, Xt, Yt)
    assert np.all(acc["rmse_subset"] < 1.5 * acc["rmse_dense"] + 0.01), acc
    # a random subset of the same size, for contrast, does worse on the explored region
    rnd = np.sort(np.random.default_rng(2).choice(500, 150, replace=False))
    rand = GPModel(X[rnd], Y[rnd], sub.log_hyp)
    assert np.mean(subset_accuracy(dense, rand, Xt, Yt)["rmse_subset"]) > np.mean(acc["rmse_subset"])
