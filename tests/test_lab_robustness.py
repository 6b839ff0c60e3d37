"""Robustness of the lab (the lab issue): an effect outside the library, a small sensor bias,
a one-step input-delay mismatch — each on generated closed-loop logs through the adapter, at
the CI size of the acceptance suite. What is asserted is what the lab must report:

* an effect the library does not have: the "none of the above" row says the library is
  incomplete (whatever proxy effect the rule adopts meanwhile);
* a yaw bias of 0.02 rad in the motion-capture log on top of a hidden latency: the latency is
  still found, within 15 %, and the residual model reports the structure no effect explains;
* a delay of exactly one control step (0.05 s): found as latency within 15 %.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from drift.lab.generate import hidden_effect_dataset
from drift.lab.rank import rank_effects
from drift.simcar.sensors import LOW
from drift.vehicle import Effect, Param, sigma_s

SIZE = dict(n_train=3, n_heldout=2, duration_s=20.0)
RANK = dict(fit_params=("tire_d_rear", "motor_force"), horizon=5)


class DrivetrainFriction(Effect):
    """Coulomb friction torque in the drivetrain, ``T = T0 tanh(omega / omega0)`` (N m); not in
    the library, so the lab can only approximate it."""

    name = "drivetrain_friction"
    params = (Param("torque", "N m", 0.005, 0.0, 0.5, "Coulomb drivetrain torque"),
              Param("omega0", "rad/s", 5.0, 0.1, 100.0, "smoothing wheel speed"))

    def resistance(self, v, q, B):
        return 0.0, 0.0, v.torque * B.tanh(q.x.omega / v.omega0)


@functools.lru_cache(maxsize=None)
def ranking(case: str):
    if case == "outside":
        g = hidden_effect_dataset({DrivetrainFriction(): {"torque": 0.03}}, seed=0, **SIZE)
    elif case == "bias":
        sensor = dataclasses.replace(LOW, yaw_bias_rad=0.02, name="low+yaw bias")
        g = hidden_effect_dataset({"latency": {"delay": 0.08}}, seed=0, noise=sensor, **SIZE)
    else:
        g = hidden_effect_dataset({"latency": {"delay": 0.05}}, seed=0, **SIZE)
    return rank_effects(sigma_s(), g.train, g.heldout, rng=np.random.default_rng(0), **RANK)


def test_effect_outside_the_library_is_reported_as_missing():
    r = ranking("outside")
    assert r.library_incomplete, r.verdict
    assert "library is incomplete" in r.verdict


def test_sensor_bias_does_not_hide_the_latency_and_is_reported():
    r = ranking("bias")
    assert r.adopted == "latency", r.verdict
    delay = r.fits["latency"].values["latency.delay"]
    assert abs(delay - 0.08) <= 0.15 * 0.08, delay
    assert r.library_incomplete, r.verdict


def test_one_step_delay_mismatch_is_found_as_latency():
    r = ranking("onestep")
    assert r.adopted == "latency", r.verdict
    delay = r.fits["latency"].values["latency.delay"]
    assert abs(delay - 0.05) <= 0.15 * 0.05, delay
