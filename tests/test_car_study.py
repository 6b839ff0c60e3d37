"""The car learning runs (drift.studies.car_sim) and the real-world runs (drift.studies.car_rw), tiny."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from drift.domains.car import DriftTask
from drift.domains.live_car import LiveCarWorld
from drift.ocp import policy_actions
from drift.studies import car_rw, car_sim

TINY = car_sim.CarStudyConfig(H=20, n_iter=1, opt_iter=3, max_points=60, n_basis=10, n_eval=2)


@pytest.mark.parametrize("task", ["drift", "turn"])
def test_prior_reproduces_the_optimal_actions_along_the_optimal_trajectory(task):
    cfg = car_sim.CarStudyConfig(task=task)
    X, U = car_sim.ocp_samples(car_sim.ocp_solution(cfg), cfg)
    assert X.shape[1] == len(car_sim.make_task(cfg).state_names) and len(U) == len(X)
    policy = car_sim.ocp_policy(cfg, np.random.default_rng(0))
    err = policy_actions(policy, X) - U
    assert np.sqrt(np.mean(err ** 2)) < 0.05, np.sqrt(np.mean(err ** 2, axis=0))


def test_drift_samples_start_at_rest_and_end_at_the_target():
    cfg = car_sim.CarStudyConfig(task="drift")
    X, U = car_sim.ocp_samples(car_sim.ocp_solution(cfg), cfg)
    target = car_sim.drift_target(cfg)
    np.testing.assert_allclose(X[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(X[-1, :3], target.z[:3], atol=0.05)


def test_random_policy_shapes():
    task = car_sim.make_task(car_sim.CarStudyConfig(task="turn"))
    p = car_sim.random_rbf_policy(task, 7, np.random.default_rng(0))
    assert p.inputs.shape == (7, 6) and p.targets.shape == (7, 2)
    assert np.all(np.abs(p(task.m0)) <= 1.0)


def test_learning_run_is_cached_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path))
    a = car_sim.learning_run(0, TINY, "random")
    assert len(list(tmp_path.glob("car_learning_run-*.json"))) == 1
    b = car_sim.learning_run(0, TINY, "random")
    np.testing.assert_array_equal(a.costs, b.costs)
    assert len(a.costs) == TINY.n_iter + 1 and len(a.learned) == TINY.n_eval
    assert np.all((a.learned_costs >= 0) & (a.learned_costs <= TINY.H))
    # every update's policy is evaluated, on the same draws (common random numbers)
    assert a.curve.shape == (TINY.n_iter + 1, TINY.n_eval) and len(a.policies) == TINY.n_iter + 1
    np.testing.assert_array_equal(a.curve[-1], a.learned_costs)
    np.testing.assert_array_equal(a.curve[0], a.initial_costs)
    assert a.pred_mean.shape == a.pred_std.shape == (TINY.n_iter, TINY.H + 1, 4)
    assert np.all(a.pred_std >= 0) and np.all(np.isfinite(a.pred_mean))
    np.testing.assert_allclose(a.pred_mean[:, 0], np.zeros((TINY.n_iter, 4)))   # m0: at rest
    again = car_sim.evaluate(car_sim.sigma_c_world(TINY), a.initial_policy, TINY, 0)
    np.testing.assert_array_equal([e.total_cost for e in again], a.initial_costs)
    with pytest.raises(ValueError, match="init"):
        car_sim.learning_run(0, TINY, "expert")


def test_a_run_stopped_early_is_the_run_with_fewer_updates(tmp_path, monkeypatch):
    """``at(k)`` is the run of ``k`` updates: later updates change nothing before them."""
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path))
    two = car_sim.learning_run(0, replace(TINY, n_iter=2), "ocp")
    one = car_sim.learning_run(0, TINY, "ocp")
    cut = two.at(1)
    np.testing.assert_array_equal(cut.costs, one.costs)
    np.testing.assert_array_equal(cut.curve, one.curve)
    np.testing.assert_array_equal(cut.predicted, one.predicted)
    np.testing.assert_array_equal(cut.learned_policy.params, one.learned_policy.params)
    assert cut.n_updates == 1 and two.best_update in (0, 1, 2)
    with pytest.raises(ValueError, match="k must be"):
        two.at(3)


class _WallCar:
    """A LiveCar stand-in whose log ends after ``k`` steps, as when leaving the arena."""

    def __init__(self, k):
        from drift.simcar import sigma_rw_car

        self.inner = sigma_rw_car(np.random.default_rng(0))
        self.k = k

    def reset(self):
        self.inner.reset()

    def run(self, policy, steps, dt):
        return self.inner.run(policy, min(steps, self.k), dt)


def test_an_episode_cut_short_is_charged_the_full_cost():
    target = car_sim.drift_target(car_sim.CarStudyConfig())
    world = LiveCarWorld(_WallCar(8), DriftTask(target), wheel_radius=0.0233)
    ep = world.rollout(lambda x: np.array([-0.3]), 20, np.random.default_rng(0))
    assert len(ep.x) <= 9 and len(ep.u) == len(ep.x) - 1 and len(ep.cost) == 20
    assert np.all(ep.cost[len(ep.x) - 1:] == 1.0)
    assert world.seconds == pytest.approx((len(ep.x) - 1) * 0.05)


def test_seconds_to_reach_and_radius():
    ep = lambda c, n: type("E", (), {"total_cost": c, "x": np.zeros((n + 1, 4))})()
    run = car_rw.RealWorldRun(method="m", seed=0, episodes=(ep(50, 60), ep(40, 20), ep(20, 60)),
                              sim_policy=None, final_policy=None, sim_eval=(), final_eval=())
    assert car_rw.seconds_to_reach(run, 30) == pytest.approx(3.0 + 1.0 + 3.0)
    assert car_rw.seconds_to_reach(run, 10) == float("inf")
    t = np.linspace(0, 2, 41)
    circle = pd.DataFrame({"t": t, "x": 0.3 + 0.8 * np.sin(3 * t), "y": -0.8 + 0.8 * np.cos(3 * t)})
    assert car_rw.achieved_radius(circle) == pytest.approx(0.8, rel=1e-9)


def test_scratch_run_on_sigma_rw_tiny():
    cfg = car_rw.RealWorldConfig(H=20, opt_iter=3, max_points=60, n_basis=10, n_eval=1, scratch_iter=1)
    run = car_rw._scratch(0, cfg)
    assert len(run.episodes) == 2 and len(run.final_eval) == 1
    assert np.all(run.seconds <= 1.0 + 1e-9)


def test_forward_only_shares_line4_and_the_first_sigma_rw_episode_with_algorithm1():
    cfg = car_rw.RealWorldConfig(H=10, sim_iter=1, real_iter=1, replan_iter=1, opt_iter=2, max_points=40,
                                 n_basis=5, n_sim_instances=2, n_replan_instances=1, max_outer=1,
                                 forward_iter=1, n_eval=1)
    alg1, forward = car_rw._alg1(0, cfg), car_rw._forward_only(0, cfg)
    assert len(alg1.info["line4_scores"]) == 2
    assert alg1.info["line4_scores"] == forward.info["line4_scores"]
    np.testing.assert_array_equal(alg1.sim_policy.params, forward.sim_policy.params)
    np.testing.assert_array_equal(alg1.episodes[0].x, forward.episodes[0].x)   # same first Σrw episode
    assert len(forward.episodes) == 2                                           # + forward_iter updates


def test_options_added_later_are_left_out_of_the_key_at_their_defaults():
    """A stored learning run keeps its key when an option is added: at its default the option is
    not in the key, away from it it is (so a run with it is another result)."""
    from drift.studies.car_sim import _LATER_OPTIONS, CarStudyConfig, _cfg_key

    base = _cfg_key(CarStudyConfig(**_LATER_OPTIONS))      # every later option at its stored value
    assert not set(_LATER_OPTIONS) & set(base)
    for name, value in (("propagate_noise", True), ("curb_snr", 100.0), ("curb_ls", 10.0),
                        ("drive", "rear")):
        key = _cfg_key(CarStudyConfig(**{**_LATER_OPTIONS, name: value}))
        assert key[name] == value and {k: v for k, v in key.items() if k != name} == base


def test_the_curb_reaches_the_gp_fit(monkeypatch):
    """``curb_snr`` and ``curb_ls`` of a car study go from its PILCO configuration to the
    evidence maximization of every GP fit, the subset's probe fit included."""
    import drift.gp.subset as subset_mod
    import drift.pilco as pilco_mod
    from drift.studies.car_sim import CarStudyConfig

    cfg = CarStudyConfig(curb_snr=50.0, curb_ls=5.0, max_points=8).pilco_config()
    asked = []

    class Stop(Exception):
        pass

    def learn_spy(episodes, rng, **kw):
        asked.append(kw)
        raise Stop

    monkeypatch.setattr(pilco_mod, "learn_model", learn_spy)
    with pytest.raises(Stop):
        pilco_mod.pilco(None, None, np.random.default_rng(0), cfg, episodes=[object()])
    assert asked[0]["curb_snr"] == 50.0 and asked[0]["curb_ls"] == 5.0
    monkeypatch.undo()

    fitted = []
    real_fit = subset_mod.fit

    def fit_spy(*args, **kw):
        fitted.append((kw["curb_snr"], kw["curb_ls"]))
        return real_fit(*args, **kw)

    monkeypatch.setattr(subset_mod, "fit", fit_spy)
    rng = np.random.default_rng(0)

    class Ep:
        x = rng.standard_normal((21, 3))
        u = rng.standard_normal((20, 1))

    pilco_mod.learn_model([Ep()], rng, restarts=1, max_points=cfg.max_points,
                          curb_snr=cfg.curb_snr, curb_ls=cfg.curb_ls)
    assert fitted == [(50.0, 5.0)]          # 20 points > 8: the probe fit, then the subset
