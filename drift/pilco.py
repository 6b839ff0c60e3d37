"""The PILCO loop (Deisenroth & Rasmussen 2011; paper §II): collect data, learn a GP dynamics
model, optimize the policy on the model's long-term predictions, apply it, repeat.

A *world* is anything with ``rollout(policy, H, rng) -> Episode`` and the properties ``m0, S0``
(initial state distribution), ``plant`` and ``cost``; the 1-D domain and the car worlds implement
it, and a real car would too. How the GP model is turned into moment-matching dynamics is a
parameter (``model_kind``): a plain simulator GP, the forward-transfer GP (prior mean = another
world's GP) or the reverse-transfer mixture (eqs 1-5) — so the same loop serves every line of
Algorithm 1.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.optimize

from drift.gp.regression import GPModel, fit
from drift.gp.subset import fit_subset
from drift.mm.checks import MomentMatchingError
from drift.mm.propagate import GPDynamics, value_and_grad
from drift.mm.transfer import MixedDynamics, TransferDynamics

logger = logging.getLogger(__name__)


class PolicyOptimizationError(RuntimeError):
    """The policy optimizer found no finite expected cost."""


@dataclass(frozen=True)
class PilcoConfig:
    """Sizes of one PILCO run. ``H`` steps per episode (and prediction horizon), ``n_iter``
    policy updates (each followed by one episode in the world), ``opt_iter`` L-BFGS iterations
    per update, ``gp_restarts`` restarts of the evidence maximization, ``max_points`` the most
    training points the dynamics GP keeps (:func:`drift.gp.fit_subset`; ``None``: all),
    ``curb_snr`` and ``curb_ls`` the evidence's hyperparameter curb (:func:`drift.gp.fit`; the
    defaults are train.m's). ``propagate_noise``: the predictions also carry the dynamics GP's
    learned noise variance as process noise (:class:`drift.mm.propagate.WithNoise`, wrapped
    around whatever ``make_dynamics`` builds); the reference PILCO does not, the default.
    ``episodes_per_update``: episodes executed with each updated policy, all added to the data
    (the reference PILCO: 1). ``expl``: the reference's exploration parameter ``b``
    (``cost.expl``): the policy is optimized for ``sum_t E[cost_t] + b std[cost_t]``
    (:func:`drift.mm.propagate.value_and_grad`; 0, the default, is the expected cost alone)."""

    H: int = 60
    n_iter: int = 4
    opt_iter: int = 60
    gp_restarts: int = 2
    gamma: float = 1.0
    max_points: int | None = None
    curb_snr: float = 1000.0
    curb_ls: float = 100.0
    propagate_noise: bool = False
    episodes_per_update: int = 1
    expl: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.episodes_per_update, (int, np.integer))
                and self.episodes_per_update >= 1):
            raise ValueError("episodes_per_update must be an integer >= 1, got "
                             f"{self.episodes_per_update!r}")


#: :class:`PilcoConfig` fields added after results were stored, with their defaults: a stored
#: result's key leaves such a field out at its default (:func:`config_key`), so those results
#: stay theirs.
LATER_FIELDS = {"curb_snr": 1000.0, "curb_ls": 100.0, "propagate_noise": False,
                "episodes_per_update": 1, "expl": 0.0}


def config_key(d: dict) -> dict:
    """A :class:`PilcoConfig` as a dict (``dataclasses.asdict``) without the
    :data:`LATER_FIELDS` at their defaults; :class:`PilcoConfig` ``(**key)`` is the inverse."""
    return {k: v for k, v in d.items() if not (k in LATER_FIELDS and v == LATER_FIELDS[k])}


@dataclass(frozen=True)
class Iteration:
    """One policy update and the episode that followed it."""

    policy: object
    predicted_J: float
    model: GPModel
    episode: object
    optimizer_status: str
    #: the further episodes of the same policy (``PilcoConfig.episodes_per_update`` - 1)
    more_episodes: tuple = ()


@dataclass(frozen=True)
class PilcoRun:
    """All episodes (initial ones first), the iterations, and the final model and policy."""

    episodes: tuple
    iterations: tuple
    policy: object
    model: GPModel

    @property
    def real_costs(self) -> np.ndarray:
        """Total cost of the episode after each update."""
        return np.array([it.episode.total_cost for it in self.iterations])


def transitions(episodes: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """GP training data from episodes: inputs ``[x_t, u_t]``, targets ``x_{t+1} - x_t``."""
    if not episodes:
        raise ValueError("no episodes to learn from")
    X = np.vstack([np.hstack([ep.x[:-1], ep.u]) for ep in episodes])
    Y = np.vstack([np.diff(ep.x, axis=0) for ep in episodes])
    return X, Y


def learn_model(episodes, rng, *, prior_mean: GPModel | None = None, restarts: int = 2,
                max_points: int | None = None, curb_snr: float = 1000.0,
                curb_ls: float = 100.0) -> GPModel:
    """Evidence-maximized GP on the transitions of ``episodes`` (optionally with a prior mean),
    on at most ``max_points`` of them (:func:`drift.gp.fit_subset`) when that is given, with the
    hyperparameter curb ``curb_snr``, ``curb_ls`` (:func:`drift.gp.fit`)."""
    X, Y = transitions(episodes)
    curb = {"curb_snr": curb_snr, "curb_ls": curb_ls}
    if max_points is not None:
        return fit_subset(X, Y, rng=rng, n_max=max_points, prior_mean=prior_mean,
                          restarts=restarts, **curb)
    return fit(X, Y, rng=rng, prior_mean=prior_mean, restarts=restarts, **curb)


def moment_dynamics(model: GPModel, rw_model: GPModel | None = None, **mixing):
    """Moment-matching dynamics for a trained model.

    * ``model`` with no prior mean and no ``rw_model``: the plain GP (gp0);
    * ``model`` whose prior mean is another GP: forward transfer (:class:`TransferDynamics`);
    * ``rw_model`` given: reverse transfer, ``model`` (simulator) mixed with ``rw_model``
      (real world, forward-transfer GP) by ``p_rw``; ``mixing`` goes to :class:`MixedDynamics`.
    """
    if rw_model is not None:
        return MixedDynamics(sim=moment_dynamics(model), rw=TransferDynamics.from_models(rw_model),
                             **mixing)
    if model.prior_mean is not None:
        return TransferDynamics.from_models(model)
    return GPDynamics.from_model(model)


def with_learned_noise(dynamics, model: GPModel):
    """``dynamics`` whose every predicted step also carries ``model``'s learned noise variance
    (:class:`drift.mm.propagate.WithNoise`): the noise of the GP that was trained on the data,
    for a mixed or forward-transfer model too (its own GP's)."""
    from drift.mm.propagate import WithNoise

    return WithNoise.from_model(dynamics, model)


def optimize_policy(policy, dynamics, world, H: int, *, max_iter: int = 60, gamma: float = 1.0,
                    expl: float = 0.0):
    """Minimize the expected cumulative cost over the policy parameters (L-BFGS-B with the exact
    gradient); with ``expl`` = b, ``sum_t E[cost_t] + b std[cost_t]`` (the reference's
    exploration parameter, :func:`drift.mm.propagate.value_and_grad`). Returns
    ``(policy, J, status)`` with ``J`` the returned policy's expected cumulative cost (without the
    exploration term); the best finite point is kept even when the line search stops early
    (``status`` says so). Raises :class:`PolicyOptimizationError` when no finite cost was
    found."""
    best = {"J": np.inf, "p": None, "EJ": np.inf}

    def fun(p):
        try:
            J, g, roll = value_and_grad(policy.with_params(p), world.m0, world.S0, world.plant,
                                        dynamics, world.cost, H, gamma, expl=expl)
        except (MomentMatchingError, ZeroDivisionError, FloatingPointError,
                np.linalg.LinAlgError) as exc:
            # a line search can try parameters so far out that the policy's own moments fail
            # (an overflowing Gram matrix): that point has no finite cost; the search backs off
            logger.debug("policy evaluation failed: %s: %s", type(exc).__name__, exc)
            return 1e10, np.zeros_like(p)
        if not (np.isfinite(J) and np.all(np.isfinite(g))):
            return 1e10, np.zeros_like(p)
        if J < best["J"]:
            best.update(J=J, p=p.copy(), EJ=J if expl == 0.0 else roll.J)
        return J, g

    res = scipy.optimize.minimize(fun, policy.params, jac=True, method="L-BFGS-B",
                                  options={"maxiter": max_iter})
    if best["p"] is None:
        raise PolicyOptimizationError(f"no finite expected cost during policy optimization "
                                      f"(optimizer: {res.message})")
    return policy.with_params(best["p"]), float(best["EJ"]), str(res.message)


def pilco(world, policy, rng: np.random.Generator, cfg: PilcoConfig, *,
          episodes: Sequence = (), make_dynamics: Callable | None = None,
          prior_mean: GPModel | None = None) -> PilcoRun:
    """Run ``cfg.n_iter`` PILCO iterations in ``world`` starting from ``policy`` and ``episodes``.

    Each iteration: train the GP on all episodes (with ``prior_mean`` for forward transfer),
    build the moment-matching dynamics (``make_dynamics(model)``, default
    :func:`moment_dynamics`; with ``cfg.propagate_noise`` the model's learned noise added,
    :func:`with_learned_noise`), optimize the policy, run ``cfg.episodes_per_update`` episodes
    with it (one, as the reference PILCO).
    """
    make_dynamics = moment_dynamics if make_dynamics is None else make_dynamics
    episodes = list(episodes)
    if not episodes:
        episodes.append(world.rollout(policy, cfg.H, rng))
    iterations = []
    model = None
    for _ in range(cfg.n_iter):
        model = learn_model(episodes, rng, prior_mean=prior_mean, restarts=cfg.gp_restarts,
                            max_points=cfg.max_points, curb_snr=cfg.curb_snr,
                            curb_ls=cfg.curb_ls)
        dynamics = make_dynamics(model)
        if cfg.propagate_noise:
            dynamics = with_learned_noise(dynamics, model)
        policy, J, status = optimize_policy(policy, dynamics, world, cfg.H,
                                            max_iter=cfg.opt_iter, gamma=cfg.gamma,
                                            expl=cfg.expl)
        ep = world.rollout(policy, cfg.H, rng)
        more = tuple(world.rollout(policy, cfg.H, rng)
                     for _ in range(cfg.episodes_per_update - 1))
        episodes.append(ep)
        episodes.extend(more)
        iterations.append(Iteration(policy=policy, predicted_J=J, model=model, episode=ep,
                                    optimizer_status=status, more_episodes=more))
    if model is None:
        model = learn_model(episodes, rng, prior_mean=prior_mean, restarts=cfg.gp_restarts,
                            max_points=cfg.max_points, curb_snr=cfg.curb_snr,
                            curb_ls=cfg.curb_ls)
    return PilcoRun(episodes=tuple(episodes), iterations=tuple(iterations), policy=policy,
                    model=model)
