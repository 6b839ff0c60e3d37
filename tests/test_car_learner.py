"""The car studies' learner and its convergence rule: the learned noise propagated through every
PILCO line, the rule that says where a group of learning curves is flat, the rise of a run from
its best update, the rear-driven car study, and the keys of the stored results."""

import numpy as np
import pytest

from drift.studies import car_rw, car_sim
from drift.studies.car_metrics import FLAT_UPDATES, convergence_update, rise_from_best


def _wiggle(level, runs=5, eps=0.2):
    """Curves at ``level`` with a run offset and a wiggle of ``eps`` whose sign alternates over
    the updates and the runs: no update's mean moves beyond noise from another's."""
    r = np.arange(runs)[:, None]
    k = np.arange(len(level))[None, :]
    return np.asarray(level)[None, :] + 0.5 * r + eps * (-1.0) ** (r + k)


def test_a_flat_group_converges_where_it_stops_moving():
    costs = _wiggle([30.0, 20.0, 12.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    c = convergence_update(costs)
    assert c.update == 3 and c.flat_updates == 4 and c.converged
    assert c.largest_step_se <= 2.0
    np.testing.assert_allclose(c.mean, costs.mean(axis=0))


def test_a_group_still_falling_ends_at_its_last_update_not_converged():
    costs = np.array([[30.0 - 2 * k + 0.1 * s for k in range(8)] for s in range(5)])
    costs += np.random.default_rng(1).normal(0.0, 0.05, costs.shape)
    c = convergence_update(costs)
    assert c.update >= 6 and not c.converged


def test_a_late_blow_up_moves_the_convergence_update_past_it():
    c = convergence_update(_wiggle([20.0, 8.0, 8.0, 8.0, 8.0, 8.0, 20.0, 20.0, 20.0, 20.0]))
    assert c.update == 6 and c.flat_updates == 3 and c.converged


def test_one_run_cannot_converge_and_bad_input_is_named():
    c = convergence_update(np.array([[3.0, 2.0, 1.0]]))
    assert c.update == 2 and not c.converged
    with pytest.raises(ValueError, match="shape"):
        convergence_update(np.ones(4))
    with pytest.raises(ValueError, match="non-finite"):
        convergence_update(np.array([[1.0, np.nan], [1.0, 2.0]]))


def test_the_rise_from_the_best_update_is_paired_over_the_executions():
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1.0, 20)
    curve = np.array([30.0, 10.0, 8.0, 12.0])[:, None] + noise[None, :] + rng.normal(0.0, 0.1, (4, 20))
    rise, best = rise_from_best(curve)
    assert best == 2 and rise > 20            # common noise cancels: 4 units in ~0.03 SE units
    flat, best_flat = rise_from_best(np.vstack([curve[:3], curve[2]]))
    assert flat == 0.0
    with pytest.raises(ValueError, match="curve"):
        rise_from_best(np.ones((1, 5)))


def test_the_learned_noise_is_added_to_every_predicted_step():
    from drift.mm.propagate import WithNoise
    from drift.pilco import with_learned_noise

    class Fake:
        input_dim = 3

        def moments(self, m, s):
            return m[:2], np.zeros((2, 2)), None, None

    class Model:
        log_hyp = np.array([[0.0, 0.0], [0.0, 0.0], [np.log(0.1), np.log(0.2)]])

    dyn = with_learned_noise(Fake(), Model())
    assert isinstance(dyn, WithNoise) and dyn.input_dim == 3
    _, S, _, _ = dyn.moments(np.zeros(3), np.eye(3))
    np.testing.assert_allclose(np.diag(S), [0.01, 0.04])


def test_the_car_studies_default_to_the_chosen_learner_and_old_keys_stay_theirs():
    cfg = car_sim.CarStudyConfig()
    assert cfg.propagate_noise and cfg.n_iter == 12 and cfg.n_eval == 20 and cfg.opt_iter == 10
    key = car_sim._cfg_key(cfg)
    assert key["propagate_noise"] is True and "drive" not in key
    old = car_sim._cfg_key(car_sim.CarStudyConfig(propagate_noise=False))
    assert "propagate_noise" not in old and "curb_snr" not in old
    assert car_sim._cfg_key(car_sim.CarStudyConfig(drive="rear"))["drive"] == "rear"
    rw = car_rw.RealWorldConfig()
    assert rw.propagate_noise and rw.pilco(3).propagate_noise and rw.n_eval == 20
    assert "propagate_noise" not in car_rw._key(0, car_rw.RealWorldConfig(propagate_noise=False))["cfg"]
    assert car_rw._key(0, rw)["cfg"]["propagate_noise"] is True
    assert car_sim.ABLATION_ARMS["reference"].propagate_noise is False
    assert car_sim.ABLATION_ARMS["noise"] == car_sim.CarStudyConfig(n_iter=12, n_eval=20)


def test_a_stored_key_without_the_later_options_recomputes_as_it_was_made(monkeypatch):
    seen = {}
    monkeypatch.setattr(car_sim, "_learning_run", lambda seed, cfg, init: seen.setdefault("cfg", cfg))
    key = car_sim._cfg_key(car_sim.CarStudyConfig(propagate_noise=False))
    car_sim._learning_run_from_params({"seed": 0, "init": "ocp", "cfg": key})
    assert seen["cfg"].propagate_noise is False and seen["cfg"].drive == "4wd"


def test_a_pilco_config_key_leaves_the_noise_option_out_at_the_reference_value():
    from dataclasses import asdict

    from drift.pilco import PilcoConfig, config_key

    assert "propagate_noise" not in config_key(asdict(PilcoConfig()))
    assert config_key(asdict(PilcoConfig(propagate_noise=True)))["propagate_noise"] is True


def test_the_rear_driven_study_has_its_own_counter_steered_target():
    with pytest.raises(ValueError, match="drive"):
        car_sim.CarStudyConfig(drive="front")
    cfg = car_sim.CarStudyConfig(drive="rear", throttle=0.6)
    target = car_sim.drift_target(cfg)
    assert np.sign(target.steering) != np.sign(target.r)          # the classic counter-steered drift
    four = car_sim.drift_target(car_sim.CarStudyConfig())
    assert np.sign(four.steering) == np.sign(four.r)              # Σs's 4WD drift steers into the turn
    assert "rear_drive" in car_sim.sigma_c_world(cfg).world.model.effect_names
    assert "rear_drive" not in car_sim.sigma_c_world(car_sim.CarStudyConfig()).world.model.effect_names


def test_a_report_names_a_store_inside_the_project_by_its_relative_path(tmp_path):
    from drift.lab.cli import display_path
    from drift.paths import REPO_ROOT

    assert display_path(REPO_ROOT / "data" / "results") == "data/results"
    assert display_path(tmp_path) == str(tmp_path.resolve())


def test_the_convergence_claim_and_the_curve_table_read_the_runs(tmp_path):
    from types import SimpleNamespace

    from drift.claims import Ledger
    from drift.studies.car_metrics import convergence_claim, learning_curve_table

    base = _wiggle([20.0, 9.0, 8.0, 8.0, 8.0, 8.0])
    runs = [SimpleNamespace(seed=s, n_updates=5, predicted=np.full(5, 7.0),
                            curve=np.repeat(base[s][:, None], 3, axis=1) + np.array([-0.1, 0.0, 0.1]))
            for s in range(5)]
    table = learning_curve_table(runs)
    assert len(table) == 30 and np.isnan(table.loc[0, "predicted"]) and table.loc[1, "predicted"] == 7.0
    np.testing.assert_allclose(table[table.run == 2]["executed mean"], base[2])
    c = convergence_claim(Ledger("tiny", tmp_path), "tiny.converged", "Fig 6", runs, figure="f.png")
    assert c.kind == "model" and c.verdict == "reproduced" and "convergence update 2 of 5" in c.note
    falling = [SimpleNamespace(**{**vars(r), "curve": r.curve - 2.0 * np.arange(6)[:, None]}) for r in runs]
    assert convergence_claim(Ledger("tiny", tmp_path), "tiny.converged", "Fig 6", falling,
                             figure="f.png").verdict != "reproduced"


def test_the_readme_and_the_docs_state_the_learner_as_the_code_has_it():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cfg = car_sim.CarStudyConfig()
    readme = (root / "README.md").read_text(encoding="utf-8")
    m = re.search(r"([0-9]+) updates judged at the last by a stated\s+convergence rule, every policy "
                  r"executed ([0-9]+) times", readme)
    assert m and (int(m.group(1)), int(m.group(2))) == (cfg.n_iter, cfg.n_eval)
    docs = (root / "docs" / "sigma-c.md").read_text(encoding="utf-8")
    m = re.search(r"update, 30 policy centres, the train.m hyperparameter curb\), ([0-9]+) updates, ([0-9]+) "
                  r"executions of every\s+policy", docs)
    assert m and (int(m.group(1)), int(m.group(2))) == (cfg.n_iter, cfg.n_eval) and cfg.n_basis == 30
    m = re.search(r"each update's policy executed ([0-9]+) times", docs)
    assert m and int(m.group(1)) == cfg.n_eval
    m = re.search(r"at\s+least ([0-9]+) updates follow it", docs)
    assert m and int(m.group(1)) == FLAT_UPDATES
    rear = (root / "notebooks" / "fig06_rear_drive.py").read_text(encoding="utf-8")
    m = re.search(r"at R = 0.8 m and throttle ([0-9.]+) \(at\s+full throttle it has none there\), ([0-9]+) runs", docs)
    assert m and f"throttle = {m.group(2 - 1)}" in rear and f"n_runs = {m.group(2)}" in rear


def test_more_episodes_per_update_add_executions_of_the_same_policy_and_keys_stay_theirs():
    from dataclasses import asdict

    from drift.pilco import PilcoConfig, config_key, pilco

    assert "episodes_per_update" not in car_sim._cfg_key(car_sim.CarStudyConfig())
    assert car_sim._cfg_key(car_sim.CarStudyConfig(episodes_per_update=2))["episodes_per_update"] == 2
    assert "episodes_per_update" not in config_key(asdict(PilcoConfig()))
    with pytest.raises(ValueError, match="episodes_per_update"):
        PilcoConfig(episodes_per_update=0)
    cfg = car_sim.CarStudyConfig(H=10, n_iter=2, opt_iter=1, max_points=100, n_basis=5, n_eval=1,
                                 episodes_per_update=3)          # 70 points: no subset selection
    world = car_sim.sigma_c_world(cfg)
    rng = np.random.default_rng(0)
    policy = car_sim.random_rbf_policy(world.task, cfg.n_basis, rng)
    run = pilco(world, policy, rng, cfg.pilco_config())
    assert len(run.episodes) == 1 + 2 * 3
    assert all(len(it.more_episodes) == 2 for it in run.iterations)
    assert run.episodes[1] is run.iterations[0].episode
    assert run.episodes[2:4] == run.iterations[0].more_episodes


def test_a_wider_cost_is_judged_on_the_figures_width_from_the_executions_own_states():
    cfg = car_sim.CarStudyConfig(H=10, n_iter=1, opt_iter=1, max_points=20, n_basis=5, n_eval=2)
    world = car_sim.sigma_c_world(cfg)
    rng = np.random.default_rng(1)
    policy = car_sim.random_rbf_policy(world.task, cfg.n_basis, rng)
    eps = car_sim.evaluate(world, policy, cfg, 0)
    run = car_sim.LearningRun(task="drift", init="random", seed=0, costs=np.zeros(1),
                              predicted=np.zeros(0), policies=(policy,), evaluations=(eps,),
                              pred_mean=np.zeros((0, 11, 4)), pred_std=np.zeros((0, 11, 4)),
                              log_hyp=np.zeros((0, 7, 4)))
    np.testing.assert_array_equal(car_sim.rescored_curve(run, cfg, cfg.sigma), run.curve)
    wide = car_sim.rescored_curve(run, cfg, 2.0)
    assert wide.shape == (1, 2) and np.all(wide < run.curve)    # a wider cost forgives more
    with pytest.raises(ValueError, match="drift task"):
        car_sim.rescored_curve(run, car_sim.CarStudyConfig(task="turn"), 1.0)


def test_the_exploration_parameter_reaches_the_optimiser_and_keys_stay_theirs():
    """``expl = b`` is what the policy optimiser minimises (the expected cost plus b std), the
    update's predicted cost stays the expected cost, and a configuration at b = 0 keeps its key."""
    from dataclasses import asdict

    from drift.mm.propagate import value_and_grad
    from drift.pilco import PilcoConfig, config_key, learn_model, moment_dynamics, optimize_policy

    assert "expl" not in car_sim._cfg_key(car_sim.CarStudyConfig())
    assert car_sim._cfg_key(car_sim.CarStudyConfig(expl=1.0))["expl"] == 1.0
    assert "expl" not in config_key(asdict(PilcoConfig()))
    assert car_sim.CarStudyConfig(expl=0.5).pilco_config().expl == 0.5
    cfg = car_sim.CarStudyConfig(H=10, max_points=40, n_basis=5)
    world = car_sim.sigma_c_world(cfg)
    rng = np.random.default_rng(0)
    policy = car_sim.random_rbf_policy(world.task, cfg.n_basis, rng)
    dyn = moment_dynamics(learn_model([world.rollout(policy, cfg.H, rng) for _ in range(3)], rng,
                                      restarts=1))
    out = {b: optimize_policy(policy, dyn, world, cfg.H, max_iter=3, expl=b) for b in (0.0, 2.0)}
    for b, (pol, J, _) in out.items():
        EJ = value_and_grad(pol, world.m0, world.S0, world.plant, dyn, world.cost, cfg.H,
                            grad=False)[0]
        assert J == EJ                                 # the expected cost, not the objective
    assert not np.array_equal(out[0.0][0].params, out[2.0][0].params)
