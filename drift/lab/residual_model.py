"""Which inputs the residual depends on: an ARD GP on the residual, ranked by held-out sensitivity.

Steps (:func:`fit_residual_model`):

1. Residuals ``e_i = y_i - yhat_i`` of one prediction table of the contract
   (:mod:`drift.lab.compare`; a ``k``-step table, ``horizon = k``), for the training and the
   held-out data. The features of row ``i`` are what was known when the prediction was made:
   the measured states, the commands and the derived operating variables
   (:func:`drift.lab.regions.operating_variables`) at the origin row ``i - k`` of the same
   episode.
2. Standardize features and targets with the *training* means and stds; subsample at most
   ``max_points`` training rows (``rng``).
3. Fit ``E`` SE-ARD GPs (``drift.gp.fit``, evidence maximization), one per state.
4. Held-out scores, with ``ehat`` the GP mean on the held-out features:
   ``explained_by_state[s] = 1 - sum (e - ehat)^2 / sum e^2``, the fraction of the held-out
   mean squared residual that the residual model removes (negative when it makes things
   worse); ``explained_fraction`` the same over all states, each standardized by its training
   residual std.
5. Permutation importance: for each feature, shuffle its held-out column (``n_repeats`` times,
   ``rng``) and record the increase of the held-out standardized mean squared error of
   ``ehat``; the features are ranked by the mean increase (large: the residual depends on it).

A residual model that explains much of the held-out error says the model lacks something that
depends on the top-ranked inputs; one that explains nothing says the remaining error is not
predictable from these inputs (noise, or information the log does not hold).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from drift.lab.compare import (INPUTS, STATES, LabDataError, check_measured, check_prediction,
                               horizon_key)
from drift.lab.regions import operating_variables

#: Default features: states, commands, derived operating variables (the commands are already in).
FEATURES: tuple[str, ...] = (*STATES, *INPUTS, "beta", "speed", "slip")


@dataclass(frozen=True)
class ResidualModel:
    """A fitted residual model and its held-out scores (module doc, steps 3-5).

    ``gp``: the :class:`drift.gp.GPModel` on standardized data; ``features``, ``states``;
    ``x_mean``, ``x_std`` (D,), ``e_mean``, ``e_std`` (E,) training standardization (feature and
    state units); ``horizon``; ``explained_fraction`` (float, all states), ``explained_by_state``
    (Series); ``importance``: DataFrame ``feature, importance, importance_sd, rank,
    importance_<state>..., lengthscale_<state>...`` (importance in standardized squared error,
    length scales in feature stds), sorted by rank; ``n_train``, ``n_heldout``.
    """

    gp: object
    features: tuple[str, ...]
    states: tuple[str, ...]
    x_mean: np.ndarray
    x_std: np.ndarray
    e_mean: np.ndarray
    e_std: np.ndarray
    horizon: int
    explained_fraction: float
    explained_by_state: pd.Series
    importance: pd.DataFrame
    n_train: int
    n_heldout: int

    def predict(self, measured: pd.DataFrame) -> pd.DataFrame:
        """Predicted residual (state units) for each row of ``measured`` (NaN where the origin
        row is missing), same index."""
        X = _features(measured, self.features, self.horizon)
        out = np.full((len(measured), len(self.states)), np.nan)
        ok = np.isfinite(X).all(axis=1)
        if ok.any():
            Z = (X[ok] - self.x_mean) / self.x_std
            out[ok] = self.gp.predict_mean(Z) * self.e_std + self.e_mean
        return pd.DataFrame(out, index=measured.index, columns=list(self.states))


def _features(measured: pd.DataFrame, features: Sequence[str], horizon: int) -> np.ndarray:
    """(N, D) features of the origin row ``i - horizon`` of each row (NaN before an episode start)."""
    ops = operating_variables(measured)
    cols = []
    for f in features:
        if f in ops.columns:
            cols.append(ops[f].to_numpy(dtype=float))
        elif f in measured.columns:
            cols.append(pd.to_numeric(measured[f], errors="coerce").to_numpy(dtype=float))
        else:
            raise LabDataError(f"unknown feature {f!r}: neither a column of the data nor an "
                               f"operating variable ({list(ops.columns)})")
    X = np.column_stack(cols)
    out = np.full_like(X, np.nan)
    ep = measured.episode.to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    for b in np.split(np.arange(len(ep)), starts[1:]):
        if len(b) > horizon:
            out[b[horizon:]] = X[b[:len(b) - horizon]]
    return out


def _residual_rows(measured, pred, features, states, horizon, what):
    check_measured(measured, (*states, *INPUTS), what)
    check_prediction(measured, pred, f"{what} prediction", states)
    X = _features(measured, features, horizon)
    E = measured[list(states)].to_numpy(dtype=float) - pred[list(states)].to_numpy(dtype=float)
    ok = np.isfinite(X).all(axis=1) & np.isfinite(E).all(axis=1)
    if ok.sum() < 10:
        raise LabDataError(f"{what}: only {int(ok.sum())} rows with a finite residual and features "
                           "(need at least 10)")
    return X[ok], E[ok]


def fit_residual_model(train_measured: pd.DataFrame, train_pred: pd.DataFrame,
                       heldout_measured: pd.DataFrame, heldout_pred: pd.DataFrame, *,
                       horizon: int = 1, features: Sequence[str] = FEATURES,
                       states: Sequence[str] = STATES, max_points: int = 400,
                       rng: np.random.Generator, n_repeats: int = 5, restarts: int = 1,
                       max_iter: int = 200) -> ResidualModel:
    """Fit the residual model on the training rows and score it on the held-out rows.

    Parameters
    ----------
    train_measured, train_pred : training tidy data and its ``horizon``-step prediction table.
    heldout_measured, heldout_pred : the same for the held-out data (e.g. other logs).
    horizon : k of the prediction tables (the features are taken ``k`` rows earlier).
    features : columns of the data or operating variables (:data:`FEATURES`).
    max_points : training subsample size (GP cost grows as its cube).
    rng : generator of the subsample, the GP restarts and the permutations.
    n_repeats : permutations per feature.

    Returns a :class:`ResidualModel` (module doc).
    """
    from drift.gp import fit

    if not isinstance(rng, np.random.Generator):
        raise LabDataError("rng must be a numpy.random.Generator")
    horizon = horizon_key(horizon)
    if horizon == "free":
        raise LabDataError("the residual model needs a k-step prediction table, not 'free'")
    if not (isinstance(max_points, int) and max_points >= 10):
        raise LabDataError(f"max_points must be an integer >= 10, got {max_points!r}")
    features, states = tuple(features), tuple(states)
    Xt, Et = _residual_rows(train_measured, train_pred, features, states, horizon, "train")
    Xh, Eh = _residual_rows(heldout_measured, heldout_pred, features, states, horizon, "heldout")
    # 2. standardize with the training statistics; subsample
    x_mean, x_std = Xt.mean(axis=0), Xt.std(axis=0)
    x_std = np.where(x_std > 0, x_std, 1.0)
    e_mean, e_std = Et.mean(axis=0), Et.std(axis=0)
    e_std = np.where(e_std > 0, e_std, 1.0)
    if len(Xt) > max_points:
        pick = np.sort(rng.choice(len(Xt), size=max_points, replace=False))
        Xt, Et = Xt[pick], Et[pick]
    Zt, Yt = (Xt - x_mean) / x_std, (Et - e_mean) / e_std
    Zh = (Xh - x_mean) / x_std
    # 3. ARD GP, one output per state
    gp = fit(Zt, Yt, rng=rng, restarts=restarts, max_iter=max_iter)
    # 4. held-out explained fraction (standardized by the training residual std)
    Sh = Eh / e_std

    def sq_err(Z):
        return ((gp.predict_mean(Z) * e_std + e_mean) / e_std - Sh) ** 2

    base = sq_err(Zh)  # (n, E)
    total = np.sum(Sh ** 2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # a state with zero residual: NaN
        by_state = pd.Series(np.where(total > 0, 1.0 - base.sum(axis=0) / np.where(total > 0, total, 1.0),
                                      np.nan), index=list(states), name="explained")
    explained = float(1.0 - base.sum() / total.sum())
    # 5. permutation importance on the held-out rows
    base_mse = base.mean(axis=0)
    rows = []
    for j, f in enumerate(features):
        incs = []
        for _ in range(n_repeats):
            Zp = Zh.copy()
            Zp[:, j] = Zp[rng.permutation(len(Zp)), j]
            incs.append(sq_err(Zp).mean(axis=0) - base_mse)
        incs = np.array(incs)  # (repeats, E)
        tot = incs.mean(axis=1)
        row = {"feature": f, "importance": float(tot.mean()), "importance_sd": float(tot.std(ddof=0))}
        for si, s in enumerate(states):
            row[f"importance_{s}"] = float(incs[:, si].mean())
        for si, s in enumerate(states):
            row[f"lengthscale_{s}"] = float(gp.lengthscales[j, si])
        rows.append(row)
    imp = pd.DataFrame(rows).sort_values("importance", ascending=False).reset_index(drop=True)
    imp.insert(3, "rank", np.arange(1, len(imp) + 1))
    return ResidualModel(gp=gp, features=features, states=states, x_mean=x_mean, x_std=x_std,
                         e_mean=e_mean, e_std=e_std, horizon=int(horizon),
                         explained_fraction=explained, explained_by_state=by_state,
                         importance=imp, n_train=len(Xt), n_heldout=len(Xh))
