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
# # Table (1-D domain over seeds) — do the Fig 4 claims hold beyond one seed?
#
# **Paper claims (§V-A, Fig 4)**, per seed: the $\Sigma_c$ policy starts with $u < 0$; forward
# transfer alone keeps $u < 0$ in $\Sigma_{rw}$; after reverse transfer the policy starts with
# $u > 0$; the final policy's $\Sigma_{rw}$ cost is below the forward-only policy's; Algorithm 1
# stops by the $\epsilon$ rule. Recorded in the claims ledger (`drift.claims`): all claims hold on
# at least 9 of the 10 seeds; Algorithm 1's median Σrw cost is below forward transfer's and below
# the restart baseline's.
# The table also reports the honest baseline — random restarts of the $\Sigma_{rw}$ policy
# optimization on the forward-transfer model, without reverse transfer — and the number of
# $\Sigma_{rw}$ episodes used. Configuration: as the Fig 4 notebook (`drift.studies.oned`), but
# with 30 $\Sigma_c$ instances at line 4 (§IV: several instances, keep the best) and up to 6
# outer iterations.
# $\Sigma_{rw}$ is the second 1-D simulator of the paper's §V-A. Runs are cached per seed under
# `data/cache/` and run two at a time; an interrupted run resumes with the seeds it lacks.

# %% tags=["parameters"]
figures_dir = "../figures"
seeds = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
H = 60
sim_iter = 2
real_iter = 3
replan_iter = 1
opt_iter = 20
n_sim_instances = 30
n_replan_instances = 4
max_outer = 6
knownness = "mean_input"
n_eval = 10
n_restarts = 5
jobs = 2
min_fraction = 0.9
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import time

import numpy as np
import pandas as pd

from drift.plotting import save_table
from drift.studies import oned

cfg = oned.make_config(H=H, sim_iter=sim_iter, real_iter=real_iter, replan_iter=replan_iter,
                       opt_iter=opt_iter, n_sim_instances=n_sim_instances,
                       n_replan_instances=n_replan_instances, max_outer=max_outer,
                       knownness=knownness)
t0 = time.perf_counter()
results = oned.run_seeds(seeds, cfg, jobs=jobs)
rows = [oned.summarize(r, cfg, s, n_eval=n_eval, n_restarts=n_restarts, jobs=jobs)
        for s, r in zip(seeds, results)]
print(f"{len(seeds)} seeds: {time.perf_counter() - t0:.0f} s")
table = pd.DataFrame(rows)
cols = ["seed", "sim_instances_negative", "sim_instances_at_best", "u0_sim", "u0_forward", "u0_first_replan", "u0_replanned", "u0_final", "cost_forward",
        "cost_final", "u0_restart_baseline", "cost_restart_baseline", "p_rw_mean_pi_c", "outer_iterations",
        "rw_episodes", "converged", "all_claims"]
save_table(table[cols], figures_dir, "table_1d_seeds", floatfmt=".3g")
table[cols]

# %%
summary = {
    "all claims": int(table["all_claims"].sum()),
    "Σc policy u0 < 0": int(table["claim_sim_negative"].sum()),
    "forward-only u0 < 0": int(table["claim_forward_negative"].sum()),
    "re-planned u0 > 0": int(table["claim_replanned_positive"].sum()),
    "final Σrw cost < forward-only": int(table["claim_final_cheaper"].sum()),
    "stopped by eps": int(table["claim_converged"].sum()),
    "restart baseline finds u0 > 0": int((table["u0_restart_baseline"] > 0).sum()),
    "first re-planning already u0 > 0": int((table["u0_first_replan"] > 0).sum()),
    "Σc instances (of %d) ending with u0 < 0, median" % n_sim_instances:
        float(table["sim_instances_negative"].median()),
}
print(f"out of {len(table)} seeds:", summary)
print("median Σrw cost: forward-only %.1f, Algorithm 1 %.1f, restart baseline %.1f" % (
    table["cost_forward"].median(), table["cost_final"].median(), table["cost_restart_baseline"].median()))

# %% [markdown]
# ## Reading the table
#
# The counts per claim and the median costs are printed above and recorded in the claims ledger
# below (`figures/REPRODUCTION.md`); the first re-planning does not always flip to u0 > 0
# (`u0_first_replan`): then the loop goes back to Σrw once or twice more before it does.
#
# **How many Σc instances were needed (§IV).** Each of the 30 instances is cheap; the best one's
# basin (Σc cost within 10 % of the best: the u0 < 0 optimum against the u0 > 0 one) is reached by
# `sim_instances_at_best` of the 30 (a column of the table). An earlier run of this table with 10 instances and at most 4 outer iterations held on 7 of 10
# seeds: on one seed none of the 10 instances reached the u0 < 0 optimum (all three u0 < 0
# instances ended at Σc cost 60), on one the loop had not settled after 4 re-plannings, and on one
# PILCO in Σrw moved the forward-transfer policy to a poor u0 = +0.42 and the re-planning then
# stopped by ε. With 30 instances and up to 6 outer iterations none of these occurred; the
# largest number of re-plannings used was 4.

# %% [markdown]
# ## The reverse-transfer logistic's B and x0 (the committed `make sweep` result)
# `make sweep` runs the Fig 4 notebook over B × x0 (one seed) and its table is committed in
# `data/sweeps/fig04_B_x0.csv`; drawn here from it: the first action u0 of the last re-planned
# policy (u0 > 0: the reverse transfer flipped the policy, as in Fig 4 e–f).

# %%
from drift.paths import DATA_DIR
from drift.tools.sweep import draw_heatmap

sweep = pd.read_csv(DATA_DIR / "sweeps" / "fig04_B_x0.csv")
save_table(sweep, figures_dir, "sweep_fig04_B_x0")
sweep_grid = {"B": sorted(sweep.B.unique().tolist()), "x0": sorted(sweep.x0.unique().tolist())}
draw_heatmap(sweep, sweep_grid, "u0_replanned", figures_dir, name="sweep_fig04_B_x0",
             label="re-planned u0 (> 0: flipped)",
             title=f"Fig 4 over the logistic's B and x0 (eq 4)\nu0 of the last re-planned policy; "
                   f"Table I: B = 400, x0 = 0.02;\nseed {', '.join(str(s) for s in sorted(sweep.seed.unique()))}")
sweep.pivot_table(index="B", columns="x0", values="u0_replanned")

# %% [markdown]
# ## The claims, recorded
# In the claims ledger (`figures/claims/table_1d_seeds.csv`), each verdict computed from the
# measured value and the threshold; `check_claims` is False for the smoke run (its rows are
# marked `smoke`).

# %%
from drift.claims import Ledger

assert np.isfinite(table["cost_final"]).all() and len(table) == len(seeds)
ledger = Ledger("table_1d_seeds", figures_dir, full=check_claims)
item, fig = "Fig 4 over 10 seeds", "table_1d_seeds.md"
ledger.claim("seeds.all_claims", item,
             "In (e) and (f), model data is passed back to Σc which uses data from Σrw where "
             "possible to find a policy involving positive u", int(table["all_claims"].sum()), ">=",
             min_fraction * len(seeds),
             kind="paper", what=f"seeds (of {len(seeds)}) on which every Fig 4 claim holds", figure=fig)
# "passed to Σrw" as an improvement: paired by seed (the same Σrw world and draws for both
# policies), it holds when the mean paired difference is more than 2 standard errors above zero
from drift.claims import paired_difference

for cid, base, words, against in (
        ("seeds.final_below_forward", "cost_forward",
         "This optimal policy (with respect to Σrw) is passed to Σrw", "forward transfer alone"),
        ("seeds.final_below_restarts", "cost_restart_baseline",
         "The reverse transfer framework provides a way ... to revisit the simulator and "
         "verify ... whether or not a better policy exists for the real world",
         "random restarts on the forward-transfer model, no reverse transfer")):
    gain, gain_se = paired_difference(table[base], table["cost_final"])
    extra = (f"; the restart baseline finds u0 > 0 on {int((table['u0_restart_baseline'] > 0).sum())} "
             f"of {len(seeds)} seeds" if base == "cost_restart_baseline" else "")
    ledger.claim(cid, item, words, gain / gain_se if gain_se > 0 else float("nan"), ">", 2.0,
                 kind="paper", unit="SE",
                 what=f"({against} − Algorithm 1's final policy) Σrw cost / SE of the paired differences over seeds",
                 note=f"paired difference {gain:.2f} ± {gain_se:.2f} (SE) over {len(seeds)} seeds, each an "
                      f"evaluated mean over {n_eval} Σrw episodes; medians {table['cost_final'].median():.2f} "
                      f"(Algorithm 1), {table[base].median():.2f}" + extra, figure=fig)
ledger.table()
