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
# # Fig 2 and Table I — the generalized logistic that decides how much real-world data to use
#
# **Paper claim (§IV, eq 4–5, Table I).** The mixing probability is
# $p_{(rw)} = f\left(\|\Sigma_{*(rw)}\|_F / \|\sigma_n^2\|\right)$ with
# $f(x) = \left(1 + Q e^{B(x-x_0)}\right)^{-1/Q}$ and $Q = 1.5$, $B = 400$, $x_0 = 0.02$:
# "the real-world data are only used if there is very little uncertainty about the true function".
# Recorded below (the claims ledger, `drift.claims`): $f$ falls from $\approx 1$ to $\approx 0$
# around $x_0$, is monotone, and is above 0.9 only for covariance ratios below about 0.015 (the
# real-world GP's latent variance must be under ~1.5 % of its noise variance).
#
# The function and its derivative are `drift.mm.transfer.generalized_logistic`.

# %% tags=["parameters"]
figures_dir = "../figures"
Q = 1.5
B = 400.0
x0 = 0.02
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt

from drift.mm.transfer import generalized_logistic
from drift.plotting import save_figure, save_table, use_style

use_style()
ratio = np.linspace(0.0, 0.06, 601)
p, dp = generalized_logistic(ratio, Q, B, x0)

fig, ax = plt.subplots(figsize=(4.2, 2.8))
ax.plot(ratio, p, color="k")
ax.axvline(x0, color="0.5", ls=":", lw=1)
ax.set_xlabel(r"covariance ratio $\|\Sigma_{*(rw)}\|_F\,/\,\|\sigma_n^2\|$")
ax.set_ylabel(r"$p_{(rw)}$")
ax.set_title(f"Generalized logistic, Q = {Q:g}, B = {B:g}, x0 = {x0:g}")
save_figure(fig, figures_dir, "fig02_logistic")

table = pd.DataFrame({"parameter": ["Q", "B", "x0"], "value": [Q, B, x0],
                      "meaning": ["shape (asymmetry) of the logistic", "steepness",
                                  "covariance ratio at the transition"]})
save_table(table, figures_dir, "table1_logistic")
table

# %% [markdown]
# ## The claims, recorded
# Each claim goes to the claims ledger (`figures/claims/fig02_logistic.csv`), its verdict computed
# from the measured value and the threshold. The thresholds are read off the paper's Fig 2 for its
# Table I values, so with other values the rows are marked as not the paper's setting (`smoke`).

# %%
from drift.claims import Ledger

xs = [0.0, 0.01, 0.015, 0.02, 0.03, 0.05]
p_at = dict(zip(xs, generalized_logistic(np.array(xs), Q, B, x0)[0]))
print({k: round(float(v), 3) for k, v in p_at.items()})
assert np.all(np.isfinite(p)) and np.all(np.isfinite(dp))
ledger = Ledger("fig02_logistic", figures_dir, full=check_claims and (Q, B, x0) == (1.5, 400.0, 0.02))
words = "the real-world data are only used if there is very little uncertainty about the true function"
item, fig = "Fig 2, Table I", "fig02_logistic.png"
ledger.claim("fig02.monotone", item, words, float(np.max(np.diff(p))), "<=", 0.0,
             kind="model", what="largest increase of f between neighbouring grid points", figure=fig)
ledger.claim("fig02.slope_nonpositive", item, words, float(np.max(dp)), "<=", 0.0,
             kind="model", what="largest derivative f'(x) on the grid", figure=fig)
ledger.claim("fig02.p_at_0", item, words, float(p_at[0.0]), ">", 0.99, kind="model", what="f(0)", figure=fig)
ledger.claim("fig02.p_at_0_01", item, words, float(p_at[0.01]), ">", 0.9, kind="model", what="f(0.01)", figure=fig)
ledger.claim("fig02.p_at_x0", item, words, float(p_at[0.02]), "between", (0.4, 0.7),
             kind="model", what="f(x0 = 0.02)", figure=fig)
ledger.claim("fig02.p_at_0_03", item, words, float(p_at[0.03]), "<", 0.1, kind="model", what="f(0.03)", figure=fig)
ledger.claim("fig02.p_at_0_05", item, words, float(p_at[0.05]), "<", 1e-3, kind="model", what="f(0.05)", figure=fig)
ledger.claim("fig02.trusted_ratio", item, words, float(ratio[p > 0.9].max()), "<", 0.016,
             kind="model", what="largest covariance ratio with f > 0.9", figure=fig)
ledger.table()
