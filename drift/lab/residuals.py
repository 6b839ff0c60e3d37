"""Residual tests, as MATLAB System Identification Toolbox ``resid``, with the reading spelled out.

For each state the one-step residual ``e_i = y_i - yhat_i`` (``yhat`` = the 1-step
prediction of the contract in :mod:`drift.lab.compare`, made at row ``i - 1`` with the
command ``u_{i-1}``) is tested for

* **whiteness**: the normalized autocorrelation ``R_ee(tau) = sum_i e_i e_{i+tau} / sum_i e_i^2``,
  ``tau = 1..L``;
* **independence from the inputs**: the normalized cross-correlation with each command
  ``R_eu(tau) = sum_i e_i u_{i-1-tau} / sqrt(sum e^2 sum u^2)`` (both demeaned),
  ``tau = -L..L``.

Lag convention for the cross-correlation (stated because it differs from ``resid`` by one):
``tau = 0`` pairs the residual with the command the prediction used (``u_{i-1}``);
``tau > 0`` with a command issued ``tau`` steps *before* it. A significant peak at
``tau = d > 0`` therefore means the state reacts to a command ``d`` steps older than the
model assumes: an unmodelled input delay of about ``d`` steps (``d * 0.05`` s). MATLAB's
``resid`` lag is ``tau + 1``. Peaks at ``tau < 0`` pair a residual with a *later* command,
which cannot have caused it: the commands react to the state (feedback, e.g. a driver or
controller in the loop), not a model error in itself.

An input that is constant over the rows tested has nothing to correlate with: its test is
reported as not done (a stated limitation, never a significant verdict).

Sums run inside each episode only (no pair spans two episodes) and skip rows where a value is
NaN. The 99% confidence bound of a white residual is ``+-2.58 / sqrt(N)`` (``N`` usable
residual rows), as ``resid`` draws it; at 99% about 1 lag in 100 crosses it by chance.

That bound assumes a white residual. Logged residuals are rarely white (20 Hz states from a
smoothing filter, smooth commands), and then a cross-correlation estimate spreads far wider:
by Bartlett's formula its variance is ``(1/N) sum_k rho_e(k) rho_u(k)`` over all lags
``k``. The verdicts on the cross-correlation therefore use the *corrected* bound
``z sqrt((1 + 2 sum_{k=1..L} rho_e(k) rho_u(k)) / N)`` (never below the white one), so a
smooth residual against a smooth command does not read as a delay; both bounds are reported
(``ccf_bounds``).

Reading of a significant cross-correlation (:func:`resid`'s ``verdicts``): large at every lag
with no distinct peak (largest under :data:`LEVEL_RATIO` times the smallest) -> the residual
follows the command's level (a static gain/map error, common with slowly varying commands);
otherwise a peak at ``d > 0`` -> a delay of about ``d`` steps; at 0 -> a mis-modelled
immediate response; at ``d < 0`` -> feedback.

A verdict looks at the largest of the ``2L + 1`` cross-correlations, and the largest of many
estimates crosses a pointwise 99% bound far more often than 1% of the time (about 34% for
41 white lags). The cross-correlation verdicts therefore use the family-wise (Bonferroni)
level ``1 - (1 - confidence) / (2L + 1)`` on top of the corrected bound: a residual
independent of an input is declared correlated with it in at most ``1 - confidence`` of
cases. The autocorrelation verdict asks for more lags outside the pointwise bound than
chance gives (more than ``max(1, 2% of L)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd
from scipy.stats import norm

from drift.lab.compare import (DT, INPUTS, STATES, LabDataError, check_measured,
                               check_prediction)


#: A cross-correlation whose largest magnitude is under this many times its smallest (over all
#: lags, all beyond the bound) has no distinct peak: the residual follows the command's level.
LEVEL_RATIO: float = 1.5


@dataclass(frozen=True)
class ResidResult:
    """Result of :func:`resid`.

    ``acf``: DataFrame ``state, lag, value`` (lags 0..L; lag 0 is 1);
    ``ccf``: DataFrame ``state, input, lag, value`` (lags -L..L, convention in the module doc);
    ``bound``: DataFrame ``state, n, bound`` (the white-residual bound ``z / sqrt(N)`` per state);
    ``ccf_bounds``: DataFrame ``state, input, n, bound_white, bound, bound_verdict``
    (``bound``: Bartlett-corrected, ``bound_verdict``: its family-wise version the verdict uses);
    ``verdicts``: DataFrame ``state, test, significant, peak_lag, peak_value, bound, verdict``
    (one row per state for ``autocorrelation`` and per (state, input) for
    ``cross-correlation with <input>``); ``confidence``, ``max_lag``.
    """

    acf: pd.DataFrame
    ccf: pd.DataFrame
    bound: pd.DataFrame
    ccf_bounds: pd.DataFrame
    verdicts: pd.DataFrame
    confidence: float
    max_lag: int

    def summary(self) -> list[str]:
        """The verdicts in words, one per line."""
        return [f"{r.state}: {r.verdict}" for r in self.verdicts.itertuples()]


def _segments(measured: pd.DataFrame) -> list[np.ndarray]:
    ep = measured["episode"].to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    return np.split(np.arange(len(ep)), starts[1:])


def _corr(a_blocks, b_blocks, lag: int) -> tuple[float, float, float]:
    """sum_i a_i b_{i-lag}, sum a^2, sum b^2 over pairs inside blocks with both finite."""
    sab = saa = sbb = 0.0
    for a, b in zip(a_blocks, b_blocks):
        T = len(a)
        if abs(lag) >= T:
            continue
        if lag >= 0:
            x, y = a[lag:], b[:T - lag]
        else:
            x, y = a[:T + lag], b[-lag:]
        ok = np.isfinite(x) & np.isfinite(y)
        sab += float(np.dot(x[ok], y[ok]))
        saa += float(np.dot(x[ok], x[ok]))
        sbb += float(np.dot(y[ok], y[ok]))
    return sab, saa, sbb


def resid(measured: pd.DataFrame, predicted: pd.DataFrame, inputs: Sequence[str] = INPUTS, *,
          max_lag: int = 20, states: Sequence[str] = STATES, confidence: float = 0.99
          ) -> ResidResult:
    """Whiteness and input-independence tests of the one-step residuals (module doc).

    Parameters
    ----------
    measured : tidy measured data with ``episode``, the states and the ``inputs``.
    predicted : the 1-step prediction (``predictions[1]`` of the contract), same index.
    inputs : command columns to cross-correlate with.
    max_lag : L, the largest lag (control steps) tested, >= 1.
    confidence : of the bound (0.99: ``2.58 / sqrt(N)``).

    Returns a :class:`ResidResult`.
    """
    check_measured(measured, (*states, *inputs))
    check_prediction(measured, predicted, "predicted", states)
    if isinstance(max_lag, bool) or not isinstance(max_lag, (int, np.integer)) or max_lag < 1:
        raise LabDataError(f"max_lag must be an integer >= 1, got {max_lag!r}")
    if not 0.5 < confidence < 1.0:
        raise LabDataError(f"confidence must be in (0.5, 1), got {confidence}")
    z = float(norm.ppf(0.5 + confidence / 2.0))
    z_family = float(norm.ppf(1.0 - (1.0 - confidence) / (2.0 * (2 * max_lag + 1))))
    blocks = _segments(measured)
    acf_rows, ccf_rows, bound_rows, ccf_bound_rows, verdicts = [], [], [], [], []
    for s in states:
        e = measured[s].to_numpy(dtype=float) - predicted[s].to_numpy(dtype=float)
        ok = np.isfinite(e)
        n = int(ok.sum())
        if n < 2 * max_lag + 2:
            raise LabDataError(f"state {s!r}: only {n} finite one-step residuals, need at least "
                               f"{2 * max_lag + 2} for max_lag={max_lag}")
        bound = z / np.sqrt(n)
        bound_rows.append({"state": s, "n": n, "bound": bound})
        if np.all(e[ok] == e[ok][0]):  # an exact (or constant-offset) prediction: nothing to test
            acf_rows += [{"state": s, "lag": lag, "value": np.nan} for lag in range(max_lag + 1)]
            ccf_rows += [{"state": s, "input": name, "lag": lag, "value": np.nan}
                         for name in inputs for lag in range(-max_lag, max_lag + 1)]
            ccf_bound_rows += [{"state": s, "input": name, "n": n, "bound_white": bound,
                                "bound": bound, "bound_verdict": np.nan} for name in inputs]
            text = f"residual constant ({e[ok][0]:+.3g}): no correlation to test"
            verdicts += [{"state": s, "test": test, "significant": False, "peak_lag": 0,
                          "peak_value": np.nan, "bound": bound, "verdict": text}
                         for test in ("autocorrelation", *[f"cross-correlation with {u}"
                                                           for u in inputs])]
            continue
        e = e - e[ok].mean()
        eb = [e[b] for b in blocks]
        # whiteness
        acf = np.empty(max_lag + 1)
        for lag in range(max_lag + 1):
            sab, saa, _ = _corr(eb, eb, lag)
            acf[lag] = sab / saa if saa > 0 else np.nan
        acf_rows += [{"state": s, "lag": lag, "value": acf[lag]} for lag in range(max_lag + 1)]
        verdicts.append(_acf_verdict(s, acf, bound, n))
        # independence from each input; u_{i-1-tau} pairs with e_i
        for name in inputs:
            u = measured[name].to_numpy(dtype=float)
            uok = np.isfinite(u)
            if not uok.any():
                raise LabDataError(f"input {name!r} has no finite value")
            u = u - u[uok].mean()
            # shift u by one row inside each episode: ub[i] = u[i-1]
            ub = [np.r_[np.nan, u[b][:-1]] for b in blocks]
            lags = np.arange(-max_lag, max_lag + 1)
            values = np.empty(len(lags))
            for j, lag in enumerate(lags):
                sab, saa, sbb = _corr(eb, ub, int(lag))
                values[j] = sab / np.sqrt(saa * sbb) if saa > 0 and sbb > 0 else np.nan
            ccf_rows += [{"state": s, "input": name, "lag": int(lag), "value": v}
                         for lag, v in zip(lags, values)]
            if not np.isfinite(values).any():
                # a constant command has no variation for the residual to follow: the test
                # cannot say anything about this input (a limitation, stated in the verdict)
                ccf_bound_rows.append({"state": s, "input": name, "n": n, "bound_white": bound,
                                       "bound": np.nan, "bound_verdict": np.nan})
                verdicts.append({"state": s, "test": f"cross-correlation with {name}",
                                 "significant": False, "peak_lag": 0, "peak_value": np.nan,
                                 "bound": np.nan,
                                 "verdict": f"not tested: {name} is constant in these logs, so "
                                            f"the cross-correlation cannot tell whether the "
                                            f"residual depends on it"})
                continue
            # Bartlett: var r_eu ~ (1 + 2 sum_k rho_e(k) rho_u(k)) / N
            rho_u = np.empty(max_lag + 1)
            for lag in range(max_lag + 1):
                sab, saa, _ = _corr(ub, ub, lag)
                rho_u[lag] = sab / saa if saa > 0 else 0.0
            factor = max(1.0, 1.0 + 2.0 * float(np.nansum(acf[1:] * rho_u[1:])))
            corrected = bound * np.sqrt(factor)
            family = corrected * z_family / z
            ccf_bound_rows.append({"state": s, "input": name, "n": n, "bound_white": bound,
                                   "bound": corrected, "bound_verdict": family})
            verdicts.append(_ccf_verdict(s, name, lags, values, family))
    return ResidResult(acf=pd.DataFrame(acf_rows), ccf=pd.DataFrame(ccf_rows),
                       bound=pd.DataFrame(bound_rows), ccf_bounds=pd.DataFrame(ccf_bound_rows),
                       verdicts=pd.DataFrame(verdicts),
                       confidence=confidence, max_lag=int(max_lag))


def _acf_verdict(state: str, acf: np.ndarray, bound: float, n: int) -> dict:
    lags = np.arange(1, len(acf))
    vals = acf[1:]
    outside = np.abs(vals) > bound
    j = int(np.nanargmax(np.abs(vals)))
    # at 99%, more than max(1, 2% of the lags) outside the bound is not chance
    significant = bool(outside.sum() > max(1, int(0.02 * len(lags))))
    if significant:
        text = (f"residual autocorrelated ({int(outside.sum())} of {len(lags)} lags outside "
                f"+-{bound:.3f}, largest {vals[j]:+.2f} at lag {lags[j]}): dynamics missing from "
                "the model (or coloured measurement noise, e.g. from filtering)")
    else:
        text = (f"residual white ({int(outside.sum())} of {len(lags)} lags outside +-{bound:.3f}, "
                f"N = {n})")
    return {"state": state, "test": "autocorrelation", "significant": significant,
            "peak_lag": int(lags[j]), "peak_value": float(vals[j]), "bound": bound,
            "verdict": text}


def _ccf_verdict(state: str, name: str, lags: np.ndarray, values: np.ndarray, bound: float
                 ) -> dict:
    a = np.abs(values)
    j = int(np.nanargmax(a))
    peak_lag, peak = int(lags[j]), float(values[j])
    base = {"state": state, "test": f"cross-correlation with {name}", "peak_lag": peak_lag,
            "peak_value": peak, "bound": bound}
    if not a[j] > bound:
        return {**base, "significant": False,
                "verdict": f"no significant cross-correlation with {name} (largest {peak:+.2f} "
                           f"at lag {peak_lag}, bound {bound:.3f})"}
    floor = float(np.nanmin(a))
    if floor > bound and a[j] < LEVEL_RATIO * floor:
        text = (f"cross-correlation with {name} is large at every lag ({floor:.2f} to {a[j]:.2f}, "
                f"bound {bound:.3f}, no distinct peak): the residual follows the level of {name}, "
                "a static error in its effect (gain, map or an offset that depends on it), not a "
                "delay")
        return {**base, "significant": True, "verdict": text}
    causal = lags >= 1
    jc = int(np.flatnonzero(causal)[np.nanargmax(a[causal])])
    if a[jc] > bound and (peak_lag >= 1 or a[jc] >= 0.5 * a[j]):
        d = int(lags[jc])
        text = (f"cross-correlation with {name} peaks at lag +{d} ({values[jc]:+.2f}, bound "
                f"{bound:.3f}): the state reacts to {name} about {d} step{'s' if d > 1 else ''} "
                f"({d * DT:.2f} s) later than the model assumes: an unmodelled input delay (or "
                "actuator lag)")
        return {**base, "peak_lag": d, "peak_value": float(values[jc]), "significant": True,
                "verdict": text}
    if peak_lag == 0:
        text = (f"cross-correlation with {name} peaks at lag 0 ({peak:+.2f}, bound {bound:.3f}): "
                f"the immediate response to {name} is mis-modelled (gain or map of the command)")
    else:
        text = (f"cross-correlation with {name} peaks at lag {peak_lag} ({peak:+.2f}, bound "
                f"{bound:.3f}): later commands correlate with the residual, i.e. feedback "
                "(the commands react to the state), not by itself a model error")
    return {**base, "significant": True, "verdict": text}


def resid_figure(result: ResidResult):
    """``resid``-style figure: per state, the residual autocorrelation and the cross-correlation
    with each input, with the confidence band shaded. Returns the matplotlib figure."""
    import matplotlib.pyplot as plt

    from drift.plotting import use_style

    use_style()
    states = list(dict.fromkeys(result.acf.state))
    inputs = list(dict.fromkeys(result.ccf.input)) if len(result.ccf) else []
    ncol = 1 + len(inputs)
    fig, axes = plt.subplots(len(states), ncol, figsize=(2.7 * ncol, 1.7 * len(states) + 0.3),
                             squeeze=False, sharex="col")
    bounds = result.bound.set_index("state").bound
    for i, s in enumerate(states):
        b = bounds[s]
        a = result.acf[result.acf.state == s]
        ax = axes[i, 0]
        ax.axhspan(-b, b, color="0.85")
        ax.vlines(a.lag, 0, a.value, color="k", lw=1)
        ax.set_ylabel(f"{s}")
        if i == 0:
            ax.set_title("autocorrelation of e")
        for j, name in enumerate(inputs):
            c = result.ccf[(result.ccf.state == s) & (result.ccf.input == name)]
            cb = result.ccf_bounds[(result.ccf_bounds.state == s) &
                                   (result.ccf_bounds.input == name)].bound.iloc[0]
            ax = axes[i, 1 + j]
            ax.axhspan(-cb, cb, color="0.85")
            ax.axhline(b, color="0.5", lw=0.6, ls="--")
            ax.axhline(-b, color="0.5", lw=0.6, ls="--")
            ax.vlines(c.lag, 0, c.value, color="C0", lw=1)
            ax.axvline(0, color="0.5", lw=0.6, ls=":")
            if i == 0:
                ax.set_title(f"cross-corr. e / {name}")
    for j in range(ncol):
        axes[-1, j].set_xlabel("lag (steps of 0.05 s)")
    fig.suptitle(f"one-step residual tests ({100 * result.confidence:g}% bounds shaded; "
                 "cross-correlation: autocorrelation-corrected, dashed: white)")
    fig.tight_layout()
    return fig
