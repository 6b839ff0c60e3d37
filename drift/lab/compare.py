"""Compare models with measurements: per-state RMSE, NRMSE and fit % for every horizon.

The prediction contract (what every predictor of the lab returns, e.g.
:func:`drift.lab.baselines.persistence`):

* ``measured``: a tidy DataFrame as :func:`drift.logs.convert` writes it (columns ``t``
  (s), ``episode``, ``vx``, ``vy`` (m/s), ``r`` (rad/s), ``omega`` (rad/s),
  ``delta_cmd``, ``throttle_cmd`` (normalized commands), one row per 0.05 s control step,
  several episodes possible, rows of an episode consecutive and in time order).
* ``predictions``: ``dict[int | "free", DataFrame]``: for a horizon ``k`` (int >= 1), row
  ``i`` holds the prediction of row ``i`` made ``k`` steps earlier (from the measured state
  at row ``i - k`` and the logged commands in between); ``"free"`` is the free simulation
  from each episode's first row on the logged commands. Same index as ``measured``,
  columns ``vx, vy, r, omega``, NaN where no prediction exists (the first ``k`` rows of an
  episode).

Metrics, for one state ``y`` (measured) and ``yhat`` (predicted), over the ``n`` rows where
both are finite (MATLAB System Identification Toolbox ``compare`` for ``fit_pct``)::

    rmse    = sqrt(mean((y - yhat)^2))                            [unit of the state]
    nrmse   = rmse / std(y)         (population std over the same rows)      [-]
    fit_pct = 100 (1 - ||y - yhat|| / ||y - mean(y)||) = 100 (1 - nrmse)     [%]

so a perfect prediction has ``fit_pct = 100`` and predicting the mean ``fit_pct = 0``.
By default the rows are the same for every model at a given horizon (``common_rows``), so
two models are scored on exactly the same samples.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd

#: Predicted states (SYSTEM.md §7 names) with their units.
STATES: tuple[str, ...] = ("vx", "vy", "r", "omega")
STATE_UNITS: dict[str, str] = {"vx": "m/s", "vy": "m/s", "r": "rad/s", "omega": "rad/s"}
#: Logged commands (normalized, dimensionless).
INPUTS: tuple[str, ...] = ("delta_cmd", "throttle_cmd")
#: Control interval of the tidy data (s).
DT: float = 0.05


class LabDataError(ValueError):
    """Measured data or predictions that cannot be compared (the message names the problem)."""


def horizon_key(h) -> int | str:
    """A valid horizon key: an integer ``k >= 1`` (steps) or ``"free"``."""
    if isinstance(h, str):
        if h == "free":
            return h
        raise LabDataError(f"horizon {h!r} is neither an integer >= 1 nor 'free'")
    if isinstance(h, (bool, np.bool_)) or not isinstance(h, (int, np.integer)) or h < 1:
        raise LabDataError(f"horizon {h!r} is neither an integer >= 1 nor 'free'")
    return int(h)


def horizon_order(h) -> float:
    """Sort key of a horizon: steps, ``"free"`` last."""
    return np.inf if h == "free" else float(h)


def check_measured(measured, columns: Sequence[str] = STATES, what: str = "measured") -> pd.DataFrame:
    """Validate a tidy measured DataFrame; return it unchanged.

    Raises :class:`LabDataError` when it is not a DataFrame, is empty, lacks a column of
    ``columns`` (or ``episode``), has a duplicated index, or a column is NaN everywhere.
    """
    if not isinstance(measured, pd.DataFrame):
        raise LabDataError(f"{what} must be a pandas DataFrame, got {type(measured).__name__}")
    if len(measured) == 0:
        raise LabDataError(f"{what} has no rows")
    missing = [c for c in ("episode", *columns) if c not in measured.columns]
    if missing:
        raise LabDataError(f"{what} lacks column(s) {missing}; it has {list(measured.columns)}")
    if not measured.index.is_unique:
        raise LabDataError(f"{what} has a duplicated index; predictions are matched by index")
    for c in columns:
        values = pd.to_numeric(measured[c], errors="coerce")
        if not np.isfinite(values.to_numpy(dtype=float)).any():
            raise LabDataError(f"{what} column {c!r} has no finite value")
    return measured


def check_prediction(measured: pd.DataFrame, pred, what: str,
                     columns: Sequence[str] = STATES) -> pd.DataFrame:
    """Validate one prediction table against ``measured`` (same index, the state columns)."""
    if not isinstance(pred, pd.DataFrame):
        raise LabDataError(f"{what} must be a pandas DataFrame, got {type(pred).__name__}")
    if not pred.index.equals(measured.index):
        raise LabDataError(f"{what} has a different index from the measured data "
                           f"({len(pred)} rows against {len(measured)}); predictions are matched "
                           "row by row")
    missing = [c for c in columns if c not in pred.columns]
    if missing:
        raise LabDataError(f"{what} lacks column(s) {missing}; it has {list(pred.columns)}")
    return pred


def check_predictions(measured: pd.DataFrame, predictions, what: str = "predictions",
                      columns: Sequence[str] = STATES) -> dict:
    """Validate a ``{horizon: DataFrame}`` mapping; return it with normalized keys."""
    if not isinstance(predictions, Mapping) or not predictions:
        raise LabDataError(f"{what} must be a non-empty dict {{horizon: DataFrame}}, got "
                           f"{type(predictions).__name__}")
    out = {}
    for h, pred in predictions.items():
        key = horizon_key(h)
        out[key] = check_prediction(measured, pred, f"{what}[{key!r}]", columns)
    return out


def check_models(measured: pd.DataFrame, predictions_by_model, columns: Sequence[str] = STATES
                 ) -> dict[str, dict]:
    """Validate ``{model name: {horizon: DataFrame}}``."""
    if not isinstance(predictions_by_model, Mapping) or not predictions_by_model:
        raise LabDataError("predictions_by_model must be a non-empty dict {model name: predictions}")
    return {str(name): check_predictions(measured, p, f"predictions of model {name!r}", columns)
            for name, p in predictions_by_model.items()}


def metrics(y, yhat) -> dict[str, float]:
    """RMSE, NRMSE, fit % and n of one state over the rows where both are finite (module doc).

    ``y``, ``yhat``: (N,) arrays in the state's unit. With fewer than 2 usable rows, or a
    constant ``y``, the undefined metrics are NaN.
    """
    y = np.asarray(y, dtype=float)
    yhat = np.asarray(yhat, dtype=float)
    if y.shape != yhat.shape or y.ndim != 1:
        raise LabDataError(f"metrics needs two equal 1-D arrays, got shapes {y.shape} and {yhat.shape}")
    ok = np.isfinite(y) & np.isfinite(yhat)
    n = int(ok.sum())
    if n == 0:
        return {"rmse": np.nan, "nrmse": np.nan, "fit_pct": np.nan, "n": 0}
    e = y[ok] - yhat[ok]
    rmse = float(np.sqrt(np.mean(e ** 2)))
    spread = float(np.sqrt(np.mean((y[ok] - y[ok].mean()) ** 2)))
    if n < 2 or spread == 0.0:
        return {"rmse": rmse, "nrmse": np.nan, "fit_pct": np.nan, "n": n}
    return {"rmse": rmse, "nrmse": rmse / spread, "fit_pct": 100.0 * (1.0 - rmse / spread), "n": n}


def compare(measured: pd.DataFrame, predictions_by_model: Mapping[str, Mapping], *,
            states: Sequence[str] = STATES, rows=None, common_rows: bool = True) -> pd.DataFrame:
    """Per-state RMSE, NRMSE and fit % of every model at every horizon (as MATLAB ``compare``).

    Parameters
    ----------
    measured : tidy measured data (module doc).
    predictions_by_model : ``{model name: {horizon: DataFrame}}`` (the prediction contract).
    states : states to score.
    rows : optional boolean mask (array or Series aligned with ``measured``) restricting the
        rows scored, e.g. one operating region or the held-out episodes.
    common_rows : score every model at a horizon on the rows where *all* models that have
        that horizon predict the state (fair comparison); False: each model on its own rows.

    Returns
    -------
    DataFrame with one row per (model, horizon, state): ``model``, ``horizon`` (int steps
    or ``"free"``), ``horizon_s`` (s; NaN for free), ``state``, ``unit``, ``rmse`` (state
    unit), ``nrmse`` (-), ``fit_pct`` (%), ``n`` (rows used); sorted by model, horizon, state.
    """
    check_measured(measured, states)
    models = check_models(measured, predictions_by_model, states)
    mask = _row_mask(measured, rows)
    horizons = sorted({h for p in models.values() for h in p}, key=horizon_order)
    out = []
    for h in horizons:
        having = {name: p[h] for name, p in models.items() if h in p}
        for s in states:
            y = measured[s].to_numpy(dtype=float)
            usable = mask & np.isfinite(y)
            if common_rows:
                for pred in having.values():
                    usable &= np.isfinite(pred[s].to_numpy(dtype=float))
            for name, pred in having.items():
                yhat = pred[s].to_numpy(dtype=float)
                m = metrics(np.where(usable, y, np.nan), yhat)
                out.append({"model": name, "horizon": h,
                            "horizon_s": np.nan if h == "free" else h * DT,
                            "state": s, "unit": STATE_UNITS.get(s, ""), **m})
    table = pd.DataFrame(out)
    order = {name: i for i, name in enumerate(models)}
    table["_m"] = table.model.map(order)
    table["_h"] = table.horizon.map(horizon_order)
    table["_s"] = table.state.map({s: i for i, s in enumerate(states)})
    return (table.sort_values(["_m", "_h", "_s"]).drop(columns=["_m", "_h", "_s"])
            .reset_index(drop=True))


def _row_mask(measured: pd.DataFrame, rows) -> np.ndarray:
    if rows is None:
        return np.ones(len(measured), dtype=bool)
    if isinstance(rows, pd.Series):
        if not rows.index.equals(measured.index):
            raise LabDataError("rows mask has a different index from the measured data")
        rows = rows.to_numpy()
    mask = np.asarray(rows)
    if mask.dtype != bool or mask.shape != (len(measured),):
        raise LabDataError(f"rows must be a boolean mask of {len(measured)} rows, got dtype "
                           f"{mask.dtype} shape {mask.shape}")
    if not mask.any():
        raise LabDataError("rows mask selects no row")
    return mask.copy()


def wide_table(table: pd.DataFrame, value: str = "rmse") -> pd.DataFrame:
    """``compare``'s table pivoted for reading: one row per (model, horizon), one column per state."""
    if value not in table.columns:
        raise LabDataError(f"table has no column {value!r}")
    wide = table.pivot_table(index=["model", "horizon"], columns="state", values=value,
                             sort=False)
    states = [s for s in dict.fromkeys(table.state)]
    # reindex, not select: a state whose values are all NaN (fit % of a constant state) has no
    # pivot column, and stays as a column of NaN
    return wide.reindex(columns=states).reset_index().rename_axis(columns=None)


def horizon_figure(table: pd.DataFrame, value: str = "rmse", states: Sequence[str] | None = None):
    """The error-against-horizon curve: ``value`` against the horizon (s), one panel per
    state, one line per model; the free simulation is drawn at the right end, apart.

    ``table``: the output of :func:`compare`. Returns the matplotlib figure.
    """
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    use_style()
    states = list(states or dict.fromkeys(table.state))
    fig, axes = plt.subplots(1, len(states), figsize=(2.6 * len(states), 2.6), squeeze=False)
    finite = table[table.horizon != "free"]
    right = float(finite.horizon_s.max()) if len(finite) else 1.0
    free_x = right * 1.25 if len(finite) else 1.0
    for ax, s in zip(axes[0], states):
        part = table[table.state == s]
        for i, (name, m) in enumerate(part.groupby("model", sort=False)):
            color = f"C{i}"
            k = m[m.horizon != "free"]
            ax.plot(k.horizon_s, k[value], "o-", color=color, ms=3, label=name)
            f = m[m.horizon == "free"]
            if len(f):
                ax.plot([free_x], f[value], "s", color=color, ms=5)
        if len(finite):
            ax.axvline(0.5 * (right + free_x), color="0.7", lw=0.8)
            ticks = list(ax.get_xticks())
            ticks = [t for t in ticks if 0 <= t <= right] + [free_x]
            ax.set_xticks(ticks)
            ax.set_xticklabels([f"{t:g}" for t in ticks[:-1]] + ["free"])
        unit = "%" if value == "fit_pct" else ("-" if value == "nrmse" else STATE_UNITS.get(s, ""))
        ax.set_title(s)
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(f"{value} ({unit})")
    axes[0, 0].legend(loc="best")
    fig.tight_layout()
    return fig


def overlay_figure(measured: pd.DataFrame, predictions_by_model: Mapping[str, Mapping],
                   horizon=1, *, episode=None, t_window: tuple[float, float] | None = None,
                   states: Sequence[str] = STATES):
    """Time-series overlay: measured states and each model's ``horizon``-step prediction.

    ``episode``: which episode (default: the first); ``t_window``: (t0, t1) in s of the
    episode clock ``t`` (default: the whole episode). Returns the matplotlib figure.
    """
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    check_measured(measured, states)
    models = check_models(measured, predictions_by_model, states)
    key = horizon_key(horizon)
    if not any(key in p for p in models.values()):
        raise LabDataError(f"no model has horizon {key!r}")
    if "t" not in measured.columns:
        raise LabDataError("measured lacks column 't' (s) needed for the time axis")
    episode = measured.episode.iloc[0] if episode is None else episode
    sel = (measured.episode == episode).to_numpy().copy()
    if not sel.any():
        raise LabDataError(f"episode {episode!r} not in the measured data; it has "
                           f"{sorted(measured.episode.unique().tolist())}")
    t = measured.t.to_numpy(dtype=float)
    if t_window is not None:
        t0, t1 = map(float, t_window)
        sel &= (t >= t0) & (t <= t1)
        if not sel.any():
            raise LabDataError(f"no row of episode {episode!r} in t_window {t_window}")
    use_style()
    fig, axes = plt.subplots(len(states), 1, figsize=(7.0, 1.5 * len(states) + 0.4), sharex=True,
                             squeeze=False)
    label = "free simulation" if key == "free" else f"{key}-step ({key * DT:g} s) prediction"
    for ax, s in zip(axes[:, 0], states):
        ax.plot(t[sel], measured[s].to_numpy(dtype=float)[sel], color="k", lw=1.2, label="measured")
        for i, (name, p) in enumerate(models.items()):
            if key in p:
                ax.plot(t[sel], p[key][s].to_numpy(dtype=float)[sel], color=f"C{i}", lw=0.9,
                        label=name)
        ax.set_ylabel(f"{s} ({STATE_UNITS.get(s, '')})")
    axes[0, 0].set_title(f"episode {episode}: {label}")
    axes[0, 0].legend(loc="best", ncol=len(models) + 1)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    return fig
