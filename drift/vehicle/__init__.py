"""Vehicle models: the DART car as a single-track model with named physical effects.

Layers: :mod:`~drift.vehicle.params` (units, bounds, DART defaults),
:mod:`~drift.vehicle.effects` (switchable physical effects),
:mod:`~drift.vehicle.model` (the equations, written once for numpy and CasADi),
:mod:`~drift.vehicle.simulate` (the rollout loop), :mod:`~drift.vehicle.worlds`
(Σc; Σs = Σc without its noise; the lab's servo-less base model) and
:mod:`~drift.vehicle.equilibrium` (steady circles and drifts).
"""

from drift.vehicle.backend import CA, NP, Backend
from drift.vehicle.effects import EFFECTS, Effect, describe_effects, get_effect
from drift.vehicle.equilibrium import (Equilibrium, NoEquilibriumError, linearize,
                                       solve_equilibrium, solve_straight)
from drift.vehicle.model import CORE, POSE, EnabledEffect, Input, Model, State
from drift.vehicle.params import GRAVITY, Param, Values, VehicleParams
from drift.vehicle.simulate import Stepper, Trajectory, simulate
from drift.vehicle.worlds import (SIGMA_C_EFFECTS, SIGMA_C_PERTURBATION, SIGMA_C_PROCESS_NOISE,
                                  SIGMA_S_EFFECTS, NoisyModel, sigma_c, sigma_s, sigma_s_world)

__all__ = ["CA", "NP", "Backend", "EFFECTS", "Effect", "describe_effects", "get_effect",
           "Equilibrium", "NoEquilibriumError", "linearize", "solve_equilibrium", "solve_straight",
           "CORE", "POSE", "EnabledEffect", "Input", "Model", "State", "GRAVITY", "Param", "Values",
           "VehicleParams", "Stepper", "Trajectory", "simulate", "SIGMA_C_EFFECTS",
           "SIGMA_C_PERTURBATION", "SIGMA_C_PROCESS_NOISE", "SIGMA_S_EFFECTS", "NoisyModel",
           "sigma_c", "sigma_s", "sigma_s_world"]
