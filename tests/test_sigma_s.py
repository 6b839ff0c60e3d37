"""Σs is Σc without its stochasticity (paper §V-B): same effects, servo lag included, same
nominal parameters; the knob on Σc's per-episode perturbation; the straight run's commands."""

from dataclasses import replace

import numpy as np
import pytest

from drift.ocp import drift_task, sigma_s_model, turning_task
from drift.studies import car_sim
from drift.vehicle import (SIGMA_C_EFFECTS, SIGMA_C_PERTURBATION, SIGMA_C_PROCESS_NOISE,
                           VehicleParams, sigma_c, sigma_s_world, simulate, solve_straight)

R_W = VehicleParams().wheel_radius
CRUISE = dict(vx=2.0, vy=0.0, r=0.0, omega=2.0 / R_W)


def test_sigma_s_is_sigma_c_without_noise_or_perturbation():
    s, c = sigma_s_world(), sigma_c()
    assert s.model == c.model and s.model.effect_names == SIGMA_C_EFFECTS
    assert "delta" in s.model.state_names                    # the servo state
    assert not s.process_noise and not s.perturbation
    assert c.scaled(0.0, 0.0) == s == c.deterministic()
    # the optimal-control problems are solved on that model: one more state, the servo angle
    assert turning_task().info["model"] == s.model == drift_task().info["model"] == sigma_s_model()
    assert turning_task().state_names == s.model.state_names + ("x", "y", "psi")


@pytest.mark.parametrize("task", ["drift", "turn"])
def test_sigma_c_with_its_stochasticity_off_gives_sigma_s_trajectories_exactly(task):
    """The same policy from the same generator: bit for bit the same episodes."""
    cfg = car_sim.CarStudyConfig(task=task, perturbation_scale=0.0)
    quiet = car_sim.sigma_c_world(cfg, process_noise_scale=0.0)
    simple = car_sim.sigma_s_world(cfg)
    steer = lambda x: np.array([-0.4 + 0.05 * x[2], 0.6][:len(simple.task.action_names)])
    for seed in range(3):
        a = quiet.rollout(steer, 30, np.random.default_rng([seed, 1]))
        b = simple.rollout(steer, 30, np.random.default_rng([seed, 1]))
        np.testing.assert_array_equal(a.traj.states, b.traj.states)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.cost, b.cost)
    # with its stochasticity on, Σc's episodes differ from Σs's
    noisy = car_sim.sigma_c_world(replace(cfg, perturbation_scale=1.0))
    c = noisy.rollout(steer, 30, np.random.default_rng([0, 1]))
    assert not np.allclose(c.x, simple.rollout(steer, 30, np.random.default_rng([0, 1])).x)


def test_the_perturbation_knob_scales_the_per_episode_spread():
    for k in (0.5, 1.0, 2.0):
        world = sigma_c(perturbation_scale=k)
        assert dict(world.perturbation) == pytest.approx({n: k * s for n, s in
                                                          SIGMA_C_PERTURBATION.items()})
        assert dict(world.process_noise) == dict(SIGMA_C_PROCESS_NOISE)
    assert sigma_c(perturbation_scale=1.0) == sigma_c()
    off = sigma_c(perturbation_scale=0.0)
    assert not off.perturbation and off.sample(np.random.default_rng(0)) == off.model
    cfg = car_sim.CarStudyConfig(perturbation_scale=0.5)
    assert dict(car_sim.sigma_c_world(cfg).world.perturbation) == pytest.approx(
        {n: 0.5 * s for n, s in SIGMA_C_PERTURBATION.items()})
    # the figures' Σc is process noise alone: the study's default perturbation scale is 0
    assert car_sim.sigma_c_world(car_sim.CarStudyConfig()).world == sigma_c(perturbation_scale=0.0)
    assert car_sim.sigma_c_world(car_sim.CarStudyConfig(perturbation_scale=1.0)).world == sigma_c()
    with pytest.raises(ValueError, match="finite number >= 0"):
        sigma_c(perturbation_scale=-0.5)


def test_the_straight_run_is_held_by_its_commands():
    run = solve_straight(sigma_s_model(), 3.0)
    assert run.branch == "straight" and run.steering == 0.0 and 0.0 < run.throttle < 1.0
    assert run.residual < 1e-9 and run.stable and run.state.delta == 0.0
    assert run.wheel_surface_speed > 3.0                     # the driven wheels slip a little
    traj = simulate(run.model, run.state.as_dict(), np.tile([0.0, run.throttle], (60, 1)))
    np.testing.assert_allclose(traj.states[-1, :5], run.state.to_array()[:5], atol=1e-9)
    with pytest.raises(ValueError, match="speed"):
        solve_straight(sigma_s_model(), -1.0)


def test_sigma_s_still_drives_like_the_servo_less_model_in_steady_state():
    """The servo only delays the steering: a steady circle is the same point with delta added."""
    lagged = solve_straight(sigma_s_model(), 2.0)
    plain = solve_straight(sigma_s_model().without_effect("servo_lag"), 2.0)
    assert lagged.throttle == pytest.approx(plain.throttle, rel=1e-9)
    U = np.tile([0.3, 0.5], (20, 1))
    a = simulate(sigma_s_model(), CRUISE, U)
    b = simulate(sigma_s_model().without_effect("servo_lag"), CRUISE, U)
    assert abs(a.r[2]) < abs(b.r[2])                         # the lag: slower to turn in
