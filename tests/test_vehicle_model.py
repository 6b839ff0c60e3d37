"""The vehicle equations: one copy, two backends, exact derivatives, physical sanity."""

from dataclasses import replace

import casadi
import numpy as np
import pytest

from drift.vehicle import CA, NP, EFFECTS, Model, State, VehicleParams, sigma_c, sigma_s
from drift.vehicle.params import GRAVITY
from drift.vehicle.tires import steering_angle

R_W = VehicleParams().wheel_radius


def all_effects_model() -> Model:
    """Every built-in effect except rear_drive (which changes the drivetrain)."""
    model = Model()
    for name in EFFECTS:
        if name != "rear_drive":
            model = model.with_effect(name)
    return model


MODELS = {
    "base": Model(),
    "sigma_s": sigma_s(),
    "sigma_c": sigma_c().model,
    "all_effects": all_effects_model(),
    "rear_drive": sigma_s().with_effect("rear_drive").with_effect("load_transfer"),
}


def sample_points(model: Model, rng: np.random.Generator, count: int = 6):
    """States across the operating range (drift-like ones included) and commands."""
    points = [(State(vx=0.68, vy=0.78, r=-3.7, omega=3.18 / R_W, delta=-0.3, throttle_lag=0.9,
                     reverse_armed=0.3), (-1.0, 1.0))]
    for _ in range(count - 1):
        vx = rng.uniform(0.1, 3.5)
        values = dict(vx=vx, vy=rng.uniform(-1.0, 1.0), r=rng.uniform(-4.0, 4.0),
                      omega=vx * rng.uniform(0.5, 4.0) / R_W, delta=rng.uniform(-0.3, 0.3),
                      throttle_lag=rng.uniform(-1.0, 1.0), reverse_armed=rng.uniform(0.0, 1.0))
        points.append((State(**values), tuple(rng.uniform(-1.0, 1.0, 2))))
    names = model.state_names
    return [(State(**{n: getattr(x, n) for n in names}), u) for x, u in points]


def casadi_rhs_and_jacobian(model: Model, sym=casadi.SX):
    n = len(model.state_names)
    x, u = sym.sym("x", n), sym.sym("u", 2)
    f = model.rhs_vector(x, u, CA)
    return casadi.Function("fj", [x, u], [f, casadi.jacobian(f, x), casadi.jacobian(f, u)])


def complex_step_jacobian(model: Model, x: np.ndarray, u: np.ndarray, h: float = 1e-30):
    """d f / d [x, u] by complex step on the numpy backend (exact to rounding)."""
    z = np.concatenate([x, u]).astype(complex)
    n = len(x)
    columns = []
    for i in range(len(z)):
        zi = z.copy()
        zi[i] += 1j * h
        columns.append(np.imag(model.rhs_vector(zi[:n], zi[n:], NP)) / h)
    return np.array(columns).T


@pytest.mark.parametrize("name", list(MODELS))
def test_numpy_and_casadi_give_the_same_derivative_values(name):
    model = MODELS[name]
    fj = casadi_rhs_and_jacobian(model)
    for x, u in sample_points(model, np.random.default_rng(1)):
        xv = x.to_array(model.state_names)
        f_np = model.rhs_vector(xv, np.array(u), NP)
        f_ca = np.array(fj(xv, u)[0]).ravel()
        np.testing.assert_allclose(f_np, f_ca, rtol=1e-12, atol=1e-12 * np.max(np.abs(f_np)))


@pytest.mark.parametrize("name", list(MODELS))
def test_casadi_jacobian_equals_complex_step_of_the_numpy_code(name):
    """AD (CasADi) and complex step (numpy) of the one copy of the equations agree to 1e-12.

    Complex step f'(x) = Im f(x + i h) / h has no subtractive cancellation, so it
    is exact to rounding; agreement to 1e-12 shows the two backends evaluate the
    same function, derivatives included.
    """
    model = MODELS[name]
    fj = casadi_rhs_and_jacobian(model)
    for x, u in sample_points(model, np.random.default_rng(2)):
        xv = x.to_array(model.state_names)
        _, jx, ju = fj(xv, u)
        ad = np.hstack([np.array(jx), np.array(ju)])
        cs = complex_step_jacobian(model, xv, np.array(u))
        np.testing.assert_allclose(ad, cs, rtol=1e-12, atol=1e-12 * np.max(np.abs(ad)))


def test_casadi_jacobian_agrees_with_central_differences():
    model = MODELS["all_effects"]
    fj = casadi_rhs_and_jacobian(model)
    for x, u in sample_points(model, np.random.default_rng(3), count=3):
        xv, uv = x.to_array(model.state_names), np.array(u)
        z = np.concatenate([xv, uv])
        n = len(xv)
        steps = 1e-6 * np.maximum(1.0, np.abs(z))
        fd = np.empty((n, len(z)))
        for i in range(len(z)):
            dz = np.zeros_like(z)
            dz[i] = steps[i]
            plus = model.rhs_vector((z + dz)[:n], (z + dz)[n:], NP)
            minus = model.rhs_vector((z - dz)[:n], (z - dz)[n:], NP)
            fd[:, i] = (plus - minus) / (2 * steps[i])
        _, jx, ju = fj(xv, uv)
        ad = np.hstack([np.array(jx), np.array(ju)])
        np.testing.assert_allclose(fd, ad, rtol=1e-6, atol=1e-7 * np.max(np.abs(ad)))


def test_sx_and_mx_graphs_of_the_same_equations_agree():
    model = MODELS["sigma_c"]
    sx, mx = casadi_rhs_and_jacobian(model, casadi.SX), casadi_rhs_and_jacobian(model, casadi.MX)
    for x, u in sample_points(model, np.random.default_rng(4), count=3):
        xv = x.to_array(model.state_names)
        for a, b in zip(sx(xv, u), mx(xv, u)):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-13, atol=1e-12)


def test_symbolic_parameters_give_the_parameter_derivative():
    """``theta`` puts parameters into the graph: d f / d mass by AD vs complex step."""
    model = MODELS["sigma_s"]
    f = model.casadi_function(theta_names=("mass", "combined_slip.slip_weight"))
    x, u = sample_points(model, np.random.default_rng(5), count=1)[0]
    xv = x.to_array(model.state_names)
    th = casadi.SX.sym("th", 2)
    jac = casadi.Function("jt", [th], [casadi.jacobian(f(xv, u, th), th)])
    theta0 = [model.params.mass, 1.0]
    ad = np.array(jac(theta0))
    h = 1e-30
    for i, name in enumerate(("mass", "combined_slip.slip_weight")):
        value = model.parameters()[name] + 1j * h
        cs = np.imag(model.rhs_vector(xv, np.array(u), NP, theta={name: value})) / h
        np.testing.assert_allclose(ad[:, i], cs, rtol=1e-12, atol=1e-12 * np.max(np.abs(cs)))
    np.testing.assert_allclose(np.array(f(xv, u, theta0)).ravel(),
                               model.rhs_vector(xv, np.array(u), NP), rtol=1e-13)


def test_numpy_backend_evaluates_many_states_at_once():
    model = MODELS["sigma_c"]
    points = sample_points(model, np.random.default_rng(6))
    batch = State(**{n: np.array([getattr(x, n) for x, _ in points]) for n in model.state_names})
    steer = np.array([u[0] for _, u in points])
    throttle = np.array([u[1] for _, u in points])
    together = model.rhs(batch, (steer, throttle)).to_array(model.state_names)
    for k, (x, u) in enumerate(points):
        np.testing.assert_allclose(together[:, k], model.rhs(x, u).to_array(model.state_names),
                                   rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("name", list(MODELS))
def test_rest_with_zero_inputs_has_zero_derivative(name):
    model = MODELS[name]
    rest = State(**{n: 0.0 for n in model.state_names})
    d = model.rhs(rest, (0.0, 0.0))
    # the speed controller's clock runs at rest: at neutral, stopped, it arms reverse
    moving = [n for n in model.state_names if n != "reverse_armed"]
    assert np.all(d.to_array(moving) == 0.0)
    if "reverse_armed" in model.state_names:
        assert d.reverse_armed > 0.0


@pytest.mark.parametrize("name", list(MODELS))
def test_straight_driving_has_no_lateral_or_yaw_acceleration(name):
    model = MODELS[name]
    for vx, slip, throttle in [(0.3, 1.0, 0.2), (2.0, 1.05, 0.8), (3.0, 0.9, -0.5)]:
        x = State(**{**{n: 0.0 for n in model.state_names}, "vx": vx, "omega": slip * vx / R_W})
        d = model.rhs(x, (0.0, throttle))
        assert d.vy == 0.0 and d.r == 0.0
        assert abs(d.vx) + abs(d.omega) > 0.0  # the longitudinal dynamics are live


def test_static_loads_carry_the_weight_and_steering_map_hits_its_end_points():
    model = Model()
    p = model.params
    q = model.quantities(State(vx=1.0, vy=0.0, r=0.0, omega=1.0 / R_W), (0.0, 0.0))
    assert q.fz_f + q.fz_r == pytest.approx(p.mass * GRAVITY, rel=1e-14)
    assert q.fz_f == pytest.approx(0.847 * GRAVITY, rel=2e-3)  # DART front axle load 0.847 kg
    assert steering_angle(NP, p, 1.0) == pytest.approx(p.steer_left, rel=1e-14)
    assert steering_angle(NP, p, -1.0) == pytest.approx(-p.steer_right, rel=1e-14)
    assert steering_angle(NP, p, 0.0) == 0.0
    commands = np.linspace(-1, 1, 201)
    assert np.all(np.diff(steering_angle(NP, p, commands)) > 0)


def test_slip_angle_matches_the_textbook_form_above_the_regularisation_speed():
    model = Model()
    x = State(vx=3.0, vy=0.4, r=1.5, omega=3.3 / R_W)
    q = model.quantities(x, (0.4, 0.0))
    p = model.params
    expected_f = q.delta - np.arctan((x.vy + p.lf * x.r) / x.vx)
    expected_r = -np.arctan((x.vy - p.lr * x.r) / x.vx)
    # the regularised speed (v^4 + v_eps^4)^(1/4) differs from |v| by v_eps^4/(4 v^4) ~ 2e-4 here
    assert q.alpha_f == pytest.approx(expected_f, rel=1e-3)
    assert q.alpha_r == pytest.approx(expected_r, rel=1e-3)
    assert q.kappa_r == pytest.approx((3.3 - 3.0) / 3.0, rel=1e-3)


def test_params_validation_names_the_field():
    with pytest.raises(ValueError, match="params.mass"):
        VehicleParams(mass=-1.0)
    with pytest.raises(ValueError, match="params.wheel_radius"):
        replace(VehicleParams(), wheel_radius=float("nan"))
    with pytest.raises(TypeError, match="params.lf"):
        VehicleParams(lf="long")
    with pytest.raises(ValueError, match="non-monotone"):
        VehicleParams(steer_left=0.1, steer_right=0.6)
    p = replace(VehicleParams(), mass=2.0)
    assert p.mass == 2.0 and isinstance(p.mass, float)


def test_every_parameter_has_unit_bounds_and_meaning():
    for spec in VehicleParams.specs():
        assert spec.unit and spec.meaning
        assert spec.lower <= spec.default <= spec.upper
    table = VehicleParams().describe()
    assert "wheel_inertia" in table and "kg m^2" in table


def test_bad_points_raise_clear_errors():
    model = sigma_c().model
    good = dict(vx=1.0, vy=0.0, r=0.0, omega=40.0, delta=0.0)
    with pytest.raises(ValueError, match="state vy is not finite"):
        model.rhs(State(**{**good, "vy": np.nan}), (0.0, 0.0))
    with pytest.raises(ValueError, match="input throttle is not finite"):
        model.rhs(State(**good), (0.0, np.inf))
    with pytest.raises(KeyError, match="delta"):
        model.rhs(State(vx=1.0, vy=0.0, r=0.0, omega=40.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="steering, throttle"):
        model.rhs(State(**good), (0.0, 0.0, 1.0))
    with pytest.raises(KeyError, match="unknown parameter"):
        model.with_parameters({"massive": 1.0})
    with pytest.raises(AttributeError, match="has no 'speed'"):
        State(**good).speed


def test_state_is_a_named_immutable_record():
    x = State(vx=1.0, vy=2.0, r=3.0, omega=4.0)
    assert x.vy == 2.0 and x.names == ("vx", "vy", "r", "omega")
    assert x.replace(vy=5.0).vy == 5.0 and x.vy == 2.0
    with pytest.raises(AttributeError):
        x.vx = 3.0
    assert State.from_array(x.names, x.to_array()) == x
