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
# # Lab read-along 1 — a hidden effect, found and added: the error falls
#
# (No paper figure: this is the lab's own. Writes the Fig `figures/lab_hidden_effect` and the
# Table `figures/lab_hidden_effect_ranking`.)
#
# **Claim (the lab issue, "tests on data with a hidden effect").** Users compare a model with
# measurements, see where it fails, learn which physical effect is missing, add it and watch the
# error fall. Here the "measurements" are generated: the truth is the project's simulator
# (Σs) with one library effect switched on at a stated strength — by default a steering servo
# lag of $\tau = 0.15$ s that Σs does not have — driven in closed loop, written in the DART raw
# format and read back through the logging adapter, split by whole log. The nominal model is
# Σs. Recorded at the end (the claims ledger, `drift.claims`): the hidden effect ranks first and
# is adopted, its parameter is recovered within 15 % with a 95 % interval containing the truth
# (calibrated through the data chain, section 6), and the adopted model's held-out k-step error
# is within 10 % of the true model's and at least 3× below the nominal's, both beyond noise (the
# end of a paired block-bootstrap 95 % interval of the error ratio, section 7).
# A user-defined effect (written below in under 20 lines) is ranked like the built-in ones.

# %% tags=["parameters"]
figures_dir = "../figures"
hidden = "servo_lag"
hidden_values = {"tau": 0.15}
seed = 0
n_train = 3
n_heldout = 2
duration_s = 20.0
horizon = 10
fit_params = ["tire_d_front", "tire_d_rear", "motor_force"]
n_boot = 200
refit_adopted = False         # True (the lab's default): the adopted effects re-fitted in
                              # the later rounds; the committed loop predates it
n_calib = 8                   # bootstrap replicates of the chain-calibrated interval (section 6)
candidate_names = []          # library effects to rank; empty: every library effect not in the model
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import time

import numpy as np
import matplotlib.pyplot as plt
import pandas as pd

from drift.lab import signatures
from drift.lab.store import stored_greedy
from drift.lab.predict import predict
from drift.lab.compare import compare, wide_table
from drift.lab.generate import hidden_effect_dataset
from drift.lab.rank import REFERENCE, combine
from drift.plotting import save_figure, save_table, use_style
from drift.vehicle import Effect, Param, sigma_s

use_style()
t0 = time.perf_counter()
data = hidden_effect_dataset({hidden: hidden_values}, seed=seed, noise="low", n_train=n_train,
                             n_heldout=n_heldout, duration_s=duration_s)
truth = data.oracle_model
nominal = sigma_s().without_effect(hidden) if sigma_s().has_effect(hidden) else sigma_s()
train, held = combine(data.train), combine(data.heldout)
print(f"{len(data.train)} training and {len(data.heldout)} held-out logs, "
      f"{len(train)} + {len(held)} rows at 20 Hz ({time.perf_counter() - t0:.1f} s)")
print("truth:", truth.effect_names, " nominal:", nominal.effect_names)

# %% [markdown]
# ## 1. Compare: the nominal model against the held-out logs
# k-step-ahead predictions (every model's hidden states initialized the same stated way:
# `drift.lab.predict`) and free simulation from the logged inputs. The true model is shown as
# the floor the noise sets (the oracle).

# %%
horizons = tuple(sorted({1, 5, horizon, 20}))
preds = {"nominal": predict(nominal, held, horizons), "truth (oracle)": predict(truth, held, horizons)}
table = compare(held, preds)
wide_table(table, "rmse")

# %% [markdown]
# ## 2. Before fitting: can these logs tell the candidate effects apart?
# Each effect's signature is the change in the k-step predictions it causes, after removing
# what re-fitting the base parameters can absorb; `identifiable` is the part that remains.
# Pairs whose signatures point the same way are flagged, with the manoeuvre that would
# separate them.

# %%
sig = signatures(nominal, data.train, base_params=fit_params, horizon=horizon)
display_sig = sig.table[["effect", "strength", "identifiable"]].round(3)
display_sig

# %%
sig.inseparable

# %% [markdown]
# ## 3. A user-defined effect, ranked like the built-in ones
# The extension point of `drift.vehicle.effects`: subclass `Effect`, declare the parameters
# with units and bounds, override one hook. Here: Coulomb friction in the drivetrain.

# %%
class DrivetrainFriction(Effect):
    """Coulomb friction torque in the drivetrain, T = T0 tanh(omega / omega0)."""

    name = "drivetrain_friction"
    params = (Param("torque", "N m", 0.005, 1e-5, 0.5, "Coulomb drivetrain torque"),
              Param("omega0", "rad/s", 5.0, 0.1, 100.0, "smoothing wheel speed"))

    def resistance(self, v, q, B):
        return 0.0, 0.0, v.torque * B.tanh(q.x.omega / v.omega0)


# %% [markdown]
# ## 4. Rank, adopt, re-rank: the greedy loop
# Every candidate (the library's effects not in the model, plus the user's) is added to the
# model, fitted together with the base parameters on the training logs (multiple shooting over
# `horizon` steps, the same windows for all), and scored on the held-out logs. Adoption needs
# both a held-out error drop of at least 10 % with a bootstrap interval above zero and
# ΔBIC < 0. The loop stops when no candidate passes.

# %%
from drift.vehicle import EFFECTS

library = [n for n in EFFECTS if n not in nominal.effect_names]
candidates = [EFFECTS[n] for n in (candidate_names or library)] + [DrivetrainFriction()]
t0 = time.perf_counter()
# through the result store (drift.lab.store): the committed loop when its inputs are the same
history = stored_greedy(nominal, data.train, data.heldout, candidates, fit_params=fit_params,
                        horizon=horizon, n_boot=n_boot, rng_seed=seed,
                        refit_adopted=refit_adopted)
print(f"greedy loop: {time.perf_counter() - t0:.1f} s")
history.summary()

# %%
first = history.rankings[0]
cols = ["effect", "rank", "heldout_error", "error_drop", "drop_lower95", "drop_upper95",
        "delta_bic", "rank_first_freq", "health", "adopted", "parameters"]
save_table(first.table[cols], figures_dir, "lab_hidden_effect_ranking")
print(first.verdict)
first.table[cols]

# %% [markdown]
# ## 5. The error falls where it should
# Held-out k-step RMSE per state for the nominal model, the nominal model with its base
# parameters re-fitted, the adopted model and the truth; and a held-out stretch of the
# yaw rate and lateral velocity, measured and predicted.

# %%
adopted_model = history.model
models = {"nominal": nominal, "re-fit only": first.fits[REFERENCE].model,
          "adopted": adopted_model, "truth (oracle)": truth}
k_preds = {name: predict(m, held, (horizon,), free=False) for name, m in models.items()}
k_table = wide_table(compare(held, k_preds), "rmse")
k_table

# %%
states = ["vx", "vy", "r", "omega"]
units = {"vx": "m/s", "vy": "m/s", "r": "rad/s", "omega": "rad/s"}
rmse = compare(held, k_preds)
rmse_train = compare(train, {name: predict(m, train, (horizon,), free=False)
                             for name, m in models.items()})
ranked = first.table[first.table["rank"] > 0].sort_values("rank")
oracle_sq = ((k_preds["truth (oracle)"][horizon][states].to_numpy() - held[states].to_numpy())
             / first.fits[REFERENCE].scale.to_numpy()) ** 2
oracle_error = float(np.sqrt(np.nanmean(oracle_sq)))     # on the ranking's normalized scale
fig = plt.figure(figsize=(15, 6.6))
grid = fig.add_gridspec(2, 4, height_ratios=[1, 1], hspace=0.5, wspace=0.3)
# the ranking: held-out error of the nominal model re-fitted with each candidate
ax = fig.add_subplot(grid[0, :2])
colors = ["tab:green" if a else "0.6" for a in ranked["adopted"]]
ax.barh(np.arange(len(ranked)), ranked["heldout_error"], color=colors)
ax.set_yticks(np.arange(len(ranked)), [f"{int(r)}. {e}" + (" (hidden)" if e == hidden else "")
                                       for r, e in zip(ranked["rank"], ranked["effect"])])
ax.invert_yaxis()
ax.axvline(first.errors[REFERENCE], color="k", ls="--", lw=0.9, label="nominal, re-fitted (no new effect)")
ax.axvline(oracle_error, color="tab:blue", ls=":", lw=1.2, label="truth (oracle)")
ax.set_xlabel(f"held-out {horizon}-step error, normalized per state (dimensionless)")
ax.set_title("1. the ranking: each candidate added and fitted (green: adopted by the rule)", loc="left")
ax.legend(fontsize=7, loc="upper right")
# a held-out stretch of r and vy, measured and predicted
ep = held["episode"].iloc[0]
rows = (held["episode"] == ep).to_numpy()
t = held.loc[rows, "t"].to_numpy()
for col, s_, tag in zip((2, 3), ("r", "vy"), ("2a", "2b")):
    ax = fig.add_subplot(grid[0, col])
    ax.plot(t, held.loc[rows, s_], color="0.6", lw=2.4, label="measured")
    for name in ("nominal", "adopted"):
        ax.plot(t, k_preds[name][horizon].loc[rows, s_], lw=0.9, label=f"{name}, {horizon}-step")
    ax.set_xlim(t[0] + 2.0, t[0] + 8.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{s_} ({units[s_]})")
    ax.set_title(f"{tag}. held-out {s_}", loc="left")
    if s_ == "r":
        ax.legend(fontsize=7)
# the error falls: k-step RMSE per state
x = np.arange(len(models))
for col, s_ in enumerate(states):
    ax = fig.add_subplot(grid[1, col])
    for offset, tab, label in ((-0.2, rmse_train, "train"), (0.2, rmse, "held-out")):
        vals = [tab[(tab.model == m) & (tab.state == s_)]["rmse"].iloc[0] for m in models]
        ax.bar(x + offset, vals, width=0.4, label=label)
    ax.set_xticks(x, list(models), rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(f"RMSE ({units[s_]})")
    ax.set_title(f"3{'abcd'[col]}. {s_}: {horizon}-step RMSE", loc="left")
    if col == 0:
        ax.legend(fontsize=7)
unit_of = {q.name: q.unit for q in EFFECTS[hidden].params}
adopted_text = ", ".join(history.adopted) or "nothing"
values = "; ".join(f"{p_} = {first.fits[hidden].values[f'{hidden}.{p_}']:.4g} {unit_of[p_]}"
                   for p_ in hidden_values) if first.adopted == hidden else ""
truth_text = ", ".join(f"{k} = {v:g} {unit_of[k]}" for k, v in hidden_values.items())
fig.suptitle(f"Logs with a hidden {hidden} ({truth_text}) "
             f"in the lab's nominal car model (drift.vehicle.sigma_s without {hidden}; not the paper's Σs);\nthe lab adopts {adopted_text}" + (f" ({values})" if values else "")
             + ": the held-out error falls to the truth's", fontsize=10)
fig.subplots_adjust(top=0.86)
save_figure(fig, figures_dir, "lab_hidden_effect")

# %% [markdown]
# ## 6. How sure: the interval calibrated through the data chain
# The fit's own interval (cluster-robust Gauss-Newton) reflects the noise of these logs only.
# The logs went through a chain the model does not contain — closed-loop driving, motion
# capture, velocities differentiated from the pose, encoder steps, clock alignment — and that
# chain biases the best fit (on the acceptance suite's data by up to 5 %, more than the noise
# interval's width). `calibrate_fit` runs the chain: new training logs of the *fitted* model
# through the same driver recipes, sensor model and adapter (`Chain.of_generated`), re-fitted
# by the same estimator; the replicates' mean offset is the bias, their spread the
# uncertainty. With new drives (`same_drive=False`) the interval covers what a repeated
# experiment would vary; with the same drives (the default) the bias is that of *these*
# drives, and the corrected values make the calibrated model. For real logs the chain would be
# the simulated car's sensor model, an approximation of the real recorder.

# %%
from drift.lab.calibrate import Chain, calibrate_fit

adopted = first.adopted
res = first.fits[hidden] if hidden in first.fits else None
assert res is not None, f"{hidden} was not among the candidates ranked"
t1 = time.perf_counter()
calibration, interval = calibrate_fit(res, Chain.of_generated(data), n_boot=n_calib, seed=seed)
print(f"{interval.n_used} + {calibration.n_used} replicates ({interval.health}; "
      f"{calibration.health}), {time.perf_counter() - t1:.1f} s")
cal_table = interval.table()[["value", "lower95", "upper95", "noise_lower95", "noise_upper95"]]
cal_table["corrected (same drives)"] = pd.Series(calibration.corrected)
cal_table

# %%
from drift.lab.confusion import heldout_error

scoring = {"horizon": horizon}        # the ranking's scale and horizon
calibrated_error = (heldout_error(first, calibration.model, data.heldout, scoring)
                    if calibration.model is not None else np.nan)
print(f"held-out {horizon}-step error: fitted {hidden} model "
      f"{heldout_error(first, res.model, data.heldout, scoring):.4f}, calibrated "
      f"{calibrated_error:.4f}, truth {heldout_error(first, truth, data.heldout, scoring):.4f}")

# %% [markdown]
# ## 7. The claims, recorded
# In the claims ledger (`figures/claims/lab_hidden_effect.csv`), each verdict computed from the
# measured value and the threshold; `check_claims` is False for smoke runs (rows marked `smoke`).

# %%
summary = {"adopted": list(history.adopted), "nominal_error": first.nominal_error,
           "refit_error": first.errors[REFERENCE],
           "adopted_error": first.errors[adopted] if adopted else np.nan}
summary["oracle_error"] = oracle_error
summary["calibrated_error"] = calibrated_error
for p, true in hidden_values.items():
    flat = f"{hidden}.{p}"
    summary[flat] = (res.values[flat], interval.lower[flat], interval.upper[flat], true)
    summary[f"{flat} (noise-only interval)"] = (res.lower[flat], res.upper[flat])
summary

# %%
from drift.claims import Ledger

assert np.isfinite(summary["nominal_error"]) and np.isfinite(summary["oracle_error"])
assert hidden not in nominal.effect_names, "the nominal model already has the hidden effect"
ledger = Ledger("lab_hidden_effect", figures_dir, full=check_claims)
item, fig = "lab: a hidden effect", "lab_hidden_effect.png"
words = ("Users compare a model with measurements, see where it fails, learn which physical effect "
         "is missing, add it and watch the error fall")
ledger.claim("lab_hidden.ranks_first", item, words, str(first.table.iloc[0]["effect"]), "==", hidden,
             kind="lab", what="the candidate ranked first", figure="lab_hidden_effect_ranking.md")
ledger.claim("lab_hidden.adopted", item, words, adopted or "nothing", "==", hidden,
             kind="lab", what="the effect the rule adopts (drop ≥ 10 %, interval > 0, ΔBIC < 0)", figure=fig)
for p, true in hidden_values.items():
    value, lo, hi, _ = summary[f"{hidden}.{p}"]
    ledger.claim(f"lab_hidden.{p}_within_15pct", item, words, abs(value - true) / true, "<=", 0.15,
                 kind="lab", what=f"|fitted {hidden}.{p} − truth| / truth", note=f"fitted {value:.4g}, truth {true:g}",
                 figure="lab_hidden_effect_ranking.md")
    ledger.claim(f"lab_hidden.{p}_interval_covers", item, words, true, "between", (lo, hi),
                 kind="lab", what=f"the true {hidden}.{p}, against the 95 % interval calibrated through the data chain",
                 figure="lab_hidden_effect_ranking.md")
# The two error comparisons pass only beyond noise, as the lab's other model comparisons: each
# model's held-out error per row is the ranking's (the row's squared error normalized by the
# re-fit's per-state scale, averaged over the states, its root), and the ratios of the models'
# errors get a paired block-bootstrap 95 % interval (`drift.lab.bootstrap`, blocks of 2k rows
# inside one log, the same blocks for every model). "Within 10 % of the truth's": the interval's
# upper end of adopted / truth at most 1.10; "at least 3× below the nominal's": the lower end of
# nominal / adopted at least 3.
from drift.lab.bootstrap import block_rows, claim_bound, paired_block_bootstrap

scale = first.fits[REFERENCE].scale[states].to_numpy()
row_error = {name: np.sqrt(np.mean(((k_preds[name][horizon][states].to_numpy()
                                     - held[states].to_numpy()) / scale) ** 2, axis=1))
             for name in ("nominal", "adopted", "truth (oracle)")}
boot = paired_block_bootstrap(row_error, held["episode"].to_numpy(), rng=np.random.default_rng(0),
                              n_boot=2000, block=block_rows(horizon), states=("normalized",))
vs_oracle, vs_nominal = boot.ratio("adopted", "truth (oracle)"), boot.ratio("nominal", "adopted")
print(pd.concat([vs_oracle, vs_nominal]).round(4).to_string(index=False))
ratio_name = {"adopted": "adopted model", "oracle": "truth", "nominal": "nominal model"}
note_name = {"adopted": "adopted", "oracle": "truth", "nominal": "nominal"}
for claim_id, ratio, op, threshold, end, (a, b) in (
        ("lab_hidden.error_vs_oracle", vs_oracle, "<=", 1.10, "upper", ("adopted", "oracle")),
        ("lab_hidden.error_vs_nominal", vs_nominal, ">=", 3.0, "lower", ("nominal", "adopted"))):
    bound, note = claim_bound(ratio, op[0])
    ledger.claim(claim_id, item, words, bound, op, threshold,
                 kind="lab", what=f"{end} end of the 95 % interval of the held-out {horizon}-step error "
                                  f"ratio {ratio_name[a]} / {ratio_name[b]} (paired block bootstrap)",
                 note=note.split("; ")[0] + f"; held-out errors on the ranking's scale "
                      f"{summary[f'{a}_error']:.4f} ({note_name[a]}), {summary[f'{b}_error']:.4f} "
                      f"({note_name[b]})", figure=fig)
ledger.table()
