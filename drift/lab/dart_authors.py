"""The DART authors' published vehicle model, as a baseline in the lab's prediction contract.

The DART testbed (Lorenzo-Lyons/DART, the JetRacer car of the ``dart-jetracer`` logs) comes with
its authors' own dynamic bicycle model, fitted by them on their car. It is rebuilt here from its
published description (the repository's ``dart_dynamic_models.py``, with the values of its
``directly_measured_model_parameters`` and fitted model functions) so that the lab's models
can be compared with it on the same held-out logs. Nothing here is fitted to our data: the
values are the authors'.

State ``(vx, vy, r)`` (body frame at the CoM, m/s and rad/s) plus the two actuator states
``th``, ``st`` (the commands through first-order lags of 0.0843 s and 0.1285 s); no wheel
speed (the model has none: :func:`predict_dart_authors` leaves ``omega`` NaN, unscored).

* motor: ``F_m = (a_m - b_m vx) w (th + c_m)``, ``w = (1 + tanh(100 (th + c_m))) / 2`` (a smooth
  dead zone: no force below ``th = -c_m = 0.164``, no reverse, no brake);
* friction: ``-(a_f tanh(b_f vx) + c_f vx + d_f vx^2)`` and a steering-dependent friction
  ``-(1 + tanh(20 (vx - 0.3))) / 2 (e + d (vx - 0.5)) (a + b delta tanh(30 delta))``;
* the total longitudinal force split front/rear by static load (all-wheel drive);
* steering map ``delta = w_s b_s tanh(a_s s) + (1 - w_s) d_s tanh(e_s s)``, ``s = st + c_s``,
  ``w_s = (1 + tanh(30 s)) / 2`` (+0.320 rad at +1, -0.403 rad at -1);
* lateral tires ``F_y = m_axle g D sin(C atan(B alpha))``, ``alpha = atan2(V_y, V_x +
  exp(-3 V_x^2))`` at each axle, no combined slip, no load transfer;
* rigid body with ``J_z = m (l^2 + w^2) / 12``; forward Euler at 0.01 s, as the authors'
  simulator integrates it.

Checked on the data its values were fitted on (the rubbery floor): on the registered
``80_circles_rubbery_floor`` logs it beats persistence at 10 steps in vx, vy and r, and the
negative ``d_t_f``, ``d_t_r`` are the authors' convention (slip angle ``atan2(V_y, V_x)``: the
force opposes the lateral velocity; flipped, the model runs away) —
``tests/test_lab_dart_authors.py``. On other floors (the lab-floor tire-model runs, tape and
tiles) it loses to persistence: its tires and motor are the rubbery floor's (``docs/lab.md``).
On the drift runs (slow full-lock, full-throttle slides on tape and tiles) its yaw rate follows
the measured one (correlation 0.87) but is more than twice as large on average, so its 10-step
yaw-rate error exceeds the signal: an over-rotation far from its fitting data, not a sign error.

:func:`predict_dart_authors` gives the ``k``-step predictions: each window starts from the
measured ``(vx, vy, r)`` at its origin row and the actuator states of the logged commands
(filtered from the episode's start, which needs no measured state), and runs on the logged
commands, held over each 0.05 s row.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pandas as pd

from drift.cache import Study
from drift.lab.baselines import _episode_blocks, _horizons
from drift.lab.compare import DT, INPUTS, STATES, check_measured, horizon_key

#: the authors' values (SI units; names as in their code). Source: Lorenzo-Lyons/DART,
#: ``DART_dynamic_models/DART_dynamic_models/dart_dynamic_models.py``.
PARAMS = {
    "m": 1.58, "m_front_wheel": 0.847, "m_rear_wheel": 0.733, "l": 0.1735, "l_width": 0.08,
    "a_m": 25.35849952697754, "b_m": 4.815326690673828, "c_m": -0.16377617418766022,
    "a_f": 1.2659882307052612, "b_f": 7.666370391845703, "c_f": 0.7393041849136353,
    "d_f": -0.11231517791748047,
    "a_stfr": -0.11826395988464355, "b_stfr": 5.915864944458008, "d_stfr": 0.22619032859802246,
    "e_stfr": 0.7793111801147461,
    "time_C_m": 0.0843319296836853, "k_stdn": 0.12851488590240479,
    "a_s": 1.392930030822754, "b_s": 0.36576229333877563, "c_s": 0.0029959678649902344 - 0.03,
    "d_s": 0.5147881507873535, "e_s": 1.0230425596237183,
    "d_t_f": -0.8406859636306763, "c_t_f": 0.8407371044158936, "b_t_f": 8.598039627075195,
    "d_t_r": -0.8546739816665649, "c_t_r": 0.959108829498291, "b_t_r": 11.54928207397461,
}
#: the authors' simulator's integration step (s).
DT_INT = 0.01
G = 9.81


def steering_angle(st, p=PARAMS):
    """Road-wheel angle (rad) of the filtered steering command ``st``."""
    s = np.asarray(st, dtype=float) + p["c_s"]
    w = 0.5 * (np.tanh(30.0 * s) + 1.0)
    return w * p["b_s"] * np.tanh(p["a_s"] * s) + (1.0 - w) * p["d_s"] * np.tanh(p["e_s"] * s)


def longitudinal_force(vx, th, delta, p=PARAMS):
    """Total longitudinal wheel force (N): motor, rolling friction, steering friction."""
    w = 0.5 * (np.tanh(100.0 * (th + p["c_m"])) + 1.0)
    motor = (p["a_m"] - p["b_m"] * vx) * w * (th + p["c_m"])
    friction = -(p["a_f"] * np.tanh(p["b_f"] * vx) + p["c_f"] * vx + p["d_f"] * vx ** 2)
    steer = -(0.5 + 0.5 * np.tanh(20.0 * (vx - 0.3))) * (p["e_stfr"] + p["d_stfr"] * (vx - 0.5)) \
        * (p["a_stfr"] + p["b_stfr"] * delta * np.tanh(30.0 * delta))
    return motor + friction + steer


def derivatives(vx, vy, r, th, st, p=PARAMS):
    """``(dvx, dvy, dr)`` of the body-frame velocities (arrays broadcast)."""
    m, mf, mr, l = p["m"], p["m_front_wheel"], p["m_rear_wheel"], p["l"]
    lr = l / (1.0 + mr / mf)
    lf = l - lr
    jz = m * (l ** 2 + p["l_width"] ** 2) / 12.0
    delta = steering_angle(st, p)
    fx = longitudinal_force(vx, th, delta, p)
    fxf, fxr = fx * mf / m, fx * mr / m
    c, s = np.cos(delta), np.sin(delta)
    vyf, vxf = -s * vx + c * (vy + lf * r), c * vx + s * (vy + lf * r)
    vyr, vxr = vy - lr * r, vx
    af = np.arctan2(vyf, vxf + np.exp(-3.0 * vxf ** 2))
    ar = np.arctan2(vyr, vxr + np.exp(-3.0 * vxr ** 2))
    fyf = mf * G * p["d_t_f"] * np.sin(p["c_t_f"] * np.arctan(p["b_t_f"] * af))
    fyr = mr * G * p["d_t_r"] * np.sin(p["c_t_r"] * np.arctan(p["b_t_r"] * ar))
    fx_body = fxf * c + fxr - fyf * s
    fy_body = fxf * s + fyf * c + fyr
    mz = lf * (fxf * s + fyf * c) - lr * fyr
    return fx_body / m + r * vy, fy_body / m - r * vx, mz / jz


def _substeps() -> int:
    n = int(round(DT / DT_INT))
    if abs(n * DT_INT - DT) > 1e-12:
        raise ValueError(f"the control step {DT} s is not a multiple of {DT_INT} s")
    return n


def step_row(x: np.ndarray, a: np.ndarray, u_rows: np.ndarray, p=PARAMS):
    """One 0.05 s row for a batch of windows: states ``x`` (m, 3) = ``(vx, vy, r)``, actuator
    states ``a`` (m, 2) = ``(th, st)``, the row's commands ``u_rows`` (m, 2) = ``(delta_cmd,
    throttle_cmd)`` held; forward Euler at :data:`DT_INT`. Returns ``(x, a)`` after the row."""
    vx, vy, r = x.T
    th, st = a.T
    for _ in range(_substeps()):
        dvx, dvy, dr = derivatives(vx, vy, r, th, st, p)
        vx, vy, r = vx + DT_INT * dvx, vy + DT_INT * dvy, r + DT_INT * dr
        th = th + DT_INT * (u_rows[:, 1] - th) / p["time_C_m"]
        st = st + DT_INT * (u_rows[:, 0] - st) / p["k_stdn"]
    return np.c_[vx, vy, r], np.c_[th, st]


def actuator_states(u: np.ndarray, p=PARAMS) -> np.ndarray:
    """(T, 2) filtered ``(th, st)`` at the start of each row of one episode's commands ``u``
    ``(T, 2)`` = ``(delta_cmd, throttle_cmd)``, from rest at the first commands."""
    n = _substeps()
    out = np.empty((len(u), 2))
    th, st = float(u[0, 1]), float(u[0, 0])
    for i in range(len(u)):
        out[i] = th, st
        for _ in range(n):
            th += DT_INT * (u[i, 1] - th) / p["time_C_m"]
            st += DT_INT * (u[i, 0] - st) / p["k_stdn"]
    return out


def predict_dart_authors(measured: pd.DataFrame, horizons: Sequence = (1, 5, 10),
                         p=PARAMS) -> dict:
    """``{k: DataFrame}`` of the lab's contract (columns ``vx, vy, r, omega``; ``omega`` NaN:
    the model has no wheel speed). ``"free"``: from each episode's first row."""
    check_measured(measured, ("vx", "vy", "r", *INPUTS))
    ks = _horizons(horizons)
    free = "free" in [horizon_key(h) for h in horizons]
    x_all = measured[["vx", "vy", "r"]].to_numpy(dtype=float)
    u_all = measured[list(INPUTS)].to_numpy(dtype=float)
    if list(INPUTS) != ["delta_cmd", "throttle_cmd"]:
        raise ValueError(f"expected inputs (delta_cmd, throttle_cmd), got {INPUTS}")
    preds = {k: np.full((len(measured), len(STATES)), np.nan) for k in ks}
    free_pred = np.full((len(measured), len(STATES)), np.nan)
    run = lambda x, a, u_rows: step_row(x, a, u_rows, p)

    for b in _episode_blocks(measured):
        x, u = x_all[b], u_all[b]
        act = actuator_states(u, p)
        T = len(b)
        if ks:
            state, a = x.copy(), act.copy()
            with np.errstate(over="ignore", invalid="ignore"):
                for s in range(1, max(ks) + 1):
                    origins = np.arange(T - s)
                    state, a = run(state[:T - s], a[:T - s], u[origins + s - 1])
                    if s in preds:
                        preds[s][b[s:], :3] = state
        if free:
            state, a = x[:1], act[:1]
            free_pred[b[0], :3] = x[0]
            with np.errstate(over="ignore", invalid="ignore"):
                for i in range(1, T):
                    state, a = run(state, a, u[i - 1:i])
                    free_pred[b[i], :3] = state[0]
    out = {k: pd.DataFrame(v, index=measured.index, columns=list(STATES)) for k, v in preds.items()}
    if free:
        out["free"] = pd.DataFrame(free_pred, index=measured.index, columns=list(STATES))
    return out


# --- the same structure, re-fitted on other logs -------------------------------------------------

#: the parameters :func:`fit_dart_authors` re-fits by default: the tire peaks and stiffnesses,
#: the motor's force, the rolling friction, and the steering map's two gains.
REFIT = ("d_t_f", "d_t_r", "b_t_f", "b_t_r", "a_m", "a_f", "b_s", "d_s")


def _window_residuals(data: pd.DataFrame, p, k: int, stride: int, scale: np.ndarray) -> np.ndarray:
    """Normalized errors of the 1..k-step predictions of windows starting every ``stride`` rows."""
    res = []
    x_all = data[["vx", "vy", "r"]].to_numpy(dtype=float)
    u_all = data[list(INPUTS)].to_numpy(dtype=float)
    for b in _episode_blocks(data):
        if len(b) <= k:
            continue
        x, u = x_all[b], u_all[b]
        act = actuator_states(u, p)
        origins = np.arange(0, len(b) - k, stride)
        state, a = x[origins], act[origins]
        for s in range(1, k + 1):
            state, a = step_row(state, a, u[origins + s - 1], p)
            res.append(((state - x[origins + s]) / scale).ravel())
    out = np.concatenate(res)
    return np.where(np.isfinite(out), np.clip(out, -1e3, 1e3), 1e3)


def fit_dart_authors(train, names: Sequence[str] = REFIT, *, k: int = 10, stride: int = 10,
                     max_nfev: int = 30) -> dict:
    """The authors' structure with ``names`` re-fitted on ``train`` (tidy logs) by least squares
    on the normalized 1..``k``-step prediction errors of ``(vx, vy, r)`` (windows every
    ``stride`` rows; each state divided by its standard deviation over ``train``). The
    parameters are fitted as log-scale factors of the authors' values (their signs kept).
    Returns the full parameter mapping (the authors' values for the rest) and, under
    ``"_fit"``, ``{"cost_start", "cost", "nfev", "names"}``."""
    from scipy.optimize import least_squares

    from drift.lab.rank import combine

    data = combine(train)
    unknown = [n for n in names if n not in PARAMS]
    if unknown:
        raise KeyError(f"unknown parameter(s) {unknown} of the DART authors' model; its "
                       f"parameters are {sorted(PARAMS)}")
    scale = data[["vx", "vy", "r"]].to_numpy(dtype=float).std(axis=0)
    if not np.all(scale > 0):
        raise ValueError("the training logs do not move (a state with zero spread)")

    def params_of(z):
        return {**PARAMS, **{n: PARAMS[n] * float(np.exp(zi)) for n, zi in zip(names, z)}}

    fun = lambda z: _window_residuals(data, params_of(z), k, stride, scale)
    z0 = np.zeros(len(names))
    start = 0.5 * float(np.sum(fun(z0) ** 2))
    sol = least_squares(fun, z0, bounds=(-3.0, 3.0), max_nfev=max_nfev, x_scale=1.0,
                        diff_step=1e-3)
    out = params_of(sol.x)
    out["_fit"] = {"cost_start": start, "cost": float(sol.cost), "nfev": int(sol.nfev),
                   "names": list(names)}
    return out


#: numerics version of the stored re-fits (bump when a change alters their numbers).
NUMERICS = "1"


#: the stored re-fits (committed in ``data/results/`` for the DART notebook).
REFIT_STUDY = Study("lab_dart_authors_fit", NUMERICS, dict, dict, store="results",
                    depends=("lab/dart_authors.py",))


def stored_fit_dart_authors(train, names: Sequence[str] = REFIT, *, store: str | None = "results",
                            k: int = 10, stride: int = 10, max_nfev: int = 30) -> dict:
    """:func:`fit_dart_authors` through the result store (key: the training logs' SHA-256 and
    the settings), so the notebook re-renders without re-fitting."""
    from drift.lab.rank import combine
    from drift.lab.store import frame_sha256, through_store

    params = {"train": [frame_sha256(combine(train))], "names": list(names), "k": int(k),
              "stride": int(stride), "max_nfev": int(max_nfev)}
    return through_store(REFIT_STUDY, params, lambda: fit_dart_authors(
        train, names, k=k, stride=stride, max_nfev=max_nfev), store)
