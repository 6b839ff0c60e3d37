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
# # Lab read-along 3 — which hidden effect is mistaken for which, at two noise levels
#
# (No paper figure: this is the lab's own. Writes the Tables `figures/table_lab_confusion_low`,
# `figures/table_lab_confusion_high`, `figures/table_lab_cases` and
# `figures/table_lab_confusion_error_ratios`, and the Fig `figures/fig_lab_confusion`.)
#
# **Claims (the lab issue, "tests on data with a hidden effect").** The generator hides one
# library effect at a stated strength in the simulator (Σs) and logs it in closed loop, with
# sensor noise at two levels: motion-capture-like (`"low"`) and worse (`"high"`: ten times the
# pose and yaw noise, five times the IMU noise). The issue asks for *a confusion table over all
# effects (which pairs get mixed up and why)*, and states its acceptance criteria at the lower
# noise level: for every effect,
#
# 1. the hidden effect ranks first among all library candidates, or a partner flagged
#    inseparable on these logs (`drift.lab.identify.signatures`) does;
# 2. its main parameter is recovered within 15 %, with an interval containing the truth
#    (the interval calibrated through the data chain, `drift.lab.calibrate`: new logs of the
#    fitted model through the same driver, sensor model and adapter, re-fitted the same way,
#    correct the fit's bias and give its spread). "Every interval contains the truth" is a
#    statement about all the suite's intervals at once, so the check uses simultaneous
#    intervals: each at the level 1 − 0.05/24 of the full suite's 24 (Bonferroni), since 24
#    honest 95 % intervals all contain the truth with probability 0.95²⁴ = 29 % only. The 95 %
#    intervals and the fit's own noise-only ones are reported beside them, with a binomial test
#    that the 95 % ones miss no more often than their level allows — section 3 shows how
#    often each contains the truth;
# 3. the adopted model's held-out k-step error is within 10 % of the oracle's (the true model
#    on the same noisy data) and at least 3× below the nominal model's (the adopted model as
#    the lab returns it with a data chain at hand: calibrated, its re-fitted parameters
#    bias-corrected by the same bootstrap; the uncalibrated fit's error is reported beside it);
#
# and with nothing hidden, nothing is adopted. Here every library effect and the null case are
# run over `seeds` × both noise levels (`drift.lab.confusion.run_cases`, each case cached on
# disk). The last section records the claims at the low level, over every seed run, in the
# claims ledger (`drift.claims`; a claim that does not hold on some seed is a known difference,
# listed with its reason in `notebooks/known_differences.csv`), checks that the misses on the
# seeds the acceptance suite covers are exactly its documented strict xfails, and reports the
# high level with numbers: the issue makes no claim for it.
#
# Default size: the CI size of the acceptance suite (`drift.lab.confusion.CI`: 3 training and
# 2 held-out logs of 20 s, a 5-step horizon, two re-fitted base parameters) with seeds 0, 1, 2:
# 60 cases. Measured: 39 min of compute (39 s per case, about half of it the two chain
# calibrations of 8 replicates each) and 20 min of wall time with `jobs = 2` on a 2-core
# machine. The per-row errors of the two error claims (section 5) recompute the 27 low-noise
# rankings once (10 min of wall time with `jobs = 2`) and are stored beside the cases
# (`drift.lab.confusion.stored_case_errors`, study `lab_confusion_errors`); a re-run reads both
# back in seconds.

# %% tags=["parameters"]
figures_dir = "../figures"
seeds = [0, 1, 2]
noises = ["low", "high"]
effects = []                 # hidden effects to run; empty: every library effect
include_null = True          # also the null case (nothing hidden)
n_train = 3                  # training logs per case
n_held = 2                   # held-out logs per case
duration_s = 20.0            # length of each log (s)
horizon = 5                  # fitting and scoring horizon (control steps)
fit_params = ["tire_d_rear", "motor_force"]   # base parameters re-fitted with every hypothesis
jobs = 2                     # cases run at once (processes)
check_claims = True          # False: a smoke run, its claims rows are marked "smoke"

# %%
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from drift.lab.confusion import (CHECKS, CI, FULL, FULL_MISSES, HIDDEN, INTERVAL_MISSES_CI,
                                 NOTHING, cases_table, check_size, check_summary, confusion,
                                 coverage_problem, mixups, run_cases)
from drift.plotting import save_figure, save_table, use_style

use_style()
size = check_size({"n_train": n_train, "n_held": n_held, "duration_s": duration_s,
                   "horizon": horizon, "fit_params": fit_params})
hidden_list = [(e,) for e in (effects or list(HIDDEN))] + ([()] if include_null else [])
t0 = time.perf_counter()
rows = run_cases(hidden_list, seeds, noises, size, jobs=jobs)
wall = time.perf_counter() - t0
compute = sum(r["seconds"] for r in rows)
print(f"{len(rows)} cases ({len(hidden_list)} hidden-effect settings x {len(seeds)} seeds x "
      f"{len(noises)} noise levels): {wall:.1f} s now (cached cases are read back), "
      f"{compute:.0f} s of compute when first run ({compute / len(rows):.1f} s per case)")

# %% [markdown]
# ## 1. The confusion tables
# Rows: the hidden effect (`(none)`: the null case); columns: the candidate ranked first
# (the adopted one when a candidate passes the adoption rule, else the lowest held-out
# error). The `adopted` column counts what the rule adopted (`(none)`: nothing).

# %%
def _adopted_text(table_row):
    return ", ".join(f"{name} {int(n)}" for name, n in table_row.items() if n > 0)


tables = {}
for noise in noises:
    top = confusion(rows, noise)
    adopted = confusion(rows, noise, by="adopted")
    out = top.reset_index()
    out["adopted"] = [_adopted_text(adopted.loc[h]) for h in top.index]
    tables[noise] = top
    save_table(out, figures_dir, f"table_lab_confusion_{noise}")
    print(f"--- noise {noise!r}: hidden x ranked first")
    print(out.to_markdown(index=False))

# %% [markdown]
# The figure shows what the rule *adopted* (not only what ranked first): columns are the adopted
# effect, or "nothing adopted"; the row "nothing hidden" is the null case. So "ranks first" in the
# claims below is one definition, the acceptance check `ranks_first` of
# `drift.lab.confusion.rank_problem`: the hidden effect (or a partner flagged inseparable) is at
# the top of the ranking **and** the rule adopts it — the diagonal cells. A case whose hidden
# effect tops the ranking but fails the rule counts under "nothing adopted" (the tables above
# list the ranked-first candidate too). Right of each row: the cases whose adopted model is
# within 10 % of the oracle's held-out error and ≥ 3× below the nominal's (`error_ok`), which is
# where the two noise levels differ most.

# %%
use_style()
frame = pd.DataFrame(rows)
fig, axes = plt.subplots(1, len(noises), figsize=(6.4 * len(noises), 5.2), squeeze=False)
for ax, noise in zip(axes[0], noises):
    t = confusion(rows, noise, by="adopted")
    shown = t.rename(index={NOTHING: "nothing hidden"}, columns={NOTHING: "nothing adopted"})
    ax.imshow(t.to_numpy(), cmap="Blues", vmin=0, vmax=max(len(seeds), 1), aspect="auto")
    ax.grid(False)
    ax.set_xticks(range(t.shape[1]), shown.columns, rotation=50, ha="right")
    ax.set_yticks(range(t.shape[0]), shown.index)
    for i in range(t.shape[0]):
        for j in range(t.shape[1]):
            n = int(t.iat[i, j])
            if n:
                ax.text(j, i, str(n), ha="center", va="center",
                        color="white" if n > len(seeds) / 2 else "black", fontsize=8)
        cases = frame[(frame["noise"] == noise) & (frame["hidden"] == t.index[i])]
        ok = cases["error_ok"].dropna()
        ax.text(t.shape[1] - 0.3, i, f"{int(ok.astype(bool).sum())}/{len(ok)}" if len(ok) else "–",
                ha="left", va="center", fontsize=8, clip_on=False)
    ax.text(t.shape[1] - 0.3, -0.8, "error ok", ha="left", va="center", fontsize=8, clip_on=False)
    ax.set_xlabel("adopted by the rule (cases; a case is one seed)")
    ax.set_ylabel("hidden effect")
    ax.set_title(f"sensor noise {noise!r}: {len(seeds)} seed(s) per row", pad=14)
fig.suptitle("Which hidden effect the lab adopts, at two noise levels (diagonal: the claim "
             "'ranks first and is adopted'; right: adopted model's held-out error ok)", fontsize=9)
fig.tight_layout(rect=(0, 0, 1, 0.95))
save_figure(fig, figures_dir, "fig_lab_confusion")

# %% [markdown]
# ## 2. Which pairs get mixed up, and why
# Every off-diagonal entry, with the cosine of the two effects' signatures on the training logs
# after removing what re-fitting the base parameters absorbs (`drift.lab.identify`: ±1 means
# the logs cannot tell them apart, flagged from 0.9), the hidden effect's identifiable
# fraction, both held-out error drops, and the manoeuvre that would separate the pair.

# %%
mix = mixups(rows)
if mix.empty:
    print("no mix-up: every table is diagonal and every hidden effect was adopted")
for r in mix.itertuples():
    print(f"[{r.noise}] {r.kind}: {r.hidden} -> {r.picked} ({r.count}x, seeds {r.seeds}): {r.reason}")
    if r.manoeuvre:
        print(f"      would separate them: {r.manoeuvre}")
mix.drop(columns=["manoeuvre", "reason"])

# %% [markdown]
# ## 3. Every case

# %%
cases = cases_table(rows)
cols = ["noise", "seed", "hidden", "top", "adopted", "hidden_rank", "partners", "main", "truth",
        "value", "lower", "upper", "rel_error", "covers", "lower_family", "upper_family",
        "covers_family", "noise_lower", "noise_upper",
        "covers_noise", "bias", "error_adopted", "error_fit", "error_oracle",
        "error_nominal", "ratio_to_oracle", "nominal_over_adopted", *CHECKS, "adopts_nothing",
        "library_incomplete", "seconds"]
save_table(cases[cols], figures_dir, "table_lab_cases")
summary = check_summary(rows)
summary

# %% [markdown]
# ## 4. The claims, checked at the low noise level; the high level reported
# Misses allowed at the low level: exactly the strict xfails of `tests/test_lab_acceptance.py`
# (`drift.lab.confusion.INTERVAL_MISSES_CI` for the CI size, seed 0; `FULL_MISSES` for the full
# size, seeds 0-2), asserted on the (size, seed) cases the suite covers. At the CI size that is
# seed 0 only: the four checks of the other seeds are reported with their numbers, not
# asserted (the suite documents no misses for them either way). At a size that is neither,
# the four checks are reported only. The null case is asserted on every seed.

# %%
CHECK_OF = {"rank": "ranks_first", "parameter": "parameter_ok", "interval": "interval_ok",
            "error": "error_ok"}
if size == check_size(CI):
    covered = set(CI["seeds"])
    documented = {"rank": {}, "parameter": {}, "error": {},
                  "interval": {(e, CI["seeds"][0]): why for e, why in INTERVAL_MISSES_CI.items()}}
elif size == check_size(FULL):
    covered, documented = set(FULL["seeds"]), FULL_MISSES
else:
    covered, documented = set(), {k: {} for k in CHECK_OF}
df = pd.DataFrame(rows)


def failures(frame, key):
    """(effect, seed) of the cases where check ``key`` applies and fails."""
    g = frame[frame[key].notna()]
    return {(h, int(s)) for h, s, ok in zip(g["hidden"], g["seed"], g[key]) if not ok}


low, high = df[df["noise"] == "low"], df[df["noise"] == "high"]
claims = {}
for check, key in CHECK_OF.items():
    failed = failures(low, key)
    on_covered = {c for c in failed if c[1] in covered}
    claims[check] = {"failed": sorted(failed), "documented": sorted(documented[check]),
                     "failed_on_covered_seeds": sorted(on_covered)}
    print(f"low noise, {check}: {len(failed)} misses {sorted(failed)}; "
          f"documented by the suite: {sorted(documented[check])}")
for r in rows:
    if r["noise"] == "low" and r["problems"]:
        covered_text = "covered by the suite" if r["seed"] in covered else "not covered by the suite"
        print(f"  seed {r['seed']} ({covered_text}), {r['hidden']}: "
              + " | ".join(p.splitlines()[0] for p in r["problems"]))
null_low = low[low["hidden"] == NOTHING]
print("low noise, null case adopted:", dict(zip(null_low["seed"], null_low["adopted"])))

# %%
def report(frame, noise):
    eff = frame[frame["hidden"] != NOTHING]
    first = eff["top"] == eff["hidden"]
    partner = [t in p for t, p in zip(eff["top"], eff["partners"])]
    par = eff[eff["main"].notna()]
    rel = par["rel_error"].abs()
    width_ratio = (par["upper"] - par["lower"]) / (par["noise_upper"] - par["noise_lower"])
    print(f"=== noise {noise!r}: {len(eff)} hidden-effect cases, {len(frame) - len(eff)} null cases")
    print(f"at the top of the ranking: {int(first.sum())}/{len(eff)} (a flagged partner instead: "
          f"{int(np.sum(np.array(partner) & ~first.to_numpy()))}); adopted the hidden effect: "
          f"{int((eff['adopted'] == eff['hidden']).sum())}/{len(eff)}; nothing adopted: "
          f"{int(eff['adopted'].isna().sum())}; ranks_first (top or partner, and adopted: the "
          f"claim): {int(eff['ranks_first'].astype(bool).sum())}/{len(eff)}")
    print(f"main parameter |relative error|: median {rel.median():.1%}, max {rel.max():.1%} "
          f"({par.loc[rel.idxmax(), 'main']}, seed {par.loc[rel.idxmax(), 'seed']}); within 15 %: "
          f"{int((rel <= 0.15).sum())}/{len(par)}; interval contains the truth: simultaneous "
          f"{int(par['covers_family'].astype(bool).sum())}/{len(par)}, 95 % "
          f"{int(par['covers'].astype(bool).sum())}/{len(par)} (binomial test of the 95 % "
          f"level: {coverage_problem(par.to_dict('records')) or 'passes'}; the fit's noise-only interval: "
          f"{int(par['covers_noise'].astype(bool).sum())}/{len(par)}; median width, calibrated "
          f"/ noise-only: {width_ratio.median():.1f}x)")
    ratio = eff["ratio_to_oracle"]
    factor = eff["nominal_over_adopted"]
    print(f"adopted / oracle held-out error: median {ratio.median():.3f}, max {ratio.max():.3f} "
          f"(within 10 %: {int((ratio <= 1.10).sum())}/{len(eff)}); nominal / adopted: median "
          f"{factor.median():.2f}, min {factor.min():.2f} (>= 3: {int((factor >= 3).sum())}/{len(eff)})")
    raw = eff["error_fit"] / eff["error_oracle"]
    print(f"uncalibrated fit / oracle: median {raw.median():.3f}, max {raw.max():.3f} "
          f"(within 10 %: {int((raw <= 1.10).sum())}/{len(eff)})")
    nulls = frame[frame["hidden"] == NOTHING]
    print(f"null case: adopted {list(nulls['adopted'].fillna(NOTHING))}")
    per = eff.groupby("hidden", sort=False).agg(
        ranked_first=("top", lambda s: int((s == eff.loc[s.index, "hidden"]).sum())),
        rel_error_max=("rel_error", lambda s: float(s.abs().max())),
        covers=("covers", lambda s: int(s.dropna().astype(bool).sum()) if s.notna().any()
                else np.nan),
        covers_noise_only=("covers_noise", lambda s: int(s.dropna().astype(bool).sum())
                           if s.notna().any() else np.nan),
        ratio_to_oracle_max=("ratio_to_oracle", "max"),
        nominal_over_adopted_min=("nominal_over_adopted", "min"))
    return per


report(low, "low")

# %%
report(high, "high")

# %% [markdown]
# ## 5. The claims, recorded
# At the low noise level, over every seed run (not only those the acceptance suite covers), in
# the claims ledger (`figures/claims/lab_confusion.csv`), each verdict computed from the measured
# value and the threshold; and that the misses on the seeds the suite covers are exactly its
# documented strict xfails. The rows are the notebook's full claims only for the full default
# set (every effect, the null case, the low level, `check_claims`); otherwise marked `smoke`.

# %% [markdown]
# **The two error claims pass only beyond noise**, as the lab's other model comparisons
# (`notebooks/lab_hidden_effect.py`, `lab_dart_logs.py`). A stored case keeps its summary errors
# only, so the per-row errors are recomputed here from what it stores
# (`drift.lab.confusion.error_intervals`): its held-out logs generated again
# (deterministic in the case's effect, seed, size and noise), the ranking and the same-drive
# calibration made again (the adopted model: calibrated, as `error_adopted`), and each model's
# squared normalized error on every held-out row and state on the terms of its summary error —
# the adopted model and the oracle on `heldout_error`'s, the nominal model on the ranking's
# (its burn-in and scored rows, a diverged state counted as 10 scales). Their root mean square
# must be the stored summary errors (asserted below: a mismatch is a bug). The rows are cut into
# blocks of 2k rows inside one held-out log (`drift.lab.bootstrap.block_rows`), each replicate
# draws as many blocks with replacement, the same blocks for the three models
# (`draw_blocks`, `resampled_rms`; 2000 replicates), and each ratio gets its 95 % percentile
# interval per case. **The rule**: "within 10 % of the oracle's" passes when the *upper* end of
# adopted / oracle is at most 1.10 in every case, "at least 3× below the nominal's" when the
# *lower* end of nominal / adopted is at least 3 in every case; the measured value of each claim
# is that decisive end over the cases (`claim_bound`: the largest upper end, the smallest lower
# end). An intersection of per-case tests, each at its own level, needs no multiplicity
# correction; the point ratios of the stored rows (the table of section 3) are noted beside it.
# The per-row errors are stored once computed (`stored_case_errors`: recomputing the 27
# low-noise rankings takes about as long as computing them did, less the new-drive calibration
# and the signatures).

# %%
from drift.lab.bootstrap import claim_bound
from drift.lab.confusion import error_intervals

if "low" in noises:
    eff_low = low[low["hidden"] != NOTHING]
    t0 = time.perf_counter()
    ratios, recomputed = error_intervals(eff_low.to_dict("records"), size, jobs=jobs)
    print(f"per-row errors of {len(recomputed)} low-noise cases recomputed in "
          f"{time.perf_counter() - t0:.0f} s")
    stored_rows = eff_low[eff_low["adopted"].notna()].to_dict("records")
    for r, e in zip(stored_rows, recomputed):
        assert (e["hidden"], e["seed"], e["noise"]) == (r["hidden"], r["seed"], r["noise"])
        for name in ("adopted", "oracle", "nominal"):
            rms = float(np.sqrt(np.nanmean(e["sq"][name])))
            assert np.isclose(rms, r[f"error_{name}"], rtol=1e-9, atol=0.0), (
                f"{r['hidden']} seed {r['seed']}: per-row {name} error RMS {rms!r} is not the "
                f"stored {r[f'error_{name}']!r}")
    save_table(ratios, figures_dir, "table_lab_confusion_error_ratios")
    print(ratios.round(4).to_string(index=False))

# %%
from drift.claims import Ledger

assert len(rows) == len(hidden_list) * len(seeds) * len(noises)
assert all(np.isfinite(r["error_oracle"]) and np.isfinite(r["error_nominal"]) for r in rows)
ledger = Ledger("lab_confusion", figures_dir,
                full=check_claims and not effects and include_null and "low" in noises)
if "low" in noises:
    eff = low[low["hidden"] != NOTHING]
    par = eff[eff["main"].notna()]
    item, fig, cases_table_file = "lab: confusion", "fig_lab_confusion.png", "table_lab_cases.md"
    words = "the hidden effect ranks first among all library candidates, or a partner flagged inseparable"
    ledger.claim("lab_confusion.ranks_first", item, words, int(eff["ranks_first"].astype(bool).sum()),
                 "==", len(eff), kind="lab", what="cases (low noise) whose hidden effect (or a flagged partner) "
                 "tops the ranking and is adopted", note=f"{len(seeds)} seeds", figure=fig)
    words = "its main parameter is recovered within 15 %, with an interval containing the truth"
    ledger.claim("lab_confusion.parameter_within_15pct", item, words,
                 float(par["rel_error"].abs().max()), "<=", 0.15,
                 kind="lab", what="largest |relative error| of the main parameter (low noise)",
                 figure=cases_table_file)
    ledger.claim("lab_confusion.interval_covers", item, words,
                 int(par["covers_family"].astype(bool).sum()), "==", len(par),
                 kind="lab", what=f"simultaneous intervals (level 1 − 0.05/24) containing the truth (low noise)",
                 figure=cases_table_file)
    problem = coverage_problem(par.to_dict("records"))
    ledger.claim("lab_confusion.coverage_95", item, words, problem is None, "==", True,
                 kind="lab", what="the 95 % intervals miss no more often than their level allows "
                      "(binomial test, α = 0.05)",
                 note=f"{int(par['covers'].astype(bool).sum())} of {len(par)} contain the truth"
                      + (f"; {problem}" if problem else ""), figure=cases_table_file)
    words = ("the adopted model's held-out k-step error is within 10 % of the oracle's and at least "
             "3× below the nominal model's")
    ratios_file = "table_lab_confusion_error_ratios.md"
    vs_oracle = ratios[ratios["reference"] == "oracle"].reset_index(drop=True)
    vs_nominal = ratios[ratios["model"] == "nominal"].reset_index(drop=True)
    unscored = int(eff["adopted"].isna().sum())
    for claim_id, table, op, (threshold, said), end, col, extreme, pair in (
            ("lab_confusion.error_vs_oracle", vs_oracle, "<=", (1.10, "1.10"), ("largest", "upper", "hi"),
             "ratio_to_oracle", ("largest", "max"), "adopted model / oracle"),
            ("lab_confusion.error_vs_nominal", vs_nominal, ">=", (3.0, "3"), ("smallest", "lower", "lo"),
             "nominal_over_adopted", ("smallest", "min"), "nominal model / adopted model")):
        bound, note = claim_bound(table, op[0])
        inside = table[end[2]] <= threshold if op == "<=" else table[end[2]] >= threshold
        ledger.claim(claim_id, item, words, bound, op, threshold, kind="lab",
                     what=f"{end[0]} {end[1]} end of the 95 % intervals of the held-out error ratio "
                          f"{pair} (low noise, paired block bootstrap per case)",
                     note=note.split("; ")[0] + f"; {int(inside.sum())} of {len(table)} {end[1]} ends "
                          f"{op} {said}; {extreme[0]} point ratio of the stored rows "
                          f"{float(getattr(eff[col], extreme[1])()):.3f}"
                          + (f"; {unscored} case(s) adopted nothing" if unscored else ""),
                     figure=ratios_file)
    ledger.claim("lab_confusion.null_adopts_nothing", item, "with nothing hidden, nothing is adopted",
                 int(null_low["adopted"].isna().sum()), "==", len(null_low),
                 kind="lab", what="null cases (low noise) in which nothing is adopted", figure=fig)
    # the misses on the seeds the suite covers, against its documented strict xfails
    run = set(df["hidden"])
    wrong = {check: sorted(set(claims[check]["failed_on_covered_seeds"])
                           ^ {c for c in documented[check] if c[0] in run and c[1] in seeds})
             for check in CHECK_OF}
    ledger.claim("lab_confusion.misses_as_documented", item,
                 "the acceptance suite documents each miss of its cases as a strict xfail",
                 sum(len(v) for v in wrong.values()), "==", 0,
                 kind="lab", what="misses on the suite's (size, seed) cases that differ from its documented xfails",
                 note="; ".join(f"{k}: {v}" for k, v in wrong.items() if v)
                      or (f"seeds covered: {sorted(covered)}" if covered else
                          "this size is not the suite's: nothing to compare"),
                 figure=cases_table_file)
ledger.table()
