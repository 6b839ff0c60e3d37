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
# # Fig 7 — turning around: PILCO in Σc with and without the optimal-control prior
#
# **Paper claim (§V-B, Fig 7).** The car starts at 2 m/s forward and must turn around in minimum
# time, keeping 3 m/s in the opposite direction; steering and throttle are learned. "The problem is
# sufficiently complex with enough local minima that PILCO is unable to solve the problem without
# prior information": with random initial policy parameters, "in almost every case" PILCO fails,
# while with the optimal-control prior it solves it. Fig 7(b): 20 learning runs of each.
#
# **Our definitions.** The cost is eq 7's saturating form on the world-frame velocity, target
# $(-3, 0)$ m/s, width 1 m/s (`drift.domains.car.TurnTask`); the prior is the minimum-time
# turn-around of $\Sigma_s$ solved by collocation (`drift.ocp.tasks.turning_task`, heading reversed,
# 3 m/s forward, yaw rate 0 at the free final time) fitted by an RBF network. A run is **solved**
# when its learned policy's mean instantaneous cost over the last `final_window_s` seconds of the
# episode is below `solved_cost` (0.118 = the world-frame velocity within 0.5 m/s of the target).
# **Asserted at the end:** the prior solves at least `min_prior_solved` of the runs and random
# initialization at most `max_random_solved`: the reading of the paper, 18 and 5 of 20
# learning runs of each (compute: one run takes 2–4 minutes on this 2-core machine; the runs are
# cached in `data/results/`). All of this is in simulation ($\Sigma_c$).

# %% tags=["parameters"]
figures_dir = "../figures"
n_runs = 20
n_eval = 2
H = 60
n_iter = 3
opt_iter = 20
max_points = 200
n_basis = 30
final_window_s = 0.5
solved_cost = 0.118
min_prior_solved = 18
max_random_solved = 5
jobs = 2
check_claims = True

# %%
import time

import numpy as np
import pandas as pd

from drift.plotting import save_figure, save_table, use_style
from drift.studies import car_sim
from drift.studies.car_figures import draw_turning

use_style()
cfg = car_sim.CarStudyConfig(task="turn", H=H, n_iter=n_iter, opt_iter=opt_iter,
                             max_points=max_points, n_basis=n_basis, n_eval=n_eval)
solution = car_sim.ocp_solution(cfg)
print(f"optimal control on Σs: T = {solution.t_final:.3f} s, IPOPT {solution.status}, "
      f"{solution.solve_time_s:.1f} s")
t0 = time.perf_counter()
prior = car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress="Fig 7 prior")
random = car_sim.learning_runs(range(n_runs), cfg, "random", jobs=jobs, progress="Fig 7 random")
print(f"{2 * n_runs} learning runs (or their cached results): {time.perf_counter() - t0:.1f} s")

# %% [markdown]
# ## Solved or not, run by run

# %%
k = int(round(final_window_s / 0.05))


def final_cost_of(episodes):
    """Mean instantaneous cost over the last ``final_window_s`` of each episode, averaged."""
    return float(np.mean([ep.cost[-k:].mean() for ep in episodes]))


def final_cost(run):
    return final_cost_of(run.learned)


rows = [{"init": run.init, "run": run.seed, "total cost (learned)": run.learned_costs.mean(),
         "final-window cost": final_cost(run), "solved": final_cost(run) < solved_cost,
         "final vX (m/s)": np.mean([ep.x[-1, 4] for ep in run.learned])}
        for run in prior + random]
table = pd.DataFrame(rows)
save_table(table, figures_dir, "table_fig07_turning")
summary = table.groupby("init").agg(runs=("solved", "size"), solved=("solved", "sum"),
                                    median_total=("total cost (learned)", "median"))
summary

# %%
fig = draw_turning(prior, random, [final_cost(r) for r in prior], [final_cost(r) for r in random],
                   solved_cost)
save_figure(fig, figures_dir, "fig07_turning")

# %% [markdown]
# ## Before and after learning: does the prior itself solve the turn in Σc?
# The same "solved" test on the evaluation episodes of each run's *initial* policy (the RBF fit of
# the optimal-control solution, or the random policy) and of its learned policy, with the total
# cost before and after and the episode costs after each update (PILCO keeps the last update).

# %%
before_after = pd.DataFrame([{"init": run.init, "run": run.seed,
                              "solved before": final_cost_of(run.initial) < solved_cost,
                              "solved after": final_cost(run) < solved_cost,
                              "total before": run.initial_costs.mean(),
                              "total after": run.learned_costs.mean(),
                              "episode cost per update": " ".join(f"{c:.1f}" for c in run.costs)}
                             for run in prior + random])
save_table(before_after, figures_dir, "table_fig07_before_after")
better = before_after["total after"] < before_after["total before"]
ba = before_after.assign(improved=better).groupby("init").agg(
    runs=("run", "size"), solved_before=("solved before", "sum"),
    solved_after=("solved after", "sum"), improved=("improved", "sum"),
    median_total_before=("total before", "median"), median_total_after=("total after", "median"))
print(f"the optimal-control prior solves the turn in Σc before any PILCO update in "
      f"{int(ba.loc['ocp', 'solved_before'])}/{int(ba.loc['ocp', 'runs'])} runs, after "
      f"{n_iter} updates in {int(ba.loc['ocp', 'solved_after'])}")
ba

# %% [markdown]
# ## The claim, numerically

# %%
n_prior = int(table[table.init == "ocp"].solved.sum())
n_random = int(table[table.init == "random"].solved.sum())
print(f"solved: with the optimal-control prior {n_prior}/{n_runs}, "
      f"from random initialization {n_random}/{n_runs}")
if check_claims:
    assert n_prior >= min_prior_solved, f"prior solved only {n_prior}/{n_runs}"
    assert n_random <= max_random_solved, f"random initialization solved {n_random}/{n_runs}"
