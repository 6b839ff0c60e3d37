"""Optimal control on Σs (paper §III, the GPOPS step), and the RBF policy it initialises.

Layers: :mod:`~drift.ocp.problem` (the problem on its own),
:mod:`~drift.ocp.transcription` (Legendre–Gauss–Radau and trapezoidal collocation),
:mod:`~drift.ocp.solve` (IPOPT, :class:`OCPSolution`), :mod:`~drift.ocp.tasks` (the car's
drift and turning problems, open-loop replay) and :mod:`~drift.ocp.rbf_init` (k-means +
evidence RBF fit). Typical use::

    solution = solve(drift_task(), LGR.held(60, 4))       # 3 s of commands held at 20 Hz
    policy = rbf_from_solution(solution, ("vx", "vy", "r", "omega"), ("steering",), 20, rng)
"""

from drift.ocp.problem import OCPDefinitionError, OCProblem
from drift.ocp.rbf_init import (
                             as_controller,
                             discretize,
                             policy_actions,
                             rbf_from_samples, rbf_from_solution, refine_network,
)
from drift.ocp.solve import ACCEPTED, OCPSolution, OCPSolveError, solve
from drift.ocp.tasks import (
                             Replay,
                             drift_target,
                             drift_task,
                             episode,
                             equilibrium_family,
                             replay,
                             sigma_s_model,
                             solve_min_time_held,
                             turning_task,
)
from drift.ocp.transcription import LGR, Trapezoid, lagrange_basis, radau_nodes

__all__ = ["ACCEPTED", "LGR", "OCPDefinitionError", "OCPSolution", "OCPSolveError", "OCProblem",
           "Replay", "Trapezoid", "as_controller", "discretize", "drift_target", "drift_task",
           "episode", "equilibrium_family", "lagrange_basis", "policy_actions", "radau_nodes",
           "rbf_from_samples", "rbf_from_solution", "refine_network", "replay", "sigma_s_model",
           "solve", "solve_min_time_held", "turning_task"]
