"""The simulated worlds of the paper: Σs (simple, deterministic) and Σc (complex, stochastic).

Paper §IV and §V-B: Σs is solved with optimal control, PILCO learns in Σc, and
"Σs is a deterministic version of Σc". Here:

* **Σc** (:func:`sigma_c`): the DART single-track model with the effects
  :data:`SIGMA_C_EFFECTS` (``motor_curve``, ``rolling_resistance``,
  ``combined_slip``, ``servo_lag``), additive process noise after each control
  step (:data:`SIGMA_C_PROCESS_NOISE`) and a per-episode random perturbation of
  the physical parameters (:data:`SIGMA_C_PERTURBATION`, scaled by
  ``perturbation_scale``), drawn from an explicit generator. What is random,
  how much, and which part the paper asks for: ``docs/sigma-c.md``.
* **Σs** (:func:`sigma_s_world`): Σc with its stochasticity switched off
  (:meth:`NoisyModel.deterministic`): the same effects, the servo lag
  included, at the same nominal parameters. Its ``model`` is what the
  optimal-control problems of :mod:`drift.ocp` are solved on, so their
  solutions command steering the servo can follow.
* :func:`sigma_s` is the servo-less base model (:data:`SIGMA_S_EFFECTS`): the
  nominal model the discrepancy lab (:mod:`drift.lab`) starts from, which
  treats ``servo_lag`` as a candidate missing effect. It was Σs before Σs
  became Σc without noise; the name is kept for the lab.
* Σrw comes later: a simulator calibrated to the real logs, with effects Σc
  lacks (e.g. ``latency``, ``load_transfer``, ``friction_change``,
  ``motor_deadband``).

Without the motor curve or the resistances the wheel speed would grow without
bound at full throttle; without combined slip the spinning wheels would keep
full lateral grip, and there would be no power-on drift.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from drift.vehicle.model import Model
from drift.vehicle.params import Values, VehicleParams
from drift.vehicle.simulate import Trajectory, simulate

#: effects of the servo-less base model :func:`sigma_s` (the lab's nominal model), in order.
SIGMA_S_EFFECTS = ("motor_curve", "rolling_resistance", "combined_slip")
#: effects of Σc, and of Σs (Σc without its stochasticity), in order.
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
    """The servo-less base model: the DART car with :data:`SIGMA_S_EFFECTS` at their defaults.

    The lab's nominal model (``servo_lag`` is one of its candidate missing effects). The
    paper's Σs, Σc without its stochasticity, is :func:`sigma_s_world`.
    """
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

    def deterministic(self) -> "NoisyModel":
        """The same nominal model without process noise or perturbation (Σs from Σc)."""
        return NoisyModel(self.model)

    def scaled(self, perturbation: float = 1.0, process_noise: float = 1.0) -> "NoisyModel":
        """The same world with every perturbation std times ``perturbation`` and every
        process-noise std times ``process_noise`` (dimensionless factors >= 0; 0 switches
        that source off, 1 leaves it as it is). Entries scaled to 0 are dropped: they draw no
        random numbers, so a world scaled to ``(0, 0)`` uses an episode's generator exactly as
        :meth:`deterministic` does and gives the same episodes."""
        for name, k in (("perturbation", perturbation), ("process_noise", process_noise)):
            if not (np.isfinite(k) and k >= 0):
                raise ValueError(f"{name} scale must be a finite number >= 0, got {k}")
        return NoisyModel(self.model,
                          {n: process_noise * s for n, s in self.process_noise.items()
                           if process_noise * s > 0},
                          {n: perturbation * s for n, s in self.perturbation.items()
                           if perturbation * s > 0})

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


def sigma_c(params: VehicleParams | None = None, *, perturbation_scale: float = 1.0,
            process_noise_scale: float = 1.0) -> NoisyModel:
    """Σc: :data:`SIGMA_C_EFFECTS`, :data:`SIGMA_C_PROCESS_NOISE` times ``process_noise_scale``
    and :data:`SIGMA_C_PERTURBATION` times ``perturbation_scale`` (the knob of the sensitivity
    study in ``docs/sigma-c.md``: 0 switches the per-episode perturbation off, 1 is the
    default). The scales multiply the standard deviations."""
    world = NoisyModel(_with_effects(SIGMA_C_EFFECTS, params), SIGMA_C_PROCESS_NOISE,
                       SIGMA_C_PERTURBATION)
    if perturbation_scale == 1.0 and process_noise_scale == 1.0:
        return world
    return world.scaled(perturbation_scale, process_noise_scale)


def sigma_s_world(params: VehicleParams | None = None) -> NoisyModel:
    """Σs: Σc without its stochasticity (paper §V-B, "a deterministic version of Σc").

    :func:`sigma_c` ``.deterministic()``: the effects :data:`SIGMA_C_EFFECTS`, servo lag
    included, at the same nominal parameters, no process noise, no perturbation. ``.model``
    is the model the optimal-control problems are solved on.
    """
    return sigma_c(params).deterministic()
