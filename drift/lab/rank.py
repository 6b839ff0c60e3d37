"""Which physical effect is missing: rank candidate effects, adopt the best, loop.

For a current model and training / held-out logs (split by whole log),
:func:`rank_effects` does, in order:

1. **Reference.** Re-fit the base parameters ``fit_params`` of the current
   model on the training logs (:func:`drift.lab.fit.fit`): the "before" model,
   so that an effect is credited only with what re-calibration cannot do.
2. **Candidates.** For each candidate effect not in the model (default: every
   effect of :data:`drift.vehicle.EFFECTS`; user :class:`~drift.vehicle.Effect`
   objects too): add it to the reference model at its defaults and re-fit the
   base parameters together with the effect's parameters, with the same
   windows, residual scales and horizon for every candidate.
3. **Held-out score.** k-step prediction (``horizon``, default the fitting
   horizon) on the held-out logs. The normalized error is
   ``E = sqrt(mean over rows and states of ((x_hat - y) / s)^2)`` with the
   training scales ``s`` (:func:`drift.lab.fit.state_scale`); the error drop is
   ``1 - E_after / E_before``. Bootstrap: the held-out rows are cut into
   blocks of ``block_rows`` (a whole log when shorter) and resampled
   ``n_boot`` times; each resample gives every model's ``E`` — hence the 95 %
   interval of each drop and how often each candidate ranks first.
4. **Information criterion** on the training residuals:
   ``dBIC = BIC_candidate - BIC_before`` (and ``dAICc``).
5. **Adoption rule** (:data:`ADOPTION`): a candidate is adopted when its fit
   did not fail, its held-out error drop is at least ``drop_threshold``
   (default 10 %) with the bootstrap interval's lower end above 0, **and**
   ``dBIC < 0``. Both are required: BIC alone adopts spurious effects (with
   nothing hidden, a candidate got dBIC = -58 while its held-out error got
   worse), the held-out drop alone ignores the parameter cost. Among the
   candidates that pass, the one with the lowest held-out error is adopted;
   when none passes the verdict says "no candidate explains the error
   significantly".
5b. **Plausible values** (:func:`implausible`): a candidate passes only when its
   fitted values are physical: each effect parameter inside its plausible range
   (:meth:`drift.vehicle.Effect.plausible`, listed by ``drift effects``), and no
   re-fitted base parameter moved by more than :data:`BASE_FACTOR` from the
   model's value where the re-fit alone (the reference) kept it within. A
   candidate that would pass but is not plausible is a **stand-in** for an
   effect the model lacks (a resistance re-fit standing in for a missing
   brake): column ``plausible`` false, the reasons in ``stand_in``, named in
   the verdict, never adopted.
6. **"None of the above"**: a ridge-regression residual model on top of the
   best candidate (inputs: state and commands at the window start, the mean
   commands over the window, their squares and pairwise products), fitted on
   the training k-step residuals and scored on held-out. If it removes at least
   ``drop_threshold`` of the remaining held-out error, the remaining error is
   structured and the library is incomplete: the verdict says so.

**Mis-set, not missing** (``misset=True``, on by default in ``drift diagnose``): for each
effect the model already has (with parameters), the candidate ``refit:<effect>`` re-fits that
effect's parameters with the base ones, from the reference, and is scored, ranked and
adopted by the same rule (its dBIC pays for the same number of parameters as adding the
effect would). A wrong motor curve or combined-slip weight then shows as ``refit:motor_curve``
or ``refit:combined_slip`` instead of ~1 % drops of effects the model does not lack.

:func:`adopt` returns the adopted candidate's fitted model (a new object);
:func:`greedy` loops rank -> adopt -> re-rank until the rule fails.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from drift.lab.bootstrap import draw_blocks, resampled_rms
from drift.lab.fit import (DEFAULT_BASE, K_FIT, FitResult, as_episodes, feasible_start, fit,
                           state_scale)
from drift.lab.predict import BURN_IN, STATES, predict, stable_substeps
from drift.vehicle import EFFECTS, Effect, Model, get_effect

#: the adoption rule's thresholds (module docstring, step 5).
ADOPTION = {"drop_threshold": 0.10, "drop_lower_above": 0.0, "delta_bic_below": 0.0}
#: name of the reference row and of the residual-model row in the table.
REFERENCE = "(re-fit only)"
NONE_OF_THE_ABOVE = "(none of the above)"
#: rows of a block of the held-out bootstrap (step 3b; 5 s at 20 Hz).
BLOCK_ROWS = 100
#: name prefix of a "mis-set, not missing" candidate (module docstring).
MISSET = "refit:"
#: a re-fitted base parameter more than this factor from the model's value (up or down) is not
#: plausible, unless the reference's re-fit moved it as far (module docstring, step 5b).
BASE_FACTOR = 2.0


def stand_ins(table: pd.DataFrame, drop_threshold: float = ADOPTION["drop_threshold"]
              ) -> pd.DataFrame:
    """The rows of a ranking's ``table`` that are stand-ins (module docstring, step 5b): a
    candidate that passes the adoption rule (drop at least ``drop_threshold``, its interval
    above 0, dBIC below 0) with fitted values outside their plausible ranges."""
    if "plausible" not in table.columns:
        return table.iloc[:0]
    return table[~table["effect"].isin([REFERENCE, NONE_OF_THE_ABOVE])
                 & ~table["plausible"].astype(bool)
                 & (table["error_drop"] >= drop_threshold)
                 & (table["drop_lower95"] > ADOPTION["drop_lower_above"])
                 & (table["delta_bic"] < ADOPTION["delta_bic_below"])]


def implausible(res: FitResult, reference: FitResult, model: Model) -> list[str]:
    """Why the fitted values of a candidate ``res`` are not physical (module docstring, step 5b),
    one reason per parameter; empty when they are. ``reference``: the re-fit without the
    candidate; ``model``: the model ranked from (its base values are what the user gave)."""
    reasons = []
    params = res.model.params
    for name, value in res.values.items():
        effect_name, _, p = name.rpartition(".")
        if effect_name:
            effect = res.model.effect(effect_name).effect
            spec = next(s for s in effect.params if s.name == p)
            lo, hi = effect.plausible(params)[p]
            ref = reference.values.get(name)
            if lo <= value <= hi or (ref is not None and not lo <= ref <= hi):
                continue
            near = 1e-3 * (spec.upper - spec.lower)
            at = (" (at its lower bound)" if value <= spec.lower + near
                  else " (at its upper bound)" if value >= spec.upper - near else "")
            reasons.append(f"{name} = {value:.3g} {spec.unit} outside its plausible range "
                           f"[{lo:.3g}, {hi:.3g}]{at}")
            continue
        given = float(getattr(model.params, name))
        if given == 0.0:
            continue
        ratio, ref_ratio = value / given, reference.values.get(name, given) / given
        outside = lambda r: not 1.0 / BASE_FACTOR <= r <= BASE_FACTOR
        if outside(ratio) and not outside(ref_ratio):
            reasons.append(f"{name} = {value:.3g} is {ratio:.2f}x the model's {given:.3g} (the "
                           f"re-fit alone: {ref_ratio:.2f}x)")
    return reasons


def misset_candidates(model: Model, exclude: Iterable[str] = ()) -> list[str]:
    """``refit:<effect>`` for every effect of ``model`` that has parameters, except ``exclude``."""
    skip = set(exclude)
    return [MISSET + e.name for e in model.effects if e.effect.params and e.name not in skip]


def combine(frames) -> pd.DataFrame:
    """One tidy DataFrame from a DataFrame or a list of them; episodes renumbered 0, 1, ... in order."""
    if isinstance(frames, pd.DataFrame):
        frames = [frames]
    frames = list(frames)
    if not frames:
        raise ValueError("no data: give a tidy DataFrame or a non-empty list of them")
    out, number = [], 0
    for f in frames:
        if not isinstance(f, pd.DataFrame):
            raise TypeError(f"expected tidy DataFrames, got {type(f).__name__}")
        if "episode" not in f.columns:
            raise ValueError("dataset lacks the column 'episode'")
        ep = f["episode"].to_numpy()
        block = np.concatenate([[0], np.cumsum(ep[1:] != ep[:-1])])
        g = f.copy()
        g["episode"] = block + number
        number += int(block[-1]) + 1 if len(block) else 0
        out.append(g)
    return pd.concat(out, ignore_index=True)


@dataclass(frozen=True)
class Ranking:
    """Result of :func:`rank_effects`.

    ``table``: one row per candidate (sorted: adopted first, then by held-out
    error), plus the reference row (:data:`REFERENCE`) and the residual-model
    row (:data:`NONE_OF_THE_ABOVE`); ``adopted``: the adopted effect's name or
    None; ``verdict``: the rule's reading in words; ``fits``: effect name ->
    :class:`~drift.lab.fit.FitResult` (the reference under :data:`REFERENCE`);
    ``model``: the model ranked from; ``errors``: model name -> held-out
    normalized error ``E``; ``library_incomplete``: what the residual model says;
    ``skipped``: candidates with no valid start for the re-fitted base (name -> reason);
    ``residual_where``: where the error the residual model removes lives (states, inputs,
    operating region: :func:`residual_where`; empty without a residual model).
    """

    table: pd.DataFrame
    adopted: str | None
    verdict: str
    fits: Mapping[str, FitResult]
    model: Model
    errors: Mapping[str, float]
    nominal_error: float
    library_incomplete: bool
    horizon: int
    seconds: float
    effects: Mapping[str, Effect] = field(default_factory=dict)
    skipped: Mapping[str, str] = field(default_factory=dict)
    residual_where: str = ""

    def parameters_table(self) -> pd.DataFrame:
        """Long table of every fit's parameters: ``effect, parameter, value, lower95, upper95,
        std, health`` (one row per fitted parameter, the reference fit included)."""
        rows = [{"effect": name, "parameter": p, "value": res.values[p], "lower95": res.lower[p],
                 "upper95": res.upper[p], "std": res.std[p], "health": res.health}
                for name, res in self.fits.items() for p in res.values]
        return pd.DataFrame(rows)

    @property
    def best(self) -> str | None:
        """The candidate with the lowest held-out error (adopted or not)."""
        cands = self.table[~self.table["effect"].isin([REFERENCE, NONE_OF_THE_ABOVE])]
        return None if cands.empty else str(cands.sort_values("heldout_error")["effect"].iloc[0])


def measured_states(*frames: pd.DataFrame) -> tuple[str, ...]:
    """The states of :data:`STATES` that every frame measures (a column with a finite value);
    an unmeasured one (no wheel encoder: no ``omega``) is neither fitted nor scored."""
    return tuple(s for s in STATES if all(s in f.columns and np.isfinite(f[s].to_numpy(dtype=float)).any()
                                          for f in frames))


def _normalized_sq(pred: pd.DataFrame, data: pd.DataFrame, scale: pd.Series,
                   states: Sequence[str] = STATES) -> np.ndarray:
    """(N, states) squared normalized errors (NaN where no prediction)."""
    states = list(states)
    err = (pred[states].to_numpy() - data[states].to_numpy()) / scale[states].to_numpy()
    return err ** 2


def _row_score(sq: np.ndarray) -> np.ndarray:
    """(N,) each row's squared normalized error averaged over the states, a state without a
    prediction (a diverged window) counting as 10 scales (step 3)."""
    return np.where(np.isfinite(sq), sq, 100.0).mean(axis=1)


def _kstep(m: Model, data: pd.DataFrame, horizon: int, burn_in: int, substeps: int) -> pd.DataFrame:
    """The ``horizon``-step prediction table of ``m`` on ``data`` (step 3): the ranking's
    substeps, doubled where ``m``'s values need it (:func:`drift.lab.predict.stable_substeps`)."""
    return predict(m, data, (horizon,), free=False, burn_in=burn_in,
                   substeps=stable_substeps(m, substeps))[horizon]


def residual_base(errors: Mapping[str, float], cand_names: Sequence[str]) -> str:
    """The hypothesis "none of the above" corrects (step 6): of ``errors`` (name -> held-out
    error ``E``, :attr:`Ranking.errors`), the best of ``cand_names``, or the reference when no
    candidate beats it."""
    best = min(cand_names, key=lambda n: errors[n])
    return best if errors[best] < errors[REFERENCE] else REFERENCE


def block_ids(data: pd.DataFrame, block_rows: int | None = None) -> np.ndarray:
    """Block id of every row: consecutive ``block_rows`` rows inside each episode (the block
    bootstrap's, step 3b; default :data:`BLOCK_ROWS`)."""
    block_rows = BLOCK_ROWS if block_rows is None else int(block_rows)
    ep = data["episode"].to_numpy()
    ids = np.empty(len(ep), dtype=int)
    current, count, last = -1, 0, None
    for i, e in enumerate(ep):
        if e != last or count >= block_rows:
            current, count, last = current + 1, 0, e
        ids[i] = current
        count += 1
    return ids


def _residual_features(data: pd.DataFrame, k: int, states: Sequence[str] = STATES) -> np.ndarray:
    """Features of the window predicting each row from ``k`` rows earlier (NaN if none)."""
    cols = list(states) + ["delta_cmd", "throttle_cmd"]
    X = data[cols].to_numpy(dtype=float)
    ep = data["episode"].to_numpy()
    n = len(X)
    ns = len(states)
    start = np.full((n, X.shape[1]), np.nan)
    mean_u = np.full((n, 2), np.nan)
    csum = np.vstack([np.zeros(2), np.cumsum(X[:, ns:ns + 2], axis=0)])
    for i in range(k, n):
        if ep[i - k] == ep[i]:
            start[i] = X[i - k]
            mean_u[i] = (csum[i] - csum[i - k]) / k
    base = np.hstack([start, mean_u])
    quad = [base[:, a] * base[:, b] for a in range(base.shape[1]) for b in range(a, base.shape[1])]
    return np.hstack([base, np.column_stack(quad)])


def _residual_feature_names(states: Sequence[str] = STATES) -> list[tuple[str, ...]]:
    """The base variables each column of :func:`_residual_features` is made of."""
    base = [f"{s} (start)" for s in states] + ["steering (start)", "throttle (start)",
                                               "steering (window mean)", "throttle (window mean)"]
    return [(b,) for b in base] + [tuple(dict.fromkeys((base[a], base[b])))
                                   for a in range(len(base)) for b in range(a, len(base))]


def _ridge_residual(train_df, train_pred, held_df, held_pred, scale, k, lam=1e-2,
                    states: Sequence[str] = STATES, drop: Sequence[str] = (), features=None):
    """Held-out predictions corrected by a ridge model of the k-step residual (step 6).

    ``drop``: base variables (:func:`_residual_feature_names`) whose features are left out (the
    residual model fitted and applied without them); ``features``: the training and held-out
    :func:`_residual_features`, when already computed."""
    states = list(states)
    scale = scale[states]
    Xt, Xh = features if features is not None else (_residual_features(train_df, k, states),
                                                    _residual_features(held_df, k, states))
    keep = np.array([not (set(names) & set(drop)) for names in _residual_feature_names(states)])
    Xt = Xt[:, keep]
    Rt = (train_df[states].to_numpy() - train_pred[states].to_numpy()) / scale.to_numpy()
    ok = np.all(np.isfinite(Xt), axis=1) & np.all(np.isfinite(Rt), axis=1)
    if ok.sum() < Xt.shape[1] + 5:
        return None
    mu, sd = Xt[ok].mean(axis=0), Xt[ok].std(axis=0) + 1e-12
    A = np.hstack([np.ones((ok.sum(), 1)), (Xt[ok] - mu) / sd])
    reg = lam * ok.sum() * np.eye(A.shape[1])
    reg[0, 0] = 0.0
    W = np.linalg.solve(A.T @ A + reg, A.T @ Rt[ok])
    Xh = Xh[:, keep]
    Ah = np.hstack([np.ones((len(Xh), 1)), (Xh - mu) / sd])
    corr = (Ah @ W) * scale.to_numpy()
    out = held_pred.copy()
    out[states] = held_pred[states].to_numpy() + corr
    return out


def residual_where(train_df, train_pred, held_df, held_pred, resid_pred, scale, k,
                   states: Sequence[str], valid: np.ndarray, wheel_radius: float | None = None,
                   min_removed: float = ADOPTION["drop_threshold"]) -> tuple[str, dict]:
    """Where the error the residual model removes lives: which states, inputs and operating
    region (the "none of the above" row's pointer, step 6).

    * **states**: the fraction of each state's held-out squared (normalized) error that the
      residual model removes, and each state's share of all it removes;
    * **inputs**: for each base variable of the residual model (a state or command at the
      window start, a command's mean over the window), the share of the removed error lost when
      the residual model is fitted without that variable's features (large: the missing effect
      depends on it and no other input stands in for it);
    * **region**: the held-out rows cut in thirds by sideslip angle, wheel slip ratio and speed
      (at the predicted row); the third whose share of the removed error most exceeds its share
      of rows.

    When the residual model removes less than ``min_removed`` of the remaining held-out error
    there is no structure to point at, and the text says only that.

    Returns ``(text, data)``: one sentence for the report and the numbers behind it.
    """
    from drift.lab.regions import operating_variables

    states = list(states)
    before = _normalized_sq(held_pred, held_df, scale, states)[valid]
    after = _normalized_sq(resid_pred, held_df, scale, states)[valid]
    ok = np.all(np.isfinite(before), axis=1) & np.all(np.isfinite(after), axis=1)
    before, after = before[ok], after[ok]
    gain_rows = (before - after).sum(axis=1)
    gain = float(gain_rows.sum())
    # as the verdict measures it: the drop of the normalized RMS error
    removed = 1.0 - float(np.sqrt(after.sum() / before.sum())) if before.sum() > 0 else 0.0
    if not (gain > 0):
        return "the residual model removes nothing on the held-out rows", {"removed": removed}
    if removed < min_removed:
        return (f"the residual model removes only {removed:.1%} of the remaining held-out error "
                f"(below {min_removed:.0%}): no structure left to point at"), {"removed": removed}
    by_state = {s: {"removed": float(1 - after[:, j].sum() / before[:, j].sum()),
                    "share": float((before[:, j] - after[:, j]).sum() / gain)}
                for j, s in enumerate(states)}
    base = list(dict.fromkeys(n for names in _residual_feature_names(states) for n in names))
    by_input = {}
    features = (_residual_features(train_df, k, states), _residual_features(held_df, k, states))
    for b in base:
        p = _ridge_residual(train_df, train_pred, held_df, held_pred, scale, k, states=states,
                            drop=(b,), features=features)
        lost = _normalized_sq(p, held_df, scale, states)[valid][ok].sum() - after.sum()
        by_input[b] = float(lost / gain)
    ops = operating_variables(held_df.iloc[np.flatnonzero(valid)[ok]], wheel_radius)
    best_region, best_ratio = None, -np.inf
    regions = {}
    for var, unit in (("beta", "deg"), ("slip", ""), ("speed", "m/s")):
        v = ops[var].to_numpy(dtype=float)
        fin = np.isfinite(v)
        if fin.sum() < 30:
            continue
        edges = np.quantile(v[fin], [0.0, 1 / 3, 2 / 3, 1.0])
        for i in range(3):
            inside = fin & (v >= edges[i]) & ((v <= edges[i + 1]) if i == 2 else (v < edges[i + 1]))
            if not inside.any():
                continue
            rows, share = float(inside.mean()), float(gain_rows[inside].sum() / gain)
            name = f"{var} in [{edges[i]:.3g}, {edges[i + 1]:.3g}]{(' ' + unit) if unit else ''}"
            regions[name] = {"rows": rows, "share": share}
            if share / rows > best_ratio:
                best_region, best_ratio = name, share / rows
    top_states = [s for s in sorted(by_state, key=lambda s: -by_state[s]["share"])[:2]
                  if by_state[s]["share"] > 0]
    top_inputs = sorted(by_input, key=lambda b: -by_input[b])[:3]
    text = (f"it removes {removed:.0%} of the remaining held-out error; "
            "it lives in " + ", ".join(f"{s} ({by_state[s]['share']:.0%} of what it removes; "
                                        f"{by_state[s]['removed']:.0%} of that state's error)"
                                        for s in top_states)
            + "; it depends most on " + ", ".join(top_inputs)
            + " (without it the residual model removes "
            + ", ".join(f"{max(1 - by_input[b], 0):.0%}" for b in top_inputs)
            + " of what it removes with every input)")
    if best_region is not None:
        r = regions[best_region]
        text += (f"; it is concentrated at {best_region} ({r['rows']:.0%} of the held-out rows, "
                 f"{r['share']:.0%} of what it removes)")
    return text, {"removed": removed, "states": by_state, "inputs": by_input, "regions": regions,
                  "region": best_region}


def _param_text(res: FitResult, names: Sequence[str]) -> str:
    return "; ".join(f"{n}={res.values[n]:.4g} [{res.lower[n]:.4g}, {res.upper[n]:.4g}]"
                     for n in names)


def _progress_bar(total: int, label: str | None):
    """A tqdm bar on standard error (shown when it is a terminal), or None without a label."""
    if label is None:
        return None
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="fit", leave=True, file=sys.stderr, disable=None)


def _fit_hypotheses(model, fit_params, effects, refits, fit_one) -> dict:
    """Steps 1-2: the reference (the base parameters re-fitted) and every candidate, from the
    re-fitted base values (or the nearest valid start, see :func:`feasible_start`; a candidate
    with no valid start is skipped and named in the verdict). ``fit_one(model, names, label)``
    fits one hypothesis. Returns name -> fit, with ``"start notes"`` and ``"skipped"``."""
    reference = fit_one(model, tuple(fit_params), REFERENCE)
    fits = {REFERENCE: reference}
    start_notes, skipped = {}, {}
    for name, e in effects.items():
        try:
            m, start_notes[name] = feasible_start(reference.model, e)
        except ValueError as err:
            skipped[name] = str(err)
            continue
        fits[name] = fit_one(m, tuple(fit_params) + tuple(f"{name}.{p.name}" for p in e.params),
                             name)
    for name, own in refits.items():        # mis-set: the model's own effect re-fitted
        extra = tuple(f"{own}.{p.name}" for p in model.effect(own).effect.params
                      if f"{own}.{p.name}" not in fit_params)
        fits[name] = fit_one(reference.model, tuple(fit_params) + extra, name)
    return {**fits, "start notes": start_notes, "skipped": skipped}


def rank_effects(model: Model, train, heldout, candidates: Iterable | None = None, *,
                 fit_params: Sequence[str] = DEFAULT_BASE, horizon: int = K_FIT,
                 k_fit: int | None = None, burn_in: int = BURN_IN, substeps: int | None = None,
                 drop_threshold: float = ADOPTION["drop_threshold"], n_boot: int = 200,
                 block_rows: int = BLOCK_ROWS, rng: np.random.Generator | None = None,
                 fit_options: Mapping | None = None, misset: bool | Sequence[str] = False,
                 progress: str | None = None) -> Ranking:
    """Rank candidate effects for ``model`` on ``train`` / ``heldout`` logs (module docstring).

    Parameters
    ----------
    model : the current drift.vehicle.Model (not changed).
    train, heldout : tidy DataFrames or lists of them (whole logs; see
        :func:`drift.lab.predict.predict` for the columns).
    candidates : effect names or :class:`~drift.vehicle.Effect` objects (default:
        every library effect not in ``model``).
    fit_params : parameters re-fitted with every hypothesis: base parameters, or parameters of
        the model's own effects (``"motor_curve.v_free"``).
    horizon : held-out scoring horizon (control steps); ``k_fit`` the fitting
        horizon (default ``horizon``; a warning flag is set when shorter).
    drop_threshold : the adoption rule's minimum held-out error drop.
    n_boot, block_rows, rng : block bootstrap of the held-out rows (step 3).
    fit_options : extra keyword arguments of :func:`drift.lab.fit.fit`.
    misset : also rank "mis-set, not missing" candidates (module docstring): True for every
        effect of ``model`` with parameters, or a list of ``refit:<effect>`` names. Off by
        default, so that the default candidates (and the stored confusion results) stay the
        library's missing effects. ``candidates`` may name ``refit:<effect>`` too.
    progress : label of a progress bar (tqdm, on standard error when it is a terminal) that
        counts the fitted hypotheses and names the one being fitted; None: no bar.
    """
    t0 = time.perf_counter()
    if not isinstance(model, Model):
        raise TypeError(f"model must be a drift.vehicle.Model, got {type(model).__name__}")
    if not (0.0 < drop_threshold < 1.0):
        raise ValueError(f"drop_threshold must lie in (0, 1), got {drop_threshold}")
    rng = np.random.default_rng(0) if rng is None else rng
    k_fit = horizon if k_fit is None else k_fit
    train_df, held_df = combine(train), combine(heldout)
    scale = state_scale(as_episodes(train_df))
    states = measured_states(train_df, held_df)       # an unmeasured state is not scored
    opts = dict(fit_options or {})
    if substeps is None:
        substeps = stable_substeps(model)
    opts.update(k_fit=k_fit, burn_in=burn_in, substeps=substeps, scale=scale)
    specs = model.parameter_specs()
    unknown = [n for n in fit_params if n not in specs]
    if unknown:
        raise KeyError(f"fit_params must be parameters of the model (base, or of its effects "
                       f"{list(model.effect_names)}); unknown: {unknown}")
    if candidates is None:
        candidates = [e for name, e in EFFECTS.items() if name not in model.effect_names]
    candidates = list(candidates)
    if misset is True:
        candidates += misset_candidates(model)
    elif misset:
        candidates += list(misset)
    effects, refits = {}, {}
    for c in candidates:
        if isinstance(c, str) and c.startswith(MISSET):
            own = c[len(MISSET):]
            if own not in model.effect_names:
                raise ValueError(f"candidate {c!r}: {own!r} is not an effect of the model "
                                 f"(effects: {list(model.effect_names)})")
            if c in refits:
                raise ValueError(f"candidate {c!r} given twice")
            if not model.effect(own).effect.params:
                raise ValueError(f"candidate {c!r}: effect {own!r} has no parameters to re-fit")
            refits[c] = own
            continue
        e = get_effect(c)
        if e.name in model.effect_names:
            raise ValueError(f"candidate {e.name!r} is already in the model")
        if e.name in effects or e.name in (REFERENCE, NONE_OF_THE_ABOVE):
            raise ValueError(f"candidate {e.name!r} given twice")
        effects[e.name] = e
    if not effects and not refits:
        raise ValueError("no candidate effect to rank")

    # 1.-2. the reference and every candidate (_fit_hypotheses), the same windows for every
    # hypothesis; a stiffer start model integrates with more substeps (stable_substeps) instead
    # of being refused
    bar = _progress_bar(1 + len(effects) + len(refits), progress)

    def fit_one(m, names, label):
        if bar is not None:
            bar.set_postfix_str(label)
        res = fit(m, train_df, names, rng=np.random.default_rng(rng.integers(2**32)),
                  **{**opts, "substeps": stable_substeps(m, substeps)})
        if bar is not None:
            bar.update(1)
        return res

    try:
        fits = _fit_hypotheses(model, fit_params, effects, refits, fit_one)
    finally:
        if bar is not None:
            bar.close()
    reference: FitResult = fits[REFERENCE]
    start_notes, skipped = fits.pop("start notes"), fits.pop("skipped")
    for name in skipped:
        del effects[name]
    if not effects and not refits:
        raise ValueError(f"no candidate effect can be fitted: {skipped}")

    # 3. held-out k-step errors, per row
    def heldout_pred(m):
        return _kstep(m, held_df, horizon, burn_in, substeps)

    preds = {name: heldout_pred(res.model) for name, res in fits.items()}
    nominal_pred = heldout_pred(model)
    sq = {name: _normalized_sq(p, held_df, scale, states) for name, p in preds.items()}
    nominal_sq = _normalized_sq(nominal_pred, held_df, scale, states)
    valid = np.all(np.isfinite(sq[REFERENCE]), axis=1)
    if not valid.any():
        raise ValueError(f"no held-out row can be scored at horizon {horizon} with burn-in "
                         f"{burn_in}: the held-out logs are too short")

    def total(v):
        vv = np.where(np.isfinite(v), v, 100.0)       # a diverged window counts as 10 scales
        return float(np.sqrt(np.mean(vv[valid]))), vv

    errors = {name: total(v)[0] for name, v in sq.items()}
    if not all(e > 0 for e in errors.values()):
        still = ", ".join(f"{s} {np.ptp(held_df[s].to_numpy()):.3g}" for s in STATES)
        raise ValueError(f"a model predicts the held-out logs without error (normalized error 0; "
                         f"range of each state there: {still}): the car does not move in them, "
                         f"so no effect can be ranked; hold out logs where it drives")
    nominal_error = float(np.sqrt(np.mean(np.where(np.isfinite(nominal_sq), nominal_sq, 100.0)[valid])))

    # 6. none of the above: residual model on top of the best candidate
    cand_names = list(effects) + list(refits)
    best = min(cand_names, key=lambda n: errors[n])
    top = residual_base(errors, cand_names)
    train_pred = _kstep(fits[top].model, train_df, horizon, burn_in, substeps)
    resid_pred = _ridge_residual(train_df, train_pred, held_df, preds[top], scale, horizon,
                                 states=states)
    where = ""
    if resid_pred is not None:
        sq[NONE_OF_THE_ABOVE] = _normalized_sq(resid_pred, held_df, scale, states)
        errors[NONE_OF_THE_ABOVE] = total(sq[NONE_OF_THE_ABOVE])[0]
        where = residual_where(train_df, train_pred, held_df, preds[top], resid_pred, scale,
                               horizon, states, valid, model.params.wheel_radius,
                               min_removed=drop_threshold)[0]

    # 3b. block bootstrap
    blocks = block_ids(held_df, block_rows)[valid]
    n_blocks = int(blocks.max()) + 1
    names_all = list(sq)
    sums = np.zeros((len(names_all), n_blocks))
    counts = np.bincount(blocks, minlength=n_blocks).astype(float)
    for j, name in enumerate(names_all):
        per_row = _row_score(sq[name])[valid]
        sums[j] = np.bincount(blocks, weights=per_row, minlength=n_blocks)
    w = draw_blocks(n_blocks, rng=rng, n_boot=n_boot)                                  # (B, blocks)
    boot = resampled_rms(w, sums.T, counts)                                             # (B, models)
    ref_j = names_all.index(REFERENCE)
    cand_j = [names_all.index(n) for n in cand_names]
    first = np.bincount(np.argmin(boot[:, cand_j], axis=1), minlength=len(cand_j)) / n_boot

    # 4-5. table and adoption rule
    rows = []
    e_ref = errors[REFERENCE]
    rmse_ref = np.sqrt(np.nanmean(_normalized_sq(preds[REFERENCE], held_df, scale, states)[valid],
                                  axis=0)) * scale[list(states)].to_numpy()
    for name in [REFERENCE] + cand_names + ([NONE_OF_THE_ABOVE] if NONE_OF_THE_ABOVE in sq else []):
        res = fits.get(name)
        j = names_all.index(name)
        drops = 1.0 - boot[:, j] / boot[:, ref_j]
        rmse = np.sqrt(np.nanmean(np.where(np.isfinite(sq[name]), sq[name], 100.0)[valid], axis=0)) \
            * scale[list(states)].to_numpy()
        row = {"effect": name, "heldout_error": errors[name],
               "error_drop": 1.0 - errors[name] / e_ref,
               "drop_lower95": float(np.percentile(drops, 2.5)),
               "drop_upper95": float(np.percentile(drops, 97.5)),
               "error_factor": e_ref / errors[name]}
        for s, before, after in zip(states, rmse_ref, rmse):
            row[f"{s}_before"] = before
            row[f"{s}_after"] = after
        reasons = implausible(res, reference, model) if name in cand_names else []
        row.update(plausible=not reasons, stand_in="; ".join(reasons))
        if res is not None and name != REFERENCE:
            own = [n for n in res.values if n not in reference.values]
            row.update(delta_bic=res.bic() - reference.bic(), delta_aicc=res.aicc() - reference.aicc(),
                       parameters=_param_text(res, own), health=res.health,
                       flags="; ".join(res.flags), fit_seconds=res.seconds)
        elif res is not None:
            row.update(delta_bic=0.0, delta_aicc=0.0,
                       parameters=_param_text(res, list(res.values)), health=res.health,
                       flags="; ".join(res.flags), fit_seconds=res.seconds)
        else:
            row.update(delta_bic=np.nan, delta_aicc=np.nan,
                       parameters=f"ridge residual model on {top}: {where}",
                       health="", flags="", fit_seconds=np.nan)
        row["rank_first_freq"] = float(first[cand_names.index(name)]) if name in cand_names else np.nan
        row["passes"] = bool(name in cand_names and res.health != "failed"
                             and row["error_drop"] >= drop_threshold
                             and row["drop_lower95"] > ADOPTION["drop_lower_above"]
                             and row["delta_bic"] < ADOPTION["delta_bic_below"]
                             and row["plausible"])
        if name in cand_names and errors[name] > e_ref * 1.02:
            row["flags"] = "; ".join(filter(None, [row["flags"],
                                                    "held-out error above the re-fit reference"]))
        if start_notes.get(name):
            row["flags"] = "; ".join(filter(None, [row["flags"], start_notes[name]]))
        if name in cand_names and res.cost > reference.cost * (1 + 1e-6):
            # a candidate adds freedom: fitting worse than without it is an optimizer failure
            # (or an effect that cannot be switched off, such as rear_drive), not evidence
            row["flags"] = "; ".join(filter(None, [row["flags"],
                                                    "training cost above the re-fit reference"]))
        rows.append(row)
    table = pd.DataFrame(rows)
    passing = table[table["passes"]]
    adopted = None if passing.empty else str(passing.sort_values("heldout_error")["effect"].iloc[0])
    table["adopted"] = table["effect"] == adopted
    cand_tab = table[table["effect"].isin(cand_names)].sort_values(
        ["adopted", "heldout_error"], ascending=[False, True])
    cand_tab.insert(1, "rank", np.arange(1, len(cand_tab) + 1))
    others = table[~table["effect"].isin(cand_names)].copy()
    others.insert(1, "rank", 0)
    table = pd.concat([cand_tab, others], ignore_index=True)

    # verdict
    incomplete = False
    remaining = errors[adopted] if adopted else errors[top]
    if NONE_OF_THE_ABOVE in errors:
        incomplete = bool(1.0 - errors[NONE_OF_THE_ABOVE] / remaining >= drop_threshold)
    if adopted:
        r = table.set_index("effect").loc[adopted]
        verdict = (f"adopt {adopted}: held-out error {e_ref:.4g} -> {errors[adopted]:.4g} "
                   f"(drop {r['error_drop']:.1%}, 95% interval [{r['drop_lower95']:.1%}, "
                   f"{r['drop_upper95']:.1%}]), dBIC {r['delta_bic']:.1f}")
    else:
        verdict = (f"no candidate explains the error significantly (rule: drop >= "
                   f"{drop_threshold:.0%} with interval above 0 and dBIC < 0; best {best}: "
                   f"drop {1 - errors[best] / e_ref:.1%})")
    refused = stand_ins(table[table["effect"].isin(cand_names)], drop_threshold)
    if not refused.empty:
        verdict += ("; not adopted, fitted values outside the plausible range (a stand-in for an "
                    "effect the model lacks): " + "; ".join(
                        f"{r.effect} (drop {r.error_drop:.1%}: {r.stand_in})"
                        for r in refused.itertuples()))
    if incomplete:
        verdict += (f"; a residual model removes {1 - errors[NONE_OF_THE_ABOVE] / remaining:.1%} "
                    "of the remaining held-out error: the effect library is incomplete")
    if k_fit < horizon:
        verdict += f"; warning: fitted over {k_fit} steps, scored over {horizon}"
    if skipped:
        verdict += "; skipped (no valid start): " + "; ".join(skipped.values())
    return Ranking(table=table, adopted=adopted, verdict=verdict, fits=fits, model=model,
                   errors=errors, nominal_error=nominal_error, library_incomplete=incomplete,
                   horizon=int(horizon), seconds=time.perf_counter() - t0, effects=effects,
                   skipped=skipped, residual_where=where)


def heldout_row_errors(ranking: Ranking, train, heldout) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Each hypothesis's held-out error per row, as :func:`rank_effects` (steps 3 and 6) scored
    it: ``(errors, valid)``, ``errors`` name -> ``[N]`` the row's squared normalized error
    averaged over the measured states (the reference, every candidate and, where the ranking
    has one, the residual model :data:`NONE_OF_THE_ABOVE`), ``valid`` ``[N]`` the rows scored.
    ``sqrt(errors[name][valid].mean())`` is the ranking's ``errors[name]``.

    ``train``, ``heldout``: the logs the ranking was made on (tidy DataFrames or lists of them);
    the predictions are made again from the fitted models (a ranking keeps its numbers, not its
    rows), with the reference fit's scales, burn-in and substeps.
    """
    train_df, held_df = combine(train), combine(heldout)
    reference = ranking.fits[REFERENCE]
    scale, k = reference.scale, ranking.horizon
    burn_in, substeps = int(reference.options["burn_in"]), int(reference.options["substeps"])
    states = measured_states(train_df, held_df)
    preds = {name: _kstep(res.model, held_df, k, burn_in, substeps)
             for name, res in ranking.fits.items()}
    if NONE_OF_THE_ABOVE in ranking.errors:
        top = residual_base(ranking.errors, [n for n in ranking.fits if n != REFERENCE])
        resid = _ridge_residual(train_df, _kstep(ranking.fits[top].model, train_df, k, burn_in,
                                                 substeps), held_df, preds[top], scale, k,
                                states=states)
        if resid is not None:
            preds[NONE_OF_THE_ABOVE] = resid
    sq = {name: _normalized_sq(p, held_df, scale, states) for name, p in preds.items()}
    valid = np.all(np.isfinite(sq[REFERENCE]), axis=1)
    return {name: _row_score(v) for name, v in sq.items()}, valid


def adopt(model: Model, ranking: Ranking, effect: str | None = None) -> Model:
    """The fitted model of the adopted candidate (or of ``effect``): a new model.

    Raises ``ValueError`` when ``ranking`` was not made for ``model``, or no
    candidate passed the adoption rule and no ``effect`` is named.
    """
    if ranking.model != model:
        raise ValueError("this ranking was made for another model (effects "
                         f"{list(ranking.model.effect_names)}); rank this model first")
    name = ranking.adopted if effect is None else effect
    if name is None:
        raise ValueError(f"nothing to adopt: {ranking.verdict}")
    if name not in ranking.fits or name == REFERENCE:
        raise KeyError(f"{name!r} was not a candidate of this ranking; candidates: "
                       f"{[n for n in ranking.fits if n != REFERENCE]}")
    return ranking.fits[name].model


@dataclass(frozen=True)
class History:
    """Result of :func:`greedy`: the rankings in order, the adopted effects and the final model."""

    rankings: tuple[Ranking, ...]
    adopted: tuple[str, ...]
    model: Model

    def summary(self) -> pd.DataFrame:
        """One row per round: adopted effect, held-out error before / after, verdict."""
        return pd.DataFrame([{"round": i + 1, "adopted": r.adopted or "",
                              "error_before": r.errors[REFERENCE],
                              "error_after": r.errors[r.adopted] if r.adopted else np.nan,
                              "verdict": r.verdict} for i, r in enumerate(self.rankings)])


def greedy(model: Model, train, heldout, candidates: Iterable | None = None, *,
           max_rounds: int = 4, rank=None, progress: bool = False, refit_adopted: bool = True,
           **options) -> History:
    """rank -> adopt the best -> re-rank, until the adoption rule fails (or ``max_rounds``).

    ``options`` go to :func:`rank_effects` (``misset=True``: in every round, ``refit:<effect>``
    for each effect of the current model not adopted or re-fitted in an earlier round);
    ``rank``: the function that ranks one round, called as :func:`rank_effects` is (default
    :func:`rank_effects`; :func:`drift.lab.store.stored_greedy` passes one that keeps each
    round in the result store); ``progress``: a progress bar per round (``"round 1"``, ...).

    ``refit_adopted`` (default True), as forward stepwise regression re-fits every coefficient
    already in the model when it adds one: from the round after an adoption on, the adopted
    effect's parameters join ``fit_params``, so the reference and every candidate of the later
    rounds re-fit them jointly with the base parameters and the new effect. An effect adopted
    while another was still missing has absorbed part of it (on the simulated second car a
    0.1 s latency fitted 0.084 s while the brake was missing, 0.087 s re-fitted with it, near the
    0.088 s of a fit of the true structure); without the joint re-fit it would keep that value.
    False: the adopted values stay as their round fitted them (the loop before this rule).

    Returns a :class:`History`; its ``model`` is the last adopted model (``model`` itself when
    nothing was adopted).
    """
    misset = options.pop("misset", False)
    pool = None if candidates is None else [c if isinstance(c, str) and c.startswith(MISSET)
                                            else get_effect(c) for c in candidates]
    rankings, adopted, current = [], [], model
    for _ in range(max_rounds):
        done = {a[len(MISSET):] if a.startswith(MISSET) else a for a in adopted}
        def open_(c):
            if isinstance(c, str):          # refit:<effect>: while the effect is there, once
                return c[len(MISSET):] in current.effect_names and c not in adopted
            return c.name not in current.effect_names

        cands = None if pool is None else [c for c in pool if open_(c)]
        own = misset_candidates(current, exclude=done) if misset else []
        own = [c for c in own if c not in (cands or ())]        # named in candidates: once
        if cands is not None and not cands and not own:
            break
        shown = {"progress": f"round {len(rankings) + 1}"} if progress else {}
        r = (rank or rank_effects)(current, train, heldout, cands, misset=own, **shown, **options)
        rankings.append(r)
        if r.adopted is None:
            break
        current = adopt(current, r)
        adopted.append(r.adopted)
        if refit_adopted:
            name = r.adopted[len(MISSET):] if r.adopted.startswith(MISSET) else r.adopted
            base = tuple(options.get("fit_params", DEFAULT_BASE))
            options["fit_params"] = base + tuple(
                n for n in (f"{name}.{p.name}" for p in current.effect(name).effect.params)
                if n not in base)
        if pool is None and all(n in current.effect_names for n in EFFECTS):
            break
    return History(tuple(rankings), tuple(adopted), current)
