"""The compiled roll-out (:mod:`drift.mm.fused`) computes the same bits as the step-by-step path.

``value_and_grad`` takes the compiled roll-out wherever :func:`drift.mm.fused.plan` covers the
problem; ``compiled=False`` forces the Python path. Both must give equal arrays (not close ones):
the committed results were computed by the Python path, and their canaries compare bits."""

from __future__ import annotations

import numpy as np
import pytest

from drift.mm import fused
from drift.mm.bench_problem import load
from drift.mm.checks import MomentMatchingError
from drift.mm.policy import RBFPolicy
from drift.mm.propagate import WithNoise, value_and_grad


def _both(p, dynamics=None, policy=None, grad=True):
    args = (policy or p["policy"], p["m0"], p["S0"], p["plant"], dynamics or p["dynamics"],
            p["cost"], p["H"], p["gamma"])
    return value_and_grad(*args, grad=grad), value_and_grad(*args, grad=grad, compiled=False)


def _assert_same(a, b):
    (Ja, ga, ra), (Jb, gb, rb) = a, b
    assert Ja == Jb
    for x, y in ((ra.M, rb.M), (ra.S, rb.S), (ra.cost, rb.cost), (ra.cost_var, rb.cost_var)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    if ga is not None or gb is not None:
        np.testing.assert_array_equal(ga, gb)


@pytest.mark.parametrize("name", ["bench-car", "bench-car-small"])
def test_bench_cases_same_bits(name):
    p = load(name)["problem"]
    assert fused.plan(p["policy"], p["plant"], p["dynamics"], p["cost"]) is not None
    _assert_same(*_both(p))


def test_with_noise_and_saturation_same_bits():
    p = load("bench-car-small")["problem"]
    pol = p["policy"]
    sat = RBFPolicy(pol.inputs, pol.targets, pol.hyp, pol.max_u, "gSat")
    noise = WithNoise(p["dynamics"], np.linspace(1e-4, 4e-4, len(p["m0"])))
    assert fused.plan(sat, p["plant"], noise, p["cost"]) is not None
    _assert_same(*_both(p, dynamics=noise, policy=sat))
    _assert_same(*_both(p, dynamics=noise, grad=False))


def test_car_learning_problem_same_bits():
    """The problem of a car learning run's first update (Σc, the optimal-control prior)."""
    from drift.pilco import learn_model, moment_dynamics
    from drift.studies import car_sim

    cfg = car_sim.CarStudyConfig(H=20, max_points=60, n_basis=10)
    world = car_sim.sigma_c_world(cfg)
    rng = np.random.default_rng(3)
    policy = car_sim.ocp_policy(cfg, np.random.default_rng(0))
    model = learn_model([world.rollout(policy, cfg.H, rng)], rng, restarts=1, max_points=60)
    for dyn in (moment_dynamics(model), WithNoise.from_model(moment_dynamics(model), model)):
        args = (policy, world.m0, world.S0, world.plant, dyn, world.cost, cfg.H)
        assert fused.plan(policy, world.plant, dyn, world.cost) is not None
        _assert_same(value_and_grad(*args), value_and_grad(*args, compiled=False))


def test_non_finite_state_is_refused_by_both():
    p = load("bench-car-small")["problem"]
    S0 = np.array(p["S0"], dtype=float)
    S0[0, 0] = np.inf
    for compiled in (True, False):
        with pytest.raises(MomentMatchingError):
            value_and_grad(p["policy"], p["m0"], S0, p["plant"], p["dynamics"], p["cost"],
                           p["H"], p["gamma"], compiled=compiled)


@pytest.mark.parametrize("expl", [0.0, 0.7])
def test_the_exploration_term_same_bits(expl):
    """With ``expl`` the compiled roll-out still gives the Python path's bits (J and dJ/dp)."""
    p = load("bench-car-small")["problem"]
    noise = WithNoise(p["dynamics"], np.linspace(1e-4, 4e-4, len(p["m0"])))
    args = (p["policy"], p["m0"], p["S0"], p["plant"], noise, p["cost"], p["H"], p["gamma"])
    a = value_and_grad(*args, expl=expl)
    b = value_and_grad(*args, expl=expl, compiled=False)
    _assert_same(a, b)
    if expl:
        assert a[0] > a[2].J
