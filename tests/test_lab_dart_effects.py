"""The large-slip effects added for the real DART drift (issue 18): kinetic friction, motor lag.

Both are off in every built-in world; each is checked against its equation.
"""

import numpy as np
import pytest

from drift.vehicle import EFFECTS, Input, State, VehicleParams, sigma_s, simulate
from drift.vehicle.backend import CA
from drift.vehicle.model import vehicle_rhs
from drift.vehicle.worlds import SIGMA_C_EFFECTS, SIGMA_S_EFFECTS

R_W = VehicleParams().wheel_radius
# the real drift's operating point: car at about 0.6 m/s forward, 0.75 m/s sideways, wheels at 3.2 m/s
DRIFT = dict(vx=0.6, vy=0.75, r=-3.6, omega=3.2 / R_W)
CRUISE = dict(vx=2.0, vy=0.0, r=0.0, omega=2.0 / R_W)


def test_new_effects_are_registered_and_off_in_every_world():
    for name in ("kinetic_friction", "motor_lag"):
        assert name in EFFECTS
        assert name not in SIGMA_S_EFFECTS and name not in SIGMA_C_EFFECTS
        assert not sigma_s().has_effect(name)


def _q(model, x, u=(-1.0, 1.0)):
    state = model.initial_state(x, u)
    return vehicle_rhs(state, Input(*u), model.params, model.effects, np)


def test_kinetic_friction_scales_both_coefficients_by_the_sliding_speed_law():
    base = sigma_s()
    k, v_slide = 0.4, 0.8
    on = base.with_effect("kinetic_friction", kinetic_ratio=k, v_slide=v_slide)
    _, q0 = _q(base, DRIFT)
    _, q1 = _q(on, DRIFT)
    for mu0, mu1, kappa, alpha, vref in ((q0.mu_f, q1.mu_f, q0.kappa_f, q0.alpha_f, q0.vref_f),
                                         (q0.mu_r, q1.mu_r, q0.kappa_r, q0.alpha_r, q0.vref_r)):
        slide = vref * np.hypot(kappa, np.tan(alpha))
        f = k + (1 - k) / (1 + (slide / v_slide) ** 2)
        np.testing.assert_allclose(mu1, (mu0[0] * f, mu0[1] * f), rtol=1e-9)
        assert f < 0.6                                     # a fast-sliding patch grips much less
    # the force keeps its direction (along the slip velocity with combined slip)
    np.testing.assert_allclose(np.arctan2(q1.mu_r[1], q1.mu_r[0]),
                               np.arctan2(q0.mu_r[1], q0.mu_r[0]), rtol=1e-12)


def test_kinetic_friction_leaves_grip_driving_almost_unchanged_and_is_neutral_at_ratio_one():
    base = sigma_s()
    U = np.tile([0.1, 0.3], (20, 1))
    ref = simulate(base, CRUISE, U).states
    neutral = simulate(base.with_effect("kinetic_friction", kinetic_ratio=1.0), CRUISE, U).states
    np.testing.assert_allclose(neutral, ref, rtol=1e-12, atol=1e-12)
    # small sliding speeds: the factor is 1 to second order
    _, q = _q(base.with_effect("kinetic_friction", v_slide=1.0), CRUISE, (0.0, 0.0))
    _, q0 = _q(base, CRUISE, (0.0, 0.0))
    np.testing.assert_allclose(q.mu_r, q0.mu_r, rtol=1e-6, atol=1e-9)


def test_kinetic_friction_lowers_the_pull_of_a_spinning_wheel_on_the_car():
    _, q0 = _q(sigma_s(), DRIFT)
    _, q1 = _q(sigma_s().with_effect("kinetic_friction", kinetic_ratio=0.3, v_slide=0.5), DRIFT)
    # the rear wheel's forward pull on the car (N) is smaller: dragged less toward the wheel speed
    assert 0 < q1.fx_r < q0.fx_r
    assert abs(q1.fy_r) < abs(q0.fy_r)


def test_motor_lag_follows_a_throttle_step_as_a_first_order_lag():
    tau = 0.2
    model = sigma_s().with_effect("motor_lag", tau=tau)
    x = model.initial_state(CRUISE, (0.0, 0.0))
    assert x.throttle_lag == 0.0
    d = model.rhs(x, (0.0, 1.0))
    assert d.throttle_lag == pytest.approx(1.0 / tau)
    # the drive force uses the lagged throttle: at the step the wheel does not feel it yet
    np.testing.assert_allclose(d.omega, sigma_s().rhs(State(**CRUISE), (0.0, 0.0)).omega)
    steps = 12                                    # 0.6 s at 0.05 s: the lag settles
    tr = simulate(model, {**CRUISE, "throttle_lag": 0.0}, np.tile([0.0, 1.0], (steps, 1)))
    lag = tr.states[:, model.state_names.index("throttle_lag")]
    np.testing.assert_allclose(lag[4], 1 - np.exp(-0.2 / tau), rtol=2e-3)


def test_motor_lag_runs_with_the_casadi_backend_and_starts_at_the_held_command():
    model = sigma_s().with_effect("motor_lag").with_effect("kinetic_friction")
    f = model.casadi_function()
    x = model.initial_state(DRIFT, (-1.0, 0.7))
    assert x.throttle_lag == 0.7
    out = np.array(f(x.to_array(model.state_names), [-1.0, 0.7])).ravel()
    ref = model.rhs(x, (-1.0, 0.7)).to_array(model.state_names)
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-9)
    assert CA is not None
