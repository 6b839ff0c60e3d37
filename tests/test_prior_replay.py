"""The optimal-control prior, link by link (issue 16): the solution played open loop in Σs does
what it should over the whole episode, and the RBF prior replayed in Σs reproduces its cost."""

import numpy as np
import pytest

from drift.domains.car import DT
from drift.ocp import replay
from drift.studies import car_sim

TASKS = ("drift", "turn")


@pytest.fixture(scope="module", params=TASKS)
def case(request):
    cfg = car_sim.CarStudyConfig(task=request.param)
    solution = car_sim.ocp_solution(cfg)
    return cfg, solution, car_sim.prior_table(cfg, 5, solution=solution)


def test_the_solution_played_open_loop_in_sigma_s_does_what_it_should(case):
    cfg, solution, _ = case
    played = replay(solution, steps=cfg.H)
    world = car_sim.sigma_s_world(cfg)
    traj = played.trajectory
    x = world.observe(traj.names, traj.states)
    cost = world.task.stage_cost(x[1:])
    own = car_sim.ocp_episode(solution, cfg)
    assert len(traj) == cfg.H
    # the 20 Hz commands are the solution's: the simulator follows the collocated states
    gap = played.max_gap
    assert gap["vx"] < 0.01 and gap["vy"] < 0.01 and gap["r"] < 0.02, gap
    assert cost.sum() == pytest.approx(own.total_cost, rel=0.01)   # measured < 0.01 %
    if cfg.task == "turn":
        T = solution.t_final
        assert T == pytest.approx(round(T / DT) * DT) and 1.0 < T < 1.5    # held at 20 Hz
        k = int(round(T / DT))
        np.testing.assert_allclose(x[k, 4:], [-3.0, 0.0], atol=0.02)    # turned around at T
        np.testing.assert_allclose(x[-1, 4:], [-3.0, 0.0], atol=0.02)   # and still so at the end
        assert cost[-10:].mean() < 1e-3
    else:
        target = car_sim.drift_target(cfg)
        np.testing.assert_allclose(x[-1, :3], target.z[:3], atol=0.01)


def test_the_prior_replayed_in_sigma_s_reaches_the_solutions_own_cost(case):
    """Within 10 % (measured: drift +1.3 %, turn +2.4 %), every episode; the turn solved."""
    cfg, _, table = case
    rows = table.set_index("world")
    own = rows.loc["optimal control (Σs, collocated)"]
    simple = rows.loc["Σs"]
    assert own["episodes"] == 1 and simple["episodes"] == 5
    assert simple["cost / OCP"] <= 1.10, table
    assert simple["cost mean"] + 2 * simple["cost std"] <= 1.10 * own["cost mean"]
    assert simple["solved"] == 5
    # Σc without its stochasticity is Σs: the same numbers
    quiet = rows.loc["Σc without noise"]
    assert quiet[["cost mean", "cost std", "final-window cost"]].tolist() == \
        simple[["cost mean", "cost std", "final-window cost"]].tolist()


def test_the_prior_table_has_its_rows_and_columns(case):
    cfg, _, table = case
    assert list(table["world"]) == ["optimal control (Σs, collocated)",
                                    *car_sim.PRIOR_WORLDS]
    assert list(table.columns) == ["task", "world", "episodes", "cost mean", "cost std",
                                   "final-window cost", "solved", "cost / OCP"]
    assert np.all((table["cost mean"] >= 0) & (table["cost mean"] <= cfg.H))
    with pytest.raises(ValueError, match="n_episodes"):
        car_sim.prior_table(cfg, 0)
