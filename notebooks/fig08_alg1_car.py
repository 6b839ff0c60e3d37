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
# # Figs 8, 9 and the sample-efficiency table — Algorithm 1 on the car, with Σrw standing in for the real car
#
# **Σrw is a simulator, not the real car.** No car is attached to this project. Σrw
# (`drift.simcar.sigma_rw`) is a vehicle simulator with physical effects Σc lacks (`latency`,
# `load_transfer`, `friction_change`, `motor_deadband`), calibrated to the real DART logs when
# `data/calibration/sigma_rw.json` exists (else an uncalibrated placeholder — the notebook prints
# which). It is driven through the live-car protocol and its raw logs go through the lab's adapter,
# exactly as the real car's would. **No number here is a real-car result.**
#
# **Paper claims (§V-B).** Fig 8: the $\Sigma_c$ policy first applied to the real car is improved by
# Algorithm 1 (mean ± std of 3 learning runs, 5 executions each); "the real car requires more counter
# steering than the simulated car". Fig 9: from rest the car "quickly enters a controlled drifting
# motion with a 0.8 m radius". The paper's point is sample efficiency. (Fig 1, annotated with
# every run here, is drawn by `fig01_framework.py` from `table_fig08_costs`.)
# **Recorded at the end** (the claims ledger, `drift.claims`; thresholds fixed before the numbers
# were read): the final policy is cheaper than the Σc policy on Σrw, paired by execution, beyond 2
# standard errors, over all runs and in every run; Algorithm 1's final policy is cheaper than
# forward transfer alone's and PILCO from scratch's policies after as many Σrw episodes (paired,
# beyond 2 SE); no final-policy evaluation episode leaves the arena; in the paper's 0.7–1.5 s
# window the learned policy counter-steers longer than the Σc policy by more than one control step
# beyond 2 standard errors; the Fig 9 episode, from the run of median final cost, drives to the
# end and its radius is within 20 % of the target; every random-action episode runs into a wall,
# no run of PILCO from scratch reaches, within its Σrw budget, the cost the Σc policy has on Σrw
# before any Σrw learning (the same seed's), and none holds the drift. Σc is process noise alone;
# every PILCO line is the car studies' learner (the dynamics GP's learned noise propagated, 10
# L-BFGS iterations per update; `docs/sigma-c.md`); every policy is executed `n_eval` = 20 times
# on Σrw for the verdicts (the same draws for every policy of a seed), `seeds` = 5 runs.
#
# **Line 4 as §IV prescribes:** `n_sim_instances` PILCO runs in Σc, all from the optimal-control
# prior, each with its own seed (its own Σc parameter draws, exploration episode and optimizer
# path); the one whose policy has the lowest mean cost over fresh Σc episodes is tried on Σrw. The
# forward-transfer-only baseline shares line 4 and the first Σrw episode with Algorithm 1 (same
# seed stream), so the two differ only in what follows: re-planning in Σc with mixed predictions,
# or more PILCO iterations on Σrw.

# %% tags=["parameters"]
figures_dir = "../figures"
seeds = [0, 1, 2, 3, 4]
H = 60
sim_iter = 3
real_iter = 2
replan_iter = 1
opt_iter = 10
max_points = 250
n_basis = 30
n_sim_instances = 3
n_replan_instances = 2
max_outer = 2
forward_iter = 5
scratch_iter = 5
n_eval = 20
radius_tolerance = 0.2   # Fig 9's "a 0.8 m radius" and §V-B's "approximately 0.8 m": within 20 %
calibration = "default"
write_dataset = True
jobs = 2
check_claims = True
x0_variant = 0.5          # the variant below: Table I's x0 moved to where the car's ratios are

# %%
import time

import numpy as np
import pandas as pd

from drift.paths import DATA_DIR
from drift.plotting import save_snippet, save_figure, save_table, use_style
from drift.realworld import resolve_calibration
from drift.studies import car_rw
from drift.claims import Ledger
from drift.studies.car_figures import (DARK, draw_rollout_pair, draw_rw_curves,
                                       draw_snapshots)

use_style()
ledger = Ledger("fig08_alg1_car", figures_dir, full=check_claims)
calibration, described = resolve_calibration(calibration)
print(described)
rw_label = "Σrw (simulator calibrated to real logs)" if calibration else "Σrw (uncalibrated simulator)"
cfg = car_rw.RealWorldConfig(H=H, sim_iter=sim_iter, real_iter=real_iter, replan_iter=replan_iter,
                             opt_iter=opt_iter, max_points=max_points, n_basis=n_basis,
                             n_sim_instances=n_sim_instances, n_replan_instances=n_replan_instances,
                             max_outer=max_outer, forward_iter=forward_iter, scratch_iter=scratch_iter,
                             n_eval=n_eval, calibration=calibration)
t0 = time.perf_counter()
alg1 = car_rw.runs("algorithm1", seeds, cfg, jobs=jobs, progress="Algorithm 1")
forward = car_rw.runs("forward only", seeds, cfg, jobs=jobs, progress="forward transfer only")
scratch = car_rw.runs("PILCO from scratch", seeds, cfg, jobs=jobs, progress="PILCO from scratch")
print(f"{3 * len(seeds)} runs (or their cached results): {time.perf_counter() - t0:.1f} s")
target = car_rw.sigma_c_world(cfg.car_config()).task.target

# %% [markdown]
# ## Fig 8 — the Σc policy on Σrw and the policy Algorithm 1 ends with

# %%
costs = pd.DataFrame([{"run": r.seed, "Σc policy on Σrw": np.mean([e.total_cost for e in r.sim_eval]),
                       "final policy on Σrw": np.mean([e.total_cost for e in r.final_eval]),
                       "Σrw episodes": len(r.episodes), "Σrw seconds": r.seconds.sum(),
                       "re-plannings": r.info["replans"], "stopped by ε": r.info["converged"],
                       "line-4 Σc scores (best kept)": ", ".join(f"{v:.1f}" for v in r.info["line4_scores"])}
                      for r in alg1])
save_table(costs, figures_dir, "table_fig08_costs")
costs

# %% [markdown]
# ## The re-planning, run by run
# Each re-planning (line 7): the mixed model's predicted cost of every instance (instance 0
# starts from π_c, the others from random policies; the lowest wins), the winner, the policy step
# ‖π_new − π_c‖ against the stop threshold ε, and the Σrw cost of the policy before the
# re-planning and after the run (the learning curve's first and last policies).

# %%
replan_rows = []
for r in alg1:
    for i, (scores, step) in enumerate(zip(r.info["mixed_scores"], r.info["policy_steps"])):
        replan_rows.append({"run": r.seed, "re-planning": i + 1,
                            "mixed-model scores (instance 0 from π_c)": ", ".join(f"{v:.1f}" for v in scores),
                            "winner": int(np.argmin(scores)), "step ‖π_new − π_c‖": step, "ε": r.info["eps"],
                            "stopped": step < r.info["eps"],
                            "Σrw cost, first policy": r.curve[0].mean(), "Σrw cost, last policy": r.curve[-1].mean()})
replans = pd.DataFrame(replan_rows)
save_table(replans, figures_dir, "table_fig08_replanning", floatfmt=".3g")
replans

# %% [markdown]
# ## Why the re-planning returns what it returns
# Each run recomputed (`drift.studies.car_replan.replan_diagnosis`, stored; the same run bit for
# bit) and every candidate of every re-planning predicted three ways — by the mixed model it was
# scored with (eqs 1–5), by the real-world GP alone (forward transfer: the Σc GP as its prior
# mean) and by its own Σc GP alone — and executed `n_eval` times on Σrw (the curve's common
# draws); `p_rw` is the mixing probability along its mixed prediction (mean and highest over the
# steps: how much of the prediction the real-world GP makes where the candidate drives). Per
# re-planning: whether the winner is the candidate Σrw rates best, and its Σrw cost against the
# start policy π_c's.

# %%
from drift.studies import car_replan

diag_rows = []
for r in alg1:
    dg = car_replan.replan_diagnosis(r.seed, cfg)
    assert dg.policies_match, f"run {r.seed}: the recomputed run is not the stored one"
    for i in range(dg.mixed.shape[0]):
        ok = np.isfinite(dg.mixed[i])
        best_rw = int(np.nanargmin(dg.executed[i]))
        for c in np.flatnonzero(ok):
            diag_rows.append({"run": r.seed, "re-planning": i + 1, "candidate": int(c),
                              "winner": bool(c == dg.winner[i]), "Σrw-best": bool(c == best_rw),
                              "mixed prediction": dg.mixed[i, c], "real-world GP prediction": dg.forward[i, c],
                              "Σc GP prediction": dg.sim[i, c], "Σrw executed": dg.executed[i, c],
                              "Σrw SE": dg.executed_se[i, c], "p_rw mean": dg.p_mean[i, c],
                              "p_rw max": dg.p_max[i, c], "ratio mean": dg.ratio_mean[i, c],
                              "ratio min": dg.ratio_min[i, c], "π_c on Σrw": dg.start_executed[i],
                              "step": dg.step[i], "ε": dg.eps})
replan_diag = pd.DataFrame(diag_rows)
save_table(replan_diag, figures_dir, "table_fig08_replan_diagnosis", floatfmt=".3g")
if len(replan_diag):
    rd = replan_diag
    err = {k: (rd[k] - rd["Σrw executed"]).median() for k in
           ("mixed prediction", "real-world GP prediction", "Σc GP prediction")}
    w = rd[rd["winner"]]
    per = rd.groupby(["run", "re-planning"])
    n_plan = per.ngroups
    multi = per.filter(lambda g: len(g) > 1)
    n_multi = multi.groupby(["run", "re-planning"]).ngroups
    right = int(w["Σrw-best"].sum()) if n_multi else 0
    worse = w[(w["Σrw executed"] - w["π_c on Σrw"]) > 2 * w["Σrw SE"]]
    text = (f"{n_plan} re-plannings of {rd['run'].nunique()} runs, {len(rd)} candidates: the "
            f"candidates' costs are predicted {err['mixed prediction']:+.2f} from their Σrw "
            f"executions by the mixed model they are scored with (median), "
            f"{err['real-world GP prediction']:+.2f} by the real-world GP alone and "
            f"{err['Σc GP prediction']:+.2f} by their Σc GP alone; along the mixed predictions "
            f"p_rw is {rd['p_rw mean'].median():.2g} on average over the steps (median over "
            f"candidates) and at most {rd['p_rw max'].max():.2g}, so the mixed prediction is "
            f"{'almost entirely the Σc GP' if rd['p_rw max'].max() < 0.1 else 'partly the real-world GP'}: "
            f"the covariance ratio of eq 5 is {rd['ratio mean'].median():.2g} on average (median) "
            f"and {rd['ratio min'].min():.2g} at its lowest, against Table I's x0 = {cfg.x0:g} where "
            f"p_rw is about a half. "
            f"Where there was a choice ({n_multi} re-plannings), the winner was the candidate Σrw "
            f"rates best in {right}; in {len(worse)} of {n_plan} re-plannings the winner costs more "
            f"on Σrw than the π_c it started from by more than 2 SE "
            f"(`table_fig08_replan_diagnosis.md`).")
    save_snippet(text, figures_dir, "car_replan_diagnosis")
    print(text)
replan_diag

# %% [markdown]
# ## A variant, not the figures': the mixing where the car's covariance ratios are
# Table I's x0 = 0.02 is where p_rw is about a half; on the car the covariance ratio of eq 5
# along the re-planning candidates' predictions stays well above it (the table above), so the
# reverse transfer never acts. The variant moves x0 to `x0_variant` (chosen from the table above:
# about the median ratio), everything else Algorithm 1 as above, the same seeds, so that p_rw is
# about a half where the ratio usually is. Per run, on the curve's common Σrw draws: the final
# policy's cost with the variant against Algorithm 1 with Table I and against forward transfer
# alone (paired per execution, then over runs). The paper's claims above stay on Table I.

# %%
from dataclasses import replace as _replace

variant = car_rw.runs("algorithm1", seeds, _replace(cfg, x0=x0_variant), jobs=jobs,
                      progress=f"Algorithm 1, x0 = {x0_variant:g}")
var_rows = []
for r, v, f in zip(alg1, variant, forward):
    var_rows.append({"run": r.seed, "Σc policy": r.curve[0].mean(),
                     "Algorithm 1 (Table I)": r.curve[-1].mean(),
                     f"Algorithm 1 (x0 = {x0_variant:g})": v.curve[-1].mean(),
                     "forward transfer only": f.curve[-1].mean(),
                     "re-plannings (Table I, variant)": f"{r.info['replans']}, {v.info['replans']}",
                     "Σrw seconds (Table I, variant)": f"{r.seconds.sum():.0f}, {v.seconds.sum():.0f}",
                     "Σrw seconds, forward": f.seconds.sum()})
variant_table = pd.DataFrame(var_rows)
save_table(variant_table, figures_dir, "table_fig08_mixing_variant", floatfmt=".3g")


def over_runs(a, b):
    """Mean over runs of the per-run paired difference a − b (each a mean over the common
    executions) and its SE over runs."""
    d = np.array([x.curve[-1].mean() - y.curve[-1].mean() for x, y in zip(a, b)])
    return d.mean(), (d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan)


d_tab, se_tab = over_runs(alg1, variant)
d_fwd, se_fwd = over_runs(forward, variant)
text = (f"With x0 = {x0_variant:g} instead of Table I's {cfg.x0:g} (a variant, {len(variant)} runs), "
        f"Algorithm 1's final policy costs {np.mean([v.curve[-1].mean() for v in variant]):.2f} on Σrw "
        f"(mean over runs) against {np.mean([r.curve[-1].mean() for r in alg1]):.2f} with Table I "
        f"(Table I − variant {d_tab:+.2f} ± {se_tab:.2f} SE over runs) and "
        f"{np.mean([f.curve[-1].mean() for f in forward]):.2f} for forward transfer alone after its "
        f"{np.mean([f.seconds.sum() for f in forward]):.0f} s of Σrw data against the variant's "
        f"{np.mean([v.seconds.sum() for v in variant]):.0f} s (forward − variant {d_fwd:+.2f} ± "
        f"{se_fwd:.2f}; `table_fig08_mixing_variant.md`). In "
        f"{sum(all(x.info['converged'] and x.info['replans'] == 1 for x in (r, v)) for r, v in zip(alg1, variant))} "
        f"of the {len(variant)} runs both stop by ε after their first re-planning, so that their "
        f"final policies are the same first Σrw update's.")
save_snippet(text, figures_dir, "car_mixing_variant")
print(text)
variant_table

# %% [markdown]
# ## Learning curves on Σrw
# Every policy each method ran on Σrw, in order (the first policy, then the policy after each Σrw
# update), executed `n_eval` times on Σrw (the same draws for every policy): mean ± 1 std over the
# seeds.

# %%
fig = draw_rw_curves({"Algorithm 1": (alg1, DARK), "forward transfer only": (forward, "#31a354"),
                      "PILCO from scratch": (scratch, "#fdae6b")},
                     title=f"Fig 8: learning on {rw_label}", stage_len=real_iter)
save_figure(fig, figures_dir, "fig08c_learning_curves")
pd.DataFrame([{"method": r.method, "seed": r.seed,
               "cost of each Σrw policy (mean of executions)": " ".join(f"{c:.1f}" for c in r.curve.mean(axis=1))}
              for r in alg1 + forward + scratch])

# %%
from types import SimpleNamespace


def as_episode(ep):
    """A measured Σrw episode in the shape the drawing functions read (``traj`` with time,
    states and the commands as logged)."""
    tidy = ep.traj
    traj = SimpleNamespace(time=tidy.t.to_numpy(), x=tidy.x.to_numpy(), y=tidy.y.to_numpy(),
                           psi=tidy.psi.to_numpy(), vx=tidy.vx.to_numpy(), vy=tidy.vy.to_numpy(),
                           r=tidy.r.to_numpy(), dt=0.05,
                           commands=np.column_stack([tidy.delta_cmd, tidy.throttle_cmd])[:-1])
    return SimpleNamespace(traj=traj, total_cost=ep.total_cost)


rep = alg1[int(np.argsort([np.mean([e.total_cost for e in r.final_eval]) for r in alg1])[len(alg1) // 2])]
fig = draw_rollout_pair(as_episode(rep.sim_eval[0]), as_episode(rep.final_eval[0]), target,
                        labels=(f"Σc policy on {rw_label}", f"after Algorithm 1, on {rw_label}"),
                        title=f"(a) {rw_label.split(' (')[0]}, run {rep.seed} (median final cost)")
save_figure(fig, figures_dir, "fig08a_alg1_sigma_rw")
from drift.studies.car_figures import draw_episodes

left = [len(e.x) - 1 < H for r in alg1 for e in r.sim_eval + r.final_eval]
print(f"evaluation episodes that left the arena (ended early): {sum(left)} of {len(left)}")
fig = draw_episodes([as_episode(e) for r in alg1 for e in r.sim_eval],
                    [as_episode(e) for r in alg1 for e in r.final_eval], target, H * 0.05,
                    labels=(f"Σc policy on {rw_label}", "after Algorithm 1"),
                    title=f"(b) every evaluation episode to its end ({len(alg1)} runs × {n_eval})")
save_figure(fig, figures_dir, "fig08b_alg1_sigma_rw")

# %% [markdown]
# ## Counter-steering: does the policy learned on Σrw counter-steer longer?
# The paper: "the real car requires more counter steering than the simulated car", the learned
# policy having "a longer period of counter-steering (see δ in Figure 8 from 0.7-1.5 seconds)".
# Measured with `drift.studies.car_metrics` (a step counter-steers when the command is more than 5 % of full
# lock against the drift's turning direction), on the Σrw evaluation episodes of the Σc policy and
# of the final policy. Reported, not asserted (the paper gives no number).

# %%
from drift.studies.car_metrics import counter_steer_summary

cs_summary = counter_steer_summary({"Σc policy on Σrw": [e for r in alg1 for e in r.sim_eval],
                                  "after Algorithm 1, on Σrw": [e for r in alg1 for e in r.final_eval]},
                                  np.sign(target.r))
save_table(cs_summary, figures_dir, "table_fig08_counter_steer", floatfmt=".3g")
longer = cs_summary["counter_steer_s_mean"].iloc[1] > cs_summary["counter_steer_s_mean"].iloc[0]
print(f"counter-steering on {rw_label}: Σc policy {cs_summary['counter_steer_s_mean'].iloc[0]:.2f} s, "
      f"after Algorithm 1 {cs_summary['counter_steer_s_mean'].iloc[1]:.2f} s per episode (mean) -> "
      f"the paper's 'longer counter-steering' {'holds' if longer else 'does NOT hold'} here")
cs_summary

# %% [markdown]
# ## Fig 9 — snapshots every 0.25 s of the final policy from rest (measured pose, converted log)

# %%
order = np.argsort([np.mean([e.total_cost for e in r.final_eval]) for r in alg1])
best = alg1[int(order[len(order) // 2])]         # the run of median final cost (not the best)
ep9 = best.final_eval[0]
radius, center = car_rw.fit_circle(ep9.traj, last_s=1.0)
ended = (len(ep9.x) - 1) * 0.05 if len(ep9.x) - 1 < H else None     # left the arena early
fig = draw_snapshots(ep9.traj, 0.25, radius, center, target.radius, ended_s=ended,
                     title=f"{rw_label}: final policy of run {best.seed}\n(the run of median final "
                           f"cost of {len(alg1)}), first evaluation episode, from rest")
save_figure(fig, figures_dir, "fig09_snapshots")
print(f"achieved radius (circle fit to the last 1 s): {radius:.3f} m, target {target.radius:.2f} m")
if write_dataset:
    from drift.logs import write_tidy
    from drift.logs.adapter import TidyLog

    logs = [TidyLog(data=e.traj.reset_index(drop=True), segments=(),
                    provenance={**e.traj.attrs["provenance"],
                                "note": f"generated: Σrw simulator, Algorithm 1 final policy of run {best.seed}"})
            for e in best.final_eval]
    out = write_tidy(logs, DATA_DIR / "generated" / "sigma_rw_alg1_final", name="sigma_rw_alg1_final")
    print("wrote", out)

# %% [markdown]
# ## Sample efficiency: Σrw seconds to reach the cost the simulated data give
# Seconds of Σrw driving (episodes in the order collected, short ones counted as driven) until an
# episode's total cost is at most the Σc policy's mean cost on Σrw (the same seed's, before any Σrw
# learning), per method and seed (∞: never within the run).
# Arena: the car must stay inside the rectangle `cfg.arena` (half-sizes, m) around its start;
# leaving it ends the episode, which is then charged the maximum cost for the rest.

# %%
prior_cost = {r.seed: float(np.mean([e.total_cost for e in r.sim_eval])) for r in alg1}
rows = []
for method, rs in (("Algorithm 1", alg1), ("forward transfer only", forward), ("PILCO from scratch", scratch)):
    for r in rs:
        rows.append({"method": method, "seed": r.seed,
                     "Σc policy's Σrw cost": prior_cost[r.seed],
                     "seconds to reach": car_rw.seconds_to_reach(r, prior_cost[r.seed]),
                     "Σrw seconds used": float(r.seconds.sum()), "best episode cost": float(r.costs.min()),
                     "final policy cost": float(np.mean([e.total_cost for e in r.final_eval])),
                     "episodes that left the arena": int(sum(len(e.x) - 1 < H for e in r.episodes))})
eff = pd.DataFrame(rows)
save_table(eff, figures_dir, "table_sample_efficiency")
summary = eff.groupby("method", sort=False).agg(
    median_s=("seconds to reach", "median"), min_s=("seconds to reach", "min"),
    max_s=("seconds to reach", "max"), reached=("seconds to reach", lambda s: int(np.isfinite(s).sum())))
summary

# %% [markdown]
# ## The claims, numerically

# %%
sim_cost = float(costs["Σc policy on Σrw"].mean())
final_cost = float(costs["final policy on Σrw"].mean())
n_better = int((costs["final policy on Σrw"] < costs["Σc policy on Σrw"]).sum())
med = summary["median_s"]
print(f"Fig 8: mean cost on {rw_label}: Σc policy {sim_cost:.2f}, after Algorithm 1 {final_cost:.2f}; "
      f"better on {n_better} of {len(costs)} runs")
# Fig 8's caption: "The dark lines show the improvement the policy search algorithm is able to
# make over the initial policy". Execution i of the final policy against execution i of the Σc
# policy, in the same run, over every run (the two policies' executions are consecutive draws of one
# evaluation stream, car_rw's _evaluate, so they are independent: the standard error of the
# differences is that of two independent samples, and pairing by run removes the runs' spread); it
# holds when the mean cost difference is more than 2 standard errors above zero.
from drift.claims import paired_difference

sim_costs = [e.total_cost for r in alg1 for e in r.sim_eval]
final_costs = [e.total_cost for r in alg1 for e in r.final_eval]
gain, gain_se = paired_difference(sim_costs, final_costs)
print(ledger.claim("fig08.beats_sim_policy", "Fig 8", "The light colored lines show the performance "
                   "of the optimal policy from Σc when first applied to Σrw. The dark lines show the "
                   "improvement the policy search algorithm is able to make over the initial policy",
                   gain / gain_se if gain_se > 0 else float("nan"), ">", 2.0, kind="paper",
                   what="(Σc policy − final policy) cost on Σrw / SE of the paired differences",
                   unit="SE", figure="fig08b_alg1_sigma_rw.png",
                   note=f"paired difference {gain:.2f} ± {gain_se:.2f} (SE) over {len(sim_costs)} "
                        f"executions of {len(alg1)} runs; better in {n_better} runs; Σrw is a simulator"))
# Fig 8 shows every run improved: per run, the paired difference over its executions (the same
# pairing) beyond 2 SE; the claim holds when every run's does.
per_run = [paired_difference([e.total_cost for e in r.sim_eval], [e.total_cost for e in r.final_eval])
           for r in alg1]
n_beyond = sum(d - 2 * se > 0 for d, se in per_run)
print(ledger.claim("fig08.beats_sim_policy_every_run", "Fig 8", "The dark lines show the improvement "
                   "the policy search algorithm is able to make over the initial policy",
                   n_beyond, "==", len(alg1), kind="paper",
                   what="runs whose final policy is cheaper than their Σc policy on Σrw beyond 2 SE",
                   figure="table_fig08_costs.md",
                   note="per run (Σc − final ± SE): " + ", ".join(
                       f"run {r.seed} {d:.1f} ± {se:.1f}" for r, (d, se) in zip(alg1, per_run))
                        + "; Σrw is a simulator"))
# "with very few real-world samples": Algorithm 1's final policy against the other two methods'
# policies after as many Σrw episodes (Algorithm 1's final policy was trained on all but the last
# of its Σrw episodes; a method of one episode per update has, after k updates, trained on k
# episodes), on the same draws (car_rw's learning curve: the same Σrw stream for every policy of
# every method of a seed), paired by seed and execution
def at_equal_episodes(other):
    pairs = []
    for a, o in zip(alg1, other, strict=True):
        assert a.seed == o.seed
        k = min(len(a.episodes) - 1, len(o.curve) - 1)
        pairs += list(zip(o.curve[k], a.curve[-1]))
    return paired_difference(*zip(*pairs))


for name, other in (("forward", forward), ("scratch", scratch)):
    d, se = at_equal_episodes(other)
    label = "forward transfer alone" if name == "forward" else "PILCO from scratch"
    quote = ("By sending observed data from the real world back to the complex simulation, better "
             "policies are found in the real world with fewer samples" if name == "forward" else
             "while minimizing the number of samples needed from the physical robot")
    print(ledger.claim(f"sample_efficiency.alg1_beats_{name}", "§V-B", quote,
                       d / se if se > 0 else float("nan"), ">", 2.0, kind="paper",
                       what=f"({label} − Algorithm 1) cost on Σrw after as many Σrw episodes / SE "
                            "of the paired differences", unit="SE", figure="fig08c_learning_curves.png",
                       note=f"paired difference {d:.2f} ± {se:.2f} over {len(alg1)} seeds × {n_eval} "
                            f"executions; Σrw is a simulator"))
n_left_final = sum(len(e.x) - 1 < H for r in alg1 for e in r.final_eval)
print(ledger.claim("fig08.final_stays_in_arena", "Fig 8", "The vehicle starts from rest and "
                   "quickly enters a controlled drifting motion", n_left_final, "==", 0, kind="paper",
                   what="final-policy evaluation episodes that leave the arena",
                   figure="fig08b_alg1_sigma_rw.png",
                   note=f"{n_left_final} of {sum(len(r.final_eval) for r in alg1)} episodes of "
                        f"{len(alg1)} runs; Σrw is a simulator"))
# "a longer period of counter-steering (see δ in Figure 8 from 0.7-1.5 seconds)": counter-steering
# seconds inside that window, per execution, final policy against the Σc policy (by run and index, as above).
# Longer means longer by more than noise and by at least one control step (0.05 s; a shorter
# difference is not a longer period): the lower end mean - 2 SE must exceed 0.05 s.
from drift.studies.car_metrics import counter_steer

window = (0.7, 1.5)
cs_in = {name: [counter_steer(np.asarray(e.u)[:, 0], np.sign(target.r), window=window).seconds
                for r in alg1 for e in getattr(r, name)] for name in ("sim_eval", "final_eval")}
cs_gain, cs_se = paired_difference(cs_in["final_eval"], cs_in["sim_eval"])
print(ledger.claim("fig08.longer_counter_steer", "Fig 8", "The learned real-world policy looks very "
                   "similar to the optimal policy from Σc, but with a longer period of counter-steering "
                   "(see δ in Figure 8 from 0.7–1.5 seconds)", cs_gain - 2 * cs_se, ">", 0.05,
                   kind="paper", what="counter-steering seconds in 0.7–1.5 s, final − Σc policy, "
                                      "mean − 2 SE of the paired differences", unit="s",
                   figure="table_fig08_counter_steer.md",
                   note=f"paired difference {cs_gain:.3f} ± {cs_se:.3f} s (SE), {len(cs_in['sim_eval'])} "
                        f"executions; Σc policy {np.mean(cs_in['sim_eval']):.2f} s, final "
                        f"{np.mean(cs_in['final_eval']):.2f} s; the paper's ≈ 0.8 s; Σrw is a simulator"))
print(ledger.claim("fig09.radius", "Fig 9", "a controlled drifting motion with a 0.8 m radius",
                   abs(radius / target.radius - 1), "<=", radius_tolerance,
                   kind="paper", what="|radius of the circle fitted to the last 1 s / 0.8 m − 1| of the median run",
                   figure="fig09_snapshots.png",
                   note=f"radius {radius:.3f} m, run {best.seed} (median final cost)"
                        + (f"; it left the arena at {ended:.2f} s" if ended else "")))
print(ledger.claim("fig09.holds_to_end", "Fig 9", "a controlled drifting motion with a 0.8 m radius",
                   (len(ep9.x) - 1) * 0.05, ">=", H * 0.05, kind="paper",
                   what="seconds the median run's Fig 9 episode drives before it ends (the episode's length)",
                   unit="s", figure="fig09_snapshots.png",
                   note=f"run {best.seed}; an episode ends early when the car leaves the arena"))
# §V-B: "Executing random actions (the typical initialization for PILCO) always resulted in the car
# quickly running into a wall": every random-action episode (PILCO from scratch's first) leaves the
# arena. "the simulated data are necessary to solve the problem": no run of PILCO from scratch
# reaches, within its Σrw budget, the cost the simulated data give before any Σrw learning (the
# Σc policy's mean cost on Σrw, same seed); a threshold above that cost (as the old 35) would be
# met by Algorithm 1's first episode, before any Σrw learning, and test nothing.
n_wall = sum(len(r.episodes[0].x) - 1 < H for r in scratch)
print(ledger.claim("sample_efficiency.random_hits_wall", "§V-B", "Executing random actions (the "
                   "typical initialization for PILCO) always resulted in the car quickly running "
                   "into a wall", n_wall / len(scratch), ">=", 1.0, kind="paper",
                   what="share of the random-action episodes (PILCO from scratch's first) that leave the arena",
                   figure="table_sample_efficiency.md", note=f"{n_wall} of {len(scratch)} runs"))
reach = {r.seed: car_rw.seconds_to_reach(r, prior_cost[r.seed]) for r in scratch}
n_reach = sum(np.isfinite(v) for v in reach.values())
print(ledger.claim("sample_efficiency.scratch_unsolved", "§V-B", "For this problem, the simulated "
                   "data are necessary to solve the problem", n_reach, "==", 0, kind="paper",
                   what="PILCO-from-scratch runs that reach the Σc policy's Σrw cost (same seed) within their budget",
                   figure="table_sample_efficiency.md",
                   note="Σrw seconds to reach it: " + ", ".join(f"seed {k} {v:.2f}" for k, v in reach.items())))

# §V-B: "the problem was unable to be solved without prior information": PILCO from scratch's
# final policy (5 Σrw updates, at least Algorithm 1's Σrw data) does not hold the drift: no seed's
# evaluation episodes all stay in the arena with the circle fitted to their last second within
# radius_tolerance of the target
def holds_drift(ep):
    full = len(ep.x) - 1 >= H
    return full and abs(car_rw.fit_circle(ep.traj, last_s=1.0)[0] / target.radius - 1) <= radius_tolerance


held = {r.seed: float(np.mean([holds_drift(e) for e in r.final_eval])) for r in scratch}
n_held = sum(v == 1.0 for v in held.values())
print(ledger.claim("sample_efficiency.scratch_no_drift", "§V-B", "the drifting domain was unable "
                   "to be solved without prior", n_held, "==", 0, kind="paper",
                   what="PILCO-from-scratch runs whose every final-policy execution holds the drift "
                        "(stays in the arena, fitted radius within 20 % of 0.8 m)",
                   figure="table_sample_efficiency.md",
                   note="share of executions holding it, per seed: " + ", ".join(
                       f"seed {k} {v:.0%}" for k, v in held.items()) + "; Σrw is a simulator"))

# The numbers docs/sigma-c.md quotes (a generated snippet), from the values above
final_of = lambda rs: {r.seed: float(np.mean([e.total_cost for e in r.final_eval])) for r in rs}
alg1_final, scratch_final = final_of(alg1), final_of(scratch)
n_scratch_better = sum(scratch_final[k] < alg1_final[k] for k in alg1_final)
text = (f"Algorithm 1's final policy costs less than the Σc policy on Σrw in {n_better} of "
        f"{len(alg1)} runs (paired difference Σc − final {gain:.2f} ± {gain_se:.2f} SE over "
        f"{len(sim_costs)} executions; `table_fig08_costs.md`). PILCO from scratch's final policy "
        f"costs less than Algorithm 1's in {n_scratch_better} of {len(alg1)} seeds "
        f"(`table_sample_efficiency.md`). Counter-steering in the paper's 0.7–1.5 s window: "
        f"{np.mean(cs_in['sim_eval']):.2f} s with the Σc policy, {np.mean(cs_in['final_eval']):.2f} s "
        f"after Algorithm 1, against about 0.8 s on the paper's car.")
stops = replans[replans["stopped"]]
text += (f" The ε stop ended {len(stops)} of {len(alg1)} runs, {int((stops['re-planning'] == 1).sum())} "
         f"after their first re-planning; the winner was the instance started from π_c in "
         f"{int((replans['winner'] == 0).sum())} of {len(replans)} re-plannings "
         f"(`table_fig08_replanning.md`), and {int((stops['Σrw cost, last policy'] > stops['Σrw cost, first policy']).sum())} "
         f"of the stopped runs ended above their first policy's Σrw cost.")
save_snippet(text, figures_dir, "sigma_c_fig08")
print(text)
