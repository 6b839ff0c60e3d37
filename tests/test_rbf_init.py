"""RBF policy initialised from the drift optimal-control solution (paper §III)."""

import numpy as np
import pytest

from drift.mm.policy import RBFPolicy
from drift.ocp import LGR, solve
from drift.ocp.rbf_init import (
    as_controller,
    discretize,
    policy_actions,
    rbf_from_solution,
)
from drift.ocp.tasks import drift_task, sigma_s_model, turning_task
from drift.vehicle import simulate

STATES = ("vx", "vy", "r", "omega")
ACTIONS = ("steering",)


@pytest.fixture(scope="module")
def drift_solution():
    return solve(drift_task(), LGR.graded(30, 4))


@pytest.fixture(scope="module")
def policy(drift_solution):
    return rbf_from_solution(drift_solution, STATES, ACTIONS, n_basis=20,
                             rng=np.random.default_rng(0))


def test_policy_reproduces_the_optimal_actions_along_the_optimal_trajectory(drift_solution,
                                                                           policy):
    assert isinstance(policy, RBFPolicy) and policy.squash == "gSin"
    assert policy.inputs.shape == (20, 4) and policy.targets.shape == (20, 1)
    np.testing.assert_array_equal(policy.max_u, [1.0])
    samples = discretize(drift_solution, STATES, ACTIONS)
    assert samples.X.shape == (61, 4)
    u = policy_actions(policy, samples.X)
    rmse = np.sqrt(np.mean((u[:, 0] - samples.U[:, 0]) ** 2))
    assert rmse < 0.01  # measured 0.0026 (steering command units)
    assert np.all(np.abs(u) <= 1.0)
    # centres lie within the range of the discretized states
    assert np.all(policy.inputs >= samples.X.min(axis=0) - 1e-9)
    assert np.all(policy.inputs <= samples.X.max(axis=0) + 1e-9)


def test_closed_loop_policy_on_sigma_s_drives_into_the_target_drift(drift_solution, policy):
    problem = drift_solution.problem
    eq = problem.info["target"]
    controller = as_controller(policy, STATES, ACTIONS, {"throttle": problem.info["throttle"]})
    traj = simulate(sigma_s_model(), {"vx": 0.0, "vy": 0.0, "r": 0.0, "omega": 0.0}, controller,
                    steps=60)
    X = np.column_stack([getattr(traj, s) for s in STATES])
    rmse = np.sqrt(np.mean((X - drift_solution.sample(traj.time)[0][:, :4]) ** 2, axis=0))
    assert rmse[0] < 0.06 and rmse[1] < 0.03 and rmse[2] < 0.1  # measured 0.033, 0.013, 0.057
    end = X[-1]
    target = eq.state.to_array(STATES)
    assert abs(end[0] - target[0]) < 0.1 and abs(end[1] - target[1]) < 0.05
    assert abs(end[2] - target[2]) < 0.1
    assert np.degrees(np.arctan2(end[1], end[0])) > 25.0  # a drift: large sideslip


def test_initialization_is_reproducible_and_checks_its_arguments(drift_solution, policy):
    again = rbf_from_solution(drift_solution, STATES, ACTIONS, n_basis=20,
                              rng=np.random.default_rng(0))
    np.testing.assert_array_equal(again.params, policy.params)
    with pytest.raises(ValueError, match="n_basis"):
        rbf_from_solution(drift_solution, STATES, ACTIONS, 500, np.random.default_rng(0))
    with pytest.raises(KeyError, match="unknown state"):
        rbf_from_solution(drift_solution, ("vx", "beta"), ACTIONS, 5, np.random.default_rng(0))
    with pytest.raises(KeyError, match="unknown control"):
        rbf_from_solution(drift_solution, STATES, ("brake",), 5, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        rbf_from_solution(drift_solution, STATES, ACTIONS, 5, 0)
    with pytest.raises(ValueError, match="extra must be"):
        rbf_from_solution(drift_solution, STATES, ACTIONS, 5, np.random.default_rng(0),
                          extra=(np.zeros((3, 2)), np.zeros((3, 1))))
    with pytest.raises(KeyError, match="neither policy actions nor fixed"):
        as_controller(policy, STATES, ACTIONS)


def test_extra_samples_shape_the_policy(drift_solution):
    """Extra (state, action) samples enter the fit: a constant action of 0.5 taught at states
    beyond the optimal trajectory is reproduced there, the optimal actions stay."""
    samples = discretize(drift_solution, STATES, ACTIONS)
    far = samples.X[-10:] * np.array([1.0, 1.0, 1.0, 0.7])   # wheels 30 % slower
    taught = np.full((10, 1), 0.5)
    policy = rbf_from_solution(drift_solution, STATES, ACTIONS, n_basis=30,
                               rng=np.random.default_rng(1), extra=(far, taught))
    assert np.max(np.abs(policy_actions(policy, far)[:, 0] - 0.5)) < 0.05
    u = policy_actions(policy, samples.X)
    assert np.sqrt(np.mean((u[:, 0] - samples.U[:, 0]) ** 2)) < 0.02


def test_turning_solution_gives_a_two_action_policy():
    """Both commands of the turning task (paper Fig 7), with the heading as an input."""
    solution = solve(turning_task(), LGR(20, 3))
    names = STATES + ("psi",)
    policy = rbf_from_solution(solution, names, ("steering", "throttle"), n_basis=20,
                               rng=np.random.default_rng(0))
    assert policy.targets.shape == (20, 2) and policy.hyp.shape == (7, 2)
    samples = discretize(solution, names, ("steering", "throttle"))
    u = policy_actions(policy, samples.X)
    rmse = np.sqrt(np.mean((u - samples.U) ** 2, axis=0))
    # measured 0.026, 0.036: the turn ends in the steady straight run, its throttle dropping from
    # full to the run's 0.34 within the last steps, a corner 20 centres round off
    assert np.all(rmse < 0.05)
