"""The 1-D domain study (paper §V-A, Fig 4): Algorithm 1 run, evaluated and summarized.

Everything the Fig 4 notebook and the seed table need, so that the notebooks only present:
a configuration from the notebook's parameters, a cached Algorithm 1 run per seed, the Σrw cost
of a policy, the restart baseline (random restarts of the Σrw policy optimization on the
forward-transfer model alone, no reverse transfer) and a one-line summary of the paper's claims.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from drift.algorithm1 import Alg1Config, Alg1Result, algorithm1
from drift.cache import Study
from drift.domains import oned
from drift.mm.propagate import value_and_grad
from drift.parallel import map_runs
from drift.pilco import PilcoConfig, config_key, moment_dynamics, optimize_policy

X_START = np.array([oned.X0])

#: Package files an Algorithm 1 run on the 1-D domain depends on (their hash is recorded with each
#: stored run, for information; the key is :data:`NUMERICS`, see :mod:`drift.cache`).
DEPENDS = ("mm", "gp", "pilco.py", "algorithm1.py", "domains/oned.py")


def make_config(*, H=60, sim_iter=2, real_iter=3, replan_iter=1, opt_iter=20, gp_restarts=1,
                n_sim_instances=10, n_replan_instances=4, eps=0.05, max_outer=4, Q=1.5, B=400.0,
                x0=0.02, knownness="mean_input") -> Alg1Config:
    mk = lambda n_iter: PilcoConfig(H=H, n_iter=n_iter, opt_iter=opt_iter, gp_restarts=gp_restarts)
    return Alg1Config(sim=mk(sim_iter), real=mk(real_iter), replan=mk(replan_iter),
                      n_sim_instances=n_sim_instances, n_replan_instances=n_replan_instances,
                      eps=eps, max_outer=max_outer,
                      mixing=dict(Q=Q, B=B, x0=x0, knownness=knownness))


def _config_key(cfg: Alg1Config) -> dict:
    d = asdict(cfg)
    for k in ("sim", "real", "replan"):
        d[k] = config_key(d[k])
    return d


def _config_from_key(d: dict) -> Alg1Config:
    """Inverse of :func:`_config_key`."""
    lines = {k: PilcoConfig(**d[k]) for k in ("sim", "real", "replan")}
    return Alg1Config(**{**d, **lines})


def _run(seed: int, cfg: Alg1Config, jobs: int = 1) -> Alg1Result:
    return algorithm1(oned.sim_world(), oned.real_world(), oned.random_linear_policy, cfg, seed,
                      jobs=jobs)


#: numerics version of an Algorithm 1 run on the 1-D domain: bump it when a change alters its
#: numbers (a change that alters none keeps the committed runs; docs/results-store.md).
#: 2: the compiled moment-matching kernels (drift/mm/kernels.py; other last bits).
NUMERICS = "2"
#: the stored runs, keyed by seed and configuration: the seed table's in the committed store
#: (``data/results/``, :func:`run_seeds`), single runs (Fig 4, sweeps; two minutes) in the cache
#: (:func:`run_seed`); the canary has the Fig 4 notebook's smoke sizes.
ALG1_RUN = Study(
    "oned_alg1", NUMERICS, Alg1Result.to_data, Alg1Result.from_data,
    compute=lambda p: _run(int(p["seed"]), _config_from_key(p["cfg"])), store="results",
    depends=DEPENDS,
    canaries=({"seed": 0, "cfg": _config_key(make_config(H=20, sim_iter=1, real_iter=1,
                                                         replan_iter=1, opt_iter=4,
                                                         n_sim_instances=2,
                                                         n_replan_instances=2))},))


def run_seed(seed: int, cfg: Alg1Config, jobs: int = 1, store: str = "cache") -> Alg1Result:
    """Algorithm 1 on the 1-D domain for one seed (stored by numerics version, config and seed in
    ``store``: ``"cache"`` or the committed ``"results"``)."""
    return ALG1_RUN.get({"seed": int(seed), "cfg": _config_key(cfg)},
                        lambda: _run(int(seed), cfg, jobs), store=store)


def _run_seed_job(args):
    seed, cfg = args
    return run_seed(seed, cfg, jobs=1, store="results")


def run_seeds(seeds, cfg: Alg1Config, jobs: int | None = None) -> list[Alg1Result]:
    """One Algorithm 1 run per seed, seeds in parallel processes, each stored in the committed
    results (``data/results/``: the seed table's ~50 min) and so resumable."""
    return map_runs(_run_seed_job, [(int(s), cfg) for s in seeds], jobs=jobs)


def u_start(policy) -> float:
    """The policy's first action, at the initial state x0 = 3."""
    return float(policy(X_START)[0])


def real_costs(policy, H: int, n: int, seed: int) -> list[float]:
    """The total Σrw cost of each of ``n`` episodes (draws from ``seed``: two policies evaluated
    with one seed meet the same draws, so their costs pair episode by episode)."""
    rng = np.random.default_rng(seed)
    world = oned.real_world()
    return [float(world.rollout(policy, H, rng).total_cost) for _ in range(n)]


def real_cost(policy, H: int, n: int, seed: int) -> tuple[float, float]:
    """Mean and standard deviation of the total Σrw cost over ``n`` episodes (:func:`real_costs`)."""
    c = real_costs(policy, H, n, seed)
    return float(np.mean(c)), float(np.std(c))


def _restart(job):
    rw_model, start, H, opt_iter = job
    pol, J, _ = optimize_policy(start, moment_dynamics(rw_model), oned.real_world(), H,
                                max_iter=opt_iter)
    return pol, J


def restart_baseline(rw_model, H: int, n_restarts: int, seed: int, opt_iter: int = 20,
                     jobs: int = 1):
    """Random restarts of the Σrw policy optimization on the forward-transfer model alone
    (no reverse transfer): the best of ``n_restarts`` random initial policies by predicted cost
    (the restarts in ``jobs`` processes; the first of equal costs wins)."""
    rng = np.random.default_rng(seed)
    starts = [oned.random_linear_policy(rng) for _ in range(n_restarts)]
    runs = map_runs(_restart, [(rw_model, p, H, opt_iter) for p in starts], jobs=jobs)
    best = None
    for pol, J in runs:
        if best is None or J < best[1]:
            best = (pol, J)
    return best


def predicted_p_rw(policy, sim_model, rw_model, mixing: dict, H: int) -> np.ndarray:
    """p_rw (eq 5) at each step's state-action distribution of ``policy`` under the mixed model."""
    world = oned.sim_world()
    dyn = moment_dynamics(sim_model, rw_model=rw_model, **mixing)
    _, _, roll = value_and_grad(policy, world.m0, world.S0, world.plant, dyn, world.cost, H,
                                grad=False)
    out = []
    for m, S in zip(roll.M[:-1], roll.S[:-1]):
        Mu, Su, Cu, _ = policy.moments(m, S)
        c = S @ Cu
        mm = np.concatenate([m, Mu])
        ss = np.block([[S, c], [c.T, Su]])
        out.append(dyn.p_rw(mm, ss))
    return np.array(out)


def summarize(result: Alg1Result, cfg: Alg1Config, seed: int, n_eval: int = 5,
              n_restarts: int = 5, jobs: int = 1) -> dict:
    """The paper's claims for one run, as numbers (see the Fig 4 notebook); the restart
    baseline's restarts in ``jobs`` processes."""
    H = cfg.real.H
    s4 = result.stage(4)
    s6 = result.stage(6, 0)
    s7 = [s for s in result.stages if s.line == 7][-1]      # the last (converged) re-planning
    final_rw = [s for s in result.stages if s.line == 6][-1]
    fwd_cost, _ = real_cost(s6.run.policy, H, n_eval, seed + 1000)
    fin_cost, _ = real_cost(final_rw.run.policy, H, n_eval, seed + 1000)
    base_pol, _ = restart_baseline(s6.run.model, H, n_restarts, seed + 2000, cfg.real.opt_iter,
                                   jobs=jobs)
    base_cost, _ = real_cost(base_pol, H, n_eval, seed + 1000)
    first7 = result.stage(7, 0)
    p_path = predicted_p_rw(s6.run.policy, first7.run.model, first7.rw_model, cfg.mixing, H)
    n_real = len(final_rw.run.episodes)           # cumulative: each visit continues the data
    out = {
        "seed": seed,
        "u0_sim": u_start(s4.run.policy),
        "sim_instances_negative": int(sum(u_start(c.policy) < 0 for c in s4.candidates)),
        "sim_instances": len(s4.candidates),
        # instances that reached the best instance's basin (Σc score within 10 % of the best)
        "sim_instances_at_best": int(sum(sc <= 1.1 * min(s4.scores) for sc in s4.scores)),
        "u0_forward": u_start(s6.run.policy),
        "u0_first_replan": u_start(first7.run.policy),
        "u0_replanned": u_start(s7.run.policy),
        "u0_final": u_start(final_rw.run.policy),
        "cost_forward": fwd_cost,
        "cost_final": fin_cost,
        "u0_restart_baseline": u_start(base_pol),
        "cost_restart_baseline": base_cost,
        "p_rw_mean_pi_c": float(np.mean(p_path)),
        "converged": bool(result.converged),
        "outer_iterations": len(result.policy_steps),
        "rw_episodes": int(n_real),
    }
    out["claim_sim_negative"] = out["u0_sim"] < 0
    out["claim_forward_negative"] = out["u0_forward"] < 0
    out["claim_replanned_positive"] = out["u0_replanned"] > 0
    out["claim_final_cheaper"] = out["cost_final"] < out["cost_forward"]
    out["claim_converged"] = out["converged"]
    out["all_claims"] = all(out[k] for k in out if k.startswith("claim_"))
    return out


def fig4_panels(result: Alg1Result) -> dict:
    """The stages Fig 4 draws: ``s4`` (line 4), ``rw`` (the Σrw visits, line 6), ``replans``
    (line 7), ``k`` (the index of the first re-planning whose policy starts with u0 > 0, else
    the last), ``pi_in`` (the policy that re-planning ``k`` started from: π_c of line 4 or the
    previous re-planning's), ``after`` (the Σrw visit after re-planning ``k``, or None)."""
    s4 = result.stage(4)
    rw = [s for s in result.stages if s.line == 6]
    replans = [s for s in result.stages if s.line == 7]
    k = next((i for i, s in enumerate(replans) if u_start(s.run.policy) > 0), len(replans) - 1)
    pi_in = replans[k - 1].run.policy if k > 0 else s4.run.policy
    return {"s4": s4, "rw": rw, "replans": replans, "k": k, "pi_in": pi_in,
            "after": rw[k + 1] if len(rw) > k + 1 else None}


def predicted_cost(policy, sim_model, rw_model, mixing: dict, H: int) -> float:
    """Expected total cost of ``policy`` predicted by moment matching under the mixed model."""
    world = oned.sim_world()
    dyn = moment_dynamics(sim_model, rw_model=rw_model, **mixing)
    J, _, _ = value_and_grad(policy, world.m0, world.S0, world.plant, dyn, world.cost, H,
                             grad=False)
    return float(J)


def fig4_numbers(result: Alg1Result, cfg: Alg1Config, seed: int, n_eval: int = 10) -> dict:
    """What each panel of Fig 4 states: panel letter -> ``(u0, cost, how)``, ``u0`` the policy's
    first action at x0 = 3 (None for the random exploration of a), ``cost`` its total cost and
    ``how`` what that cost is: the mean over fresh episodes of Σc (the line-4 score, 5 episodes)
    or of Σrw (``n_eval`` episodes, seeded as in :func:`summarize`, so that (d) and the last Σrw
    visit give its ``cost_forward`` and ``cost_final``), or the cost the mixed model predicts
    (the re-planning panels e, f: no episode is run there)."""
    H = cfg.real.H
    st = fig4_panels(result)
    s4, rw, rp = st["s4"], st["rw"], st["replans"][st["k"]]
    rw_mean = lambda pol: real_cost(pol, H, n_eval, seed + 1000)[0]
    on_rw = f"mean of {n_eval} evaluated Σrw episodes"
    out = {"a": (None, None, "random actions"),
           "b": (u_start(s4.run.policy), float(min(s4.scores)), "mean of 5 evaluated Σc episodes"),
           "c": (u_start(s4.run.policy), rw_mean(s4.run.policy), on_rw),
           "d": (u_start(rw[0].run.policy), rw_mean(rw[0].run.policy), on_rw),
           "e": (u_start(st["pi_in"]), predicted_cost(st["pi_in"], rp.run.iterations[0].model,
                                                      rp.rw_model, cfg.mixing, cfg.replan.H),
                 "predicted by the mixed model"),
           "f": (u_start(rp.run.policy), predicted_cost(rp.run.policy, rp.run.model, rp.rw_model,
                                                        cfg.mixing, cfg.replan.H),
                 "predicted by the mixed model")}
    if st["after"] is not None:
        out["g"] = (u_start(rp.run.policy), rw_mean(rp.run.policy), on_rw)
        out["h"] = (u_start(st["after"].run.policy), rw_mean(st["after"].run.policy), on_rw)
    return out
