"""Where the dynamics GP errs along the policies it ranks: a diagnostic of the car learner (issue
"the car keeps learning", item 1: "Is the dynamics GP's error along the executed trajectory larger
than its predicted std?"; and the question the particle diagnosis left, why a model trained on the
best policy's own episode predicts that policy worse than it ran).

:mod:`drift.studies.car_particles` found that each update's dynamics GP predicts the best policy
so far above its executed cost and the update's own new policy below it, by moment matching and by
particles alike: the error is the GP's mean, not the Gaussian approximation of the state. This
study says where. It recomputes a learning run (as :func:`drift.studies.car_sim.update_diagnosis`
does) and, for every update's model and every policy before it:

* **one-step errors along the executions**: every transition ``(x_t, u_t) -> x_{t+1}`` of the
  policy's stored evaluation executions (20, common random numbers, none of them training data),
  the GP's error ``x_{t+1} - x_t - mu(x_t, u_t)`` per state, in the state's units and standardized
  by the GP's predicted spread ``sqrt(var + sn^2)`` (its latent variance and learned noise at that
  input); its mean (a bias) and mean square (1 where the spread is honest);
* the same on the policy's **own training episode** (in-sample, for the policies before the
  update), and the share of that episode's transitions the GP kept among its training points
  (``max_points`` selects a subset once the data pass it);
* the **per-step predicted cost** of the moment-matched prediction (PILCO's), to set against the
  executions' per-step mean cost: at which steps the prediction's error builds up; and the
  predicted state distributions themselves (mean and covariance per step), so that the cost's
  error can be split into the part of the predicted mean and the part of the predicted spread
  (:func:`split_cost_error`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.cache import Study
from drift.studies import car_sim
from drift.studies.car_sim import CarStudyConfig

#: the package files the diagnosis depends on (information, as car_sim.DEPENDS)
DEPENDS = car_sim.DEPENDS + ("studies/car_gp_errors.py",)
NUMERICS = "1"


def transition_errors(model, episodes, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(err, z)``, each ``(N, D)``: the GP ``model``'s one-step errors on every transition of
    ``episodes`` (objects with ``x (T+1, D)`` and ``u (T, U)``; the car's plant: the whole state
    and the action are the input, every target a difference), ``err = x_{t+1} - x_t - mu`` and
    ``z = err / sqrt(var + sn^2)`` (``noise=False``: the latent variance alone)."""
    X = np.vstack([np.hstack([ep.x[:-1], ep.u]) for ep in episodes])
    dX = np.vstack([ep.x[1:] - ep.x[:-1] for ep in episodes])
    mu, var = model.predict(X)
    if mu.shape != dX.shape:
        raise ValueError(f"the model predicts {mu.shape[1]} outputs for {dX.shape[1]} states")
    sn2 = np.asarray(model.noise_var, dtype=float) if noise else 0.0
    err = dX - mu
    return err, err / np.sqrt(np.asarray(var, dtype=float) + sn2)


def share_in_data(model, episode) -> float:
    """The share of ``episode``'s transitions whose inputs are among ``model``'s training inputs
    (exactly: a selected subset keeps rows of the data as they are)."""
    X = np.hstack([episode.x[:-1], episode.u])
    kept = {row.tobytes() for row in np.ascontiguousarray(model.X, dtype=float)}
    return float(np.mean([np.ascontiguousarray(x, dtype=float).tobytes() in kept for x in X]))


@dataclass(frozen=True)
class GPErrorDiagnosis:
    """Each update's dynamics GP on the transitions of every earlier policy of one learning run.

    Index ``[k - 1, j]``: the model of update ``k`` (1..n, trained on the episodes of policies
    ``0..k-1``), policy ``j`` (0..k; NaN for ``j > k``); last axis the state (``vx, vy, r, vw``)
    or, for ``pred_cost``, the step ``t = 1..H``. ``bias``, ``z2``, ``err``: the mean
    standardized error, its mean square, and the mean error in the state's units over the
    policy's evaluation executions (:func:`transition_errors`); ``train_bias``, ``train_z2``:
    the same on policy ``j``'s own training episode and ``in_data`` the share of it among the
    GP's training points (NaN for ``j >= k``: not yet data); ``pred_cost``: the moment-matched
    prediction's per-step expected cost (``Rollout.cost``); ``policies_match``: the recomputed
    run is the stored one, bit for bit."""

    seed: int
    bias: np.ndarray
    z2: np.ndarray
    err: np.ndarray
    train_bias: np.ndarray
    train_z2: np.ndarray
    in_data: np.ndarray
    pred_cost: np.ndarray
    policies_match: bool

    pred_M: np.ndarray
    pred_S: np.ndarray

    FIELDS = ("bias", "z2", "err", "train_bias", "train_z2", "in_data", "pred_cost", "pred_M",
              "pred_S")

    def to_data(self) -> dict:
        return {"seed": int(self.seed), "policies_match": bool(self.policies_match),
                **{f: getattr(self, f) for f in self.FIELDS}}

    @classmethod
    def from_data(cls, d: dict) -> "GPErrorDiagnosis":
        return cls(seed=int(d["seed"]), policies_match=bool(d["policies_match"]),
                   **{f: np.asarray(d[f], dtype=float) for f in cls.FIELDS})


def _gp_error_diagnosis(seed: int, cfg: CarStudyConfig, init: str) -> GPErrorDiagnosis:
    from drift.mm.propagate import value_and_grad

    if cfg.episodes_per_update != 1:
        raise ValueError("the diagnosis takes one episode per update (each policy's own episode)")
    world, first, run, policies, dynamics_of = car_sim._pilco_of_run(seed, cfg, init)
    executions = [car_sim.evaluate(world, p, cfg, seed) for p in policies]
    own = (first,) + tuple(it.episode for it in run.iterations)      # policy j's training episode
    n, D = len(run.iterations), len(world.m0)
    out = {f: np.full((n, n + 1, D), np.nan) for f in ("bias", "z2", "err", "train_bias", "train_z2")}
    in_data = np.full((n, n + 1), np.nan)
    pred_cost = np.full((n, n + 1, cfg.H), np.nan)
    pred_M = np.full((n, n + 1, cfg.H + 1, D), np.nan)
    pred_S = np.full((n, n + 1, cfg.H + 1, D, D), np.nan)
    for k, it in enumerate(run.iterations, start=1):
        noise = cfg.propagate_noise
        for j in range(k + 1):
            err, z = transition_errors(it.model, executions[j], noise=noise)
            out["bias"][k - 1, j], out["z2"][k - 1, j] = z.mean(axis=0), (z ** 2).mean(axis=0)
            out["err"][k - 1, j] = err.mean(axis=0)
            if j < k:
                _, zt = transition_errors(it.model, [own[j]], noise=noise)
                out["train_bias"][k - 1, j] = zt.mean(axis=0)
                out["train_z2"][k - 1, j] = (zt ** 2).mean(axis=0)
                in_data[k - 1, j] = share_in_data(it.model, own[j])
            roll = value_and_grad(policies[j], world.m0, world.S0, world.plant,
                                  dynamics_of(it.model), world.cost, cfg.H, grad=False)[2]
            pred_cost[k - 1, j] = roll.cost
            pred_M[k - 1, j] = np.asarray(roll.M).reshape(cfg.H + 1, D)
            pred_S[k - 1, j] = np.asarray(roll.S).reshape(cfg.H + 1, D, D)
    return GPErrorDiagnosis(seed=seed, in_data=in_data, pred_cost=pred_cost, pred_M=pred_M,
                            pred_S=pred_S,
                            policies_match=car_sim.matches_stored_run(seed, cfg, init, policies),
                            **out)


def executed_moments(episodes) -> tuple[np.ndarray, np.ndarray]:
    """``(M (H+1, D), S (H+1, D, D))``: the mean and covariance (``ddof = 1``) of the states of
    ``episodes`` (equal-length executions) at each step."""
    X = np.array([ep.x for ep in episodes], dtype=float)               # (N, H+1, D)
    if X.ndim != 3 or len(X) < 2:
        raise ValueError("executed_moments takes at least 2 executions of equal length")
    M = X.mean(axis=0)
    dX = X - M
    return M, np.einsum("nti,ntj->tij", dX, dX) / (len(X) - 1)


def split_cost_error(cost, pred_M, pred_S, exec_M, exec_S) -> dict:
    """The error of a predicted state distribution's expected cost against the executions'
    Gaussian, split into mean and spread, per step ``t = 1..H`` (arrays ``(H,)``, the saturating
    ``cost`` of Gaussians, :func:`drift.mm.loss.loss_sat`): ``total = E(pred) - E(exec)``,
    ``mean = E(pred mean, exec cov) - E(exec)``, ``spread = E(exec mean, pred cov) - E(exec)``
    and ``rest = total - mean - spread`` (their interaction); ``exec`` the cost of the
    executions' own Gaussian (step by step their mean and covariance)."""
    from drift.mm.loss import loss_sat

    E = lambda m, s: float(loss_sat(cost, m, s, derivatives=False)["L"])
    H = len(pred_M) - 1
    out = {k: np.empty(H) for k in ("total", "mean", "spread", "rest", "exec")}
    for t in range(1, H + 1):
        e = E(exec_M[t], exec_S[t])
        out["exec"][t - 1] = e
        out["total"][t - 1] = E(pred_M[t], pred_S[t]) - e
        out["mean"][t - 1] = E(pred_M[t], exec_S[t]) - e
        out["spread"][t - 1] = E(exec_M[t], pred_S[t]) - e
    out["rest"] = out["total"] - out["mean"] - out["spread"]
    return out


#: the GP error diagnosis of a learning run (:class:`GPErrorDiagnosis`), stored
GP_ERROR_DIAGNOSIS = Study(
    "car_gp_error_diagnosis", NUMERICS, GPErrorDiagnosis.to_data, GPErrorDiagnosis.from_data,
    compute=lambda p: _gp_error_diagnosis(
        int(p["seed"]), CarStudyConfig(**{**car_sim._LATER_OPTIONS, **p["cfg"]}), p["init"]),
    store="results", depends=DEPENDS, volatile=("policies_match",),
    canaries=({"seed": 0, "init": "ocp",
               "cfg": car_sim._cfg_key(CarStudyConfig(H=10, n_iter=2, opt_iter=2, max_points=15,
                                                      n_basis=5, n_eval=2))},))


def gp_error_diagnosis(seed: int, cfg: CarStudyConfig, init: str = "ocp") -> GPErrorDiagnosis:
    """:class:`GPErrorDiagnosis` of the learning run of ``seed``, ``cfg``, ``init`` (stored)."""
    return GP_ERROR_DIAGNOSIS.get({"seed": int(seed), "init": init, "cfg": car_sim._cfg_key(cfg)})
