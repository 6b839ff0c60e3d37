"""Where a model fails: error by operating region, heat maps over pairs, the worst segments.

Operating variables derived from the tidy data (:func:`operating_variables`):

============  ======  ==========================================================
variable      unit    definition
============  ======  ==========================================================
``beta``      deg     sideslip ``atan2(vy, |vx|)``: the angle of the velocity to the car's
                      axis in the direction of travel (reverse driving is not ~180 deg)
``vx``        m/s     forward speed, signed: reverse driving has its own (negative) bins
``speed``     m/s     ``sqrt(vx^2 + vy^2)``
``steering``  1       ``delta_cmd`` (normalized command, + = left)
``throttle``  1       ``throttle_cmd``
``slip``      1       wheel-slip ratio ``(omega R - vx) / max(|vx|, slip_eps)``, ``R`` the
                      wheel radius (``VehicleParams.wheel_radius``, DART 0.0233 m); NaN
                      without a measured wheel speed (a variable with no finite value is
                      skipped)
``yaw_rate``  rad/s   ``r``
============  ======  ==========================================================

Errors are those of one prediction table of the contract (:mod:`drift.lab.compare`), e.g.
``predictions[10]``: row ``i``'s error is the measured state minus the prediction made ``k``
rows earlier; the row's operating variables are those *measured at row i*.

Which candidate helps where (:func:`candidates_by_region`): a ranking's held-out error of every
hypothesis over the rows of each driving region (forward, braking, reverse, at rest, all), with
the drop against the re-fitted reference and its paired block-bootstrap interval
(:func:`drop_by_region`).

Bootstrap intervals resample blocks of consecutive rows (the non-overlapping block bootstrap
of :mod:`drift.lab.bootstrap`, whose block draw and resampled RMSE every interval here uses):
neighbouring 20 Hz errors are strongly correlated, and resampling single rows would make the
intervals far too narrow. The generator is passed in (``rng``).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from drift.lab.bootstrap import draw_blocks, paired_block_bootstrap, resampled_rms
from drift.lab.compare import (DT, STATE_UNITS, STATES, LabDataError, check_measured,
                               check_prediction)

VARIABLES: dict[str, str] = {"beta": "deg", "vx": "m/s", "speed": "m/s", "steering": "1",
                             "throttle": "1", "slip": "1", "yaw_rate": "rad/s"}
#: Default heat-map pairs.
PAIRS: tuple[tuple[str, str], ...] = (("slip", "throttle"), ("beta", "speed"))


def operating_variables(data: pd.DataFrame, wheel_radius: float | None = None,
                        slip_eps: float = 0.2) -> pd.DataFrame:
    """The operating variables of the module table, same index as ``data``.

    ``wheel_radius`` (m): default the vehicle parameters' ``wheel_radius``; ``slip_eps``
    (m/s): floor of the speed in the slip ratio's denominator (near rest the ratio is
    meaningless; 0.2 m/s keeps it finite).
    """
    has_omega = "omega" in data.columns and np.isfinite(data["omega"].to_numpy(dtype=float)).any()
    check_measured(data, ("vx", "vy", "r", *(("omega",) if has_omega else ()), "delta_cmd",
                          "throttle_cmd"), "data")
    if wheel_radius is None:
        from drift.vehicle import VehicleParams

        wheel_radius = VehicleParams().wheel_radius
    if not (np.isfinite(wheel_radius) and wheel_radius > 0 and np.isfinite(slip_eps) and slip_eps > 0):
        raise LabDataError(f"wheel_radius ({wheel_radius}) and slip_eps ({slip_eps}) must be positive")
    vx, vy = data.vx.to_numpy(dtype=float), data.vy.to_numpy(dtype=float)
    out = pd.DataFrame(index=data.index)
    out["beta"] = np.degrees(np.arctan2(vy, np.abs(vx)))
    out["vx"] = vx
    out["speed"] = np.hypot(vx, vy)
    out["steering"] = data.delta_cmd.to_numpy(dtype=float)
    out["throttle"] = data.throttle_cmd.to_numpy(dtype=float)
    omega = data.omega.to_numpy(dtype=float) if has_omega else np.full(len(data), np.nan)
    out["slip"] = (omega * wheel_radius - vx) / np.maximum(np.abs(vx), slip_eps)
    out["yaw_rate"] = data.r.to_numpy(dtype=float)
    return out


def _edges(values: np.ndarray, bins) -> np.ndarray:
    v = values[np.isfinite(values)]
    if len(v) == 0:
        raise LabDataError("no finite value to bin")
    if isinstance(bins, (int, np.integer)) and not isinstance(bins, bool):
        if bins < 1:
            raise LabDataError(f"bins must be >= 1, got {bins}")
        edges = np.unique(np.quantile(v, np.linspace(0.0, 1.0, int(bins) + 1)))
        if len(edges) == 1:
            edges = np.array([edges[0], edges[0]])
    else:
        edges = np.asarray(bins, dtype=float)
        if edges.ndim != 1 or len(edges) < 2 or not np.all(np.diff(edges) > 0):
            raise LabDataError(f"bin edges must be increasing, got {bins!r}")
    return edges


def _bin_index(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin number 0..len(edges)-2 (last bin closed on the right), -1 outside or NaN."""
    idx = np.searchsorted(edges, values, side="right") - 1
    idx[values == edges[-1]] = len(edges) - 2
    idx[(values < edges[0]) | (values > edges[-1]) | ~np.isfinite(values)] = -1
    return idx


def _errors(measured, predicted, states) -> np.ndarray:
    check_measured(measured, states)
    check_prediction(measured, predicted, "predicted", states)
    return (measured[list(states)].to_numpy(dtype=float)
            - predicted[list(states)].to_numpy(dtype=float))


def error_by_region(measured: pd.DataFrame, predicted: pd.DataFrame, variables: Sequence[str] | None
                    = None, *, bins: int | Mapping[str, Sequence[float]] = 5,
                    states: Sequence[str] = STATES, rng: np.random.Generator, n_boot: int = 200,
                    block: int = 10, wheel_radius: float | None = None) -> pd.DataFrame:
    """Error broken down by bins of each operating variable.

    Parameters
    ----------
    measured, predicted : tidy data and one prediction table of the contract.
    variables : names of :data:`VARIABLES` (default all).
    bins : number of quantile bins (equal counts), or ``{variable: edges}`` in the variable's unit.
    rng : generator of the bootstrap (explicit, no global seed).
    n_boot, block : bootstrap resamples and block length (rows; 10 rows = 0.5 s).

    Returns
    -------
    DataFrame, one row per (variable, bin, state): ``variable``, ``unit``, ``bin`` (label
    ``[lo, hi)``), ``lo``, ``hi``, ``count`` (rows with a finite error of that state),
    ``state``, ``rmse`` (state unit), ``ci_lo``, ``ci_hi`` (bootstrap 95% interval of the RMSE).

    The interval of a bin is :func:`drift.lab.bootstrap.paired_block_bootstrap` of the bin's rows
    (in their order, with their episodes): blocks of ``block`` consecutive rows of the bin inside
    one episode, one draw per bin shared by its states (a state with fewer than 2 finite errors
    in the bin gets none).
    """
    if not isinstance(rng, np.random.Generator):
        raise LabDataError("rng must be a numpy.random.Generator")
    e = _errors(measured, predicted, states)
    episodes = measured["episode"].to_numpy()
    ops = operating_variables(measured, wheel_radius)
    variables = ([v for v in VARIABLES if np.isfinite(ops[v].to_numpy(dtype=float)).any()]
                 if variables is None else list(variables))
    unknown = [v for v in variables if v not in VARIABLES]
    if unknown:
        raise LabDataError(f"unknown operating variable(s) {unknown}; known: {list(VARIABLES)}")
    rows = []
    for var in variables:
        x = ops[var].to_numpy(dtype=float)
        spec = bins.get(var, 5) if isinstance(bins, Mapping) else bins
        edges = _edges(x, spec)
        idx = _bin_index(x, edges)
        for j in range(len(edges) - 1):
            in_bin = idx == j
            eb = e[in_bin]
            finite = np.isfinite(eb).sum(axis=0)
            boot_cols = [si for si in range(len(states)) if finite[si] >= 2]
            ci = {}
            if boot_cols:
                boot = paired_block_bootstrap({"model": eb[:, boot_cols]}, episodes[in_bin], rng=rng,
                                              n_boot=n_boot, block=block)
                reps = boot.replicates["model"]
                for c, si in enumerate(boot_cols):
                    r = reps[:, c][np.isfinite(reps[:, c])]
                    ci[si] = tuple(float(q) for q in np.quantile(r, [0.025, 0.975]))
            for si, s in enumerate(states):
                ej = eb[:, si]
                ej = ej[np.isfinite(ej)]
                rmse = float(np.sqrt(np.mean(ej ** 2))) if len(ej) else np.nan
                lo, hi = ci.get(si, (np.nan, np.nan))
                rows.append({"variable": var, "unit": VARIABLES[var],
                             "bin": f"[{edges[j]:.3g}, {edges[j + 1]:.3g}" +
                                    ("]" if j == len(edges) - 2 else ")"),
                             "lo": edges[j], "hi": edges[j + 1], "count": len(ej), "state": s,
                             "rmse": rmse, "ci_lo": lo, "ci_hi": hi})
    return pd.DataFrame(rows)


def drop_by_region(row_error: Mapping[str, np.ndarray], reference: str,
                   regions: Mapping[str, np.ndarray], blocks: np.ndarray, *,
                   rng: np.random.Generator, n_boot: int = 200, min_blocks: int = 5
                   ) -> pd.DataFrame:
    """Per hypothesis and operating region, the held-out error and its drop against
    ``reference``, with a paired block-bootstrap 95 % interval.

    Parameters
    ----------
    row_error : name -> ``[N]`` each scored row's error (squared, normalized, averaged over the
        states: :func:`drift.lab.rank.heldout_row_errors`), ``reference`` among them.
    regions : region name -> ``[N]`` boolean mask of its rows.
    blocks : ``[N]`` block id of each row (consecutive rows inside one episode).
    rng, n_boot : the bootstrap's generator and resamples: the blocks that hold rows of the
        region are drawn with replacement (:func:`drift.lab.bootstrap.draw_blocks`), the same
        draw for every hypothesis (paired), as the ranking's interval of the drop over all rows (:func:`drift.lab.rank.rank_effects`,
        step 3b); a region with fewer than ``min_blocks`` blocks gets no interval (NaN: a
        percentile of a handful of blocks is no interval).

    Returns
    -------
    DataFrame, one row per (hypothesis, region with rows): ``effect``, ``region``, ``rows``,
    ``blocks``, ``heldout_error`` (``E = sqrt(mean row error)`` over the region's rows, -),
    ``error_drop`` (``1 - E / E_reference``), ``drop_lower95``, ``drop_upper95``, ``share`` (the
    region's share of the hypothesis's summed row error over every row given).
    """
    if not isinstance(rng, np.random.Generator):
        raise LabDataError("rng must be a numpy.random.Generator")
    if reference not in row_error:
        raise LabDataError(f"the reference {reference!r} is not among the hypotheses "
                           f"{list(row_error)}")
    blocks = np.asarray(blocks)
    n = len(blocks)
    for name, v in [*row_error.items(), *regions.items()]:
        if np.shape(v) != (n,):
            raise LabDataError(f"{name!r}: shape {np.shape(v)}, expected ({n},): one value per "
                               f"row of the blocks")
    names = list(row_error)
    E = np.vstack([np.asarray(row_error[m], dtype=float) for m in names])        # (models, N)
    ref = names.index(reference)
    rows = []
    for region, mask in regions.items():
        mask = np.asarray(mask, dtype=bool)
        if not mask.any():
            continue
        ids, b = np.unique(blocks[mask], return_inverse=True)
        sums = np.stack([np.bincount(b, weights=e[mask], minlength=len(ids)) for e in E])
        counts = np.bincount(b, minlength=len(ids)).astype(float)
        w = draw_blocks(len(ids), rng=rng, n_boot=n_boot)                       # (B, blocks)
        boot = resampled_rms(w, sums.T, counts)                                 # (B, models)
        err = np.sqrt(sums.sum(axis=1) / counts.sum())
        for j, name in enumerate(names):
            drops = 1.0 - boot[:, j] / boot[:, ref]
            lo, hi = (np.percentile(drops, [2.5, 97.5]) if len(ids) >= min_blocks
                      else (np.nan, np.nan))
            rows.append({"effect": name, "region": region, "rows": int(mask.sum()),
                         "blocks": len(ids), "heldout_error": float(err[j]),
                         "error_drop": float(1 - err[j] / err[ref]),
                         "drop_lower95": float(lo), "drop_upper95": float(hi),
                         "share": float(sums[j].sum() / E[j].sum()) if E[j].sum() > 0 else np.nan})
    return pd.DataFrame(rows, columns=["effect", "region", "rows", "blocks", "heldout_error",
                                       "error_drop", "drop_lower95", "drop_upper95", "share"])


#: the operating regions of :func:`candidates_by_region`: those of ``drift diagnose --region``
#: (:data:`drift.lab.logset.REGIONS`), the rows at rest (neither), and every row.
DRIVING_REGIONS = ("forward", "braking", "reverse", "still", "all")


def driving_regions(data: pd.DataFrame) -> dict[str, np.ndarray]:
    """Boolean masks of the rows of ``data`` in each of :data:`DRIVING_REGIONS`: forward,
    braking and reverse driving as ``--region`` keeps them (:func:`drift.lab.logset.region_rows`),
    ``still`` the rows in none of them (moving less than 0.05 m/s), ``all`` every row."""
    from drift.lab.logset import region_rows

    check_measured(data, ("vx", "throttle_cmd"), "data")
    masks = {r: np.asarray(region_rows(data, r), dtype=bool) for r in DRIVING_REGIONS[:3]}
    masks["still"] = ~np.any(np.vstack(list(masks.values())), axis=0)
    masks["all"] = np.ones(len(data), dtype=bool)
    return masks


def candidates_by_region(ranking, train, heldout, *, rng: np.random.Generator,
                         n_boot: int = 200, block: int = 10) -> pd.DataFrame:
    """Which candidate helps where: :func:`drop_by_region` of a ranking's hypotheses (the
    reference, every candidate, "none of the above") over the held-out rows of each of
    :data:`DRIVING_REGIONS`, scored as the ranking scored them
    (:func:`drift.lab.rank.heldout_row_errors`; the region ``all`` is the ranking's own: its
    held-out errors, drops and intervals, those of the ranking's 5 s blocks).

    ``ranking``: a :class:`~drift.lab.rank.Ranking`; ``train``, ``heldout``: the logs it was made
    on; ``block``: rows of a bootstrap block (consecutive rows of one episode, as
    :func:`error_by_region`'s: a region's rows come in short stretches, a braking one of a few
    rows, so the ranking's 5 s blocks would leave a region a handful of them). Returns
    :func:`drop_by_region`'s table (regions without a scored row left out)."""
    from drift.lab.rank import REFERENCE, block_ids, combine, heldout_row_errors

    held_df = combine(heldout)
    errors, valid = heldout_row_errors(ranking, train, held_df)
    masks = driving_regions(held_df)
    table = drop_by_region({n: e[valid] for n, e in errors.items()}, REFERENCE,
                           {r: m[valid] for r, m in masks.items()},
                           block_ids(held_df, block)[valid], rng=rng, n_boot=n_boot)
    own = ranking.table.set_index("effect")
    every = table["region"] == "all"
    for c in ("drop_lower95", "drop_upper95"):
        table.loc[every, c] = table.loc[every, "effect"].map(own[c]).to_numpy(dtype=float)
    table.loc[every, "blocks"] = len(np.unique(block_ids(held_df)[valid]))
    return table


def region_heatmap(measured: pd.DataFrame, predicted: pd.DataFrame, x: str, y: str, state: str, *,
                   bins: tuple = (5, 5), min_count: int = 5, wheel_radius: float | None = None
                   ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """RMSE of ``state`` over a 2-D grid of two operating variables.

    ``bins``: (bins of x, bins of y), each a count of quantile bins or edges. Cells with fewer
    than ``min_count`` rows get NaN. Returns ``(rmse, count)``: DataFrames indexed by the
    y-bin label, columns the x-bin labels.
    """
    for v in (x, y):
        if v not in VARIABLES:
            raise LabDataError(f"unknown operating variable {v!r}; known: {list(VARIABLES)}")
    if state not in STATE_UNITS:
        raise LabDataError(f"unknown state {state!r}; known: {list(STATE_UNITS)}")
    e = _errors(measured, predicted, (state,))[:, 0]
    ops = operating_variables(measured, wheel_radius)
    xv, yv = ops[x].to_numpy(dtype=float), ops[y].to_numpy(dtype=float)
    ex, ey = _edges(xv, bins[0]), _edges(yv, bins[1])
    ix, iy = _bin_index(xv, ex), _bin_index(yv, ey)
    ok = (ix >= 0) & (iy >= 0) & np.isfinite(e)
    nx, ny = len(ex) - 1, len(ey) - 1
    sse = np.zeros((ny, nx))
    cnt = np.zeros((ny, nx), dtype=int)
    np.add.at(sse, (iy[ok], ix[ok]), e[ok] ** 2)
    np.add.at(cnt, (iy[ok], ix[ok]), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.where(cnt >= max(min_count, 1), np.sqrt(sse / np.maximum(cnt, 1)), np.nan)
    xl = [f"[{ex[j]:.3g}, {ex[j + 1]:.3g})" for j in range(nx)]
    yl = [f"[{ey[j]:.3g}, {ey[j + 1]:.3g})" for j in range(ny)]
    r = pd.DataFrame(rmse, index=pd.Index(yl, name=y), columns=pd.Index(xl, name=x))
    c = pd.DataFrame(cnt, index=pd.Index(yl, name=y), columns=pd.Index(xl, name=x))
    return r, c


def heatmap_figure(rmse: pd.DataFrame, count: pd.DataFrame, state: str, title: str = ""):
    """Draw a :func:`region_heatmap` result (colour: RMSE; text: RMSE and count)."""
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    use_style()
    fig, ax = plt.subplots(figsize=(0.9 * rmse.shape[1] + 2.2, 0.5 * rmse.shape[0] + 1.6))
    im = ax.imshow(rmse.to_numpy(dtype=float), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(rmse.shape[1]))
    ax.set_xticklabels(rmse.columns, rotation=40, ha="right")
    ax.set_yticks(range(rmse.shape[0]))
    ax.set_yticklabels(rmse.index)
    ax.set_xlabel(f"{rmse.columns.name} ({VARIABLES[rmse.columns.name]})")
    ax.set_ylabel(f"{rmse.index.name} ({VARIABLES[rmse.index.name]})")
    ax.grid(False)
    for i in range(rmse.shape[0]):
        for j in range(rmse.shape[1]):
            v, n = rmse.iat[i, j], count.iat[i, j]
            if n:
                ax.text(j, i, f"{v:.2g}\n(n={n})" if np.isfinite(v) else f"n={n}", ha="center",
                        va="center", fontsize=6, color="w")
    fig.colorbar(im, ax=ax, label=f"RMSE {state} ({STATE_UNITS[state]})")
    ax.set_title(title or f"error of {state} by region")
    fig.tight_layout()
    return fig


def _score(e: np.ndarray, measured: pd.DataFrame, states) -> np.ndarray:
    """Per-row squared error summed over states, each normalized by its measured std [-]."""
    scale = measured[list(states)].std(ddof=0).to_numpy(dtype=float)
    scale = np.where(scale > 0, scale, 1.0)
    return np.sum((e / scale) ** 2, axis=1)  # NaN when any state lacks a prediction


def worst_segments(measured: pd.DataFrame, predicted: pd.DataFrame, *, window: int = 20,
                   n: int = 5, states: Sequence[str] = STATES, wheel_radius: float | None = None
                   ) -> pd.DataFrame:
    """The ``n`` non-overlapping windows of ``window`` consecutive rows with the largest error.

    The score of a window is the RMS over its rows and the states of the error divided by each
    state's measured std (so states of different units weigh alike), windows inside one
    episode, every row predicted. Picked greedily, largest first, no two overlapping.

    Returns
    -------
    DataFrame: ``episode``, ``row_start``, ``row_end`` (positional rows, inclusive), ``t_start``,
    ``t_end`` (s), ``score`` (normalized RMS, -), ``rmse_<state>`` (state units), the segment
    medians of the operating variables, and ``region``: the variable most unusual for this
    segment (its median's mid-rank percentile among all rows furthest from 50), e.g.
    ``"beta 48 deg (p99)"``.
    """
    if not (isinstance(window, (int, np.integer)) and window >= 2):
        raise LabDataError(f"window must be an integer >= 2 rows, got {window!r}")
    e = _errors(measured, predicted, states)
    if "t" not in measured.columns:
        raise LabDataError("measured lacks column 't' (s)")
    score = _score(e, measured, states)
    ops = operating_variables(measured, wheel_radius)
    t = measured.t.to_numpy(dtype=float)
    ep = measured.episode.to_numpy()
    candidates = []
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    for b in np.split(np.arange(len(ep)), starts[1:]):
        if len(b) < window:
            continue
        sc = score[b]
        c = np.r_[0.0, np.cumsum(np.where(np.isfinite(sc), sc, 0.0))]
        bad = np.r_[0, np.cumsum(~np.isfinite(sc))]
        mean = (c[window:] - c[:-window]) / window
        full = (bad[window:] - bad[:-window]) == 0
        for j in np.flatnonzero(full):
            candidates.append((mean[j], b[j]))
    if not candidates:
        raise LabDataError(f"no window of {window} fully predicted rows inside one episode")
    candidates.sort(key=lambda c: -c[0])
    taken = np.zeros(len(ep), dtype=bool)
    rows = []
    all_ops = {v: np.sort(ops[v].to_numpy(dtype=float)[np.isfinite(ops[v].to_numpy(dtype=float))])
               for v in VARIABLES}
    for value, start in candidates:
        if len(rows) >= n:
            break
        sl = slice(start, start + window)
        if taken[sl].any():
            continue
        taken[sl] = True
        row = {"episode": ep[start], "row_start": int(start), "row_end": int(start + window - 1),
               "t_start": float(t[start]), "t_end": float(t[start + window - 1]),
               "score": float(np.sqrt(value / len(states)))}
        for si, s in enumerate(states):
            row[f"rmse_{s}"] = float(np.sqrt(np.mean(e[sl, si] ** 2)))
        best, label = -1.0, ""
        for v, unit in VARIABLES.items():
            med = float(np.median(ops[v].to_numpy(dtype=float)[sl]))
            row[v] = med
            if not np.isfinite(med):      # e.g. slip without a measured wheel speed
                continue
            ranked = all_ops[v]  # mid-rank percentile: ties (a command at full lock) count half
            pct = 50.0 * (np.searchsorted(ranked, med, "left") + np.searchsorted(ranked, med, "right")) \
                / max(len(ranked), 1)
            if abs(pct - 50.0) > best:
                shown = f" {unit}" if unit not in ("", "1") else ""      # no unit "1" for a ratio
                best, label = abs(pct - 50.0), f"{v} {med:.3g}{shown} (p{pct:.0f})"
        row["region"] = label
        rows.append(row)
    return pd.DataFrame(rows)


def segments_figure(measured: pd.DataFrame, predictions: Mapping[str, pd.DataFrame],
                    segments: pd.DataFrame, *, margin_s: float = 1.0,
                    states: Sequence[str] = STATES, max_segments: int = 4):
    """The states around each worst segment (shaded): measured and each named prediction
    (``{name: prediction table}``), ``margin_s`` seconds either side; each titled by its log
    when ``segments`` has a column ``log`` (the report's names), else by its episode. Returns
    the figure."""
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    check_measured(measured, states)
    for name, p in predictions.items():
        check_prediction(measured, p, f"prediction {name!r}", states)
    segs = segments.head(max_segments)
    if len(segs) == 0:
        raise LabDataError("no segment to draw")
    use_style()
    fig, axes = plt.subplots(len(states), len(segs), figsize=(2.8 * len(segs), 1.4 * len(states) + 0.5),
                             squeeze=False)
    t = measured.t.to_numpy(dtype=float)
    ep = measured.episode.to_numpy()
    margin = int(round(margin_s / DT))
    for j, seg in enumerate(segs.itertuples()):
        lo = int(seg.row_start) - margin
        hi = int(seg.row_end) + margin
        rows = np.arange(max(lo, 0), min(hi, len(t) - 1) + 1)
        rows = rows[ep[rows] == seg.episode]
        for i, s in enumerate(states):
            ax = axes[i, j]
            ax.axvspan(seg.t_start, seg.t_end, color="0.88")
            ax.plot(t[rows], measured[s].to_numpy(dtype=float)[rows], "k", lw=1.2, label="measured")
            for c, (name, p) in enumerate(predictions.items()):
                ax.plot(t[rows], p[s].to_numpy(dtype=float)[rows], color=f"C{c}", lw=0.9, label=name)
            if j == 0:
                ax.set_ylabel(f"{s} ({STATE_UNITS.get(s, '')})")
        where = (f"{seg.log}\n" if "log" in segs.columns and isinstance(seg.log, str)
                 else f"ep {seg.episode}, ")
        axes[0, j].set_title(f"{where}{seg.t_start:.1f}-{seg.t_end:.1f} s\n{seg.region}",
                             fontsize=7)
        axes[-1, j].set_xlabel("t (s)")
    axes[0, 0].legend(loc="best", fontsize=6)
    named = "log" if "log" in segs.columns else "episode"
    fig.text(0.5, 0.0, f"Each title: the {named}, the segment's time and its most unusual "
             "operating variable, with the segment's median and its percentile over all rows "
             "(p84: above 84 % of them).", ha="center", va="bottom", fontsize=6.5)
    fig.tight_layout(rect=(0, 0.03, 1, 0.95))         # room for the note and a suptitle
    return fig
