"""The rollout loop: timing, engines, policies, noise, stability and bad input."""

import numpy as np
import pytest

from drift.vehicle import (EFFECTS, Model, State, Stepper, VehicleParams, linearize, sigma_c,
                           sigma_s, simulate)
from drift.vehicle.simulate import rk4_amplification

R_W = VehicleParams().wheel_radius
CRUISE = dict(vx=2.0, vy=0.0, r=0.0, omega=2.0 / R_W)
REST = dict(vx=0.0, vy=0.0, r=0.0, omega=0.0)


def random_commands(rng, steps=30):
    return np.clip(rng.normal(0.0, 0.6, (steps, 2)), -1.0, 1.0)


def test_trajectory_shapes_time_and_named_columns():
    model = sigma_c().model
    U = random_commands(np.random.default_rng(0), 25)
    traj = simulate(model, CRUISE, U)
    assert traj.states.shape == (26, len(model.state_names) + 3)
    assert traj.names == model.state_names + ("x", "y", "psi")
    np.testing.assert_allclose(traj.time, 0.05 * np.arange(26))
    np.testing.assert_array_equal(traj.commands, U)
    assert traj.states.dtype == np.float64
    assert traj.vx[0] == 2.0 and traj.delta[0] == 0.0 and traj.psi[0] == 0.0
    np.testing.assert_array_equal(traj.steering, U[:, 0])
    assert traj.state(3).vy == traj.vy[3]


def test_numpy_and_casadi_engines_agree():
    model = sigma_c().model.with_effect("latency", delay=0.035).with_effect("load_transfer")
    U = random_commands(np.random.default_rng(1), 20)
    a = simulate(model, CRUISE, U, engine="numpy")
    b = simulate(model, CRUISE, U, engine="casadi")
    np.testing.assert_allclose(a.states, b.states, rtol=1e-12, atol=1e-10)


def test_one_stepper_serves_every_model_with_the_same_effects():
    model = sigma_s()
    stepper = Stepper(model)
    heavier = model.with_parameters({"mass": 2.0, "combined_slip.slip_weight": 1.5})
    U = random_commands(np.random.default_rng(2), 15)
    for m in (model, heavier):
        np.testing.assert_allclose(simulate(m, CRUISE, U, engine=stepper).states,
                                   simulate(m, CRUISE, U, engine="numpy").states,
                                   rtol=1e-12, atol=1e-10)
    with pytest.raises(ValueError, match="stepper was built for effects"):
        simulate(model.with_effect("servo_lag"), CRUISE, U, engine=stepper)


def test_rk4_converges_at_fourth_order():
    """Halving the inner step cuts the error 16 times (classical RK4)."""
    model = sigma_s()
    U = np.tile([-0.6, 0.7], (10, 1))
    ref = simulate(model, CRUISE, U, substeps=320).states[-1]
    err = [np.max(np.abs(simulate(model, CRUISE, U, substeps=s).states[-1] - ref) /
                  (1 + np.abs(ref))) for s in (20, 40)]
    assert 10.0 < err[0] / err[1] < 22.0
    assert err[0] < 1e-6


def test_zero_order_hold_and_policy_give_the_same_rollout():
    model = sigma_s()
    U = random_commands(np.random.default_rng(3), 20)
    open_loop = simulate(model, CRUISE, U)
    seen = []

    def policy(t, x):
        k = int(round(t / 0.05))
        seen.append((t, x.vx))
        return U[k]

    closed = simulate(model, CRUISE, policy, steps=20)
    np.testing.assert_array_equal(closed.states, open_loop.states)
    assert seen[5][0] == pytest.approx(0.25) and seen[5][1] == open_loop.vx[5]


def test_feedback_policy_sees_the_state_it_acts_on():
    model = sigma_s()
    law = lambda r: float(np.clip(0.2 + 0.15 * (1.5 - r), -1, 1))
    traj = simulate(model, CRUISE, lambda t, x: (law(x.r), 0.4), steps=60)
    np.testing.assert_array_equal(traj.steering, [law(r) for r in traj.r[:-1]])
    open_loop = simulate(model, CRUISE, np.tile([0.2, 0.4], (60, 1)))
    assert abs(traj.r[-1] - 1.5) < 0.7 * abs(open_loop.r[-1] - 1.5)


def test_rest_stays_at_rest_and_straight_stays_straight_for_every_effect():
    model = Model()
    for name in EFFECTS:
        if name != "rear_drive":
            model = model.with_effect(name)
    rest = simulate(model, REST, np.zeros((40, 2)))
    # every state but the speed controller's clock, which at rest stays armed for reverse
    still = [i for i, n in enumerate(rest.names) if n != "reverse_armed"]
    assert len(still) == len(rest.names) - 1 and np.all(rest.states[:, still] == 0.0)
    assert np.all(rest.reverse_armed > 0.99)
    straight = simulate(model, REST, np.tile([0.0, 1.0], (40, 1)))
    assert np.all(straight.vy == 0.0) and np.all(straight.r == 0.0) and np.all(straight.y == 0.0)
    assert straight.vx[-1] > 1.0


def test_low_speed_circle_is_kinematic():
    """Slow steady circle: r = V cos(beta) tan(delta) / l with beta = atan(lr tan(delta) / l)."""
    model = sigma_s()
    U = np.tile([0.5, 0.075], (400, 1))
    traj = simulate(model, dict(vx=0.3, vy=0.0, r=0.0, omega=0.3 / R_W), U)
    end = traj.state(-1)
    p = model.params
    delta = model.quantities(State(**{n: getattr(end, n) for n in model.state_names}),
                             (0.5, 0.075)).delta
    speed = np.hypot(end.vx, end.vy)
    beta = np.arctan(p.lr * np.tan(delta) / p.wheelbase)
    assert speed < 0.7
    assert end.r == pytest.approx(speed * np.cos(beta) * np.tan(delta) / p.wheelbase, rel=0.02)
    assert np.arctan2(end.vy, end.vx) == pytest.approx(beta, rel=0.1)
    # the path closes on itself: a circle of radius V / r around a fixed centre
    radius = speed / end.r
    centre = np.array([traj.x[-1] - radius * np.sin(traj.psi[-1] + beta),
                       traj.y[-1] + radius * np.cos(traj.psi[-1] + beta)])
    k = len(traj.time) - 60
    other = np.array([traj.x[k] - radius * np.sin(traj.psi[k] + np.arctan2(traj.vy[k], traj.vx[k])),
                      traj.y[k] + radius * np.cos(traj.psi[k] + np.arctan2(traj.vy[k], traj.vx[k]))])
    np.testing.assert_allclose(centre, other, atol=0.01)


def test_speed_and_energy_stay_bounded_under_random_full_inputs():
    model = sigma_c().model
    rng = np.random.default_rng(4)
    U = np.column_stack([rng.uniform(-1, 1, 200), np.ones(200)])
    traj = simulate(model, REST, U)
    v_free = model.effect("motor_curve").values.v_free
    speed = np.hypot(traj.vx, traj.vy)
    assert np.max(traj.omega) * R_W < v_free and np.max(speed) < v_free
    p = model.params
    energy = 0.5 * p.mass * speed ** 2 + 0.5 * p.yaw_inertia * traj.r ** 2
    assert np.max(energy) < 0.5 * p.mass * v_free ** 2


@pytest.mark.parametrize("world", ["sigma_s", "sigma_c", "everything"])
def test_default_inner_step_is_inside_the_rk4_stability_region(world):
    """|1 + z + z^2/2 + z^3/6 + z^4/24| < 1 for z = h * eigenvalue of every decaying mode
    over the operating range, and rest is the stiffest point (what simulate checks)."""
    model = {"sigma_s": sigma_s(), "sigma_c": sigma_c().model,
             "everything": sigma_c().model.with_effect("load_transfer")
             .with_effect("friction_change", mu_scale=1.5)}[world]
    h = 0.05 / 20
    worst, fastest = 0.0, 0.0
    for vx in (0.0, 0.2, 0.5, 1.0, 3.0):
        for slip in (0.0, 1.0, 3.0):
            for u in ((0.0, 0.0), (1.0, 1.0), (-1.0, -1.0)):
                values = dict(vx=vx, vy=0.0, r=0.0, omega=slip * vx / R_W, delta=0.0)
                x = State(**{n: values[n] for n in model.state_names})
                eig = np.linalg.eigvals(linearize(model, x, u)[0])
                eig = eig[eig.real < 0]  # growing modes are physics (spin-out), not numerics
                z = h * eig
                worst = max(worst, np.max(np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)))
                fastest = max(fastest, np.max(np.abs(eig)))
    assert worst < 1.0
    amp, at_rest = rk4_amplification(model, h)
    assert amp < 1.0 and abs(at_rest) >= fastest * (1 - 1e-9)


def test_an_unstable_inner_step_is_refused_with_the_substeps_needed():
    stiff = sigma_s().with_parameters({"wheel_inertia": 2e-5})
    U = np.tile([0.0, 1.0], (20, 1))
    with pytest.raises(ValueError, match=r"unstable for this model.*use substeps >= 160"):
        simulate(stiff, REST, U)
    assert simulate(stiff, REST, U, substeps=160).vx[-1] > 1.0


def test_process_noise_needs_a_generator_and_is_reproducible():
    model = sigma_s()
    U = np.tile([0.2, 0.5], (20, 1))
    noise = {"vx": 0.05, "r": 0.1}
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        simulate(model, CRUISE, U, process_noise=noise)
    a = simulate(model, CRUISE, U, rng=np.random.default_rng(7), process_noise=noise)
    b = simulate(model, CRUISE, U, rng=np.random.default_rng(7), process_noise=noise)
    c = simulate(model, CRUISE, U, rng=np.random.default_rng(8), process_noise=noise)
    clean = simulate(model, CRUISE, U)
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.allclose(a.states, c.states)
    assert np.allclose(a.omega, clean.omega, rtol=0.05) and not np.allclose(a.vx, clean.vx)
    with pytest.raises(KeyError, match="unknown state"):
        simulate(model, CRUISE, U, rng=np.random.default_rng(0), process_noise={"speed": 0.1})


def test_bad_input_raises_clear_errors():
    model = sigma_s()
    U = np.zeros((5, 2))
    with pytest.raises(ValueError, match=r"x0.vx is not finite"):
        simulate(model, {**CRUISE, "vx": np.nan}, U)
    with pytest.raises(KeyError, match="lacks core state"):
        simulate(model, dict(vx=1.0, vy=0.0, r=0.0), U)
    with pytest.raises(KeyError, match="unknown state"):
        simulate(model, {**CRUISE, "delta": 0.1}, U)  # sigma_s has no servo state
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        simulate(model, CRUISE, np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        simulate(model, CRUISE, np.zeros(10))
    with pytest.raises(ValueError, match=r"controls\[2, 1\] is not finite"):
        simulate(model, CRUISE, np.array([[0, 0], [0, 0], [0, np.nan]]))
    with pytest.raises(ValueError, match=r"controls\[0, 0\] = 1.5 is outside"):
        simulate(model, CRUISE, np.array([[1.5, 0.0]]))
    with pytest.raises(ValueError, match="needs steps"):
        simulate(model, CRUISE, lambda t, x: (0.0, 0.0))
    with pytest.raises(ValueError, match="policy output at step 0"):
        simulate(model, CRUISE, lambda t, x: (0.0, 0.0, 0.0), steps=3)
    with pytest.raises(ValueError, match="outside the command range"):
        simulate(model, CRUISE, lambda t, x: (2.0, 0.0), steps=3)
    with pytest.raises(ValueError, match="dt must be"):
        simulate(model, CRUISE, U, dt=0.0)
    with pytest.raises(ValueError, match="engine must be"):
        simulate(model, CRUISE, U, engine="fortran")


def test_the_stability_check_is_remembered_per_model_and_still_refuses_a_changed_one(monkeypatch):
    import importlib

    simulate_module = importlib.import_module("drift.vehicle.simulate")   # not the function
    calls = []
    real = simulate_module.rk4_amplification
    monkeypatch.setattr(simulate_module, "rk4_amplification",
                        lambda m, h: calls.append(h) or real(m, h))
    monkeypatch.setattr(simulate_module, "_STABLE", {})
    model = sigma_s()
    U = np.tile([0.0, 1.0], (5, 1))
    first = simulate(model, REST, U)
    second = simulate(model, REST, U)
    assert len(calls) == 1                               # the second run reused the verdict
    np.testing.assert_array_equal(first.states, second.states)
    # the same equations with one value changed are checked again, and an unstable one refused
    with pytest.raises(ValueError, match="unstable for this model"):
        simulate(model.with_parameters({"wheel_inertia": 2e-5}), REST, U)
    assert len(calls) > 1
    simulate(model, REST, U, substeps=40)                # another inner step: checked again
    assert 0.05 / 40 in calls
