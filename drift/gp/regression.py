"""Gaussian-process regression with the SE-ARD kernel, trained by evidence maximization.

This is the dynamics model of PILCO (paper §II): ``E`` independent Gaussian processes,
one per output dimension, on shared training inputs. For the car the inputs are
state-action pairs and the targets are state differences.

Paper §II, for one output with prior mean function ``m`` and data ``{X, y}``::

    mu_*    = m(x_*) + k(x_*, X) beta,           beta = (K + sn^2 I)^-1 (y - m(X))
    Sigma_* = k(x_*, x_*) - k(x_*, X) (K + sn^2 I)^-1 k(X, x_*)
    k(x, x') = sf^2 exp(-1/2 (x - x')^T Lambda^-1 (x - x'))

The hyperparameters are found by minimizing the negative log marginal likelihood
(evidence), with the soft "curb" penalty of PILCO's ``hypCurb.m`` that keeps length
scales near the input spread and the signal-to-noise ratio bounded.

Notation (``SYSTEM.md`` §7 and the reference layout of ``../shared/reference/pilco-matlab``):

==========================  ====================  ===============================
paper / PILCO               code                  shape
==========================  ====================  ===============================
training inputs ``X``       ``X``                 ``(n, D)``
training targets ``y``      ``Y``                 ``(n, E)``
log hyperparameters         ``log_hyp``           ``(D+2, E)``: rows ``0..D-1`` log
                                                  length scales, ``D`` log sf,
                                                  ``D+1`` log sn
length scales (sqrt Lambda) ``lengthscales``      ``(D, E)``
alpha^2 = sf^2              ``signal_var``        ``(E,)``
sigma_n^2 = sn^2            ``noise_var``         ``(E,)``
``K`` = k(X, X)             ``K``                 ``(n, n)`` per output
chol(K + sn^2 I)            ``L``                 ``(E, n, n)`` lower triangular
(K + sn^2 I)^-1             ``iK``                ``(E, n, n)``
beta                        ``beta``              ``(n, E)``
==========================  ====================  ===============================

Units: the hyperparameters carry the units of the data: a length scale has the unit
of its input column, sf and sn the unit of their target column.

Numerical safeguards (documented jitter retry): when the Cholesky factorization of
``K + sn^2 I`` fails, it is retried with ``jitter * I`` added, ``jitter`` =
``1e-10, 1e-8, 1e-6`` times ``sf^2`` in turn; the jitter used is kept in
``GPModel.jitter``. When all fail, :class:`GPFitError` names the output and the
condition number.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.spatial.distance import cdist

logger = logging.getLogger(__name__)

#: Relative diagonal jitters (times sf^2) tried in turn when a Cholesky fails.
JITTER_FACTORS: tuple[float, ...] = (1e-10, 1e-8, 1e-6)

#: Floor for the sample standard deviations that set the initial hyperparameters and
#: the curb centre (a constant column has std 0, whose log is -inf). In data units.
STD_FLOOR: float = 1e-6

#: Standard deviation, in log units, of the perturbation of the initial point for
#: every start after the first in :func:`fit`.
RESTART_LOG_STD: float = 1.0

#: Objective returned to the optimizer at a trial point where the evidence cannot be
#: evaluated (failed Cholesky, overflow): large and finite, so L-BFGS-B backs off.
FAILED_OBJECTIVE: float = 1e20


class GPFitError(RuntimeError):
    """A GP cannot be factorized or trained (names the output index)."""


class MeanFunction(Protocol):
    """A prior mean function: ``predict_mean(X (m, D)) -> (m, E)``."""

    def predict_mean(self, Xs: np.ndarray) -> np.ndarray: ...


# ----------------------------------------------------------------------------- validation


def _as_real_array(name: str, value: object, ndim: int) -> np.ndarray:
    """``value`` as a float64 array of ``ndim`` dimensions, every entry finite.

    Raises ``TypeError`` for a non-numeric dtype and ``ValueError`` naming ``name``,
    the wrong shape, or the first non-finite entry ("Y contains NaN at row 17, column 2").
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.ndim != ndim:
        want = {1: "1-D", 2: "2-D"}[ndim]
        raise ValueError(f"{name} must be {want}, got shape {arr.shape}")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        what = "NaN" if np.isnan(arr[idx]) else "inf"
        where = f"index {idx[0]}" if ndim == 1 else f"row {idx[0]}, column {idx[1]}"
        raise ValueError(f"{name} contains {what} at {where}")
    return arr


def _check_inputs(X: object, y: object, log_hyp_col: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate the single-output triple ``X (n, D)``, ``y (n,)``, ``log_hyp_col (D+2,)``."""
    X = _as_real_array("X", X, 2)
    y = _as_real_array("y", y, 1)
    lh = _as_real_array("log_hyp_col", log_hyp_col, 1)
    n, D = X.shape
    if n == 0:
        raise ValueError("X has no rows")
    if y.shape[0] != n:
        raise ValueError(f"y has {y.shape[0]} entries but X has {n} rows")
    if lh.shape[0] != D + 2:
        raise ValueError(f"log_hyp_col must have D+2 = {D + 2} entries for D = {D}, got {lh.shape[0]}")
    return X, y, lh


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


# ----------------------------------------------------------------------------- kernel


def se_kernel(X1: np.ndarray, X2: np.ndarray, log_hyp_col: np.ndarray) -> np.ndarray:
    """Squared-exponential ARD kernel matrix (paper §II), as covSEard.m.

    For one pair of points::

        k(x, x') = sf^2 exp(-1/2 sum_d ((x_d - x'_d) / l_d)^2)

    Args:
        X1: ``(n1, D)`` inputs.
        X2: ``(n2, D)`` inputs.
        log_hyp_col: ``(D+2,)`` ``[log l_1..log l_D, log sf, log sn]``; ``log sn`` is not used.

    Returns:
        ``(n1, n2)`` kernel matrix, in squared target units.
    """
    X1 = _as_real_array("X1", X1, 2)
    X2 = _as_real_array("X2", X2, 2)
    lh = _as_real_array("log_hyp_col", log_hyp_col, 1)
    D = X1.shape[1]
    if X2.shape[1] != D:
        raise ValueError(f"X1 has {D} columns but X2 has {X2.shape[1]}")
    if lh.shape[0] != D + 2:
        raise ValueError(f"log_hyp_col must have D+2 = {D + 2} entries for D = {D}, got {lh.shape[0]}")
    return _se_kernel(X1, X2, lh)


def _se_kernel(X1: np.ndarray, X2: np.ndarray, lh: np.ndarray) -> np.ndarray:
    """:func:`se_kernel` without validation."""
    D = X1.shape[1]
    ell = np.exp(lh[:D])
    sq = cdist(X1 / ell, X2 / ell, "sqeuclidean")
    return np.exp(2.0 * lh[D]) * np.exp(-0.5 * sq)


def _cholesky_with_jitter(K: np.ndarray, signal_var: float, output: int) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of ``K`` (documented jitter retry).

    Tries ``K``, then ``K + j sf^2 I`` for ``j`` in :data:`JITTER_FACTORS`.

    Returns:
        ``(L, jitter)``: ``L L^T = K + jitter I``; ``jitter`` is 0 when none was needed.

    Raises:
        GPFitError: naming ``output`` and the condition number of ``K``.
    """
    if not np.all(np.isfinite(K)):
        raise GPFitError(
            f"output {output}: K + sn^2 I is not finite (signal variance {signal_var:.3g}); "
            "the hyperparameters overflow")
    eye = np.eye(K.shape[0])
    for jitter in (0.0, *(j * signal_var for j in JITTER_FACTORS)):
        try:
            L = np.linalg.cholesky(K + jitter * eye if jitter else K)
        except np.linalg.LinAlgError:
            continue
        if np.all(np.isfinite(L)):
            if jitter:
                logger.debug("output %d: Cholesky needed jitter %.3g", output, jitter)
            return L, jitter
    raise GPFitError(
        f"output {output}: Cholesky of K + sn^2 I failed even with jitter "
        f"{JITTER_FACTORS[-1]:g} sf^2 (condition number {np.linalg.cond(K):.3g})")


def _cholesky_inverse(L: np.ndarray) -> np.ndarray:
    """``(L L^T)^-1`` from its lower Cholesky factor ``L (n, n)``, explicit and symmetric.

    LAPACK ``dpotri`` fills one triangle; the other is mirrored from it. (Several times
    faster than ``cho_solve`` against the identity.)
    """
    inv, info = scipy.linalg.lapack.dpotri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"dpotri failed with info = {info}")
    return np.tril(inv) + np.tril(inv, -1).T


# ----------------------------------------------------------------------------- evidence


def _nlml_and_grad(lh: np.ndarray, X: np.ndarray, y: np.ndarray, output: int = 0) -> tuple[float, np.ndarray]:
    """Negative log marginal likelihood and its gradient, without validation.

    Steps:
        1. ``K = k(X, X) + sn^2 I``, factor ``L`` (documented jitter retry; a jitter, when
           one is needed, is treated as a constant in the gradient).
        2. ``alpha = K^-1 y``; ``nlml = 1/2 y^T alpha + sum log diag L + n/2 log 2 pi``.
        3. ``W = alpha alpha^T - K^-1``; ``d nlml / d theta = -1/2 tr(W dK/dtheta)`` with
           ``dK/dlog l_d = k .* (x_d - x'_d)^2 / l_d^2``, ``dK/dlog sf = 2 k``,
           ``dK/dlog sn = 2 sn^2 I``.
    """
    n, D = X.shape
    ell = np.exp(lh[:D])
    noise_var = np.exp(2.0 * lh[D + 1])
    # 1. factor
    Kf = _se_kernel(X, X, lh)
    L, _ = _cholesky_with_jitter(Kf + noise_var * np.eye(n), float(np.exp(2.0 * lh[D])), output)
    # 2. value
    alpha = scipy.linalg.cho_solve((L, True), y)
    nlml = 0.5 * y @ alpha + np.sum(np.log(np.diag(L))) + 0.5 * n * np.log(2.0 * np.pi)
    # 3. gradient
    iK = _cholesky_inverse(L)
    W = np.outer(alpha, alpha) - iK
    M = W * Kf
    grad = np.empty(D + 2)
    Z = X / ell
    for d in range(D):
        grad[d] = -0.5 * np.sum(M * (Z[:, d, None] - Z[None, :, d]) ** 2)
    grad[D] = -np.sum(M)
    grad[D + 1] = -noise_var * np.trace(W)
    return float(nlml), grad


def nlml_and_grad(log_hyp_col: np.ndarray, X: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Negative log marginal likelihood of one zero-mean SE-ARD GP and its gradient, as gpr.m.

    ``nlml = 1/2 y^T (K + sn^2 I)^-1 y + 1/2 log det(K + sn^2 I) + n/2 log(2 pi)``,
    gradient ``-1/2 tr((alpha alpha^T - (K + sn^2 I)^-1) dK/dtheta)``, ``alpha = (K + sn^2 I)^-1 y``.

    Args:
        log_hyp_col: ``(D+2,)`` ``[log l_1..log l_D, log sf, log sn]``.
        X: ``(n, D)`` training inputs.
        y: ``(n,)`` training targets (subtract any prior mean first).

    Returns:
        ``(nlml, grad)``: a float (nats) and the ``(D+2,)`` gradient wrt ``log_hyp_col``.

    Raises:
        ValueError: bad shapes or non-finite values.
        GPFitError: the factorization fails (documented jitter retry exhausted).
    """
    X, y, lh = _check_inputs(X, y, log_hyp_col)
    return _nlml_and_grad(lh, X, y)


def _check_curb(D: int, curb_std: object, curb_ls: float, curb_snr: float, p: int) -> np.ndarray:
    """Validate the hypCurb parameters; returns ``curb_std`` as a ``(D,)`` array."""
    std = _as_real_array("curb_std", np.atleast_1d(curb_std), 1)
    if std.shape[0] not in (1, D):
        raise ValueError(f"curb_std must be a scalar or have D = {D} entries, got {std.shape[0]}")
    if np.any(std <= 0.0):
        raise ValueError(f"curb_std must be positive, got {std}")
    for name, value in (("curb_ls", curb_ls), ("curb_snr", curb_snr)):
        if not (np.isfinite(value) and value > 1.0):
            raise ValueError(f"{name} must be a finite number > 1 (its log divides the penalty), got {value}")
    if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 2 or p % 2:
        raise ValueError(f"p must be an even integer >= 2 (an odd power is no penalty), got {p!r}")
    return np.broadcast_to(std, (D,)).copy()


def _curb_penalty(lh: np.ndarray, log_std: np.ndarray, log_ls: float, log_snr: float,
                  p: int) -> tuple[float, np.ndarray]:
    """The hypCurb.m penalty and its gradient (see :func:`hypcurb_and_grad`)."""
    D = log_std.shape[0]
    u = (lh[:D] - log_std) / log_ls
    v = (lh[D] - lh[D + 1]) / log_snr
    value = np.sum(u**p) + v**p
    grad = np.empty(D + 2)
    grad[:D] = p * u ** (p - 1) / log_ls
    grad[D] = p * v ** (p - 1) / log_snr
    grad[D + 1] = -grad[D]
    return float(value), grad


def hypcurb_and_grad(log_hyp_col: np.ndarray, X: np.ndarray, y: np.ndarray, *,
                     curb_std: float | np.ndarray, curb_ls: float = 100.0, curb_snr: float = 500.0,
                     p: int = 30) -> tuple[float, np.ndarray]:
    """Penalized negative log marginal likelihood and its gradient, as hypCurb.m.

    ``f = nlml + sum_d ((log l_d - log std_d) / log ls)^p + ((log sf - log sn) / log snr)^p``

    The first penalty keeps each length scale within about a factor ``ls`` of the input
    spread ``std_d``, the second keeps the signal-to-noise ratio ``sf/sn`` below about
    ``snr``. The defaults are hypCurb.m's; train.m uses ``curb_snr = 1000``, ``curb_ls = 100``
    and ``curb_std`` = sample std of the inputs.

    Args:
        log_hyp_col: ``(D+2,)`` ``[log l_1..log l_D, log sf, log sn]``.
        X: ``(n, D)`` training inputs.
        y: ``(n,)`` training targets.
        curb_std: scalar or ``(D,)`` positive input spreads (units of the input columns).
        curb_ls: allowed length-scale ratio (> 1).
        curb_snr: allowed signal-to-noise ratio (> 1).
        p: even penalty power.

    Returns:
        ``(f, grad)``: a float and the ``(D+2,)`` gradient wrt ``log_hyp_col``.
    """
    X, y, lh = _check_inputs(X, y, log_hyp_col)
    std = _check_curb(X.shape[1], curb_std, curb_ls, curb_snr, p)
    nlml, grad = _nlml_and_grad(lh, X, y)
    pen, pen_grad = _curb_penalty(lh, np.log(std), float(np.log(curb_ls)), float(np.log(curb_snr)), p)
    return nlml + pen, grad + pen_grad


# ----------------------------------------------------------------------------- model


def _evaluate_prior(prior_mean: MeanFunction | None, Xs: np.ndarray, E: int) -> np.ndarray:
    """``prior_mean.predict_mean(Xs)`` checked to be a finite ``(m, E)`` array; zeros for None."""
    m = Xs.shape[0]
    if prior_mean is None:
        return np.zeros((m, E))
    out = np.asarray(prior_mean.predict_mean(Xs))
    if out.shape != (m, E):
        raise ValueError(f"prior_mean.predict_mean returned shape {out.shape}, expected ({m}, {E})")
    return _as_real_array("prior_mean.predict_mean(X)", out, 2)


@dataclass(frozen=True, eq=False)
class GPModel:
    """``E`` independent SE-ARD GPs on shared inputs, one per output, as PILCO's dynmodel.

    Immutable: :meth:`with_data` returns a new model. The posterior quantities are
    computed once, at construction (documented jitter retry on the Cholesky).

    Attributes:
        X: ``(n, D)`` training inputs.
        Y: ``(n, E)`` raw training targets (the prior mean is not subtracted).
        log_hyp: ``(D+2, E)`` log hyperparameters, reference layout (rows ``0..D-1``
            log length scales, ``D`` log sf, ``D+1`` log sn).
        prior_mean: ``None`` (zero mean) or an object with ``predict_mean(X (m, D)) ->
            (m, E)``, e.g. another :class:`GPModel` (forward transfer: the real-world GP's
            prior mean is the simulator GP's posterior mean).
        lengthscales: ``(D, E)`` ``l`` (not squared; Lambda = diag(l^2)).
        signal_var: ``(E,)`` ``sf^2``.
        noise_var: ``(E,)`` ``sn^2``.
        L: ``(E, n, n)`` lower Cholesky factor of ``K_a + sn_a^2 I (+ jitter_a I)``.
        iK: ``(E, n, n)`` its inverse, explicit and symmetric.
        beta: ``(n, E)`` ``(K_a + sn_a^2 I)^-1 (Y[:, a] - m(X)[:, a])``.
        jitter: ``(E,)`` diagonal jitter added to output ``a`` (0 where none was needed).
    """

    X: np.ndarray
    Y: np.ndarray
    log_hyp: np.ndarray
    prior_mean: MeanFunction | None = None
    lengthscales: np.ndarray = field(init=False, repr=False)
    signal_var: np.ndarray = field(init=False, repr=False)
    noise_var: np.ndarray = field(init=False, repr=False)
    L: np.ndarray = field(init=False, repr=False)
    iK: np.ndarray = field(init=False, repr=False)
    beta: np.ndarray = field(init=False, repr=False)
    jitter: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        X = _as_real_array("X", self.X, 2)
        Y = _as_real_array("Y", self.Y, 2)
        log_hyp = _as_real_array("log_hyp", self.log_hyp, 2)
        n, D = X.shape
        E = Y.shape[1]
        if n == 0:
            raise ValueError("X has no rows")
        if Y.shape[0] != n:
            raise ValueError(f"Y has {Y.shape[0]} rows but X has {n}")
        if log_hyp.shape != (D + 2, E):
            raise ValueError(f"log_hyp must have shape (D+2, E) = ({D + 2}, {E}), got {log_hyp.shape}")
        if self.prior_mean is not None and not callable(getattr(self.prior_mean, "predict_mean", None)):
            raise TypeError(f"prior_mean must be None or have a predict_mean method, got "
                            f"{type(self.prior_mean).__name__}")
        set_ = object.__setattr__
        set_(self, "X", _readonly(X))
        set_(self, "Y", _readonly(Y))
        set_(self, "log_hyp", _readonly(log_hyp))

        residual = Y - self._prior_at(X)
        L = np.empty((E, n, n))
        iK = np.empty((E, n, n))
        beta = np.empty((n, E))
        jitter = np.zeros(E)
        eye = np.eye(n)
        for a in range(E):
            lh = log_hyp[:, a]
            with np.errstate(over="ignore"):  # an overflowing sf or sn is reported by GPFitError
                K = _se_kernel(X, X, lh) + np.exp(2.0 * lh[D + 1]) * eye
                signal_var = float(np.exp(2.0 * lh[D]))
            L[a], jitter[a] = _cholesky_with_jitter(K, signal_var, a)
            if jitter[a]:
                logger.warning("output %d: K + sn^2 I needed diagonal jitter %.3g", a, jitter[a])
            iK[a] = _cholesky_inverse(L[a])
            beta[:, a] = scipy.linalg.cho_solve((L[a], True), residual[:, a])
        set_(self, "lengthscales", _readonly(np.exp(log_hyp[:D])))
        set_(self, "signal_var", _readonly(np.exp(2.0 * log_hyp[D])))
        set_(self, "noise_var", _readonly(np.exp(2.0 * log_hyp[D + 1])))
        set_(self, "L", _readonly(L))
        set_(self, "iK", _readonly(iK))
        set_(self, "beta", _readonly(beta))
        set_(self, "jitter", _readonly(jitter))

    def __repr__(self) -> str:
        n, D = self.X.shape
        prior = "zero" if self.prior_mean is None else type(self.prior_mean).__name__
        return f"GPModel(n={n}, D={D}, E={self.Y.shape[1]}, prior_mean={prior})"

    @property
    def n(self) -> int:
        """Number of training points."""
        return self.X.shape[0]

    @property
    def D(self) -> int:
        """Input dimension."""
        return self.X.shape[1]

    @property
    def E(self) -> int:
        """Number of outputs."""
        return self.Y.shape[1]

    def _prior_at(self, Xs: np.ndarray) -> np.ndarray:
        """Prior mean ``(m, E)`` at validated ``Xs (m, D)``; zeros without a prior mean."""
        return _evaluate_prior(self.prior_mean, Xs, self.Y.shape[1])

    def _check_test_inputs(self, Xs: object) -> np.ndarray:
        Xs = _as_real_array("Xs", Xs, 2)
        if Xs.shape[1] != self.D:
            raise ValueError(f"Xs must have D = {self.D} columns, got {Xs.shape[1]} (shape {Xs.shape})")
        return Xs

    def _cross_kernel(self, Xs: np.ndarray, a: int) -> np.ndarray:
        return _se_kernel(Xs, self.X, self.log_hyp[:, a])

    def predict_mean(self, Xs: np.ndarray) -> np.ndarray:
        """Posterior mean ``mu_* = m(x_*) + k(x_*, X) beta`` (paper §II).

        Args:
            Xs: ``(m, D)`` test inputs.

        Returns:
            ``(m, E)`` posterior means, in target units.
        """
        Xs = self._check_test_inputs(Xs)
        mean = self._prior_at(Xs)
        for a in range(self.E):
            mean[:, a] += self._cross_kernel(Xs, a) @ self.beta[:, a]
        return mean

    def predict(self, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and latent variance at deterministic inputs (paper §II).

        ``mu_* = m(x_*) + k_*^T beta``; ``Sigma_* = sf^2 - k_*^T (K + sn^2 I)^-1 k_*``
        computed as ``sf^2 - |L^-1 k_*|^2``, clipped at 0 against round-off. The noise
        ``sn^2`` is not included (as gp0.m with zero input variance).

        Args:
            Xs: ``(m, D)`` test inputs.

        Returns:
            ``(mean, var)``, both ``(m, E)``, in target units and squared target units.
        """
        Xs = self._check_test_inputs(Xs)
        mean = self._prior_at(Xs)
        var = np.empty_like(mean)
        for a in range(self.E):
            Ks = self._cross_kernel(Xs, a)
            mean[:, a] += Ks @ self.beta[:, a]
            V = scipy.linalg.solve_triangular(self.L[a], Ks.T, lower=True)
            var[:, a] = self.signal_var[a] - np.sum(V**2, axis=0)
        return mean, np.maximum(var, 0.0)

    def with_data(self, X: np.ndarray, Y: np.ndarray) -> GPModel:
        """A new model with the same hyperparameters and prior mean on data ``X (n', D)``, ``Y (n', E)``."""
        return GPModel(X, Y, self.log_hyp, self.prior_mean)

    def nlml(self) -> np.ndarray:
        """Negative log marginal likelihood per output, ``(E,)`` nats (as gpr.m, on ``Y - m(X)``).

        ``1/2 r_a^T beta_a + sum log diag L_a + n/2 log 2 pi``, ``r_a = Y[:, a] - m(X)[:, a]``.
        """
        residual = self.Y - self._prior_at(self.X)
        logdet_half = np.sum(np.log(np.diagonal(self.L, axis1=1, axis2=2)), axis=1)
        return (0.5 * np.sum(residual * self.beta, axis=0) + logdet_half
                + 0.5 * self.n * np.log(2.0 * np.pi))


# ----------------------------------------------------------------------------- training


def _floored_std(values: np.ndarray) -> np.ndarray:
    """Sample standard deviation per column (``n - 1`` normalization, as MATLAB std),
    floored at :data:`STD_FLOOR` so that a constant column gives a finite log."""
    return np.maximum(np.std(values, axis=0, ddof=1), STD_FLOOR)


def _minimize_one(X: np.ndarray, r: np.ndarray, lh0: np.ndarray, *, output: int, log_std: np.ndarray,
                  log_ls: float, log_snr: float, free: np.ndarray, restarts: int, max_iter: int,
                  rng: np.random.Generator) -> np.ndarray:
    """Minimize the curbed evidence of one output over the ``free`` entries of ``lh0``.

    Start 0 is ``lh0`` itself, every further start adds ``N(0, RESTART_LOG_STD^2)`` to the
    free entries. The best point evaluated over all starts is returned.
    """
    best = {"f": np.inf, "lh": None}

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        lh = lh0.copy()
        lh[free] = theta
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                f, g = _nlml_and_grad(lh, X, r, output)
                pen, pen_g = _curb_penalty(lh, log_std, log_ls, log_snr, 30)
                f, g = f + pen, g + pen_g
        except GPFitError:
            return FAILED_OBJECTIVE, np.zeros(theta.shape)
        if not (np.isfinite(f) and np.all(np.isfinite(g))):
            return FAILED_OBJECTIVE, np.zeros(theta.shape)
        if f < best["f"]:
            best["f"], best["lh"] = f, lh
        return f, g[free]

    for start in range(restarts):
        theta0 = lh0[free].copy()
        if start:
            theta0 += rng.normal(0.0, RESTART_LOG_STD, size=theta0.shape)
        res = scipy.optimize.minimize(objective, theta0, jac=True, method="L-BFGS-B",
                                      options={"maxiter": max_iter})
        logger.info("output %d start %d: f = %.6g after %d iterations (%s)",
                    output, start, res.fun, res.nit, res.message)
    if best["lh"] is None:
        raise GPFitError(f"output {output}: the evidence could not be evaluated at any point "
                         f"of {restarts} optimizer starts (every Cholesky failed or overflowed)")
    return best["lh"]


def fit(X: np.ndarray, Y: np.ndarray, *, rng: np.random.Generator, prior_mean: MeanFunction | None = None,
        init_log_hyp: np.ndarray | None = None, restarts: int = 3, curb_snr: float = 1000.0,
        curb_ls: float = 100.0, max_iter: int = 500, fixed_noise_std: float | None = None) -> GPModel:
    """Train ``E`` independent SE-ARD GPs by evidence maximization (paper §II), as train.m/trainGP.

    Steps, for each output ``a``:
        1. Residual targets ``r = Y[:, a] - prior_mean.predict_mean(X)[:, a]`` (zero prior mean
           when ``prior_mean`` is None).
        2. Initial point as trainGP: ``log l = log std(X)``, ``log sf = log std(r)``,
           ``log sn = log(std(r) / 10)`` (sample stds, floored at :data:`STD_FLOOR`), or
           ``init_log_hyp[:, a]``; ``log sn = log fixed_noise_std`` when that is given.
        3. Minimize :func:`hypcurb_and_grad` with ``curb_std = std(X)`` (floored), ``curb_ls``,
           ``curb_snr``, ``p = 30`` by L-BFGS-B, ``restarts`` starts (the first from the
           initial point, the others perturbed with ``rng``); keep the best.

    A trial point where the evidence cannot be evaluated (failed Cholesky, overflow) gets
    the objective :data:`FAILED_OBJECTIVE`, so the line search backs off.

    An output whose residual targets are all exactly zero has no evidence for any signal,
    and its evidence grows without bound as sf and sn shrink together; it is not optimized.
    It keeps its initial point (sf = :data:`STD_FLOOR`, unless ``init_log_hyp`` says otherwise)
    and predicts the prior mean.

    Args:
        X: ``(n, D)`` training inputs, ``n >= 2``.
        Y: ``(n, E)`` raw training targets (for dynamics: state differences).
        rng: generator for the restart perturbations.
        prior_mean: ``None`` or an object with ``predict_mean(X) -> (n, E)``; stored in the model.
        init_log_hyp: optional ``(D+2, E)`` initial point replacing step 2.
        restarts: number of optimizer starts per output, ``>= 1``.
        curb_snr, curb_ls: hypCurb parameters (train.m values as defaults).
        max_iter: L-BFGS-B iteration limit per start.
        fixed_noise_std: optional positive noise std (target units) pinning sn for every output.

    Returns:
        The trained :class:`GPModel`.

    Raises:
        ValueError: bad shapes, non-finite values or bad options.
        GPFitError: an output whose evidence could not be evaluated at any trial point, or
            whose final model cannot be factorized.
    """
    X = _as_real_array("X", X, 2)
    Y = _as_real_array("Y", Y, 2)
    n, D = X.shape
    E = Y.shape[1]
    if Y.shape[0] != n:
        raise ValueError(f"Y has {Y.shape[0]} rows but X has {n}")
    if n < 2:
        raise ValueError(f"fit needs at least 2 training points, got {n}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be an integer >= 1, got {restarts!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if fixed_noise_std is not None and not (np.isfinite(fixed_noise_std) and fixed_noise_std > 0.0):
        raise ValueError(f"fixed_noise_std must be a positive finite number, got {fixed_noise_std}")
    x_std = _floored_std(X)
    _check_curb(D, x_std, curb_ls, curb_snr, 30)

    # 1. residual targets
    if prior_mean is not None and not callable(getattr(prior_mean, "predict_mean", None)):
        raise TypeError(f"prior_mean must be None or have a predict_mean method, got {type(prior_mean).__name__}")
    residual = Y - _evaluate_prior(prior_mean, X, E)

    # 2. initial point
    if init_log_hyp is None:
        r_std = _floored_std(residual)
        lh_init = np.vstack([np.repeat(np.log(x_std)[:, None], E, axis=1),
                             np.log(r_std)[None, :], np.log(r_std / 10.0)[None, :]])
    else:
        lh_init = _as_real_array("init_log_hyp", init_log_hyp, 2)
        if lh_init.shape != (D + 2, E):
            raise ValueError(f"init_log_hyp must have shape (D+2, E) = ({D + 2}, {E}), got {lh_init.shape}")
        lh_init = lh_init.copy()
    free = np.arange(D + 2)
    if fixed_noise_std is not None:
        lh_init[D + 1] = np.log(fixed_noise_std)
        free = np.arange(D + 1)

    # 3. optimize each output
    log_hyp = lh_init.copy()
    for a in range(E):
        if not np.any(residual[:, a]):
            logger.warning("output %d: residual targets are all zero; hyperparameters not optimized", a)
            continue
        log_hyp[:, a] = _minimize_one(X, residual[:, a], lh_init[:, a], output=a, log_std=np.log(x_std),
                                      log_ls=float(np.log(curb_ls)), log_snr=float(np.log(curb_snr)),
                                      free=free, restarts=int(restarts), max_iter=int(max_iter), rng=rng)
    return GPModel(X, Y, log_hyp, prior_mean)


# ----------------------------------------------------------------------------- benchmark


def bench_case_training():
    """Benchmark case: :func:`fit` on the bench-car dynamics data (n = 200, D = 5, E = 4, 3 restarts).

    The data are ``cases[0].inputs.dyn_X`` and ``dyn_Y`` of ``reference/bench/bench_car.json``;
    ``setup`` reads them, ``run`` trains with ``default_rng(0)`` and returns the model.
    """
    from drift.benchcase import Case
    from drift.paths import reference_dir

    def setup() -> tuple[np.ndarray, np.ndarray]:
        path = reference_dir() / "bench" / "bench_car.json"
        inputs = json.loads(path.read_text())["cases"][0]["inputs"]
        return np.asarray(inputs["dyn_X"], dtype=np.float64), np.asarray(inputs["dyn_Y"], dtype=np.float64)

    def run(data: tuple[np.ndarray, np.ndarray]) -> GPModel:
        X, Y = data
        return fit(X, Y, rng=np.random.default_rng(0), restarts=3)

    return Case(name="GP training n=200 D=5 E=4", setup=setup, run=run)
