"""Steady circles and drifts: residuals, branches, eigenvalues, and the DART drift logs."""

import numpy as np
import pytest

from drift.vehicle import (NP, NoEquilibriumError, State, linearize, sigma_c, sigma_s, simulate,
                           solve_equilibrium)
from drift.vehicle.equilibrium import saturation_slip_angle

POSE0 = dict(x=0.0, y=0.0, psi=0.0)


@pytest.fixture(scope="module")
def drift_08():
    """Σs (4WD DART car) drifting on the paper's 0.8 m circle at full throttle."""
    return solve_equilibrium(sigma_s(), radius=0.8, throttle=1.0, branch="drift")


@pytest.fixture(scope="module")
def rwd_drift():
    """The same car driven at the rear only, drifting at 2 m/s on the 0.8 m circle."""
    return solve_equilibrium(sigma_s().with_effect("rear_drive"), radius=0.8, speed=2.0,
                             branch="drift")


def hold_still(eq, seconds=1.0):
    steps = int(round(seconds / 0.05))
    x0 = {**eq.state.as_dict(), **POSE0}
    return simulate(eq.model, x0, np.tile([eq.steering, eq.throttle], (steps, 1)))


def test_drift_equilibrium_solves_the_equations_on_the_requested_circle(drift_08):
    eq = drift_08
    assert eq.residual < 1e-8
    assert eq.radius == pytest.approx(0.8, rel=1e-9)
    assert eq.state.r == pytest.approx(-eq.speed / 0.8, rel=1e-9)  # clockwise (direction=-1)
    assert eq.throttle == 1.0 and -1.0 <= eq.steering <= 1.0
    traj = hold_still(eq)
    n = len(eq.model.state_names)
    np.testing.assert_allclose(traj.states[:, :n], np.tile(eq.state.to_array(), (21, 1)),
                               atol=1e-6)


def test_drift_branch_has_large_sideslip_and_a_saturated_spinning_rear(drift_08):
    eq = drift_08
    q = eq.model.quantities(eq.state, (eq.steering, eq.throttle))
    assert eq.sideslip > np.radians(20.0)  # velocity points out of the turn (r < 0, vy > 0)
    assert abs(q.alpha_r) > saturation_slip_angle(q.tire_r)
    assert eq.wheel_surface_speed > 1.3 * eq.state.vx  # power-on: the wheels spin
    normal_speed = solve_equilibrium(sigma_s(), radius=0.8, speed=1.0, branch="normal")
    assert abs(normal_speed.sideslip) < np.radians(10.0)


def test_four_wheel_drive_drift_steers_into_the_turn_and_is_open_loop_stable(drift_08):
    """The DART car is 4WD: its spinning front wheels pull the nose into the turn, so it
    holds the drift with the wheels turned into the turn (the DART drift logs: full
    right lock on a clockwise circle) and the drift is stable at fixed commands."""
    eq = drift_08
    assert not eq.countersteer and eq.delta < 0 and eq.state.r < 0
    assert eq.stable
    x0 = {**eq.state.replace(vy=eq.state.vy + 0.05).as_dict(), **POSE0}
    traj = simulate(eq.model, x0, np.tile([eq.steering, eq.throttle], (60, 1)))
    assert abs(traj.vy[-1] - eq.state.vy) < 0.05 * 0.2


def test_rear_drive_drift_countersteers_and_is_unstable(rwd_drift):
    eq = rwd_drift
    assert eq.residual < 1e-8 and eq.speed == pytest.approx(2.0, rel=1e-12)
    assert eq.sideslip > np.radians(20.0)
    assert eq.countersteer and eq.delta > 0  # wheels point out of the clockwise turn
    growing = eq.eigenvalues[eq.eigenvalues.real > 0]
    assert len(growing) == 1 and np.isreal(growing[0])
    # the simulation leaves the equilibrium along the unstable mode at rate lambda
    lam = growing[0].real
    w, v = np.linalg.eig(eq.A)
    mode = np.real(v[:, np.argmax(w.real)])
    mode = mode / np.max(np.abs(mode))
    start = {**State.from_array(eq.model.state_names, eq.state.to_array() + 1e-6 * mode).as_dict(),
             **POSE0}
    t = 0.3
    traj = simulate(eq.model, start, np.tile([eq.steering, eq.throttle], (6, 1)))
    gap = traj.states[-1, :4] - eq.state.to_array()
    growth = np.linalg.norm(gap) / np.linalg.norm(1e-6 * mode)
    assert growth == pytest.approx(np.exp(lam * t), rel=0.1)


def test_speed_given_finds_both_branches_with_the_normal_one_stable(rwd_drift):
    normal = solve_equilibrium(rwd_drift.model, radius=0.8, speed=2.0, branch="normal")
    assert abs(normal.sideslip) < np.radians(5.0) < rwd_drift.sideslip
    assert normal.stable and not normal.countersteer
    assert normal.throttle < rwd_drift.throttle


def test_slow_circle_is_the_kinematic_one():
    eq = solve_equilibrium(sigma_s(), radius=0.8, speed=0.5, branch="normal")
    p = eq.model.params
    # zero slip at both axles: beta = -asin(lr / R) and tan(delta) = l tan(|beta|) / lr
    beta_k = -np.arcsin(p.lr / 0.8)
    assert eq.sideslip == pytest.approx(beta_k, abs=np.radians(0.5))
    assert abs(eq.delta) == pytest.approx(np.arctan(p.wheelbase * np.tan(-beta_k) / p.lr), rel=0.03)
    assert eq.stable


def test_jacobian_and_eigenvalues_match_complex_step_of_the_numpy_code(drift_08):
    eq = drift_08
    x = eq.state.to_array(eq.model.state_names)
    u = np.array([eq.steering, eq.throttle])
    cols = []
    for i in range(len(x)):
        xi = x.astype(complex)
        xi[i] += 1e-30j
        cols.append(np.imag(eq.model.rhs_vector(xi, u, NP)) / 1e-30)
    A_cs = np.array(cols).T
    np.testing.assert_allclose(eq.A, A_cs, rtol=1e-12, atol=1e-12 * np.max(np.abs(A_cs)))
    np.testing.assert_allclose(np.sort_complex(eq.eigenvalues),
                               np.sort_complex(np.linalg.eigvals(A_cs)), rtol=1e-9)
    A2, B2 = linearize(eq.model, eq.state, u)
    np.testing.assert_array_equal(A2, eq.A)
    assert B2.shape == (4, 2)


def test_servo_lag_does_not_move_the_steady_state(drift_08):
    """At a steady state the servo has caught up: delta is the steering map of the command."""
    lagged = solve_equilibrium(sigma_c().model, radius=0.8, throttle=1.0, branch="drift")
    assert lagged.state.delta == pytest.approx(drift_08.delta, abs=1e-9)
    np.testing.assert_allclose(lagged.state.to_array(("vx", "vy", "r", "omega")),
                               drift_08.state.to_array(), rtol=1e-8)
    assert lagged.steering == pytest.approx(drift_08.steering, abs=1e-9)


def test_dart_commands_give_the_logged_kind_of_drift():
    """DART logs, full right lock and full throttle: vx 0.68, vy 0.75-0.80, r -3.7, wheel
    surface speed 3.18 m/s, sideslip about 50 deg, held for 20 s at constant commands.
    Σs (lab-floor tire fits, no load transfer) gets the velocities and the sideslip and
    holds the drift without feedback, but turns too fast (see the module report)."""
    eq = solve_equilibrium(sigma_s(), radius=None, steering=-1.0, throttle=1.0)
    assert eq.residual < 1e-8 and eq.stable
    assert np.radians(40.0) < eq.sideslip < np.radians(60.0)
    assert eq.state.vx == pytest.approx(0.68, abs=0.15)
    assert eq.state.vy == pytest.approx(0.78, abs=0.15)
    slip_ratio = (eq.wheel_surface_speed - eq.state.vx) / eq.wheel_surface_speed
    assert slip_ratio == pytest.approx(0.79, abs=0.1)
    assert eq.state.r < -3.7  # the model's yaw rate is too high: an effect is missing


def test_bad_requests_raise_clear_errors():
    model = sigma_s()
    with pytest.raises(ValueError, match="exactly two"):
        solve_equilibrium(model, radius=0.8)
    with pytest.raises(ValueError, match="exactly two"):
        solve_equilibrium(model, radius=0.8, speed=1.0, throttle=0.5)
    with pytest.raises(ValueError, match="radius must be > 0"):
        solve_equilibrium(model, radius=-1.0, speed=1.0)
    with pytest.raises(ValueError, match="throttle = 1.5 is outside"):
        solve_equilibrium(model, throttle=1.5)
    with pytest.raises(ValueError, match="branch must be"):
        solve_equilibrium(model, speed=1.0, branch="sideways")
    with pytest.raises(ValueError, match="direction must be"):
        solve_equilibrium(model, speed=1.0, direction=0)
    with pytest.raises(NoEquilibriumError, match="no physical drift equilibrium"):
        solve_equilibrium(model, radius=0.8, speed=6.0)  # beyond the motor's free speed
