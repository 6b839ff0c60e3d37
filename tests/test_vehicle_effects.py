"""Each named effect: off gives the base model, on changes the motion the expected way."""

import numpy as np
import pytest

from drift.vehicle import EFFECTS, Effect, Model, Param, State, VehicleParams, sigma_s, simulate
from drift.vehicle.effects import describe_effects

R_W = VehicleParams().wheel_radius
CRUISE = dict(vx=2.0, vy=0.0, r=0.0, omega=2.0 / R_W)
REST = dict(vx=0.0, vy=0.0, r=0.0, omega=0.0)


def hold(steering: float, throttle: float, steps: int) -> np.ndarray:
    return np.tile([steering, throttle], (steps, 1))


def test_registry_lists_the_required_effects_with_documented_parameters():
    required = {"servo_lag", "latency", "combined_slip", "load_transfer", "motor_curve",
                "rolling_resistance", "friction_change"}
    assert required <= set(EFFECTS)
    for name, effect in EFFECTS.items():
        assert effect.name == name
        assert effect.__doc__ and len(effect.__doc__) > 80
        for p in effect.params:
            assert p.unit and p.meaning and p.lower <= p.default <= p.upper
    listing = describe_effects()
    assert all(name in listing for name in EFFECTS)
    assert "slew rate" in listing


@pytest.mark.parametrize("name", list(EFFECTS))
def test_switching_an_effect_off_gives_back_the_base_model(name):
    base = sigma_s() if name not in sigma_s().effect_names else sigma_s().without_effect(name)
    on = base.with_effect(name)
    assert on != base and on.has_effect(name)
    off = on.without_effect(name)
    assert off == base
    U = hold(-0.6, 0.8, 20)
    np.testing.assert_array_equal(simulate(off, CRUISE, U).states, simulate(base, CRUISE, U).states)


@pytest.mark.parametrize("name, neutral", [("latency", {"delay": 0.0}),
                                           ("friction_change", {"mu_scale": 1.0}),
                                           ("load_transfer", {"cog_height": 0.0})])
def test_effects_at_their_neutral_value_equal_the_base_model(name, neutral):
    base = sigma_s()
    U = hold(-0.6, 0.8, 20)
    with_effect = simulate(base.with_effect(name, **neutral), CRUISE, U)
    np.testing.assert_allclose(with_effect.states, simulate(base, CRUISE, U).states,
                               rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("name", [n for n in EFFECTS if EFFECTS[n].params])
def test_parameter_bounds_are_enforced_with_the_name_in_the_message(name):
    spec = EFFECTS[name].params[0]
    with pytest.raises(ValueError, match=f"{name}.{spec.name}"):
        Model().with_effect(name, **{spec.name: spec.upper + abs(spec.upper) + 1.0})
    with pytest.raises(ValueError, match=f"{name}.{spec.name}"):
        Model().with_effect(name, **{spec.name: float("nan")})
    with pytest.raises(KeyError, match="no parameter"):
        Model().with_effect(name, not_a_parameter=1.0)


def test_unknown_or_absent_effects_raise_clear_errors():
    with pytest.raises(KeyError, match="unknown effect 'tyre_wear'"):
        Model().with_effect("tyre_wear")
    with pytest.raises(KeyError, match="'servo_lag' is not enabled"):
        Model().without_effect("servo_lag")
    with pytest.raises(ValueError, match="cog_height"):
        Model().with_effect("load_transfer", cog_height=0.1).with_parameters(
            {"tire_d_front": 2.0})


def test_with_effect_updates_parameters_in_place_and_keeps_order():
    model = sigma_s().with_effect("servo_lag", tau=0.2)
    updated = model.with_effect("servo_lag", rate=4.0)
    assert updated.effect_names == model.effect_names
    assert updated.effect("servo_lag").values == {"tau": 0.2, "rate": 4.0}
    assert updated.parameters()["servo_lag.rate"] == 4.0
    assert updated.with_parameters({"servo_lag.tau": 0.05}).effect("servo_lag").values.tau == 0.05


def test_servo_lag_delays_the_yaw_response_and_limits_the_slew_rate():
    base = sigma_s()
    lagged = base.with_effect("servo_lag", tau=0.1, rate=3.0)
    U = hold(0.6, 0.3, 20)
    fast, slow = simulate(base, CRUISE, U), simulate(lagged, CRUISE, U)
    assert slow.r[2] < 0.7 * fast.r[2]  # 0.1 s after the step
    assert slow.r[-1] == pytest.approx(fast.r[-1], rel=0.05)  # same steady response
    delta_target = lagged.quantities(slow.state(-1), (0.6, 0.3)).delta_cmd
    assert slow.delta[-1] == pytest.approx(delta_target, rel=1e-3)
    assert np.max(np.diff(slow.delta)) <= 3.0 * slow.dt + 1e-12  # rate limit (rad/s)


def test_latency_shifts_the_response_by_the_delay_exactly():
    base = sigma_s()
    rng = np.random.default_rng(0)
    U = np.clip(rng.normal(0.0, 0.5, (30, 2)), -1, 1)
    delayed = simulate(base.with_effect("latency", delay=0.1), CRUISE, U)
    shifted = simulate(base, CRUISE, np.vstack([np.zeros((2, 2)), U[:-2]]))
    np.testing.assert_allclose(delayed.states, shifted.states, rtol=1e-13, atol=1e-12)
    # a delay that is not a whole number of control steps acts at the nearest substep
    half = simulate(base.with_effect("latency", delay=0.025), CRUISE, U)
    assert not np.allclose(half.states, delayed.states)


def test_combined_slip_keeps_forces_inside_the_friction_circle():
    p = VehicleParams()
    peak = max(p.tire_d_front, p.tire_d_rear, p.tire_d_long)
    coupled, uncoupled = Model().with_effect("combined_slip"), Model()
    rng = np.random.default_rng(1)
    exceeded = False
    for _ in range(200):
        vx = rng.uniform(0.2, 3.0)
        x = State(vx=vx, vy=rng.uniform(-2, 2), r=rng.uniform(-5, 5),
                  omega=vx * rng.uniform(0, 5) / R_W)
        u = tuple(rng.uniform(-1, 1, 2))
        qc, qu = coupled.quantities(x, u), uncoupled.quantities(x, u)
        for mu in (qc.mu_f, qc.mu_r):
            assert np.hypot(*mu) <= peak * (1 + 1e-12)
        exceeded |= max(np.hypot(*qu.mu_f), np.hypot(*qu.mu_r)) > 1.1 * peak
    assert exceeded  # without the coupling, forces leave the circle
    # a spinning wheel loses lateral grip
    x = State(vx=1.5, vy=0.3, r=0.0, omega=4.5 / R_W)
    assert abs(coupled.quantities(x, (0, 1)).mu_r[1]) < 0.6 * abs(uncoupled.quantities(x, (0, 1)).mu_r[1])


def test_combined_slip_gives_power_oversteer():
    base = Model().with_effect("motor_curve").with_effect("rolling_resistance")
    start = dict(vx=1.5, vy=0.0, r=0.0, omega=1.5 / R_W)
    U = hold(-0.3, 1.0, 40)
    rwd = base.with_effect("rear_drive")
    grip = simulate(rwd, start, U)
    spin = simulate(rwd.with_effect("combined_slip"), start, U)
    assert np.max(np.abs(spin.sideslip)) > np.radians(60) > np.max(np.abs(grip.sideslip))
    awd_grip, awd = simulate(base, start, U), simulate(base.with_effect("combined_slip"), start, U)
    assert np.max(np.abs(awd.sideslip)) > 1.1 * np.max(np.abs(awd_grip.sideslip))


def test_load_transfer_unloads_the_front_under_acceleration_and_understeers():
    base = sigma_s()
    shifted = base.with_effect("load_transfer", cog_height=0.04)
    x = State(vx=1.0, vy=0.0, r=0.0, omega=1.2 / R_W)
    q0, q1 = base.quantities(x, (0.0, 1.0)), shifted.quantities(x, (0.0, 1.0))
    assert q1.fz_f < q0.fz_f and q1.fz_r > q0.fz_r
    assert q1.fz_f + q1.fz_r == pytest.approx(q0.fz_f + q0.fz_r, rel=1e-14)
    # closed form solves the load-force loop: dFz = (h / l) * (body-x tire force)
    body_x = q1.fx_f * np.cos(q1.delta) - q1.fy_f * np.sin(q1.delta) + q1.fx_r
    assert q0.fz_f - q1.fz_f == pytest.approx(0.04 / base.params.wheelbase * body_x, rel=1e-12)
    start = dict(vx=0.5, vy=0.0, r=0.0, omega=0.5 / R_W)
    U = hold(0.5, 1.0, 8)
    assert simulate(shifted, start, U).r[-1] < 0.8 * simulate(base, start, U).r[-1]


def test_motor_curve_bounds_the_top_speed():
    free = Model().with_effect("rolling_resistance").with_effect("combined_slip")
    curved = free.with_effect("motor_curve")
    U = hold(0.0, 1.0, 200)
    a, b = simulate(free, REST, U), simulate(curved, REST, U)
    assert b.vx[-1] < 0.5 * a.vx[-1]
    v_free = curved.effect("motor_curve").values.v_free
    assert np.max(b.omega) * R_W < v_free
    # top speed: motor force (25.36 (1 - w R / v_free)) balances the resistance
    assert b.vx[-1] == pytest.approx(4.16, abs=0.05)
    assert abs(b.vx[-1] - b.vx[-21]) < 0.01  # settled


def test_motor_deadband_swallows_small_throttle_and_scales_full_throttle():
    base = sigma_s()
    dead = base.with_effect("motor_deadband")
    U = hold(0.0, 0.1, 40)
    assert simulate(dead, REST, U).vx[-1] < 0.1 * simulate(base, REST, U).vx[-1]
    x = State(vx=0.0, vy=0.0, r=0.0, omega=0.0)
    full = dead.quantities(x, (0, 1.0)).drive / base.quantities(x, (0, 1.0)).drive
    assert full == pytest.approx(1 - 0.1638, rel=1e-4)  # DART: (tau + c) with c = -0.1638


def test_rolling_resistance_slows_a_coasting_car():
    bare = Model()
    resisting = bare.with_effect("rolling_resistance")
    U = hold(0.0, 0.0, 40)
    assert np.all(simulate(bare, CRUISE, U).vx == 2.0)  # no forces: constant speed
    coast = simulate(resisting, CRUISE, U)
    assert coast.vx[-1] < 0.5 and np.all(np.diff(coast.vx) < 0)
    decel = resisting.rhs(State(**CRUISE), (0.0, 0.0)).vx
    v = resisting.effect("rolling_resistance").values
    expected = (v.c_roll * np.tanh(2.0 / v.v_roll) + v.c_visc * 2.0 + v.c_drag * 2.0 * 2.0) / 1.580
    assert decel == pytest.approx(-expected, rel=1e-6)


def test_lower_friction_gives_larger_sideslip_at_the_same_input():
    base = sigma_s()
    U = hold(-0.8, 0.6, 40)
    grippy = simulate(base, CRUISE, U)
    slippery = simulate(base.with_effect("friction_change", mu_scale=0.5), CRUISE, U)
    assert np.max(np.abs(slippery.sideslip)) > 1.5 * np.max(np.abs(grippy.sideslip))


def test_rear_drive_removes_front_longitudinal_force():
    model = sigma_s().with_effect("rear_drive")
    q = model.quantities(State(vx=1.0, vy=0.2, r=-1.0, omega=3.0 / R_W), (-0.5, 1.0))
    assert q.fx_f == 0.0 and q.kappa_f == 0.0 and q.fx_r > 0.0


class DrivetrainFriction(Effect):
    """Coulomb friction torque in the drivetrain, T = T0 tanh(omega / omega0)."""

    name = "drivetrain_friction"
    params = (Param("torque", "N m", 0.005, 0.0, 0.5, "Coulomb drivetrain torque"),
              Param("omega0", "rad/s", 5.0, 0.1, 100.0, "smoothing wheel speed"))

    def resistance(self, v, q, B):
        return 0.0, 0.0, v.torque * B.tanh(q.x.omega / v.omega0)


class TireLag(Effect):
    """A user effect with its own state: first-order lag on the rear lateral slip angle."""

    name = "tire_lag"
    params = (Param("tau", "s", 0.02, 1e-3, 1.0, "lag time constant"),)
    states = ("alpha_lag",)

    def slips(self, v, q, B):
        return q.kappa_f, q.alpha_f, q.kappa_r, q.x.alpha_lag

    def derivatives(self, v, q, B):
        return {"alpha_lag": (-B.atan(q.v_lat_r / q.vref_r) - q.x.alpha_lag) / v.tau}

    def initial_state(self, v, x, u):
        return {"alpha_lag": 0.0}


def test_user_defined_effects_plug_in_without_editing_the_library():
    base = sigma_s()
    braked = base.with_effect(DrivetrainFriction(), torque=0.02)
    assert braked.parameters()["drivetrain_friction.torque"] == 0.02
    U = hold(0.0, 0.0, 20)
    assert simulate(braked, CRUISE, U).vx[-1] < simulate(base, CRUISE, U).vx[-1]
    lagged = base.with_effect(TireLag())
    assert lagged.state_names[-1] == "alpha_lag"
    trajectory = simulate(lagged, CRUISE, hold(-0.5, 0.5, 20))
    assert trajectory.alpha_lag[0] == 0.0 and abs(trajectory.alpha_lag[-1]) > 0.0
    # the same code runs symbolically: CasADi and numpy agree for the user effect too
    x = trajectory.states[-1, :len(lagged.state_names)]
    f = lagged.casadi_function()
    np.testing.assert_allclose(np.array(f(x, [-0.5, 0.5])).ravel(),
                               lagged.rhs_vector(x, np.array([-0.5, 0.5])), rtol=1e-12)
    with pytest.raises(ValueError, match="identifier"):
        base.with_effect(type("Nameless", (Effect,), {})())


def test_effects_cli_lists_every_effect_parameter(capsys):
    import argparse

    from drift.vehicle import cli
    from drift.vehicle.effects import EFFECTS

    assert cli.main(argparse.Namespace(csv=True)) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "effect,parameter,unit,default,lower,upper,plausible,meaning"
    names = {line.split(",")[0] for line in out[1:]}
    assert names == set(EFFECTS)
