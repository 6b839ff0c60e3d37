"""The steering angle as a fifth PILCO state (``CarStudyConfig.observe_steering``, a variant),
the controller roll-out and the optimal-control solution's tracking law
(:func:`drift.studies.car_sim.tracking_law`), the rear-drive prior's link check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drift.studies import car_sim

REAR = car_sim.CarStudyConfig(H=20, radius=0.8, throttle=0.6, drive="rear", n_basis=10)


def test_the_steering_angle_is_a_fifth_state_the_cost_does_not_weigh():
    cfg = replace(REAR, observe_steering=True)
    world = car_sim.sigma_s_world(cfg)
    assert world.task.state_names == ("vx", "vy", "r", "vw", "delta")
    assert world.m0.shape == (5,) and world.S0.shape == (5, 5) and world.plant.D0 == 5
    assert world.cost.W.shape == (5, 5) and np.all(world.cost.W[4] == 0.0)
    ep = world.rollout(lambda x: np.array([0.3]), 10, np.random.default_rng(0))
    assert ep.x.shape == (11, 5)
    names = tuple(ep.traj.names)
    np.testing.assert_array_equal(ep.x[:, 4], ep.traj.states[:, names.index("delta")])
    plain = car_sim.sigma_s_world(REAR).rollout(lambda x: np.array([0.3]), 10, np.random.default_rng(0))
    np.testing.assert_allclose(ep.x[:, :4], plain.x, rtol=0, atol=0.05)   # the same car, one more column
    # the cost is the same on the first four states
    np.testing.assert_array_equal(world.task.stage_cost(ep.x[1:]), world.task.stage_cost(ep.x[1:, :4]))


def test_the_option_is_the_drift_tasks_and_leaves_keys_alone():
    with pytest.raises(ValueError, match="drift task only"):
        car_sim.CarStudyConfig(task="turn", observe_steering=True)
    assert "observe_steering" not in car_sim._cfg_key(REAR)
    assert car_sim._cfg_key(replace(REAR, observe_steering=True))["observe_steering"] is True


def test_the_prior_that_sees_the_steering_angle_is_fitted_to_its_feedback():
    cfg = replace(REAR, observe_steering=True)
    sol = car_sim.ocp_solution(cfg)
    X, U, w = car_sim.prior_fit_samples(sol, cfg, np.random.default_rng(0))
    assert X.shape[1] == 5
    neighbours = X[w == 1.0]
    assert np.std(neighbours[:, 4]) > 0.5 * car_sim.PRIOR_SPREAD_STEERING   # δ is perturbed
    policy = car_sim.ocp_policy(cfg, np.random.default_rng(0), sol)
    assert policy.inputs.shape == (cfg.n_basis, 5)


def test_the_rollout_of_a_policy_is_the_controller_rollout_of_the_same_policy():
    world = car_sim.sigma_c_world(REAR)
    policy = car_sim.ocp_policy(REAR, np.random.default_rng(0))
    a = world.rollout(policy, 12, np.random.default_rng(3))
    b = world.rollout_controller(lambda k, names, s: policy(world.observe(names, s)), 12,
                                 np.random.default_rng(3))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)


def test_the_tracking_law_replays_the_solution_and_feeds_back_deviations():
    sol = car_sim.ocp_solution(REAR)
    names, xs, us, gains = car_sim._tracking(sol, REAR)
    law = car_sim.tracking_law(sol, REAR)
    col = sol.problem.control_names.index("steering")
    # on the solution's own states the law gives the solution's commands
    for k in (0, 7, len(us) - 1):
        np.testing.assert_allclose(law(k, names, xs[k]), us[k, [col]], rtol=0, atol=1e-12)
    # a deviation in the steering angle is fed back unless the law leaves it out
    d = names.index("delta")
    off = xs[5].copy()
    off[d] += 0.02
    without = car_sim.tracking_law(sol, REAR, without=("delta",))
    np.testing.assert_allclose(without(5, names, off), us[5, [col]], atol=1e-12)
    expected = np.clip(us[5, col] - gains[5, col, d] * 0.02, -1.0, 1.0)
    np.testing.assert_allclose(law(5, names, off), [expected], atol=1e-12)
    with pytest.raises(KeyError, match="not states"):
        car_sim.tracking_law(sol, REAR, without=("beta",))


def test_the_tracking_table_holds_the_solution_in_sigma_s():
    """The solution's own tracking law executed in Σs costs what the solution costs (within its
    initial states' noise); the table has a row per law and world."""
    t = car_sim.tracking_table(REAR, 2, worlds={"Σs": None})
    assert list(t["law"]) == list(car_sim.TRACKING_VARIANTS)
    full = t[t["law"] == "tracking law"].iloc[0]
    assert full["cost / OCP"] == pytest.approx(1.0, abs=0.05)
    with pytest.raises(ValueError, match="positive integer"):
        car_sim.tracking_table(REAR, 0)
    stationary = t[t["law"] == "stationary tracking law"].iloc[0]
    assert stationary["cost / OCP"] == pytest.approx(1.0, abs=0.05)


def test_the_stationary_law_takes_the_nearest_step_whatever_the_time():
    sol = car_sim.ocp_solution(REAR)
    names, xs, us, gains = car_sim._tracking(sol, REAR)
    law = car_sim.tracking_law(sol, REAR, stationary=True)
    col = sol.problem.control_names.index("steering")
    # on the solution's state of step 9, asked at any time, the law gives step 9's command
    for k in (0, 9, 40):
        np.testing.assert_allclose(law(k, names, xs[9]), us[9, [col]], rtol=0, atol=1e-12)
    timed = car_sim.tracking_law(sol, REAR)
    assert not np.allclose(timed(0, names, xs[9]), us[9, [col]])
    with pytest.raises(ValueError, match="command_noise"):
        car_sim.prior_refine_samples(sol, REAR, np.random.default_rng(0), -0.1)
    X, U = car_sim.prior_refine_samples(sol, REAR, np.random.default_rng(0), 0.0)
    assert X.shape == (car_sim.PRIOR_REFINE_EPISODES * REAR.H, 4) and U.shape == (len(X), 1)


def test_the_prior_fit_option_is_checked_and_keeps_the_paper_fit_out_of_keys():
    with pytest.raises(ValueError, match="prior_fit"):
        car_sim.CarStudyConfig(prior_fit="best")
    assert "prior_fit" not in car_sim._cfg_key(REAR)
    assert car_sim._cfg_key(replace(REAR, prior_fit="refined"))["prior_fit"] == "refined"


def test_the_refined_prior_reproduces_the_rear_drive_solution_in_sigma_s():
    """The paper's recipe alone does not hold the open-loop unstable rear-drive drift in Σs; the
    refined fit (every parameter of the network fitted to the stationary tracking law) does."""
    sol = car_sim.ocp_solution(REAR)
    worlds = {"Σs": None}
    paper = car_sim.prior_table(REAR, 3, worlds=worlds, solution=sol).iloc[1]
    refined = car_sim.prior_table(replace(REAR, prior_fit="refined"), 3, worlds=worlds,
                                  solution=sol).iloc[1]
    assert refined["cost / OCP"] < 1.05
    assert refined["cost / OCP"] < paper["cost / OCP"]
