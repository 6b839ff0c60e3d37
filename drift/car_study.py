"""The car in simulation (paper §V-B, Figs 6 and 7): PILCO learning runs in Σc, evaluated.

Everything the Fig 6 and Fig 7 notebooks compute, so that the notebooks only present:

* the initial policies: the optimal-control prior (Σs solved by collocation, then an RBF network
  fitted to the solution by k-means, :mod:`drift.ocp`) or a random RBF network;
* one cached learning run per (task, initialization, seed): PILCO in Σc from that policy, then
  ``n_eval`` executions of the initial and of the learned policy in Σc;
* runs of several seeds in parallel processes (:func:`drift.parallel.map_runs`, any
  ``concurrent.futures.Executor``), each resumable through the result cache.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from drift import records
from drift.cache import Study
from drift.domains.car import DT, CarWorld, DriftTarget, DriftTask, TurnTask
from drift.mm.policy import RBF_LOG_SF, RBF_LOG_SN, RBFPolicy
from drift.parallel import map_runs
from drift.pilco import PilcoConfig, pilco
from drift.vehicle import NoisyModel, sigma_c, sigma_s


#: the package files a learning run depends on (their hash is recorded with each stored result,
#: for information; the key is :data:`NUMERICS`, see :mod:`drift.cache`).
DEPENDS = ("mm", "gp", "pilco.py", "vehicle", "domains/car.py", "ocp", "car_study.py")


@dataclass(frozen=True)
class CarStudyConfig:
    """Sizes of a car learning run. ``task`` is ``"drift"`` or ``"turn"``; ``H`` steps per
    episode (20 Hz); ``n_iter`` PILCO updates; ``opt_iter`` L-BFGS iterations per update;
    ``max_points`` training points kept by the dynamics GP; ``n_basis`` RBF centres;
    ``n_eval`` executions of each policy for the figures; drift target ``radius`` (m) and
    ``throttle``."""

    task: str = "drift"
    H: int = 60
    n_iter: int = 5
    opt_iter: int = 30
    gp_restarts: int = 1
    max_points: int = 300
    n_basis: int = 30
    n_eval: int = 5
    radius: float = 0.8
    throttle: float = 1.0
    sigma: float = 1.0

    def pilco_config(self) -> PilcoConfig:
        return PilcoConfig(H=self.H, n_iter=self.n_iter, opt_iter=self.opt_iter,
                           gp_restarts=self.gp_restarts, max_points=self.max_points)


def drift_target(cfg: CarStudyConfig) -> DriftTarget:
    """The steady drift of Σs at ``cfg.radius`` with ``cfg.throttle`` (targets of eq 7)."""
    return DriftTarget.from_model(sigma_s(), cfg.radius, cfg.throttle)


def make_task(cfg: CarStudyConfig):
    if cfg.task == "drift":
        return DriftTask(drift_target(cfg), sigma=cfg.sigma)
    if cfg.task == "turn":
        return TurnTask()
    raise ValueError(f"task must be 'drift' or 'turn', got {cfg.task!r}")


def sigma_c_world(cfg: CarStudyConfig) -> CarWorld:
    """Σc as the PILCO world of the configured task."""
    return CarWorld(sigma_c(), make_task(cfg), name="sigma_c")


#: typical spread of each PILCO state entry, for random policies (m/s, m/s, rad/s, m/s, m/s, m/s).
STATE_SCALE = {"vx": 1.5, "vy": 0.7, "r": 2.5, "vw": 1.5, "vX": 2.0, "vY": 2.0}


def random_rbf_policy(task, n_basis: int, rng: np.random.Generator) -> RBFPolicy:
    """Random RBF network (the paper's randomly initialized policy parameters): centres drawn
    around the task's start state with :data:`STATE_SCALE` spread, pre-squash targets
    ``N(0, 0.5^2)``, length scales the spread."""
    scale = np.array([STATE_SCALE[n] for n in task.state_names])
    centres = task.m0 + scale * rng.standard_normal((n_basis, len(scale)))
    U = len(task.action_names)
    targets = 0.5 * rng.standard_normal((n_basis, U))
    hyp = np.vstack([np.repeat(np.log(scale)[:, None], U, axis=1),
                     np.full((1, U), RBF_LOG_SF), np.full((1, U), RBF_LOG_SN)])
    return RBFPolicy(centres, targets, hyp, np.ones(U))


def ocp_solution(cfg: CarStudyConfig):
    """The task solved on Σs by collocation (:mod:`drift.ocp`; under a second): the drift from rest over
    the episode length with the throttle held (LGR on a mesh graded towards t = 0, where the
    wheels spin up), or the minimum-time turn-around to the left (LGR, 20 x 3)."""
    from drift import ocp

    if cfg.task == "drift":
        problem = ocp.drift_task(radius=cfg.radius, horizon=cfg.H * DT, throttle=cfg.throttle)
        return ocp.solve(problem, ocp.LGR.graded(30, 4))
    return ocp.solve(ocp.turning_task(), ocp.LGR(20, 3))


def ocp_samples(solution, cfg: CarStudyConfig, dt: float = DT / 2):
    """The optimal-control solution discretized every ``dt`` over its duration and every
    ``DT`` after it up to the episode's end (holding its final state and commands: the turn
    is over, keep going), as PILCO states ``X (k, D)`` and the task's actions ``U (k, a)``."""
    task = make_task(cfg)
    world = CarWorld(NoisyModel(sigma_s()), task)
    T = solution.t_final
    t = np.concatenate([np.arange(0.0, T, dt), [T], np.arange(T + DT, cfg.H * DT + 1e-9, DT)])
    xs, us = solution.sample(np.minimum(t, T))
    names = tuple(solution.problem.state_names)
    if "psi" not in names:                      # the drift problem has no pose: append zeros
        xs = np.hstack([xs, np.zeros((len(t), 3))])
        names = names + ("x", "y", "psi")
    X = world.observe(names, xs)
    cols = [solution.problem.control_names.index(a) for a in task.action_names]
    return X, us[:, cols]


def ocp_policy(cfg: CarStudyConfig, rng: np.random.Generator) -> RBFPolicy:
    """The optimal-control prior (paper §III): the task solved on Σs, then an RBF network with
    ``cfg.n_basis`` centres fitted to the discretized solution by k-means and evidence
    maximization (:func:`drift.ocp.rbf_from_samples`)."""
    from drift import ocp

    X, U = ocp_samples(ocp_solution(cfg), cfg)
    return ocp.rbf_from_samples(X, U, np.ones(U.shape[1]), cfg.n_basis, rng)


@dataclass(frozen=True)
class LearningRun:
    """One PILCO learning run in Σc and its evaluation.

    ``costs`` the total cost of the episode after each update (index 0: the initial policy's
    first episode); ``predicted`` the expected cost the model predicted for each update;
    ``initial`` / ``learned`` the ``n_eval`` evaluation episodes of the initial and final policy.
    """

    task: str
    init: str
    seed: int
    costs: np.ndarray
    predicted: np.ndarray
    initial_policy: RBFPolicy
    learned_policy: RBFPolicy
    initial: tuple = field(repr=False)
    learned: tuple = field(repr=False)

    @property
    def initial_costs(self) -> np.ndarray:
        return np.array([e.total_cost for e in self.initial])

    @property
    def learned_costs(self) -> np.ndarray:
        return np.array([e.total_cost for e in self.learned])


    def to_data(self) -> dict:
        """The run as a data tree (:mod:`drift.records`); :meth:`from_data` is the inverse."""
        return {"task": self.task, "init": self.init, "seed": int(self.seed),
                "costs": self.costs, "predicted": self.predicted,
                "initial_policy": records.policy_data(self.initial_policy),
                "learned_policy": records.policy_data(self.learned_policy),
                "initial": records.episodes_data(self.initial),
                "learned": records.episodes_data(self.learned)}

    @classmethod
    def from_data(cls, d: dict) -> "LearningRun":
        return cls(task=d["task"], init=d["init"], seed=d["seed"], costs=d["costs"],
                   predicted=d["predicted"],
                   initial_policy=records.policy_from(d["initial_policy"]),
                   learned_policy=records.policy_from(d["learned_policy"]),
                   initial=records.episodes_from(d["initial"]),
                   learned=records.episodes_from(d["learned"]))


def _learning_run_from_params(p: dict) -> LearningRun:
    return _learning_run(int(p["seed"]), CarStudyConfig(**p["cfg"]), p["init"])


#: numerics version of a learning run: bump it when a change alters its numbers (a change that
#: alters none keeps the committed results; docs/results-store.md).
NUMERICS = "1"
#: the stored learning runs (committed, ``data/results/``), keyed by seed, init and configuration.
LEARNING_RUN = Study(
    "car_learning_run", NUMERICS, LearningRun.to_data, LearningRun.from_data,
    compute=_learning_run_from_params, store="results", depends=DEPENDS,
    canaries=({"seed": 0, "init": "ocp",
               "cfg": asdict(CarStudyConfig(H=20, n_iter=1, opt_iter=3, max_points=60,
                                            n_basis=10, n_eval=1))},))


def learning_run(seed: int, cfg: CarStudyConfig, init: str = "ocp") -> LearningRun:
    """PILCO in Σc from the ``init`` policy (``"ocp"`` or ``"random"``) for one seed (stored)."""
    if init not in ("ocp", "random"):
        raise ValueError(f"init must be 'ocp' or 'random', got {init!r}")
    return LEARNING_RUN.get({"seed": int(seed), "init": init, "cfg": asdict(cfg)})


def _learning_run(seed: int, cfg: CarStudyConfig, init: str) -> LearningRun:
    world = sigma_c_world(cfg)
    rng = np.random.default_rng([seed, 6 if cfg.task == "drift" else 7])
    if init == "ocp":
        policy0 = ocp_policy(cfg, np.random.default_rng(0))
    else:
        policy0 = random_rbf_policy(world.task, cfg.n_basis, rng)
    first = world.rollout(policy0, cfg.H, rng)
    run = pilco(world, policy0, rng, cfg.pilco_config(), episodes=[first])
    eval_rng = np.random.default_rng([seed, 99])
    initial = tuple(world.rollout(policy0, cfg.H, eval_rng) for _ in range(cfg.n_eval))
    learned = tuple(world.rollout(run.policy, cfg.H, eval_rng) for _ in range(cfg.n_eval))
    return LearningRun(task=cfg.task, init=init, seed=seed,
                       costs=np.array([first.total_cost] + list(run.real_costs)),
                       predicted=np.array([it.predicted_J for it in run.iterations]),
                       initial_policy=policy0, learned_policy=run.policy,
                       initial=initial, learned=learned)


def _job(args):
    seed, cfg, init = args
    return learning_run(seed, cfg, init)


def learning_runs(seeds, cfg: CarStudyConfig, init: str = "ocp", *, jobs: int | None = None,
                  executor=None, progress: str | None = None) -> list[LearningRun]:
    """One learning run per seed, in parallel processes (or on ``executor``), each cached;
    ``progress`` labels a progress bar."""
    return map_runs(_job, [(int(s), cfg, init) for s in seeds], jobs=jobs, executor=executor,
                    progress=progress)
