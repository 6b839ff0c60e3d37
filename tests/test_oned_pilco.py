"""The 1-D domain, the PILCO loop, Algorithm 1 and the result cache, on tiny budgets."""

from __future__ import annotations

import numpy as np
import pytest

import drift.studies.oned
from drift.domains import oned
from drift.mm.policy import LinearPolicy
from drift.pilco import PilcoConfig, pilco, transitions


def test_eq6_dynamics_exact():
    w = oned.OneDWorld(noise_std=0.0, x0_std=0.0)
    rng = np.random.default_rng(0)
    for u, v in ((0.5, -3 * 0.25), (-0.5, -5 * 0.25), (1.0, -3.0), (-1.0, -5.0), (0.0, 0.0)):
        assert w.step(np.array([1.0]), np.array([u]), rng)[0] == pytest.approx(1.0 + 0.05 * v, abs=1e-15)
    assert oned.real_world().b == 1.25 and oned.sim_world().b == 5.0
    assert w.step(np.array([1.0]), np.array([7.0]), rng)[0] == pytest.approx(1.0 - 0.05 * 3.0)  # clipped


def test_transitions_are_state_differences():
    w = oned.sim_world()
    rng = np.random.default_rng(1)
    ep = w.rollout(lambda x: np.array([-0.5]), 10, rng)
    X, Y = transitions([ep])
    np.testing.assert_array_equal(X[:, 0], ep.x[:-1, 0])
    np.testing.assert_array_equal(Y[:, 0], np.diff(ep.x[:, 0]))
    with pytest.raises(ValueError, match="no episodes"):
        transitions([])


def test_pilco_improves_a_bad_policy_in_the_simulator():
    w = oned.sim_world()
    rng = np.random.default_rng(5)
    start = LinearPolicy(A=np.array([[-0.2]]), b=np.array([0.0]), max_u=np.ones(1))
    cfg = PilcoConfig(H=40, n_iter=2, opt_iter=15, gp_restarts=1)
    ep0 = w.rollout(lambda x: w.random_action(rng), 40, rng)
    run = pilco(w, start, rng, cfg, episodes=[ep0])
    before = np.mean([w.rollout(start, 40, np.random.default_rng(k)).total_cost for k in range(3)])
    after = np.mean([w.rollout(run.policy, 40, np.random.default_rng(k)).total_cost for k in range(3)])
    assert after < before - 3.0, (before, after)
    assert len(run.episodes) == 3 and len(run.iterations) == 2
    assert all(np.isfinite(it.predicted_J) for it in run.iterations)


def test_algorithm1_runs_its_lines_in_order(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path))
    cfg = drift.studies.oned.make_config(H=15, sim_iter=1, real_iter=1, replan_iter=1, opt_iter=3,
                                         n_sim_instances=2, n_replan_instances=2, max_outer=2, eps=1e9)
    res = drift.studies.oned.run_seed(3, cfg, jobs=1)
    assert [s.line for s in res.stages] == [4, 6, 7]        # eps huge: stops after one re-planning
    assert res.converged and len(res.policy_steps) == 1
    assert len(res.stage(4).candidates) == 2 and len(res.stage(7).scores) == 2
    # the Σrw GP of line 6 has the Σc GP as its prior mean (forward transfer)
    assert res.stage(6).run.model.prior_mean is not None
    # cached: a second call reads the stored result (same object contents, no recomputation)
    files = list(tmp_path.glob("oned_alg1-*.json"))
    assert len(files) == 1
    monkeypatch.setattr(drift.studies.oned, "algorithm1", lambda *a, **k: pytest.fail("recomputed"))
    again = drift.studies.oned.run_seed(3, cfg, jobs=1)
    np.testing.assert_array_equal(again.stage(4).run.policy.params, res.stage(4).run.policy.params)
    summary = drift.studies.oned.summarize(res, cfg, 3, n_eval=1, n_restarts=1)
    assert set(summary) >= {"u0_sim", "u0_forward", "u0_replanned", "cost_final", "all_claims"}
    # the restart baseline's restarts in worker processes: the same policies, the same best
    serial = drift.studies.oned.restart_baseline(res.stage(6).run.model, 15, 2, 5, 3, jobs=1)
    pooled = drift.studies.oned.restart_baseline(res.stage(6).run.model, 15, 2, 5, 3, jobs=2)
    assert serial[1] == pooled[1]
    np.testing.assert_array_equal(serial[0].params, pooled[0].params)


def test_policy_optimizer_without_any_finite_cost_is_an_error():
    from drift.mm.checks import MomentMatchingError
    from drift.pilco import PolicyOptimizationError, optimize_policy

    class Broken:
        input_dim = 2

        def moments(self, m, s):
            raise MomentMatchingError("broken on purpose")

    w = oned.sim_world()
    pol = LinearPolicy(A=np.array([[-0.2]]), b=np.array([0.0]), max_u=np.ones(1))
    with pytest.raises(PolicyOptimizationError, match="no finite expected cost"):
        optimize_policy(pol, Broken(), w, 10, max_iter=3)


def test_line4_instances_start_as_sim_start_says():
    from drift.algorithm1 import Alg1Config, instance_seeds, line4

    start = oned.random_linear_policy(np.random.default_rng(7))
    no_update = PilcoConfig(H=10, n_iter=0, opt_iter=1, gp_restarts=1)   # the policy stays the start
    for mode, expected in (("all", [True, True, True]), ("first", [True, False, False])):
        cfg = Alg1Config(sim=no_update, n_sim_instances=3, sim_start=mode)
        stage = line4(oned.sim_world(), oned.random_linear_policy, cfg, instance_seeds(0), jobs=1,
                      sim_start_policy=start)
        same = [np.array_equal(r.policy.params, start.params) for r in stage.candidates]
        assert same == expected, mode
        assert len(stage.scores) == 3 and stage.run is stage.candidates[int(np.argmin(stage.scores))]
    # own seeds: the instances' exploration episodes differ
    first_x = [r.episodes[0].x for r in stage.candidates]
    assert not np.array_equal(first_x[0], first_x[1])
    with pytest.raises(ValueError, match="sim_start"):
        Alg1Config(sim_start="best")
    with pytest.raises(ValueError, match="at least one instance"):
        Alg1Config(n_sim_instances=0)


def test_a_policy_whose_moments_overflow_is_a_failed_point_not_a_crash(monkeypatch):
    """Far out along a line search the policy's own moments can fail with an arithmetic error
    (an overflowing Gram matrix ends in a division by zero in the compiled kernel): the
    optimizer must treat that point as having no finite cost and keep the best finite one."""
    import drift.pilco as pilco_mod

    def value_and_grad(policy, m0, S0, plant, dynamics, cost, H, gamma, expl=0.0):
        p = policy.params
        if np.any(np.abs(p) > 0.5):
            raise ZeroDivisionError("division by zero")
        return float(np.sum((p - 1.0) ** 2)), 2.0 * (p - 1.0), None

    monkeypatch.setattr(pilco_mod, "value_and_grad", value_and_grad)
    w = oned.sim_world()
    pol = LinearPolicy(A=np.array([[0.0]]), b=np.array([0.0]), max_u=np.ones(1))
    best, J, _ = pilco_mod.optimize_policy(pol, None, w, 10, max_iter=20)
    assert np.isfinite(J) and np.all(np.abs(best.params) <= 0.5)
    assert J < float(np.sum((pol.params - 1.0) ** 2))            # it moved toward the optimum
