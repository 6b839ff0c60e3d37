"""Baseline predictors every model must beat, in the lab's prediction contract.

* :func:`persistence`: "no change": the prediction of row ``i`` made ``k`` steps earlier is
  the measured state at row ``i - k``; the free run holds each episode's first state.
* :func:`linear_arx`: a fitted linear model ``x_{i+1} = A x_i + B u_i + c`` (states
  ``x = (vx, vy, r, omega)``, commands ``u = (delta_cmd, throttle_cmd)`` and ``nb - 1``
  earlier commands), least squares on training episodes, iterated on the logged commands.

Both return ``{k: DataFrame, ..., "free": DataFrame}`` with the measured data's index and
the columns ``vx, vy, r, omega`` (units of the states), NaN where the prediction would need
a row before the episode's start (see :mod:`drift.lab.compare`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from drift.lab.compare import INPUTS, STATES, LabDataError, check_measured, horizon_key


def _horizons(horizons) -> list[int]:
    keys = [horizon_key(h) for h in horizons]
    ks = [k for k in keys if k != "free"]
    if not ks and "free" not in keys:
        raise LabDataError("horizons is empty")
    return sorted(set(ks))


def _episode_blocks(measured: pd.DataFrame) -> list[np.ndarray]:
    """Positional row indices of each episode (rows of an episode must be consecutive)."""
    ep = measured["episode"].to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    blocks = np.split(np.arange(len(ep)), starts[1:])
    seen = [ep[b[0]] for b in blocks]
    if len(set(seen)) != len(seen):
        raise LabDataError("the rows of an episode are not consecutive (episode numbers "
                           f"{sorted(set(x for x in seen if seen.count(x) > 1))} appear in several "
                           "runs); sort the data by episode and time")
    if "t" in measured.columns:
        t = measured["t"].to_numpy(dtype=float)
        for b in blocks:
            if len(b) > 1 and not np.all(np.diff(t[b]) > 0):
                raise LabDataError(f"episode {ep[b[0]]!r}: t is not strictly increasing")
    return blocks


def persistence(measured: pd.DataFrame, horizons: Sequence = (1, 5, 10, "free"),
                states: Sequence[str] = STATES) -> dict:
    """Predict "no change": the state ``k`` steps earlier (free run: the episode's first state).

    Parameters
    ----------
    measured : tidy measured data (:mod:`drift.lab.compare`).
    horizons : integers ``k >= 1`` (control steps of 0.05 s) and optionally ``"free"``.

    Returns the prediction dict of the contract.
    """
    check_measured(measured, states)
    ks = _horizons(horizons)
    blocks = _episode_blocks(measured)
    values = measured[list(states)].to_numpy(dtype=float)
    out = {}
    for k in ks:
        pred = np.full_like(values, np.nan)
        for b in blocks:
            if len(b) > k:
                pred[b[k:]] = values[b[:-k]]
        out[k] = pd.DataFrame(pred, index=measured.index, columns=list(states))
    if "free" in [horizon_key(h) for h in horizons]:
        pred = np.empty_like(values)
        for b in blocks:
            pred[b] = values[b[0]]
        out["free"] = pd.DataFrame(pred, index=measured.index, columns=list(states))
    return out


@dataclass(frozen=True)
class LinearARX:
    """A fitted ``x_{i+1} = A x_i + B [u_i, ..., u_{i-nb+1}] + c`` (the states' units per step).

    ``A`` (n, n), ``B`` (n, 2 nb), ``c`` (n,), ``nb`` input lags, ``states``, ``inputs``;
    ``train_rmse`` (n,) one-step RMSE on the training rows.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    nb: int
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    train_rmse: np.ndarray

    def step(self, x: np.ndarray, u_lags: np.ndarray) -> np.ndarray:
        """One step for a batch: ``x`` (m, n), ``u_lags`` (m, 2 nb) -> (m, n)."""
        return x @ self.A.T + u_lags @ self.B.T + self.c


def _lagged_inputs(u: np.ndarray, nb: int) -> np.ndarray:
    """(T, m) commands of one episode -> (T, m nb): row i = [u_i, u_{i-1}, ...] (held at the start)."""
    cols = []
    for j in range(nb):
        shifted = np.vstack([np.repeat(u[:1], j, axis=0), u[:len(u) - j]]) if j else u
        cols.append(shifted)
    return np.hstack(cols)


def fit_linear_arx(train: pd.DataFrame, nb: int = 2, ridge: float = 1e-6,
                   states: Sequence[str] = STATES, inputs: Sequence[str] = INPUTS) -> LinearARX:
    """Least-squares ARX fit on the one-step transitions inside each training episode.

    ``ridge``: Tikhonov weight relative to the mean squared regressor (keeps a constant input
    column from making the solve singular).
    """
    check_measured(train, (*states, *inputs), "train")
    if not (isinstance(nb, int) and nb >= 1):
        raise LabDataError(f"nb must be an integer >= 1, got {nb!r}")
    X, Y = [], []
    for b in _episode_blocks(train):
        x = train[list(states)].to_numpy(dtype=float)[b]
        u = _lagged_inputs(train[list(inputs)].to_numpy(dtype=float)[b], nb)
        reg = np.hstack([x[:-1], u[:-1], np.ones((len(b) - 1, 1))])
        X.append(reg)
        Y.append(x[1:])
    X, Y = np.vstack(X), np.vstack(Y)
    ok = np.isfinite(X).all(axis=1) & np.isfinite(Y).all(axis=1)
    if ok.sum() < X.shape[1] + 1:
        raise LabDataError(f"linear_arx needs at least {X.shape[1] + 1} finite transitions, "
                           f"the training data has {int(ok.sum())}")
    X, Y = X[ok], Y[ok]
    G = X.T @ X
    G += ridge * np.trace(G) / len(G) * np.eye(len(G))
    W = np.linalg.solve(G, X.T @ Y)  # (p, n)
    n = len(states)
    rmse = np.sqrt(np.mean((X @ W - Y) ** 2, axis=0))
    return LinearARX(A=W[:n].T.copy(), B=W[n:-1].T.copy(), c=W[-1].copy(), nb=nb,
                     states=tuple(states), inputs=tuple(inputs), train_rmse=rmse)


def linear_arx(train: pd.DataFrame, measured: pd.DataFrame | None = None,
               horizons: Sequence = (1, 5, 10, "free"), nb: int = 2, ridge: float = 1e-6) -> dict:
    """Fit :func:`fit_linear_arx` on ``train`` and predict ``measured`` (default: ``train``).

    The ``k``-step prediction of row ``i`` starts from the measured state at row ``i - k`` and
    iterates the model ``k`` times on the logged commands of rows ``i - k .. i - 1``; the free
    run starts from each episode's first row. ``nb``, ``ridge``: as :func:`fit_linear_arx`.
    Returns the prediction dict of the contract.
    """
    model = fit_linear_arx(train, nb=nb, ridge=ridge)
    measured = train if measured is None else measured
    return predict_linear(model, measured, horizons)


def predict_linear(model: LinearARX, measured: pd.DataFrame, horizons: Sequence = (1, 5, 10, "free")
                   ) -> dict:
    """Predictions of a fitted :class:`LinearARX` in the lab's contract (see :func:`linear_arx`)."""
    check_measured(measured, (*model.states, *model.inputs))
    ks = _horizons(horizons)
    free = "free" in [horizon_key(h) for h in horizons]
    values = measured[list(model.states)].to_numpy(dtype=float)
    preds = {k: np.full_like(values, np.nan) for k in ks}
    free_pred = np.full_like(values, np.nan)
    for b in _episode_blocks(measured):
        x = values[b]
        u = _lagged_inputs(measured[list(model.inputs)].to_numpy(dtype=float)[b], model.nb)
        T = len(b)
        if ks:
            # every origin j = 0..T-1 at once; after s steps the state predicts row j + s
            state = x.copy()
            kmax = max(ks)
            for s in range(1, kmax + 1):
                origins = np.arange(T - s)
                state = model.step(state[:T - s], u[origins + s - 1])
                if s in preds:
                    preds[s][b[s:]] = state
        if free:
            state = x[:1]
            free_pred[b[0]] = x[0]
            for i in range(1, T):
                state = model.step(state, u[i - 1:i])
                free_pred[b[i]] = state[0]
    out = {k: pd.DataFrame(p, index=measured.index, columns=list(model.states))
           for k, p in preds.items()}
    if free:
        out["free"] = pd.DataFrame(free_pred, index=measured.index, columns=list(model.states))
    return out
