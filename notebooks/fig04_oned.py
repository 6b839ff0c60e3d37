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
# # Fig 4 — Algorithm 1 on the 1-D domain: forward transfer stays in the simulator's optimum, reverse transfer finds the real one
#
# **Paper claims (§V-A, Fig 4).** (a, b) PILCO in $\Sigma_c$ from a random policy converges to the
# simulator's optimum, which starts with $u < 0$. (c, d) The policy and the GP are passed to
# $\Sigma_{rw}$ (forward transfer: the $\Sigma_{rw}$ GP's prior mean is the $\Sigma_c$ GP); the
# gradient-based update improves the policy but "stays on the negative side of $u$". (e, f) The
# $\Sigma_{rw}$ data are passed back: $\Sigma_c$ re-plans with predictions mixed by $p_{(rw)}$
# (eqs 1–5) and "converges to a policy that favors positive $u$ first". (g, h) That policy goes back
# to $\Sigma_{rw}$, where it is "largely kept", and the algorithm terminates (line 8,
# $\|\pi_{new} - \pi\| < \epsilon$). Recorded at the end (the claims ledger, `drift.claims`):
# $u_0 < 0$ after (b) and after (d), $u_0 > 0$ after (f), the final policy's $\Sigma_{rw}$ cost
# below the forward-only policy's (both evaluated means over `n_eval` episodes), and termination
# by the $\epsilon$ rule.
#
# **Our reading of what the paper leaves open** (justified in the text below and measured in the
# sweep): $\Sigma_{*(rw)}$ in eq 5 is the real-world GP's *latent* variance (observation noise
# excluded) **at the mean of the state-action distribution** (`knownness="mean_input"`), the
# quantity §II defines for a test input $x_*$; and $\Sigma_{rw}$ gets one episode of $\pi_c$ plus
# `real_iter` PILCO iterations before re-planning. Re-planning, as §IV prescribes, runs several
# $\Sigma_c$ instances (one from $\pi_c$, the others from random policies) and keeps the best
# under the mixed model. $\Sigma_{rw}$ here is a second simulator, as in the paper's §V-A.

# %% tags=["parameters"]
figures_dir = "../figures"
summary_path = ""
seed = 0
H = 60
sim_iter = 2
real_iter = 3
replan_iter = 1
opt_iter = 20
n_sim_instances = 10
n_replan_instances = 4
eps = 0.05
Q = 1.5
B = 400.0
x0 = 0.02
knownness = "mean_input"
n_eval = 10
n_restarts = 5
jobs = 2
check_claims = True

# %%
import json
import time

import numpy as np

from drift.paths import atomic_write_text
from drift.plotting import save_figure, use_style
from drift.studies import oned
from drift.studies.oned_figures import draw_fig4

use_style()
cfg = oned.make_config(H=H, sim_iter=sim_iter, real_iter=real_iter, replan_iter=replan_iter,
                       opt_iter=opt_iter, n_sim_instances=n_sim_instances,
                       n_replan_instances=n_replan_instances, eps=eps, Q=Q, B=B, x0=x0,
                       knownness=knownness)
t0 = time.perf_counter()
result = oned.run_seed(seed, cfg, jobs=jobs)
summary = oned.summarize(result, cfg, seed, n_eval=n_eval, n_restarts=n_restarts,
                         jobs=jobs)
print(f"Algorithm 1 + evaluation: {time.perf_counter() - t0:.1f} s")
{k: (round(v, 3) if isinstance(v, float) else v) for k, v in summary.items()}

# %% [markdown]
# ## Fig 4 a–h
# Each panel: the GP's prediction of $\dot x$ (mean ± 2σ, latent) against $u$ at $x = 1.5$ m, the
# data it was trained on, and the true dynamics of the world (dashed). Panels e and f show the
# *mixed* prediction of the re-planning that first chose $u_0 > 0$ (numbered when an earlier
# re-planning kept $u_0 < 0$: then the loop went back to $\Sigma_{rw}$ once more and sent more data),
# with $p_{(rw)}(u)$ in the strip below each; (e) is the mixed model the re-planning starts from,
# (f) the one it ends with, the Σc episode of the re-planned policy marked; g and h the
# $\Sigma_{rw}$ visit after it. How many re-plannings were needed is `outer_iterations` /
# `u0_first_replan` in the summary above. Each panel states its policy's first action $u_0$
# (also the dotted line) and its cost: the mean total cost of evaluated episodes (Σc: the line-4
# score over 5 episodes; Σrw: `n_eval` episodes, the seeds of the summary, so (d) is
# `cost_forward`), or, in the re-planning panels e and f, where no episode is run, the cost the
# mixed model predicts.

# %%
numbers = oned.fig4_numbers(result, cfg, seed, n_eval=n_eval)
fig = draw_fig4(result, cfg, numbers)
save_figure(fig, figures_dir, "fig04_oned")
{k: (v[0] if v[0] is None else round(v[0], 3), v[1] if v[1] is None else round(v[1], 2), v[2])
 for k, v in numbers.items()}

# %% [markdown]
# ## What reverse transfer adds beyond random restarts in Σrw
# The obvious baseline needs no reverse transfer: restart the $\Sigma_{rw}$ policy optimization from
# random policies on the forward-transfer model of (d). Its GP's prior mean is the simulator,
# whose $u > 0$ dynamics are right in this domain ($a$ is the same in both worlds), so restarts can
# also find $u > 0$. The numbers of this seed are below; the seed table compares the two over ten
# seeds.

# %%
print({k: round(summary[k], 3) for k in ("u0_forward", "cost_forward", "u0_restart_baseline",
                                           "cost_restart_baseline", "u0_final", "cost_final")})
print("mean p_rw along pi_c's predicted trajectory after (d):", round(summary["p_rw_mean_pi_c"], 3))
if summary_path:
    atomic_write_text(summary_path, json.dumps({k: (float(v) if isinstance(v, (bool, np.bool_)) else v)
                                                for k, v in summary.items()}))

# %% [markdown]
# ## The claims, recorded
# In the claims ledger (`figures/claims/fig04_oned.csv`), each verdict computed from the measured
# value and the threshold. `check_claims` is False only for the smoke run of the test suite
# (and sweeps), whose tiny budget is not meant to learn anything: its rows are marked `smoke`.

# %%
from drift.claims import Ledger

assert np.isfinite(summary["cost_final"]) and np.isfinite(summary["cost_forward"])
ledger = Ledger("fig04_oned", figures_dir, full=check_claims)
fig, item = "fig04_oned.png", "Fig 4"
ledger.claim("fig04.u0_sim_negative", item,
             "quickly converges to the optimal policy ... the new data all in the negative u range",
             summary["u0_sim"], "<", 0.0, kind="paper", what="(b) first action u0 of the Σc policy", figure=fig)
ledger.claim("fig04.u0_forward_negative", item,
             "The real-world policy is improved, but is stuck in a local minimum based on the "
             "initialization", summary["u0_forward"], "<", 0.0,
             kind="paper", what="(d) u0 after forward transfer and PILCO in Σrw", figure=fig)
ledger.claim("fig04.u0_replanned_positive", item,
             "uses data from Σrw where possible to find a policy involving positive u",
             summary["u0_replanned"], ">", 0.0, kind="paper", what="u0 of the last re-planned policy", figure=fig)
# "passed to Σrw" as an improvement: the final policy against the forward-only policy (d), episode
# by episode on the same Σrw draws (those of the evaluated means), beyond 2 standard errors of the
# paired differences
from drift.claims import paired_difference

fwd_eps = oned.real_costs(result.stage(6, 0).run.policy, cfg.real.H, n_eval, seed + 1000)
fin_eps = oned.real_costs([s for s in result.stages if s.line == 6][-1].run.policy, cfg.real.H, n_eval, seed + 1000)
assert np.isclose(np.mean(fin_eps), summary["cost_final"]) and np.isclose(np.mean(fwd_eps), summary["cost_forward"])
gain, gain_se = paired_difference(fwd_eps, fin_eps)
ledger.claim("fig04.final_cheaper", item,
             "This optimal policy (with respect to Σrw) is passed to Σrw",
             gain / gain_se if gain_se > 0 else float("nan"), ">", 2.0, unit="SE",
             kind="paper", what="(d − h) Σrw cost, forward-only policy − final policy, / SE of the paired differences",
             note=f"paired difference {gain:.2f} ± {gain_se:.2f} (SE) over {n_eval} Σrw episodes; means "
                  f"{summary['cost_final']:.2f} (final), {summary['cost_forward']:.2f} (forward only)", figure=fig)
ledger.claim("fig04.stops_by_eps", item, "and the algorithm terminates", summary["converged"],
             "==", True, kind="paper", what="stopped by ‖π_new − π‖ < ε (line 8)",
             note=f"after {summary['outer_iterations']} re-plannings, {summary['rw_episodes']} Σrw episodes",
             figure=fig)
ledger.table()
