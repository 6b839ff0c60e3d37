"""Benchmark cases of the car in simulation (``make bench``): optimal-control solves and one
PILCO update on the car."""

from __future__ import annotations

import numpy as np

from drift.car_study import CarStudyConfig, ocp_policy, ocp_solution, sigma_c_world



def _bench_ocp(task: str):
    from drift.bench import Case

    return Case(name=f"OCP {task} on Σs", setup=lambda: CarStudyConfig(task=task), run=ocp_solution)


def bench_case_ocp_drift():
    """Benchmark: the drift problem on Σs solved by LGR collocation + IPOPT."""
    return _bench_ocp("drift")


def bench_case_ocp_turn():
    """Benchmark: the minimum-time turn-around on Σs solved by LGR collocation + IPOPT."""
    return _bench_ocp("turn")


def bench_case_pilco_iteration():
    """Benchmark: one PILCO update on the car (drift task): the dynamics GP on 5 episodes of Σc
    (300 transitions, kept whole) and 25 L-BFGS iterations of the policy on the 3 s horizon."""
    from drift.bench import Case
    from drift.pilco import learn_model, moment_dynamics, optimize_policy

    def setup():
        cfg = CarStudyConfig()
        world = sigma_c_world(cfg)
        rng = np.random.default_rng(0)
        policy = ocp_policy(cfg, np.random.default_rng(0))
        episodes = [world.rollout(policy, cfg.H, rng) for _ in range(5)]
        return cfg, world, policy, episodes

    def run(state):
        cfg, world, policy, episodes = state
        model = learn_model(episodes, np.random.default_rng(1), restarts=1, max_points=cfg.max_points)
        return optimize_policy(policy, moment_dynamics(model), world, cfg.H, max_iter=25)

    return Case(name="car PILCO update", setup=setup, run=run)
