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
# prior information": with random initial policy parameters, "in almost every case" PILCO fails
# ("showing converged policy"), while with the optimal-control prior it solves it. Fig 7(b): 20
# learning runs of each.
#
# **Our definitions.** The cost is eq 7's saturating form on the world-frame velocity, target
# $(-3, 0)$ m/s, and on the forward speed, target $+3$ m/s, width 1 m/s
# (`drift.domains.car.TurnTask`: without the forward-speed term, reversing at 3 m/s costs as
# little as turning around, and random policies found that). The prior is the minimum-time
# turn-around of $\Sigma_s$ solved by collocation and then the steady straight run its final
# commands hold, over the whole episode (`drift.ocp`), fitted by an RBF network. A run is
# **solved** when its learned policy's *final-window cost* — the mean instantaneous cost over the
# last `final_window_s` seconds, averaged over the policy's `n_eval` executions — is below
# `solved_cost` (0.118: the three velocities within 0.5 m/s of the target). Σc is process noise
# alone (`docs/sigma-c.md`). **Recorded at the end** (the claims ledger): the prior solves at
# least `min_prior_solved` of the runs and random initialization at most `max_random_solved` —
# the reading of "in almost every case", 18 and 5 of 20 — both at the last of `n_iter` =
# 12 updates (the policy PILCO returns), and each group's curves converged by the rule of every
# car study (`drift.studies.car_metrics.convergence_update`: at least 3 flat updates at the end).
# The learner is the car studies' (`drift.studies.car_sim.CarStudyConfig`: the dynamics GP's
# learned noise propagated, 10 L-BFGS iterations per update), each policy executed `n_eval` = 20
# times. All of this is simulation.

# %% tags=["parameters"]
figures_dir = "../figures"
n_runs = 20
n_eval = 20
H = 60
n_iter = 12
opt_iter = 10
max_points = 200
n_basis = 30
perturbation_scale = 0.0
final_window_s = 0.5
solved_cost = 0.118
min_prior_solved = 18
max_random_solved = 5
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
from drift.studies.car_figures import PRIOR, RANDOM, draw_learning_curves, draw_turning
from drift.studies.car_metrics import convergence_claim

use_style()
ledger = Ledger("fig07_turning", figures_dir, full=check_claims)
cfg = car_sim.CarStudyConfig(task="turn", H=H, n_iter=n_iter, opt_iter=opt_iter,
                             max_points=max_points, n_basis=n_basis, n_eval=n_eval,
                             perturbation_scale=perturbation_scale)
solution = car_sim.ocp_solution(cfg)
print(f"optimal control on Σs: T = {solution.t_final:.3f} s, IPOPT {solution.status}, "
      f"{solution.solve_time_s:.1f} s")
t0 = time.perf_counter()
prior = car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress="Fig 7 prior")
random = car_sim.learning_runs(range(n_runs), cfg, "random", jobs=jobs, progress="Fig 7 random")
print(f"{2 * n_runs} learning runs (or their stored results): {time.perf_counter() - t0:.1f} s")

# %% [markdown]
# ## The prior before any learning
# The optimal-control solution's own cost, then the RBF prior executed `prior_episodes` times in
# Σs, in Σc without its noise (which must give Σs), in the figures' Σc, and with the per-episode
# perturbation of the sensitivity study.

# %%
prior_before = car_sim.prior_table(cfg, prior_episodes, solution=solution,
                                   final_window_s=final_window_s, solved_cost=solved_cost)
save_table(prior_before, figures_dir, "table_fig07_prior", floatfmt=".3g")
prior_before

# %% [markdown]
# ## Learning curves
# The evaluated cost of each update's policy (`n_eval` executions), mean ± 1 std over the runs, and
# the cost the model predicted for it.

# %%
fig = draw_learning_curves({"OC prior": (prior, PRIOR), "random init": (random, RANDOM)},
                           kept=n_iter, title="Fig 7: PILCO in Σc, turning around (simulation)",
                           ylabel="total cost of a 3 s episode (eq 7; 60 = worst)")
save_figure(fig, figures_dir, "fig07_learning_curves")
curve = pd.DataFrame([{"init": r.init, "run": r.seed, "update": k, "executed mean": r.curve[k].mean(),
                       "final-window cost": r.final_window_curve(final_window_s)[k].mean(),
                       "predicted": r.predicted[k - 1] if k else np.nan}
                      for r in prior + random for k in range(r.n_updates + 1)])
save_table(curve, figures_dir, "table_fig07_learning_curve")
curve.groupby(["init", "update"])[["executed mean", "final-window cost", "predicted"]].mean().unstack(0)

# %% [markdown]
# ## Solved or not, run by run

# %%
def final_cost(run):
    """The run's final-window cost: over its executions' mean (see the definitions above)."""
    return float(run.final_window_curve(final_window_s)[-1].mean())


rows = [{"init": run.init, "run": run.seed, "total cost (learned)": run.learned_costs.mean(),
         "final-window cost": final_cost(run), "solved": final_cost(run) < solved_cost,
         "solved before learning": run.final_window_curve(final_window_s)[0].mean() < solved_cost,
         "final vx (m/s)": np.mean([ep.x[-1, 0] for ep in run.learned]),
         "final vX (m/s)": np.mean([ep.x[-1, 4] for ep in run.learned]),
         "best update (diagnostic)": run.best_update}
        for run in prior + random]
table = pd.DataFrame(rows)
save_table(table, figures_dir, "table_fig07_turning")
summary = table.groupby("init").agg(runs=("solved", "size"), solved=("solved", "sum"),
                                    solved_before=("solved before learning", "sum"),
                                    median_total=("total cost (learned)", "median"))
summary

# %%
fig = draw_turning(prior, random, [final_cost(r) for r in prior], [final_cost(r) for r in random],
                   solved_cost, final_window_s)
save_figure(fig, figures_dir, "fig07_turning")

# %% [markdown]
# ## The claims, numerically

# %%
assert (table.init == "ocp").sum() == n_runs and (table.init == "random").sum() == n_runs, \
    "the table must hold one row per learning run of each initialization"
n_prior = int(table[table.init == "ocp"].solved.sum())
n_random = int(table[table.init == "random"].solved.sum())
print(f"solved after {n_iter} updates: with the optimal-control prior {n_prior}/{n_runs}, "
      f"from random initialization {n_random}/{n_runs}")
print(ledger.claim("fig07.prior_solves", "Fig 7", "This figure highlights the need for the optimal control prior for complicated domains",
                   n_prior, ">=", min_prior_solved, kind="paper", what=f"runs of {n_runs} solved with the prior",
                   figure="fig07_turning.png",
                   note=f"{n_eval} executions per policy, {n_iter} updates, Σc process noise"))
print(ledger.claim("fig07.random_fails", "Fig 7", "without prior information, PILCO was rarely able "
                   "to solve the problem", n_random, "<=", max_random_solved,
                   kind="paper", what=f"runs of {n_runs} solved from random initialization",
                   figure="fig07_turning.png",
                   note=f"{n_eval} executions per policy, {n_iter} updates, Σc process noise"))
for init, group in (("prior", prior), ("random", random)):
    print(convergence_claim(ledger, f"fig07.converged_{init}", "Fig 7", group, label=f"{init} runs",
                            quote="showing converged policy", figure="fig07_learning_curves.png"))

# The numbers docs/sigma-c.md quotes (a generated snippet), from the values above
solved_random = set(table[(table.init == "random") & table.solved].run)
first_solved = (curve[(curve.init == "random") & (curve["final-window cost"] < solved_cost)
                      & curve.run.isin(solved_random)].groupby("run")["update"].min())
median_prior = float(table[table.init == "ocp"]["total cost (learned)"].median())
median_random = float(table[table.init == "random"]["total cost (learned)"].median())
noisy = prior_before[prior_before.world.str.startswith("Σc (process noise")].iloc[0]
text = (f"After {n_iter} updates the prior solves the turn in {n_prior} of {n_runs} runs. Random initializations solve it "
        f"in {n_random} of {n_runs}"
        + (", more often than \"almost every case\" allows" if n_random > max_random_solved
           else ", within what \"almost every case\" allows")
        + (f", first at update {int(first_solved.min())}–{int(first_solved.max())} (of {n_iter})"
           if len(first_solved) else "")
        + f", at a median total cost of {median_random:.1f} against the prior's {median_prior:.1f} "
        f"(`table_fig07_turning.md`, `table_fig07_learning_curve.md`). Before learning, the process "
        f"noise alone makes the turn prior fail in {int(noisy.episodes - noisy.solved)} of "
        f"{int(noisy.episodes)} episodes (`table_fig07_prior.md`).")
save_snippet(text, figures_dir, "sigma_c_fig07")
print(text)
