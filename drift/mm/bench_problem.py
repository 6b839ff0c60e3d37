"""The standard speed problems ``bench-car`` and ``bench-car-small`` (../shared/reference/bench):
expected cumulative cost and its gradient for a 4-state GP dynamics model with a 50-centre RBF
policy (n = 200 or 50 training points, H = 40 or 20 steps)."""

from __future__ import annotations

import json

import numpy as np

from drift.mm.loss import SaturatingCost
from drift.mm.policy import RBFPolicy
from drift.mm.propagate import GPDynamics, Plant, value_and_grad


def load(name: str) -> dict:
    """The named case of ``bench_car.json``: its problem (ready to evaluate) and reference outputs."""
    from drift.paths import reference_dir

    doc = json.loads((reference_dir() / "bench" / "bench_car.json").read_text())
    case = next((c for c in doc["cases"] if c["name"] == name), None)
    if case is None:
        raise KeyError(f"no bench case {name!r} in bench_car.json")
    I = case["inputs"]
    A = lambda k: np.asarray(I[k], dtype=float)
    idx = lambda k: tuple(int(i) - 1 for i in np.atleast_1d(I[k]))
    m0 = np.atleast_1d(A("m0"))
    problem = dict(
        policy=RBFPolicy(A("policy_inputs"), A("policy_targets").reshape(-1, 1),
                         A("policy_hyp").reshape(-1, 1), np.atleast_1d(A("maxU"))),
        m0=m0, S0=A("S0"),
        plant=Plant(D0=len(m0), angi=idx("plant_angi_matlab"), dyni=idx("plant_dyni_matlab"),
                    poli=idx("plant_poli_matlab"), difi=idx("plant_difi_matlab")),
        dynamics=GPDynamics.from_data(A("dyn_X"), A("dyn_Y"), A("dyn_hyp")),
        cost=SaturatingCost(A("cost_W"), np.atleast_1d(A("cost_z"))),
        H=len(case["outputs"]["cost_traj"]), gamma=float(I["gamma"]))
    return {"problem": problem, "reference": case["outputs"]}


def evaluate(problem: dict, grad: bool = True):
    """``(J, dJ/dp)`` of a loaded problem."""
    p = problem
    J, g, _ = value_and_grad(p["policy"], p["m0"], p["S0"], p["plant"], p["dynamics"], p["cost"],
                             p["H"], p["gamma"], grad=grad)
    return J, g


def _case(label: str, name: str):
    from drift.benchcase import Case

    return Case(name=label, setup=lambda: load(name)["problem"], run=evaluate)


def case_bench_car():
    return _case("bench-car J+dJ/dp", "bench-car")


def case_bench_car_small():
    return _case("bench-car-small J+dJ/dp", "bench-car-small")
