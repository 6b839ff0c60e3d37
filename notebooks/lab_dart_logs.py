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
# # Lab read-along 2 — the real DART logs: where the nominal model fails on real drifting, and what the lab finds
#
# **Claim under test (the lab issue, read-along 2).** Users compare a model with measurements, see
# where it fails, learn which physical effect is missing, add it and watch the error fall. Here the
# measurements are **real**: logs of the DART JetRacer (`dart-jetracer`, registry
# `data/registry.csv`), among them two runs of steady power-on drift on a tape-and-tiles floor
# (sideslip ≈ 50°, rear wheels spinning at ≈ 3.2 m/s while vx ≈ 0.68 m/s).
#
# The nominal model is the single-track model with a wheel-speed state (Σs: motor curve, rolling
# resistance, combined slip), its base parameters fitted by 10-step prediction error on the
# circles, the tire-model runs and half of the free driving. Held-out, by whole file: the other
# free driving and the two drift runs. The issue's **measured baseline**: such a model predicts
# held-out free driving better than persistence, but on the drift runs it is *worse than
# persistence* in vx, vy and r (10-step RMSE vx/vy/r/wheel ≈ 1.51/0.69/0.87/0.60 against
# persistence 0.32/0.28/0.64/0.73). The goal: a model the lab arrives at that beats both
# persistence and the nominal model on held-out drift data in every state — or an honest account
# of why these logs cannot support it.
#
# The lab is `drift diagnose` (here the library call behind the command, `drift.lab.diagnose`),
# run on the raw log files as a user gives them; its baseline is the DART authors' own published model (`drift.lab.dart_authors`).
#
# Recorded at the end in the claims ledger, each comparison beyond noise (the 95 % interval of
# its RMSE ratio, a paired block bootstrap over the rows, on the right side of 1): the nominal model
# beats persistence on held-out free driving at 5, 10 and 20 steps in every state; on the drift
# runs it is worse than persistence in vx and vy at 10 steps (the measured finding);
# and the Σrw calibration of
# `notebooks/sigma_rw_calibration.py` (the same fit with a drift-floor stage — a simulator
# calibrated to these logs, not the car) beats both persistence and the nominal model at 10
# steps in every state on the held-out drift run; the lab's final model (found by `drift
# diagnose`) beats persistence and the nominal model in vx, vy, r and ω and the DART authors'
# model in vx, vy and r; the report names the effect(s) that did it, and they lowered the error
# against the re-fit alone in each of vx, vy, r and ω (beyond noise, as the ratios above).
#
# **Figures and tables written** (`figures/`): Fig `fig_lab_dart_heldout_horizon` (the held-out
# drift run: the lab's final model and Σrw's calibration against nominal and persistence, error
# against horizon), Fig `fig_lab_dart_drift_horizon` (error against
# horizon on the drift runs), Fig `fig_lab_dart_worst_segments`, Fig `fig_lab_dart_error_by_effect`
# and Table `table_lab_dart_error_by_effect` (the held-out drift error stage by stage), Table `table_lab_dart_drift_rmse`,
# Table `table_lab_dart_ranking` (every round of the diagnosis), Table
# `table_lab_dart_heldout_drift`, the diagnosis report `lab_dart_diagnose_report.md` and the
# summary `snippets/lab_dart.md` quoted by `docs/lab.md`, and Table `table_lab_dart_claim_intervals`
# (the interval of every ratio a claim compares).

# %% tags=["parameters"]
figures_dir = "../figures"
horizon = 10
fit_params = ["tire_d_front", "tire_d_rear", "motor_force", "tire_b_front", "tire_b_rear",
              "steer_left", "steer_right"]
rank_params = ["tire_d_front", "tire_d_rear", "motor_force", "combined_slip.slip_weight",
               "tire_d_long", "tire_b_long"]
candidates = ["servo_lag", "latency", "friction_change", "load_transfer", "motor_deadband",
              "kinetic_friction", "motor_lag"]
drift_train_rows = 200
floor_rank_params = ["tire_d_front", "tire_d_rear", "motor_force"]
stride = 40
max_nfev = 8
n_starts = 2
n_boot = 100
max_rounds = 2
claim_boot = 2000               # bootstrap replicates of each claim's RMSE-ratio interval
refit_adopted = False         # True (the lab's default): the adopted effects re-fitted in
                              # the later rounds; the committed loops predate it
calibration = "../data/calibration/sigma_rw.json"
diagnosis_dir = ""              # where drift diagnose writes; "": <figures_dir>/../out/lab_dart_diagnosis
result_store = "results"
check_claims = True

# %%
import time

import numpy as np
import pandas as pd

from drift.lab.predict import predict
from drift.lab.store import stored_fit, stored_greedy
from drift.lab.baselines import persistence
from drift.lab.compare import compare, wide_table, horizon_figure
from drift.lab.rank import combine
from drift.lab.regions import error_by_region, worst_segments, segments_figure
from drift.lab.residuals import resid
from drift.plotting import save_figure, save_table, use_style
from drift.realworld.calibrate import default_split, load_logs
from drift.simcar import sigma_rw
from drift.vehicle import sigma_s

use_style()
t0 = time.perf_counter()
train_cal, val_cal = default_split()
everything = train_cal + val_cal
pick = lambda key: [p for p in everything if key in p]
free = sorted(pick("/91_free_driving"))
drift_runs = sorted(pick("/81_drifting"))
train_paths = pick("/50_tire_model") + pick("/80_circles") + pick("/81_circles") + free[:2]
held_free_paths, held_drift_paths = free[2:], drift_runs
logs = load_logs(train_paths + held_free_paths + held_drift_paths)
train = [logs[p] for p in train_paths]
held_free = combine([logs[p] for p in held_free_paths])
held_drift = combine([logs[p] for p in held_drift_paths])
print(f"train: {len(train_paths)} files, {sum(map(len, train))} rows; held-out free driving "
      f"{len(held_free)} rows, drift runs {len(held_drift)} rows")

# %% [markdown]
# ## The nominal model, fitted on circles, tire-model runs and half the free driving

# %%
nominal_fit = stored_fit(sigma_s(), train, fit_params, store=result_store, k_fit=horizon,
                         stride=stride, n_starts=n_starts, max_nfev=max_nfev)
nominal = nominal_fit.model
print(nominal_fit.health, nominal_fit.flags, f"{nominal_fit.seconds:.0f} s")
nominal_fit.table().round(4)

# %% [markdown]
# ## Compare with the held-out logs: nominal against persistence

# %%
H = (1, 5, horizon, 20)
def scored(data):
    preds = {"nominal": predict(nominal, data, H), "persistence": persistence(data, H + ("free",))}
    return compare(data, preds), preds

cmp_free, preds_free = scored(held_free)
cmp_drift, preds_drift = scored(held_drift)
R = nominal.params.wheel_radius
wide_drift = wide_table(cmp_drift)
wide_drift["wheel (m/s)"] = wide_drift["omega"] * R
save_table(wide_drift, figures_dir, "table_lab_dart_drift_rmse")
print("drift runs (held-out), RMSE per state:")
wide_drift.round(3)

# %%
wide_table(cmp_free).round(3)

# %%
measured_baseline = pd.DataFrame({"vx": [1.51, 0.32], "vy": [0.69, 0.28], "r": [0.87, 0.64],
                                  "wheel (m/s)": [0.60, 0.73]},
                                 index=["issue: nominal", "issue: persistence"])
ours = wide_drift[wide_drift.horizon == horizon].set_index("model")[["vx", "vy", "r", "wheel (m/s)"]]
ours.index = [f"here: {m}" for m in ours.index]
pd.concat([measured_baseline, ours]).round(3)

# %%
fig = horizon_figure(cmp_drift)
fig.suptitle("real DART drift runs (held-out): nominal model vs persistence", fontsize=9)
fig.subplots_adjust(top=0.78)
save_figure(fig, figures_dir, "fig_lab_dart_drift_horizon")

# %% [markdown]
# ## Where it fails: operating regions, worst segments, residual tests (drift runs)

# %%
rng = np.random.default_rng(0)
by_region = error_by_region(held_drift, preds_drift["nominal"][horizon], ["beta", "slip", "speed"],
                            bins=3, rng=rng, n_boot=100)
by_region.round(3)

# %%
worst = worst_segments(held_drift, preds_drift["nominal"][horizon], window=20, n=3)
worst.round(3)

# %%
fig = segments_figure(held_drift, {"nominal": preds_drift["nominal"][horizon]}, worst, max_segments=3)
fig.suptitle("worst 1 s segments of the 10-step prediction on the real drift runs", fontsize=9)
save_figure(fig, figures_dir, "fig_lab_dart_worst_segments")

# %%
res = resid(held_drift, preds_drift["nominal"][1], max_lag=10)
res.summary()

# %% [markdown]
# ## Which effect is missing: `drift diagnose`, as a user runs it
#
# A user who wants the model to drift trains on drift too. The lab here is the library call
# behind the command line tool (`drift.lab.diagnose.diagnose`, then `write_output_directory`:
# what `drift diagnose LOG... --greedy` does), on the raw log files as a user gives them:
# the nominal model above saved as a model file (`--model`); training logs: the nominal
# model's plus the first `drift_train_rows` rows of the first drift run (the piece
# `LOG@0:10`, the entry into the drift and its first seconds); held out for the ranking
# (`--heldout`): the rest of that drift run (`LOG@10:`) and the first held-out free-driving
# run. The second drift run is not given to it at all: it is the final test below. Every
# hypothesis re-fits `rank_params` (`--fit`), which include the longitudinal tire curve and
# the combined-slip weight: at the drift's wheel slip (surface speed ≈ 3.2 m/s, car ≈ 0.7 m/s,
# κ ≈ 3) the longitudinal force comes from the far end of a curve the grip logs never reach.
# The candidates (`--effects`) include the library's large-slip hypotheses `kinetic_friction`
# (friction falling past the peak with the contact patch's sliding speed) and `motor_lag`
# (the DART authors' motor time constant); with them, as by default, the "mis-set, not
# missing" candidates `refit:<effect>` of the model's own effects.

# %%
import os
from pathlib import Path

from drift.data import fetch
from drift.lab.compare import DT
from drift.lab.diagnose import Options, diagnose, write_output_directory
from drift.lab.model_io import load_model, save_model

work = Path(diagnosis_dir or Path(figures_dir).parent / "out" / "lab_dart_diagnosis")
work.parent.mkdir(parents=True, exist_ok=True)
nominal_file = work.parent / "lab_dart_nominal_model.json"
save_model(nominal_file, nominal, description="Σs fitted on the DART grip logs (lab_dart_logs)",
           source="notebooks/lab_dart_logs.py")
files = {p: os.path.relpath(fetch(p)) for p in train_paths + held_free_paths + held_drift_paths}
piece = drift_train_rows * DT
lab_train = train + [logs[held_drift_paths[0]].iloc[:drift_train_rows]]     # what diagnose trains on
drift_run, held_free_run = files[held_drift_paths[0]], files[held_free_paths[0]]
datasets = [*[files[p] for p in train_paths], f"{drift_run}@0:{piece:g}", f"{drift_run}@{piece:g}:",
            held_free_run]
heldout = [f"{drift_run}@{piece:g}:", held_free_run]
options = Options(candidates=candidates, fit_params=rank_params, greedy=True,
                  max_rounds=max_rounds, horizon=horizon, n_starts=n_starts, max_nfev=max_nfev,
                  stride=stride, n_boot=n_boot, store=result_store,
                  refit_adopted=refit_adopted)
# the same as `drift diagnose DATASETS --heldout ... --model lab_dart_nominal_model.json --fit
# ... --effects ... --greedy ... --no-figures --out WORK --force`, as a library call
t1 = time.perf_counter()
result = diagnose(datasets, os.path.relpath(nominal_file), heldout, options)
write_output_directory(result, work, figures=False, force=True)
print(f"drift diagnose on {len(result.logs.train)} training and {len(result.logs.held)} "
      f"held-out logs: {time.perf_counter() - t1:.0f} s")
print(f"verdict: {result.verdict}\n{result.stop}")
ranking_all = pd.read_csv(work / "ranking.csv")
report = (work / "report.md").read_text(encoding="utf-8")
rounds_n = int(ranking_all["round"].max())
adopted = [str(e) for e in ranking_all.loc[ranking_all["adopted"].astype(bool), "effect"]]
final = load_model(work / "final_model.json")
# the ranking piece must be the same rows as the first drift_train_rows rows
assert len(logs[held_drift_paths[0]]) > drift_train_rows
cols = ["round", "effect", "rank", "heldout_error", "error_drop", "drop_lower95", "delta_bic",
        "health", "adopted", "parameters"]
save_table(ranking_all[cols], figures_dir, "table_lab_dart_ranking")
ranking_all[cols[:-1]]

# %% [markdown]
# What the report says: its verdict per round, the effect(s) that did it, and — in the "none of
# the above" row — where the error that no candidate explains lives (states, inputs, operating
# region). The whole report is copied to `figures/lab_dart_diagnose_report.md`.

# %%
from drift.paths import atomic_write_text

atomic_write_text(Path(figures_dir) / "lab_dart_diagnose_report.md", report.split("\n# ", 1)[0] + "\n")
for line in report.splitlines():
    if line.startswith(("adopt ", "no candidate", "Stop after", "Final model", "Where the")):
        print(line)
test = combine([logs[held_drift_paths[1]]])

# %% [markdown]
# ## Does the error fall on the held-out drift run?

# %% [markdown]
# The rows: persistence; the nominal model; the lab's final model (`final_model.json` of the
# diagnosis); the Σrw calibration (`data/calibration/sigma_rw.json`: the same multiple-shooting
# fit in two stages, the second on the drift floor only — tape-and-tiles circles and the *other*
# drift run, weighted — with the floor's friction scale, the friction-ellipse weight, the CoM
# height and the longitudinal tire curve free; the drift run scored here is held out from it
# too); and the **DART authors' model** (`drift.lab.dart_authors`: their published dynamic
# bicycle model with their own fitted values, rebuilt from its description — motor with a dead
# zone and a 0.084 s lag, a 0.129 s steering lag, Pacejka lateral tires, no wheel speed, so its
# ω column is empty and it is scored on vx, vy and r only), with its values, and the same
# structure with its tire, motor, friction and steering-gain values re-fitted on the lab's
# training logs (`fit_dart_authors`: 1..`horizon`-step least squares, as the lab fits).

# %%
from drift.lab.dart_authors import predict_dart_authors, stored_fit_dart_authors

preds_test = {"nominal": predict(nominal, test, H), "persistence": persistence(test, H + ("free",))}
lab_name = "lab: + " + " + ".join(adopted) if adopted else "lab: (nothing adopted)"
preds_test[lab_name] = predict(final, test, H)
rw = sigma_rw(calibration).model
preds_test["Σrw calibration"] = predict(rw, test, H)
cmp_test = compare(test, preds_test)
authors, authors_refit = "DART authors' model", "DART authors' structure, re-fitted"
authors_fitted = stored_fit_dart_authors(lab_train, store=result_store, k=horizon,
                                         stride=max(stride // 4, 1), max_nfev=3 * max_nfev)
print("the DART authors' structure re-fitted on the lab's training logs:",
      {n: round(authors_fitted[n], 4) for n in authors_fitted["_fit"]["names"]},
      f"cost {authors_fitted['_fit']['cost_start']:.1f} -> {authors_fitted['_fit']['cost']:.1f}")
preds_authors = {authors: predict_dart_authors(test, H),
                 authors_refit: predict_dart_authors(test, H, authors_fitted)}
cmp_authors = compare(test, {**preds_authors, "persistence": preds_test["persistence"]},
                      states=("vx", "vy", "r"))
cmp_test = pd.concat([cmp_test, cmp_authors[cmp_authors.model.isin([authors, authors_refit])]],
                     ignore_index=True)
wide_test = wide_table(cmp_test)
save_table(wide_test, figures_dir, "table_lab_dart_heldout_drift")
fig = horizon_figure(cmp_test)
fig.suptitle("held-out real DART drift run: the lab's final model, Σrw's calibration and the DART "
             "authors' model against the nominal model and persistence", fontsize=9)
handles, labels = fig.axes[0].get_legend_handles_labels()
fig.axes[0].get_legend().remove()
fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
fig.subplots_adjust(top=0.78, bottom=0.34)
save_figure(fig, figures_dir, "fig_lab_dart_heldout_horizon")
wide_test[wide_test.horizon == horizon].round(3)

# %% [markdown]
# ### The error falling effect by effect
#
# Each stage of the lab's path scored on the held-out drift run at `horizon` steps, per state,
# relative to persistence (below 1: better than persistence): the nominal model; the first
# round's re-fit of `rank_params` on the lab's training logs (drift included) with no new effect;
# then the model after each adopted effect (the diagnosis's `rounds/` model files). Σrw's
# calibration and the DART authors' model for reference.

# %%
import matplotlib.pyplot as plt

stages = {"nominal": nominal, "re-fit (drift in training)": load_model(work / "rounds" / "round_1_refit.json")}
names_so_far = []
for i in range(1, rounds_n + 1):
    f_ = work / "rounds" / f"round_{i}_adopted.json"
    if f_.is_file():
        names_so_far.append(adopted[len(names_so_far)])
        stages["+ " + " + ".join(names_so_far)] = load_model(f_)
S_ = ["vx", "vy", "r", "omega"]
stage_preds = {"persistence": {horizon: preds_test["persistence"][horizon]},
               **{name: predict(m, test, (horizon,)) for name, m in stages.items()},
               "Σrw calibration": {horizon: preds_test["Σrw calibration"][horizon]}}
by_stage = wide_table(compare(test, stage_preds))
by_stage = by_stage[by_stage.horizon == horizon].set_index("model")[S_]
for name in (authors, authors_refit):
    by_stage.loc[name] = wide_test[(wide_test.model == name) & (wide_test.horizon == horizon)
                                   ].set_index("model").loc[name, S_]
save_table(by_stage.reset_index(), figures_dir, "table_lab_dart_error_by_effect")
ratio = by_stage / by_stage.loc["persistence"]
fig, ax = plt.subplots(figsize=(6.4, 3.4))
order = list(stages) + ["Σrw calibration", authors, authors_refit]
n_stage = len(stages)
for s_, mk in zip(S_, "osD^"):
    # the lab's stages are a sequence (joined by a line); the references right of the divider are
    # separate models (markers only: no line joins categories)
    line, = ax.plot(range(n_stage), ratio.loc[list(stages), s_], marker=mk,
                    label={"omega": "wheel ω"}.get(s_, s_))
    ax.plot(range(n_stage, len(order)), ratio.loc[order[n_stage:], s_], marker=mk, ls="",
            color=line.get_color())
ax.axhline(1.0, color="k", lw=0.8, ls="--", label="persistence")
ax.axvline(len(stages) - 0.5, color="0.6", lw=0.6)
ax.set_xticks(range(len(order)), order, rotation=15, ha="right", fontsize=7)
ax.set_ylabel(f"{horizon}-step RMSE / persistence")
ax.set_yscale("log")
ticks = [t_ for t_ in (0.2, 0.3, 0.5, 1, 2, 3, 5, 10, 20) if ratio.loc[order].min().min() / 1.3 < t_
         < ratio.loc[order].max().max() * 1.3]
ax.set_yticks(ticks, [f"{t_:g}" for t_ in ticks])
ax.yaxis.set_minor_locator(plt.NullLocator())
ax.set_title("held-out DART drift run: the error effect by effect (drift diagnose); "
             "right of the line: references", fontsize=8)
ax.legend(fontsize=7, ncol=5, loc="upper left")
fig.tight_layout()
save_figure(fig, figures_dir, "fig_lab_dart_error_by_effect")
by_stage.round(3)

# %% [markdown]
# ## The same lab on the drift floor's own logs
#
# The drift runs are on tape and tiles, a low-friction floor; the model above is fitted on four
# floors at once, so a floor-specific friction is out of its reach, and `friction_change` can only
# scale every floor alike. Here the lab starts from the same nominal model but re-fits and ranks on
# the drift floor's own circles only (`81_circles_tape_and_tiles`, 2 files: slow steering ramps,
# no drift), ranking on the whole first drift run and the first held-out free driving (its training
# has no drift, so the whole run is held out), re-fitting `floor_rank_params`, testing on the second.

# %%
floor_paths = sorted(pick("/81_circles"))
floor_held = combine([logs[held_drift_paths[0]], logs[held_free_paths[0]]])
floor_history = stored_greedy(nominal, [logs[p] for p in floor_paths], floor_held, candidates,
                              store=result_store, fit_params=floor_rank_params, horizon=horizon,
                              max_rounds=max_rounds + 1, n_boot=n_boot,
                              refit_adopted=refit_adopted,
                              fit_options={"stride": stride, "n_starts": n_starts,
                                           "max_nfev": max_nfev})
for r in floor_history.rankings:
    print(r.verdict)
floor_name = ("floor lab: + " + " + ".join(floor_history.adopted) if floor_history.adopted
              else "floor lab: (nothing adopted)")
preds_test[floor_name] = predict(floor_history.model, test, H)
wide_floor = wide_table(compare(test, {k: preds_test[k] for k in
                                       ("nominal", "persistence", lab_name, floor_name)}))
save_table(wide_floor, figures_dir, "table_lab_dart_floor")
kt_floor = wide_floor[wide_floor.horizon == horizon].set_index("model")
wide_floor[wide_floor.horizon == horizon].round(3)

# %% [markdown]
# ## The summary quoted by `docs/lab.md`
#
# Generated from the numbers above (`figures/snippets/lab_dart.md`); `make figures` copies it
# into the page, and a test checks that the page holds what was generated.

# %%
from drift.lab.rank import REFERENCE
from drift.plotting import save_snippet

refit_p = stages["re-fit (drift in training)"].parameters()
nom_p = nominal.parameters()
ref_rows = ranking_all[ranking_all.effect == REFERENCE].set_index("round")["heldout_error"]
adopt_rows = ranking_all[ranking_all.adopted.astype(bool)].set_index("round")
steps_text = "; ".join(f"round {int(r_)} adopts `{row.effect}` ({row.parameters.split(' [')[0]}; "
                       f"held-out error {ref_rows.loc[r_]:.3g} → {row.heldout_error:.3g})"
                       for r_, row in adopt_rows.iterrows())
stop_line = next((ln for ln in report.splitlines() if ln.startswith("Stop after")), "")
train_sd = combine(train)[list(S_)].std()
rf, fin = by_stage.loc["re-fit (drift in training)"], by_stage.loc[list(stages)[-1]]
share = (rf / train_sd) ** 2 / ((rf / train_sd) ** 2).sum()
worse = [s_ for s_ in S_ if fin[s_] > rf[s_]]
better = [s_ for s_ in S_ if fin[s_] < rf[s_]]
sym = lambda s_: {"omega": "ω"}.get(s_, s_)
adoption_text = (
    f"On this run the adoption makes " + (", ".join(f"{sym(s_)} ({rf[s_]:.3g} → {fin[s_]:.3g})" for s_ in worse)
                                          or "no state") + " worse than the re-fit alone, and only "
    + (" and ".join(sym(s_) for s_ in better) or "no state") + " better. The rule accepted it because it "
    f"scores one aggregate: the RMS over the held-out rows (the drift run from 10 s and a free-driving "
    f"run, pooled) and the states of each error divided by that state's spread over the training logs "
    f"(vx {train_sd['vx']:.3g}, vy {train_sd['vy']:.3g}, r {train_sd['r']:.3g}, ω {train_sd['omega']:.3g}); "
    f"vy's small spread makes its error weigh most — on this run vy carries {share['vy']:.0%} and ω "
    f"{share['omega']:.0%} of the re-fit's normalized squared error, vx {share['vx']:.0%} and r "
    f"{share['r']:.0%} — so the fall in " + (" and ".join(sym(s_) for s_ in better) or "no state")
    + " outweighs the rise in " + (" and ".join(sym(s_) for s_ in worse) or "no state")
    + ". No state-by-state test guards the adoption.")
fmt4 = lambda name: "/".join(f"{by_stage.loc[name, s_]:.3g}" if np.isfinite(by_stage.loc[name, s_])
                             else "–" for s_ in S_)
snippet = f"""What `drift diagnose` finds here (numbers generated by `notebooks/lab_dart_logs.py`):
with drift in training, the re-fit alone (no new effect) finds a low, early-saturating
longitudinal tire curve (`tire_d_long` {refit_p['tire_d_long']:.3g} against the nominal
{nom_p['tire_d_long']:.3g}, `tire_b_long` {refit_p['tire_b_long']:.3g}, slip weight
{refit_p['combined_slip.slip_weight']:.3g}); {steps_text or 'no round adopts an effect'}.
{stop_line.rstrip('.')}. On the held-out second drift run, 10-step RMSE vx/vy/r/ω (m/s, m/s, rad/s, rad/s):
persistence {fmt4('persistence')}, the nominal model {fmt4('nominal')}, the re-fit
{fmt4('re-fit (drift in training)')}, the lab's final model ({lab_name[5:]}) {fmt4(list(stages)[-1])},
Σrw's calibration {fmt4('Σrw calibration')}; the DART authors' model {fmt4(authors)} with their
values and {fmt4(authors_refit)} re-fitted on the same training logs (it has no wheel speed, no
combined slip: it cannot hold the drift). On the drift floor's circles alone the lab adopts
{' + '.join(floor_history.adopted) or 'nothing'} and loses to persistence in
{', '.join(s_ for s_ in S_ if not kt_floor.loc[floor_name, s_] < kt_floor.loc['persistence', s_]) or 'no state'}:
those circles never reach the drift's wheel slip. {adoption_text}"""
save_snippet(snippet, figures_dir, "lab_dart")
print(snippet)

# %% [markdown]
# ## Claims and what the real data say
#
# Recorded in the claims ledger (`drift.claims`); `check_claims` is False only for the smoke run
# of the test suite (its rows are then marked smoke size).
#
# **Beyond noise.** Each claim compares two models' RMSE on the same rows: a ratio. Its 95 %
# interval comes from a **paired block bootstrap** (`drift.lab.bootstrap`): both models' errors
# on the same rows, resampled together in contiguous blocks of `max(2k, 20)` rows for a k-step
# horizon (1 s at 10 steps; neighbouring errors are strongly correlated, and no block spans two
# logs), `claim_boot` replicates. **The rule, from each claim's words:** "better than" (beats)
# holds when the interval's upper end is below 1, "worse than" when its lower end is above 1;
# "in every state" (and "at 5, 10 and 20 steps", "persistence *and* the nominal model", "the DART
# authors' model, their values and re-fitted") when each of those comparisons holds — so the
# number recorded is the worst comparison's end: the largest upper end for "better", the smallest
# lower end for "worse". The ratio itself and the worst comparison's interval are in the claim's
# note, every interval in `table_lab_dart_claim_intervals`.

# %%
from drift.lab.bootstrap import block_rows, bootstrap_predictions, claim_bound, interval_text

S = ["vx", "vy", "r", "omega"]
k = wide_drift[wide_drift.horizon == horizon].set_index("model")
worse = [s for s in S if k.loc["nominal", s] > k.loc["persistence", s]]
print(f"nominal worse than persistence at {horizon} steps on the drift runs in: {worse}")
kt = wide_test[wide_test.horizon == horizon].set_index("model")
kt = pd.concat([kt, wide_floor[wide_floor.horizon == horizon].set_index("model").loc[[floor_name]]])
for name in (lab_name, floor_name, "Σrw calibration"):
    beats = {s: bool(kt.loc[name, s] < kt.loc["persistence", s] and kt.loc[name, s] < kt.loc["nominal", s])
             for s in S}
    print(f"{name} beats persistence and nominal on the held-out drift run at {horizon} steps: {beats}")

# the intervals: each bootstrap pairs the models of one table (the rows they all predict)
claim_rng = np.random.default_rng(0)


def intervals(data, preds, h, model, references, states=S):
    boot = bootstrap_predictions(data, {n: p[h] for n, p in preds.items()}, rng=claim_rng,
                                 states=states, n_boot=claim_boot, block=block_rows(h))
    return boot.ratios(model, references).assign(horizon=h)


claim_rows = {
    "lab_dart.nominal_beats_persistence_free": pd.concat(
        [intervals(held_free, preds_free, h, "nominal", ["persistence"]) for h in (5, 10, 20)],
        ignore_index=True),
    "lab_dart.nominal_fails_drift": intervals(held_drift, preds_drift, horizon, "nominal", ["persistence"]),
}
test_models = {n: preds_test[n] for n in ("nominal", "persistence", lab_name, "Σrw calibration")}
claim_rows["lab_dart.sigma_rw_beats_both"] = intervals(test, test_models, horizon, "Σrw calibration",
                                                       ["persistence", "nominal"])
claim_rows["lab_dart.lab_beats_both"] = intervals(test, test_models, horizon, lab_name,
                                                  ["persistence", "nominal"])
claim_rows["lab_dart.lab_beats_dart_authors"] = intervals(
    test, {lab_name: preds_test[lab_name], **preds_authors}, horizon, lab_name, [authors, authors_refit],
    states=["vx", "vy", "r"])
# the named effects against the re-fit alone, state by state (the stages of
# table_lab_dart_error_by_effect): "the error fell" in a state when its interval is below 1
final_stage, refit_stage = list(stages)[-1], "re-fit (drift in training)"
claim_rows["lab_dart.report_names_effects"] = intervals(
    test, {n: stage_preds[n] for n in (final_stage, refit_stage)}, horizon, final_stage, [refit_stage])
claim_table = pd.concat([t.assign(claim=c) for c, t in claim_rows.items()], ignore_index=True)
claim_table = claim_table[["claim", "model", "reference", "horizon", "state", "ratio", "lo", "hi", "n",
                           "blocks", "block"]]
save_table(claim_table, figures_dir, "table_lab_dart_claim_intervals")
display_cols = ["claim", "reference", "horizon", "state", "ratio", "lo", "hi", "blocks"]
print(claim_table[display_cols].round(3).to_string(index=False))

# beyond noise: every interval of the lab's ratios against persistence and the nominal model below 1
lab_beats = bool((claim_rows["lab_dart.lab_beats_both"].hi < 1).all())
floor_beats = {s: bool(kt.loc[floor_name, s] < kt.loc["persistence", s]) for s in S}
if not all(floor_beats.values()):
    print("STATED RESULT (drift floor): ranked and re-fitted on the drift floor's own circles, the "
          f"lab adopts {' + '.join(floor_history.adopted) or 'nothing'}; on the held-out drift run "
          f"it still loses to persistence in {[s for s, b in floor_beats.items() if not b]} at "
          f"{horizon} steps: "
          "those circles (steering ramps up to 0.3) never reach the drift's wheel slip and "
          "sideslip, so no re-fit on them can learn the tire and drivetrain at large slip.")
if lab_beats:
    print(f"STATED RESULT: with drift in its training logs and the longitudinal tire curve and "
          f"combined-slip weight re-fitted with every hypothesis, the lab adopts "
          f"{' + '.join(adopted) or 'nothing'} and its final model beats persistence and "
          f"the nominal model beyond noise on the held-out drift run in every state at {horizon} steps "
          f"(figure fig_lab_dart_error_by_effect: which stage did how much).")
else:
    print(f"STATED RESULT: the lab's final model ({lab_name}) does not beat both persistence and "
          f"the nominal model beyond noise on the held-out drift run in every state; "
          f"{claim_bound(claim_rows['lab_dart.lab_beats_both'], '<')[1]} (table above).")

from drift.claims import Ledger

ledger = Ledger("lab_dart_logs", figures_dir, full=check_claims)
item = "lab: real DART logs"
bound, note = claim_bound(claim_rows["lab_dart.nominal_beats_persistence_free"], "<")
print(ledger.claim("lab_dart.nominal_beats_persistence_free", item, "the nominal model predicts "
                   "the real free driving better than persistence", bound, "<", 1.0,
                   kind="lab", what="largest upper end of the 95 % interval of the RMSE ratio nominal / "
                                    "persistence over the states, 5, 10, 20 steps (held-out free driving)",
                   note=note, figure="table_lab_dart_claim_intervals.md"))
fails = claim_rows["lab_dart.nominal_fails_drift"]
for s_ in ("vx", "vy"):
    bound, note = claim_bound(fails[fails.state == s_], ">")
    print(ledger.claim(f"lab_dart.nominal_fails_drift_{s_}", item, "at large slip the nominal model "
                       "is worse than persistence (the lab's starting point)", bound, ">", 1.0,
                       kind="lab", what=f"lower end of the 95 % interval of the {s_} RMSE ratio nominal / "
                                        f"persistence on the drift runs, {horizon} steps",
                       note=note, figure="table_lab_dart_claim_intervals.md"))
for name, cid, words in (("Σrw calibration", "lab_dart.sigma_rw_beats_both",
                          "Σrw's calibration beats persistence and the nominal model on the held-out drift run"),
                         (lab_name, "lab_dart.lab_beats_both",
                          "the lab's final model beats persistence and the nominal model on the held-out "
                          "drift run in vx, vy, r and wheel speed (issue 18)")):
    bound, note = claim_bound(claim_rows[cid], "<")
    print(ledger.claim(cid, item, words, bound, "<", 1.0,
                       kind="lab", what=f"largest upper end of the 95 % interval of the RMSE ratio {name} / "
                                        f"persistence and / nominal over vx, vy, r, ω, {horizon} steps",
                       note=note, figure="table_lab_dart_claim_intervals.md"))
bound, note = claim_bound(claim_rows["lab_dart.lab_beats_dart_authors"], "<")
print(ledger.claim("lab_dart.lab_beats_dart_authors", item, "the lab's final model beats the DART "
                   "authors' published model on the held-out drift run (issue 18's baseline)",
                   bound, "<", 1.0,
                   kind="lab", what=f"largest upper end of the 95 % interval of the RMSE ratio lab / the DART "
                        f"authors' model (their values) and / its re-fit, over vx, vy, r, {horizon} steps "
                        "(it has no wheel speed)",
                   note=note, figure="table_lab_dart_claim_intervals.md"))
named = next((ln for ln in report.splitlines() if ln.startswith("Final model")), "")
said_ = [e for e in adopted if e in named.split("did it:", 1)[-1]]
# "names the effect(s) that made the error fall": the named effects must be the adopted ones, and
# they must have made the error fall: on the held-out drift run, in each of vx, vy, r and ω, the
# final model's 10-step RMSE below the re-fit's alone beyond noise — the upper end of the 95 %
# interval of their ratio below 1 (paired block bootstrap, table_lab_dart_claim_intervals; an
# aggregate that falls while a state rises is not "the error fell": docs/lab.md)
fell_rows = claim_rows["lab_dart.report_names_effects"]
fell = fell_rows[fell_rows.hi < 1].state.tolist()
fell_note = "; ".join(interval_text(r_) for _, r_ in fell_rows.iterrows())
print(ledger.claim("lab_dart.report_names_effects", item, "the report names the effect(s) that "
                   "made the error fall (issue 18)",
                   len(fell) if (len(said_) == len(adopted) and len(adopted) > 0) else 0, "==", len(S_),
                   kind="lab", what="states (vx, vy, r, ω) whose held-out drift error the named effect(s) "
                                    "lower against the re-fit alone beyond noise (upper end of the 95 % "
                                    "interval of the 10-step RMSE ratio below 1; 0 unless the report "
                                    "names every adopted effect)",
                   note=f"lower beyond noise in: {', '.join(fell) or 'none'}; named: {', '.join(said_) or 'none'}; "
                        f"{fell_note}",
                   figure="table_lab_dart_error_by_effect.md"))
print(f"total {time.perf_counter() - t0:.0f} s")
