"""What Algorithm 1's re-planning in the mixed model does on Σrw (issue "the car keeps
learning", item 4): a diagnosis of the stored Fig 8 runs.

Line 7 of Algorithm 1 re-plans in Σc with the mixed predictions (eqs 1-5): ``n_replan_instances``
PILCO runs, one started from π_c and the others from random policies, each scored by its
policy's predicted cost under the mixed model; the lowest prediction wins and becomes the next
π_c, and the loop stops when it moved the policy by less than ε (line 8). :func:`replan_diagnosis`
recomputes a run of :func:`drift.studies.car_rw.alg1_run` (bit for bit: ``policies_match``) and
measures, for every re-planning and every candidate:

* its mixed-model score (the prediction the winner was chosen by), the prediction of the
  real-world GP alone (forward transfer, Σc GP as its prior mean) and of its own Σc GP alone;
* its cost executed on Σrw: ``n_eval`` executions on the curve's common draws
  (:func:`drift.studies.car_rw._curve`), and that of the re-planning's start policy π_c;
* ``p_rw`` along its mixed prediction: the mixing probability at every step's predicted input
  (mean, lowest and highest over the horizon) — how much of the prediction comes from the
  real-world GP where the candidate drives — and the covariance ratio of eq 5 it is the logistic
  of;

and whether the winner is the candidate Σrw rates best, and whether the ε stop ended the run on a
policy that costs more on Σrw than the π_c it started from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.cache import Study
from drift.studies import car_rw
from drift.studies.car_rw import RealWorldConfig

DEPENDS = car_rw.DEPENDS + ("studies/car_replan.py",)
NUMERICS = "1"


class _Recorder:
    """Dynamics that record ``p_rw`` at every input they are asked to predict from (a
    :class:`drift.mm.transfer.MixedDynamics` inside)."""

    def __init__(self, mixed):
        self.mixed = mixed
        self.p = []
        self.ratio = []

    @property
    def input_dim(self) -> int:
        return self.mixed.input_dim

    def moments(self, m, s):
        from drift.mm.transfer import generalized_logistic

        r = float(self.mixed.ratio(m, s)[0])
        self.ratio.append(r)
        self.p.append(float(generalized_logistic(r, self.mixed.Q, self.mixed.B, self.mixed.x0)[0]))
        return self.mixed.moments(m, s)


@dataclass(frozen=True)
class ReplanDiagnosis:
    """Per re-planning ``i`` (rows) and candidate ``c`` (columns; 0 the instance started from
    π_c): ``mixed`` the mixed-model score, ``forward`` and ``sim`` the predictions of the
    real-world GP and of the candidate's own Σc GP alone, ``executed`` / ``executed_se`` its Σrw
    cost (mean and SE over ``n_eval`` executions on common draws), ``p_mean`` / ``p_min`` /
    ``p_max`` p_rw over its mixed prediction's steps, ``ratio_mean`` / ``ratio_min`` the covariance
    ratio of eq 5 that p_rw is the logistic of (Table I's ``x0`` is where p_rw is about a
    half); per re-planning ``start_executed`` (π_c's
    Σrw cost on the same draws), ``winner`` (the candidate chosen), ``step`` (its distance from
    π_c) and ``eps`` (the stop's threshold). ``policies_match``: the recomputed run's final
    policy equals the stored run's, bit for bit."""

    seed: int
    mixed: np.ndarray
    forward: np.ndarray
    sim: np.ndarray
    executed: np.ndarray
    executed_se: np.ndarray
    p_mean: np.ndarray
    p_min: np.ndarray
    p_max: np.ndarray
    ratio_mean: np.ndarray
    ratio_min: np.ndarray
    start_executed: np.ndarray
    winner: np.ndarray
    step: np.ndarray
    eps: float
    policies_match: bool

    _ARRAYS = ("mixed", "forward", "sim", "executed", "executed_se", "p_mean", "p_min", "p_max",
               "ratio_mean", "ratio_min", "start_executed", "winner", "step")

    def to_data(self) -> dict:
        d = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS}
        return {**d, "seed": int(self.seed), "eps": float(self.eps),
                "policies_match": bool(self.policies_match)}

    @classmethod
    def from_data(cls, d: dict) -> "ReplanDiagnosis":
        arrays = {k: np.asarray(d[k], dtype=int if k == "winner" else float) for k in cls._ARRAYS}
        return cls(seed=d["seed"], eps=float(d["eps"]), policies_match=bool(d["policies_match"]),
                   **arrays)


def _predict(policy, world, dyn, H):
    from drift.mm.propagate import value_and_grad

    return float(value_and_grad(policy, world.m0, world.S0, world.plant, dyn, world.cost, H,
                                grad=False)[0])


def _replan_diagnosis(seed: int, cfg: RealWorldConfig) -> ReplanDiagnosis:
    from drift.algorithm1 import algorithm1
    from drift.mm.propagate import WithNoise
    from drift.mm.transfer import TransferDynamics
    from drift.pilco import moment_dynamics, with_learned_noise
    from drift.studies.car_sim import ocp_policy

    sim = car_rw.sim_world(cfg)
    real = car_rw.rw_world(cfg, seed)
    prior = ocp_policy(cfg.car_config(), np.random.default_rng(0))
    acfg = car_rw._alg1_config(cfg, prior)
    result = algorithm1(sim, real, car_rw._RandomInit(sim.task, cfg.n_basis), acfg, seed, jobs=1,
                        sim_start_policy=prior)
    noise = cfg.propagate_noise
    H = cfg.H
    replans = [s for s in result.stages if s.line == 7]
    starts = [result.stage(4).run.policy] + [s.run.policy for s in replans[:-1]]
    n, C = len(replans), max((len(s.candidates) for s in replans), default=0)
    out = {k: np.full((n, C), np.nan) for k in ("mixed", "forward", "sim", "executed",
                                               "executed_se", "p_mean", "p_min", "p_max",
                                               "ratio_mean", "ratio_min")}
    start_executed = np.full(n, np.nan)
    winner = np.zeros(n, dtype=int)
    for i, st in enumerate(replans):
        rw = TransferDynamics.from_models(st.rw_model)
        fwd = with_learned_noise(rw, st.rw_model) if noise else rw
        winner[i] = int(np.argmin(st.scores))
        start_executed[i] = car_rw._curve(cfg, seed, [starts[i]])[0].mean()
        for c, run in enumerate(st.candidates):
            mixed = moment_dynamics(run.model, rw_model=st.rw_model, **acfg.mixing)
            rec = _Recorder(mixed)
            dyn = WithNoise.from_model(rec, run.model) if noise else rec
            out["mixed"][i, c] = _predict(run.policy, sim, dyn, H)
            if out["mixed"][i, c] != st.scores[c]:
                raise RuntimeError(f"re-planning {i + 1}, candidate {c}: the mixed prediction "
                                   f"{out['mixed'][i, c]!r} is not Algorithm 1's score "
                                   f"{st.scores[c]!r}: the diagnosis predicts with another model")
            p = np.array(rec.p)
            out["p_mean"][i, c], out["p_min"][i, c], out["p_max"][i, c] = p.mean(), p.min(), p.max()
            out["ratio_mean"][i, c], out["ratio_min"][i, c] = np.mean(rec.ratio), np.min(rec.ratio)
            out["forward"][i, c] = _predict(run.policy, sim, fwd, H)
            own = moment_dynamics(run.model)
            out["sim"][i, c] = _predict(run.policy, sim, with_learned_noise(own, run.model)
                                        if noise else own, H)
            ex = car_rw._curve(cfg, seed, [run.policy])[0]
            out["executed"][i, c] = ex.mean()
            out["executed_se"][i, c] = ex.std(ddof=1) / np.sqrt(len(ex)) if len(ex) > 1 else np.nan
    stored = _stored_final(seed, cfg)
    final = [s for s in result.stages if s.line == 6][-1].run.policy
    match = stored is not None and np.array_equal(stored.params, final.params)
    return ReplanDiagnosis(seed=seed, start_executed=start_executed, winner=winner,
                           step=np.array(result.policy_steps, dtype=float), eps=float(acfg.eps),
                           policies_match=match, **out)


def _stored_final(seed: int, cfg: RealWorldConfig):
    """The stored Algorithm 1 run's final policy, if the store has the run (never computed)."""
    from drift.cache import cache_dir

    params = car_rw._key(seed, cfg)
    d = cache_dir("results")
    study = car_rw.ALG1_RUN
    if d is None or not (d / f"{study.name}-{study.key(params)}.json").is_file():
        return None
    return car_rw.alg1_run(seed, cfg).final_policy


#: the re-planning diagnosis of an Algorithm 1 run (:class:`ReplanDiagnosis`), stored
REPLAN_DIAGNOSIS = Study(
    "car_replan_diagnosis", NUMERICS, ReplanDiagnosis.to_data, ReplanDiagnosis.from_data,
    compute=car_rw._from_params(_replan_diagnosis), store="results", depends=DEPENDS,
    volatile=("policies_match",),
    canaries=(car_rw._key(0, car_rw.CANARY_CONFIG),))


def replan_diagnosis(seed: int, cfg: RealWorldConfig) -> ReplanDiagnosis:
    """:class:`ReplanDiagnosis` of the Algorithm 1 run of ``seed`` and ``cfg`` (stored)."""
    return REPLAN_DIAGNOSIS.get(car_rw._key(seed, cfg))
