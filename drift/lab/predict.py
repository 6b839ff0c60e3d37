"""k-step-ahead prediction and free simulation of a vehicle model on logged data.

The lab compares every model with the logs the same way; this module is that
one way. Input: a tidy dataset (the adapter's output, :data:`REQUIRED` columns
at the 20 Hz control rate, one or several episodes). Output of :func:`predict`:
for each horizon ``k`` a DataFrame with the same index as the data and columns
``vx, vy, r, omega`` holding the model's prediction of that row made ``k``
control steps earlier, and under ``"free"`` the free simulation from the logged
inputs.

Conventions (the same for every model, so comparisons are fair):

1. **Timing.** Row ``i`` holds the measured state ``y_i`` at ``t_i`` and the
   commands ``c_i`` issued at ``t_i`` and held until ``t_{i+1}`` (zero-order
   hold, as the car holds them). One control step ``dt`` is integrated with
   ``substeps`` classical RK4 steps (:func:`drift.vehicle.simulate.rk4_step`).
2. **Delay.** A model with an actuation delay ``d`` (``Model.delay``, the
   ``latency`` effect) sees, in each RK4 substep, the average over that substep
   of the logged command signal shifted by ``d``: the simulator's
   zero-order-hold delay exactly when ``d`` is a multiple of the substep (as the
   simulator rounds it), and continuous (piecewise linear) in ``d`` in between,
   so the delay can be fitted. Commands before an episode's first row are taken
   equal to its first command (held).
3. **Hidden internal states** (effect states such as the servo angle
   ``delta``): a window that predicts from row ``i`` starts at row
   ``i - burn_in``. There the internal states start *consistent with the
   command held*: a state named ``delta`` (road-wheel angle) at the angle the
   steering map gives the command, any other effect state at its effect's
   ``initial_state`` for the measured core state and that command. During the
   ``burn_in`` steps the model runs on the logged inputs with its core states
   ``vx, vy, r, omega`` reset to the measurements after every step (an
   open-loop observer of the internal states, exact for states driven by the
   inputs alone, like the servo), then predicts freely from row ``i``. Models
   without internal states skip the (then idle) burn-in.
4. **Rows scored.** Predictions start from rows ``i >= burn_in`` of each
   episode *for every model*, with or without internal states, so two models
   are always scored on the same rows. Horizon ``k`` thus fills rows
   ``burn_in + k`` onwards of each episode; earlier rows are NaN. The free
   simulation starts at row ``burn_in`` and fills the rows after it.
5. A window whose integration does not stay finite gives NaN (counted in each
   result's ``attrs["diverged"]``).

Two evaluators of the same equations: batches of windows run on the numpy
backend, vectorized over windows (and over parameter variants, which
:mod:`drift.lab.fit` uses for its finite-difference Jacobian); the long,
narrow free simulation runs a compiled CasADi control step. They agree to
rounding (tested). Measured on one core with 10 substeps: the numpy
evaluation costs about 0.6 ms per right-hand-side call plus 0.5 us per window,
so about 60 us per window and control step at 1000 windows at once and 25 us
at 4000; the compiled step about 70 us per control step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from drift.vehicle import CORE, NP, EnabledEffect, Input, Model, State, Values
from drift.vehicle.model import vehicle_rhs
from drift.vehicle.params import Overlay
from drift.vehicle.simulate import check_inner_step, rk4_step
from drift.vehicle.tires import steering_angle

#: columns a dataset must have (``omega`` may be absent: a car without a wheel encoder).
REQUIRED = ("t", "episode", "vx", "vy", "r", "omega", "delta_cmd", "throttle_cmd")
#: states a dataset may leave unmeasured (no column, or NaN throughout): the lab neither fits nor
#: scores them, and a window starts them at rolling (``omega = vx / R``) and lets the burn-in
#: run them freely, as an internal state (module docstring, step 3).
OPTIONAL_STATES = ("omega",)
#: predicted (measured) states, in this order.
STATES = CORE
#: control interval of the tidy data (s).
DT = 0.05
#: default burn-in (control steps) before each prediction window.
BURN_IN = 10
#: default RK4 substeps per control step (h = 5 ms; stable for the DART defaults).
SUBSTEPS = 10


def stable_substeps(model: Model, substeps: int = SUBSTEPS, dt: float = DT) -> int:
    """``substeps`` doubled until RK4 is stable at rest for ``model`` (at most 16 times it).

    Stiffness grows with grip and load (e.g. a fitted load transfer); the
    doubling keeps such a model integrable instead of refusing it.
    """
    n = int(substeps)
    for _ in range(5):
        try:
            check_inner_step(model, dt, n)
            return n
        except ValueError:
            n *= 2
    check_inner_step(model, dt, n)
    return n
#: default horizons (control steps).
HORIZONS = (1, 5, 10, 20)


@dataclass(frozen=True)
class Episodes:
    """A dataset as arrays, one block per episode (rows in data order).

    ``rows`` (N,) positions in the original DataFrame; ``y`` (N, 4) measured
    ``vx, vy, r, omega``; ``u`` (N, 2) ``delta_cmd, throttle_cmd``; ``bounds``
    list of ``(first, last + 1)`` row positions of each episode in these arrays;
    ``index`` the DataFrame's index; ``measured`` (4,) bool: which of the states the data
    measure (an unmeasured one is NaN in ``y``).
    """

    y: np.ndarray
    u: np.ndarray
    bounds: tuple[tuple[int, int], ...]
    index: pd.Index
    measured: tuple[bool, ...] = (True, True, True, True)

    @property
    def n(self) -> int:
        return len(self.y)


def episodes_of(data: pd.DataFrame, dt: float = DT) -> Episodes:
    """Validate a tidy dataset and split it into episodes.

    Raises ``ValueError`` naming the problem: missing columns, non-finite
    values, commands outside [-1, 1], an episode whose rows are not contiguous
    or whose time step is not ``dt`` (s, within 1 %).
    """
    if not isinstance(data, pd.DataFrame):
        raise TypeError(f"data must be a pandas DataFrame (a tidy dataset), got {type(data).__name__}")
    missing = [c for c in REQUIRED if c not in data.columns and c not in OPTIONAL_STATES]
    if missing:
        raise ValueError(f"dataset lacks column(s) {missing}; a tidy dataset has {list(REQUIRED)}")
    if len(data) == 0:
        raise ValueError("dataset has no rows")
    unmeasured = [c for c in OPTIONAL_STATES
                  if c not in data.columns or not np.isfinite(data[c].to_numpy(dtype=float)).any()]
    if unmeasured:
        data = data.assign(**{c: np.nan for c in unmeasured})
    values = data[list(REQUIRED)].to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    for c in unmeasured:
        bad[:, REQUIRED.index(c)] = False
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"dataset row {data.index[row]!r}, column {REQUIRED[col]!r} is not finite "
                         f"({values[row, col]})")
    u = values[:, 6:8]
    if np.any(np.abs(u) > 1.0 + 1e-9):
        row = int(np.argwhere(np.abs(u) > 1.0 + 1e-9)[0, 0])
        raise ValueError(f"dataset row {data.index[row]!r}: commands {u[row]} outside [-1, 1]")
    episode = values[:, 1]
    change = np.flatnonzero(np.diff(episode) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(data)]])
    seen, counts = np.unique(episode[starts], return_counts=True)
    if np.any(counts > 1):
        raise ValueError("dataset: the rows of an episode must be contiguous (episode(s) "
                         f"{seen[counts > 1].astype(int).tolist()} appear in several blocks)")
    t = values[:, 0]
    for a, b in zip(starts, ends):
        if b - a >= 2:
            step = np.diff(t[a:b])
            if np.any(np.abs(step - dt) > 0.01 * dt):
                k = int(np.argmax(np.abs(step - dt)))
                raise ValueError(f"episode {int(episode[a])}: time step {step[k]:.6g} s at row "
                                 f"{data.index[a + k + 1]!r} is not the control interval {dt} s")
    return Episodes(y=values[:, 2:6].copy(), u=np.clip(u, -1.0, 1.0),
                    bounds=tuple((int(a), int(b)) for a, b in zip(starts, ends)), index=data.index,
                    measured=tuple(s not in unmeasured for s in CORE))


def _unmeasured_start(y0: np.ndarray, params, measured) -> np.ndarray:
    """``y0`` (4, ...) with an unmeasured wheel speed started at rolling, ``omega = vx / R``."""
    if all(measured):
        return y0
    y0 = np.array(y0, dtype=float)
    y0[3] = y0[0] / params.wheel_radius
    return y0


# -- parameters as (arrays of) numbers -------------------------------------------------------

def resolve(model: Model, theta: Mapping[str, object] | None = None):
    """Vehicle parameters and enabled effects of ``model`` with ``theta`` overriding some.

    ``theta``: flat parameter name -> number or array (one value per column of
    a vectorized evaluation). Returns ``(params, effects)`` for
    :func:`drift.vehicle.model.vehicle_rhs`. No validation of the values.
    """
    theta = dict(theta or {})
    specs = model.parameter_specs()
    unknown = sorted(set(theta) - set(specs))
    if unknown:
        raise KeyError(f"unknown parameter(s) {unknown} for a model with effects "
                       f"{list(model.effect_names)}; known: {sorted(specs)}")
    base = {k: v for k, v in theta.items() if "." not in k}
    params = Overlay(model.params, base) if base else model.params
    effects = []
    for e in model.effects:
        own = {k.split(".", 1)[1]: v for k, v in theta.items() if k.startswith(e.name + ".")}
        effects.append(EnabledEffect(e.effect, Values({**e.values, **own})) if own else e)
    return params, tuple(effects)


def model_delay(effects: Sequence[EnabledEffect]):
    """Total actuation delay (s) of resolved effects (a number or an array)."""
    total = 0.0
    for e in effects:
        total = total + e.effect.delay(e.values)
    return total


def substep_weights(delay, substeps: int, dt: float = DT):
    """Where each RK4 substep reads the delayed command signal.

    For substep ``j`` of control step ``m`` the delayed signal over
    ``[m dt + j h - d, m dt + (j + 1) h - d]`` (``h = dt / substeps``) covers
    commands ``m + off`` and ``m + off + 1`` with fractions ``w`` and ``1 - w``.
    ``delay`` (s): scalar or (V,) array. Returns ``off`` (V, S) int and ``w``
    (V, S) float.
    """
    d = np.atleast_1d(np.asarray(delay, dtype=float))
    if np.any(~np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"actuation delay must be finite and >= 0 s, got {d}")
    a = np.arange(substeps)[None, :] / substeps - d[:, None] / dt    # substep start, control units
    # snap to the substep grid within rounding, so a delay that is a multiple of h reads exactly
    # one command (as the simulator's rounded delay does)
    grid = np.round(a * substeps) / substeps
    a = np.where(np.abs(a - grid) < 1e-9, grid, a)
    off = np.floor(a + 1e-12).astype(int)
    w = np.clip((off + 1 - a) * substeps, 0.0, 1.0)
    return off, w


def _rhs_np(model: Model, params, effects, x: np.ndarray, u) -> np.ndarray:
    names = model.state_names
    deriv, _ = vehicle_rhs(State.from_array(names, x), Input(u[0], u[1]), params, effects, NP)
    return np.stack(np.broadcast_arrays(*[deriv[n] for n in names]))


def _initial_internal(model: Model, params, effects, y0: np.ndarray, u0: np.ndarray) -> list:
    """Effect-state values at a window's first row (module docstring, step 3)."""
    core = State(**{n: y0[i] for i, n in enumerate(CORE)})
    out = []
    for e in effects:
        init = e.effect.initial_state(e.values, core, Input(u0[0], u0[1]))
        for s in e.effect.states:
            if s == "delta":
                out.append(steering_angle(NP, params, u0[0]))
            elif s in init:
                out.append(init[s])
            else:
                raise KeyError(f"effect {e.name!r} gives no initial value of its state {s!r}")
    return out


def rollout_windows(model: Model, eps: Episodes, starts: np.ndarray, horizon: int, *,
                    theta: Mapping[str, np.ndarray] | None = None, burn_in: int = BURN_IN,
                    substeps: int = SUBSTEPS, dt: float = DT) -> np.ndarray:
    """k-step predictions of many windows at once (numpy, vectorized).

    ``starts`` (W,) row positions (into ``eps``) the windows predict from;
    each must have ``burn_in`` rows of its episode before it. ``theta``: flat
    parameter name -> (V,) values, one variant per entry (default: the
    model's values, V = 1). Returns (V, W, horizon, 4): the predicted
    ``vx, vy, r, omega`` of rows ``start + 1 .. start + horizon`` (NaN past
    the episode's end or where the integration left the finite numbers).
    """
    starts = np.asarray(starts, dtype=int)
    theta = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in (theta or {}).items()}
    n_var = max([len(v) for v in theta.values()], default=1)
    for k, v in theta.items():
        if len(v) not in (1, n_var):
            raise ValueError(f"theta[{k!r}] has {len(v)} variants, others {n_var}")
    n_win = len(starts)
    lo = np.empty(n_win, dtype=int)
    hi = np.empty(n_win, dtype=int)
    for a, b in eps.bounds:
        inside = (starts >= a) & (starts < b)
        lo[inside], hi[inside] = a, b
    if n_win and (np.any(starts - lo < burn_in) or np.any(starts >= hi)):
        raise ValueError(f"window starts need {burn_in} rows of burn-in inside their episode")
    # theta per column: variants outer, windows inner
    cols = {k: np.repeat(np.broadcast_to(v, (n_var,)), n_win) for k, v in theta.items()}
    params, effects = resolve(model, cols)
    n_int = len(model.state_names) - len(CORE)
    meas = np.flatnonzero(eps.measured)
    b = burn_in if n_int or len(meas) < len(CORE) else 0     # an unmeasured state is internal
    off, w = substep_weights(model_delay(resolve(model, theta)[1]) if theta else model.delay,
                             substeps, dt)
    off = np.broadcast_to(off, (n_var, substeps))
    w = np.broadcast_to(w, (n_var, substeps))
    h = dt / substeps
    first = starts - b
    lo_c, hi_c = np.tile(lo, n_var), np.tile(hi - 1, n_var)
    f = lambda x, u: _rhs_np(model, params, effects, x, u)

    off_c = np.repeat(off.T, n_win, axis=1)                          # (S, cols) per column
    w_c = np.repeat(w.T, n_win, axis=1)[:, :, None]

    def inputs(m):
        """Substep inputs of control step ``m`` (per column): list of S (steer, throttle)."""
        m = np.tile(m, n_var)[None, :] + off_c
        u = (w_c * eps.u[np.clip(m, lo_c, hi_c)]
             + (1.0 - w_c) * eps.u[np.clip(m + 1, lo_c, hi_c)])       # (S, cols, 2)
        return [(u[j, :, 0], u[j, :, 1]) for j in range(substeps)]

    pred = np.full((n_var, n_win, horizon, len(CORE)), np.nan)
    if n_win == 0:
        return pred
    with np.errstate(all="ignore"):
        y0 = _unmeasured_start(np.tile(eps.y[first], (n_var, 1)).T, params, eps.measured)  # (4, cols)
        u0 = inputs(first)[0]
        internal = _initial_internal(model, params, effects, y0, np.array(u0))
        x = np.vstack([y0] + [np.broadcast_to(v, y0.shape[1:])[None] for v in internal])
        for s in range(b):
            x = rk4_step(f, x, inputs(first + s), h)
            x[meas] = np.tile(eps.y[first + s + 1], (n_var, 1)).T[meas]
        for s in range(horizon):
            x = rk4_step(f, x, inputs(starts + s), h)
            pred[:, :, s, :] = x[:len(CORE)].T.reshape(n_var, n_win, len(CORE))
        past_end = (starts[:, None] + 1 + np.arange(horizon)[None, :]) >= hi[:, None]
        pred[:, past_end, :] = np.nan
        pred[~np.isfinite(pred)] = np.nan
    return pred


def window_starts(eps: Episodes, burn_in: int = BURN_IN, horizon: int = 1,
                  stride: int = 1, full: bool = False) -> np.ndarray:
    """Row positions windows can predict from: ``burn_in`` rows into each episode,
    every ``stride`` rows, with at least one (``full``: ``horizon``) row after them."""
    out = []
    need = horizon if full else 1
    for a, b in eps.bounds:
        out.append(np.arange(a + burn_in, b - need, stride))
    return np.concatenate(out) if out else np.zeros(0, dtype=int)


# -- the compiled control step for free simulation ---------------------------------------------

class FreeSimulator:
    """Compiled CasADi control step of one model structure, driven by substep inputs.

    ``FreeSimulator(model, substeps)(model, x0, U)`` integrates from ``x0``
    (n,) in ``model.state_names`` order over the control steps of ``U``
    (T, substeps, 2) and returns the states (T, n) after each step.
    """

    def __init__(self, model: Model, substeps: int = SUBSTEPS, dt: float = DT):
        import casadi

        self.names = tuple(model.parameters())
        self.effect_names = model.effect_names
        self.substeps, self.dt = int(substeps), float(dt)
        n = len(model.state_names)
        rhs = model.casadi_function(self.names)
        x, th = casadi.SX.sym("x", n), casadi.SX.sym("theta", len(self.names))
        U = casadi.SX.sym("U", 2 * self.substeps)
        f = lambda xx, uu: rhs(xx, casadi.vertcat(*uu), th)
        inputs = [(U[2 * j], U[2 * j + 1]) for j in range(self.substeps)]
        step = casadi.Function("step", [x, U, th], [rk4_step(f, x, inputs, self.dt / self.substeps)])
        self._step = step

    def __call__(self, model: Model, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        if model.effect_names != self.effect_names:
            raise ValueError(f"simulator built for effects {list(self.effect_names)}, model has "
                             f"{list(model.effect_names)}")
        values = model.parameters()
        theta = np.array([values[n] for n in self.names])
        n_steps = len(U)
        run = self._step.mapaccum(n_steps)
        out = np.array(run(x0, U.reshape(n_steps, -1).T, theta)).T
        return out


def free_run(model: Model, eps: Episodes, *, burn_in: int = BURN_IN, substeps: int = SUBSTEPS,
             dt: float = DT) -> np.ndarray:
    """Free simulation of every episode from row ``burn_in`` on the logged inputs.

    Internal states are initialized and burned in as for the windows (module
    docstring). Returns (N, 4) predictions of ``vx, vy, r, omega`` (NaN on the
    first ``burn_in + 1`` rows of each episode and after a divergence).
    """
    out = np.full((eps.n, len(CORE)), np.nan)
    off, w = substep_weights(model.delay, substeps, dt)
    off, w = off[0], w[0]
    meas = np.flatnonzero(eps.measured)
    b = burn_in if len(model.state_names) > len(CORE) or len(meas) < len(CORE) else 0  # internal states
    sim = FreeSimulator(model, substeps, dt)
    for lo, hi in eps.bounds:
        if hi - lo <= burn_in + 1:
            continue
        m = np.arange(lo, hi - 1)[:, None] + off[None, :]           # (T - 1, S) command rows
        U = (w[None, :, None] * eps.u[np.clip(m, lo, hi - 1)]
             + (1.0 - w[None, :, None]) * eps.u[np.clip(m + 1, lo, hi - 1)])   # (T - 1, S, 2)
        start, first = lo + burn_in, lo + burn_in - b
        y0 = _unmeasured_start(eps.y[first], model.params, eps.measured)
        internal = _initial_internal(model, model.params, model.effects, y0, U[first - lo, 0])
        x = np.concatenate([y0, np.asarray(internal, dtype=float)])
        for row in range(first, start):                               # burn-in (module docstring, 3)
            x = sim(model, x, U[row - lo:row - lo + 1])[0]
            x[meas] = eps.y[row + 1][meas]
        with np.errstate(all="ignore"):
            traj = sim(model, x, U[start - lo:])[:, :len(CORE)]
        bad = ~np.all(np.isfinite(traj), axis=1)
        if bad.any():
            traj[np.argmax(bad):] = np.nan
        out[start + 1:hi] = traj
    return out


def _frame(values: np.ndarray, eps: Episodes, diverged: int) -> pd.DataFrame:
    df = pd.DataFrame(values, index=eps.index, columns=list(STATES))
    df.attrs["diverged"] = int(diverged)
    return df


def predict(model: Model, data: pd.DataFrame, horizons: Iterable[int] = HORIZONS, *,
            free: bool = True, burn_in: int = BURN_IN, substeps: int | None = None,
            dt: float = DT) -> dict:
    """k-step-ahead predictions and free simulation of ``model`` on ``data``.

    Parameters
    ----------
    model : drift.vehicle.Model
    data : tidy dataset, columns :data:`REQUIRED` (``t`` s, ``vx, vy`` m/s,
        ``r`` rad/s, ``omega`` rad/s, normalized commands), one row per control
        step ``dt``, one or several (contiguous) episodes.
    horizons : positive integers k (control steps).
    free : also return the free simulation under ``"free"``.
    burn_in : control steps before each window (module docstring, steps 3-4).
    substeps : RK4 steps per control step (default: :func:`stable_substeps`, 10
        for the DART defaults; a given value is checked for stability at rest).

    Returns
    -------
    dict mapping each horizon ``k`` (int) and ``"free"`` to a DataFrame with
    ``data``'s index and columns ``vx, vy, r, omega``: the prediction of each
    row made ``k`` steps earlier (NaN where unavailable). Each frame's
    ``attrs["diverged"]`` counts windows whose integration did not stay finite.
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a drift.vehicle.Model, got {type(model).__name__}")
    horizons = tuple(horizons)
    for k in horizons:
        if not (isinstance(k, (int, np.integer)) and k >= 1):
            raise ValueError(f"horizons must be positive integers (control steps), got {k!r}")
    if not (isinstance(burn_in, (int, np.integer)) and burn_in >= 0):
        raise ValueError(f"burn_in must be a non-negative integer, got {burn_in!r}")
    if substeps is None:
        substeps = stable_substeps(model, SUBSTEPS, dt)
    else:
        check_inner_step(model, dt, substeps)
    eps = episodes_of(data, dt)
    result: dict = {}
    if horizons:
        top = max(horizons)
        starts = window_starts(eps, burn_in, 1)
        ends = _episode_ends(eps, starts)
        pred = rollout_windows(model, eps, starts, top, burn_in=burn_in, substeps=substeps, dt=dt)[0]
        inside = starts[:, None] + 1 + np.arange(top)[None, :] < ends[:, None]     # (W, top)
        diverged = int(np.sum(np.any(np.isnan(pred).any(axis=2) & inside, axis=1)))
        for k in sorted(set(int(k) for k in horizons)):
            values = np.full((eps.n, len(CORE)), np.nan)
            rows = starts + k
            ok = rows < ends
            values[rows[ok]] = pred[ok, k - 1]
            result[k] = _frame(values, eps, diverged)
    if free:
        values = free_run(model, eps, burn_in=burn_in, substeps=substeps, dt=dt)
        ends = [b for a, b in eps.bounds if b - a > burn_in + 1]
        diverged = sum(1 for b in ends if np.isnan(values[b - 1]).any())
        result["free"] = _frame(values, eps, diverged)
    return result


def _episode_ends(eps: Episodes, rows: np.ndarray) -> np.ndarray:
    """End (last + 1) of the episode holding each row position."""
    ends = np.empty(len(rows), dtype=int)
    for lo, hi in eps.bounds:
        ends[(rows >= lo) & (rows < hi)] = hi
    return ends


def rmse(prediction: pd.DataFrame, data: pd.DataFrame) -> pd.Series:
    """Root-mean-square error per state (units of the state) over rows where both are finite."""
    states = [s for s in STATES if s in data.columns and np.isfinite(data[s].to_numpy(dtype=float)).any()]
    err = prediction[states].to_numpy() - data.loc[prediction.index, states].to_numpy()
    ok = np.all(np.isfinite(err), axis=1)
    if not ok.any():
        raise ValueError("no row has both a prediction and a measurement")
    return pd.Series(np.sqrt(np.mean(err[ok] ** 2, axis=0)), index=states)
