"""A principled data subset for GP dynamics models that outgrow the dense GP.

Moment matching costs grow with the square of the number of training points (the ``n x n``
matrices of every output pair, each step of the horizon), so PILCO's reference implementation
switches to a sparse (FITC) model with 300 pseudo-inputs above 300 points. We keep the exact
dense GP equations and instead choose ``n_max`` of the training points:

1. hyperparameters by evidence maximization (:func:`drift.gp.regression.fit`) on a random
   subset of ``n_max`` points (a cheap, unbiased estimate of the full-data evidence optimum);
2. the subset by *greedy maximal posterior variance*: a pivoted Cholesky decomposition of the
   normalized summed kernel ``K(x, x') = sum_a k_a(x, x') / sf_a^2`` with the noise on its
   diagonal. Each pivot is the point whose variance, given the points already chosen, is largest
   — the point the chosen ones explain worst — so the subset covers the visited state-action
   space evenly instead of over-sampling the regions an episode dwelt in (a steady drift repeats
   nearly the same transition for seconds);
3. the GP on the chosen points with the hyperparameters of step 1.

:func:`subset_accuracy` measures what the subset loses against the dense GP on held-out
transitions (mean-prediction RMSE per output and the mean log predictive density), so the choice
is checked by numbers, not asserted.
"""

from __future__ import annotations

import numpy as np

from drift.gp.regression import GPModel, fit


def _normalized_kernel_column(X: np.ndarray, i: int, log_hyp: np.ndarray) -> np.ndarray:
    """``sum_a k_a(X, X[i]) / sf_a^2`` (n,)."""
    D = X.shape[1]
    col = np.zeros(len(X))
    for a in range(log_hyp.shape[1]):
        ell = np.exp(log_hyp[:D, a])
        d = (X - X[i]) / ell
        col += np.exp(-0.5 * np.sum(d * d, axis=1))
    return col


def greedy_variance_subset(X: np.ndarray, log_hyp: np.ndarray, n_max: int) -> np.ndarray:
    """Indices of ``n_max`` rows of ``X (n, D)`` chosen by pivoted Cholesky (step 2 above).

    ``log_hyp (D+2, E)`` in the reference layout. Returns sorted indices; all rows when
    ``n <= n_max``. Ties (e.g. duplicated rows) are broken by the lowest index.
    """
    X = np.asarray(X, dtype=float)
    log_hyp = np.asarray(log_hyp, dtype=float)
    n, D = X.shape
    if log_hyp.shape[0] != D + 2:
        raise ValueError(f"log_hyp must have D + 2 = {D + 2} rows, got {log_hyp.shape}")
    if not (isinstance(n_max, (int, np.integer)) and n_max >= 1):
        raise ValueError(f"n_max must be a positive integer, got {n_max!r}")
    if n <= n_max:
        return np.arange(n)
    E = log_hyp.shape[1]
    noise = float(np.sum(np.exp(2 * (log_hyp[D + 1] - log_hyp[D]))))
    residual = np.full(n, float(E) + noise)      # diagonal of K + noise I, per point
    G = np.zeros((n_max, n))                       # rows of the partial Cholesky factor
    chosen = np.empty(n_max, dtype=int)
    for j in range(n_max):
        i = int(np.argmax(residual))
        chosen[j] = i
        col = _normalized_kernel_column(X, i, log_hyp)
        col[i] += noise
        g = (col - G[:j].T @ G[:j, i]) / np.sqrt(residual[i])
        G[j] = g
        residual = residual - g * g
        residual[chosen[:j + 1]] = -np.inf
    return np.sort(chosen)


def fit_subset(X: np.ndarray, Y: np.ndarray, *, rng: np.random.Generator, n_max: int = 300,
               prior_mean=None, restarts: int = 2, init_log_hyp: np.ndarray | None = None,
               curb_snr: float = 1000.0, curb_ls: float = 100.0) -> GPModel:
    """GP on at most ``n_max`` training points (steps 1-3 above); the dense fit when ``n <= n_max``.
    ``curb_snr``, ``curb_ls``: the evidence's hyperparameter curb (:func:`drift.gp.fit`)."""
    curb = {"curb_snr": curb_snr, "curb_ls": curb_ls}
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    n = len(X)
    if n <= n_max:
        return fit(X, Y, rng=rng, prior_mean=prior_mean, restarts=restarts,
                   init_log_hyp=init_log_hyp, **curb)
    probe = np.sort(rng.choice(n, size=n_max, replace=False))
    hyp = fit(X[probe], Y[probe], rng=rng, prior_mean=prior_mean, restarts=restarts,
              init_log_hyp=init_log_hyp, **curb).log_hyp
    idx = greedy_variance_subset(X, hyp, n_max)
    return GPModel(X[idx], Y[idx], np.array(hyp), prior_mean)


def subset_accuracy(dense: GPModel, subset: GPModel, X_test: np.ndarray, Y_test: np.ndarray) -> dict:
    """Held-out accuracy of ``subset`` against ``dense``: per-output mean-prediction RMSE of each
    and the mean log predictive density (Gaussian, with the noise) of each."""
    out = {}
    for label, model in (("dense", dense), ("subset", subset)):
        M, V = model.predict(X_test)
        var = V + model.noise_var[None, :]
        out[f"rmse_{label}"] = np.sqrt(np.mean((M - Y_test) ** 2, axis=0))
        out[f"mlpd_{label}"] = float(np.mean(-0.5 * np.log(2 * np.pi * var)
                                             - 0.5 * (Y_test - M) ** 2 / var))
    return out
