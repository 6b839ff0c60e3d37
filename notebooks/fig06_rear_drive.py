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
# # Fig 6 on a rear-driven car: does PILCO learn the counter-steered drift?
#
# **Paper claim (§V-B, Fig 6).** "The car is able to quickly initiate a drifting motion by turning
# into the drift, briefly counter steering, and then settling on a near constant steering angle."
# The DART car and Σs are 4WD, and their drift holds with the steering into the turn (the DART
# drift logs, `notebooks/counter_steer.py`; Σs's equilibria, `table_equilibria`); the classic
# counter-steered, open-loop unstable drift is a rear-driven car's. This notebook runs the Fig 6
# study on such a car: Σs and Σc with the library's `rear_drive` effect (the front wheels roll
# freely, `drift.vehicle.effects.RearDrive`), its drift target from its own equilibrium at R =
# `radius` with throttle `throttle` (the rear-drive drift branch of `table_equilibria`; at full
# throttle it has none at 0.8 m), the optimal control solved on its Σs, the RBF prior fitted to
# that solution and PILCO in its Σc with the car studies' learner (`CarStudyConfig`: the learned
# noise propagated, 10 L-BFGS iterations per update, 12 updates, 20 executions of every policy).
#
# **Recorded at the end** (the claims ledger; the thresholds and definitions are Fig 6's, fixed
# before these runs): the learned policy below the prior by more than 2 SE (paired over runs), at
# the last update; the curves converged by the car studies' rule; the three phases in at least
# 80 % of the learned executions (`drift.studies.car_metrics.drift_phases`). Also reported: does
# the RBF prior, replayed in Σs, do what the optimal-control solution does (`table_fig06_rear_prior`),
# and which way the learned policy steers once the drift holds. Simulation only.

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
throttle = 0.6
prior_episodes = 10
prior_fit = "refined"
jobs = 2
check_claims = True

# %%
import numpy as np
import pandas as pd

from drift.claims import Ledger, paired_difference
from drift.plotting import save_figure, save_snippet, save_table, use_style
from drift.studies import car_sim
from drift.studies.car_figures import DARK, draw_learning_curves, draw_mean_std, draw_rollout_pair
from drift.studies.car_metrics import (convergence_claim, counter_steer_summary, drift_phase_table,
                                       learning_curve_table)

use_style()
ledger = Ledger("fig06_rear_drive", figures_dir, full=check_claims)
cfg = car_sim.CarStudyConfig(task="drift", H=H, n_iter=n_iter, opt_iter=opt_iter,
                             max_points=max_points, n_basis=n_basis, n_eval=n_eval,
                             radius=radius, throttle=throttle, drive="rear", prior_fit=prior_fit)
target = car_sim.drift_target(cfg)
print(f"rear-drive Σs drift at R = {target.radius:.2f} m, throttle {target.throttle}: "
      f"vx = {target.vx:.3f} m/s, vy = {target.vy:.3f} m/s, r = {target.r:.3f} rad/s, "
      f"steering {target.steering:+.3f} (the yaw rate's sign {np.sign(target.r):+.0f}: "
      f"{'counter-steered' if np.sign(target.steering) != np.sign(target.r) else 'into the turn'})")
computed = car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress="rear-drive learning runs")

# %% [markdown]
# ## The prior before any learning
# The optimal-control solution's own cost, then the RBF prior executed in Σs, in Σc without its
# noise and in Σc: does the prior do what the solution does? This study's prior is the refined
# fit (`prior_fit`, `CarStudyConfig.prior_fit`): the paper's recipe (k-means centres, evidence
# length scales, least-squares targets), then every parameter of the network fitted by least
# squares to the solution's stationary tracking law along noisy roll-outs in Σs
# (`car_sim.prior_refine_samples`), because the paper's recipe alone does not reproduce the
# solution on this open-loop unstable drift (the next section's check).

# %%
prior_before = car_sim.prior_table(cfg, prior_episodes)
save_table(prior_before, figures_dir, "table_fig06_rear_prior", floatfmt=".3g")
prior_before

# %% [markdown]
# ## Which link breaks: the solution, its tracking law, or the network fitted to it
# The prior's network is fitted to the solution's commands and to the feedback of the
# time-varying LQR that tracks it (`car_sim.prior_fit_samples`). Executed as it is
# (`car_sim.tracking_table`, the same draws as the prior's rows), that tracking law shows whether
# the solution can be held in Σs and Σc by feedback at all; executed without its feedback on the
# front wheels' steering angle δ (the servo's state), it shows what a controller of PILCO's state
# (the paper's vx, vy, r, ω, which lacks δ) loses; executed stationary (the command and gain of
# the solution's step nearest to the car's state, whatever the time), it shows whether a policy
# of the state alone can hold the drift. Then the prior fitted by the paper's recipe alone
# (`prior_fit="paper"`), and the refined prior once more with δ added to the PILCO state
# (`CarStudyConfig.observe_steering`, a variant): does seeing δ let the network hold the drift
# in Σc?

# %%
from dataclasses import replace

four_wd = replace(cfg, drive="4wd", radius=car_sim.CarStudyConfig().radius,
                  throttle=car_sim.CarStudyConfig().throttle)          # the figures' car and target
tracking = pd.concat([car_sim.tracking_table(cfg, prior_episodes).assign(car="rear-drive"),
                      car_sim.tracking_table(four_wd, prior_episodes).assign(car="4WD (the figures')")],
                     ignore_index=True)
save_table(tracking, figures_dir, "table_fig06_rear_tracking", floatfmt=".3g")
LINK_WORLDS = {k: car_sim.PRIOR_WORLDS[k] for k in ("Σs", "Σc (process noise: the figures' Σc)")}
prior_paper = car_sim.prior_table(replace(cfg, prior_fit="paper"), prior_episodes, worlds=LINK_WORLDS)
save_table(prior_paper, figures_dir, "table_fig06_rear_prior_paper_fit", floatfmt=".3g")
# the refined prior's command noise, chosen on Σs alone: the largest whose prior reproduces the
# solution there (9 of 10 episodes solved, Fig 7's test)
refine_noise = pd.concat([car_sim.prior_table(cfg, prior_episodes, worlds={"Σs": None}, refine_noise=noise)
                          .iloc[1:].assign(command_noise=noise)
                          for noise in car_sim.PRIOR_REFINE_NOISE_CHOICES], ignore_index=True)
save_table(refine_noise, figures_dir, "table_fig06_rear_refine_noise", floatfmt=".3g")
chosen = max([n for n, s in zip(refine_noise.command_noise, refine_noise.solved)
              if s >= 0.9 * prior_episodes], default=None)
print(f"command noise by the rule: {chosen}; the study's: {car_sim.PRIOR_REFINE_COMMAND_NOISE}")
if check_claims:
    assert chosen == car_sim.PRIOR_REFINE_COMMAND_NOISE, "the refined prior's noise no longer follows its rule"
prior_steering = car_sim.prior_table(replace(cfg, observe_steering=True), prior_episodes,
                                     worlds=LINK_WORLDS)
save_table(prior_steering, figures_dir, "table_fig06_rear_prior_steering", floatfmt=".3g")
tracking

# %% [markdown]
# ## Learning curves, and the runs' policies

# %%
fig = draw_learning_curves({"rear-drive drift from the OC prior": (computed, DARK)}, kept=n_iter,
                           title="Fig 6 on a rear-driven Σc, drift task (simulation)",
                           ylabel="total cost of a 3 s episode (eq 7; 60 = worst)")
save_figure(fig, figures_dir, "fig06_rear_learning_curves")
curve = learning_curve_table(computed)
save_table(curve, figures_dir, "table_fig06_rear_learning_curve", floatfmt=".3g")
order = np.argsort([r.learned_costs.mean() for r in computed])
rep = computed[int(order[len(order) // 2])]
fig = draw_rollout_pair(rep.initial[0], rep.learned[0], target,
                        labels=("optimal-control policy (rear-drive Σs) in Σc", "learned policy in Σc"),
                        title=f"rear-driven Σc, run {rep.seed} (median learned cost)")
save_figure(fig, figures_dir, "fig06_rear_drift")
initial_eps = [e for r in computed for e in r.initial]
learned_eps = [e for r in computed for e in r.learned]
fig = draw_mean_std(initial_eps, learned_eps, target,
                    labels=("optimal-control policy in Σc", f"learned policy in Σc ({n_iter} updates)"),
                    title=f"rear-driven Σc, {len(computed)} runs × {n_eval} executions")
save_figure(fig, figures_dir, "fig06_rear_mean_std")
curve.groupby("update")[["executed mean", "predicted"]].mean()

# %% [markdown]
# ## The three phases, counter-steering, and the steering once the drift holds
# Fig 6's definitions (`drift.studies.car_metrics`), and the share of the last second's steps
# steering against the turn (beyond 5 % of full lock); first for the optimal-control solution
# itself, which the prior is fitted to.

# %%
turn_sign = np.sign(target.r)
# the solution itself first (collocated in Σs): the phases the prior is fitted to show
solution_ep = car_sim.ocp_episode(car_sim.ocp_solution(cfg), cfg)
groups = {"optimal-control solution (Σs)": [solution_ep], "optimal-control policy": initial_eps,
          "learned policy": learned_eps}
phases = drift_phase_table(groups, turn_sign)
phase_summary = phases.groupby("group", sort=False)[["turn_in", "counter_steer", "constant", "all"]].mean()
save_table(phase_summary.reset_index(), figures_dir, "table_fig06_rear_phases", floatfmt=".2f")
cs = counter_steer_summary(groups, turn_sign)
save_table(cs, figures_dir, "table_fig06_rear_counter_steer", floatfmt=".3g")
k_last = int(round(1.0 / 0.05))
late_counter = {g: float(np.mean([np.mean(-turn_sign * np.asarray(e.u)[-k_last:, 0] > 0.05) for e in eps]))
                for g, eps in groups.items()}
print("share of the last second's steps counter-steering:", {g: round(v, 3) for g, v in late_counter.items()})
phase_summary

# %% [markdown]
# ## A variant: the steering angle in PILCO's state
# The same runs with δ as a fifth PILCO state (`CarStudyConfig.observe_steering`), whose refined
# prior gives the feedback on δ that Σc's noise calls for (`table_fig06_rear_prior_steering`):
# does PILCO learn the counter-steered drift from a prior that nearly holds it? A variant of the
# paper's state, reported beside the claims, not in them.

# %%
steer_cfg = replace(cfg, observe_steering=True)
computed_steer = car_sim.learning_runs(range(n_runs), steer_cfg, "ocp", jobs=jobs,
                                       progress="rear-drive learning runs, δ observed")
curve_steer = learning_curve_table(computed_steer)
save_table(curve_steer, figures_dir, "table_fig06_rear_steering_learning_curve", floatfmt=".3g")
oc_steer = np.array([r.initial_costs.mean() for r in computed_steer])
learned_steer = np.array([r.learned_costs.mean() for r in computed_steer])
best_steer = np.array([r.curve.mean(axis=1).min() for r in computed_steer])
steer_eps = {"optimal-control policy, δ observed": [e for r in computed_steer for e in r.initial],
             "learned policy, δ observed": [e for r in computed_steer for e in r.learned]}
steer_phases = drift_phase_table(steer_eps, turn_sign)
steer_summary = steer_phases.groupby("group", sort=False)[["turn_in", "counter_steer", "constant", "all"]].mean()
steer_solved = {g: float(np.mean([e.cost[-10:].mean() < 0.118 for e in eps])) for g, eps in steer_eps.items()}
steer_summary["solved (final 0.5 s)"] = [steer_solved[g] for g in steer_summary.index]
save_table(steer_summary.reset_index(), figures_dir, "table_fig06_rear_steering_phases", floatfmt=".2f")
if len(computed_steer) > 1:
    gain_steer, gain_steer_se = paired_difference(oc_steer, learned_steer)
else:
    gain_steer, gain_steer_se = float(oc_steer.mean() - learned_steer.mean()), float("nan")
steer_summary

# %% [markdown]
# ## The claims, numerically

# %%
oc = np.array([r.initial_costs.mean() for r in computed])
learned = np.array([r.learned_costs.mean() for r in computed])
assert np.isfinite(oc).all() and np.isfinite(learned).all(), "a run without finite evaluated costs (a bug)"
if len(computed) > 1:
    gain, gain_se = paired_difference(oc, learned)
else:
    gain, gain_se = float(oc.mean() - learned.mean()), float("nan")
print(ledger.claim("fig06_rear.learned_below_prior", "Fig 6 (rear-driven Σc)",
                   "the improvement the policy search algorithm is able to make over the initial policy",
                   gain / gain_se if gain_se > 0 else float("nan"), ">", 2.0, kind="paper",
                   what="(OC mean − learned mean) / SE of the paired differences over runs", unit="SE",
                   figure="fig06_rear_mean_std.png",
                   note=f"{len(computed)} runs × {n_eval} executions, the last policy (update {n_iter}); "
                        f"OC {oc.mean():.2f}, learned {learned.mean():.2f}, difference {gain:.2f} ± {gain_se:.2f}"))
print(convergence_claim(ledger, "fig06_rear.converged", "Fig 6 (rear-driven Σc)", computed,
                        figure="fig06_rear_learning_curves.png"))
lp = phases[phases.group == "learned policy"]
sp = phases[phases.group == "optimal-control solution (Σs)"]
print(ledger.claim("fig06_rear.three_phases", "Fig 6 (rear-driven Σc)", "turning into the drift, briefly "
                   "counter steering, and then settling on a near constant steering angle",
                   float(lp["all"].mean()), ">=", 0.8, kind="paper",
                   what="share of learned executions showing the three phases (Fig 6's definitions)",
                   figure="table_fig06_rear_phases.md",
                   note="per phase: " + ", ".join(f"{p} {lp[p].mean():.0%}" for p in
                                                  ("turn_in", "counter_steer", "constant"))
                        + f"; last second counter-steering {late_counter['learned policy']:.0%} of the steps"
                        + "; the optimal-control solution itself: " + ", ".join(
                            f"{p} {'yes' if sp[p].iloc[0] else 'no'}" for p in ("turn_in", "counter_steer", "constant"))))

sigma_s_row = prior_before[prior_before.world == "Σs"].iloc[0]
ocp_row = prior_before[prior_before.world.str.startswith("optimal control")].iloc[0]
text = (f"On the rear-driven car (drift target at R = {target.radius:.2f} m, throttle {target.throttle:g}: "
        f"vx {target.vx:.2f} m/s, vy {target.vy:.2f} m/s, r {target.r:.2f} rad/s, the steady steering "
        f"{target.steering:+.2f} of full lock "
        f"{'against' if np.sign(target.steering) != np.sign(target.r) else 'into'} the turn), the "
        f"optimal-control solution costs {ocp_row['cost mean']:.1f} and its RBF prior replayed in Σs "
        f"{sigma_s_row['cost mean']:.1f} (`table_fig06_rear_prior.md`). After {n_iter} updates, "
        f"{len(computed)} runs: prior {oc.mean():.1f}, learned {learned.mean():.1f} (difference "
        f"{gain:.1f} ± {gain_se:.1f} SE); the three phases in {lp['all'].mean():.0%} of the learned "
        f"executions (turn-in {lp.turn_in.mean():.0%}, brief counter-steer {lp.counter_steer.mean():.0%}, "
        f"constant steering {lp.constant.mean():.0%}); in the last second "
        f"{late_counter['learned policy']:.0%} of the learned policy's steps counter-steer "
        f"(`table_fig06_rear_phases.md`, `table_fig06_rear_counter_steer.md`). With δ in the PILCO "
        f"state (a variant): prior {oc_steer.mean():.1f}, learned {learned_steer.mean():.1f} (difference "
        f"{gain_steer:.1f} ± {gain_steer_se:.1f} SE; each run's best update {best_steer.mean():.1f} on "
        f"average), the final 0.5 s solved in "
        f"{steer_solved['optimal-control policy, δ observed']:.0%} of the prior's executions and "
        f"{steer_solved['learned policy, δ observed']:.0%} of the learned policy's; the three phases in "
        f"{steer_summary.loc['learned policy, δ observed', 'all']:.0%} of the learned executions "
        f"(`table_fig06_rear_steering_learning_curve.md`, `table_fig06_rear_steering_phases.md`).")
save_snippet(text, figures_dir, "fig06_rear_drive")
print(text)

# %%
law = lambda name, world, car="rear-drive": tracking[(tracking.law == name) & (tracking.world == world)
                                                     & (tracking.car == car)].iloc[0]
SC = "Σc (process noise: the figures' Σc)"
row = lambda table, world: table[table.world == world].iloc[0]
full_s, full_c = law("tracking law", "Σs"), law("tracking law", SC)
no_d_s, no_d_c = (law("tracking law without the steering angle", w) for w in ("Σs", SC))
st_s, st_c = (law("stationary tracking law", w) for w in ("Σs", SC))
wd_s, wd_c = (law("tracking law without the steering angle", w, "4WD (the figures')") for w in ("Σs", SC))
prior_c = row(prior_before, SC)
paper_s, paper_c = row(prior_paper, "Σs"), row(prior_paper, SC)
steer_s, steer_c = row(prior_steering, "Σs"), row(prior_steering, SC)
held = lambda r: r["solved"] >= 0.9 * prior_episodes
if check_claims:    # the words below read these numbers: a change that falsifies them fails here
    assert all(held(r) for r in (full_s, full_c, st_s, st_c, wd_s, wd_c, sigma_s_row))
    assert no_d_c["solved"] <= 0.1 * prior_episodes and paper_s["solved"] <= 0.1 * prior_episodes
    assert prior_c["solved"] <= 0.5 * prior_episodes
solved = lambda a, b: f"{int(a['solved'])} and {int(b['solved'])} of {prior_episodes} episodes solved"
link = (f"The solution's tracking law holds the rear-drive drift: {full_s['cost mean']:.1f} in Σs and "
        f"{full_c['cost mean']:.1f} in Σc ({solved(full_s, full_c)}), against the solution's own "
        f"{ocp_row['cost mean']:.1f}. Without its feedback on the front wheels' steering angle δ (the "
        f"servo's state) it does not: {no_d_s['cost mean']:.1f} and {no_d_c['cost mean']:.1f} "
        f"({solved(no_d_s, no_d_c)}); on the 4WD car (the figures' drift, open-loop stable) the law "
        f"without that feedback still holds it: {wd_s['cost mean']:.1f} and {wd_c['cost mean']:.1f} "
        f"({solved(wd_s, wd_c)}). Made stationary (the command and gain of the solution's step nearest "
        f"to the car's state, whatever the time: what a policy of the state alone can be) the law still "
        f"holds it: {st_s['cost mean']:.1f} and {st_c['cost mean']:.1f} ({solved(st_s, st_c)}). The RBF "
        f"prior fitted by the paper's recipe alone (k-means centres, evidence length scales, "
        f"least-squares targets) costs {paper_s['cost mean']:.1f} in Σs and {paper_c['cost mean']:.1f} "
        f"in Σc ({solved(paper_s, paper_c)}): that fit, not the solution or its feedback, was the broken "
        f"link. With every parameter of the network then fitted by least squares to the stationary law "
        f"along noisy roll-outs in Σs (`CarStudyConfig.prior_fit = \"refined\"`, this study's prior) it "
        f"costs {sigma_s_row['cost mean']:.1f} in Σs, the solution's own, and {prior_c['cost mean']:.1f} "
        f"in Σc ({solved(sigma_s_row, prior_c)}): a function of PILCO's state without δ reproduces the "
        f"solution, but cannot give the feedback on δ that Σc's noise calls for; with δ added to the "
        f"PILCO state the refined prior costs {steer_s['cost mean']:.1f} and {steer_c['cost mean']:.1f} "
        f"({solved(steer_s, steer_c)}; `table_fig06_rear_tracking.md`, "
        f"`table_fig06_rear_prior_paper_fit.md`, `table_fig06_rear_prior_steering.md`).")
save_snippet(link, figures_dir, "fig06_rear_link")
print(link)
