"""Σs and Σc: their effects, noise and per-episode parameter perturbation."""

import numpy as np
import pytest

from drift.vehicle import (SIGMA_C_EFFECTS, SIGMA_C_PERTURBATION, SIGMA_S_EFFECTS, NoisyModel,
                           Stepper, VehicleParams, sigma_c, sigma_s, simulate)

R_W = VehicleParams().wheel_radius
CRUISE = dict(vx=2.0, vy=0.0, r=0.0, omega=2.0 / R_W)


def test_sigma_s_is_deterministic_and_sigma_c_adds_effects_and_noise():
    s, c = sigma_s(), sigma_c()
    assert s.effect_names == SIGMA_S_EFFECTS
    assert c.model.effect_names == SIGMA_C_EFFECTS
    assert set(SIGMA_S_EFFECTS) < set(SIGMA_C_EFFECTS)
    assert c.model.without_effect("servo_lag") == s
    assert all(value > 0 for value in c.process_noise.values())
    heavier = sigma_s(VehicleParams(mass=2.0))
    assert heavier.params.mass == 2.0 and heavier.effect_names == SIGMA_S_EFFECTS


def test_sampled_models_are_reproducible_perturbed_and_within_bounds():
    world = sigma_c()
    a = world.sample(np.random.default_rng(3))
    b = world.sample(np.random.default_rng(3))
    c = world.sample(np.random.default_rng(4))
    assert a == b and a != c
    specs, nominal = world.model.parameter_specs(), world.model.parameters()
    draws = [world.sample(np.random.default_rng(seed)).parameters() for seed in range(200)]
    for name, sigma in SIGMA_C_PERTURBATION.items():
        values = np.array([d[name] for d in draws])
        assert np.all((values >= specs[name].lower) & (values <= specs[name].upper))
        log_ratio = np.log(values / nominal[name])
        assert np.std(log_ratio) == pytest.approx(sigma, rel=0.25)
    untouched = set(nominal) - set(SIGMA_C_PERTURBATION)
    assert all(draws[0][name] == nominal[name] for name in untouched)


def test_episodes_differ_by_seed_and_repeat_with_the_same_seed():
    world = sigma_c()
    U = np.tile([0.3, 0.5], (20, 1))
    stepper = Stepper(world.model)
    a = world.simulate(CRUISE, U, np.random.default_rng(11), engine=stepper)
    b = world.simulate(CRUISE, U, np.random.default_rng(11), engine=stepper)
    c = world.simulate(CRUISE, U, np.random.default_rng(12), engine=stepper)
    np.testing.assert_array_equal(a.states, b.states)
    assert not np.allclose(a.states, c.states)
    clean = simulate(world.model, CRUISE, U)
    spread = np.std([world.simulate(CRUISE, U, np.random.default_rng(s), engine=stepper).r[-1]
                     for s in range(8)])
    assert 0.0 < spread < 0.5 * abs(clean.r[-1])


def test_noisy_model_validates_its_specification():
    with pytest.raises(KeyError, match="unknown parameter 'servo_lag.tau'"):
        NoisyModel(sigma_s(), perturbation={"servo_lag.tau": 0.1})
    with pytest.raises(KeyError, match="unknown state 'delta'"):
        NoisyModel(sigma_s(), process_noise={"delta": 0.1})
    with pytest.raises(ValueError, match="finite std"):
        NoisyModel(sigma_s(), process_noise={"vx": -1.0})
    with pytest.raises(TypeError, match="Generator"):
        sigma_c().sample(42)


def test_worlds_survive_pickling_for_parallel_workers():
    import pickle

    world = sigma_c()
    copy = pickle.loads(pickle.dumps(world))
    assert copy == world
    U = np.tile([0.3, 0.5], (10, 1))
    np.testing.assert_array_equal(copy.simulate(CRUISE, U, np.random.default_rng(5)).states,
                                  world.simulate(CRUISE, U, np.random.default_rng(5)).states)
