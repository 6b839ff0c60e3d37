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
# # Fig 3 — dynamics of the 1-D domain in the simulator and the "real world"
#
# **Paper claim (§V-A, eq 6, Fig 3).** $\dot x = -a u^2$ for $u \ge 0$ and $-b u^2$ for $u < 0$,
# $|u| \le 1$, $a = 3$; $b = 5$ in $\Sigma_c$ and $1.25$ in $\Sigma_{rw}$. "In the simulator, the
# optimal solution involves negative $u$ while in the real world the optimal solution uses positive
# $u$." Recorded below (the claims ledger, `drift.claims`): the fastest descent is at $u = -1$
# in $\Sigma_c$ and at $u = +1$ in
# $\Sigma_{rw}$, and the cost of the two bang-bang strategies (full action until $x \le 0$, then
# stop) ranks them the same way in each world. Here $\Sigma_{rw}$ is a second simulator, as in the
# paper's §V-A.

# %% tags=["parameters"]
figures_dir = "../figures"
horizon_s = 3.0
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import numpy as np
import matplotlib.pyplot as plt

from drift.domains import oned
from drift.plotting import REAL_COLOR, SIM_COLOR, save_figure, use_style

use_style()
sim, real = oned.sim_world(), oned.real_world()
u = np.linspace(-1, 1, 401)
fig, ax = plt.subplots(figsize=(4.2, 2.8))
ax.plot(u, oned.velocity(u, sim.a, sim.b), color=SIM_COLOR, lw=2.6, label=r"$\Sigma_c$ (b = 5)")
ax.plot(u, oned.velocity(u, real.a, real.b), color=REAL_COLOR, ls="--",
        label=r"$\Sigma_{rw}$ (b = 1.25)")
ax.set_xlabel("action u (dimensionless)")
ax.set_ylabel(r"$\dot x$ (state units / s)")
ax.legend(loc="lower center")
ax.text(0.5, -1.6, "u ≥ 0: both $-3u^2$ (a = 3),\nthe curves coincide", ha="center", va="center",
        fontsize=7)
ax.set_title("1-D domain dynamics (eq 6)")
save_figure(fig, figures_dir, "fig03_oned_dynamics")


# %%
H = int(round(horizon_s / sim.dt))
costs = {(w.name, s): oned.bang_bang_cost(w, s, H) for w in (sim, real) for s in (-1.0, 1.0)}
print({k: round(v, 2) for k, v in costs.items()})

# %% [markdown]
# ## The claims, recorded
# In the claims ledger (`figures/claims/fig03_oned_dynamics.csv`), each verdict computed from the
# measured value and the threshold.

# %%
from drift.claims import Ledger

assert all(np.isfinite(v) for v in costs.values())
ledger = Ledger("fig03_oned_dynamics", figures_dir, full=check_claims)
words = ("In the simulator, the optimal solution involves negative u while in the real world the "
         "optimal solution uses positive u")
fig = "fig03_oned_dynamics.png"
ledger.claim("fig03.sim_fastest_negative", "Fig 3", words,
             float(u[np.argmin(oned.velocity(u, sim.a, sim.b))]), "==", -1.0,
             kind="model", what="action of the fastest descent in Σc", figure=fig)
ledger.claim("fig03.real_fastest_positive", "Fig 3", words,
             float(u[np.argmin(oned.velocity(u, real.a, real.b))]), "==", 1.0,
             kind="model", what="action of the fastest descent in Σrw", figure=fig)
ledger.claim("fig03.sim_bang_bang_negative", "Fig 3", words, costs[("sim", -1.0)], "<",
             costs[("sim", 1.0)], kind="model", what="Σc cost of full action u = −1 (against u = +1)",
             note=f"bang-bang until x ≤ 0 over {horizon_s:g} s", figure=fig)
ledger.claim("fig03.real_bang_bang_positive", "Fig 3", words, costs[("real", 1.0)], "<",
             costs[("real", -1.0)], kind="model", what="Σrw cost of full action u = +1 (against u = −1)",
             note=f"bang-bang until x ≤ 0 over {horizon_s:g} s", figure=fig)
ledger.table()
