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
# # Closing the loop — the lab's model of Σrw as Σc in Algorithm 1
#
# **Σrw is a simulator calibrated to real DART logs, not the real car.** Nothing here is a
# real-car result.
#
# **The question.** The paper corrects Σc's mistakes with Σrw data inside Algorithm 1 (the
# Σrw GP, forward and reverse transfer), never in Σc's physics. The lab (`drift.lab`) does the
# other thing: from measured logs it finds which physical effect the model lacks and adds it. Here
# the lab is given an identification session on Σrw (closed-loop excitation: circles, steering and
# throttle steps, sines, drift attempts — logged in the DART format and converted by the adapter,
# exactly as for the real car), arrives at a model Σc⁺, and Algorithm 1 is run again with Σc⁺ in
# place of Σc: same seeds, same Σs optimal-control prior, same Σrw, same sizes as Fig 8
# (`notebooks/fig08_alg1_car.py`). Measured: the Σrw seconds Algorithm 1 needs to reach a fixed
# drift cost (`threshold_cost`; reported, not a claim: the Σc policies' own costs are below it), before
# and after — and the identification session's own seconds, which are Σrw data too.
#
# **Recorded at the end** (the claims ledger, `drift.claims`): the lab adopts each of the four
# effects Σrw adds to Σc, and none other; the adopted model predicts the
# held-out Σrw logs better than Σc's nominal model (k-step error, beyond noise: the 95 % interval of
# the error ratio, a paired block bootstrap over the rows, below 1), and the Σc⁺ policy's cost on Σrw
# — before any Σrw learning — is below the Σc policy's (paired by execution, beyond 2 SE). The remaining numbers
# (seconds to reach the cost, with and without the identification session) are reported as
# measured.

# %% tags=["parameters"]
figures_dir = "../figures"
model_out = "../data/calibration/sigma_c_lab.json"   # "": a temporary file (smoke runs)
calibration = "default"
id_seed = 0
id_train_mixes = ["standard", "standard", "standard", "standard"]
id_heldout_mixes = ["aggressive", "standard"]
id_duration_s = 20.0
fit_params = ["tire_b_front", "tire_b_rear", "tire_d_front", "tire_d_rear", "tire_b_long",
              "tire_d_long", "motor_force"]
horizon = 10
n_boot = 200
claim_boot = 2000             # bootstrap replicates of the held-out error ratio's interval
max_rounds = 4
refit_adopted = False         # True (the lab's default): the adopted effects re-fitted in
                              # the later rounds; the committed loop predates it
candidates = None
seeds = [0, 1, 2]
H = 60
sim_iter = 3
real_iter = 2
replan_iter = 1
opt_iter = 10
max_points = 250
n_basis = 30
n_sim_instances = 3
n_replan_instances = 2
max_outer = 2
n_eval = 5
propagate_noise = False       # the reference PILCO's predictions (these runs predate the car learner)
forward_iter = 4              # part of a run's key, unused by Algorithm 1 (the earlier default)
threshold_cost = 35.0
jobs = 2
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import dataclasses
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from drift.lab.compare import compare
from drift.lab.model_io import load_model, save_model
from drift.lab.predict import predict
from drift.plotting import save_figure, save_table, use_style
from drift.realworld import resolve_calibration
from drift.simcar.car import sigma_rw
from drift.studies import car_rw, lab_loop
from drift.vehicle.worlds import sigma_c

use_style()
calibration, described = resolve_calibration(calibration)
print(described)

# %% [markdown]
# ## 1. An identification session on Σrw
# One log per recipe, from rest, on an open floor (no arena walls: the excitation driver covers
# more ground than the drift task's 5 m × 5 m arena). Training and held-out logs are whole logs; the
# held-out part includes the more aggressive mix (drift attempts, hard accelerations).

# %%
t0 = time.perf_counter()
logs = lab_loop.identification_logs(calibration, seed=id_seed, train_mixes=id_train_mixes,
                                    heldout_mixes=id_heldout_mixes, duration_s=id_duration_s)
print(f"{len(logs.train)} training and {len(logs.heldout)} held-out logs, "
      f"{logs.seconds:.0f} s of Σrw driving ({time.perf_counter() - t0:.1f} s)")
pd.DataFrame({"log": [f"train {i}" for i in range(len(logs.train))]
              + [f"held-out {j}" for j in range(len(logs.heldout))],
              "mix": logs.mixes, "rows": [len(d) for d in logs.train + logs.heldout]})

# %% [markdown]
# ## 2. The lab: rank the candidate effects, adopt, re-rank
# From Σc's nominal model (effects `motor_curve`, `rolling_resistance`, `combined_slip`,
# `servo_lag`), every library effect Σc lacks is a candidate; each is fitted together with the base
# parameters `fit_params` (tire peak and stiffness factors, motor force: a car's first calibration)
# by multiple shooting over `horizon` steps and scored on the held-out logs. The adoption rule
# needs a held-out error drop ≥ 10 % with its bootstrap interval above 0 and ΔBIC < 0.

# %%
t0 = time.perf_counter()
history, plus = lab_loop.improve_sigma_c(logs, rng_seed=id_seed, candidates=candidates,
                                         fit_params=tuple(fit_params), horizon=horizon, n_boot=n_boot,
                                         max_rounds=max_rounds,
                                         refit_adopted=refit_adopted)
print(f"greedy loop: {time.perf_counter() - t0:.1f} s; adopted: {list(history.adopted) or 'nothing'}")
rounds = history.summary()
save_table(rounds, figures_dir, "table_lab_closing_loop_rounds")
rounds

# %% [markdown]
# The lab's model against the truth — which here is known, because Σrw is a simulator: the
# adopted effects' parameters and the re-fitted base parameters beside Σrw's values. A base
# parameter may absorb part of an effect the lab did not adopt (e.g. the tire peak factors absorb
# Σrw's `friction_change`, which scales them all).

# %%
rw_model = sigma_rw(calibration).model
lab_values = plus.model.parameters()
rw_values = rw_model.parameters()
shown = list(fit_params) + [k for k in lab_values if k.split(".")[0] in history.adopted]
truth = pd.DataFrame([{"parameter": k, "Σc nominal": sigma_c().model.parameters().get(k, np.nan),
                       "lab (Σc⁺)": lab_values[k], "Σrw": rw_values.get(k, np.nan)} for k in shown])
truth.loc[len(truth)] = {"parameter": "rear peak factor x friction_change.mu_scale",
                         "Σc nominal": sigma_c().model.parameters()["tire_d_rear"],
                         "lab (Σc⁺)": lab_values["tire_d_rear"] * lab_values.get("friction_change.mu_scale", 1.0),
                         "Σrw": rw_values["tire_d_rear"] * rw_values["friction_change.mu_scale"]}
save_table(truth, figures_dir, "table_lab_closing_loop_parameters")
truth

# %% [markdown]
# Held-out k-step error (RMSE per state) of Σc's nominal model, of the model re-fitted without a
# new effect, of Σc⁺ and of Σrw's own model (the oracle: what a perfect lab would reach on these
# noisy logs).

# %%
held = pd.concat(logs.heldout, ignore_index=True)
models = {"Σc nominal": sigma_c().model, "re-fit only": history.rankings[0].fits["(re-fit only)"].model,
          "Σc⁺ (lab)": plus.model, "Σrw (oracle)": rw_model}
preds = {name: predict(m, held, (horizon,), free=False) for name, m in models.items()}
rmse = compare(held, preds)
rmse_table = rmse.pivot_table(index="model", columns="state", values="rmse").loc[list(models)]
rmse_table = rmse_table.reset_index()[["model", "vx", "vy", "r", "omega"]]
save_table(rmse_table, figures_dir, "table_lab_closing_loop_heldout_rmse")
rmse_table

# %% [markdown]
# ## 3. Algorithm 1 with Σc and with Σc⁺
# Σc⁺ is the lab's model with Σc's process noise and per-episode parameter perturbation
# (`drift.studies.lab_loop.lab_sigma_c`), written to a model file (`drift.lab.model_io`) that
# `RealWorldConfig(sim_model=...)` loads; the runs are cached under that file's content. Both arms
# run the reference PILCO's learner (`propagate_noise = False`, 5 executions per policy), as Fig 8
# did before the car learning ablation chose the learned noise propagated for the figures: the
# comparison is of Σc against Σc⁺ with the same learner, not of learners.

# %%
if model_out:
    model_file = Path(model_out)
else:
    model_file = Path(tempfile.mkdtemp()) / "sigma_c_lab.json"
save_model(model_file, plus, description="Σc⁺: Σc's nominal model improved by the lab from an "
           "identification session on Σrw (a simulator calibrated to real logs, not the real car)",
           source=f"notebooks/lab_closing_loop.py; adopted {list(history.adopted)}; "
                  f"{logs.seconds:.0f} s of Σrw logs, seed {id_seed}")
assert load_model(model_file) == plus
base_cfg = car_rw.RealWorldConfig(H=H, sim_iter=sim_iter, real_iter=real_iter, replan_iter=replan_iter,
                                  opt_iter=opt_iter, max_points=max_points, n_basis=n_basis,
                                  n_sim_instances=n_sim_instances,
                                  n_replan_instances=n_replan_instances, max_outer=max_outer,
                                  n_eval=n_eval, calibration=calibration,
                                  propagate_noise=propagate_noise, forward_iter=forward_iter)
plus_cfg = dataclasses.replace(base_cfg, sim_model=str(model_file))
t0 = time.perf_counter()
before = car_rw.runs("algorithm1", seeds, base_cfg, jobs=jobs, progress="Algorithm 1 with Σc")
after = car_rw.runs("algorithm1", seeds, plus_cfg, jobs=jobs, progress="Algorithm 1 with Σc⁺")
print(f"{2 * len(seeds)} runs (or their cached results): {time.perf_counter() - t0:.1f} s")
table = lab_loop.comparison_table(before, after, threshold_cost, logs.seconds)
save_table(table, figures_dir, "table_lab_closing_loop")
table

# %%
summary = table.groupby("Σc", sort=False)[["Σc policy on Σrw", "final policy on Σrw",
                                           "Σrw seconds (Algorithm 1)", "seconds to reach",
                                           "seconds to reach incl. identification"]].median()
summary

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
colors = {"Σc (nominal)": "C0", "Σc⁺ (lab model)": "C3"}
# the Σc⁺ runs start after the identification session: it is Σrw driving too, counted on the axis
offsets = {"Σc (nominal)": 0.0, "Σc⁺ (lab model)": logs.seconds}
# the session is a strip along the bottom (Σc⁺'s runs only), not a band behind Σc's runs
axes[0].axvspan(0.0, logs.seconds, ymin=0.0, ymax=0.05, color="C3", alpha=0.35, lw=0,
                label=f"identification session for Σc⁺ only ({logs.seconds:.0f} s of Σrw logs)")
for label, runs_ in (("Σc (nominal)", before), ("Σc⁺ (lab model)", after)):
    for i, r in enumerate(runs_):
        axes[0].plot(offsets[label] + np.cumsum(r.seconds), r.costs, "o-", color=colors[label],
                     alpha=0.8, label=f"Algorithm 1 with {label}" if i == 0 else None)
axes[0].axhline(threshold_cost, color="k", lw=0.8, ls="--",
                label=f"cost {threshold_cost:g}: the seconds-to-reach columns' cost (reported, not a claim)")
axes[0].set_xlabel("Σrw seconds (s), the identification session included")
axes[0].set_ylabel(f"total episode cost on Σrw (of at most {H})")
axes[0].set_title("Σrw episodes of Algorithm 1 (one line per seed)", loc="left")
axes[0].legend(fontsize=7, loc="center right")      # clear of both groups of runs
width = 0.38
for k, (label, runs_) in enumerate((("Σc (nominal)", before), ("Σc⁺ (lab model)", after))):
    sim = [np.mean([e.total_cost for e in r.sim_eval]) for r in runs_]
    fin = [np.mean([e.total_cost for e in r.final_eval]) for r in runs_]
    x = np.arange(2) + (k - 0.5) * width
    axes[1].bar(x, [np.mean(sim), np.mean(fin)], width, color=colors[label], alpha=0.8,
                yerr=[np.std(sim), np.std(fin)], capsize=3, label=label)
    for xi, vals in zip(x, (sim, fin)):
        axes[1].plot(np.full(len(vals), xi), vals, "k.", ms=4)
axes[1].set_xticks(range(2), ["simulator policy on Σrw", "final policy on Σrw"])
axes[1].set_ylabel(f"total cost on Σrw, mean of {n_eval} executions")
axes[1].set_title("before and after the Σrw learning (mean ± std over seeds)", loc="left")
axes[1].legend(fontsize=8)
fig.suptitle("The lab's model as Σc in Algorithm 1. Σrw is a simulator calibrated to real logs, "
             "not the real car", fontsize=9)
fig.tight_layout(rect=(0, 0, 1, 0.95))
save_figure(fig, figures_dir, "fig_lab_closing_loop")

# %% [markdown]
# **Reading.** Two different questions get two different answers. *Does the lab's model make the
# simulator policy better on Σrw?* — compare the first column of `summary`. *Does it save Σrw
# data?* — compare the seconds to reach the cost with and without the identification session:
# the session is Σrw driving too, and for a single task it is counted in full here (it would be
# shared by every task learned on the same car).

# %%
reach = summary["seconds to reach"]
reach_all = summary["seconds to reach incl. identification"]
print(f"simulator policy on Σrw (median over seeds): {summary['Σc policy on Σrw'].round(2).to_dict()}")
print(f"Σrw seconds to reach cost {threshold_cost:g}: Σc {reach['Σc (nominal)']:.2f} s, "
      f"Σc⁺ {reach['Σc⁺ (lab model)']:.2f} s; with the {logs.seconds:.0f} s identification session "
      f"Σc⁺ needs {reach_all['Σc⁺ (lab model)']:.2f} s"
      + (" — more Σrw data than Σc alone for this task" if reach_all["Σc⁺ (lab model)"] > reach["Σc (nominal)"]
         else " — less Σrw data than Σc alone, identification included"))

# %% [markdown]
# ## Claims, recorded
# In the claims ledger (`figures/claims/lab_closing_loop.csv`), each verdict computed from the
# measured value and the threshold; `check_claims` is False for smoke runs (rows marked `smoke`).
#
# "Predicts the held-out logs better" compares one number per model: its held-out `horizon`-step
# RMSE per state divided by that state's measured std, averaged over vx, vy, r, ω. The ratio Σc⁺ /
# Σc nominal of those numbers gets a 95 % interval from a paired block bootstrap
# (`drift.lab.bootstrap`: both models' errors on the same rows, resampled together in contiguous
# blocks of `max(2k, 20)` rows, none spanning two logs; the stds held fixed). **The rule, from the
# claim's words** ("better than"): it holds when the interval's upper end is below 1.

# %%
from drift.claims import Ledger

first = history.rankings[0]
k_rmse = rmse.set_index(["model", "state"])["rmse"]
normalized = {name: float(np.mean([k_rmse[(name, s)] / held[s].std() for s in ("vx", "vy", "r", "omega")]))
              for name in models}
print("held-out normalized k-step RMSE:", {k: round(v, 4) for k, v in normalized.items()})
sim_means = table.groupby("Σc", sort=False)["Σc policy on Σrw"].mean()
print(f"simulator policy on Σrw, mean over seeds: {sim_means.round(2).to_dict()}")
ledger = Ledger("lab_closing_loop", figures_dir, full=check_claims)
item = "lab: closing the loop"
# Σrw is Σc plus four effects (drift.simcar.SIGMA_RW_EFFECTS less Σc's): the model lacks all four,
# so "finds which physical effect the model lacks" is tested on each of them (finding one of four
# is not finding what the model lacks), and "adds it" on the adopted ones: none may be an effect
# Σrw does not have.
from drift.simcar import SIGMA_RW_EFFECTS
from drift.vehicle.worlds import SIGMA_C_EFFECTS

missing = [e for e in SIGMA_RW_EFFECTS if e not in SIGMA_C_EFFECTS]
found = [e for e in history.adopted if e in missing]
ledger.claim("lab_loop.finds_the_missing_effects", item,
             "the lab finds which physical effect the model lacks and adds it",
             len(found), "==", len(missing), kind="lab",
             what=f"of the {len(missing)} effects Σrw adds to Σc ({', '.join(missing)}), those the lab adopts",
             note=f"adopted: {', '.join(history.adopted) or 'nothing'}",
             figure="table_lab_closing_loop_rounds.md")
ledger.claim("lab_loop.adopts_only_missing", item,
             "the lab finds which physical effect the model lacks and adds it",
             len([e for e in history.adopted if e not in missing]), "==", 0, kind="lab",
             what="adopted effects that Σrw does not have", figure="table_lab_closing_loop_rounds.md")
from drift.lab.bootstrap import block_rows, bootstrap_predictions, claim_bound

boot = bootstrap_predictions(held, {name: preds[name][horizon] for name in ("Σc⁺ (lab)", "Σc nominal")},
                             rng=np.random.default_rng(0), n_boot=claim_boot, block=block_rows(horizon))
better = boot.normalized_ratio("Σc⁺ (lab)", "Σc nominal",
                               {s: float(held[s].std()) for s in ("vx", "vy", "r", "omega")})
bound, note = claim_bound(better, "<")
print(better.round(4).to_string(index=False))
ledger.claim("lab_loop.heldout_better", item,
             "the adopted model predicts the held-out Σrw logs better than Σc's nominal model",
             bound, "<", 1.0,
             kind="lab", what=f"upper end of the 95 % interval of the ratio Σc⁺ / Σc nominal of the held-out "
                              f"{horizon}-step RMSE normalized per state (mean over vx, vy, r, ω of RMSE / std)",
             note=note + f"; normalized errors {normalized['Σc⁺ (lab)']:.4f} (Σc⁺), "
                         f"{normalized['Σc nominal']:.4f} (Σc nominal)",
             figure="table_lab_closing_loop_heldout_rmse.md")
# "below the Σc policy's": paired, execution by execution (same seed, same evaluation draws), and
# beyond noise (two evaluations of one policy differ by a few cost units): the mean paired
# difference must exceed 2 standard errors.
from drift.claims import paired_difference

cost_c = [e.total_cost for r in before for e in r.sim_eval]
cost_plus = [e.total_cost for r in after for e in r.sim_eval]
gain, gain_se = paired_difference(cost_c, cost_plus)
ledger.claim("lab_loop.first_transfer_cheaper", item,
             "the Σc⁺ policy's cost on Σrw, before any Σrw learning, is below the Σc policy's",
             gain / gain_se if gain_se > 0 else float("nan"), ">", 2.0, unit="SE",
             kind="lab", what="(Σc − Σc⁺) policy's cost on Σrw / SE of the paired differences",
             note=f"paired difference {gain:.2f} ± {gain_se:.2f} (SE) over {len(cost_c)} executions "
                  f"of {len(seeds)} seeds; means {np.mean(cost_c):.2f} (Σc), {np.mean(cost_plus):.2f} (Σc⁺)",
             figure="fig_lab_closing_loop.png")
ledger.table()
