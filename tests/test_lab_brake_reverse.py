"""The speed controller's brake and reverse (issue 27): an effect of the library, off by default.

Checked against its equations, in simulation (a brake stops the car and does not reverse it; a
pause at neutral arms reverse), with the CasADi backend, and hidden in generated logs of the
second car, where the lab ranks it first and recovers its brake force.
"""

import numpy as np
import pytest

from drift.simcar.second_car import drive, nominal_model
from drift.vehicle import EFFECTS, Input, sigma_s, simulate
from drift.vehicle.effects import BrakeReverse
from drift.vehicle.model import vehicle_rhs
from drift.vehicle.worlds import SIGMA_C_EFFECTS, SIGMA_S_EFFECTS

BR = BrakeReverse()
R_W = sigma_s().params.wheel_radius
FORWARD = dict(vx=1.5, vy=0.0, r=0.0, omega=1.5 / R_W)
BACKWARD = dict(vx=-1.0, vy=0.0, r=0.0, omega=-1.0 / R_W)


def _q(model, x, u):
    state = model.initial_state(x, u)
    return vehicle_rhs(state, Input(*u), model.params, model.effects, np)


def test_registered_off_in_every_world_and_listed_with_its_plausible_ranges():
    from drift.vehicle.cli import effects_table

    assert EFFECTS["brake_reverse"] is not None
    assert "brake_reverse" not in SIGMA_S_EFFECTS and "brake_reverse" not in SIGMA_C_EFFECTS
    table = effects_table().set_index(["effect", "parameter"])
    assert table.loc[("brake_reverse", "brake_ratio"), "plausible"] == "[0.2, 3]"
    assert table.loc[("rolling_resistance", "c_roll"), "plausible"] == "[0, 0.15 m g]"


def test_below_neutral_while_rolling_forward_it_brakes_with_the_law_of_its_docstring():
    base = sigma_s()
    on = base.with_effect("brake_reverse", brake_ratio=1.5)
    u = (0.0, -0.5)
    x = {**FORWARD, "reverse_armed": 0.0}
    _, q = _q(on, x, u)
    wheel = FORWARD["omega"] * R_W
    expected = 1.5 * base.params.motor_force * -0.5 * np.tanh(wheel / BR.BRAKE_SPEED)
    assert q.drive == pytest.approx(expected, rel=1e-9)
    # forward throttle: the drive force of the model without the effect
    _, q_on = _q(on, x, (0.0, 0.5))
    _, q_off = _q(base, FORWARD, (0.0, 0.5))
    assert q_on.drive == pytest.approx(q_off.drive, rel=1e-9)


def test_armed_it_reverses_at_the_reverse_ratio_and_forward_throttle_disarms_it():
    base = sigma_s()
    on = base.with_effect("brake_reverse", reverse_ratio=0.5)
    x = on.initial_state(BACKWARD, (0.0, -0.6))
    assert x.reverse_armed == 1.0                       # rolling backwards: already reversing
    _, q_on = _q(on, BACKWARD, (0.0, -0.6))
    _, q_off = _q(base, BACKWARD, (0.0, -0.6))
    assert q_on.drive == pytest.approx(0.5 * q_off.drive, rel=1e-9)
    assert on.rhs(x, (0.0, 0.5)).reverse_armed == pytest.approx(-1.0 / BR.DISARM_S, rel=1e-3)
    # at neutral and stopped it arms at the rate 1 / neutral_pause
    rest = dict(vx=0.0, vy=0.0, r=0.0, omega=0.0)
    assert on.initial_state(rest, (0.0, 0.0)).reverse_armed == 1.0      # resting at neutral
    assert on.initial_state(rest, (0.0, -0.5)).reverse_armed == 0.0     # held on the brake
    assert on.initial_state(FORWARD, (0.0, 0.0)).reverse_armed == 0.0   # rolling forward
    still = on.initial_state({**rest, "reverse_armed": 0.0}, (0.0, 0.0))
    rate = on.rhs(still, (0.0, 0.0)).reverse_armed
    assert rate == pytest.approx(1.0 / BR.NEUTRAL_PAUSE_S)


def _run(model, phases, dt=0.05):
    """Drive straight: (seconds, throttle) phases one after the other, from rest."""
    u = np.concatenate([np.tile([0.0, th], (int(round(s / dt)), 1)) for s, th in phases])
    tr = simulate(model, dict(vx=0.0, vy=0.0, r=0.0, omega=0.0), u, dt=dt, substeps=20)
    return tr.vx


def test_a_brake_stops_the_car_and_reverse_needs_a_pause_at_neutral():
    on = nominal_model().with_effect("brake_reverse")
    off = nominal_model()
    go, brake, rest, back = (2.0, 0.5), (2.0, -0.5), (1.0, 0.0), (2.0, -0.5)
    vx = _run(on, [go, brake, back])                     # brake, then more "reverse": no pause
    assert vx[40] > 1.0 and vx.min() > -0.05             # it stops and stays stopped
    assert _run(off, [go, brake, back]).min() < -1.0      # the model without it reverses
    vx = _run(on, [go, brake, rest, back])               # with a pause at neutral: reverses
    assert abs(vx[79]) < 0.05 and vx[-1] < -0.5


def test_runs_with_the_casadi_backend():
    model = nominal_model().with_effect("brake_reverse")
    f = model.casadi_function()
    for x0, u in ((FORWARD, (0.2, -0.4)), (BACKWARD, (-0.3, -0.6)), (FORWARD, (0.0, 0.0))):
        x = model.initial_state(x0, u)
        out = np.array(f(x.to_array(model.state_names), list(u))).ravel()
        np.testing.assert_allclose(out, model.rhs(x, u).to_array(model.state_names),
                                   rtol=1e-9, atol=1e-9)


def test_hidden_brake_reverse_is_ranked_first_and_adopted_with_its_brake_force():
    """Generated logs of the second car whose speed controller brakes and reverses (the driver
    brakes and rests at neutral before reversing): the lab, from the nominal model, ranks
    ``brake_reverse`` first among effects of the drive, adopts it and recovers its brake force
    within 25 %; the resistance re-fit is flagged a stand-in."""
    from drift.lab.rank import rank_effects
    from drift.logs import convert
    from drift.simcar.second_car import record

    truth = nominal_model().with_effect("brake_reverse", brake_ratio=1.5)
    logs = []
    for i in range(3):
        rng = np.random.default_rng(70 + i)
        traj = drive(truth, rng, duration_s=25.0, reverse_fraction=0.3, brake_stops=True)
        logs.append(convert(record(traj, rng)).data)
    r = rank_effects(nominal_model(), logs[:2], logs[2:],
                     ["brake_reverse", "refit:rolling_resistance", "motor_lag"],
                     fit_params=("motor_force",), horizon=5, n_boot=50,
                     fit_options={"n_starts": 1, "max_nfev": 12, "stride": 10})
    assert r.adopted == "brake_reverse", r.verdict
    table = r.table.set_index("effect")
    assert table.loc["brake_reverse", "rank"] == 1 and table.loc["brake_reverse", "plausible"]
    # the resistance re-fit that would stand in for it leaves its plausible range: flagged
    assert not table.loc["refit:rolling_resistance", "plausible"]
    assert "rolling_resistance." in table.loc["refit:rolling_resistance", "stand_in"]
    fitted = r.fits["brake_reverse"].values["brake_reverse.brake_ratio"]
    assert fitted == pytest.approx(1.5, rel=0.25)
