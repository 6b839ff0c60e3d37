"""The simulated worlds of the paper: Σs (simple, deterministic) and Σc (complex, stochastic).

Paper §IV and §V-B: Σs is solved with optimal control, PILCO learns in Σc, and
"Σs is a deterministic version of Σc". Here:

* **Σs** (:func:`sigma_s`): the DART single-track model with the effects
  ``motor_curve``, ``rolling_resistance`` and ``combined_slip``: smooth, no
  internal states, so the optimal-control problem stays small. Without the
  motor curve or the resistances the wheel speed would grow without bound at
  full throttle; without combined slip the spinning wheels would keep full
  lateral grip, and there would be no power-on drift.
* **Σc** (:func:`sigma_c`): Σs plus ``servo_lag`` (steering actuator), additive
  process noise after each control step (:data:`SIGMA_C_PROCESS_NOISE`) and a
  per-episode random perturbation of the physical parameters
  (:data:`SIGMA_C_PERTURBATION`), drawn from an explicit generator.
* Σrw comes later: a simulator calibrated to the real logs, with effects Σc
  lacks (e.g. ``latency``, ``load_transfer``, ``friction_change``,
  ``motor_deadband``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from drift.vehicle.model import Model
from drift.vehicle.params import Values, VehicleParams
from drift.vehicle.simulate import Trajectory, simulate

#: effects of Σs, in order.
SIGMA_S_EFFECTS = ("motor_curve", "rolling_resistance", "combined_slip")
#: effects of Σc, in order.
SIGMA_C_EFFECTS = SIGMA_S_EFFECTS + ("servo_lag",)

#: Σc process noise: standard deviation added to each state after every 0.05 s
#: control step (units of the state: m/s, m/s, rad/s, rad/s of the wheel
#: (1 rad/s = 0.023 m/s at the wheel surface), rad).
SIGMA_C_PROCESS_NOISE: Mapping[str, float] = MappingProxyType(
    {"vx": 0.02, "vy": 0.02, "r": 0.05, "omega": 1.0, "delta": 0.005})

#: Σc per-episode perturbation: relative (log-normal) standard deviation of each
#: flat-named parameter, ``theta' = theta exp(s xi)``, ``xi ~ N(0, 1)``, clipped
#: to the parameter's bounds.
SIGMA_C_PERTURBATION: Mapping[str, float] = MappingProxyType({
    "mass": 0.03, "yaw_inertia": 0.10, "wheel_inertia": 0.20, "motor_force": 0.05,
    "tire_b_front": 0.10, "tire_d_front": 0.05, "tire_b_rear": 0.10, "tire_d_rear": 0.05,
    "tire_b_long": 0.15, "tire_d_long": 0.05, "rolling_resistance.c_roll": 0.10,
    "motor_curve.v_free": 0.05, "servo_lag.tau": 0.20})


def _with_effects(names, params: VehicleParams | None) -> Model:
    model = Model(params if params is not None else VehicleParams())
    for name in names:
        model = model.with_effect(name)
    return model


def sigma_s(params: VehicleParams | None = None) -> Model:
    """Σs: deterministic DART model with :data:`SIGMA_S_EFFECTS` at their defaults."""
    return _with_effects(SIGMA_S_EFFECTS, params)


@dataclass(frozen=True)
class NoisyModel:
    """A stochastic world: nominal ``model``, process noise and parameter perturbation.

    ``process_noise``: state name -> std per control step; ``perturbation``:
    flat parameter name -> relative std per episode. :meth:`sample` draws one
    episode's model; :meth:`simulate` runs one episode.
    """

    model: Model
    process_noise: Mapping[str, float] = field(default_factory=dict)
    perturbation: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "process_noise", Values(self.process_noise))
        object.__setattr__(self, "perturbation", Values(self.perturbation))
        specs = self.model.parameter_specs()
        for name, s in self.perturbation.items():
            if name not in specs:
                raise KeyError(f"perturbation names unknown parameter {name!r}; known: {sorted(specs)}")
            if not (np.isfinite(s) and s >= 0):
                raise ValueError(f"perturbation[{name!r}] must be a finite std >= 0, got {s}")
        states = set(self.model.state_names) | {"x", "y", "psi"}
        for name, s in self.process_noise.items():
            if name not in states:
                raise KeyError(f"process_noise names unknown state {name!r}; states: {sorted(states)}")
            if not (np.isfinite(s) and s >= 0):
                raise ValueError(f"process_noise[{name!r}] must be a finite std >= 0, got {s}")

    def sample(self, rng: np.random.Generator) -> Model:
        """One episode's model: each perturbed parameter ``theta exp(s xi)``, clipped to bounds."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError("sample needs rng=numpy.random.Generator (no global seeds)")
        specs, values = self.model.parameter_specs(), self.model.parameters()
        new = {}
        for name, s in self.perturbation.items():
            value = values[name] * float(np.exp(s * rng.standard_normal()))
            new[name] = float(np.clip(value, specs[name].lower, specs[name].upper))
        return self.model.with_parameters(new)

    def simulate(self, x0, controls, rng: np.random.Generator, **kwargs) -> Trajectory:
        """One episode: :meth:`sample` the model, then :func:`simulate` with process noise.

        ``kwargs`` go to :func:`~drift.vehicle.simulate.simulate` (``dt``,
        ``steps``, ``substeps``, ``engine`` — a :class:`Stepper` built for
        ``self.model`` serves every sampled model).
        """
        return simulate(self.sample(rng), x0, controls, rng=rng,
                        process_noise=self.process_noise, **kwargs)


def sigma_c(params: VehicleParams | None = None) -> NoisyModel:
    """Σc: :data:`SIGMA_C_EFFECTS`, :data:`SIGMA_C_PROCESS_NOISE`, :data:`SIGMA_C_PERTURBATION`."""
    return NoisyModel(_with_effects(SIGMA_C_EFFECTS, params), SIGMA_C_PROCESS_NOISE,
                      SIGMA_C_PERTURBATION)
