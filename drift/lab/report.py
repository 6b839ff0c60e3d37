"""The comparison-and-diagnosis report: every table and figure of the lab's "compare" and
"where it fails" steps for a set of models on one dataset, and a Markdown summary.

:func:`comparison_report` runs, in order (the section numbers of the Markdown it returns):

1. :func:`drift.lab.compare.compare` for every model and horizon (table ``lab_compare``,
   the RMSE pivot ``lab_compare_rmse``, figures ``lab_error_vs_horizon`` and ``lab_overlay``);
2. per diagnosed model: the residual tests (``lab_resid_<model>``), the error by operating
   region (``lab_regions_<model>``) and its heat maps (``lab_heatmap_<model>_<x>_<y>``), the
   worst segments (``lab_worst_<model>``), the engineering plots of the free simulation
   (``lab_engineering_<model>``, when the model has ``"free"``) and, with held-out episodes
   named, the residual model (``lab_residual_model_<model>``).

Tables are written with :func:`drift.plotting.save_table` (CSV + Markdown), figures with
:func:`drift.plotting.save_figure` (PNG + PDF), the summary as ``comparison.md``; all atomic.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from drift.lab import compare as cmp
from drift.lab import engineering, regions, residuals
from drift.lab.compare import DT, LabDataError


def _slug(name: str) -> str:
    slug = re.sub(r"[^A-Za-z0-9]+", "_", str(name)).strip("_").lower()
    return slug or "model"


def _md(df: pd.DataFrame, floatfmt: str = ".4g") -> str:
    return df.to_markdown(index=False, floatfmt=floatfmt)


def comparison_report(measured: pd.DataFrame, predictions_by_model: Mapping[str, Mapping],
                      out_dir, *, diagnose: Sequence[str] | None = None,
                      region_horizon: int | None = None, overlay_horizon=None,
                      overlay_episode=None, heldout_episodes: Sequence | None = None,
                      max_lag: int = 20, n_worst: int = 5, worst_window: int = 20,
                      seed: int = 0, title: str = "Model against measurements",
                      figures: bool = True, states: Sequence[str] = cmp.STATES,
                      episode_names: Mapping | None = None) -> str:
    """Write the lab's comparison tables and figures into ``out_dir``; return the Markdown.

    Parameters
    ----------
    measured : tidy measured data (:mod:`drift.lab.compare`).
    predictions_by_model : ``{model name: {horizon: DataFrame}}``.
    out_dir : directory for the tables, figures and ``comparison.md``.
    diagnose : models to diagnose in section 2 (default: every model).
    region_horizon : horizon (steps) whose errors the region tables, heat maps and worst
        segments use (default: the largest horizon <= 10 all diagnosed models have).
    overlay_horizon, overlay_episode : what the overlay figure shows (default: the region
        horizon, the first episode).
    heldout_episodes : episodes held out for the residual model (the others train it); None:
        no residual model.
    max_lag : of the residual tests (steps).
    seed : seeds the one ``numpy.random.Generator`` of the bootstrap and the residual model.
    figures : False: write the tables and the Markdown only (drawing is most of the run time).
    states : the measured states compared (default all four; leave out one the logs do not
        measure, e.g. ``omega`` without a wheel encoder).
    episode_names : episode -> the log it comes from (as the user named it): the worst-segment
        table and figure name a segment by its log (column ``log``) instead of its episode
        number (an episode is a stretch of a log).

    Returns the Markdown summary (also written as ``out_dir/comparison.md``).
    """
    from drift.paths import atomic_write_text
    from drift.plotting import save_figure, save_table
    import matplotlib.pyplot as plt

    states = tuple(states)
    cmp.check_measured(measured, (*states, *cmp.INPUTS))
    models = cmp.check_models(measured, predictions_by_model, states)
    diagnose = list(models) if diagnose is None else [str(d) for d in diagnose]
    unknown = [d for d in diagnose if d not in models]
    if unknown:
        raise LabDataError(f"diagnose names unknown model(s) {unknown}; models are {list(models)}")
    if region_horizon is None:
        common = set.intersection(*[{h for h in models[m] if h != "free"} for m in diagnose]) \
            if diagnose else set()
        small = sorted(h for h in common if h <= 10)
        region_horizon = small[-1] if small else (min(common) if common else None)
    else:
        region_horizon = cmp.horizon_key(region_horizon)
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    written: list[Path] = []

    def fig_out(name, draw, *args, **kwargs):
        """Draw (``draw(*args, **kwargs)``) and write a figure, unless ``figures`` is False."""
        if figures:
            fig = draw(*args, **kwargs)
            written.extend(save_figure(fig, out, name))
            plt.close(fig)
        return name

    lines = [f"## {title}", ""]
    episodes = sorted(pd.unique(measured.episode).tolist())
    lines += [f"{len(measured)} rows ({len(measured) * DT:.1f} s at {1 / DT:g} Hz) in "
              f"{len(episodes)} episode(s); models: {', '.join(models)}.", ""]

    # 1. compare
    table = cmp.compare(measured, models, states=states)
    written.extend(save_table(table, out, "lab_compare"))
    wide = cmp.wide_table(table, "rmse")
    written.extend(save_table(wide, out, "lab_compare_rmse"))
    fit = cmp.wide_table(table, "fit_pct")
    fig_out("lab_error_vs_horizon", cmp.horizon_figure, table)
    lines += ["### 1. Prediction error", "",
              f"RMSE per state ({', '.join(states)}; vx, vy in m/s; r, omega in rad/s); horizon "
              "in control steps of "
              f"{DT:g} s, `free` = free simulation on the logged commands; every model scored "
              "on the same rows:", "", _md(wide), "",
              "Fit % (MATLAB `compare`: 100 (1 - |y - yhat| / |y - mean y|)):", "", _md(fit, ".1f"),
              ""]
    ov_h = region_horizon if overlay_horizon is None else overlay_horizon
    if ov_h is not None:
        fig_out("lab_overlay", cmp.overlay_figure, measured, models, ov_h,
                episode=overlay_episode, states=states)
        if figures:         # --no-figures: the report names no figure it did not draw
            lines += [f"Figures: `lab_error_vs_horizon`, `lab_overlay` (horizon {ov_h}).", ""]

    # 2. per-model diagnosis
    for name in diagnose:
        preds, slug = models[name], _slug(name)
        lines += [f"### 2. Where {name} fails", ""]
        if 1 in preds:
            res = residuals.resid(measured, preds[1], max_lag=max_lag, states=states)
            written.extend(save_table(res.verdicts, out, f"lab_resid_{slug}"))
            fig_out(f"lab_resid_{slug}", residuals.resid_figure, res)
            lines += ["Residual tests (one-step residuals, 99% bounds; lag 0 = the command the "
                      "prediction used, lag d > 0 = a command d steps older):", ""]
            lines += [f"- {v}" for v in res.summary()] + [""]
        else:
            lines += ["No one-step prediction: residual tests skipped.", ""]
        if region_horizon is not None and region_horizon in preds:
            pred = preds[region_horizon]
            by_region = regions.error_by_region(measured, pred, rng=rng, states=states)
            written.extend(save_table(by_region, out, f"lab_regions_{slug}"))
            worst_state = (table[(table.model == name) & (table.horizon == region_horizon)]
                           .sort_values("nrmse", ascending=False).state.iloc[0])
            ops = regions.operating_variables(measured)
            pairs = [(x, y) for x, y in regions.PAIRS
                     if np.isfinite(ops[x]).any() and np.isfinite(ops[y]).any()]
            for x, y in pairs:
                r, c = regions.region_heatmap(measured, pred, x, y, worst_state)
                fig_out(f"lab_heatmap_{slug}_{x}_{y}", regions.heatmap_figure, r, c, worst_state,
                        f"{name}: {region_horizon}-step error of {worst_state}")
            lines += [f"Error of the {region_horizon}-step prediction by operating region "
                      f"(table `lab_regions_{slug}`, block-bootstrap 95% intervals); the bin with "
                      "the largest RMSE of each variable:", "",
                      _md(_worst_bins(by_region)), ""]
            if figures:
                lines += [f"Heat maps of {worst_state} (the state with the largest NRMSE): "
                          + ", ".join(f"`lab_heatmap_{slug}_{x}_{y}`" for x, y in pairs), ""]
            try:
                worst = regions.worst_segments(measured, pred, window=worst_window, n=n_worst,
                                               states=states)
            except LabDataError as exc:
                lines += [f"Worst segments: {exc}.", ""]
            else:
                if episode_names:       # a segment named by its log, as the report names it
                    worst = worst.assign(log=worst["episode"].map(dict(episode_names)))
                written.extend(save_table(worst, out, f"lab_worst_{slug}"))
                show = {m: p[region_horizon] for m, p in models.items() if region_horizon in p}
                fig_out(f"lab_worst_{slug}", regions.segments_figure, measured, show, worst,
                        states=states)
                # the episode number is the data's own (a log cut at left-out rows holds
                # several): beside a log's name it would read as another log's
                cols = ["log" if episode_names else "episode", "t_start", "t_end", "score",
                        *[f"rmse_{s}" for s in states], "region"]
                lines += [f"Worst {worst_window * DT:g} s segments (score: RMS error in units of "
                          "each state's std):", "", _md(worst[cols], ".3g"), ""]
        if "free" in preds:
            eng = engineering.engineering_comparison(measured, preds["free"], states=states)
            for key, df in eng.items():
                written.extend(save_table(df, out, f"lab_engineering_{slug}_{key}"))
            fig_out(f"lab_engineering_{slug}", engineering.engineering_figure, eng,
                    f"{name}: log against free simulation")
            lines += [_engineering_summary(eng), ""]
        if heldout_episodes is not None and 1 in preds:
            from drift.lab.residual_model import fit_residual_model

            held = measured.episode.isin(list(heldout_episodes)).to_numpy()
            if held.all() or not held.any():
                raise LabDataError("heldout_episodes must name some but not all episodes")
            train_rows, held_rows = measured[~held], measured[held]
            model = fit_residual_model(train_rows, preds[1][~held], held_rows, preds[1][held], rng=rng)
            written.extend(save_table(model.importance, out, f"lab_residual_model_{slug}"))
            top = model.importance.head(5)
            lines += [f"Residual model (ARD GP on {model.n_train} training rows, scored on "
                      f"{model.n_heldout} held-out rows): it removes "
                      f"{100 * model.explained_fraction:.0f}% of the held-out one-step squared "
                      "error (" + ", ".join(f"{s} {100 * v:.0f}%" for s, v in
                                            model.explained_by_state.items()) + "); the inputs "
                      "the residual depends on most (permutation importance): "
                      + ", ".join(f"{r.feature} ({r.importance:.3g})" for r in top.itertuples())
                      + ".", ""]
    lines += ["Files: " + ", ".join(sorted({p.stem for p in written})), ""]
    text = "\n".join(lines)
    atomic_write_text(out / "comparison.md", text)
    return text


def _worst_bins(by_region: pd.DataFrame) -> pd.DataFrame:
    """Per (variable, state), the bin with the largest RMSE among bins with >= 20 rows."""
    b = by_region[by_region["count"] >= 20]
    if len(b) == 0:
        return pd.DataFrame(columns=["variable", "state", "bin", "count", "rmse", "ci_lo", "ci_hi"])
    idx = b.groupby(["variable", "state"], sort=False).rmse.idxmax()
    return b.loc[idx, ["variable", "state", "bin", "count", "rmse", "ci_lo", "ci_hi"]]


def _engineering_summary(eng: Mapping[str, pd.DataFrame]) -> str:
    parts = ["Engineering plots (log against the free simulation on the logged commands):"]
    c = eng["steady_circles"]
    log, mod = c[c.source == "log"], c[c.source == "model"]
    if len(log):
        parts.append(f"{len(log)} steady circle segment(s); median radius log "
                     f"{log.radius.median():.2f} m against model {mod.radius.median():.2f} m, "
                     f"sideslip {log.beta.median():.1f} against {mod.beta.median():.1f} deg.")
    else:
        parts.append("no steady circle segment detected (a steady circle is at least 1 s of "
                     "nearly constant commands, speed >= 0.3 m/s and |r| >= 0.2 rad/s, with "
                     "|dv/dt| <= 0.5 m/s^2 and |dr/dt| <= 1 rad/s^2: these logs hold none, so the "
                     "steady-circle panel is empty).")
    s = eng["step_steer"]
    log, mod = s[s.source == "log"], s[s.source == "model"]
    if len(log):
        parts.append(f"{len(log)} steering step(s); median rise time log {log.rise_time.median():.2f} s "
                     f"against model {mod.rise_time.median():.2f} s, yaw-rate gain "
                     f"{log.gain.median():.2f} against {mod.gain.median():.2f} rad/s per unit.")
    else:
        parts.append("no steering step detected.")
    return " ".join(parts)


__all__ = ["comparison_report"]
