# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Σc's stochasticity: the Fig 6 and Fig 7 verdicts at three sizes of the per-episode perturbation
#
# **What the paper says.** $\Sigma_c$ is "a more realistic simulator with stochastic dynamics" and
# $\Sigma_s$ "a deterministic version of $\Sigma_c$" (§V-B). It says nothing of a per-episode
# perturbation of the car's parameters: that was our choice. The figures use process noise alone
# (`drift.vehicle.SIGMA_C_PROCESS_NOISE`, perturbation scale 0). This notebook measures what the
# choice changes: the Fig 6 and Fig 7 learning runs repeated with the per-episode perturbation
# (`drift.vehicle.SIGMA_C_PERTURBATION`, ±5 % tyre peak friction among others) at 0.5 and 1 times
# its size, with the same process noise, and the sizes and verdicts those notebooks had before
# the car learning ablation chose their learner: the reference PILCO's (`propagate_noise =
# False`), Fig 6 judged after 4 updates and Fig 7 after 6, 5 executions per policy (Fig 7 with
# `n_turn_runs` runs of each initialization instead of 20, for compute; its thresholds as shares
# of the runs). It measures Σc's perturbation, not the learner.
# The scale-0 column is those earlier runs of the figures (stored results, not recomputed). A second table
# measures the optimiser's budget per update. `docs/sigma-c.md` explains both choices.
# Simulation only.

# %% tags=["parameters"]
figures_dir = "../figures"
scales = [0.0, 0.5, 1.0]
figures_scale = 0.0
n_drift_runs = 5
n_turn_runs = 3
n_eval = 5
H = 60
drift_iter = 8
drift_kept = 4
turn_iter = 6
opt_iter = 10
drift_points = 300
turn_points = 200
n_basis = 30
final_window_s = 0.5
solved_cost = 0.118
prior_share = 0.9
random_share = 0.25
ablation_opt_iter = [10, 30]
ablation_noise_opt_iter = [10]
ablation_runs = 2
propagate_noise = False      # the reference PILCO's learner, as the figures had it when this was measured
jobs = 2
check_claims = True

# %%
import numpy as np
import pandas as pd

from drift.claims import Ledger
from drift.plotting import save_table, use_style
from drift.studies import car_sim

use_style()
ledger = Ledger("sigma_c_sensitivity", figures_dir, full=check_claims)
rows = []
for scale in scales:
    # the figures' own runs make drift_iter updates (Fig 6 draws the curve beyond the kept one);
    # elsewhere drift_kept are enough: a run stopped after k updates is the run of k updates
    drift_cfg = car_sim.CarStudyConfig(task="drift", H=H, opt_iter=opt_iter,
                                       n_iter=drift_iter if scale == figures_scale else drift_kept,
                                       max_points=drift_points, n_basis=n_basis, n_eval=n_eval,
                                       perturbation_scale=scale, propagate_noise=propagate_noise)
    turn_cfg = car_sim.CarStudyConfig(task="turn", H=H, n_iter=turn_iter, opt_iter=opt_iter,
                                      max_points=turn_points, n_basis=n_basis, n_eval=n_eval,
                                      perturbation_scale=scale, propagate_noise=propagate_noise)
    drift = [r.at(min(drift_kept, drift_iter)) for r in
             car_sim.learning_runs(range(n_drift_runs), drift_cfg, "ocp", jobs=jobs,
                                   progress=f"drift, scale {scale}")]
    prior = car_sim.learning_runs(range(n_turn_runs), turn_cfg, "ocp", jobs=jobs,
                                  progress=f"turn prior, scale {scale}")
    random = car_sim.learning_runs(range(n_turn_runs), turn_cfg, "random", jobs=jobs,
                                   progress=f"turn random, scale {scale}")
    oc = np.array([r.initial_costs.mean() for r in drift])
    learned = np.array([r.learned_costs.mean() for r in drift])
    diff = learned - oc
    se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else np.nan
    solved = lambda runs: int(sum(r.final_window_curve(final_window_s)[-1].mean() < solved_cost
                                  for r in runs))
    rows.append({"perturbation scale": scale,
                 "Fig 6: OC policy cost": oc.mean(), "Fig 6: learned cost": learned.mean(),
                 "Fig 6: margin (SE)": (oc.mean() - learned.mean()) / se if se > 0 else np.nan,
                 "Fig 6 holds (margin > 2 SE)": bool(se > 0 and (oc.mean() - learned.mean()) / se > 2),
                 "Fig 7: prior solved": solved(prior), "Fig 7: random solved": solved(random),
                 "Fig 7: runs of each": n_turn_runs,
                 "Fig 7 holds": bool(solved(prior) >= prior_share * n_turn_runs
                                     and solved(random) <= random_share * n_turn_runs)})
sensitivity = pd.DataFrame(rows)
save_table(sensitivity, figures_dir, "table_sigma_c_sensitivity", floatfmt=".3g")
sensitivity

# %% [markdown]
# ## The optimiser's budget per update, and the GP's noise propagated
# The figures' Σc (scale 0), the drift task, `ablation_runs` learning runs of `drift_iter`
# updates each: with 10 or 30 L-BFGS iterations per update (30 was the setting before; the
# curves decided for 10), and with 10 and the dynamics GP's learned noise propagated as process
# noise (`drift.mm.propagate.WithNoise`; the reference PILCO propagates none). Per arm: the
# learning curve (evaluated mean cost of each update's policy, mean over the runs) and what the
# model predicted for it (`docs/sigma-c.md`).

# %%
arms = [(f"{oi} its", oi, False) for oi in ablation_opt_iter]
arms += [(f"{oi} its, noise propagated", oi, True) for oi in ablation_noise_opt_iter]
curves = []
for arm, oi, noise in arms:
    cfg = car_sim.CarStudyConfig(task="drift", H=H, n_iter=drift_iter, opt_iter=oi,
                                 max_points=drift_points, n_basis=n_basis, n_eval=n_eval,
                                 perturbation_scale=figures_scale, propagate_noise=noise)
    for r in car_sim.learning_runs(range(ablation_runs), cfg, "ocp", jobs=jobs,
                                   progress=f"drift, {arm}"):
        for k in range(r.n_updates + 1):
            curves.append({"arm": arm, "run": r.seed, "update": k,
                           "executed mean": r.curve[k].mean(),
                           "predicted": r.predicted[k - 1] if k else np.nan})
ablation = (pd.DataFrame(curves).groupby(["arm", "update"])[["executed mean", "predicted"]]
            .mean().unstack(0))
ablation.columns = [f"{a}: {b}" for a, b in ablation.columns]
save_table(ablation.reset_index(), figures_dir, "table_learning_ablation", floatfmt=".3g")
ablation

# %% [markdown]
# ## Compute: what the car figures' results cost
# The compute time each stored car result recorded when it was made (`created.seconds` in the
# store), summed per study; the wall time of a recomputation two at a time on this 2-core machine
# is about half the sum (the runs were made two at a time, sharing the machine with other work,
# so the sum is an upper bound for a quiet machine).

# %%
import json

from drift import cache

store = cache.cache_dir("results")
car_studies = ("car_learning_run", "car_update_diagnosis", "car_particle_diagnosis", "car_alg1",
               "car_forward_only", "car_scratch", "car_replan_diagnosis", "car_gp_error_diagnosis")
spent = {}
for entry in cache.scan(store) if store is not None else []:
    if entry.status == "ok" and entry.name in car_studies:
        seconds = json.loads(entry.path.read_text())["created"]["seconds"]
        spent.setdefault(entry.name, []).append(float(seconds))
compute = pd.DataFrame([{"study": n, "results": len(v), "compute (min)": sum(v) / 60}
                        for n, v in spent.items()])
if len(compute):
    compute.loc[len(compute)] = {"study": "all car results", "results": int(compute["results"].sum()),
                                 "compute (min)": compute["compute (min)"].sum()}
    compute["two at a time (h)"] = compute["compute (min)"] / 60 / 2
save_table(compute, figures_dir, "table_car_compute", floatfmt=".3g")
compute

# %% [markdown]
# ## What the perturbation does, recorded
# Both rows are checks of this project's Σc (kind `model`), alike: how the Fig 6 and Fig 7
# verdicts depend on our choice of Σc's per-episode perturbation (off in the figures). The ledger
# keeps the Fig 6 margin (paired, in standard errors, > 2 as Fig 6's claim) and the Fig 7 prior's
# solved runs (the share Fig 7's claim asks of the prior) at the largest perturbation, so that a
# change of Σc that moves them is seen.

# %%
big = sensitivity.iloc[-1]
assert big["perturbation scale"] == sensitivity["perturbation scale"].max(), \
    "the recorded verdicts are those of the largest perturbation scale"
assert np.isfinite(sensitivity["Fig 6: margin (SE)"]).all() or not check_claims, \
    "a Fig 6 margin that is not a number at full size (a run without finite costs)"
print(ledger.claim("sigma_c.fig06_with_perturbation", "§V-B (Σc)", "Figure 6 shows the performance of "
                   "the initial policy from GPOPS in the noisy simulator compared to the policy from Σc "
                   "after several policy improvement steps are made",
                   float(big["Fig 6: margin (SE)"]), ">", 2.0,
                   kind="model", what=f"Fig 6 margin at perturbation scale {big['perturbation scale']:g}", unit="SE",
                   figure="table_sigma_c_sensitivity.md"))
print(ledger.claim("sigma_c.fig07_with_perturbation", "§V-B (Σc)", "This figure highlights the need for "
                   "the optimal control prior for complicated domains",
                   int(big["Fig 7: prior solved"]), ">=", prior_share * n_turn_runs,
                   kind="model", what=f"prior runs of {n_turn_runs} solved at perturbation scale "
                        f"{big['perturbation scale']:g}", figure="table_sigma_c_sensitivity.md"))
