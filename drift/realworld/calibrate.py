"""Σrw calibrated to the real DART logs: a two-stage multiple-shooting fit, validated by file.

Σrw stands in for the real car (paper §IV: the "real world" of Algorithm 1).
Here it is a **simulator calibrated to measured logs of a real small car**
(``dart-jetracer``, registered in ``data/registry.csv``), never the car itself.

Steps of :func:`calibrate_sigma_rw` (inputs: tidy logs keyed by their registry
path, split by whole file):

1. **Stage "grip"** (lab and rubbery floors: tire-model runs, constant-radius
   circles, part of the free driving). Start: :func:`~drift.realworld.sigma_rw`
   with ``friction_change.mu_scale = 1`` (the floors the source's tire curves
   were fitted on). Fitted (:data:`GRIP_PARAMS`): lateral tire curves
   (``tire_b_*``, ``tire_d_*``), longitudinal stiffness ``tire_b_long``, motor
   force, free speed and deadband, rolling and viscous resistance, steering
   map ends, servo lag and latency, wheel inertia — by
   :func:`drift.lab.fit.fit` over ``k_fit`` steps.
2. **Stage "drift floor"** (tape and tiles: the slow-ramp circles and one
   drift run). Start: stage 1's model. Fitted (:data:`DRIFT_PARAMS`): the
   floor's friction scale ``friction_change.mu_scale``, the friction-ellipse
   weight ``combined_slip.slip_weight``, the CoM height
   ``load_transfer.cog_height`` and the longitudinal curve
   (``tire_b_long, tire_c_long, tire_d_long``): the tire and drivetrain
   at large wheel slip, where the issue's measured warning says a plain fit
   fails. The drift run is short (20 s against 140 s of circles), so it enters
   the fit ``drift_weight`` times (as copies: its windows count that many
   times), and the horizon is ``k_fit_drift`` steps, long enough to see the
   car settle into or out of the drift.
3. **Stability**: the fitted model must stay RK4-stable at the inner step of
   :class:`~drift.realworld.SimulatedCar` (2.5 ms); ``tire_b_long`` is bounded
   by :data:`TIRE_B_LONG_MAX` for that (a stiffer curve makes the wheel-slip
   mode faster than the step).
4. **Process noise**: per state, the standard deviation of the one-step
   prediction residual on the stage-2 training logs (units of the state per
   0.05 s step; it includes the measurement noise, so it is an upper bound),
   ``delta`` as Σc.
5. **Validation** (:func:`validation_table`): on each held-out file, k-step
   predictions (``HORIZONS`` and the free run) of the calibrated model against
   persistence ("no change"), RMSE per state. Logs of the drift floor are
   predicted with Σrw itself; logs of the other floors with Σrw at
   ``mu_scale = 1`` (the same car on the floor of stage 1).
6. **Steady drift** (:func:`steady_drift`): Σrw driven open loop by the logged
   commands of each drift run from its first logged state; the means over the
   run's steady-drift rows (logged throttle > 0.7 and |r| > 2.5 rad/s) against
   the logged means.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from drift.data import load_registry
from drift.lab.baselines import persistence
from drift.lab.compare import compare
from drift.lab.fit import FitResult, fit
from drift.lab.predict import DT, STATES, predict, stable_substeps
from drift.paths import atomic_write_text
from drift.simcar.car import SIGMA_RW_EFFECTS, sigma_rw
from drift.vehicle import Model, simulate
from drift.vehicle.simulate import check_inner_step
from drift.vehicle.worlds import SIGMA_C_PROCESS_NOISE

#: parameters fitted in stage 1 (lab and rubbery floors).
GRIP_PARAMS: tuple[str, ...] = (
    "tire_d_front", "tire_d_rear", "tire_b_front", "tire_b_rear", "motor_force",
    "motor_curve.v_free", "rolling_resistance.c_roll", "rolling_resistance.c_visc",
    "steer_left", "steer_right", "servo_lag.tau", "latency.delay", "tire_b_long",
    "wheel_inertia", "motor_deadband.threshold")
#: parameters fitted in stage 2 (the tape-and-tiles drift floor).
DRIFT_PARAMS: tuple[str, ...] = (
    "friction_change.mu_scale", "combined_slip.slip_weight", "load_transfer.cog_height",
    "tire_b_long", "tire_c_long", "tire_d_long")
#: upper bound of ``tire_b_long`` keeping RK4 stable at the simulated car's 2.5 ms inner step.
TIRE_B_LONG_MAX = 20.0
#: the simulated car's RK4 substeps per 0.05 s control step (4 per 10 ms pose frame).
CAR_SUBSTEPS = 20
#: registered surface of the drift floor (the drift runs and their circles).
DRIFT_FLOOR = "tape and tiles"
#: validation horizons (control steps of 0.05 s) and the free run.
HORIZONS: tuple = (1, 5, 10, 20, "free")
#: steady-drift rows of a drift run (as tests/test_logs_real.py and the dataset README).
STEADY_THROTTLE, STEADY_R = 0.7, 2.5
#: steady-drift quantities compared: simulated and logged means over the steady rows.
STEADY_QUANTITIES: tuple[str, ...] = ("vx", "vy_abs", "r", "wheel_speed", "sideslip_deg")
#: the issue's tolerance on the steady-drift means (relative).
STEADY_TOLERANCE = 0.15
#: the steady-drift quantities ``notebooks/sigma_rw_calibration.py`` asserts within
#: :data:`STEADY_TOLERANCE` for both drift runs (and the test recomputes from the committed file).
STEADY_CLAIMS: tuple[str, ...] = STEADY_QUANTITIES


def load_logs(paths: Sequence[str], *, download: bool = False) -> dict[str, pd.DataFrame]:
    """Registered Vicon + on-board DART files converted to tidy 20 Hz data: path -> DataFrame.

    Files come through :func:`drift.data.fetch` (mirror or cache, SHA-256
    verified; ``download`` allows the network) and :func:`drift.logs.convert_file`;
    episodes are numbered in the order of ``paths``.
    """
    from drift.data import fetch
    from drift.logs import DART, convert_file

    return {rel: convert_file(fetch(rel, download=download), DART, episode=k).data
            for k, rel in enumerate(paths)}


def default_split() -> tuple[list[str], list[str]]:
    """The documented split by whole file: (train, validation) registry paths.

    Train: the two tire-model runs, the four rubbery-floor circles, the first two
    free-driving runs (stage 1), the two tape-and-tiles circles and the first
    drift run (``drifting_clockwise``, stage 2). Validation: the other drift run
    (``drifiting_some_more``) and the last two free-driving runs.
    """
    reg = load_registry()
    vicon = sorted(p for p, e in reg.items() if e.content == "vicon+onboard")
    pick = lambda folder: [p for p in vicon if f"/{folder}/" in p]
    free, drift = pick("91_free_driving_16_sept_2024"), pick("81_drifting_tapes_and_tiles")
    if len(free) != 4 or len(drift) != 2:
        raise ValueError(f"registry: expected 4 free-driving and 2 drift runs, got {len(free)}, "
                         f"{len(drift)}")
    train = (pick("50_tire_model_data") + pick("80_circles_rubbery_floor") + free[:2]
             + pick("81_circles_tape_and_tiles") + drift[:1])
    return train, free[2:] + drift[1:]


def _check_logs(logs: Mapping[str, pd.DataFrame], what: str) -> dict[str, pd.DataFrame]:
    if not isinstance(logs, Mapping) or not logs:
        raise ValueError(f"{what} must be a non-empty mapping registry path -> tidy DataFrame")
    reg = load_registry()
    out = {}
    for rel, df in logs.items():
        if rel not in reg:
            raise KeyError(f"{what}: {rel!r} is not a registered dataset file (data/registry.csv)")
        if not isinstance(df, pd.DataFrame):
            raise TypeError(f"{what}[{rel!r}] must be a tidy DataFrame, got {type(df).__name__}")
        out[rel] = df
    return out


def is_drift_run(rel: str) -> bool:
    """A registry path of one of the two steady-drift runs."""
    return "/81_drifting_tapes_and_tiles/" in rel


def floor_model(model: Model, surface: str) -> Model:
    """Σrw's model for a log of ``surface``: itself on the drift floor, ``mu_scale = 1`` elsewhere."""
    if surface == DRIFT_FLOOR:
        return model
    return model.with_parameters({"friction_change.mu_scale": 1.0})


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate_sigma_rw`.

    ``model``: the calibrated Σrw model (drift floor); ``process_noise``: state
    -> std per 0.05 s step; ``fits``: stage name -> :class:`~drift.lab.fit.FitResult`;
    ``validation``: :func:`validation_table` of the held-out files;
    ``steady``: :func:`steady_drift` of the drift runs; ``provenance``: files
    (registry path, sha256, role, stage, weight), split, horizons.
    """

    model: Model
    process_noise: Mapping[str, float]
    fits: Mapping[str, FitResult]
    validation: pd.DataFrame
    steady: pd.DataFrame
    provenance: Mapping = field(default_factory=dict)

    def fitted_table(self) -> pd.DataFrame:
        """One row per fitted parameter and stage: value, 95 % interval, std, start, health."""
        rows = []
        for stage, res in self.fits.items():
            t = res.table().reset_index(names="parameter")
            t.insert(0, "stage", stage)
            t["health"] = res.health
            rows.append(t)
        return pd.concat(rows, ignore_index=True)

    def to_json(self) -> dict:
        """The object :func:`~drift.realworld.sigma_rw` reads, with provenance under ``source``."""
        fitted = {f"{r.stage}:{r.parameter}": {k: float(getattr(r, k)) for k in
                                                ("value", "lower95", "upper95", "std", "start")}
                  for r in self.fitted_table().itertuples()}
        return {
            "description": "Σrw: a simulator calibrated to real DART logs (not the real car); "
                           "parameters fitted by drift.realworld.calibrate",
            "parameters": {k: float(v) for k, v in self.model.parameters().items()},
            "process_noise": {k: float(v) for k, v in self.process_noise.items()},
            "source": {**self.provenance, "fitted": fitted,
                       "health": {s: {"health": r.health, "flags": list(r.flags),
                                      "cost": r.cost, "start_cost": r.start_cost,
                                      "n_windows": r.n_windows, "k_fit": r.k_fit}
                                  for s, r in self.fits.items()},
                       "steady_drift": json.loads(self.steady.to_json(orient="records"))},
        }

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_json` atomically (UTF-8, sorted keys); returns the path."""
        text = json.dumps(self.to_json(), indent=1, sort_keys=True, ensure_ascii=False)
        return atomic_write_text(path, text + "\n")


def calibrate_sigma_rw(train: Mapping[str, pd.DataFrame], validation: Mapping[str, pd.DataFrame],
                       *, k_fit: int = 10, k_fit_drift: int = 40, stride: int = 40,
                       stride_drift: int = 10, drift_weight: int = 12, n_starts: int = 2,
                       max_nfev: int = 12, rng: np.random.Generator | None = None) -> Calibration:
    """Fit Σrw to the training logs, validate on the held-out ones (module docstring, steps 1-6).

    Parameters
    ----------
    train, validation : registry path -> tidy DataFrame (``drift.logs.convert_file(...).data``,
        20 Hz). Split by whole file; a file may not be in both.
    k_fit, stride : stage-1 window length and spacing (control steps of 0.05 s).
    k_fit_drift, stride_drift : the same for stage 2.
    drift_weight : how many times a training drift run enters stage 2 (integer >= 1).
    n_starts, max_nfev : multi-start and iterations of :func:`drift.lab.fit.fit`.
    rng : numpy Generator for the random starts (default seeded with 0).

    Returns a :class:`Calibration`. Raises ``ValueError`` naming the problem for an empty
    stage, a file in both sets, or a fitted model that is not RK4-stable at the simulated
    car's step.
    """
    train = _check_logs(train, "train")
    validation = _check_logs(validation, "validation")
    both = sorted(set(train) & set(validation))
    if both:
        raise ValueError(f"file(s) in both train and validation: {both}")
    if not (isinstance(drift_weight, (int, np.integer)) and drift_weight >= 1):
        raise ValueError(f"drift_weight must be an integer >= 1, got {drift_weight!r}")
    rng = np.random.default_rng(0) if rng is None else rng
    reg = load_registry()
    grip = [rel for rel in train if reg[rel].surface != DRIFT_FLOOR]
    floor = [rel for rel in train if reg[rel].surface == DRIFT_FLOOR]
    if not grip or not floor:
        raise ValueError(f"train needs logs of the drift floor ({DRIFT_FLOOR!r}) and of another "
                         f"floor; got {len(floor)} and {len(grip)}")
    bounds = {"tire_b_long": (0.5, TIRE_B_LONG_MAX)}

    # 1. grip floors
    start = sigma_rw({"friction_change.mu_scale": 1.0}).model
    fit_grip = fit(start, [train[r] for r in grip], GRIP_PARAMS, k_fit=k_fit, stride=stride,
                   bounds=bounds, n_starts=n_starts, max_nfev=max_nfev,
                   rng=np.random.default_rng(rng.integers(2 ** 32)))
    # 2. drift floor, starting from the drift floor's default friction scale
    start2 = fit_grip.model.with_parameters(
        {"friction_change.mu_scale": sigma_rw().model.parameters()["friction_change.mu_scale"]})
    frames = []
    for rel in floor:
        frames += [train[rel]] * (drift_weight if is_drift_run(rel) else 1)
    fit_floor = fit(start2, frames, DRIFT_PARAMS, k_fit=k_fit_drift, stride=stride_drift,
                    bounds=bounds, n_starts=n_starts, max_nfev=max_nfev,
                    rng=np.random.default_rng(rng.integers(2 ** 32)))
    model = fit_floor.model
    # 3. stability at the simulated car's inner step
    try:
        check_inner_step(model, DT, CAR_SUBSTEPS)
    except ValueError as exc:
        raise ValueError(f"calibrated Σrw is not RK4-stable at the simulated car's step: {exc}") from None
    # 4. process noise from the one-step residuals on the drift floor
    noise = dict(SIGMA_C_PROCESS_NOISE)
    res = []
    for rel in floor:
        p = predict(model, train[rel], (1,), free=False, substeps=stable_substeps(model))[1]
        res.append(p[list(STATES)].to_numpy() - train[rel][list(STATES)].to_numpy())
    res = np.vstack(res)
    for i, s in enumerate(STATES):
        noise[s] = float(np.nanstd(res[:, i]))
    # 5-6. validation and steady drift
    val = validation_table(model, validation)
    drift_logs = {rel: df for rel, df in {**train, **validation}.items() if is_drift_run(rel)}
    steady = steady_drift(model, drift_logs, roles={rel: ("train" if rel in train else "validation")
                                                    for rel in drift_logs})
    files = []
    for rel in list(train) + list(validation):
        files.append({"path": rel, "sha256": reg[rel].sha256, "surface": reg[rel].surface,
                      "role": "train" if rel in train else "validation",
                      "stage": ("drift floor" if rel in floor else "grip") if rel in train else "",
                      "weight": (drift_weight if is_drift_run(rel) else 1) if rel in train else 0})
    provenance = {
        "registry": "data/registry.csv (dart-jetracer, DART repository at commit "
                    "4b52523294ad324efcfcb7d47f50ea8cbd1f6982)",
        "files": files,
        "split": "by whole file; stage 1 (grip): lab and rubbery floors; stage 2 (drift floor): "
                 "tape and tiles; validation: the remaining files",
        "horizon": {"grip": {"k_fit": k_fit, "stride": stride},
                    "drift floor": {"k_fit": k_fit_drift, "stride": stride_drift,
                                    "drift_weight": drift_weight}},
        "dt_s": DT, "effects": list(SIGMA_RW_EFFECTS),
        "fit_options": {"n_starts": n_starts, "max_nfev": max_nfev,
                        "bounds": {k: list(v) for k, v in bounds.items()}},
    }
    return Calibration(model=model, process_noise=noise, fits={"grip": fit_grip,
                                                               "drift floor": fit_floor},
                       validation=val, steady=steady, provenance=provenance)


def validation_predictions(model: Model, logs: Mapping[str, pd.DataFrame],
                           horizons: Sequence = HORIZONS) -> dict[str, tuple[pd.DataFrame, dict]]:
    """The predictions :func:`validation_table` scores, row by row: registry path ->
    ``(log, {"model": predictions, "persistence": predictions})``, the log with a fresh
    0..N-1 index and each predictions ``{horizon: DataFrame}`` (the contract of
    :mod:`drift.lab.compare`), ``model`` as :func:`floor_model` makes it for the log's floor."""
    logs = _check_logs(logs, "logs")
    reg = load_registry()
    ks = tuple(h for h in horizons if h != "free")
    out = {}
    for rel, df in logs.items():
        df = df.reset_index(drop=True)
        m = floor_model(model, reg[rel].surface)
        pred = predict(m, df, ks, free="free" in horizons, substeps=stable_substeps(m))
        out[rel] = (df, {"model": pred, "persistence": persistence(df, horizons)})
    return out


def validation_table(model: Model, logs: Mapping[str, pd.DataFrame],
                     horizons: Sequence = HORIZONS) -> pd.DataFrame:
    """RMSE per file, horizon and state of Σrw (:func:`floor_model`) and of persistence.

    Returns columns ``file, surface, horizon, horizon_s, state, unit, rmse, rmse_persistence,
    ratio`` (``rmse / rmse_persistence``; below 1: better than "no change"), ``n``.
    """
    reg = load_registry()
    out = []
    for rel, (df, preds) in validation_predictions(model, logs, horizons).items():
        table = compare(df, {"sigma_rw": preds["model"], "persistence": preds["persistence"]})
        wide = table.pivot_table(index=["horizon", "state"], columns="model", values="rmse",
                                 sort=False).reset_index()
        n = table[table.model == "sigma_rw"].set_index(["horizon", "state"])["n"]
        unit = table[table.model == "sigma_rw"].set_index(["horizon", "state"])["unit"]
        for row in wide.itertuples():
            out.append({"file": rel, "surface": reg[rel].surface, "horizon": row.horizon,
                        "horizon_s": np.nan if row.horizon == "free" else row.horizon * DT,
                        "state": row.state, "unit": unit[(row.horizon, row.state)],
                        "rmse": row.sigma_rw, "rmse_persistence": row.persistence,
                        "ratio": row.sigma_rw / row.persistence,
                        "n": int(n[(row.horizon, row.state)])})
    return pd.DataFrame(out)


def steady_rows(log: pd.DataFrame) -> np.ndarray:
    """Boolean mask of a drift run's steady-drift rows: throttle > 0.7 and |r| > 2.5 rad/s."""
    mask = ((log.throttle_cmd > STEADY_THROTTLE) & (log.r.abs() > STEADY_R)).to_numpy()
    if mask.sum() < 20:
        raise ValueError(f"only {int(mask.sum())} steady-drift rows (throttle > {STEADY_THROTTLE}, "
                         f"|r| > {STEADY_R} rad/s): not a drift run")
    return mask


def _means(vx, vy, r, wheel) -> dict[str, float]:
    return {"vx": float(np.mean(vx)), "vy_abs": float(np.mean(np.abs(vy))), "r": float(np.mean(r)),
            "wheel_speed": float(np.mean(wheel)),
            "sideslip_deg": float(np.mean(np.degrees(np.arctan2(np.abs(vy), vx))))}


def steady_drift(model: Model, logs: Mapping[str, pd.DataFrame],
                 roles: Mapping[str, str] | None = None) -> pd.DataFrame:
    """Σrw driven by each drift run's logged commands: steady-drift means against the log's.

    The deterministic model runs open loop (:func:`drift.vehicle.simulate`, its
    latency applied) from the run's first logged state on the logged
    ``delta_cmd, throttle_cmd``; the means over the log's steady rows
    (:func:`steady_rows`) of ``vx`` (m/s), ``|vy|`` (m/s), ``r`` (rad/s), the
    wheel surface speed ``|omega| R`` (m/s) and the sideslip
    ``atan2(|vy|, vx)`` (deg) are compared with the logged ones.

    Returns one row per (file, quantity): ``file, role, quantity, logged, simulated,
    rel_error`` (``simulated / logged - 1``), ``within`` (``|rel_error| <= 0.15``).
    """
    roles = dict(roles or {})
    rows = []
    substeps = max(CAR_SUBSTEPS, stable_substeps(model, CAR_SUBSTEPS))
    for rel, log in logs.items():
        log = log.reset_index(drop=True)
        mask = steady_rows(log)
        U = log[["delta_cmd", "throttle_cmd"]].to_numpy(dtype=float)
        x0 = {n: float(log[n].iloc[0]) for n in ("vx", "vy", "r", "omega")}
        u0 = tuple(U[0])
        traj = simulate(model, x0, U[:-1], substeps=substeps, u_before=u0)
        if not np.all(np.isfinite(traj.states)):
            raise FloatingPointError(f"steady_drift: simulation of {rel} diverged")
        radius = model.params.wheel_radius
        sim = _means(traj.vx[mask], traj.vy[mask], traj.r[mask], np.abs(traj.omega[mask]) * radius)
        got = _means(log.vx[mask], log.vy[mask], log.r[mask], log.wheel_speed[mask])
        for q in STEADY_QUANTITIES:
            err = sim[q] / got[q] - 1.0
            rows.append({"file": rel, "role": roles.get(rel, ""), "quantity": q, "logged": got[q],
                         "simulated": sim[q], "rel_error": err,
                         "within": bool(abs(err) <= STEADY_TOLERANCE)})
    return pd.DataFrame(rows)


def steady_drift_from_json(calibration: str | os.PathLike[str], logs: Mapping[str, pd.DataFrame]
                           ) -> pd.DataFrame:
    """:func:`steady_drift` of the Σrw model written in a calibration JSON file."""
    return steady_drift(sigma_rw(calibration).model, logs)
