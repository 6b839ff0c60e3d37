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
# # Fig 6 — PILCO in the complex simulator Σc improves on the optimal-control policy of Σs
#
# **Paper claim (§V-B, Fig 6).** The optimal policy $\pi_s^*$ of the deterministic simple model
# $\Sigma_s$ (GPOPS there, CasADi collocation here), represented as an RBF network fitted by
# k-means, is applied to the stochastic $\Sigma_c$ and then improved by PILCO "after several policy
# improvement steps": "the car is able to quickly initiate a drifting motion by turning into the
# drift, briefly counter steering, and then settling on a near constant steering angle". Fig 6(b)
# shows the mean and one standard deviation of five learning runs, each policy executed five times.
#
# **Recorded at the end** (the claims ledger, `drift.claims`; thresholds are ours, the paper gives
# none, fixed before the numbers were read): (1) the learned policy's mean cost is below the
# optimal-control policy's by more than two standard errors (of the paired per-run differences),
# at the last update, the policy PILCO's loop returns; (2) the learning curves have converged by
# the convergence rule of every car study (`drift.studies.car_metrics.convergence_update`: the
# first update from which the runs' mean stays within 2 SE of its value there, followed by at
# least 3 flat updates); (3) no run's curve rises by more than 2 SE (paired over its executions)
# from its best update to its last; (4) over the last second the learned executions' mean $V_y$
# and $\dot\psi$ are within 15 % of $\Sigma_s$'s drift equilibrium at $R = 0.8$ m; (5) the
# three phases the paper describes hold in at least 80 % of the learned executions
# (`drift.studies.car_metrics.drift_phases`).
#
# **What is ours.** $\Sigma_s$ is $\Sigma_c$ without its stochasticity (servo lag included).
# $\Sigma_c$'s stochasticity is process noise alone: the paper asks for "a more realistic
# simulator with stochastic dynamics", and the per-episode parameter perturbation we had added is
# off here (`perturbation_scale = 0`; its sensitivity study is `notebooks/sigma_c_sensitivity.py`,
# `docs/sigma-c.md`). The learner is the car studies' (`drift.studies.car_sim.CarStudyConfig`,
# chosen by the learning ablation, `notebooks/car_learning_ablation.py`): PILCO with the dynamics
# GP's learned noise propagated in its predictions, 10 L-BFGS iterations per update, 12 updates
# per run, every update's policy executed `n_eval` = 20 times (common random numbers). The
# figures and the claims use the last policy, as PILCO's loop returns it; the best update is
# reported beside it as a diagnostic only. Everything here is simulation.

# %% tags=["parameters"]
figures_dir = "../figures"
n_runs = 5
n_eval = 20
H = 60
n_iter = 12
opt_iter = 10
max_points = 300
n_basis = 30
radius = 0.8
throttle = 1.0
perturbation_scale = 0.0
prior_episodes = 10
jobs = 2
check_claims = True

# %%
import time

import numpy as np
import pandas as pd

from drift.claims import Ledger
from drift.plotting import save_figure, save_snippet, save_table, use_style
from drift.studies import car_sim
from drift.studies.car_figures import DARK, draw_learning_curves, draw_mean_std, draw_rollout_pair
from drift.studies.car_metrics import (convergence_claim, counter_steer_summary, counter_steer_table,
                                       drift_phase_table, learning_curve_table, rise_from_best)

use_style()
ledger = Ledger("fig06_drift_sigma_c", figures_dir, full=check_claims)
cfg = car_sim.CarStudyConfig(task="drift", H=H, n_iter=n_iter, opt_iter=opt_iter,
                             max_points=max_points, n_basis=n_basis, n_eval=n_eval,
                             radius=radius, throttle=throttle,
                             perturbation_scale=perturbation_scale)
target = car_sim.drift_target(cfg)
print(f"target drift of Σs at R = {target.radius:.2f} m, throttle {target.throttle}: "
      f"vx = {target.vx:.3f} m/s, vy = {target.vy:.3f} m/s, r = {target.r:.3f} rad/s, "
      f"sideslip = {np.degrees(np.arctan2(target.vy, target.vx)):.1f} deg")
t0 = time.perf_counter()
computed = car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress="Fig 6 learning runs")
print(f"{n_runs} learning runs (or their stored results): {time.perf_counter() - t0:.1f} s")
kept = n_iter                      # the last policy, PILCO's output
runs = computed

# %% [markdown]
# ## The prior before any learning
# The optimal-control solution's own cost, then the RBF prior executed `prior_episodes` times in
# Σs, in Σc without its noise (which must give Σs), in the figures' Σc, and with the per-episode
# perturbation of the sensitivity study (`drift.studies.car_sim.prior_table`).

# %%
prior_before = car_sim.prior_table(cfg, prior_episodes)
save_table(prior_before, figures_dir, "table_fig06_prior", floatfmt=".3g")
prior_before

# %% [markdown]
# ## Learning curves
# The evaluated cost of each update's policy (`n_eval` executions in Σc, the same initial states
# and noise for every policy of a run), mean ± 1 std over the runs, and the cost PILCO's model
# predicted for the same policy. Where the dashed line lies far below the solid one, the model is
# confidently wrong (`docs/sigma-c.md` looks at why).

# %%
fig = draw_learning_curves({"drift from the OC prior": (computed, DARK)}, kept=kept,
                           title="Fig 6: PILCO in Σc, drift task (simulation)",
                           ylabel="total cost of a 3 s episode (eq 7; 60 = worst)")
save_figure(fig, figures_dir, "fig06c_learning_curves")
curve = learning_curve_table(computed)
save_table(curve, figures_dir, "table_fig06_learning_curve")
curve.groupby("update")[["executed mean", "predicted"]].mean()

# %% [markdown]
# ## Costs
# Total cost over the 3 s episode (eq 7 summed over the steps; 60 is the worst possible) of the
# optimal-control policy and of the last policy (after `n_iter` updates), each executed
# `n_eval` times in Σc; the best update of each run is a diagnostic.

# %%
rows = []
for run, full in zip(runs, computed):
    rows.append({"run": run.seed, "OC policy mean": run.initial_costs.mean(),
                 "OC policy std": run.initial_costs.std(),
                 f"learned mean (update {full.n_updates})": run.learned_costs.mean(),
                 "learned std": run.learned_costs.std(),
                 "best update (diagnostic)": full.best_update,
                 "best update's mean": full.curve[full.best_update].mean(),
                 # the training episodes: the random/prior episode before any update, then one per
                 # update, so one more value than updates
                 "training episode costs (the first before any update, then one per update)":
                     " ".join(f"{c:.1f}" for c in full.costs)})
costs = pd.DataFrame(rows)
save_table(costs, figures_dir, "table_fig06_costs")
costs

# %% [markdown]
# ## (a) One representative roll-out of each policy
# The run whose learned cost is the median of the runs, its first evaluation episode.

# %%
order = np.argsort([r.learned_costs.mean() for r in runs])
rep = runs[int(order[len(order) // 2])]
fig = draw_rollout_pair(rep.initial[0], rep.learned[0], target,
                        labels=("optimal-control policy (Σs) in Σc", "learned policy in Σc"),
                        title=f"(a) Σc, run {rep.seed} (median learned cost)")
save_figure(fig, figures_dir, "fig06a_drift_sigma_c")

# %% [markdown]
# ## (b) Mean ± 1 std over all runs × executions

# %%
initial_eps = [e for r in runs for e in r.initial]
learned_eps = [e for r in runs for e in r.learned]
fig = draw_mean_std(initial_eps, learned_eps, target,
                    labels=("optimal-control policy (Σs) in Σc", f"learned policy in Σc ({kept} updates)"),
                    title=f"(b) Σc, {len(runs)} runs × {n_eval} executions")
save_figure(fig, figures_dir, "fig06b_drift_sigma_c")

# %% [markdown]
# ## The paper's three phases, and counter-steering
# `drift.studies.car_metrics`: a step counter-steers when the steering command is more than 5 % of
# full lock *against* the drift's turning direction (the sign of the target yaw rate). The three
# phases, per execution: the first clear steering command turns into the drift within 1 s; a
# counter-steer follows, at most 1 s in all and over before the last second; over the last second
# the steering's standard deviation is at most 0.1 (of full lock).

# %%
turn_sign = np.sign(target.r)
groups = {"optimal-control policy": initial_eps, "learned policy": learned_eps}
cs_summary = counter_steer_summary(groups, turn_sign)
save_table(cs_summary, figures_dir, "table_fig06_counter_steer", floatfmt=".3g")
phases = drift_phase_table(groups, turn_sign)
phase_summary = phases.groupby("group", sort=False)[["turn_in", "counter_steer", "constant", "all"]].mean()
save_table(phase_summary.reset_index(), figures_dir, "table_fig06_phases", floatfmt=".2f")
phase_summary

# %% [markdown]
# ## Is the model confidently wrong? Predicted against executed, per update
# For each update's policy: the cost the model predicted and the executions' mean; the predicted
# state distribution against the executed states — the share of executed states within the
# predicted mean ± 2 std, and the first time the executions' mean leaves that band
# (`docs/sigma-c.md`).

# %%
names = ("vx", "vy", "r", "vw")
diag = []
for r in computed:
    for k in range(1, r.n_updates + 1):
        X = np.array([e.x for e in r.evaluations[k]])            # (n_eval, H+1, D)
        M, S = r.pred_mean[k - 1], r.pred_std[k - 1]
        inside = np.abs(X - M) <= 2 * S + 1e-12
        out = np.flatnonzero(np.any(np.abs(X.mean(axis=0) - M)[:, :3] > 2 * S[:, :3] + 0.02, axis=1))
        D = len(names)
        ell = np.exp(r.log_hyp[k - 1][:D + 1])                    # length scales (inputs x outputs)
        snr = np.exp(r.log_hyp[k - 1][-2] - r.log_hyp[k - 1][-1])
        diag.append({"run": r.seed, "update": k, "predicted": r.predicted[k - 1],
                     "executed": r.curve[k].mean(), "states within ±2 std": inside[:, 1:, :3].mean(),
                     "executions leave the band at (s)": out[0] * 0.05 if out.size else np.nan,
                     "steering length scale, r output": ell[D, 2], "SNR of r": snr[2]})
diag = pd.DataFrame(diag)
save_table(diag, figures_dir, "table_fig06_prediction", floatfmt=".3g")
diag.groupby("update")[["predicted", "executed", "states within ±2 std"]].mean()

# %% [markdown]
# ## The claims, numerically

# %%
oc_means = np.array([r.initial_costs.mean() for r in runs])
learned_means = np.array([r.learned_costs.mean() for r in runs])
assert len(runs) == n_runs and np.isfinite(oc_means).all() and np.isfinite(learned_means).all(), \
    "a learning run without finite evaluated costs (a bug in the run or its stored result)"
diff = learned_means - oc_means
se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else np.nan
margin = (oc_means.mean() - learned_means.mean()) / se if se > 0 else np.nan
print(f"mean cost in Σc: optimal-control policy {oc_means.mean():.2f}, learned {learned_means.mean():.2f}; "
      f"difference {diff.mean():.2f} ± {se:.2f} (standard error over {len(runs)} runs)")
print(ledger.claim("fig06.learned_below_prior", "Fig 6", "the improvement the policy search algorithm "
                   "is able to make over the initial policy", margin, ">", 2.0,
                   kind="paper", what="(OC mean − learned mean) / standard error of the paired differences",
                   unit="SE", figure="fig06b_drift_sigma_c.png",
                   note=f"{len(runs)} runs × {n_eval} executions, the last policy (update {kept}), Σc; "
                        f"difference {diff.mean():.2f} ± {se:.2f}"))
# the convergence rule of every car study, and the rise of each run from its best update
print(convergence_claim(ledger, "fig06.converged", "Fig 6", computed, figure="fig06c_learning_curves.png"))
rises = [rise_from_best(r.curve) for r in computed]
worst = int(np.argmax([x for x, _ in rises]))
print(ledger.claim("fig06.no_rise_from_best", "Fig 6", "after several policy improvement steps are made",
                   max(x for x, _ in rises), "<=", 2.0, kind="model",
                   what="largest rise of a run from its best update to its last (SE of the paired "
                        "differences over its executions)", unit="SE",
                   figure="table_fig06_learning_curve.md",
                   note="per run (rise in SE, best update): " + ", ".join(
                       f"run {r.seed} {x:.1f} at {b}" for r, (x, b) in zip(computed, rises))
                        + f"; worst run {computed[worst].seed}"))
k_last = int(round(1.0 / 0.05))
last = np.array([e.x[-k_last:, :3].mean(axis=0) for e in learned_eps]).mean(axis=0)
for name, i, ref in (("vy", 1, target.vy), ("r", 2, target.r)):
    rel = abs(last[i] - ref) / abs(ref)
    # "constant forward, side, and turn rate velocities": the paper states no tolerance; 15 % of
    # the target (the drift equilibrium of Σs at R = 0.8 m), fixed when the claim was written
    print(ledger.claim(f"fig06.steady_{name}", "Fig 6", "control the vehicle to constant forward, "
                       "side, and turn rate velocities, resulting in a steady-state drifting motion",
                       rel, "<=", 0.15,
                       kind="paper", what=f"|mean {name} over the last second − target| / |target|",
                       figure="fig06b_drift_sigma_c.png",
                       note=f"mean {last[i]:.3f} against {ref:.3f}"))
phase_all = float(phases[phases.group == "learned policy"]["all"].mean())
for phase in ("turn_in", "counter_steer", "constant"):
    print(f"  {phase}: {phases[phases.group == 'learned policy'][phase].mean():.0%} of the learned executions")
print(ledger.claim("fig06.three_phases", "Fig 6", "turning into the drift, briefly counter steering, "
                   "and then settling on a near constant steering angle", phase_all, ">=", 0.8,
                   kind="paper", what="share of learned executions showing the three phases",
                   figure="table_fig06_phases.md",
                   note="per phase: " + ", ".join(
                       f"{p} {phases[phases.group == 'learned policy'][p].mean():.0%}"
                       for p in ("turn_in", "counter_steer", "constant"))))

# The numbers docs/sigma-c.md quotes (a generated snippet), from the values above
cs = counter_steer_table(groups, turn_sign)
lp, oc = cs[cs.group == "learned policy"], cs[cs.group == "optimal-control policy"]
ph = phases[phases.group == "learned policy"]
count = lambda share: "none" if share == 0 else ("every one" if share == 1 else f"{share:.0%}")
text = (f"The paper's three phases {'hold' if phase_all >= 0.8 else 'do not all appear'} "
        f"(`table_fig06_phases.md`, {phase_all:.0%} of the learned executions show all three): "
        f"{count(ph.turn_in.mean())} of the learned executions turn into the drift, "
        f"{count(ph.counter_steer.mean())} show the brief counter-steer between the turn-in and "
        f"the constant steering, and {int(ph.constant.sum())} of {len(ph)} settle on a "
        f"near-constant steering angle. {int((lp.seconds > 0).sum())} of {len(lp)} learned "
        f"executions counter-steer at some time (`table_fig06_counter_steer.md`; first at "
        f"{lp.first.median():.2f} s, median, in {lp.intervals.mean():.1f} intervals of "
        f"{lp.longest.mean():.2f} s at most, on average); the optimal-control policy "
        f"counter-steers in {int((oc.seconds > 0).sum())} of {len(oc)}"
        + (": Σs's own optimal solution enters the drift by steering into the turn alone."
           if (oc.seconds > 0).sum() == 0 else "."))
save_snippet(text, figures_dir, "sigma_c_fig06")
print(text)
