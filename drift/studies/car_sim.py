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

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from drift import records
from drift.cache import Study
from drift.domains.car import DT, CarWorld, DriftTarget, DriftTask, Episode, TurnTask
from drift.mm.policy import RBF_LOG_SF, RBF_LOG_SN, RBFPolicy
from drift.parallel import map_runs
from drift.pilco import PilcoConfig, pilco
from drift.vehicle import sigma_c


#: the package files a learning run depends on (their hash is recorded with each stored result,
#: for information; the key is :data:`NUMERICS`, see :mod:`drift.cache`).
DEPENDS = ("mm", "gp", "pilco.py", "vehicle", "domains/car.py", "ocp", "studies/car_sim.py")


@dataclass(frozen=True)
class CarStudyConfig:
    """Sizes of a car learning run. ``task`` is ``"drift"`` or ``"turn"``; ``H`` steps per
    episode (20 Hz); ``n_iter`` PILCO updates; ``opt_iter`` L-BFGS iterations per update;
    ``max_points`` training points kept by the dynamics GP; ``n_basis`` RBF centres;
    ``n_eval`` executions of each policy for the figures; drift target ``radius`` (m) and
    ``throttle``; ``perturbation_scale`` multiplies the standard deviations of Σc's
    per-episode parameter perturbation (:data:`drift.vehicle.SIGMA_C_PERTURBATION`): 0, the
    default, is the paper's "stochastic dynamics" as process noise alone; 0.5 and 1 are the
    sensitivity study's (``docs/sigma-c.md``). The defaults are the car studies' learner, chosen
    by the learning ablation (``docs/sigma-c.md``, ``notebooks/car_learning_ablation.py``):
    ``propagate_noise`` — PILCO's predictions carry the dynamics GP's learned noise
    (:class:`drift.mm.propagate.WithNoise`; the reference PILCO does not, ``False``), which
    brings the executions inside the predicted ±2 std band and ends the late blow-ups; 10 L-BFGS
    iterations per update; ``n_iter`` = 12 updates, so that a run is judged at convergence
    (:func:`drift.studies.car_metrics.convergence_update`); ``n_eval`` = 20 executions of every
    policy (common random numbers). ``curb_snr`` and ``curb_ls``: the dynamics GP's
    hyperparameter curb (:func:`drift.gp.fit`; train.m's values by default). ``drive``: ``"4wd"``
    (Σs/Σc as the DART car, the default) or ``"rear"`` — Σs and Σc with the library's
    ``rear_drive`` effect (the front wheels roll freely, as the classic power-on drift's car):
    the target drift, the optimal control and the learning all on that car.
    ``episodes_per_update``: executions of each updated policy added to the data (1, as the
    paper; :attr:`drift.pilco.PilcoConfig.episodes_per_update`). ``expl``: the reference
    PILCO's exploration parameter b (:attr:`drift.pilco.PilcoConfig.expl`; 0, the expected cost
    alone). ``observe_steering``: the drift task's PILCO state has the steering angle as a fifth
    entry (:class:`drift.domains.car.DriftTask`; a variant, off: the paper's state).
    ``prior_fit``: how the optimal-control prior's network is fitted (:func:`ocp_policy`):
    ``"paper"`` (k-means centres, evidence length scales, least-squares targets: the paper's
    recipe, with the tracking law's feedback samples) or ``"refined"`` (that network, then
    every parameter fitted by least squares to the tracking law along noisy roll-outs in Σs:
    :func:`prior_refine_samples`, :func:`drift.ocp.refine_network`)."""

    task: str = "drift"
    H: int = 60
    n_iter: int = 12
    opt_iter: int = 10
    gp_restarts: int = 1
    max_points: int = 300
    n_basis: int = 30
    n_eval: int = 20
    radius: float = 0.8
    throttle: float = 1.0
    sigma: float = 1.0
    perturbation_scale: float = 0.0
    propagate_noise: bool = True
    curb_snr: float = 1000.0
    curb_ls: float = 100.0
    drive: str = "4wd"
    episodes_per_update: int = 1
    expl: float = 0.0
    observe_steering: bool = False
    prior_fit: str = "paper"

    def __post_init__(self):
        if self.drive not in DRIVES:
            raise ValueError(f"drive must be one of {DRIVES}, got {self.drive!r}")
        if self.observe_steering and self.task != "drift":
            raise ValueError("observe_steering is an option of the drift task only")
        if self.prior_fit not in PRIOR_FITS:
            raise ValueError(f"prior_fit must be one of {PRIOR_FITS}, got {self.prior_fit!r}")

    def pilco_config(self) -> PilcoConfig:
        return PilcoConfig(H=self.H, n_iter=self.n_iter, opt_iter=self.opt_iter,
                           gp_restarts=self.gp_restarts, max_points=self.max_points,
                           curb_snr=self.curb_snr, curb_ls=self.curb_ls,
                           propagate_noise=self.propagate_noise,
                           episodes_per_update=self.episodes_per_update, expl=self.expl)


#: the ways the prior's network can be fitted (:attr:`CarStudyConfig.prior_fit`).
PRIOR_FITS = ("paper", "refined")

#: the drive trains a car study can have (:attr:`CarStudyConfig.drive`).
DRIVES = ("4wd", "rear")


def sigma_c_of(cfg: CarStudyConfig, **scales):
    """:func:`drift.vehicle.sigma_c` (``scales`` its keywords) with the study's drive train."""
    world = sigma_c(**scales)
    if cfg.drive == "rear":
        world = replace(world, model=world.model.with_effect("rear_drive"))
    return world


def drift_target(cfg: CarStudyConfig) -> DriftTarget:
    """The steady drift of Σs (Σc's nominal model) at ``cfg.radius`` with ``cfg.throttle``
    (targets of eq 7)."""
    return DriftTarget.from_model(sigma_c_of(cfg).deterministic().model, cfg.radius, cfg.throttle)


def make_task(cfg: CarStudyConfig):
    if cfg.task == "drift":
        return DriftTask(drift_target(cfg), sigma=cfg.sigma, observe_steering=cfg.observe_steering)
    if cfg.task == "turn":
        return TurnTask()
    raise ValueError(f"task must be 'drift' or 'turn', got {cfg.task!r}")


def rescored_curve(run, cfg: CarStudyConfig, sigma: float) -> np.ndarray:
    """``run.curve`` (:class:`LearningRun`, learned with ``cfg``) with every execution's cost
    recomputed with the drift cost's width ``sigma`` instead of ``cfg.sigma`` (the states are
    the executions' own): a learner trained on a wider or narrower cost judged on the figures'.
    """
    if cfg.task != "drift":
        raise ValueError(f"only the drift task has a cost width, got task {cfg.task!r}")
    task = DriftTask(drift_target(cfg), sigma=sigma)
    return np.array([[float(task.stage_cost(e.x[1:]).sum()) for e in eps]
                     for eps in run.evaluations])


def sigma_c_world(cfg: CarStudyConfig, process_noise_scale: float = 1.0) -> CarWorld:
    """Σc as the PILCO world of the configured task, its per-episode parameter perturbation
    scaled by ``cfg.perturbation_scale`` and its process noise by ``process_noise_scale``
    (:func:`drift.vehicle.sigma_c`)."""
    world = sigma_c_of(cfg, perturbation_scale=cfg.perturbation_scale,
                       process_noise_scale=process_noise_scale)
    return CarWorld(world, make_task(cfg), name="sigma_c")


def sigma_s_world(cfg: CarStudyConfig) -> CarWorld:
    """Σs, Σc without its stochasticity (:func:`drift.vehicle.sigma_s_world`), as the world of
    the configured task: the model the optimal control is solved on."""
    return CarWorld(sigma_c_of(cfg).deterministic(), make_task(cfg), name="sigma_s")


#: typical spread of each PILCO state entry, for random policies (m/s, m/s, rad/s, m/s, m/s, m/s,
#: rad).
STATE_SCALE = {"vx": 1.5, "vy": 0.7, "r": 2.5, "vw": 1.5, "vX": 2.0, "vY": 2.0, "delta": 0.3}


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
    """The task solved on Σs by collocation (:mod:`drift.ocp`; about a second), with the commands
    held over the 20 Hz control steps, so that a policy sampled at 20 Hz can do what the
    solution does: the drift from rest over the episode with the throttle held
    (:meth:`~drift.ocp.LGR.held`, degree 4), or the minimum-time turn-around to the left into
    the steady straight run at 3 m/s (:func:`drift.ocp.solve_min_time_held`), which holding its
    final commands keeps up to the episode's end."""
    from drift import ocp

    if cfg.task == "drift":
        problem = ocp.drift_task(sigma_c_of(cfg).deterministic().model, radius=cfg.radius,
                                 horizon=cfg.H * DT, throttle=cfg.throttle)
        return ocp.solve(problem, ocp.LGR.held(cfg.H, 4))
    return ocp.solve_min_time_held(ocp.turning_task(), DT)


def _episode_states(solution, cfg: CarStudyConfig, dt: float, actions_only: bool = True):
    """Times ``t``, simulator states (pose appended for the drift problem, which has none, with
    their names) and the task's actions (or with ``actions_only=False`` both commands) of the
    solution every ``dt`` over the episode (:func:`drift.ocp.episode`: past the final time,
    its final commands held)."""
    from drift import ocp

    steps = int(round(cfg.H * DT / dt))
    t, xs, us = ocp.episode(solution, dt, steps, hold="start")
    names = tuple(solution.problem.state_names)
    if "psi" not in names:                      # the drift problem has no pose: append zeros
        xs = np.hstack([xs, np.zeros((len(t), 3))])
        names = names + ("x", "y", "psi")
    if not actions_only:
        return t, names, xs, us
    cols = [solution.problem.control_names.index(a) for a in make_task(cfg).action_names]
    return t, names, xs, us[:, cols]


def ocp_samples(solution, cfg: CarStudyConfig, dt: float = DT):
    """The optimal-control solution discretized every ``dt`` over its duration and every ``DT``
    after it up to the episode's end (the final commands held, the steady state they hold), as
    PILCO states ``X (k, D)`` and the task's actions ``U (k, a)``. With the default ``dt = DT``
    these are the states a 20 Hz policy sees along the solution and the commands the solution
    holds from them; a finer ``dt`` adds the states in between, with the command held there."""
    t, names, xs, us = _episode_states(solution, cfg, dt)
    keep = (t[:-1] < solution.t_final - 1e-9) | (np.abs(np.remainder(t[:-1] + 1e-9, DT)) < 2e-9)
    X = sigma_s_world(cfg).observe(names, xs[:-1][keep])
    return X, us[keep]


def ocp_episode(solution, cfg: CarStudyConfig) -> Episode:
    """The optimal-control solution as an episode of the task: its PILCO states every ``DT``
    up to ``H`` steps (past its final time, the steady state its final commands hold), its
    commands, and the task's cost of its states (eq 7): the cost the prior is measured
    against."""
    _, names, xs, us = _episode_states(solution, cfg, DT)
    world = sigma_s_world(cfg)
    x = world.observe(names, xs)
    return Episode(x=x, u=us, cost=world.task.stage_cost(x[1:]))


#: the prior's feedback samples (:mod:`drift.ocp.feedback`; our choice, the paper fits the
#: trajectory alone): the tracked deviation scale of each simulator state (units of the state;
#: the wheel speed as 0.1 m/s at its surface), the weight of a unit command, the spread of the
#: neighbour states (about Σc's process noise accumulated over a few steps; the servo angle,
#: which the policy does not see, is not spread), neighbours per 20 Hz step and the weight of
#: the optimal samples against a neighbour in the targets' least squares.
PRIOR_TRACKING = {"vx": 0.1, "vy": 0.1, "r": 0.3, "omega": 0.1, "delta": 0.05, "psi": 0.05}
PRIOR_COMMAND_WEIGHT = 3.0
PRIOR_SPREAD = {"vx": 0.05, "vy": 0.05, "r": 0.1, "omega": 0.05, "psi": 0.03}
PRIOR_NEIGHBOURS = 3
#: the neighbours' spread in the steering angle (rad), where the policy observes it
#: (:attr:`CarStudyConfig.observe_steering`; the tracking law's scale for it)
PRIOR_SPREAD_STEERING = 0.05
PRIOR_OPTIMAL_WEIGHT = 10.0


def _tracking(solution, cfg: CarStudyConfig):
    """``(names, xs, us, gains)``: the solution's simulator states every ``DT`` (columns
    ``names``) with both commands, and the time-varying LQR that tracks it
    (:data:`PRIOR_TRACKING`, :data:`PRIOR_COMMAND_WEIGHT`)."""
    from drift.ocp import feedback

    _, names, xs, us = _episode_states(solution, cfg, DT, actions_only=False)
    problem = solution.problem
    model = problem.info["model"]
    per_rad = model.params.wheel_radius     # omega scales are given in m/s at the wheel surface
    tracked = [n for n in PRIOR_TRACKING if n in problem.state_names]
    scale = np.array([PRIOR_TRACKING.get(n, 1.0) / (per_rad if n == "omega" else 1.0)
                      for n in names])
    gains = feedback.tracking_gains(model, xs, us, scale, tracked, dt=DT,
                                    r_weight=PRIOR_COMMAND_WEIGHT)
    return names, xs, us, gains


def tracking_law(solution, cfg: CarStudyConfig, *, without=(), stationary: bool = False):
    """The time-varying LQR that tracks ``solution`` (:func:`_tracking`) as a controller for
    :meth:`drift.domains.car.CarWorld.rollout_controller`: at step ``k``, ``u_k - K_k (s -
    x_k)`` from the whole simulator state, clipped to the commands' bounds, the task's actions
    (past the solution's end, its last gain and command). ``without``: state names whose
    deviation the law does not feed back (e.g. ``("delta",)``, the steering angle, which
    PILCO's state of the paper lacks). ``stationary``: the law a policy of the state alone can
    be, ``u_j - K_j (s - x_j)`` with ``j`` the solution's step whose PILCO state is nearest to
    the car's (each entry divided by its spread along the solution), whatever the time."""
    names, xs, us, gains = _tracking(solution, cfg)
    problem = solution.problem
    unknown = [n for n in without if n not in names]
    if unknown:
        raise KeyError(f"without names {unknown} are not states {list(names)}")
    mask = np.array([0.0 if n in without else 1.0 for n in names])
    cols = [problem.control_names.index(a) for a in make_task(cfg).action_names]
    lo, hi = np.asarray(problem.u_lower, float), np.asarray(problem.u_upper, float)
    if stationary:
        world = sigma_s_world(cfg)
        seen = world.observe(names, xs[:-1])             # the PILCO states along the solution
        spread = np.where(seen.std(axis=0) > 0, seen.std(axis=0), 1.0)

    def action_of(k, world_names, s):
        x = np.array([s[world_names.index(n)] for n in names])
        if stationary:
            z = (world.observe(world_names, np.asarray(s, float)[None])[0] - seen) / spread
            k = int(np.argmin(np.sum(z ** 2, axis=1)))
        k = min(int(k), len(us) - 1)
        u = np.clip(us[k] - gains[k] @ ((x - xs[k]) * mask), lo, hi)
        return u[cols]

    return action_of


#: :attr:`CarStudyConfig.prior_fit` ``"refined"``: the roll-outs in Σs whose states the refined
#: network is fitted to (:func:`prior_refine_samples`), the std of the Gaussian noise added to
#: every command of theirs (the task's action units, bounds ±1) so that they visit the states
#: around the solution, and the least-squares budget (:func:`drift.ocp.refine_network`).
PRIOR_REFINE_EPISODES = 10
PRIOR_REFINE_COMMAND_NOISE = 0.3
PRIOR_REFINE_NFEV = 300
#: the command noises the choice of :data:`PRIOR_REFINE_COMMAND_NOISE` was made among, on Σs
#: alone: the largest whose refined prior still reproduces the solution in Σs
#: (``notebooks/fig06_rear_drive.py``, ``table_fig06_rear_refine_noise``)
PRIOR_REFINE_NOISE_CHOICES = (0.1, 0.3, 0.6)


def prior_refine_samples(solution, cfg: CarStudyConfig, rng: np.random.Generator,
                         command_noise: float = PRIOR_REFINE_COMMAND_NOISE):
    """``(X, U)`` the refined prior is fitted to: :data:`PRIOR_REFINE_EPISODES` roll-outs in Σs
    (deterministic, the task's random initial state) of the stationary tracking law
    (:func:`tracking_law`, ``stationary=True``) with its commands perturbed by Gaussian noise
    (``command_noise``, default :data:`PRIOR_REFINE_COMMAND_NOISE`), every PILCO state they
    visit labelled with the law's unperturbed command there. Only the simple model is used: the
    prior knows nothing of Σc."""
    if not (np.isfinite(command_noise) and command_noise >= 0):
        raise ValueError(f"command_noise must be a finite number >= 0, got {command_noise!r}")
    law = tracking_law(solution, cfg, stationary=True)
    world = sigma_s_world(cfg)
    X, U = [], []
    for _ in range(PRIOR_REFINE_EPISODES):
        def act(k, names, s):
            u = np.asarray(law(k, names, s), dtype=float)
            X.append(world.observe(names, np.asarray(s, float)[None])[0])
            U.append(u)
            return u + command_noise * rng.standard_normal(u.shape)
        world.rollout_controller(act, cfg.H, rng)
    return np.array(X), np.array(U)


def prior_fit_samples(solution, cfg: CarStudyConfig, rng: np.random.Generator):
    """``(X, U, weights)`` the prior's network is fitted to: the solution's PILCO states every
    ``DT`` with the commands it holds from them (weight :data:`PRIOR_OPTIMAL_WEIGHT`), and
    :data:`PRIOR_NEIGHBOURS` states per step spread around them (:data:`PRIOR_SPREAD`)
    labelled with the time-varying LQR that tracks the solution (:data:`PRIOR_TRACKING`,
    :data:`PRIOR_COMMAND_WEIGHT`; :func:`drift.ocp.feedback.tracking_gains`), weight 1."""
    from drift.ocp import feedback

    names, xs, us, gains = _tracking(solution, cfg)
    problem = solution.problem
    per_rad = problem.info["model"].params.wheel_radius
    spread = {n: s / (per_rad if n == "omega" else 1.0) for n, s in PRIOR_SPREAD.items()
              if n in problem.state_names}
    if cfg.observe_steering:             # the policy sees the steering angle: label its feedback
        spread["delta"] = PRIOR_SPREAD_STEERING
    Xn, Un = feedback.neighbour_samples(xs, us, gains, names, spread, PRIOR_NEIGHBOURS, rng,
                                        problem.u_lower, problem.u_upper)
    world = sigma_s_world(cfg)
    cols = [problem.control_names.index(a) for a in world.task.action_names]
    X = world.observe(names, np.vstack([xs[:-1], Xn]))
    U = np.vstack([us, Un])[:, cols]
    weights = np.concatenate([np.full(len(us), PRIOR_OPTIMAL_WEIGHT), np.ones(len(Un))])
    return X, U, weights


def ocp_policy(cfg: CarStudyConfig, rng: np.random.Generator, solution=None, *,
               refine_noise: float = PRIOR_REFINE_COMMAND_NOISE) -> RBFPolicy:
    """The optimal-control prior (paper §III): the task solved on Σs (or the given ``solution``
    of :func:`ocp_solution`), then an RBF network with ``cfg.n_basis`` centres placed by
    k-means on the solution discretized every ``DT / 2`` (:func:`ocp_samples`), its length
    scales (evidence maximization) and targets fitted to the solution's 20 Hz commands and the
    feedback around them (:func:`prior_fit_samples`; :func:`drift.ocp.rbf_from_samples`).
    With ``cfg.prior_fit == "refined"`` that network is the start of a least-squares fit of all
    its parameters to the tracking law along noisy roll-outs in Σs
    (:func:`prior_refine_samples` with ``refine_noise``, :func:`drift.ocp.refine_network`)."""
    from drift import ocp

    solution = ocp_solution(cfg) if solution is None else solution
    X, U = ocp_samples(solution, cfg, DT / 2)
    fit = prior_fit_samples(solution, cfg, rng)
    policy = ocp.rbf_from_samples(X, U, np.ones(U.shape[1]), cfg.n_basis, rng, fit=fit)
    if cfg.prior_fit == "refined":
        Xr, Ur = prior_refine_samples(solution, cfg, rng, refine_noise)
        policy = ocp.refine_network(policy, Xr, Ur, max_nfev=PRIOR_REFINE_NFEV)
    return policy


#: the worlds of :func:`prior_table`: label -> (per-episode perturbation scale, process-noise
#: scale) of Σc; (0, 0) is Σs itself, built as Σc without its stochasticity. The figures' Σc is
#: process noise only (``docs/sigma-c.md``); the perturbation rows are the sensitivity study's.
PRIOR_WORLDS = {"Σs": None, "Σc without noise": (0.0, 0.0),
                "Σc (process noise: the figures' Σc)": (0.0, 1.0),
                "Σc perturbation ×1 only": (1.0, 0.0),
                "Σc + perturbation ×0.5": (0.5, 1.0), "Σc + perturbation ×1": (1.0, 1.0)}


def prior_table(cfg: CarStudyConfig, n_episodes: int = 10, *, seed: int = 0,
                final_window_s: float = 0.5, solved_cost: float = 0.118,
                worlds=PRIOR_WORLDS, policy_seed: int = 0, solution=None,
                refine_noise: float = PRIOR_REFINE_COMMAND_NOISE):
    """The prior's results before learning: the optimal-control solution's own cost, then the
    RBF prior (:func:`ocp_policy`, ``default_rng(policy_seed)`` as in a learning run) executed
    ``n_episodes`` times in each of ``worlds`` (label -> Σc's (perturbation, process-noise)
    scales, or None for Σs; ``cfg.perturbation_scale`` is not used here);
    ``solution`` a solution of :func:`ocp_solution` (default: solved here); ``refine_noise``
    the refined prior's command noise (:func:`ocp_policy`).

    Episode ``i`` of every world draws from ``default_rng([seed, i])`` (common random
    numbers: Σs and Σc without noise see the same initial states). Columns: ``world``,
    ``episodes``, ``cost mean`` / ``cost std`` (total eq-7 cost of an episode of ``cfg.H``
    steps), ``final-window cost`` (mean instantaneous cost over the last ``final_window_s``,
    averaged over episodes), ``solved`` (episodes whose final-window cost is below
    ``solved_cost``, Fig 7's test) and ``cost / OCP`` (the mean over the solution's own cost).
    Returns a ``pandas.DataFrame``, one row per world after the ``"optimal control"`` row.
    """
    import pandas as pd

    if not (isinstance(n_episodes, (int, np.integer)) and n_episodes >= 1):
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    solution = ocp_solution(cfg) if solution is None else solution
    policy = ocp_policy(cfg, np.random.default_rng(policy_seed), solution,
                        refine_noise=refine_noise)
    own = ocp_episode(solution, cfg)
    row = lambda label, episodes: _outcome_row(cfg, label, episodes, own.total_cost,
                                               final_window_s, solved_cost)
    rows = [row("optimal control (Σs, collocated)", [own])]
    for label, scales in worlds.items():
        world = _prior_world(cfg, scales)
        rows.append(row(label, [world.rollout(policy, cfg.H, np.random.default_rng([seed, i]))
                                for i in range(n_episodes)]))
    return pd.DataFrame(rows)


def _prior_world(cfg: CarStudyConfig, scales):
    """Σs (``scales`` None) or Σc with the given (perturbation, process-noise) scales."""
    if scales is None:
        return sigma_s_world(cfg)
    return sigma_c_world(replace(cfg, perturbation_scale=scales[0]), process_noise_scale=scales[1])


def _outcome_row(cfg, label, episodes, own_cost, final_window_s, solved_cost) -> dict:
    """A row of :func:`prior_table` (its columns) for ``episodes``."""
    k = int(round(final_window_s / DT))
    total = np.array([e.total_cost for e in episodes])
    final = np.array([e.cost[-k:].mean() for e in episodes])
    return {"task": cfg.task, "world": label, "episodes": len(episodes),
            "cost mean": total.mean(), "cost std": total.std(),
            "final-window cost": final.mean(), "solved": int(np.sum(final < solved_cost)),
            "cost / OCP": total.mean() / own_cost}


#: the variants of :func:`tracking_table`: label -> (states not fed back, stationary), the
#: keywords of :func:`tracking_law`; the stationary law is what a policy of the state alone can be
TRACKING_VARIANTS = {"tracking law": ((), False),
                     "tracking law without the steering angle": (("delta",), False),
                     "stationary tracking law": ((), True)}


def tracking_table(cfg: CarStudyConfig, n_episodes: int = 10, *, seed: int = 0,
                   final_window_s: float = 0.5, solved_cost: float = 0.118,
                   worlds=None, solution=None):
    """The optimal-control solution's tracking law (:func:`tracking_law`, the feedback the
    prior's network is fitted to) executed as it is, without feedback on the steering angle, and
    stationary (:data:`TRACKING_VARIANTS`), ``n_episodes`` times in each of ``worlds`` (default Σs and
    the figures' Σc): a check of the link between the solution and its RBF prior. Columns as
    :func:`prior_table`'s, with ``law``; episode ``i`` draws from ``default_rng([seed, i])``
    (the prior table's draws)."""
    import pandas as pd

    if not (isinstance(n_episodes, (int, np.integer)) and n_episodes >= 1):
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    worlds = {"Σs": None, "Σc (process noise: the figures' Σc)": (0.0, 1.0)} if worlds is None else worlds
    solution = ocp_solution(cfg) if solution is None else solution
    own = ocp_episode(solution, cfg)
    rows = []
    for law, (without, stationary) in TRACKING_VARIANTS.items():
        action_of = tracking_law(solution, cfg, without=without, stationary=stationary)
        for label, scales in worlds.items():
            world = _prior_world(cfg, scales)
            eps = [world.rollout_controller(action_of, cfg.H, np.random.default_rng([seed, i]))
                   for i in range(n_episodes)]
            rows.append({"law": law, **_outcome_row(cfg, label, eps, own.total_cost,
                                                    final_window_s, solved_cost)})
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class LearningRun:
    """One PILCO learning run in Σc and its evaluation after every update.

    ``costs`` the total cost of the episode after each update (index 0: the initial policy's
    first episode); ``predicted`` the expected cost the model predicted for each update's policy
    (eq 7 summed over the horizon); ``policies`` the initial policy and the policy after each
    update; ``evaluations[k]`` the ``n_eval`` executions of ``policies[k]`` in Σc (every policy
    meets the same initial states and noise: common random numbers, ``default_rng([seed,
    99])``); ``pred_mean`` / ``pred_std`` ``(n_iter, H+1, D)`` the state distribution the model
    predicted for each update's policy (moment matching, the distribution its ``predicted``
    cost is the expectation under); ``log_hyp (n_iter, D+U+2, E)`` the dynamics GP's
    hyperparameters of each update (log length scales, log sf, log sn; reference layout). The
    paper's loop keeps the last policy (``learned``);
    :meth:`at` is the run stopped after ``k`` updates (the same numbers as a run of ``k``
    updates: later updates do not change earlier ones).
    """

    task: str
    init: str
    seed: int
    costs: np.ndarray
    predicted: np.ndarray
    policies: tuple = field(repr=False)
    evaluations: tuple = field(repr=False)
    pred_mean: np.ndarray = field(repr=False)
    pred_std: np.ndarray = field(repr=False)
    log_hyp: np.ndarray = field(repr=False)

    @property
    def n_updates(self) -> int:
        return len(self.policies) - 1

    @property
    def initial_policy(self) -> RBFPolicy:
        return self.policies[0]

    @property
    def learned_policy(self) -> RBFPolicy:
        return self.policies[-1]

    @property
    def initial(self) -> tuple:
        return self.evaluations[0]

    @property
    def learned(self) -> tuple:
        return self.evaluations[-1]

    @property
    def initial_costs(self) -> np.ndarray:
        return np.array([e.total_cost for e in self.initial])

    @property
    def learned_costs(self) -> np.ndarray:
        return np.array([e.total_cost for e in self.learned])

    @property
    def curve(self) -> np.ndarray:
        """``(n_updates + 1, n_eval)`` total cost of each execution of each update's policy."""
        return np.array([[e.total_cost for e in eps] for eps in self.evaluations])

    def final_window_curve(self, final_window_s: float = 0.5) -> np.ndarray:
        """``(n_updates + 1, n_eval)`` mean instantaneous cost over the last ``final_window_s``."""
        k = int(round(final_window_s / DT))
        return np.array([[e.cost[-k:].mean() for e in eps] for eps in self.evaluations])

    @property
    def best_update(self) -> int:
        """The update whose policy's executions cost least on average (a diagnostic only: the
        paper's loop keeps the last policy)."""
        return int(np.argmin(self.curve.mean(axis=1)))

    def at(self, k: int) -> "LearningRun":
        """The run stopped after ``k`` updates (``0 <= k <= n_updates``)."""
        if not (isinstance(k, (int, np.integer)) and 0 <= k <= self.n_updates):
            raise ValueError(f"k must be an integer in [0, {self.n_updates}], got {k!r}")
        return replace(self, costs=self.costs[:k + 1], predicted=self.predicted[:k],
                       policies=self.policies[:k + 1], evaluations=self.evaluations[:k + 1],
                       pred_mean=self.pred_mean[:k], pred_std=self.pred_std[:k],
                       log_hyp=self.log_hyp[:k])

    def to_data(self) -> dict:
        """The run as a data tree (:mod:`drift.records`); :meth:`from_data` is the inverse."""
        return {"task": self.task, "init": self.init, "seed": int(self.seed),
                "costs": self.costs, "predicted": self.predicted,
                "policies": [records.policy_data(p) for p in self.policies],
                "evaluations": [records.episodes_data(eps) for eps in self.evaluations],
                "pred_mean": self.pred_mean, "pred_std": self.pred_std, "log_hyp": self.log_hyp}

    @classmethod
    def from_data(cls, d: dict) -> "LearningRun":
        return cls(task=d["task"], init=d["init"], seed=d["seed"], costs=d["costs"],
                   predicted=d["predicted"],
                   policies=tuple(records.policy_from(p) for p in d["policies"]),
                   evaluations=tuple(records.episodes_from(e) for e in d["evaluations"]),
                   pred_mean=d["pred_mean"], pred_std=d["pred_std"], log_hyp=d["log_hyp"])


def _learning_run_from_params(p: dict) -> LearningRun:
    return _learning_run(int(p["seed"]), CarStudyConfig(**{**_LATER_OPTIONS, **p["cfg"]}), p["init"])


#: options added after results were stored, with their defaults: at its default such an option is
#: left out of the store's key, so those results stay theirs.
_LATER_OPTIONS = {"propagate_noise": False, "curb_snr": 1000.0, "curb_ls": 100.0, "drive": "4wd",
                  "episodes_per_update": 1, "expl": 0.0, "observe_steering": False,
                  "prior_fit": "paper"}


def _cfg_key(cfg: CarStudyConfig) -> dict:
    """The configuration as the store's key (:data:`_LATER_OPTIONS` at their defaults left out)."""
    d = asdict(cfg)
    for name, default in _LATER_OPTIONS.items():
        if d[name] == default:
            del d[name]
    return d


#: numerics version of a learning run: bump it when a change alters its numbers (a change that
#: alters none keeps the committed results; docs/results-store.md).
#: 2: the compiled moment-matching kernels (other last bits); Σs with the servo state, the
#: turn's prior over the whole episode (drift/ocp, drift/vehicle).
#: 3: every update's policy evaluated (common random numbers); the turn's cost on the forward
#: speed too; Σc's per-episode perturbation off and 10 L-BFGS iterations per update by default.
NUMERICS = "3"
#: the stored learning runs (committed, ``data/results/``), keyed by seed, init and configuration.
LEARNING_RUN = Study(
    "car_learning_run", NUMERICS, LearningRun.to_data, LearningRun.from_data,
    compute=_learning_run_from_params, store="results", depends=DEPENDS,
    canaries=tuple({"seed": 0, "init": "ocp",
                    "cfg": _cfg_key(CarStudyConfig(H=20, n_iter=1, opt_iter=3, max_points=60,
                                                   n_basis=10, n_eval=1, propagate_noise=noise))}
                   for noise in (False, True)))


def learning_run(seed: int, cfg: CarStudyConfig, init: str = "ocp") -> LearningRun:
    """PILCO in Σc from the ``init`` policy (``"ocp"`` or ``"random"``) for one seed (stored)."""
    if init not in ("ocp", "random"):
        raise ValueError(f"init must be 'ocp' or 'random', got {init!r}")
    return LEARNING_RUN.get({"seed": int(seed), "init": init, "cfg": _cfg_key(cfg)})


def evaluate(world: CarWorld, policy, cfg: CarStudyConfig, seed: int) -> tuple:
    """``cfg.n_eval`` executions of ``policy`` in ``world``, drawn from ``default_rng([seed,
    99])`` (the same draws for every policy of a run)."""
    rng = np.random.default_rng([seed, 99])
    return tuple(world.rollout(policy, cfg.H, rng) for _ in range(cfg.n_eval))


def _pilco_of_run(seed: int, cfg: CarStudyConfig, init: str):
    """The PILCO loop of a learning run: ``(world, first episode, PilcoRun, policies,
    dynamics_of)``, ``policies`` the start policy and each update's, ``dynamics_of(model)`` the
    prediction the updates optimized against (as :func:`drift.pilco.pilco` builds it)."""
    from drift.pilco import moment_dynamics, with_learned_noise

    world = sigma_c_world(cfg)
    rng = np.random.default_rng([seed, 6 if cfg.task == "drift" else 7])
    if init == "ocp":
        policy0 = ocp_policy(cfg, np.random.default_rng(0))
    else:
        policy0 = random_rbf_policy(world.task, cfg.n_basis, rng)
    pcfg = cfg.pilco_config()

    def dynamics_of(model):
        dyn = moment_dynamics(model)
        return with_learned_noise(dyn, model) if pcfg.propagate_noise else dyn

    first = world.rollout(policy0, cfg.H, rng)
    run = pilco(world, policy0, rng, pcfg, episodes=[first])
    policies = (policy0,) + tuple(it.policy for it in run.iterations)
    return world, first, run, policies, dynamics_of


def _learning_run(seed: int, cfg: CarStudyConfig, init: str) -> LearningRun:
    from drift.mm.propagate import value_and_grad

    world, first, run, policies, dynamics_of = _pilco_of_run(seed, cfg, init)
    predictions = [value_and_grad(it.policy, world.m0, world.S0, world.plant,
                                  dynamics_of(it.model), world.cost, cfg.H, grad=False)[2]
                   for it in run.iterations]
    D = len(world.m0)
    pred_mean = np.array([r.M for r in predictions]).reshape(len(predictions), cfg.H + 1, D)
    pred_std = np.sqrt(np.array([np.diagonal(r.S, axis1=1, axis2=2) for r in predictions])
                       .reshape(len(predictions), cfg.H + 1, D).clip(min=0.0))
    return LearningRun(task=cfg.task, init=init, seed=seed,
                       costs=np.array([first.total_cost] + list(run.real_costs)),
                       predicted=np.array([it.predicted_J for it in run.iterations]),
                       policies=policies,
                       evaluations=tuple(evaluate(world, p, cfg, seed) for p in policies),
                       pred_mean=pred_mean, pred_std=pred_std,
                       log_hyp=np.array([it.model.log_hyp for it in run.iterations]))


@dataclass(frozen=True)
class UpdateDiagnosis:
    """What each update's model predicted for the policies before it, in one learning run:
    ``predicted[k - 1, j]`` the cost that the dynamics model of update ``k`` (1..n_updates)
    predicts for policy ``j`` (0..k, 0 the start policy, ``k`` the update's own; NaN for
    ``j > k``). The run is the stored :func:`learning_run` of the same seed, init and
    configuration recomputed (``policies_match``: its policies equal the stored run's, bit for
    bit; False also when the store does not have it), so its executions (``LearningRun.curve``)
    say what each policy really costs."""

    seed: int
    predicted: np.ndarray
    policies_match: bool

    def to_data(self) -> dict:
        return {"seed": int(self.seed), "predicted": self.predicted,
                "policies_match": bool(self.policies_match)}

    @classmethod
    def from_data(cls, d: dict) -> "UpdateDiagnosis":
        return cls(seed=d["seed"], predicted=np.asarray(d["predicted"], dtype=float),
                   policies_match=bool(d["policies_match"]))


def earlier_policies(run, policies, predict, width: int = 1) -> np.ndarray:
    """``out[k - 1, j]`` = ``predict(iteration k, policy j)`` for every update ``k`` (1..n) and
    every policy ``j <= k`` (0 the start policy), NaN for ``j > k``; ``predict`` returns
    ``width`` numbers (then ``out`` is ``(n, n + 1, width)``)."""
    n = len(run.iterations)
    out = np.full((n, n + 1, width), np.nan)
    for k, it in enumerate(run.iterations, start=1):
        for j in range(k + 1):
            out[k - 1, j] = predict(it, policies[j])
    return out[..., 0] if width == 1 else out


def _update_diagnosis(seed: int, cfg: CarStudyConfig, init: str) -> UpdateDiagnosis:
    from drift.mm.propagate import value_and_grad

    world, _, run, policies, dynamics_of = _pilco_of_run(seed, cfg, init)
    predicted = earlier_policies(run, policies, lambda it, pol: value_and_grad(
        pol, world.m0, world.S0, world.plant, dynamics_of(it.model), world.cost, cfg.H,
        grad=False)[0])
    return UpdateDiagnosis(seed=seed, predicted=predicted,
                           policies_match=matches_stored_run(seed, cfg, init, policies))


def matches_stored_run(seed: int, cfg: CarStudyConfig, init: str, policies) -> bool:
    """Whether ``policies`` (a recomputed run's) equal, bit for bit, those of the stored
    :func:`learning_run` of the same parameters; False when the store does not have it (it is
    looked up, never computed)."""
    from drift.cache import cache_dir

    params = {"seed": int(seed), "init": init, "cfg": _cfg_key(cfg)}
    d = cache_dir("results")
    if d is None or not (d / f"{LEARNING_RUN.name}-{LEARNING_RUN.key(params)}.json").is_file():
        return False
    stored = learning_run(seed, cfg, init)
    return len(stored.policies) == len(policies) and all(
        np.array_equal(a.params, b.params) for a, b in zip(policies, stored.policies))


#: the per-update predictions of the earlier policies (:class:`UpdateDiagnosis`), stored
UPDATE_DIAGNOSIS = Study(
    "car_update_diagnosis", NUMERICS, UpdateDiagnosis.to_data, UpdateDiagnosis.from_data,
    compute=lambda p: _update_diagnosis(int(p["seed"]),
                                        CarStudyConfig(**{**_LATER_OPTIONS, **p["cfg"]}), p["init"]),
    store="results", depends=DEPENDS, volatile=("policies_match",),
    canaries=({"seed": 0, "init": "ocp",
               "cfg": _cfg_key(CarStudyConfig(H=20, n_iter=2, opt_iter=3, max_points=60,
                                              n_basis=10, n_eval=1))},))


def update_diagnosis(seed: int, cfg: CarStudyConfig, init: str = "ocp") -> UpdateDiagnosis:
    """:class:`UpdateDiagnosis` of the learning run of ``seed``, ``cfg``, ``init`` (stored)."""
    return UPDATE_DIAGNOSIS.get({"seed": int(seed), "init": init, "cfg": _cfg_key(cfg)})


def _job(args):
    seed, cfg, init = args
    return learning_run(seed, cfg, init)


def learning_runs(seeds, cfg: CarStudyConfig, init: str = "ocp", *, jobs: int | None = None,
                  executor=None, progress: str | None = None) -> list[LearningRun]:
    """One learning run per seed, in parallel processes (or on ``executor``), each cached;
    ``progress`` labels a progress bar."""
    return map_runs(_job, [(int(s), cfg, init) for s in seeds], jobs=jobs, executor=executor,
                    progress=progress)


#: the learner configurations compared on the Fig 6 drift (``docs/sigma-c.md``, the ablation
#: notebook ``car_learning_ablation``): the reference PILCO as the figures ran it, then the
#: learned noise propagated, alone and with a tighter hyperparameter curb, fewer policy centres,
#: a larger optimiser budget per update, two executions of each updated policy in the data, a
#: wider cost (its executions scored with the figures' width, :func:`rescored_curve`), twice
#: the dynamics GP's training points, or a risk-averse objective (the reference's exploration
#: parameter b > 0: ``E[cost] + b std[cost]`` per step, :attr:`CarStudyConfig.expl`). Every arm has ``ABLATION_UPDATES`` updates and ``ABLATION_EVAL`` executions of each
#: policy (common random numbers), so that a curve is judged at convergence on enough executions.
ABLATION_UPDATES = 12
ABLATION_EVAL = 20
_ABLATION_BASE = CarStudyConfig(n_iter=ABLATION_UPDATES, n_eval=ABLATION_EVAL)
ABLATION_ARMS = {
    "reference": replace(_ABLATION_BASE, propagate_noise=False),
    "noise": replace(_ABLATION_BASE, propagate_noise=True),
    "noise, tight curb": replace(_ABLATION_BASE, propagate_noise=True, curb_snr=100.0,
                                 curb_ls=10.0),
    "noise, 10 centres": replace(_ABLATION_BASE, propagate_noise=True, n_basis=10),
    "noise, 30 L-BFGS its": replace(_ABLATION_BASE, propagate_noise=True, opt_iter=30),
    "noise, 2 episodes per update": replace(_ABLATION_BASE, propagate_noise=True,
                                            episodes_per_update=2),
    "noise, cost width 2": replace(_ABLATION_BASE, propagate_noise=True, sigma=2.0),
    "noise, 600 GP points": replace(_ABLATION_BASE, propagate_noise=True, max_points=600),
    "noise, risk-averse b = 0.25": replace(_ABLATION_BASE, propagate_noise=True, expl=0.25),
    "noise, risk-averse b = 1": replace(_ABLATION_BASE, propagate_noise=True, expl=1.0),
}
