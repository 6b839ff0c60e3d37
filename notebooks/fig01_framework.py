# ---
# jupyter:
#   drift:
#     after:
#     - fig08_alg1_car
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
# # Fig 1 — the framework: Σs → Σc → Σrw, forward and reverse transfer
#
# **Paper (§I, §IV, Fig 1).** "As summarized in Figure 1, we introduce a new framework for
# efficiently learning useful policies on real robots": an optimal-control policy of the simple
# model $\Sigma_s$ initializes PILCO in the complex simulator $\Sigma_c$; its policy and learned
# dynamics go to the real world $\Sigma_{rw}$ (forward transfer), and $\Sigma_{rw}$ data come
# back to re-plan in $\Sigma_c$ (reverse transfer, eqs 1–5), until re-planning no longer changes
# the policy (Algorithm 1). Here each box names the modules that implement it; $\Sigma_{rw}$ is
# a simulator calibrated to real logs (no car is attached).
#
# **The numbers on the figure come from a table**: every run of Algorithm 1 on the car, the rows
# of `figures/table_fig08_costs` that `fig08_alg1_car.py` writes (this notebook's header names
# that notebook under `drift: after:`, so the runner runs it first when both run). A drawing, no
# claim: checked at the end, every box's text fits inside its box.

# %% tags=["parameters"]
figures_dir = "../figures"
table_dir = ""                # where table_fig08_costs.csv is; "": figures_dir

# %%
from pathlib import Path

import pandas as pd

from drift.plotting import save_figure, use_style
from drift.realworld import resolve_calibration
from drift.studies.framework import draw_framework, overflowing

use_style()
calibration, described = resolve_calibration("default")
print(described)
costs = pd.read_csv(Path(table_dir or figures_dir) / "table_fig08_costs.csv")
fig, boxes = draw_framework(costs, rw_world="simulator calibrated to real logs" if calibration
                            else "uncalibrated simulator")
save_figure(fig, figures_dir, "fig01_framework")
costs

# %% [markdown]
# ## Checked: the text of every box fits inside it

# %%
outside = overflowing(fig, boxes)
assert not outside, f"text runs past its box: {outside}"
