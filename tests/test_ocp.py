"""Optimal control: transcriptions against closed-form answers, solver errors, the car tasks on Σs."""

import itertools

import casadi
import numpy as np
import pytest

from drift.ocp import (
    LGR,
    OCPDefinitionError,
    OCProblem,
    OCPSolveError,
    Trapezoid,
    lagrange_basis,
    radau_nodes,
    solve,
)
from drift.ocp.tasks import drift_task, replay, turning_task

X2, U1, X1, TS = (casadi.SX.sym("x", 2), casadi.SX.sym("u", 1), casadi.SX.sym("x", 1),
                  casadi.SX.sym("T"))
DOUBLE_INTEGRATOR = casadi.Function("f", [X2, U1], [casadi.vertcat(X2[1], U1)])
TO_ONE_AT_REST = casadi.Function("g", [X2], [X2 - casadi.DM([1.0, 0.0])])


def min_energy(t_final=1.0):
    """min int u^2, x'' = u, (0, 0) -> (1, 0) in T = 1: u = 6 - 12 t, x = 3t^2 - 2t^3, J = 12."""
    return OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-100.0], [100.0],
                     running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]),
                     terminal_constraint=TO_ONE_AT_REST, t_final=t_final, name="min energy")


def lq(T=2.0):
    """min 1/2 int (x^2 + u^2), x' = u, x(0) = 1, x(T) free:
    x = cosh(T - t)/cosh T, u = -sinh(T - t)/cosh T, J = tanh(T)/2 (smooth, not polynomial)."""
    return OCProblem(casadi.Function("f", [X1, U1], [U1]), ("x",), ("u",), [1.0], [-10.0], [10.0],
                     running_cost=casadi.Function("L", [X1, U1], [0.5 * (X1 ** 2 + U1 ** 2)]),
                     t_final=T, name="lq")


def lq_errors(solution, T=2.0):
    t = np.linspace(0.0, T, 201)
    x, u = solution.sample(t)
    return (abs(solution.objective - 0.5 * np.tanh(T)),
            np.max(np.abs(x[:, 0] - np.cosh(T - t) / np.cosh(T))),
            np.max(np.abs(u[:, 0] + np.sinh(T - t) / np.cosh(T))))


def test_radau_matrices_are_exact_for_polynomials():
    """D differentiates degree-N polynomials exactly; the weights integrate degree 2N-2."""
    for N in (1, 2, 3, 5):
        tau, D, w = radau_nodes(N)
        assert tau[0] == 0.0 and tau[-1] == pytest.approx(1.0, abs=1e-14)
        p = np.polynomial.Polynomial(np.arange(1.0, N + 2))  # degree N
        np.testing.assert_allclose(D @ p(tau), p.deriv()(tau[1:]), rtol=1e-10, atol=1e-10)
        q = np.polynomial.Polynomial(np.linspace(-1.0, 2.0, 2 * N - 1))  # degree 2N-2
        assert w @ q(tau[1:]) == pytest.approx(q.integ()(1.0) - q.integ()(0.0), rel=1e-12)
    B = lagrange_basis([0.0, 0.5, 1.0], [0.25])
    np.testing.assert_allclose(B, [[0.375, 0.75, -0.125]])


def test_min_energy_double_integrator_lgr_is_exact():
    sol = solve(min_energy(), LGR(4, 3))
    assert sol.status == "Solve_Succeeded" and sol.iterations > 0 and sol.solve_time_s > 0
    t = np.linspace(0.0, 1.0, 101)
    x, u = sol.sample(t)
    # the answer is a cubic in t: degree-3 collocation represents it exactly
    assert sol.objective == pytest.approx(12.0, abs=1e-8)
    np.testing.assert_allclose(u[:, 0], 6 - 12 * t, atol=1e-7)
    np.testing.assert_allclose(x[:, 0], 3 * t ** 2 - 2 * t ** 3, atol=1e-9)
    np.testing.assert_allclose(x[:, 1], 6 * t - 6 * t ** 2, atol=1e-8)


def test_min_energy_double_integrator_trapezoid_is_second_order():
    errors = []
    for M in (20, 40):
        sol = solve(min_energy(), Trapezoid(M))
        t = sol.control_times
        x = sol.sample(np.linspace(0.0, 1.0, 101))[0]
        np.testing.assert_allclose(x[:, 0], 3 * np.linspace(0, 1, 101) ** 2
                                   - 2 * np.linspace(0, 1, 101) ** 3, atol=1e-3)
        # interior control nodes are O(h^2); the two end nodes only O(h) (known trapezoid defect)
        interior = np.abs(sol.controls[1:-1, 0] - (6 - 12 * t[1:-1]))
        assert interior.max() < 6.0 / M ** 2 * 10
        errors.append(abs(sol.objective - 12.0))
    assert errors[1] < 0.05
    assert 3.5 < errors[0] / errors[1] < 4.5  # halving h quarters the error


def test_lgr_converges_spectrally_in_degree_and_algebraically_in_intervals():
    by_degree = [lq_errors(solve(lq(), LGR(2, N))) for N in (2, 3, 4, 5, 6)]
    for coarse, fine in itertools.pairwise(by_degree):
        assert fine[0] < coarse[0] / 10 and fine[1] < coarse[1] / 10
    assert by_degree[-1][0] < 1e-10 and by_degree[-1][1] < 1e-7 and by_degree[-1][2] < 1e-5
    by_mesh = [lq_errors(solve(lq(), LGR(K, 2)))[0] for K in (4, 8, 16)]
    # degree-2 Radau: objective error O(h^3)
    assert by_mesh[0] / by_mesh[1] > 6 and by_mesh[1] / by_mesh[2] > 6
    trap = lq_errors(solve(lq(), Trapezoid(40)))
    assert trap[0] < 5e-4 and trap[1] < 1e-3


def test_min_time_bang_bang_with_free_final_time():
    """x'' = u, |u| <= 1, (0, 0) -> (1, 0) in minimum time: T = 2, u = +1 then -1."""
    problem = OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-1.0], [1.0],
                        terminal_cost=casadi.Function("phi", [X2, TS], [TS]),
                        terminal_constraint=TO_ONE_AT_REST, t_bounds=(0.5, 5.0), t_guess=1.0)
    for transcription in (LGR(20, 3), Trapezoid(80)):
        sol = solve(problem, transcription)
        assert sol.t_final == pytest.approx(2.0, abs=1e-3)
        u = sol.sample(np.array([0.3, 0.7, 1.3, 1.7]))[1][:, 0]
        np.testing.assert_allclose(u, [1, 1, -1, -1], atol=1e-3)


def test_failed_solves_raise_with_ipopt_status():
    # |u| <= 1 cannot bring the car to pos 10 in 1 s
    far = OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-1.0], [1.0],
                    running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]),
                    terminal_constraint=casadi.Function("g", [X2], [X2[0] - 10.0]), t_final=1.0,
                    name="unreachable")
    with pytest.raises(OCPSolveError, match="unreachable") as info:
        solve(far, LGR(4, 3))
    assert info.value.return_status in ("Infeasible_Problem_Detected",
                                        "Restoration_Failed", "Local_Infeasibility")
    assert info.value.iterations >= 0
    with pytest.raises(OCPSolveError, match="Maximum_Iterations_Exceeded") as info:
        solve(lq(), LGR(4, 3), max_iter=1)
    assert info.value.return_status == "Maximum_Iterations_Exceeded"


def test_bad_problems_and_requests_are_named():
    with pytest.raises(OCPDefinitionError, match="x0 must have 2 entries"):
        OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0], [-1.0], [1.0],
                  running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]), t_final=1.0)
    with pytest.raises(OCPDefinitionError, match="dynamics input 0"):
        OCProblem(DOUBLE_INTEGRATOR, ("pos",), ("u",), [0.0], [-1.0], [1.0],
                  running_cost=casadi.Function("L", [X1, U1], [U1 ** 2]), t_final=1.0)
    with pytest.raises(OCPDefinitionError, match="not NaN|finite"):
        OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, np.nan], [-1.0], [1.0],
                  running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]), t_final=1.0)
    with pytest.raises(OCPDefinitionError, match="t_bounds"):
        OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-1.0], [1.0],
                  running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]))
    with pytest.raises(OCPDefinitionError, match="no cost"):
        OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-1.0], [1.0],
                  t_final=1.0)
    with pytest.raises(ValueError, match="degree"):
        LGR(4, 0)
    with pytest.raises(ValueError, match="mesh"):
        LGR(2, 3, mesh=(0.0, 0.7, 0.5))
    sol = solve(min_energy(), LGR(2, 3))
    with pytest.raises(ValueError, match=r"\[0, T"):
        sol.sample([1.5])
    with pytest.raises(KeyError, match="neither a state"):
        sol.column("speed", [0.5])
    with pytest.raises(ValueError, match="hold"):
        sol.controls_at_rate(0.05, hold="end")
    with pytest.raises(ValueError, match="replay needs controls"):
        replay(sol)
    # zero-order hold rows: midpoint vs start of each 0.25 s step of u = 6 - 12 t
    np.testing.assert_allclose(sol.controls_at_rate(0.25)[:, 0], 6 - 12 * (0.125 + 0.25 * np.arange(4)),
                               atol=1e-6)
    np.testing.assert_allclose(sol.controls_at_rate(0.25, "start")[:, 0],
                               6 - 12 * 0.25 * np.arange(4), atol=1e-6)


# --------------------------------------------------------------------------- car tasks on Σs

@pytest.fixture(scope="module")
def drift_solution():
    return solve(drift_task(), LGR.graded(30, 4))


def test_drift_task_reaches_the_target_drift_and_replays_on_sigma_s(drift_solution):
    sol = drift_solution
    eq = sol.problem.info["target"]
    assert sol.status == "Solve_Succeeded" and sol.solve_time_s < 20.0
    assert eq.branch == "drift" and eq.sideslip > np.radians(20.0)
    x_end = sol.sample([2.0, 3.0])[0]
    target = eq.state.to_array(sol.problem.state_names)
    np.testing.assert_allclose(x_end[0, :3], target[:3], atol=0.05)  # close after 2 s
    np.testing.assert_allclose(x_end[1, :3], target[:3], atol=0.01)  # on it at T = 3 s
    u = sol.controls_at_rate(0.05)
    assert u.shape == (60, 2) and np.all(u[:, 1] == sol.problem.info["throttle"])
    assert u[0, 0] < -0.9  # steer into the clockwise turn first
    assert np.std(u[-20:, 0]) < 0.01 and u[-1, 0] == pytest.approx(eq.steering, abs=0.01)
    # the 20 Hz zero-order-hold playback on Σs follows the collocated trajectory
    gap = replay(sol).max_gap
    assert gap["vx"] < 0.01 and gap["vy"] < 0.01 and gap["r"] < 0.1 and gap["omega"] < 1.0


def test_drift_task_trapezoid_agrees_with_lgr(drift_solution):
    trap = solve(drift_task(), Trapezoid(60))
    assert trap.status == "Solve_Succeeded"
    t = np.linspace(0.5, 3.0, 11)
    np.testing.assert_allclose(trap.sample(t)[0][:, :3], drift_solution.sample(t)[0][:, :3],
                               atol=0.05)
    assert trap.objective == pytest.approx(drift_solution.objective, rel=0.15)


def test_turning_task_turns_around_in_minimum_time():
    problem = turning_task()
    lgr = solve(problem, LGR(20, 3))
    trap = solve(problem, Trapezoid(60))
    for sol in (lgr, trap):
        assert sol.status == "Solve_Succeeded" and sol.solve_time_s < 20.0
        end = dict(zip(problem.state_names, sol.states[-1]))
        assert end["vx"] == pytest.approx(3.0, abs=1e-6) and abs(end["vy"]) < 1e-6
        assert end["psi"] == pytest.approx(np.pi, abs=1e-6)
        world_vx = end["vx"] * np.cos(end["psi"]) - end["vy"] * np.sin(end["psi"])
        assert world_vx == pytest.approx(-3.0, abs=1e-6)
    assert 0.5 < lgr.t_final < 3.0
    assert trap.t_final == pytest.approx(lgr.t_final, rel=0.02)
    assert np.max(np.abs(lgr.controls)) <= 1.0 + 1e-9
    played = replay(lgr)
    assert played.max_gap["psi"] < 0.05 and played.max_gap["vx"] < 0.05


def test_steering_rate_limit_is_respected():
    sol = solve(drift_task(steering_rate_max=4.0), LGR(15, 3))
    rates = np.diff(sol.controls[:, 0]) / np.diff(sol.control_times)
    assert np.max(np.abs(rates)) <= 4.0 + 1e-6
    assert np.max(np.abs(rates)) > 3.9  # the limit is active when leaving full lock


def test_held_controls_are_a_zero_order_hold():
    """One control value per step of T / steps: constant within a step, a cost no lower than
    the smooth optimum's (min energy, J = 12)."""
    sol = solve(min_energy(), LGR.held(10, 3))
    assert sol.controls.shape == (10, 1)
    np.testing.assert_allclose(sol.control_times, np.arange(10) / 10)
    u = sol.sample(np.array([0.01, 0.05, 0.099, 0.1, 0.55, 1.0]))[1][:, 0]
    assert u[0] == u[1] == u[2] and u[3] != u[2] and u[-1] == sol.controls[-1, 0]
    np.testing.assert_array_equal(sol.controls_at_rate(0.1)[:, 0], sol.controls[:, 0])
    assert 12.0 < sol.objective < 12.5
    np.testing.assert_allclose(sol.sample([1.0])[0][0], [1.0, 0.0], atol=1e-9)
    with pytest.raises(ValueError, match="hold"):
        LGR(10, 3, hold=3)


def test_turn_held_at_20_hz_ends_in_the_straight_run_its_final_commands_hold():
    from drift.ocp import episode, solve_min_time_held

    problem = turning_task()
    smooth = solve(problem, LGR(20, 3))
    held = solve_min_time_held(problem, 0.05)
    k = int(round(held.t_final / 0.05))
    assert held.t_final == pytest.approx(0.05 * k, abs=1e-12) and held.t_final >= smooth.t_final
    assert held.t_final < smooth.t_final + 0.1 and held.controls.shape == (k, 2)
    run = problem.info["straight"]
    for sol in (smooth, held):
        end = dict(zip(problem.state_names, sol.states[-1]))
        assert end["omega"] == pytest.approx(run.state.omega, rel=1e-6)
        assert abs(end["delta"]) < 1e-8 and end["psi"] == pytest.approx(np.pi, abs=1e-8)
        np.testing.assert_allclose(sol.sample([sol.t_final])[1][0], problem.info["final_commands"],
                                   atol=1e-8)
    t, x, u = episode(held, 0.05, 60)
    assert x.shape == (61, problem.n_states) and u.shape == (60, 2)
    after = t > held.t_final + 1e-9
    moving = [problem.index("x"), problem.index("y")]
    still = [i for i in range(problem.n_states) if i not in moving]
    np.testing.assert_allclose(x[after][:, still], np.tile(held.states[-1, still], (after.sum(), 1)))
    np.testing.assert_allclose(np.diff(x[after][:, problem.index("x")]), -3.0 * 0.05, atol=1e-6)
    np.testing.assert_allclose(u[k:], np.tile(problem.info["final_commands"], (60 - k, 1)),
                               atol=1e-12)
    with pytest.raises(ValueError, match="fixed final time"):
        solve_min_time_held(drift_task(), 0.05)


def test_an_episode_past_an_unsteady_end_is_refused(drift_solution):
    """The drift solution ends close to, not on, its equilibrium: holding its final commands is
    not the solution, and the episode says so instead of inventing a steady state."""
    from drift.ocp import episode

    t, x, u = episode(drift_solution, 0.05)
    assert len(t) == 61 and len(u) == 60
    with pytest.raises(ValueError, match="does not hold x"):
        episode(drift_solution, 0.05, 70)


def test_a_terminal_constraint_may_pin_the_final_control():
    g = casadi.Function("g", [X2, U1], [casadi.vertcat(X2 - casadi.DM([1.0, 0.0]), U1 + 2.0)])
    problem = OCProblem(DOUBLE_INTEGRATOR, ("pos", "vel"), ("u",), [0.0, 0.0], [-100.0], [100.0],
                        running_cost=casadi.Function("L", [X2, U1], [U1 ** 2]),
                        terminal_constraint=g, t_final=1.0)
    assert problem.terminal_control
    for transcription in (LGR(8, 3), Trapezoid(40)):
        sol = solve(problem, transcription)
        assert sol.sample([1.0])[1][0, 0] == pytest.approx(-2.0, abs=1e-8)
        np.testing.assert_allclose(sol.states[-1], [1.0, 0.0], atol=1e-8)
    assert not min_energy().terminal_control
