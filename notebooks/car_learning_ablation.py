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
# # Does the car keep learning? PILCO's updates on the Fig 6 drift, learner by learner
#
# **What the paper says.** Fig 6 compares the optimal-control prior in $\Sigma_c$ with "the
# policy from $\Sigma_c$ after several policy improvement steps are made", and §II describes
# PILCO's loop as repeating "until satisfactory performance is obtained". A learner whose
# updates make the executed policy worse after a few steps, while its model predicts that they
# keep helping, does not do what that loop needs.
#
# **What this notebook measures.** The Fig 6 drift in $\Sigma_c$ (simulation only), learned from
# the optimal-control prior with each configuration of `drift.studies.car_sim.ABLATION_ARMS`:
# the reference PILCO as the figures ran it, the dynamics GP's learned noise propagated in the
# predictions (`drift.mm.propagate.WithNoise`), and that with one more change each (a tighter
# hyperparameter curb, fewer policy centres, a larger optimiser budget per update, two
# executions of each updated policy added to the data, a cost twice as wide, twice the dynamics
# GP's training points, a risk-averse objective: the reference PILCO's exploration parameter
# `b > 0`, each step's expected cost plus `b` times its predicted standard deviation). An arm learned on another cost width is judged on the figures' cost:
# its executions are scored again with the base width (`car_sim.rescored_curve`), and its
# predictions, made with its own cost, are left out of the comparison.
# Every arm: `n_runs` learning runs of `ABLATION_UPDATES` updates, every update's policy executed
# `ABLATION_EVAL` times with common random numbers. Judged on the whole curve, at its end, not at
# a chosen update: the rise from each run's best update to its last (paired over the common
# executions, in standard errors), the last policy against the prior (paired over runs), and how
# often the executed states fall inside the predicted ±2 std. Then, for the chosen learner's runs
# (recomputed bit for bit, stored): what each update's model predicts for the policies before it,
# by moment matching and by particles, and where its GP errs along the best policy so far and the
# new one (one-step errors; the predicted cost's error split into mean and spread).
# `docs/sigma-c.md` reads the tables.

# %% tags=["parameters"]
figures_dir = "../figures"
arms = ["reference", "noise", "noise, tight curb", "noise, 10 centres", "noise, 30 L-BFGS its",
        "noise, 2 episodes per update", "noise, cost width 2", "noise, 600 GP points",
        "noise, risk-averse b = 0.25", "noise, risk-averse b = 1"]
particle_arms = ["noise"]
n_runs = 5
overrides = {}
rise_se = 2.0
jobs = 2

# %%
from dataclasses import replace

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from drift.domains.car import DT
from drift.plotting import save_figure, save_snippet, save_table, use_style
from drift.studies import car_sim
from drift.studies.car_metrics import rise_from_best

use_style()
configs = {arm: replace(car_sim.ABLATION_ARMS[arm], **overrides) for arm in arms}
runs = {arm: car_sim.learning_runs(range(n_runs), cfg, "ocp", jobs=jobs, progress=arm)
        for arm, cfg in configs.items()}
assert all(len(r) == n_runs for r in runs.values()), "one learning run per seed and arm"
base_sigma = replace(car_sim._ABLATION_BASE, **overrides).sigma       # the figures' cost width


def curve_of(arm, r):
    """Run ``r``'s executed costs ``(updates + 1, executions)`` with the figures' cost width."""
    cfg = configs[arm]
    return r.curve if cfg.sigma == base_sigma else car_sim.rescored_curve(r, cfg, base_sigma)


def predicted_of(arm, r):
    """The costs the model predicted for the updates' policies (NaN where the arm's cost is not
    the figures')."""
    return r.predicted if configs[arm].sigma == base_sigma else np.full(r.n_updates, np.nan)

# %% [markdown]
# ## The learning curves
# Per arm and update: the executed cost of the update's policy (mean of its executions, then the
# mean over runs, with the standard error over runs) and the cost the model predicted for it.

# %%
curve_rows = []
for arm, rs in runs.items():
    C = np.array([curve_of(arm, r).mean(axis=1) for r in rs])     # (runs, updates + 1)
    P = np.array([np.r_[np.nan, predicted_of(arm, r)] for r in rs])
    for k in range(C.shape[1]):
        curve_rows.append({"arm": arm, "update": k, "executed mean": C[:, k].mean(),
                           "executed SE": C[:, k].std(ddof=1) / np.sqrt(len(C)) if len(C) > 1 else np.nan,
                           "predicted mean": np.nanmean(P[:, k]) if k and np.isfinite(P[:, k]).any() else np.nan})
curves = pd.DataFrame(curve_rows)
save_table(curves, figures_dir, "table_ablation_curves", floatfmt=".3g")

fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
for i, arm in enumerate(arms):
    c = curves[curves["arm"] == arm]
    colour = f"C{i}"
    for ax in axes:
        ax.plot(c["update"], c["executed mean"], "-o", ms=3, color=colour, label=arm)
    axes[0].fill_between(c["update"], c["executed mean"] - c["executed SE"],
                         c["executed mean"] + c["executed SE"], color=colour, alpha=0.15)
    axes[1].plot(c["update"], c["predicted mean"], "--", color=colour)
axes[0].set_title("executed cost, mean over runs ± 1 SE")
axes[1].set_title("executed (solid) and predicted (dashed)")
for ax in axes:
    ax.set_xlabel("PILCO update")
axes[0].set_ylabel(f"episode cost (eq 7 summed over {configs[arms[0]].H * DT:g} s)")
handles, labels = axes[0].get_legend_handles_labels()
legend_rows = -(-len(arms) // 5)
fig.legend(handles, labels, loc="lower center", ncol=min(len(arms), 5), fontsize=8, frameon=False)
fig.suptitle(f"Fig 6 drift in Σc (simulation), {n_runs} runs per learner configuration")
fig.tight_layout(rect=(0, 0.03 + 0.045 * legend_rows, 1, 1))
save_figure(fig, figures_dir, "fig_ablation_curves")

# %% [markdown]
# ## At the end of the curve
# Per arm: the prior's cost, the best and the last update's (means over runs); the last policy
# against the prior (paired over runs: the difference and its SE); per run, the rise from its
# best update to its last, paired over the common executions, in that difference's SE, and the
# number of runs where it exceeds `rise_se` SE (a learner that keeps learning has none); the share of executed states inside the predicted ±2 std at the last
# update, and the dynamics GP's median signal-to-noise ratio (sf / sn) there.

# %%
def rise_in_se(arm, r):
    """The rise of run ``r``'s curve from its best update to its last, in the SE of the paired
    difference of their executions (common random numbers; :func:`car_metrics.rise_from_best`)."""
    return rise_from_best(curve_of(arm, r))[0]


def inside_2std(r, k):
    """Share of the executed states of update ``k``'s policy inside the predicted ±2 std."""
    X = np.array([e.x for e in r.evaluations[k]])                # (n_eval, H+1, D)
    m, s = r.pred_mean[k - 1], r.pred_std[k - 1]
    return float(np.mean(np.abs(X - m) <= 2 * s))


summary_rows, rise_rows = [], []
for arm, rs in runs.items():
    prior = np.array([curve_of(arm, r)[0].mean() for r in rs])
    last = np.array([curve_of(arm, r)[-1].mean() for r in rs])
    best = np.array([curve_of(arm, r).mean(axis=1).min() for r in rs])
    d = prior - last
    se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
    rises = np.array([rise_in_se(arm, r) for r in rs])
    rise_rows += [{"arm": arm, "run": r.seed, "rise (SE)": x, "rise (% of best)": 100 * (l / b_ - 1)}
                  for r, x, l, b_ in zip(rs, rises, last, best)]
    log_hyp = np.array([r.log_hyp[-1] for r in rs])              # (runs, D+U+2, E)
    snr = np.exp(log_hyp[:, -2] - log_hyp[:, -1])
    summary_rows.append({
        "arm": arm, "updates": rs[0].n_updates, "executions": rs[0].curve.shape[1],
        "prior": prior.mean(), "best (mean of runs' best)": best.mean(), "last": last.mean(),
        "prior - last": d.mean(), "prior - last SE": se,
        "prior - last (SE)": d.mean() / se if se > 0 else np.nan,
        "rise best→last, mean": float(np.mean(last - best)),
        "largest rise best→last (SE)": rises.max(),
        "largest rise best→last (% of best)": float(np.max(last / best - 1) * 100),
        f"runs rising > {rise_se:g} SE": int(np.sum(rises > rise_se)),
        "inside ±2 std, last": np.mean([inside_2std(r, r.n_updates) for r in rs]) if rs[0].n_updates else np.nan,
        "GP SNR median, last": float(np.median(snr)),
    })
summary = pd.DataFrame(summary_rows)
save_table(summary, figures_dir, "table_ablation_summary", floatfmt=".3g")
summary

# %% [markdown]
# ## The dynamics GP along the run
# Per arm and update: the median over runs and outputs of the GP's signal-to-noise ratio and of
# its length scales relative to the first update's (the GP keeps at most `max_points` points: 300
# is 5 episodes of 60 steps), and the share of executed states inside the predicted ±2 std.

# %%
def training_points(cfg, k):
    """The dynamics GP's training points at update ``k``: the first episode and
    ``episodes_per_update`` after each earlier update, at most ``max_points``."""
    return min(cfg.H * (1 + cfg.episodes_per_update * (k - 1)), cfg.max_points)


gp_rows = []
for arm, rs in runs.items():
    for k in range(1, rs[0].n_updates + 1):
        lh = np.array([r.log_hyp[k - 1] for r in rs])
        lh1 = np.array([r.log_hyp[0] for r in rs])
        gp_rows.append({"arm": arm, "update": k,
                        "training points": training_points(configs[arm], k),
                        "SNR median": float(np.median(np.exp(lh[:, -2] - lh[:, -1]))),
                        "length scale / first, median": float(np.median(np.exp(lh[:, :-2] - lh1[:, :-2]))),
                        "inside ±2 std": np.mean([inside_2std(r, k) for r in rs])})
gp = pd.DataFrame(gp_rows)
save_table(gp, figures_dir, "table_ablation_gp", floatfmt=".3g")
gp.pivot(index="update", columns="arm", values="inside ±2 std")

# %% [markdown]
# ## Why an update makes the executed policy worse while the model predicts it better
# Per run and update `k` of the arms in `diagnosed`: the gap between the executed and the
# predicted cost; how far the predicted trajectory goes from the data — the training episodes
# are one execution of each earlier policy, so the stored executions of policies `0..k-1` are
# draws of the same distribution as the data the GP was trained on: the mean over the predicted
# steps of the distance to the nearest of those states (each state divided by its spread in
# them), and per state the share of predicted steps outside their 1–99 % range; whether the
# executions fall inside the predicted ±2 std; the dynamics GP's training points and SNR; and
# the steering of the executions (its total variation per second, and the share of steps at
# more than 90 % of full lock: the chatter at full lock of Fig 6a). The Spearman correlations
# over all (run, update) pairs say which of these goes with the gap.

# %%
from scipy.stats import spearmanr

state_names = ("vx", "vy", "r", "vw")


def diagnosis_rows(arm, r):
    cfg = configs[arm]
    rows = []
    for k in range(1, r.n_updates + 1):
        data = np.concatenate([np.array([e.x for e in r.evaluations[j]]).reshape(-1, len(state_names))
                               for j in range(k)])
        scale = data.std(axis=0)
        scale[scale == 0] = 1.0
        M = r.pred_mean[k - 1][:, :len(state_names)]
        dist = np.sqrt((((M[:, None, :] - data[None, :, :]) / scale) ** 2).sum(axis=2)).min(axis=1)
        lo, hi = np.quantile(data, [0.01, 0.99], axis=0)
        steer = np.array([np.asarray(e.u)[:, 0] for e in r.evaluations[k]])
        lh = r.log_hyp[k - 1]
        row = {"arm": arm, "run": r.seed, "update": k,
               "executed": r.curve[k].mean(), "predicted": r.predicted[k - 1],
               "gap (executed - predicted)": r.curve[k].mean() - r.predicted[k - 1],
               "rise from previous update": r.curve[k].mean() - r.curve[k - 1].mean(),
               "distance to data (mean)": float(dist.mean()),
               "inside ±2 std": inside_2std(r, k),
               "training points": training_points(cfg, k),
               "SNR median": float(np.median(np.exp(lh[-2] - lh[-1]))),
               "steering variation (1/s)": float(np.abs(np.diff(steer, axis=1)).sum(axis=1).mean() / (cfg.H * DT)),
               "steps at full lock": float(np.mean(np.abs(steer) > 0.9))}
        for i, name in enumerate(state_names):
            row[f"outside data, {name}"] = float(np.mean((M[:, i] < lo[i]) | (M[:, i] > hi[i])))
        rows.append(row)
    return rows


diagnosed = [a for a in ("reference", "noise") if a in runs]
diag = pd.DataFrame([row for a in diagnosed for r in runs[a] for row in diagnosis_rows(a, r)])
save_table(diag, figures_dir, "table_ablation_diagnosis", floatfmt=".3g")
measures = ["distance to data (mean)", "inside ±2 std", "training points", "SNR median",
            "steering variation (1/s)", "steps at full lock"] + [f"outside data, {n}" for n in state_names]
corr_rows = []
for arm in diagnosed:
    d = diag[diag.arm == arm]
    for m in measures:
        for target_col in ("gap (executed - predicted)", "rise from previous update"):
            rho, p_value = spearmanr(d[m], d[target_col]) if len(d) > 2 else (np.nan, np.nan)
            corr_rows.append({"arm": arm, "measure": m, "with": target_col, "Spearman rho": rho,
                              "p": p_value, "pairs": len(d)})
corr = pd.DataFrame(corr_rows)
save_table(corr, figures_dir, "table_ablation_diagnosis_correlation", floatfmt=".3g")
by_update = diag.groupby(["arm", "update"])[["executed", "predicted", "distance to data (mean)",
                                               "inside ±2 std", "steering variation (1/s)",
                                               "steps at full lock"]].mean()
save_table(by_update.reset_index(), figures_dir, "table_ablation_diagnosis_by_update", floatfmt=".3g")
by_update

# %%
if "reference" in diagnosed and len(diag[diag.arm == "reference"]) > 2:
    c = corr[(corr.arm == "reference") & (corr["with"] == "gap (executed - predicted)")].set_index("measure")
    ref = diag[diag.arm == "reference"]
    early, late = ref[ref["update"] <= 4], ref[ref["update"] > 4]
    strongest = c["Spearman rho"].abs().idxmax()
    text = (f"Reference PILCO, {len(ref)} (run, update) pairs: the gap between the executed and the "
            f"predicted cost goes with {strongest} (Spearman ρ = {c.loc[strongest, 'Spearman rho']:.2f}, "
            f"p = {c.loc[strongest, 'p']:.2g}); with the distance of the predicted trajectory to the data "
            f"ρ = {c.loc['distance to data (mean)', 'Spearman rho']:.2f}, with the share of executed states "
            f"inside the predicted ±2 std ρ = {c.loc['inside ±2 std', 'Spearman rho']:.2f}, with the "
            f"executions' steering variation ρ = {c.loc['steering variation (1/s)', 'Spearman rho']:.2f} "
            f"and with their steps at full lock ρ = {c.loc['steps at full lock', 'Spearman rho']:.2f}. "
            f"Updates 1–4 against 5–{int(ref['update'].max())} (the GP at its {configs['reference'].max_points} "
            f"points from update 5): gap {early['gap (executed - predicted)'].mean():.2f} against "
            f"{late['gap (executed - predicted)'].mean():.2f}, distance to data "
            f"{early['distance to data (mean)'].mean():.2f} against {late['distance to data (mean)'].mean():.2f}, "
            f"inside ±2 std {early['inside ±2 std'].mean():.0%} against {late['inside ±2 std'].mean():.0%}, "
            f"SNR median {early['SNR median'].median():.3g} against {late['SNR median'].median():.3g}, "
            f"steering variation {early['steering variation (1/s)'].mean():.2f} against "
            f"{late['steering variation (1/s)'].mean():.2f} per second, steps at full lock "
            f"{early['steps at full lock'].mean():.0%} against {late['steps at full lock'].mean():.0%}.")
    if "noise" in diagnosed:
        noi = diag[diag.arm == "noise"]
        text += (f" With the learned noise propagated: gap {noi['gap (executed - predicted)'].mean():.2f} "
                 f"on average (reference {ref['gap (executed - predicted)'].mean():.2f}), inside ±2 std "
                 f"{noi['inside ±2 std'].mean():.0%} (reference {ref['inside ±2 std'].mean():.0%}), "
                 f"steering variation {noi['steering variation (1/s)'].mean():.2f} per second.")
    save_snippet(text, figures_dir, "car_ablation_diagnosis")
    print(text)

# %% [markdown]
# ## Why the chosen learner's runs leave their best policy: what each update's model predicts
# For the arms in `update_arms` the runs are recomputed (`car_sim.update_diagnosis`: the same
# runs, bit for bit, stored) and each update's dynamics model predicts the cost of every policy
# before it. At update `k`, `best` is the policy executed best so far (policies `0..k-1`) and
# `new` the update's own; the executions (20 each, common random numbers) say which is really
# better. A *ranking inversion* is an update whose model predicts `new` below `best` while the
# executions put `new` above `best` by more than 2 SE of their paired difference: the model then
# leads the optimiser away from the better policy. Per update: the model's error on `best` and
# on `new` (predicted − executed).

# %%
def best_before(C, k):
    """At update ``k`` of a curve ``C (updates + 1, executions)``: the policy executed best so
    far (``0..k-1``), the paired difference new − best over the common executions and its SE."""
    b = int(np.argmin(C[:k].mean(axis=1)))
    d = C[k] - C[b]
    return b, d.mean(), (d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan)


def diagnosed_updates(arms, diagnose):
    """``(arm, run, diagnosis, curve, k, best before, gap, its SE)`` for every update ``k`` of
    every run of ``arms``, ``diagnose(seed, cfg)`` the run's stored diagnosis (of the same run,
    recomputed bit for bit)."""
    for arm in arms:
        for r in runs[arm]:
            dg = diagnose(r.seed, configs[arm])
            assert dg.policies_match, f"{arm}, run {r.seed}: the recomputed run is not the stored one"
            C = curve_of(arm, r)
            for k in range(1, r.n_updates + 1):
                yield (arm, r, dg, C, k) + best_before(C, k)


update_arms = [a for a in ("noise", "noise, 600 GP points") if a in runs]
inv_rows = []
for arm, r, dg, C, k, b, gap, se in diagnosed_updates(update_arms, car_sim.update_diagnosis):
    inv_rows.append({
        "arm": arm, "run": r.seed, "update": k, "best before": b,
        "best executed": C[b].mean(), "best predicted": dg.predicted[k - 1, b],
        "new executed": C[k].mean(), "new predicted": dg.predicted[k - 1, k],
        "new - best executed (SE)": gap / se if se > 0 else np.nan,
        "inversion": bool(dg.predicted[k - 1, k] < dg.predicted[k - 1, b]
                          and se > 0 and gap > 2 * se)})
inv = pd.DataFrame(inv_rows)


def inversion_text(arm, a):
    """The generated sentence on arm ``arm``'s rows ``a`` of the table."""
    n_inv = int(a["inversion"].sum())
    head = f"{arm} ({a['run'].nunique()} runs, {len(a)} updates): "
    if not n_inv:
        return head + "no update inverts the ranking."
    hit = a[a["inversion"]]
    late = a[a["update"] > 2]
    gap = hit["new executed"] - hit["best executed"]
    text = (head + f"{n_inv} updates invert the ranking (the model predicts the new policy below "
            f"the best one so far while its executions are worse by more than 2 SE), in runs "
            f"{', '.join(map(str, sorted(hit['run'].unique())))}; there the new policy executes "
            f"{gap.median():.2f} above the best (median; {int((gap > 0.05 * hit['best executed']).sum())} "
            f"of them by more than 5 % of its cost). From update 3 on, the models predict the best "
            f"policy so far {late['error on best'].median():+.2f} from its executed cost (median) "
            f"and their own new policy {late['error on new'].median():+.2f}; in the updates that "
            f"invert the ranking, {hit['error on best'].median():+.2f} and "
            f"{hit['error on new'].median():+.2f}")
    if hit["error on best"].median() > 0 > hit["error on new"].median():
        return text + ": the model is pessimistic where the better policy drives and optimistic where the new one does."
    return text + "."


if len(inv):
    inv["error on best"] = inv["best predicted"] - inv["best executed"]
    inv["error on new"] = inv["new predicted"] - inv["new executed"]
    save_table(inv, figures_dir, "table_ablation_update_predictions", floatfmt=".3g")
    text = " ".join(inversion_text(arm, inv[inv["arm"] == arm]) for arm in update_arms)
    save_snippet(text, figures_dir, "car_ablation_update_predictions")
    print(text)
inv

# %% [markdown]
# ## Is it the Gaussian approximation? The same models' particle roll-outs
# For the arms in `particle_arms` the runs are recomputed once more
# (`drift.studies.car_particles.particle_diagnosis`, stored) and each update's dynamics GP
# predicts every earlier policy twice: by moment matching (PILCO's prediction, the one the
# optimiser follows) and by particle roll-outs of the same GP (each particle steps with the GP's
# mean and variance at its own state, no Gaussian approximation of the state; 400 particles,
# common draws for every policy; as MC-PILCO predicts). Per update, as above: the model's error
# on the best policy so far and on the new one, and whether it inverts their ranking, both ways.
# If the particles rank the policies as the executions do where moment matching does not, the
# unimodal prediction is what misleads the optimiser; if they invert them too, the GP's own
# model of the car is.

# %%
from drift.studies import car_particles

particle_arms = [a for a in particle_arms if a in runs]
pt_rows = []
for arm, r, pd_, C, k, b, gap, se in diagnosed_updates(particle_arms, car_particles.particle_diagnosis):
    worse = bool(se > 0 and gap > 2 * se)
    row = {"arm": arm, "run": r.seed, "update": k, "best before": b,
           "best executed": C[b].mean(), "new executed": C[k].mean(), "new worse (> 2 SE)": worse}
    for how, P in (("moment matching", pd_.moment), ("particles", pd_.particles)):
        row[f"error on best, {how}"] = P[k - 1, b] - C[b].mean()
        row[f"error on new, {how}"] = P[k - 1, k] - C[k].mean()
        row[f"inversion, {how}"] = bool(worse and P[k - 1, k] < P[k - 1, b])
    row["particles SE, new"] = pd_.particles_se[k - 1, k]
    pt_rows.append(row)
pt = pd.DataFrame(pt_rows)
if len(pt):
    save_table(pt, figures_dir, "table_ablation_particles", floatfmt=".3g")
    parts = []
    for arm in particle_arms:
        a = pt[pt["arm"] == arm]
        late = a[a["update"] > 2]
        n_worse = int(a["new worse (> 2 SE)"].sum())
        parts.append(
            f"{arm} ({a['run'].nunique()} runs, {len(a)} updates, {n_worse} of them executing the "
            f"new policy worse than the best so far by more than 2 SE): moment matching inverts "
            f"the ranking in {int(a['inversion, moment matching'].sum())} updates, the particle "
            f"roll-outs of the same models in {int(a['inversion, particles'].sum())} "
            f"({int((a['inversion, particles'] & a['inversion, moment matching']).sum())} of them "
            f"the same updates). From update "
            f"3 on, the error on the best policy so far is "
            f"{late['error on best, moment matching'].median():+.2f} by moment matching and "
            f"{late['error on best, particles'].median():+.2f} by particles, on the new policy "
            f"{late['error on new, moment matching'].median():+.2f} and "
            f"{late['error on new, particles'].median():+.2f} (medians; the particles' Monte Carlo "
            f"SE of one prediction is about {a['particles SE, new'].median():.2f}).")
    text = " ".join(parts)
    save_snippet(text, figures_dir, "car_ablation_particles")
    print(text)
pt

# %% [markdown]
# ## Where the GP's mean errs: one-step errors along the executions, and when the cost error builds up
# For the same arms the runs are recomputed once more (`drift.studies.car_gp_errors`, stored) and
# each update's dynamics GP is set against every transition of the best policy's and the new
# policy's 20 executions (none of them its training data): its one-step error per state, in the
# GP's own predicted spread (latent variance plus learned noise; mean near 0 and mean square
# near 1 where it is honest), on the best policy's own training episode too (in-sample), with the
# share of that episode the GP kept among its `max_points`; and the moment-matched prediction's
# per-step cost against the executions' per-step mean, in three thirds of the horizon. A GP
# biased along one policy's states shows in the one-step errors; a prediction that is right step
# by step but errs over the horizon shows only in the per-step cost error. That error is then
# split (`car_gp_errors.split_cost_error`, summed over the steps) into the part of the predicted
# mean (the predicted mean with the executions' covariance), the part of the predicted spread
# (the executions' mean with the predicted covariance) and their interaction, each against the
# Gaussian of the executions (their mean and covariance step by step; its cost differs from the
# executions' mean cost by the shape of their distribution, reported too).

# %%
from drift.studies import car_gp_errors

STATES = ("vx", "vy", "r", "vw")
PARTS = ("mean", "spread", "rest")
thirds = np.array_split(np.arange(configs[particle_arms[0]].H if particle_arms else 0), 3)
# the updates summarised: from 3 on, as the update predictions above (all in a run shorter than 3)
first_late = 3 if particle_arms and configs[particle_arms[0]].n_iter >= 3 else 1
ge_rows, profiles = [], {"best": [], "new": []}
for arm, r, gd, C, k, b, gap, se in diagnosed_updates(particle_arms, car_gp_errors.gp_error_diagnosis):
    row = {"arm": arm, "run": r.seed, "update": k, "best before": b,
           "new worse (> 2 SE)": bool(se > 0 and gap > 2 * se),
           "best kept in data": gd.in_data[k - 1, b]}
    spreads = {}
    for who, j in (("best", b), ("new", k)):
        executed = np.mean([e.cost for e in r.evaluations[j]], axis=0)      # per step, t = 1..H
        err = gd.pred_cost[k - 1, j] - executed
        for i, idx in enumerate(thirds):
            row[f"cost error {who}, steps {idx[0] + 1}-{idx[-1] + 1}"] = err[idx].sum()
        for d, name in enumerate(STATES):
            row[f"z bias {who}, {name}"] = gd.bias[k - 1, j, d]
        row[f"z rms {who}"] = float(np.sqrt(gd.z2[k - 1, j].mean()))
        eM, eS = car_gp_errors.executed_moments(r.evaluations[j])
        split = car_gp_errors.split_cost_error(car_sim.sigma_c_world(configs[arm]).cost,
                                               gd.pred_M[k - 1, j], gd.pred_S[k - 1, j], eM, eS)
        row[f"cost error {who}"] = err.sum()
        for part in ("total",) + PARTS:
            row[f"split {who}, {part}"] = split[part].sum()
        row[f"Gaussian of executions - executed, {who}"] = split["exec"].sum() - executed.sum()
        later = np.arange(thirds[1][0], len(executed)) + 1              # steps 21-60 (states)
        for d, name in enumerate(STATES):
            ratio = np.sqrt(gd.pred_S[k - 1, j, later, d, d] / eS[later, d, d])
            row[f"std ratio {who}, {name}"] = float(np.median(ratio))
        spreads[who] = {"executed": np.sqrt(np.diagonal(eS[later], axis1=1, axis2=2)),
                        "predicted": np.sqrt(np.diagonal(gd.pred_S[k - 1, j, later], axis1=1, axis2=2))}
        if k >= first_late:
            profiles[who].append(err)
    for how in ("executed", "predicted"):         # best's spread over new's, step by step
        ratio = np.median(spreads["best"][how] / spreads["new"][how], axis=0)
        for d, name in enumerate(STATES):
            row[f"{how} std best/new, {name}"] = float(ratio[d])
    for d, name in enumerate(STATES):
        row[f"z bias best in-sample, {name}"] = gd.train_bias[k - 1, b, d]
    row["z rms best in-sample"] = float(np.sqrt(gd.train_z2[k - 1, b].mean()))
    ge_rows.append(row)
ge_t = pd.DataFrame(ge_rows)
if len(ge_t):
    save_table(ge_t, figures_dir, "table_ablation_gp_errors", floatfmt=".3g")
    late = ge_t[ge_t["update"] >= first_late]
    med = late.median(numeric_only=True)
    span = [f"{idx[0] + 1}-{idx[-1] + 1}" for idx in thirds]
    bias = lambda who: ", ".join(f"{n} {med[f'z bias {who}, {n}']:+.2f}" for n in STATES)
    text = (f"{', '.join(particle_arms)} ({late['run'].nunique()} runs, updates {first_late}-{int(ge_t['update'].max())}, "
            f"medians): the one-step errors of each update's GP on the executions of the best "
            f"policy so far have a standardized bias of {bias('best')} and an RMS of "
            f"{med['z rms best']:.2f} predicted spreads; on the new policy's, {bias('new')} and "
            f"{med['z rms new']:.2f}. On the best policy's own training episode: {bias('best in-sample')}, "
            f"RMS {med['z rms best in-sample']:.2f}; the GP keeps {med['best kept in data']:.0%} of that "
            f"episode among its training points. The predicted cost's error (predicted − executed) "
            f"on the best policy over steps {span[0]}, {span[1]}, {span[2]}: "
            + ", ".join(f"{med[f'cost error best, steps {s_}']:+.2f}" for s_ in span)
            + "; on the new policy: "
            + ", ".join(f"{med[f'cost error new, steps {s_}']:+.2f}" for s_ in span) + ". "
            + " ".join(
                f"Against the executions' Gaussian ({med[f'Gaussian of executions - executed, {who}']:+.2f} "
                f"from their mean cost) the {who} policy's prediction errs by "
                f"{med[f'split {who}, total']:+.2f}: {med[f'split {who}, mean']:+.2f} from the "
                f"predicted mean, {med[f'split {who}, spread']:+.2f} from the predicted spread, "
                f"{med[f'split {who}, rest']:+.2f} from both together."
                for who in ("best", "new"))
            + f" The predicted standard deviation over the executions' (steps {thirds[1][0] + 1}-{len(thirds[0]) + len(thirds[1]) + len(thirds[2])}, "
            f"median per update), best policy: "
            + ", ".join(f"{n} {med[f'std ratio best, {n}']:.2f}" for n in STATES)
            + "; new policy: " + ", ".join(f"{n} {med[f'std ratio new, {n}']:.2f}" for n in STATES) + "."
            + " The best policy's spread over the new policy's, executed: "
            + ", ".join(f"{n} {med[f'executed std best/new, {n}']:.2f}" for n in STATES)
            + "; predicted: " + ", ".join(f"{n} {med[f'predicted std best/new, {n}']:.2f}" for n in STATES) + ".")
    save_snippet(text, figures_dir, "car_ablation_gp_errors")
    print(text)
    if not overrides:      # docs/sigma-c.md reads these numbers in words: a change that falsifies
        # its reading fails here (one-step errors nearly unbiased; the spread, not the mean, most of
        # the error on the best policy; the best's spread over-predicted; the ranking of spreads)
        assert all(abs(med[f"z bias {w}, {n}"]) < 0.1 for w in ("best", "new") for n in STATES)
        assert med["split best, spread"] > abs(med["split best, mean"]) > 0
        assert min(med[f"std ratio best, {n}"] for n in STATES) > 1.2
        assert all(med[f"executed std best/new, {n}"] < 1 < med[f"predicted std best/new, {n}"]
                   for n in STATES)

    fig, (ax0, ax1, ax2) = plt.subplots(1, 3, figsize=(15, 4.2))
    t_axis = (np.arange(len(profiles["best"][0])) + 1) * DT
    for who, colour in (("best", "C0"), ("new", "C3")):
        P = np.array(profiles[who])
        q25, q50, q75 = np.percentile(P, [25, 50, 75], axis=0)
        ax0.plot(t_axis, q50, color=colour, label=f"{who} policy: median")
        ax0.fill_between(t_axis, q25, q75, color=colour, alpha=0.2, lw=0,
                         label=f"{who} policy: quartiles")
    ax0.axhline(0.0, color="k", lw=0.8)
    ax0.set_xlabel("time (s)")
    ax0.set_ylabel("predicted − executed cost per step")
    ax0.set_title(f"(a) per-step cost error, updates {first_late}-{int(ge_t['update'].max())}, "
                  f"{late['run'].nunique()} runs")
    ax0.legend(fontsize=8)
    x = np.arange(len(STATES))
    for i, (who, colour, label) in enumerate((("best", "C0", "best policy (executions)"),
                                             ("best in-sample", "C2", "best policy (its training episode)"),
                                             ("new", "C3", "new policy (executions)"))):
        ax1.bar(x + (i - 1) * 0.27, [med[f"z bias {who}, {n}"] for n in STATES], 0.27,
                color=colour, label=label)
    ax1.axhline(0.0, color="k", lw=0.8)
    ax1.set_xticks(x, ["$v_x$", "$v_y$", "$r$", "$v_w$"])
    ax1.set_ylabel("one-step error / predicted spread (median)")
    ax1.set_title("(b) the GP's one-step bias per state")
    ax1.legend(fontsize=8)
    x = np.arange(len(PARTS) + 1)
    for i, (who, colour) in enumerate((("best", "C0"), ("new", "C3"))):
        ax2.bar(x + (i - 0.5) * 0.38, [med[f"split {who}, {p_}"] for p_ in ("total",) + PARTS],
                0.38, color=colour, label=f"{who} policy")
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xticks(x, ["total", "predicted\nmean", "predicted\nspread", "both"])
    ax2.set_ylabel("predicted − executions' Gaussian cost (median)")
    ax2.set_title("(c) the cost error split")
    ax2.legend(fontsize=8)
    fig.suptitle(f"Each update's dynamics GP on the best policy so far and on its new policy "
                 f"(Σc, simulation; arm {', '.join(particle_arms)})", fontsize=10)
    fig.tight_layout()
    save_figure(fig, figures_dir, "fig_ablation_gp_errors")
ge_t

# %% [markdown]
# ## Which learner keeps learning
# The rule, fixed before the numbers: an arm keeps learning when no run's curve rises by more
# than `rise_se` SE from its best update to its last and its last policy is below the prior by
# more than 2 SE (paired over runs); of those, the one with the lowest last-update cost. The
# text below is generated from the summary table (`docs/sigma-c.md` quotes it).

# %%
keeps = summary[(summary[f"runs rising > {rise_se:g} SE"] == 0) & (summary["prior - last (SE)"] > 2)]
chosen = keeps.sort_values("last").iloc[0]["arm"] if len(keeps) else None
cols = ["arm", "prior", "best (mean of runs' best)", "last", "prior - last (SE)",
        "rise best→last, mean", "largest rise best→last (SE)", "largest rise best→last (% of best)",
        f"runs rising > {rise_se:g} SE", "inside ±2 std, last"]
lines = [f"{n_runs} runs per arm, {int(summary['updates'].iloc[0])} updates, "
         f"{int(summary['executions'].iloc[0])} executions of every policy (Σc, simulation).", "",
         summary[cols].to_markdown(index=False, floatfmt=".3g"), ""]
if chosen is None:
    lines.append(f"No arm keeps learning by the rule (no run rising more than {rise_se:g} SE from "
                 "its best update to its last, the last policy more than 2 SE below the prior).")
else:
    lines.append(f"By the rule (no run rising more than {rise_se:g} SE from its best update to its "
                 f"last, the last policy more than 2 SE below the prior, then the lowest last "
                 f"cost), the learner that keeps learning is **{chosen}**; "
                 f"{len(keeps)} of {len(summary)} arms pass the rule.")
by = summary.set_index("arm")
best_col, rise_col = "best (mean of runs' best)", "rise best→last, mean"
rising = f"runs rising > {rise_se:g} SE"
if {"reference", "noise"} <= set(by.index):
    ref, noi = by.loc["reference"], by.loc["noise"]
    lines += ["", f"The reference PILCO's predictions hold {ref['inside ±2 std, last']:.0%} of the "
              f"executed states inside their ±2 std at the last update; with the learned noise "
              f"propagated, {noi['inside ±2 std, last']:.0%}. Its last policy costs "
              f"{noi['last']:.3g} against the reference's {ref['last']:.3g} (best updates "
              f"{noi[best_col]:.3g} and {ref[best_col]:.3g}). The arms end above their runs' best "
              f"update by {summary[rise_col].min():.2g} to {summary[rise_col].max():.2g} on "
              f"average; {int(summary[rising].sum())} of {n_runs * len(summary)} runs rise by "
              f"more than {rise_se:g} SE of their paired executions."]
rr = pd.DataFrame(rise_rows)
counted = rr[rr["rise (SE)"] > rise_se]
if len(counted):
    small = counted.sort_values("rise (% of best)").iloc[0]
    lines += ["", f"With {int(summary['executions'].iloc[0])} executions on common draws the paired "
              f"SE is small: the smallest rise that the rule counts is {small['rise (% of best)']:.1f} % "
              f"of the run's best cost ({small['arm']}, run {int(small['run'])}: "
              f"{small['rise (SE)']:.1f} SE); {int((counted['rise (% of best)'] < 5).sum())} of the "
              f"{len(counted)} counted rises are below 5 %."]
save_snippet("\n".join(lines), figures_dir, "car_ablation")
print("\n".join(lines))
# a bug, not a finding, if it fails: every arm's runs have their updates and executions, and the
# rule's choice is an arm that passes it
assert all(r.n_updates == configs[a].n_iter and r.curve.shape[1] == configs[a].n_eval
           for a, rs in runs.items() for r in rs), "a run without its updates or executions"
assert chosen is None or chosen in set(keeps["arm"]), "the chosen arm does not pass the rule"
