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
# k-means, is applied to the stochastic $\Sigma_c$ and then improved by PILCO: "the car is able to
# quickly initiate a drifting motion by turning into the drift, briefly counter steering, and then
# settling on a near constant steering angle". Fig 6(b) shows the mean and one standard deviation
# of five learning runs, each policy executed five times. **Asserted at the end:** the learned
# policy's mean cost in $\Sigma_c$ is below the optimal-control policy's.
#
# Everything here is simulation: $\Sigma_s$ is `drift.vehicle.sigma_s()` (DART car single-track
# model with `motor_curve`, `rolling_resistance`, `combined_slip`), $\Sigma_c$ is
# `drift.vehicle.sigma_c()` ($\Sigma_s$ plus `servo_lag`, process noise and a per-episode
# parameter perturbation). The target is $\Sigma_s$'s drift equilibrium at $R = 0.8$ m with the
# throttle held at `throttle`; eq 7's width $\sigma$ is not given by the paper (we use 1).

# %% tags=["parameters"]
figures_dir = "../figures"
n_runs = 5
n_eval = 5
H = 60
n_iter = 5
opt_iter = 30
max_points = 300
n_basis = 30
radius = 0.8
throttle = 1.0
jobs = 2
check_claims = True

# %%
import time

import numpy as np
import pandas as pd

from drift.plotting import save_figure, save_table, use_style
from drift.studies import car_sim
from drift.studies.car_figures import draw_mean_std, draw_rollout_pair

use_style()
cfg = car_sim.CarStudyConfig(task="drift", H=H, n_iter=n_iter, opt_iter=opt_iter,
                             max_points=max_points, n_basis=n_basis, n_eval=n_eval,
                             radius=radius, throttle=throttle)
target = car_sim.drift_target(cfg)
print(f"target drift of Σs at R = {target.radius:.2f} m, throttle {target.throttle}: "
      f"vx = {target.vx:.3f} m/s, vy = {target.vy:.3f} m/s, r = {target.r:.3f} rad/s, "
      f"sideslip = {np.degrees(np.arctan2(target.vy, target.vx)):.1f} deg")
t0 = time.perf_counter()
runs = car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress="Fig 6 learning runs")
print(f"{n_runs} learning runs (or their cached results): {time.perf_counter() - t0:.1f} s")

# %% [markdown]
# ## Costs
# Total cost over the 3 s episode (eq 7 summed over the steps; 60 is the worst possible) of the
# optimal-control policy and of the learned policy, each executed `n_eval` times in Σc.

# %%
rows = []
for run in runs:
    rows.append({"run": run.seed, "OC policy mean": run.initial_costs.mean(),
                 "OC policy std": run.initial_costs.std(),
                 "learned mean": run.learned_costs.mean(), "learned std": run.learned_costs.std(),
                 "cost after each update": " ".join(f"{c:.1f}" for c in run.costs)})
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
                        labels=("optimal-control policy (Σs) in Σc", "learned policy in Σc"))
save_figure(fig, figures_dir, "fig06a_drift_sigma_c")

# %% [markdown]
# ## (b) Mean ± 1 std over all runs × executions

# %%
initial_eps = [e for r in runs for e in r.initial]
learned_eps = [e for r in runs for e in r.learned]
fig = draw_mean_std(initial_eps, learned_eps, target,
                    labels=("optimal-control policy (Σs) in Σc", "learned policy in Σc"))
save_figure(fig, figures_dir, "fig06b_drift_sigma_c")

# %% [markdown]
# ## Counter-steering, as the paper describes it
# The paper describes the learned policy in words: "turning into the drift, briefly counter
# steering, and then settling on a near constant steering angle". `drift.studies.car_metrics` measures it:
# a step counter-steers when the steering command is more than 5 % of full lock *against* the
# drift's turning direction (the sign of the target yaw rate). Per episode: counter-steering
# seconds, how many separate intervals (one interval is the paper's description, many one-step
# blips are chatter), the longest interval. This is reported, not asserted: it is the paper's
# description, not a number it gives.

# %%
from drift.studies.car_metrics import counter_steer_summary

cs_summary = counter_steer_summary({"optimal-control policy": initial_eps, "learned policy": learned_eps},
                                  np.sign(target.r))
save_table(cs_summary, figures_dir, "table_fig06_counter_steer", floatfmt=".3g")
for _, row in cs_summary.iterrows():
    print(f"{row['group']}: counter-steers in {row['episodes_with_counter_steer']}/{row['episodes']} "
          f"episodes, {row['counter_steer_s_mean']:.2f} s on average in "
          f"{row['intervals_mean']:.1f} intervals (longest {row['longest_interval_s_mean']:.2f} s)")
cs_summary

# %% [markdown]
# ## The claim, numerically

# %%
oc = np.mean([r.initial_costs.mean() for r in runs])
learned = np.mean([r.learned_costs.mean() for r in runs])
better = sum(r.learned_costs.mean() < r.initial_costs.mean() for r in runs)
print(f"mean cost in Σc: optimal-control policy {oc:.2f}, learned {learned:.2f}; "
      f"learned better in {better}/{len(runs)} runs")
if check_claims:
    assert learned < oc, f"learned policy ({learned:.2f}) not below the OC policy ({oc:.2f})"
