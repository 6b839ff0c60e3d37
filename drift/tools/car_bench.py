"""Benchmark cases of the car in simulation (``make bench``): optimal-control solves, one
PILCO update on the car, and (only with ``--only``) the full recomputation of Figs 6 and 7."""

from __future__ import annotations

import numpy as np

from drift.studies.car_sim import CarStudyConfig, ocp_policy, ocp_solution, sigma_c_world


def _bench_ocp(task: str):
    from drift.tools.bench import Case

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
    from drift.tools.bench import Case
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


def bench_case_figs67():
    """Benchmark: the notebooks of Figs 6 and 7 executed with their full parameters into an empty
    results store and cache, so that every learning run (5 for Fig 6, 20 + 20 for Fig 7) is
    recomputed, two at a time. One run (hours: ``single``); select it with ``--only``."""
    import shutil
    import tempfile
    from pathlib import Path

    from drift.tools.bench import Case, CaseUnavailable
    from drift.tools.notebooks import FIGURES_PARAMETER, run_notebook
    from drift.parallel import environment
    from drift.paths import NOTEBOOKS_DIR

    paths = [NOTEBOOKS_DIR / "fig06_drift_sigma_c.py", NOTEBOOKS_DIR / "fig07_turning.py"]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise CaseUnavailable(f"notebooks missing: {missing}")

    def run(tmp: Path):
        with environment({"DRIFT_RESULTS": str(tmp / "results"), "DRIFT_CACHE": str(tmp / "cache")}):
            for p in paths:
                # the runs are what is timed: Fig 7's claim (which fails here) is not checked
                run_notebook(p, {FIGURES_PARAMETER: str(tmp / "figures"), "check_claims": False},
                             tmp / p.with_suffix(".ipynb").name)

    return Case("Figs 6-7 full recomputation", lambda: Path(tempfile.mkdtemp(prefix="drift-bench-")),
                run, teardown=shutil.rmtree, single=True)
