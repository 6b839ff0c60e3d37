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
# `figures/table_lab_confusion_high` and `figures/table_lab_cases`, and the Fig
# `figures/fig_lab_confusion`.)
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
# disk). The last section asserts the claims at the low level — allowing exactly the misses
# that the acceptance suite documents as strict xfails for this size and seed — and reports
# the high level with numbers, asserting nothing there: the issue makes no claim for it.
#
# Default size: the CI size of the acceptance suite (`drift.lab.confusion.CI`: 3 training and
# 2 held-out logs of 20 s, a 5-step horizon, two re-fitted base parameters) with seeds 0, 1, 2:
# 60 cases. Measured: 39 min of compute (39 s per case, about half of it the two chain
# calibrations of 8 replicates each) and 20 min of wall time with `jobs = 2` on a 2-core
# machine; a re-run reads the cached cases back in seconds.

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
check_claims = True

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

# %%
use_style()
fig, axes = plt.subplots(1, len(noises), figsize=(5.6 * len(noises), 4.4), squeeze=False)
for ax, noise in zip(axes[0], noises):
    t = tables[noise]
    ax.imshow(t.to_numpy(), cmap="Blues", vmin=0, vmax=max(len(seeds), 1), aspect="auto")
    ax.grid(False)
    ax.set_xticks(range(t.shape[1]), t.columns, rotation=50, ha="right")
    ax.set_yticks(range(t.shape[0]), t.index)
    for i in range(t.shape[0]):
        for j in range(t.shape[1]):
            n = int(t.iat[i, j])
            if n:
                ax.text(j, i, str(n), ha="center", va="center",
                        color="white" if n > len(seeds) / 2 else "black", fontsize=8)
    ax.set_xlabel("ranked first")
    ax.set_ylabel("hidden")
    ax.set_title(f"sensor noise {noise!r}: {len(seeds)} seed(s) per row")
fig.tight_layout()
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
    print(f"ranked first: {int(first.sum())}/{len(eff)} (a flagged partner instead: "
          f"{int(np.sum(np.array(partner) & ~first.to_numpy()))}); adopted the hidden effect: "
          f"{int((eff['adopted'] == eff['hidden']).sum())}/{len(eff)}; nothing adopted: "
          f"{int(eff['adopted'].isna().sum())}")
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

# %%
assert len(rows) == len(hidden_list) * len(seeds) * len(noises)
assert all(np.isfinite(r["error_oracle"]) and np.isfinite(r["error_nominal"]) for r in rows)
if check_claims:
    assert "low" in noises, "the claims are stated at the low noise level"
    run = set(df["hidden"])
    if not covered:
        print("this size is not the suite's CI or FULL size: the four checks are reported above, "
              "not asserted")
    for check in CHECK_OF:
        # exactly the suite's strict xfails, on the (size, seed) cases the suite covers
        expected = {c for c in documented[check] if c[0] in run and c[1] in seeds}
        assert set(claims[check]["failed_on_covered_seeds"]) == expected, (check, claims[check])
    # the 95 % intervals of the covered cases miss no more often than their level allows
    suite = [r for r in rows if r["noise"] == "low" and r["seed"] in covered
             and r["covers"] is not None]
    if suite:
        assert coverage_problem(suite) is None, coverage_problem(suite)
    assert null_low["adopted"].isna().all(), null_low[["seed", "adopted", "verdict"]]
