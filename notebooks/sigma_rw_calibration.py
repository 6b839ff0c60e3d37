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
# # Σrw — a simulator calibrated to the real DART logs (it stands in for the real car)
#
# **Context (paper §IV, Algorithm 1; the real-car issue).** In the paper $\Sigma_{rw}$ is the real
# car. No car is attached to this project, so $\Sigma_{rw}$ is **a simulator calibrated to measured
# logs of a real small car** (the DART JetRacer, `dart-jetracer`, registered in
# `data/registry.csv`): every "real-world" result downstream is on this simulator, not on a car.
# It has physical effects $\Sigma_c$ lacks (latency, load transfer, a floor friction scale, a
# motor deadband).
#
# **What is fitted** (`drift.realworld.calibrate`, multiple shooting with `drift.lab.fit.fit`):
# stage 1 on the lab and rubbery floors (tire curves, motor, resistances, steering map, servo lag,
# latency, wheel inertia), stage 2 on the tape-and-tiles floor of the drift runs (its friction
# scale, friction-ellipse weight, CoM height, longitudinal tire curve), the drift run weighted
# and fitted over 2 s windows. **Split by whole file**: train = 2 tire-model runs, 4 rubbery-floor
# circles, free-driving runs 1–2 (stage 1), 2 tape-and-tiles circles and the drift run
# `drifting_clockwise` (stage 2); validation = free-driving runs 3–4 and the drift run
# `drifiting_some_more`.
#
# **Claims recorded at the end** (the claims ledger, `drift.claims`). (i) On the held-out drift
# run and free driving, Σrw's k-step error per state is reported against persistence ("no
# change") and against Σc's nominal model (the simulator before calibration); claimed: Σrw beats
# both in every state at every horizon, one step and free run included, on every held-out file,
# beyond noise: the upper end of the 95 % interval of each RMSE ratio (a paired block bootstrap
# over the rows, `drift.lab.bootstrap`) below 1.
# (ii) The target: driven open loop by the logged commands of the two drift runs, Σrw settles into a steady drift
# whose mean vx, |vy|, r, wheel surface speed and sideslip are within 15 % of the logged means
# (the logged means are in `table_sigma_rw_steady_drift`).
#
# **Figures and tables written** (`figures/`): Fig `fig_sigma_rw_validation` (held-out k-step error
# per state against persistence), Table `table_sigma_rw_validation`, Table
# `table_sigma_rw_validation_intervals` (each RMSE ratio's 95 % interval), Table
# `table_sigma_rw_steady_drift`; and the calibration `data/calibration/sigma_rw.json` that
# `drift.simcar.sigma_rw` reads.

# %% tags=["parameters"]
figures_dir = "../figures"
calibration_out = "../data/calibration/sigma_rw.json"   # "" : do not write the calibration
k_fit = 10
stride = 40
k_fit_drift = 40
stride_drift = 10
drift_weight = 12
n_starts = 2
max_nfev = 12
near_share = 0.25
near_rows_needed = 200
claim_boot = 2000             # bootstrap replicates of each RMSE ratio's interval
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import time

import numpy as np
import pandas as pd
import matplotlib.pyplot as plt

from drift.lab import signatures
from drift.realworld.calibrate import (STEADY_TOLERANCE, calibrate_sigma_rw, default_split,
                                       load_logs)
from drift.plotting import save_figure, save_snippet, save_table, use_style
from drift.simcar import sigma_rw

use_style()
t0 = time.perf_counter()
train_paths, validation_paths = default_split()
logs = load_logs(train_paths + validation_paths)
short = lambda rel: rel.split("/")[1][:2] + ":" + rel.rsplit("_", 1)[-1].replace(".csv", "")
pd.DataFrame({"file": [short(p) for p in train_paths + validation_paths],
              "role": ["train"] * len(train_paths) + ["validation"] * len(validation_paths),
              "rows (20 Hz)": [len(logs[p]) for p in train_paths + validation_paths]})

# %% [markdown]
# ## Which of Σrw's extra effects these logs can identify
#
# The lab's identifiability check (`drift.lab.signatures`) on the stage-2 training logs: for each
# effect Σrw has beyond Σs, the part of its signature that re-fitting the base parameters
# (peak lateral friction, motor force) cannot absorb (1 = fully identifiable), and pairs that these
# logs cannot separate.

# %%
from drift.vehicle import sigma_s

floor_train = [logs[p] for p in train_paths if "tape" in p]
sig = signatures(sigma_s(), floor_train, ["servo_lag", "latency", "load_transfer",
                                          "friction_change", "motor_deadband"])
sig.table.round(3)

# %%
sig.inseparable

# %% [markdown]
# ## The two-stage fit

# %%
cal = calibrate_sigma_rw({p: logs[p] for p in train_paths}, {p: logs[p] for p in validation_paths},
                         k_fit=k_fit, stride=stride, k_fit_drift=k_fit_drift,
                         stride_drift=stride_drift, drift_weight=drift_weight, n_starts=n_starts,
                         max_nfev=max_nfev)
print(f"calibration: {time.perf_counter() - t0:.0f} s")
fitted = cal.fitted_table()
fitted["rel_width95"] = (fitted.upper95 - fitted.lower95) / fitted.value.abs()
fitted.round(4)

# %% [markdown]
# A 95 % interval wider than the value itself (`rel_width95 > 1`) marks a parameter these logs do
# not pin down on its own (it trades with another one); such values are kept as fitted but not
# read as measurements.

# %%
print("not identified individually:", list(fitted[fitted.rel_width95 > 1].parameter))
print({s: (r.health, r.flags) for s, r in cal.fits.items()})
print("process noise per 0.05 s step:", {k: round(v, 4) for k, v in cal.process_noise.items()})
if calibration_out:
    print("written:", cal.write(calibration_out))

# %% [markdown]
# ## Validation error per state and horizon (held-out files) against persistence

# %%
val = cal.validation.copy()
val["file"] = val.file.map(short)
table = val[["file", "surface", "horizon", "state", "unit", "rmse", "rmse_persistence", "ratio", "n"]]
save_table(table, figures_dir, "table_sigma_rw_validation")
table.pivot_table(index=["file", "horizon"], columns="state", values="ratio", sort=False).round(3)

# %% [markdown]
# The same table for Σc's nominal model, the simulator before any calibration (with a neutral
# floor friction scale, `friction_change.mu_scale = 1`, so that Σrw's per-floor rule applies to
# it unchanged): what the calibration bought on the held-out files.

# %%
from drift.realworld.calibrate import validation_table
from drift.vehicle.worlds import sigma_c

nominal_val = validation_table(sigma_c().model.with_effect("friction_change", mu_scale=1.0),
                               {p: logs[p] for p in validation_paths})
nominal_val["file"] = nominal_val.file.map(short)
val = val.merge(nominal_val[["file", "horizon", "state", "rmse"]].rename(columns={"rmse": "rmse_sigma_c"}),
                on=["file", "horizon", "state"], how="left")
val.pivot_table(index=["file", "horizon"], columns="state", values="rmse_sigma_c", sort=False).round(3)

# %%
files = list(dict.fromkeys(val.file))
states = ["vx", "vy", "r", "omega"]
fig, axes = plt.subplots(len(files), 4, figsize=(11, 2.4 * len(files)), squeeze=False)
for i, f in enumerate(files):
    for j, s in enumerate(states):
        ax = axes[i, j]
        part = val[(val.file == f) & (val.state == s)]
        x = np.arange(len(part))
        ax.plot(x, part.rmse, "o-", label="Σrw (calibrated simulator)")
        ax.plot(x, part.rmse_sigma_c, "^-.", color="tab:green", label="Σc nominal (not calibrated)")
        ax.plot(x, part.rmse_persistence, "s--", label="persistence (no change)")
        ax.set_xticks(x)
        ax.set_xticklabels([str(h) for h in part.horizon])
        ax.set_title(f"{f}: {s}", fontsize=8, loc="left")
        ax.set_ylabel(f"RMSE ({part.unit.iloc[0]})")
        if i == len(files) - 1:
            ax.set_xlabel("horizon (steps of 0.05 s)")
handles, labels = axes[0, 0].get_legend_handles_labels()
fig.legend(handles, labels, loc="upper center", ncol=3, fontsize=8, frameon=False,
           bbox_to_anchor=(0.5, 0.965))
fig.suptitle("Σrw is a simulator calibrated to real DART logs, not the real car: held-out k-step "
             "error against Σc's nominal model and persistence (rows: held-out files)", fontsize=9)
fig.tight_layout(rect=(0, 0, 1, 0.94))
save_figure(fig, figures_dir, "fig_sigma_rw_validation")

# %% [markdown]
# ## Steady drift: Σrw driven by the drift runs' logged commands

# %%
steady = cal.steady.copy()
steady["file"] = steady.file.map(short)
save_table(steady, figures_dir, "table_sigma_rw_steady_drift")
steady.round(3)

# %% [markdown]
# ### Process noise against the logs' spread in steady drift
#
# The process noise is the one-step residual spread, measurement noise included: an upper bound.
# Here the stochastic Σrw (two seeds) is driven by each drift run's commands; the standard
# deviation of each state over the steady rows is set beside the log's (information, not a claim).

# %%
from drift.realworld.calibrate import steady_rows

world = sigma_rw(cal.to_json())
spread = []
for rel in [p for p in train_paths + validation_paths if "/81_drifting" in p]:
    d = logs[rel].reset_index(drop=True)
    rows = steady_rows(d)
    U = d[["delta_cmd", "throttle_cmd"]].to_numpy()
    x0 = {n: float(d[n].iloc[0]) for n in ("vx", "vy", "r", "omega")}
    spread.append({"file": short(rel), "source": "log",
                   **{s: float(d[c][rows].std()) for s, c in
                      (("vx", "vx"), ("vy", "vy"), ("r", "r"), ("wheel_speed", "wheel_speed"))}})
    for seed in range(2):
        tr = world.simulate(x0, U[:-1], np.random.default_rng(seed), substeps=20)
        spread.append({"file": short(rel), "source": f"Σrw seed {seed}",
                       "vx": float(np.std(tr.vx[rows])), "vy": float(np.std(tr.vy[rows])),
                       "r": float(np.std(tr.r[rows])),
                       "wheel_speed": float(np.std(np.abs(tr.omega[rows]) * world.model.params.wheel_radius))})
pd.DataFrame(spread).round(3)

# %% [markdown]
# ## Where the logs are, against the car studies' drift target
# Σrw stands in for the car in Figs 1, 8 and 9 at the drift target of the car studies (Σs's drift
# equilibrium at R = 0.8 m, `drift.studies.car_sim.drift_target`). It was calibrated on the DART
# logs; the question is whether they go where the target is. Per log (training and held-out):
# the speed, the sideslip and the turn radius V/|r| of its rows, and the rows near the target —
# speed, sideslip and radius all within `near_share` of the target's (a drift, not a fast turn). To measure Σrw's k-step error at
# the target the logs need `near_rows_needed` such rows (10 s at 20 Hz), fixed before counting.

# %%
from drift.studies import car_sim

target = car_sim.drift_target(car_sim.CarStudyConfig())
V_t = float(np.hypot(target.vx, target.vy))
R_t = V_t / abs(target.r)
beta_t = float(np.arctan2(abs(target.vy), target.vx))
where = []
for rel, d in logs.items():
    V = np.hypot(d.vx, d.vy).to_numpy()
    r = d.r.to_numpy()
    turning = np.abs(r) > 0.5
    R = np.where(turning, V / np.maximum(np.abs(r), 1e-9), np.inf)
    beta = np.abs(np.arctan2(d.vy, d.vx)).to_numpy()
    near = ((np.abs(V / V_t - 1) <= near_share) & (np.abs(R / R_t - 1) <= near_share)
            & (np.abs(beta / beta_t - 1) <= near_share))
    at_speed = np.abs(V / V_t - 1) <= near_share
    where.append({"file": short(rel), "rows": len(d), "speed max (m/s)": float(np.nanmax(V)),
                  "speed 95 % (m/s)": float(np.nanquantile(V, 0.95)),
                  "sideslip 95 % (deg)": float(np.nanquantile(np.degrees(np.abs(np.arctan2(d.vy, d.vx))), 0.95)),
                  "radius median while turning (m)": float(np.nanmedian(R[turning])) if turning.any() else np.nan,
                  "sideslip max at the target's speed (deg)": float(np.degrees(beta[at_speed].max())) if at_speed.any() else np.nan,
                  "rows near the target": int(near.sum())})
where = pd.DataFrame(where)
save_table(where, figures_dir, "table_sigma_rw_target_coverage", floatfmt=".3g")
n_near = int(where["rows near the target"].sum())
slip_at_speed = float(np.nanmax(where["sideslip max at the target's speed (deg)"]))
text = (f"The car studies' drift target: speed {V_t:.2f} m/s, sideslip "
        f"{np.degrees(np.arctan2(abs(target.vy), target.vx)):.0f}°, radius {R_t:.2f} m. The DART logs Σrw "
        f"was calibrated on reach {where['speed max (m/s)'].max():.2f} m/s at most (95 % of their rows "
        f"below {where['speed 95 % (m/s)'].max():.2f} m/s in every log); {n_near} of "
        f"{int(where['rows'].sum())} rows have speed, sideslip and radius all within {near_share:.0%} of "
        f"the target's (`table_sigma_rw_target_coverage.md`; at the target's speed the logs' sideslip "
        f"reaches {slip_at_speed:.0f}° at most), "
        + ("too few to measure Σrw's k-step error there: Figs 1, 8 and 9 run Σrw outside the region "
           "its calibration covers, where nothing shows that it stands in for a car."
           if n_near < near_rows_needed else "enough to measure Σrw's k-step error there."))
save_snippet(text, figures_dir, "sigma_rw_target")
print(text)
where

# %% [markdown]
# ## Could the target move into the logs' region?
# The car studies' target is Σs's own drift equilibrium (the simple model's, as the paper's
# optimal control needs it) at the studies' throttle (full throttle, as in the DART drift runs);
# the radius is the free choice ("drifting with other trajectory radii was also successfully
# accomplished"). Σs's equilibria from the DART drift runs' radius (their steady drift,
# `table_sigma_rw_steady_drift.md`) to the paper's 0.8 m: for each, its speed and sideslip and
# the log rows near it by the rule above (`near_share`, `near_rows_needed`, fixed before
# counting). A target with enough rows near it is one where Σrw's error can be measured.

# %%
def near_rows(tgt):
    V0 = float(np.hypot(tgt.vx, tgt.vy))
    R0, b0 = V0 / abs(tgt.r), float(np.arctan2(abs(tgt.vy), tgt.vx))
    n = 0
    for d in logs.values():
        V = np.hypot(d.vx, d.vy).to_numpy()
        r = d.r.to_numpy()
        R = np.where(np.abs(r) > 0.5, V / np.maximum(np.abs(r), 1e-9), np.inf)
        beta = np.abs(np.arctan2(d.vy, d.vx)).to_numpy()
        n += int(np.sum((np.abs(V / V0 - 1) <= near_share) & (np.abs(R / R0 - 1) <= near_share)
                        & (np.abs(beta / b0 - 1) <= near_share)))
    return V0, R0, b0, n


log_radii, log_speeds = [], []              # the DART drift runs' steady radius V / |r|, speed V
for _, g in steady.groupby("file"):
    q = g.set_index("quantity")["logged"]
    log_speeds.append(float(np.hypot(q["vx"], q["vy_abs"])))
    log_radii.append(round(log_speeds[-1] / abs(q["r"]), 2))
cand_rows = []
radii = sorted(set(log_radii) | {0.4, 0.5, 0.6, 0.8})
for R in radii:
    for th in (car_sim.CarStudyConfig().throttle,):
        try:
            tgt = car_sim.drift_target(car_sim.CarStudyConfig(radius=R, throttle=th))
        except Exception as exc:                 # no drift equilibrium of Σs there
            cand_rows.append({"radius (m)": R, "throttle": th, "speed (m/s)": np.nan,
                              "sideslip (deg)": np.nan, "log rows near it": 0,
                              "equilibrium": f"none ({type(exc).__name__})"})
            continue
        V0, R0, b0, n = near_rows(tgt)
        cand_rows.append({"radius (m)": R, "throttle": th, "speed (m/s)": V0,
                          "sideslip (deg)": np.degrees(b0), "log rows near it": n,
                          "equilibrium": "Σs drift"})
candidates = pd.DataFrame(cand_rows)
save_table(candidates, figures_dir, "table_sigma_rw_target_candidates", floatfmt=".3g")
top = candidates.sort_values("log rows near it", ascending=False).iloc[0]
text = (f"Of Σs's drift equilibria at radii {', '.join(f'{r:g}' for r in radii)} m (throttle "
        f"{top['throttle']:g}, the studies'), the one with the most log rows near it "
        f"(R = {top['radius (m)']:g} m: {top['speed (m/s)']:.2f} m/s, sideslip "
        f"{top['sideslip (deg)']:.0f}°; the DART drift runs' steady drift: radius "
        f"{', '.join(f'{r:g}' for r in log_radii)} m at {', '.join(f'{v:.2f}' for v in log_speeds)} m/s) has "
        f"{int(top['log rows near it'])} (`table_sigma_rw_target_candidates.md`); "
        + (f"none has the {near_rows_needed} needed to measure Σrw's error there, so no drift "
           f"target of the simple model lies where the logs are, and the car studies keep the "
           f"paper's R = 0.8 m." if top["log rows near it"] < near_rows_needed else
           f"that target is inside the region the logs cover."))
save_snippet(text, figures_dir, "sigma_rw_target_candidates")
print(text)
candidates

# %% [markdown]
# ## Is Σrw better beyond noise? Intervals of the RMSE ratios
#
# "Σrw beats persistence" (and Σc's nominal model) is a comparison of two errors on the same
# held-out rows, and neighbouring 20 Hz errors are strongly correlated. Each ratio
# RMSE(Σrw) / RMSE(reference), per held-out file, horizon and state, gets a 95 % interval from a
# **paired block bootstrap** (`drift.lab.bootstrap`): both models' errors on the same rows,
# resampled together in contiguous blocks of `max(2k, 20)` rows for a k-step horizon (40 rows for
# the free run), `claim_boot` replicates. **The rule, from the claim's words** ("beats": better, in
# every held-out file, state and horizon): the claim holds when every ratio's interval lies below
# 1, i.e. when the largest upper end is below 1 — the number recorded. A free run's error is
# correlated over its whole log, so its interval is narrower than its real uncertainty.

# %%
from drift.lab.bootstrap import block_rows, bootstrap_predictions, claim_bound
from drift.realworld.calibrate import validation_predictions

val_logs = {p: logs[p] for p in validation_paths}
rw_pred = validation_predictions(cal.model, val_logs)
c_pred = validation_predictions(sigma_c().model.with_effect("friction_change", mu_scale=1.0), val_logs)
boot_rng = np.random.default_rng(0)
intervals = []
for rel, (d, p) in rw_pred.items():
    for h in p["model"]:
        for ref, pr in (("persistence", p["persistence"][h]), ("Σc nominal", c_pred[rel][1]["model"][h])):
            boot = bootstrap_predictions(d, {"Σrw": p["model"][h], ref: pr}, rng=boot_rng,
                                         n_boot=claim_boot, block=block_rows(h))
            intervals.append(boot.ratio("Σrw", ref).assign(file=short(rel), horizon=h))
intervals = pd.concat(intervals, ignore_index=True)[["file", "horizon", "state", "model", "reference",
                                                     "ratio", "lo", "hi", "n", "blocks", "block"]]
save_table(intervals, figures_dir, "table_sigma_rw_validation_intervals")
intervals.pivot_table(index=["file", "horizon"], columns=["reference", "state"], values="hi",
                      sort=False).round(3)

# %% [markdown]
# ## Claims, recorded
#
# In the claims ledger (`figures/claims/sigma_rw_calibration.csv`), each verdict computed from
# the measured value and the threshold. `check_claims` is False only for the smoke run of the
# test suite (its tiny fit budget is not meant to calibrate anything): its rows are marked
# `smoke`.

# %%
from drift.claims import Ledger
from drift.realworld.calibrate import STEADY_CLAIMS

# every horizon, one step included: a calibration that stands in for the real car must not lose to
# persistence at the horizon the learner's model is trained on (one step)
long = val
worse = val[(val.ratio >= 1) & (val.horizon != "free")]
print("held-out (file, horizon, state) where Σrw is not better than persistence:")
print(worse[["file", "horizon", "state", "rmse", "rmse_persistence"]].round(3).to_string(index=False))
if calibration_out:       # the calibrated file loads into Σrw: a bug if not
    assert sigma_rw(calibration_out).model.parameters() == cal.model.parameters()
ledger = Ledger("sigma_rw_calibration", figures_dir, full=check_claims)
item = "Σrw calibration"
words = ("(the real-car issue) Σrw, a simulator calibrated to the real DART logs, stands in for the "
         "real car")
for cid, ref in (("sigma_rw.beats_persistence", "persistence"), ("sigma_rw.beats_sigma_c", "Σc nominal")):
    bound, note = claim_bound(intervals[intervals.reference == ref], "<")
    print(ledger.claim(cid, item, words, bound, "<", 1.0, kind="lab",
                       what=f"largest upper end of the 95 % interval of the held-out RMSE ratio Σrw / {ref}, "
                            "every file, state and horizon (1 step to free run); paired block bootstrap",
                       note=note, figure="table_sigma_rw_validation_intervals.md"))
claimed = steady[steady.quantity.isin(STEADY_CLAIMS)]
worst = claimed.loc[claimed.rel_error.abs().idxmax()]
ledger.claim("sigma_rw.steady_drift", item,
             "(the real-car issue) driven by the drift runs' logged commands, Σrw settles into a "
             "steady drift within 15 % of the logged means", float(claimed.rel_error.abs().max()), "<=",
             STEADY_TOLERANCE,
             kind="lab", what="largest |simulated / logged − 1| of the steady-drift means, both drift runs",
             note=f"worst: {worst.file}, {worst.quantity}", figure="table_sigma_rw_steady_drift.md")
ledger.claim("sigma_rw.covers_target", item, words, n_near, ">=", near_rows_needed,
             kind="lab", what=f"log rows with speed, sideslip and radius within {near_share:.0%} of the car "
                              "studies' drift target (Σrw's error there measurable)",
             note=f"target {V_t:.2f} m/s at {R_t:.2f} m; logs reach {where['speed max (m/s)'].max():.2f} m/s",
             figure="table_sigma_rw_target_coverage.md")
ledger.table()
