"""The car in the "real world" (paper §V-B, Figs 1, 8, 9 and the sample-efficiency table).

No car is attached to this project: the "real world" is Σrw, a simulator (calibrated to the real
DART logs where a calibration is given, :func:`drift.simcar.sigma_rw`) behind the live-car
protocol, whose raw logs go through the lab's adapter like the real car's would
(:class:`drift.domains.live_car.LiveCarWorld`). **No result of this module is a real-car result.**

* :func:`alg1_run`: Algorithm 1 on the car for one seed — Σs optimal control → RBF → PILCO in Σc
  (several instances) → PILCO in Σrw with forward transfer → re-planning in Σc with mixed
  predictions (eqs 1–5) → back to Σrw, until the policy stops changing — then ``n_eval``
  executions on Σrw of the Σc policy and of the final policy (Figs 8, 9).
* :func:`forward_only_run`, :func:`scratch_run`: the baselines of the sample-efficiency table,
  PILCO on Σrw from the Σc policy with the Σc GP as prior mean only, and PILCO on Σrw from
  random actions.
* :func:`seconds_to_reach`: Σrw seconds of data until an episode reaches a stated cost.

Σc is :func:`drift.vehicle.sigma_c` unless ``RealWorldConfig.sim_model`` names a model file
(:mod:`drift.lab.model_io`), e.g. the model the lab arrived at from Σrw logs
(``notebooks/lab_closing_loop.py``): :func:`sim_world`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from drift import records
from drift.algorithm1 import Alg1Config, algorithm1, instance_seeds, line4
from drift.cache import CannotRecompute, Study
from drift.domains.car import DT, CarWorld, DriftTask
from drift.domains.live_car import LiveCarWorld
from drift.pilco import PilcoConfig, pilco
from drift.studies.car_sim import CarStudyConfig, make_task, ocp_policy, random_rbf_policy, sigma_c_world

#: the package files these runs depend on (their hash is recorded with each stored result, for
#: information; the key is :data:`NUMERICS`, see :mod:`drift.cache`).
DEPENDS = ("mm", "gp", "pilco.py", "algorithm1.py", "vehicle", "domains", "ocp",
           "studies/car_sim.py", "studies/car_rw.py", "simcar/car.py", "simcar/sensors.py", "logs",
           "lab/model_io.py")


@dataclass(frozen=True)
class RealWorldConfig:
    """Sizes of Algorithm 1 on the car. PILCO iterations per line (``sim_iter`` line 4,
    ``real_iter`` line 6, ``replan_iter`` line 7), instances in parallel (§IV), the stop rule
    ``||pi_new - pi|| < eps_rms sqrt(P)`` (P policy parameters: an RMS change per parameter),
    the mixing logistic (Table I), the Σrw car (arena half-sizes in m, sensor preset,
    calibration file or None for the uncalibrated placeholder), ``scratch_iter`` and
    ``forward_iter`` for the baselines. ``sim_model``: a model file (:mod:`drift.lab.model_io`)
    used as Σc instead of :func:`drift.vehicle.sigma_c` (None: Σc). ``sim_start``: where the
    line-4 instances start (:class:`drift.algorithm1.Alg1Config`); by default all from the
    optimal-control prior, each with its own seed — a random RBF policy would first have to find
    the drift in Σc. ``propagate_noise``: every PILCO line's predictions carry its GP's learned
    noise (:attr:`drift.pilco.PilcoConfig.propagate_noise`), the car studies' learner
    (``docs/sigma-c.md``, the learning ablation); False is the reference PILCO's."""

    H: int = 60
    sim_iter: int = 3
    real_iter: int = 2
    replan_iter: int = 1
    opt_iter: int = 10
    max_points: int = 250
    n_basis: int = 30
    n_sim_instances: int = 1
    n_replan_instances: int = 2
    eps_rms: float = 0.02
    max_outer: int = 2
    Q: float = 1.5
    B: float = 400.0
    x0: float = 0.02
    knownness: str = "mean_input"
    n_eval: int = 20
    radius: float = 0.8
    throttle: float = 1.0
    arena: tuple = (2.5, 2.5)
    sensor: str = "low"
    calibration: str | None = None
    forward_iter: int = 5
    scratch_iter: int = 5
    sim_model: str | None = None
    sim_start: str = "all"
    propagate_noise: bool = True

    def car_config(self) -> CarStudyConfig:
        return CarStudyConfig(task="drift", H=self.H, opt_iter=self.opt_iter,
                              max_points=self.max_points, n_basis=self.n_basis,
                              radius=self.radius, throttle=self.throttle)

    def pilco(self, n_iter: int) -> PilcoConfig:
        return PilcoConfig(H=self.H, n_iter=n_iter, opt_iter=self.opt_iter, gp_restarts=1,
                           max_points=self.max_points, propagate_noise=self.propagate_noise)


def _key(seed: int, cfg: RealWorldConfig) -> dict:
    """Cache parameters of a run: the configuration with the calibration file replaced by the
    sha256 of its content (a path differs between machines, the content is what matters), and
    so is the ``sim_model`` file; ``sim_model=None`` and ``propagate_noise=False`` (options added
    after results were stored, at the value those results had) are left out of the key."""
    import hashlib
    from pathlib import Path

    d = asdict(cfg)
    for name in ("calibration", "sim_model"):
        if d[name] is not None:
            d[name] = hashlib.sha256(Path(d[name]).read_bytes()).hexdigest()
    if d["sim_model"] is None:
        del d["sim_model"]
    if not d["propagate_noise"]:
        del d["propagate_noise"]
    return {"seed": int(seed), "cfg": d}


def sim_world(cfg: RealWorldConfig) -> CarWorld:
    """Σc of these runs: :func:`drift.studies.car_sim.sigma_c_world`, or with ``cfg.sim_model`` the
    stochastic model of that file (:func:`drift.lab.model_io.load_model`; a file without
    process noise or perturbation gives a deterministic world) on the same task."""
    car_cfg = cfg.car_config()
    if cfg.sim_model is None:
        return sigma_c_world(car_cfg)
    from drift.lab.model_io import load_model
    from drift.vehicle.worlds import NoisyModel

    model = load_model(cfg.sim_model)
    world = model if isinstance(model, NoisyModel) else NoisyModel(model)
    return CarWorld(world, make_task(car_cfg), name="sigma_c_model_file")


def rw_world(cfg: RealWorldConfig, seed: int, stream: int = 0) -> LiveCarWorld:
    """Σrw behind the live-car protocol: a simulated car with its own random stream."""
    from drift.simcar import sigma_rw_car

    car = sigma_rw_car(np.random.default_rng([seed, 1000 + stream]), cfg.calibration,
                       sensor=cfg.sensor, arena=cfg.arena)
    task = sigma_c_world(cfg.car_config()).task
    return LiveCarWorld(car, task, wheel_radius=car.world.model.params.wheel_radius)


@dataclass(frozen=True)
class RealWorldRun:
    """One run on Σrw: the Σrw episodes in the order they were collected (``episodes``; their
    driven seconds in ``seconds``), the policies, and ``n_eval`` evaluation episodes of each
    policy (``sim_policy`` = the Σc policy first applied to Σrw, ``final_policy``); ``curve
    (k, n_eval)`` the total cost of each execution of every policy the method ran on Σrw, in
    order (the learning curve: the first policy, then the policy after each Σrw update; the
    same draws for every policy)."""

    method: str
    seed: int
    episodes: tuple = field(repr=False)
    sim_policy: object = field(repr=False)
    final_policy: object = field(repr=False)
    sim_eval: tuple = field(repr=False)
    final_eval: tuple = field(repr=False)
    info: dict = field(default_factory=dict)
    curve: np.ndarray = field(default=None, repr=False)

    @property
    def costs(self) -> np.ndarray:
        return np.array([e.total_cost for e in self.episodes])

    @property
    def seconds(self) -> np.ndarray:
        """Σrw seconds driven by each episode (short when the car left the arena)."""
        return np.array([(len(e.x) - 1) * DT for e in self.episodes])

    def to_data(self) -> dict:
        """The run as a data tree (:mod:`drift.records`; ``info``'s tuples become lists);
        :meth:`from_data` is the inverse."""
        return {"method": self.method, "seed": int(self.seed),
                "episodes": records.episodes_data(self.episodes),
                "sim_policy": records.policy_data(self.sim_policy),
                "final_policy": records.policy_data(self.final_policy),
                "sim_eval": records.episodes_data(self.sim_eval),
                "final_eval": records.episodes_data(self.final_eval),
                "info": records.plain(self.info), "curve": self.curve}

    @classmethod
    def from_data(cls, d: dict) -> "RealWorldRun":
        return cls(method=d["method"], seed=d["seed"], episodes=records.episodes_from(d["episodes"]),
                   sim_policy=records.policy_from(d["sim_policy"]),
                   final_policy=records.policy_from(d["final_policy"]),
                   sim_eval=records.episodes_from(d["sim_eval"]),
                   final_eval=records.episodes_from(d["final_eval"]), info=d["info"],
                   curve=d["curve"])


def _evaluate(cfg, seed, policies):
    world = rw_world(cfg, seed, stream=99)
    rng = np.random.default_rng([seed, 99])
    return [tuple(world.rollout(p, cfg.H, rng) for _ in range(cfg.n_eval)) for p in policies]


def _curve(cfg, seed, policies) -> np.ndarray:
    """``(len(policies), n_eval)`` total costs of ``n_eval`` Σrw executions of each policy, every
    policy on the same draws (``default_rng([seed, 98])``, its own stream of the car)."""
    out = []
    for p in policies:
        world = rw_world(cfg, seed, stream=98)        # the car's own stream restarts too
        rng = np.random.default_rng([seed, 98])
        out.append([world.rollout(p, cfg.H, rng).total_cost for _ in range(cfg.n_eval)])
    return np.array(out)


def _alg1_config(cfg: RealWorldConfig, prior) -> Alg1Config:
    return Alg1Config(sim=cfg.pilco(cfg.sim_iter), real=cfg.pilco(cfg.real_iter),
                      replan=cfg.pilco(cfg.replan_iter), n_sim_instances=cfg.n_sim_instances,
                      n_replan_instances=cfg.n_replan_instances,
                      eps=cfg.eps_rms * np.sqrt(prior.params.size), max_outer=cfg.max_outer,
                      mixing={"Q": cfg.Q, "B": cfg.B, "x0": cfg.x0, "knownness": cfg.knownness},
                      sim_start=cfg.sim_start)


def _alg1(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    sim = sim_world(cfg)
    real = rw_world(cfg, seed)
    prior = ocp_policy(cfg.car_config(), np.random.default_rng(0))
    acfg = _alg1_config(cfg, prior)
    result = algorithm1(sim, real, _RandomInit(sim.task, cfg.n_basis), acfg, seed, jobs=1,
                        sim_start_policy=prior)
    real_stages = [s for s in result.stages if s.line == 6]
    sim_policy = result.stage(4).run.policy
    final = real_stages[-1].run.policy
    sim_eval, final_eval = _evaluate(cfg, seed, [sim_policy, final])
    curve = _curve(cfg, seed, [sim_policy] + [it.policy for st in real_stages
                                              for it in st.run.iterations])
    return RealWorldRun(method="algorithm1", seed=seed, episodes=tuple(real_stages[-1].run.episodes),
                        sim_policy=sim_policy, final_policy=final, sim_eval=sim_eval,
                        final_eval=final_eval, curve=curve,
                        info={"converged": result.converged, "policy_steps": result.policy_steps,
                              "eps": acfg.eps, "replans": len(result.policy_steps),
                              "sim_iterations": cfg.sim_iter * cfg.n_sim_instances,
                              "line4_scores": result.stage(4).scores,
                              "mixed_scores": [s.scores for s in result.stages if s.line == 7]})


@dataclass(frozen=True)
class _RandomInit:
    """Picklable ``init_policy_fn(rng)``: a random RBF policy for the task."""

    task: DriftTask
    n_basis: int

    def __call__(self, rng):
        return random_rbf_policy(self.task, self.n_basis, rng)


def alg1_run(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    """Algorithm 1 on the car for one seed (stored in the committed results store)."""
    return ALG1_RUN.get(_key(seed, cfg), lambda: _alg1(int(seed), cfg))


def _forward_only(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    """Algorithm 1's line 4 and first Σrw visit for this seed (the same Σc instances, the same
    π_c and the same first Σrw episode), then ``forward_iter`` PILCO iterations on Σrw with the
    Σc GP as prior mean and no re-planning."""
    sim = sim_world(cfg)
    real = rw_world(cfg, seed)
    prior = ocp_policy(cfg.car_config(), np.random.default_rng(0))
    seeds = instance_seeds(seed)
    stage4 = line4(sim, _RandomInit(sim.task, cfg.n_basis), _alg1_config(cfg, prior), seeds,
                   jobs=1, sim_start_policy=prior)
    pi_c = stage4.run.policy
    rng = np.random.default_rng(next(seeds))
    first = real.rollout(pi_c, cfg.H, rng)
    run = pilco(real, pi_c, rng, cfg.pilco(cfg.forward_iter), episodes=[first],
                prior_mean=stage4.run.model)
    sim_eval, final_eval = _evaluate(cfg, seed, [pi_c, run.policy])
    curve = _curve(cfg, seed, [pi_c] + [it.policy for it in run.iterations])
    return RealWorldRun(method="forward only", seed=seed, episodes=run.episodes,
                        sim_policy=pi_c, final_policy=run.policy, sim_eval=sim_eval,
                        final_eval=final_eval, info={"line4_scores": stage4.scores}, curve=curve)


def forward_only_run(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    """PILCO on Σrw from the Σc policy with the Σc GP as prior mean, no re-planning (cached)."""
    return FORWARD_ONLY_RUN.get(_key(seed, cfg), lambda: _forward_only(int(seed), cfg))


def _scratch(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    real = rw_world(cfg, seed)
    rng = np.random.default_rng([seed, 5])
    policy0 = random_rbf_policy(real.task, cfg.n_basis, rng)
    first = real.rollout(lambda x: real.random_action(rng), cfg.H, rng)
    run = pilco(real, policy0, rng, cfg.pilco(cfg.scratch_iter), episodes=[first])
    (final_eval,) = _evaluate(cfg, seed, [run.policy])
    curve = _curve(cfg, seed, [policy0] + [it.policy for it in run.iterations])
    return RealWorldRun(method="PILCO from scratch", seed=seed, episodes=run.episodes,
                        sim_policy=None, final_policy=run.policy, sim_eval=(), final_eval=final_eval,
                        curve=curve)


def scratch_run(seed: int, cfg: RealWorldConfig) -> RealWorldRun:
    """PILCO on Σrw from random actions and a random policy, no simulator (cached)."""
    return SCRATCH_RUN.get(_key(seed, cfg), lambda: _scratch(int(seed), cfg))


def _file_with_sha256(digest: str) -> str:
    """The committed file of ``data/calibration/`` whose content has sha256 ``digest``."""
    import hashlib

    from drift.paths import DATA_DIR

    for path in sorted((DATA_DIR / "calibration").glob("*")):
        if path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == digest:
            return str(path)
    raise CannotRecompute(f"no file of data/calibration/ has the content (sha256 {digest[:12]}...) "
                          f"its parameters name")


def _from_params(run):
    """``compute(params)`` of a study of :func:`_key`'s parameters: ``run(seed, cfg)``, with the
    calibration and model files that the key names by content found in ``data/calibration/``."""

    def compute(p: dict) -> RealWorldRun:
        d = dict(p["cfg"], arena=tuple(p["cfg"]["arena"]))
        d.setdefault("propagate_noise", False)        # left out of the key when False (_key)
        for name in ("calibration", "sim_model"):
            if d.get(name) is not None:
                d[name] = _file_with_sha256(d[name])
        return run(int(p["seed"]), RealWorldConfig(**d))

    return compute


#: numerics version of these runs: bump it when a change alters their numbers (a change that
#: alters none keeps the committed results; docs/results-store.md).
#: 2: the compiled moment-matching kernels (other last bits); Σs with the servo state, the
#: turn's prior over the whole episode (drift/ocp, drift/vehicle).
#: 3: the learning curve on Σrw (every policy evaluated); Σc's per-episode perturbation off and
#: 10 L-BFGS iterations per update by default (:mod:`drift.studies.car_sim`).
NUMERICS = "3"
#: the configuration of the canaries (the Fig 8 notebook's smoke sizes).
CANARY_CONFIG = RealWorldConfig(H=20, sim_iter=1, real_iter=1, replan_iter=1, opt_iter=3,
                                max_points=60, n_basis=10, n_sim_instances=1,
                                n_replan_instances=1, max_outer=1, forward_iter=1,
                                scratch_iter=1, n_eval=2, propagate_noise=False)


def _study(name: str, run) -> Study:
    return Study(name, NUMERICS, RealWorldRun.to_data, RealWorldRun.from_data,
                 compute=_from_params(run), store="results", depends=DEPENDS,
                 canaries=(_key(0, CANARY_CONFIG),
                           _key(0, replace(CANARY_CONFIG, propagate_noise=True))))


ALG1_RUN = _study("car_alg1", _alg1)
FORWARD_ONLY_RUN = _study("car_forward_only", _forward_only)
SCRATCH_RUN = _study("car_scratch", _scratch)


METHODS = {"algorithm1": alg1_run, "forward only": forward_only_run,
           "PILCO from scratch": scratch_run}


def _job(args):
    method, seed, cfg = args
    return METHODS[method](seed, cfg)


def runs(method: str, seeds, cfg: RealWorldConfig, *, jobs: int | None = None, executor=None,
         progress: str | None = None) -> list[RealWorldRun]:
    """Runs of one method for several seeds in parallel processes, each cached."""
    from drift.parallel import map_runs

    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    return map_runs(_job, [(method, int(s), cfg) for s in seeds], jobs=jobs, executor=executor,
                    progress=progress)


def seconds_to_reach(run: RealWorldRun, threshold: float) -> float:
    """Σrw seconds driven up to and including the first episode whose total cost is at most
    ``threshold``; ``inf`` when no episode reaches it."""
    hit = np.flatnonzero(run.costs <= threshold)
    if not len(hit):
        return float("inf")
    return float(np.sum(run.seconds[:hit[0] + 1]))


def fit_circle(tidy, last_s: float = 1.0) -> tuple[float, tuple[float, float]]:
    """``(radius, (xc, yc))`` (m) of the circle fitted (algebraic least squares, Kasa) to the
    measured path of the last ``last_s`` seconds of a converted episode (columns ``t, x, y``)."""
    tail = tidy[tidy.t >= tidy.t.iloc[-1] - last_s]
    x, y = tail.x.to_numpy(), tail.y.to_numpy()
    A = np.column_stack([x, y, np.ones_like(x)])
    b = x ** 2 + y ** 2
    (a, c, d), *_ = np.linalg.lstsq(A, b, rcond=None)
    xc, yc = a / 2, c / 2
    return float(np.sqrt(d + xc ** 2 + yc ** 2)), (float(xc), float(yc))


def achieved_radius(tidy, last_s: float = 1.0) -> float:
    """Radius (m) of :func:`fit_circle`."""
    return fit_circle(tidy, last_s)[0]
