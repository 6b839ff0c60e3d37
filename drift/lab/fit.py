"""Fit a vehicle model's parameters to logs by multiple shooting over k-step windows.

Problem (the same windows and weights for every hypothesis, so fits compare):

1. **Windows.** Every training episode is cut into windows of ``k_fit``
   control steps, one starting every ``stride`` rows (default ``k_fit``: each
   row is a target once), from row ``burn_in`` on; each window starts from the
   measured state (internal states as in :mod:`drift.lab.predict`) and is
   predicted ``k_fit`` steps ahead. The issue's measured lesson: fit over a
   horizon at least as long as the one you score on.
2. **Residuals** ``r = (x_hat - y) / s`` for each window, step and state, with
   ``s`` the per-state scale: the standard deviation of that state over the
   training data (m/s, m/s, rad/s, rad/s). Cost ``0.5 sum r^2``.
3. **Parameters** in a well-scaled form: ``z = log(theta)`` for a parameter
   whose lower bound is positive, else ``z = theta / c`` with ``c`` its
   magnitude scale; bounds from :class:`~drift.vehicle.Param` (overridable).
4. **Solver**: scipy ``least_squares`` (trust-region reflective, bounded) with
   a forward-difference Jacobian in ``z`` (all perturbed parameter vectors are
   one vectorized rollout). Multi-start: the model's own values plus
   ``n_starts - 1`` random starts (log-uniform within a factor
   ``start_spread`` of the values, clipped to the bounds) are screened by cost
   in one rollout; the best ``n_refine`` are refined; the lowest cost wins.
5. **Intervals**: 95 % intervals from the cluster-robust (sandwich)
   Gauss-Newton covariance in ``z``, windows as clusters (residuals within a
   window are correlated through the shared start).
6. **Health**: ``"ok"``; ``"at_bound"`` (a parameter ends within 1e-3 of a
   bound, in ``z``); ``"failed"`` when the solver did not converge, the fitted
   cost is above the start model's (an optimizer failure, not evidence), the
   fitted values are rejected by the model, or windows diverged.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from drift.lab.predict import (BURN_IN, DT, STATES, Episodes, episodes_of, rollout_windows,
                               stable_substeps, window_starts)
from drift.vehicle import Effect, Model
from drift.vehicle.simulate import check_inner_step

#: base parameters re-fitted with every hypothesis by default: peak lateral friction of each
#: axle (tire_d_front, tire_d_rear, -) and the motor force per unit throttle (motor_force, N).
DEFAULT_BASE = ("tire_d_front", "tire_d_rear", "motor_force")
#: default fitting horizon (control steps, 0.5 s at 20 Hz).
K_FIT = 10
#: 95 % two-sided normal quantile.
Z95 = 1.959963984540054


def as_episodes(data, dt: float = DT) -> Episodes:
    """One :class:`~drift.lab.predict.Episodes` from a tidy DataFrame or a list of them."""
    if isinstance(data, pd.DataFrame):
        return episodes_of(data, dt)
    frames = list(data)
    if not frames:
        raise ValueError("no training data: give a tidy DataFrame or a non-empty list of them")
    parts = [episodes_of(f, dt) for f in frames]
    bounds, start = [], 0
    for p in parts:
        bounds += [(a + start, b + start) for a, b in p.bounds]
        start += p.n
    index = pd.RangeIndex(start)
    # a state counts as measured only when every part measures it
    measured = tuple(all(p.measured[i] for p in parts) for i in range(len(STATES)))
    return Episodes(y=np.vstack([p.y for p in parts]), u=np.vstack([p.u for p in parts]),
                    bounds=tuple(bounds), index=index, measured=measured)


def feasible_start(model: Model, effect: Effect) -> tuple[Model, str]:
    """``model`` with ``effect`` added at its defaults, or, when the defaults are not valid for the
    model's (re-fitted) base values — e.g. a centre-of-mass height too high for a re-fitted peak
    friction — at the first valid point on the way from the defaults to the lower bounds
    (halving the distance, up to 12 times). Returns ``(model, note)``; the note says which start
    was used ("" for the defaults). Raises ``ValueError`` naming the effect when none is valid."""
    try:
        return model.with_effect(effect), ""
    except ValueError as err:
        first = str(err)
    for k in range(1, 13):
        f = 0.5 ** k
        values = {p.name: p.lower + f * (p.default - p.lower) for p in effect.params}
        try:
            m = model.with_effect(effect, **values)
        except ValueError:
            continue
        text = ", ".join(f"{n}={v:.4g}" for n, v in values.items())
        return m, f"started at {text} (defaults invalid for the re-fitted base: {first})"
    raise ValueError(f"candidate {effect.name!r}: no valid start for the re-fitted base "
                     f"parameters ({first})")


@dataclass(frozen=True)
class Transform:
    """Well-scaled coordinates ``z`` of the free parameters (module docstring, step 3)."""

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray
    scale: np.ndarray

    @classmethod
    def build(cls, model: Model, names: Sequence[str],
              bounds: Mapping[str, tuple[float, float]] | None = None) -> Transform:
        specs, values = model.parameter_specs(), model.parameters()
        bounds = dict(bounds or {})
        unknown = sorted(set(names) - set(specs)) + sorted(set(bounds) - set(specs))
        if unknown:
            raise KeyError(f"unknown parameter(s) {unknown} for a model with effects "
                           f"{list(model.effect_names)}; known: {sorted(specs)}")
        lo, hi, log, scale = [], [], [], []
        for n in names:
            a, b = bounds.get(n, (specs[n].lower, specs[n].upper))
            a, b = max(a, specs[n].lower), min(b, specs[n].upper)
            if not (np.isfinite(a) and np.isfinite(b) and a < b):
                raise ValueError(f"parameter {n!r}: empty or invalid bounds [{a}, {b}]")
            lo.append(a)
            hi.append(b)
            log.append(a > 0)
            scale.append(1.0 if a > 0 else max(abs(values[n]), 0.01 * (b - a)))
        return cls(tuple(names), np.array(lo), np.array(hi), np.array(log), np.array(scale))

    def to_z(self, theta: np.ndarray) -> np.ndarray:
        theta = np.clip(theta, self.lower, self.upper)
        return np.where(self.log, np.log(np.maximum(theta, 1e-300)), theta / self.scale)

    def to_theta(self, z: np.ndarray) -> np.ndarray:
        return np.where(self.log, np.exp(z), z * self.scale)

    @property
    def z_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.to_z(self.lower), self.to_z(self.upper)


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`.

    ``model``: the fitted model (a new object); ``start_model``: the model
    fitted from; ``values``/``lower``/``upper``/``std``: fitted values, 95 %
    interval and approximate standard deviation of each free parameter (units
    of the parameter); ``cost`` and ``start_cost``: ``0.5 sum r^2`` at the fit
    and at the start model; ``residual_variance``: ``2 cost / (n - p)``;
    ``n_samples``: scalar residuals; ``n_windows``; ``n_params``; ``health``
    (``"ok"``, ``"at_bound"``, ``"failed"``) with the reasons in ``flags``;
    ``scale``: the per-state residual scales; ``seconds``: wall time;
    ``options``: the estimator's settings (:func:`refit` repeats the fit on
    other logs with them).
    """

    model: Model
    start_model: Model
    values: Mapping[str, float]
    lower: Mapping[str, float]
    upper: Mapping[str, float]
    std: Mapping[str, float]
    cost: float
    start_cost: float
    residual_variance: float
    n_samples: int
    n_windows: int
    n_params: int
    health: str
    flags: tuple[str, ...]
    scale: pd.Series
    k_fit: int
    seconds: float
    nfev: int
    message: str = ""
    covariance_z: np.ndarray = field(default=None, repr=False)
    options: Mapping = field(default_factory=dict, repr=False)

    @property
    def rss(self) -> float:
        """Residual sum of squares ``sum r^2`` (normalized units)."""
        return 2.0 * self.cost

    def bic(self) -> float:
        """Gaussian BIC ``n ln(RSS / n) + p ln n`` on the training residuals."""
        n = self.n_samples
        return n * np.log(self.rss / n) + self.n_params * np.log(n)

    def aicc(self) -> float:
        """Small-sample AIC ``n ln(RSS / n) + 2 p + 2 p (p + 1) / (n - p - 1)``."""
        n, p = self.n_samples, self.n_params
        return n * np.log(self.rss / n) + 2 * p + 2 * p * (p + 1) / max(n - p - 1, 1)

    def table(self) -> pd.DataFrame:
        """One row per fitted parameter: value, 95 % interval, std, start value."""
        start = self.start_model.parameters()
        return pd.DataFrame({"value": self.values, "lower95": self.lower, "upper95": self.upper,
                             "std": self.std, "start": {n: start[n] for n in self.values}})


def state_scale(eps: Episodes) -> pd.Series:
    """Per-state residual scale: the standard deviation of each measured state (floored; 1 for a
    state the data do not measure, which is neither fitted nor scored)."""
    s = np.std(eps.y, axis=0) if all(eps.measured) else \
        np.where(eps.measured, np.nanstd(np.where(eps.measured, eps.y, 0.0), axis=0), 1.0)
    floor = np.array([0.01, 0.01, 0.01, 0.5])       # m/s, m/s, rad/s, rad/s: about sensor noise
    return pd.Series(np.maximum(s, floor), index=list(STATES))


class _Problem:
    """Residuals of one model, parameter list and window set (module docstring, steps 1-2)."""

    def __init__(self, model, eps, names, transform, scale, k_fit, stride, burn_in, substeps):
        self.model, self.eps, self.names, self.tf = model, eps, tuple(names), transform
        self.scale = np.asarray(scale, dtype=float)
        self.k, self.burn_in, self.substeps = k_fit, burn_in, substeps
        self.starts = window_starts(eps, burn_in, k_fit, stride, full=True)
        if len(self.starts) == 0:
            raise ValueError(f"no training window: every episode needs more than burn_in + k_fit "
                             f"= {burn_in + k_fit} rows")
        rows = self.starts[:, None] + 1 + np.arange(k_fit)[None, :]
        self.target = eps.y[rows]                                  # (W, k, 4)
        # an unmeasured state (NaN throughout, module drift.lab.predict) is not a residual
        self.states = None if all(eps.measured) else np.flatnonzero(eps.measured)
        self.nfev = 0
        self.n_diverged = 0

    def residuals(self, Z: np.ndarray) -> np.ndarray:
        """(V, n) residual vectors of V parameter vectors ``Z`` (V, p); NaN -> penalty 10."""
        theta = self.tf.to_theta(Z)
        pred = rollout_windows(self.model, self.eps, self.starts, self.k,
                               theta={n: theta[:, i] for i, n in enumerate(self.names)},
                               burn_in=self.burn_in, substeps=self.substeps)
        r = (pred - self.target[None]) / self.scale
        if self.states is not None:
            r = r[..., self.states]
        bad = ~np.isfinite(r)
        self.n_diverged = int(np.sum(np.any(bad, axis=(2, 3))[0]))
        r[bad] = 10.0
        self.nfev += len(Z)
        return r.reshape(len(Z), -1)

    def fun_jac(self, z, lo, hi):
        """Residuals at ``z`` and the forward-difference Jacobian, in one rollout."""
        p = len(z)
        step = 1e-6 * np.maximum(1.0, np.abs(z))
        sign = np.where(z + step > hi, -1.0, 1.0)
        Z = np.vstack([z] + [z + sign[i] * step[i] * np.eye(p)[i] for i in range(p)])
        R = self.residuals(Z)
        J = ((R[1:] - R[0]) / (sign * step)[:, None]).T
        return R[0], J


def _window_sandwich(J: np.ndarray, r: np.ndarray, n_windows: int) -> np.ndarray:
    """Cluster-robust covariance ``A^-1 (sum_w J_w^T r_w r_w^T J_w) A^-1``, ``A = J^T J``."""
    p = J.shape[1]
    A_inv = np.linalg.pinv(J.T @ J)
    g = (J * r[:, None]).reshape(n_windows, -1, p).sum(axis=1)        # per-window score (W, p)
    return A_inv @ (g.T @ g) @ A_inv


def fit(model: Model, train, params: Iterable[str] | None = None, *, k_fit: int = K_FIT,
        stride: int | None = None, burn_in: int = BURN_IN, substeps: int | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        scale: pd.Series | None = None, n_starts: int = 4, n_refine: int = 1,
        start_spread: float = 1.5, max_nfev: int = 15, rng: np.random.Generator | None = None
        ) -> FitResult:
    """Fit ``params`` of ``model`` to the logs ``train`` (module docstring).

    Parameters
    ----------
    model : drift.vehicle.Model; not changed (the fitted model is a new object).
    train : tidy DataFrame or list of them (see :func:`drift.lab.predict.predict`).
    params : flat parameter names to fit (default: :data:`DEFAULT_BASE` plus every
        parameter of the model's effects).
    k_fit : window length (control steps); stride : rows between window starts
        (default ``k_fit``); burn_in : as in :mod:`drift.lab.predict`; substeps : RK4
        steps per control step (default :func:`drift.lab.predict.stable_substeps`).
    bounds : name -> (lower, upper) narrowing the parameters' own bounds.
    scale : per-state residual scale (default :func:`state_scale` of ``train``);
        pass the same one to compare fits on the same footing.
    n_starts, n_refine, start_spread : multi-start (module docstring, step 4).
    max_nfev : solver iterations per refined start.
    rng : numpy Generator for the random starts (default: seeded with 0).

    Returns a :class:`FitResult`.
    """
    t0 = time.perf_counter()
    if not isinstance(model, Model):
        raise TypeError(f"model must be a drift.vehicle.Model, got {type(model).__name__}")
    if params is None:
        params = DEFAULT_BASE + tuple(n for n in model.parameter_specs() if "." in n)
    names = tuple(dict.fromkeys(params))
    if not names:
        raise ValueError("no parameter to fit")
    if not (isinstance(k_fit, (int, np.integer)) and k_fit >= 1):
        raise ValueError(f"k_fit must be a positive integer, got {k_fit!r}")
    stride = k_fit if stride is None else stride
    if not (isinstance(stride, (int, np.integer)) and stride >= 1):
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    if n_starts < 1 or not (1 <= n_refine <= n_starts):
        raise ValueError(f"need n_starts >= 1 and 1 <= n_refine <= n_starts, got {n_starts}, {n_refine}")
    rng = np.random.default_rng(0) if rng is None else rng
    if substeps is None:
        substeps = stable_substeps(model)
    else:
        check_inner_step(model, DT, substeps)
    eps = as_episodes(train)
    scale = state_scale(eps) if scale is None else scale.reindex(list(STATES))
    if scale.isna().any() or np.any(scale.to_numpy() <= 0):
        raise ValueError(f"scale must be positive for every state {list(STATES)}, got {dict(scale)}")
    tf = Transform.build(model, names, bounds)
    prob = _Problem(model, eps, names, tf, scale.to_numpy(), k_fit, stride, burn_in, substeps)
    lo, hi = tf.z_bounds
    current = np.array([model.parameters()[n] for n in names])
    z_start = tf.to_z(current)

    # 4. multi-start: screen the starts by cost in one rollout, refine the best
    Z0 = [z_start]
    spread = np.log(start_spread)
    for _ in range(n_starts - 1):
        jitter = rng.uniform(-spread, spread, len(names))
        z = np.where(tf.log, z_start + jitter, z_start * np.exp(jitter))
        Z0.append(np.clip(z, lo, hi))
    Z0 = np.array(Z0)
    costs0 = 0.5 * np.sum(prob.residuals(Z0) ** 2, axis=1)
    start_cost = float(costs0[0])
    order = np.argsort(costs0)[:n_refine]

    best = None
    cache: dict = {}

    def fun(z):
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = prob.fun_jac(z, lo, hi)
        return cache[key][0]

    def jac(z):
        fun(z)
        return cache[z.tobytes()][1]

    for i in order:
        z0 = np.clip(Z0[i], lo + 1e-12, hi - 1e-12)
        sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            max_nfev=max_nfev, ftol=1e-4, xtol=1e-4, gtol=1e-6)
        if best is None or sol.cost < best.cost:
            best = sol

    # 5. intervals from the cluster-robust Gauss-Newton covariance
    fun(best.x)
    r, J = cache[best.x.tobytes()]
    n, p = len(r), len(names)
    cov = _window_sandwich(J, r, len(prob.starts))
    sd_z = np.sqrt(np.maximum(np.diag(cov), 0.0))
    theta = tf.to_theta(best.x)
    half = np.clip(np.nan_to_num(Z95 * sd_z, nan=700.0), 0.0, 700.0)   # unidentified: huge, finite
    with np.errstate(over="ignore"):
        lower = np.where(tf.log, theta * np.exp(-half), theta - half * tf.scale)
        upper = np.where(tf.log, theta * np.exp(half), theta + half * tf.scale)
    std = np.where(tf.log, theta * sd_z, sd_z * tf.scale)

    # 6. health
    flags = []
    if best.status < 0:
        flags.append(f"solver failed ({best.message})")
    if float(best.cost) > start_cost * (1 + 1e-9):
        flags.append(f"cost {best.cost:.6g} above the start model's {start_cost:.6g}")
    if prob.n_diverged:
        flags.append(f"{prob.n_diverged} window(s) diverged")
    try:
        fitted = model.with_parameters({nm: float(v) for nm, v in zip(names, theta)})
    except ValueError as exc:
        flags.append(f"fitted values rejected by the model: {exc}")
        fitted = model
    failed = bool(flags)
    if best.status == 0:
        # the iteration budget ran out: reported, not a failure (the cost still fell)
        flags.append(f"iteration budget reached (max_nfev={max_nfev})")
    near = np.minimum(np.abs(best.x - lo), np.abs(hi - best.x)) < 1e-3
    if near.any():
        flags.append("at bound: " + ", ".join(n for n, b in zip(names, near) if b))
    health = "failed" if failed else ("at_bound" if near.any() else "ok")

    return FitResult(model=fitted, start_model=model,
                     values=dict(zip(names, map(float, theta))),
                     lower=dict(zip(names, map(float, lower))),
                     upper=dict(zip(names, map(float, upper))),
                     std=dict(zip(names, map(float, std))),
                     cost=float(best.cost), start_cost=start_cost,
                     residual_variance=float(2 * best.cost / max(n - p, 1)),
                     n_samples=int(n), n_windows=len(prob.starts), n_params=p, health=health,
                     flags=tuple(flags), scale=scale, k_fit=int(k_fit),
                     seconds=time.perf_counter() - t0, nfev=prob.nfev, message=str(best.message),
                     covariance_z=cov,
                     options={"k_fit": int(k_fit), "stride": int(stride), "burn_in": int(burn_in),
                              "substeps": int(substeps), "bounds": dict(bounds or {}),
                              "n_starts": int(n_starts), "n_refine": int(n_refine),
                              "start_spread": float(start_spread), "max_nfev": int(max_nfev)})


def refit(res: FitResult, train, rng: np.random.Generator | None = None) -> FitResult:
    """The estimator of ``res`` on other logs: the same start model, parameters, residual
    scale and options (windows, substeps, bounds, multi-start, iterations); ``rng`` draws the
    random starts."""
    if not res.options:
        raise ValueError("this FitResult does not record its estimator's options; re-run fit()")
    return fit(res.start_model, train, tuple(res.values), scale=res.scale, rng=rng,
               **res.options)
