"""Data with a hidden effect: the simulator as the truth, logged in closed loop like the real car.

:func:`hidden_effect_dataset` is the generator of the lab's acceptance suite.
Steps (the code's comments carry the numbers):

1. **Truth**: ``base`` (default Σs, :func:`drift.vehicle.sigma_s`) with each
   hidden effect switched on at the stated parameters (an effect already in
   ``base`` gets its parameters changed); deterministic, no process noise.
2. **Collect** each log with a :class:`~drift.simcar.SimulatedCar`
   (sensor preset ``noise``: motion-capture noise, encoder steps, stamp
   jitter) driven in closed loop by an
   :class:`~drift.lab.excitation.Excitation` driver from rest at the lab
   origin. Training logs use the ``train_mix`` recipe; the held-out logs
   alternate between a different mix (the first held-out log, and every
   second one after) and the training mix, so the held-out part includes a
   different manoeuvre mix and in-distribution driving.
3. **Record** each run in the DART raw format (:func:`render_dart`); with
   ``raw_dir`` the logs are written as CSV files with a ``truth.json``
   sidecar and read back from the files.
4. **Convert** every raw log with the logging adapter
   (:func:`drift.logs.convert`, default options, 20 Hz), split by whole log:
   train episodes ``0 .. n_train - 1``, held-out episodes after them.

Seeds: log ``i`` of the training part draws from
``SeedSequence(seed, spawn_key=(i,))`` and held-out log ``j`` from
``spawn_key=(1000 + j,)`` (one child stream for the car, one for the driver),
so a log depends on ``seed``, its split and position and its mix only: adding
held-out logs leaves the training logs unchanged. The result is a pure
function of the arguments; cache it with :func:`drift.cache.cached` (a
:class:`GeneratedData` pickles).

Cost (measured on one core of a shared 2-core machine): 1.1-1.6 s for the
default 6 logs of 20 s, most of it the compiled inner-step function (shared
by the logs; about 0.2 ms per control step), the rest the driver, the
rendering and the adapter.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

import drift
from drift.lab.excitation import DIFFERENT_MIX, Excitation, get_recipe
from drift.logs.adapter import ConvertOptions, TidyLog, convert
from drift.logs.formats import DART, LogFormat
from drift.logs.raw import RawLog, read_raw, write_raw_csv
from drift.simcar.car import SUBSTEPS_PER_FRAME, FrameStepper, RunInfo, SimulatedCar
from drift.simcar.sensors import SensorModel, get_sensor
from drift.vehicle.effects import get_effect
from drift.vehicle.model import Model
from drift.vehicle.worlds import NoisyModel, sigma_s

#: spawn-key offset of the held-out logs' seeds
HELDOUT_SEED_OFFSET = 1000


def _raw_state(raw: RawLog) -> tuple:
    return (raw.table, raw.fmt.to_dict(), raw.source, raw.sha256, raw.bytes, raw.surface,
            raw.registry_path, raw.first_line)


def _raw_from_state(state: tuple) -> RawLog:
    table, fmt, source, sha, size, surface, registry_path, first_line = state
    return RawLog(table=table, fmt=LogFormat.from_dict(fmt), source=source, sha256=sha, bytes=size,
                  surface=surface, registry_path=registry_path, first_line=first_line)


@dataclass(frozen=True)
class GeneratedData:
    """A generated dataset with hidden effects (:func:`hidden_effect_dataset`).

    ``train``, ``heldout``: tidy tables as the adapter writes them
    (``convert(raw).data``: ``t, episode, x, y, psi, vx, vy, r, omega,
    wheel_speed, r_imu, delta_cmd, throttle_cmd, flag_mask``), one per log.
    ``truth``: JSON-ready dict: ``base_effects``, ``hidden_effects`` (name ->
    parameter values in the truth), ``parameters`` (every flat parameter of
    the truth), ``noise`` (sensor preset fields), ``seed``, ``mixes``
    (``train``/``heldout`` recipe per log), ``schedules`` (manoeuvres per log),
    timing and version. ``raw``: the :class:`RawLog` of every log, training
    first. ``oracle_model``: the true :class:`~drift.vehicle.Model`.
    ``train_logs``, ``heldout_logs``: the :class:`TidyLog` objects (with
    flagged segments and provenance). ``runs``: the :class:`RunInfo` of every
    log, training first (true states at the control instants: ``states``).
    """

    train: list[pd.DataFrame]
    heldout: list[pd.DataFrame]
    truth: dict[str, Any]
    raw: list[RawLog]
    oracle_model: Model
    train_logs: list[TidyLog] = field(default_factory=list, repr=False)
    heldout_logs: list[TidyLog] = field(default_factory=list, repr=False)
    runs: list[RunInfo] = field(default_factory=list, repr=False)

    # LogFormat holds read-only mappings, which do not pickle: store the raw logs' formats as dicts.
    def __reduce__(self):
        return (_rebuild, (self.train, self.heldout, self.truth, [_raw_state(r) for r in self.raw],
                           self.oracle_model, self.train_logs, self.heldout_logs, self.runs))


def _rebuild(train, heldout, truth, raw_states, oracle, train_logs, heldout_logs, runs):
    return GeneratedData(train, heldout, truth, [_raw_from_state(s) for s in raw_states], oracle,
                         train_logs, heldout_logs, runs)


def truth_model(effects: Mapping[Any, Mapping[str, float]], base: Model | None = None) -> Model:
    """``base`` (default Σs) with every effect in ``effects`` switched on at the given parameters.

    Keys are effect names of :data:`drift.vehicle.EFFECTS` (or user
    :class:`~drift.vehicle.Effect` objects); values map parameter names to
    values (missing ones: the effect's default, or its current value when
    ``base`` has it already). Unknown effects or parameters raise ``KeyError``,
    values out of bounds ``ValueError``, both naming them.
    """
    model = sigma_s() if base is None else base
    if not isinstance(model, Model):
        raise TypeError(f"base must be a drift.vehicle.Model, got {type(model).__name__}")
    if not isinstance(effects, Mapping):
        raise TypeError(f"effects must be a mapping effect name -> {{parameter: value}}, "
                        f"got {type(effects).__name__}")
    for name, params in effects.items():
        effect = get_effect(name)
        if params is None:
            params = {}
        if not isinstance(params, Mapping):
            raise TypeError(f"effect {effect.name!r}: parameters must be a mapping "
                            f"{{parameter: value}}, got {params!r}")
        model = model.with_effect(effect, **dict(params))
    return model


def _generators(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    car, driver = np.random.SeedSequence(seed, spawn_key=(index,)).spawn(2)
    return np.random.default_rng(car), np.random.default_rng(driver)


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def drive_logs(world: Model | NoisyModel, mixes: Sequence[str], *, seed: int,
               noise: str | SensorModel = "low", duration_s: float = 20.0, dt: float = 0.05,
               label: str = "simulated car", seed_indices: Sequence[int] | None = None,
               arena: Sequence[float] | None = None, fmt: LogFormat = DART,
               driver_indices: Sequence[int] | None = None
               ) -> list[tuple[RawLog, RunInfo, list[dict[str, Any]]]]:
    """Collect one closed-loop log per entry of ``mixes`` (recipe names) on ``world``.

    Log ``i`` starts from rest at the origin, uses the generators of
    ``SeedSequence(seed, spawn_key=(seed_indices[i],))`` (default ``i``) and
    is ``round(duration_s / dt)`` control steps long. ``driver_indices``
    (default: ``seed_indices``) takes the driver's generator from another
    index: the same manoeuvre draws as that log, recorded with the car's
    (sensor) streams of ``seed_indices``. Returns, per log, the raw log, the
    car's :class:`RunInfo` and the driver's manoeuvre schedule.
    """
    seed = _check_seed(seed)
    sensor = get_sensor(noise)
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s >= 1.0):
        raise ValueError(f"duration_s must be a number of seconds >= 1, got {duration_s!r}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    recipes = [get_recipe(m) for m in mixes]
    indices = list(range(len(recipes))) if seed_indices is None else [int(i) for i in seed_indices]
    if len(indices) != len(recipes):
        raise ValueError(f"seed_indices has {len(indices)} entries for {len(recipes)} logs")
    drivers = indices if driver_indices is None else [int(i) for i in driver_indices]
    if len(drivers) != len(recipes):
        raise ValueError(f"driver_indices has {len(drivers)} entries for {len(recipes)} logs")
    steps = int(round(duration_s / dt))
    model = world.model if isinstance(world, NoisyModel) else world
    per_frame = dt * fmt.pose_rate_hz
    stepper = FrameStepper(model, dt, int(round(per_frame)) * SUBSTEPS_PER_FRAME) \
        if abs(per_frame - round(per_frame)) < 1e-9 and round(per_frame) >= 1 else None
    out = []
    for recipe, index, d_index in zip(recipes, indices, drivers):
        car_rng, _ = _generators(seed, index)
        _, driver_rng = _generators(seed, d_index)
        car = SimulatedCar(world, rng=car_rng, sensor=sensor, arena=arena, fmt=fmt, label=label,
                           stepper=stepper)
        driver = Excitation(recipe, driver_rng, dt)
        raw = car.run(driver, steps, dt)
        out.append((raw, car.last_run, driver.describe_schedule()))
    return out


def _mixes(train_mix: str, heldout_mix: str, n_train: int, n_heldout: int) -> tuple[list, list]:
    train = get_recipe(train_mix).name
    if heldout_mix == "same":
        other = train
    elif heldout_mix == "different":
        other = DIFFERENT_MIX.get(train, "standard" if train != "standard" else "aggressive")
    else:
        other = get_recipe(heldout_mix).name
    return [train] * n_train, [other if j % 2 == 0 else train for j in range(n_heldout)]


def hidden_effect_dataset(effects: Mapping[Any, Mapping[str, float]], *, seed: int,
                          noise: str | SensorModel = "low", base: Model | None = None,
                          n_train: int = 4, n_heldout: int = 2, duration_s: float = 20.0,
                          heldout_mix: str = "different", raw_dir: str | os.PathLike[str] | None = None,
                          train_mix: str = "standard", dt: float = 0.05,
                          options: ConvertOptions = ConvertOptions()) -> GeneratedData:
    """Logs of a car whose model has hidden effects, through the adapter, split by whole log.

    Parameters
    ----------
    effects : effect name -> {parameter: value}, switched on in ``base`` (an
        empty mapping: no hidden effect, the null case). ``{}`` as the
        parameters takes the effect's defaults.
    seed : non-negative integer; the whole dataset is a function of it and
        the other arguments (module docstring: seeds).
    noise : sensor preset ``"low"`` (motion-capture-like) or ``"high"``, or a
        :class:`~drift.simcar.sensors.SensorModel`.
    base : the nominal model (default Σs).
    n_train, n_heldout : number of logs in each part (>= 1, >= 0).
    duration_s : length of each log (s, >= 1).
    heldout_mix : ``"different"`` (the recipe :data:`DIFFERENT_MIX` pairs with
        ``train_mix``), ``"same"``, or a recipe name; held-out logs alternate
        between it (first) and ``train_mix``.
    raw_dir : if given, the raw logs are written there as DART CSV files
        (``train_00.csv``, ``heldout_00.csv``, ...) with ``truth.json``, and read
        back from the files before conversion.
    train_mix : recipe of the training logs.
    dt : control interval (s); options: the adapter's options.

    Returns a :class:`GeneratedData`. Raises ``KeyError``/``ValueError``
    naming a bad effect, parameter, noise level, recipe or count.
    """
    # 1: truth
    seed = _check_seed(seed)
    oracle = truth_model(effects, base)
    nominal = sigma_s() if base is None else base
    for name, value in (("n_train", n_train), ("n_heldout", n_heldout)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if n_train < 1 or n_heldout < 0:
        raise ValueError(f"need n_train >= 1 and n_heldout >= 0, got {n_train} and {n_heldout}")
    sensor = get_sensor(noise)
    train_mixes, heldout_mixes = _mixes(train_mix, heldout_mix, int(n_train), int(n_heldout))

    # 2, 3: collect and record
    indices = list(range(n_train)) + [HELDOUT_SEED_OFFSET + j for j in range(n_heldout)]
    logs = drive_logs(oracle, train_mixes + heldout_mixes, seed=seed, noise=sensor,
                      duration_s=duration_s, dt=dt, label="simulated car (hidden-effect truth)",
                      seed_indices=indices)
    names = [f"train_{i:02d}" for i in range(n_train)] + [f"heldout_{j:02d}" for j in range(n_heldout)]
    hidden = {}
    for key in effects:
        effect = get_effect(key)
        hidden[effect.name] = dict(oracle.effect(effect.name).values)
    truth = {
        "generator": "drift.lab.generate.hidden_effect_dataset",
        "drift_version": drift.__version__,
        "note": "simulated data: the truth is a drift vehicle model, not a real car",
        "base_effects": list(nominal.effect_names),
        "hidden_effects": hidden,
        "oracle_effects": list(oracle.effect_names),
        "parameters": oracle.parameters(),
        "noise": sensor.as_dict(),
        "seed": seed, "dt": float(dt), "duration_s": float(duration_s),
        "n_train": int(n_train), "n_heldout": int(n_heldout),
        "mixes": {"train": train_mixes, "heldout": heldout_mixes},
        "logs": [{"name": n, "episode": i, "split": "train" if i < n_train else "heldout",
                  "mix": mix, "seed_index": idx, "schedule": sched}
                 for i, (n, mix, idx, (_, _, sched)) in
                 enumerate(zip(names, train_mixes + heldout_mixes, indices, logs))],
    }
    raws = [raw for raw, _, _ in logs]
    if raw_dir is not None:
        from drift.paths import atomic_write_text
        out = Path(raw_dir)
        files = [write_raw_csv(raw, out / f"{n}.csv") for raw, n in zip(raws, names)]
        for entry, path in zip(truth["logs"], files):
            entry["file"] = path.name
        atomic_write_text(out / "truth.json", json.dumps(truth, indent=2) + "\n")
        raws = [read_raw(path, raw.fmt, surface=raw.surface) for raw, path in zip(raws, files)]

    # 4: convert, split by whole log
    tidy = [convert(raw, episode=i, options=options) for i, raw in enumerate(raws)]
    return GeneratedData(train=[t.data for t in tidy[:n_train]],
                         heldout=[t.data for t in tidy[n_train:]], truth=truth, raw=raws,
                         oracle_model=oracle, train_logs=tidy[:n_train],
                         heldout_logs=tidy[n_train:], runs=[run for _, run, _ in logs])
