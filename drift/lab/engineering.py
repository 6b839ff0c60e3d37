"""Vehicle-engineering plots, made the same way for the log and for the model re-run on its inputs.

Each analysis takes a tidy table (``t`` s, ``episode``, ``vx``, ``vy`` m/s, ``r``, ``omega``
rad/s, ``delta_cmd``, ``throttle_cmd``) and returns its numbers as a DataFrame; the model's
table is the log with the states replaced by the model's free simulation on the logged
commands (:func:`rerun_table`). The gap between the two is the diagnosis:

* :func:`yaw_rate_gain`: ``r / delta_cmd`` (rad/s per unit command) against speed, per
  steering side (the DART steering map is asymmetric), median and quartiles per speed bin,
  over rows with ``|delta_cmd| >= min_steer``;
* :func:`sideslip_vs_lateral_acc`: sideslip ``beta = atan2(vy, vx)`` (deg) against the
  lateral acceleration ``a_y = vx r + d(vy)/dt`` (m/s^2, the derivative by central
  differences inside each episode);
* :func:`steady_circles`: quasi-steady segments (every derivative of ``vx, vy, r`` small and
  the commands constant for at least ``min_rows`` rows): speed, yaw rate, radius
  ``V / |r|``, sideslip;
* :func:`step_steer`: steering steps (a jump of at least ``min_step`` held for ``hold_s``):
  yaw-rate change, gain, delay to 10%, rise time 10-90% and overshoot.

Steady segments and steering steps are detected on the *log*; the model's numbers are
evaluated on the same rows (``segments=`` / ``steps=``), so each log row has its model twin.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from drift.lab.compare import DT, STATES, LabDataError, check_measured, check_prediction

_COLUMNS = ("t", "vx", "vy", "r", "delta_cmd", "throttle_cmd")   # no analysis needs omega


def rerun_table(measured: pd.DataFrame, prediction: pd.DataFrame, states: Sequence[str] = STATES
                ) -> pd.DataFrame:
    """The log with its states replaced by a prediction (normally ``predictions["free"]``)."""
    check_measured(measured, states)
    check_prediction(measured, prediction, "prediction", states)
    out = measured.copy()
    for s in states:
        out[s] = prediction[s].to_numpy(dtype=float)
    return out


def _blocks(data: pd.DataFrame) -> list[np.ndarray]:
    ep = data.episode.to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    return np.split(np.arange(len(ep)), starts[1:])


def _derivative(data: pd.DataFrame, column: str, smooth: int = 1) -> np.ndarray:
    """d(column)/dt (unit/s) by central differences inside each episode, after a centred
    moving average over ``smooth`` rows."""
    y = data[column].to_numpy(dtype=float)
    t = data.t.to_numpy(dtype=float)
    out = np.full(len(y), np.nan)
    for b in _blocks(data):
        if len(b) < 3:
            continue
        yb = pd.Series(y[b]).rolling(smooth, center=True, min_periods=1).mean().to_numpy() \
            if smooth > 1 else y[b]
        out[b] = np.gradient(yb, t[b])
    return out


def _frame(rows: list[dict], columns: Sequence[str], keep: Sequence[str] = ()) -> pd.DataFrame:
    """Rows as a DataFrame with float columns (also when empty), except those in ``keep``."""
    df = pd.DataFrame(rows, columns=list(columns))
    return df.astype({c: float for c in columns if c not in keep})


def _quantile_summary(x: np.ndarray, y: np.ndarray, edges: np.ndarray, min_count: int
                      ) -> list[dict]:
    rows = []
    idx = np.searchsorted(edges, x, side="right") - 1
    for j in range(len(edges) - 1):
        v = y[(idx == j) & np.isfinite(y)]
        if len(v) < min_count:
            continue
        q25, q50, q75 = np.quantile(v, [0.25, 0.5, 0.75])
        rows.append({"lo": edges[j], "hi": edges[j + 1], "mid": 0.5 * (edges[j] + edges[j + 1]),
                     "count": len(v), "median": q50, "q25": q25, "q75": q75})
    return rows


def yaw_rate_gain(data: pd.DataFrame, *, speed_edges: Sequence[float] = tuple(np.arange(0.0, 4.01, 0.25)),
                  min_steer: float = 0.1, min_count: int = 5) -> pd.DataFrame:
    """Yaw-rate gain ``r / delta_cmd`` ((rad/s) per unit command) against speed (m/s).

    Returns one row per (side, speed bin) with at least ``min_count`` rows: ``side``
    (``left`` for ``delta_cmd > 0``, ``right``), ``lo``, ``hi``, ``mid`` (m/s), ``count``,
    ``median``, ``q25``, ``q75`` of the gain.
    """
    check_measured(data, _COLUMNS, "data")
    if not min_steer > 0:
        raise LabDataError(f"min_steer must be positive, got {min_steer}")
    edges = np.asarray(speed_edges, dtype=float)
    speed = np.hypot(data.vx.to_numpy(dtype=float), data.vy.to_numpy(dtype=float))
    d = data.delta_cmd.to_numpy(dtype=float)
    gain = np.where(np.abs(d) >= min_steer, data.r.to_numpy(dtype=float) / np.where(d == 0, 1, d), np.nan)
    rows = []
    for side, sel in (("left", d >= min_steer), ("right", d <= -min_steer)):
        for r in _quantile_summary(speed[sel], gain[sel], edges, min_count):
            rows.append({"side": side, **r})
    return _frame(rows, ["side", "lo", "hi", "mid", "count", "median", "q25", "q75"], keep=("side",))


def lateral_acceleration(data: pd.DataFrame) -> np.ndarray:
    """``a_y = vx r + d(vy)/dt`` (m/s^2), body-frame lateral acceleration of the CoM."""
    return data.vx.to_numpy(dtype=float) * data.r.to_numpy(dtype=float) + _derivative(data, "vy")


def sideslip_vs_lateral_acc(data: pd.DataFrame, *, ay_edges: Sequence[float] =
                            tuple(np.arange(-10.0, 10.01, 1.0)), min_speed: float = 0.3,
                            min_count: int = 5) -> pd.DataFrame:
    """Sideslip ``beta`` (deg) against lateral acceleration ``a_y`` (m/s^2), binned by ``a_y``.

    Rows with speed below ``min_speed`` (m/s) are left out (sideslip is undefined at rest).
    Returns ``lo``, ``hi``, ``mid`` (m/s^2), ``count``, ``median``, ``q25``, ``q75`` (deg).
    """
    check_measured(data, _COLUMNS, "data")
    vx, vy = data.vx.to_numpy(dtype=float), data.vy.to_numpy(dtype=float)
    ay = lateral_acceleration(data)
    beta = np.degrees(np.arctan2(vy, vx))
    moving = np.hypot(vx, vy) >= min_speed
    rows = _quantile_summary(ay[moving], beta[moving], np.asarray(ay_edges, dtype=float), min_count)
    return _frame(rows, ["lo", "hi", "mid", "count", "median", "q25", "q75"])


def steady_circles(data: pd.DataFrame, *, segments: pd.DataFrame | None = None, min_rows: int = 20,
                   max_dv: float = 0.5, max_dr: float = 1.0, max_du: float = 0.02,
                   min_speed: float = 0.3, min_r: float = 0.2, smooth: int = 5) -> pd.DataFrame:
    """Steady-state circle points from quasi-steady segments.

    A row is quasi-steady when ``|d vx/dt|, |d vy/dt| <= max_dv`` (m/s^2), ``|dr/dt| <=
    max_dr`` (rad/s^2) (derivatives after a ``smooth``-row moving average), both commands within
    ``max_du`` of their value at the segment start, speed ``>= min_speed`` (m/s) and ``|r| >=
    min_r`` (rad/s); a segment is a run of at least ``min_rows`` such rows inside an episode.
    With ``segments`` (a previous result, e.g. detected on the log) the same rows are evaluated.

    Returns one row per segment: ``episode``, ``row_start``, ``row_end`` (positional,
    inclusive), ``t_start``, ``t_end`` (s), ``delta_cmd``, ``throttle_cmd`` (means), ``speed``
    (m/s), ``r`` (rad/s), ``radius`` (m, ``speed / |r|``), ``beta`` (deg), means over the segment.
    """
    check_measured(data, _COLUMNS, "data")
    if segments is None:
        runs = _steady_runs(data, min_rows, max_dv, max_dr, max_du, min_speed, min_r, smooth)
    else:
        missing = [c for c in ("row_start", "row_end") if c not in segments.columns]
        if missing:
            raise LabDataError(f"segments lacks column(s) {missing}")
        runs = [(int(a), int(b)) for a, b in zip(segments.row_start, segments.row_end)]
        if runs and (min(a for a, _ in runs) < 0 or max(b for _, b in runs) >= len(data)):
            raise LabDataError("segments name rows outside the data")
    t, ep = data.t.to_numpy(dtype=float), data.episode.to_numpy()
    rows = []
    for a, b in runs:
        sl = slice(a, b + 1)
        vx, vy, r = (data[c].to_numpy(dtype=float)[sl] for c in ("vx", "vy", "r"))
        speed = float(np.mean(np.hypot(vx, vy)))
        rmean = float(np.mean(r))
        rows.append({"episode": ep[a], "row_start": a, "row_end": b, "t_start": t[a], "t_end": t[b],
                     "delta_cmd": float(data.delta_cmd.to_numpy(dtype=float)[sl].mean()),
                     "throttle_cmd": float(data.throttle_cmd.to_numpy(dtype=float)[sl].mean()),
                     "speed": speed, "r": rmean,
                     "radius": speed / abs(rmean) if rmean != 0 else np.inf,
                     "beta": float(np.degrees(np.mean(np.arctan2(vy, vx))))})
    return _frame(rows, ["episode", "row_start", "row_end", "t_start", "t_end", "delta_cmd",
                         "throttle_cmd", "speed", "r", "radius", "beta"],
                  keep=("episode", "row_start", "row_end"))


def _steady_runs(data, min_rows, max_dv, max_dr, max_du, min_speed, min_r, smooth):
    ok = np.ones(len(data), dtype=bool)
    for col, lim in (("vx", max_dv), ("vy", max_dv), ("r", max_dr)):
        d = _derivative(data, col, smooth)
        ok &= np.isfinite(d) & (np.abs(d) <= lim)
    vx, vy, r = (data[c].to_numpy(dtype=float) for c in ("vx", "vy", "r"))
    ok &= (np.hypot(vx, vy) >= min_speed) & (np.abs(r) >= min_r)
    u = data[["delta_cmd", "throttle_cmd"]].to_numpy(dtype=float)
    runs = []
    for b in _blocks(data):
        i = 0
        while i < len(b):
            if not ok[b[i]]:
                i += 1
                continue
            j = i
            while j + 1 < len(b) and ok[b[j + 1]] and np.all(np.abs(u[b[j + 1]] - u[b[i]]) <= max_du):
                j += 1
            if j - i + 1 >= min_rows:
                runs.append((int(b[i]), int(b[j])))
            i = j + 1
    return runs


def step_steer(data: pd.DataFrame, *, steps: pd.DataFrame | None = None, min_step: float = 0.2,
               hold_s: float = 1.0, max_du: float = 0.02, pre_rows: int = 2,
               min_change: float = 0.05) -> pd.DataFrame:
    """Yaw-rate response to steering steps.

    A step is a row ``i`` with ``|delta_i - delta_{i-1}| >= min_step`` after which the command
    stays within ``max_du`` of ``delta_i`` for ``hold_s`` seconds (``H`` rows), the rows
    ``i - pre_rows .. i - 1`` holding the previous value (within ``max_du``). The command of row
    ``i`` acts from ``t_i`` on. Over the hold, with ``r0`` the mean yaw rate of the pre rows and
    ``r_final`` the mean of the last quarter:

    * ``gain = (r_final - r0) / (delta_i - delta_{i-1})`` ((rad/s) per unit command);
    * ``t10``, ``t90``: times after ``t_i`` (s) at which ``r`` first passes ``r0 + 0.1 / 0.9
      (r_final - r0)`` (linear interpolation between rows); ``rise_time = t90 - t10``;
    * ``overshoot_pct = 100 max(0, (peak - r_final) / (r_final - r0))``, ``peak`` the extreme
      of ``r`` in the direction of the change.

    Steps whose yaw-rate change is below ``min_change`` (rad/s) get NaN times. ``steps``: a
    previous result (detected on the log) whose rows are evaluated instead of detecting.
    """
    check_measured(data, _COLUMNS, "data")
    H = int(round(hold_s / DT))
    if H < 4:
        raise LabDataError(f"hold_s = {hold_s} s is under 4 control steps")
    d = data.delta_cmd.to_numpy(dtype=float)
    r = data.r.to_numpy(dtype=float)
    t = data.t.to_numpy(dtype=float)
    ep = data.episode.to_numpy()
    speed = np.hypot(data.vx.to_numpy(dtype=float), data.vy.to_numpy(dtype=float))
    if steps is None:
        found = []
        for b in _blocks(data):
            for k in range(pre_rows, len(b) - H + 1):
                i = b[k]
                if abs(d[i] - d[i - 1]) < min_step:
                    continue
                if np.all(np.abs(d[i:i + H] - d[i]) <= max_du) and \
                        np.all(np.abs(d[i - pre_rows:i] - d[i - 1]) <= max_du):
                    found.append(int(i))
    else:
        if "row" not in steps.columns:
            raise LabDataError("steps lacks column 'row'")
        found = [int(i) for i in steps.row]
        if found and (min(found) < pre_rows or max(found) + H > len(data)):
            raise LabDataError("steps name rows outside the data")
    rows = []
    for i in found:
        r0 = float(np.mean(r[i - pre_rows:i]))
        seg = r[i:i + H]
        rf = float(np.mean(seg[-max(H // 4, 1):]))
        change = rf - r0
        step = d[i] - d[i - 1]
        row = {"episode": ep[i], "row": i, "t_step": t[i], "delta_from": d[i - 1], "delta_to": d[i],
               "speed": float(speed[i]), "r0": r0, "r_final": rf, "gain": change / step,
               "t10": np.nan, "t90": np.nan, "rise_time": np.nan, "overshoot_pct": np.nan}
        if abs(change) >= min_change and np.all(np.isfinite(seg)):
            sign = np.sign(change)
            z = seg * sign  # rising in z; z[0] = r at t_i, the state the new command starts from
            tt = t[i:i + H]
            t10 = _first_crossing(tt, z, sign * (r0 + 0.1 * change))
            t90 = _first_crossing(tt, z, sign * (r0 + 0.9 * change))
            row.update(t10=t10 - t[i], t90=t90 - t[i], rise_time=t90 - t10,
                       overshoot_pct=100.0 * max(0.0, (np.max(z) - sign * rf) / abs(change)))
        rows.append(row)
    return _frame(rows, ["episode", "row", "t_step", "delta_from", "delta_to", "speed", "r0",
                         "r_final", "gain", "t10", "t90", "rise_time", "overshoot_pct"],
                  keep=("episode", "row"))


def _first_crossing(t: np.ndarray, z: np.ndarray, level: float) -> float:
    """First time a rising-direction series ``z`` reaches ``level`` (linear interpolation)."""
    above = np.flatnonzero(z >= level)
    if len(above) == 0:
        return np.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    z0, z1 = z[k - 1], z[k]
    if z1 == z0:
        return float(t[k])
    return float(t[k - 1] + (level - z0) / (z1 - z0) * (t[k] - t[k - 1]))


def engineering_comparison(measured: pd.DataFrame, prediction: pd.DataFrame, *,
                           states: Sequence[str] = STATES, **options) -> dict[str, pd.DataFrame]:
    """Every analysis on the log and on the model re-run (``prediction``: normally the free
    simulation on the logged commands), stacked with a ``source`` column (``log``/``model``).

    ``options``: ``{analysis name: keyword arguments}`` for ``yaw_rate_gain``,
    ``sideslip_vs_lateral_acc``, ``steady_circles``, ``step_steer``. Returns
    ``{"yaw_rate_gain": ..., "sideslip": ..., "steady_circles": ..., "step_steer": ...}``.
    """
    unknown = set(options) - {"yaw_rate_gain", "sideslip_vs_lateral_acc", "steady_circles", "step_steer"}
    if unknown:
        raise LabDataError(f"unknown analysis option(s) {sorted(unknown)}")
    model = rerun_table(measured, prediction, states)
    def both(analysis, **kw):
        return pd.concat([analysis(measured, **kw).assign(source="log"),
                          analysis(model, **kw).assign(source="model")], ignore_index=True)

    circles_log = steady_circles(measured, **options.get("steady_circles", {}))
    circles_model = steady_circles(model, segments=circles_log)
    steps_log = step_steer(measured, **options.get("step_steer", {}))
    step_kw = {k: v for k, v in options.get("step_steer", {}).items() if k != "min_step"}
    steps_model = step_steer(model, steps=steps_log, **step_kw)
    return {"yaw_rate_gain": both(yaw_rate_gain, **options.get("yaw_rate_gain", {})),
            "sideslip": both(sideslip_vs_lateral_acc, **options.get("sideslip_vs_lateral_acc", {})),
            "steady_circles": pd.concat([circles_log.assign(source="log"),
                                         circles_model.assign(source="model")], ignore_index=True),
            "step_steer": pd.concat([steps_log.assign(source="log"),
                                     steps_model.assign(source="model")], ignore_index=True)}


def engineering_figure(results: Mapping[str, pd.DataFrame], title: str = ""):
    """Four panels of :func:`engineering_comparison`: log (black) against model (blue)."""
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    use_style()
    fig, axes = plt.subplots(2, 2, figsize=(7.5, 5.6))
    styles = {"log": dict(color="k", marker="o"), "model": dict(color="C0", marker="s")}
    ax = axes[0, 0]
    g = results["yaw_rate_gain"]
    for (src, side), part in g.groupby(["source", "side"], sort=False):
        ax.plot(part.mid, part["median"], ls="-" if side == "left" else "--", ms=3,
                label=f"{src}, {side}", **styles[src])
        ax.fill_between(part.mid, part.q25, part.q75, color=styles[src]["color"], alpha=0.12)
    ax.set(xlabel="speed (m/s)", ylabel="r / delta_cmd (rad/s per unit)", title="yaw-rate gain")
    ax = axes[0, 1]
    s = results["sideslip"]
    for src, part in s.groupby("source", sort=False):
        ax.plot(part.mid, part["median"], ms=3, label=src, **styles[src])
        ax.fill_between(part.mid, part.q25, part.q75, color=styles[src]["color"], alpha=0.12)
    ax.set(xlabel="a_y = vx r + dvy/dt (m/s^2)", ylabel="sideslip beta (deg)",
           title="sideslip vs lateral acceleration")
    ax = axes[1, 0]
    c = results["steady_circles"]
    for src, part in c.groupby("source", sort=False):
        ax.plot(part.speed, part.radius, ls="none", ms=4, label=src, **styles[src])
    log, mod = c[c.source == "log"], c[c.source == "model"]
    for a, b in zip(log.itertuples(), mod.itertuples()):
        ax.plot([a.speed, b.speed], [a.radius, b.radius], color="0.6", lw=0.6)
    ax.set(xlabel="speed (m/s)", ylabel="radius V/|r| (m)", title="steady-state circle points")
    ax.set_yscale("log") if len(c) and (c.radius.replace(np.inf, np.nan).max() > 20) else None
    ax = axes[1, 1]
    st = results["step_steer"]
    for src, part in st.groupby("source", sort=False):
        ax.plot(part.speed, part.rise_time, ls="none", ms=4, label=f"{src}: rise time", **styles[src])
    ax.set(xlabel="speed at the step (m/s)", ylabel="rise time 10-90% (s)",
           title="step-steer response")
    for a in axes.ravel():
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=6)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


__all__ = ["engineering_comparison", "engineering_figure", "lateral_acceleration", "rerun_table",
           "sideslip_vs_lateral_acc", "steady_circles", "step_steer", "yaw_rate_gain"]
