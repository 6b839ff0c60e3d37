"""Which hidden effect is mistaken for which: the lab's acceptance cases, swept and tabulated.

A **case** is the acceptance suite's experiment (``tests/test_lab_acceptance.py``): the truth is
Σs with the effects of ``effects`` switched on at :data:`HIDDEN` strengths, the nominal model is
Σs with them removed (:func:`truth_and_nominal`); logs come from
:func:`drift.lab.generate.hidden_effect_dataset` at sensor noise ``"low"`` (motion-capture-like)
or ``"high"``; :func:`drift.lab.rank.rank_effects` ranks every library candidate. Steps of
:func:`run_case`:

1. **Generate** training / held-out logs (:func:`dataset`) and **rank** (:func:`rank_case`),
   with the sizes of ``size`` (:data:`CI` or :data:`FULL`, or smaller).
2. **Score**: the held-out k-step error ``E`` of the adopted model, of the oracle (the truth on
   the same data, same predictor, :func:`heldout_error`) and of the nominal model; the main
   parameter (:data:`MAIN`) of the hidden effect's fit against the truth.
3. **Acceptance checks** (the lab issue's, the suite's): the hidden effect ranks first or a
   partner flagged inseparable by :func:`drift.lab.identify.signatures` does
   (:func:`rank_problem`); the main parameter within 15 % (:func:`parameter_problem`); its
   interval contains the truth (:func:`interval_problem`; the interval calibrated through
   the data chain with new drives, :func:`drift.lab.calibrate.calibrate_adopted` with
   :data:`CALIBRATION_BOOT` replicates, at the simultaneous level :data:`FAMILY_LEVEL` of the
   full suite's 24 intervals; the 95 % interval and the fit's noise-only interval are kept in
   the row, and :func:`coverage_problem` checks that the 95 % intervals of a suite miss no more
   often than their level allows); the
   adopted model's error within 10 % of the oracle's and at least 3 x below the nominal's
   (:func:`error_problem`; the adopted model calibrated through the chain with the same drives,
   the same call; the uncalibrated fit's error is kept in the
   row). A problem function returns ``None`` when the check passes, else the reason in words.
4. **Why**: the signature similarity (cosine of the projected signatures) of the hidden effect
   with every candidate and every candidate's identifiable fraction, on the training logs.

**Per-row errors.** A stored row keeps the summary errors only. :func:`case_errors` recomputes
a case's per-row squared normalized errors of the adopted model, the oracle and the nominal model
(:func:`row_errors`: each on the terms of its summary, their root mean square the row's
``error_adopted``, ``error_oracle``, ``error_nominal``) from the case's parameters, and
:func:`error_ratios` / :func:`error_intervals` give the two ratios of the error check paired
block-bootstrap intervals (:mod:`drift.lab.bootstrap`), which the notebook's claims judge.

:func:`run_case` returns a plain-data row (cached on disk: an interrupted sweep resumes);
:func:`run_cases` sweeps effects x seeds x noise levels; :func:`confusion` tabulates hidden x
top-ranked (or adopted) counts; :func:`mixups` lists the off-diagonal entries with the
similarity of the pair and the manoeuvre that would separate them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from drift.cache import Study
from drift.lab.bootstrap import block_rows, blocks, draw_blocks, resampled_rms
from drift.lab.calibrate import Chain, calibrate_adopted
from drift.lab.fit import DEFAULT_BASE
from drift.lab.generate import hidden_effect_dataset
from drift.lab.identify import separating_manoeuvre, signatures
from drift.lab.predict import STATES, predict, stable_substeps
from drift.lab.rank import (REFERENCE, _kstep, _normalized_sq, combine, measured_states,
                            rank_effects)
from drift.parallel import map_runs
from drift.simcar.sensors import SENSOR_PRESETS
from drift.vehicle import sigma_s

#: hidden-effect strengths of the truth (effect -> parameter values), away from the defaults so
#: that recovery is not the starting value.
HIDDEN = {
    "servo_lag": {"tau": 0.15},
    "latency": {"delay": 0.08},
    "combined_slip": {"slip_weight": 1.5},
    "load_transfer": {"cog_height": 0.06},
    "motor_curve": {"v_free": 4.0},
    "motor_deadband": {"threshold": 0.25},
    "rolling_resistance": {"c_roll": 2.0},
    "friction_change": {"mu_scale": 0.6},
    "rear_drive": {},
}
#: parameter whose recovery is checked (None: the effect has none).
MAIN = {"servo_lag": "tau", "latency": "delay", "combined_slip": "slip_weight",
        "load_transfer": "cog_height", "motor_curve": "v_free", "motor_deadband": "threshold",
        "rolling_resistance": "c_roll", "friction_change": "mu_scale", "rear_drive": None}

#: CI size of the acceptance suite: one seed, short logs, a 5-step horizon, two re-fitted base
#: parameters. FULL: three seeds, 10-step horizon, the default base parameters.
CI = {"seeds": (0,), "n_train": 3, "n_held": 2, "duration_s": 20.0, "horizon": 5,
      "fit_params": ("tire_d_rear", "motor_force")}
FULL = {"seeds": (0, 1, 2), "n_train": 4, "n_held": 2, "duration_s": 30.0, "horizon": 10,
        "fit_params": DEFAULT_BASE}
SIZE_KEYS = ("n_train", "n_held", "duration_s", "horizon", "fit_params")
#: bootstrap replicates of the chain calibration of the hidden effect's interval (each: new
#: training logs of the fitted model through the case's chain, and a re-fit).
CALIBRATION_BOOT = 8
#: The acceptance check "the interval contains the truth" is made of every case of a suite at
#: once: the full suite has FAMILY_SIZE intervals (8 effects with a main parameter x 3 seeds),
#: and 24 honest 95 % intervals all contain the truth with probability 0.95^24 = 29 % only. So
#: the check uses simultaneous intervals, each at FAMILY_LEVEL = 1 - 0.05 / 24 (Bonferroni:
#: all 24 contain the truth with probability >= 95 %); the 95 % intervals are reported, and
#: :func:`coverage_problem` checks that they miss no more often than 95 % allows.
FAMILY_SIZE = 24
FAMILY_LEVEL = 1.0 - 0.05 / FAMILY_SIZE

#: Measured misses of the interval check of the CI-size suite (seed 0, low noise), effect ->
#: numbers: none. The check uses the interval calibrated through the data chain
#: (:func:`drift.lab.calibrate.chain_bootstrap`). The fit's own noise-only interval (cluster-robust
#: Gauss-Newton) missed the truth for 4 effects on these data, being narrower than the bias the
#: logging chain gives the fit (friction_change.mu_scale fitted -0.55 %, noise-only interval
#: [0.5944, 0.5990]; latency.delay +5.4 %, [0.0836, 0.0851] s; load_transfer.cog_height -2.1 %,
#: [0.0586, 0.0590] m; rolling_resistance.c_roll -3.0 %, [1.883, 1.996] N); calibrated:
#: [0.5859, 0.6174], [0.0783, 0.0861] s, [0.0535, 0.0632] m, [1.832, 2.132] N.
INTERVAL_MISSES_CI: dict[str, str] = {}

#: Measured misses of the full-size suite (low noise), check -> {(effect, seed): numbers}: none.
#: With the chain calibration (intervals: new drives; the adopted model: the same drives, see
#: :data:`INTERVAL_MISSES_CI`) the simultaneous intervals (:data:`FAMILY_LEVEL`) contain the
#: truth in 24 of 24 cases and the 95 % intervals in 23 of 24 (:func:`coverage_problem`: at
#: most 3 misses; the fit's noise-only interval: 15 of 24; the 95 % miss: latency.delay of
#: seed 1, [0.0809, 0.0827] s against 0.08 s, fitted 0.0835 s, of which the bootstrap finds
#: about half as bias), and the calibrated model's held-out error is within 10 % of the oracle's
#: in 27 of 27 (the uncalibrated fit's: 25 of 27; friction_change seed 0 1.39x and
#: load_transfer seed 2 1.18x, with re-fitted tire peaks 1-3 % off).
FULL_MISSES = {
    "rank": {},
    "parameter": {},
    "interval": {},
    "error": {},
}

#: the candidates every case ranks: the effect library as it was when the stored cases were
#: computed (NUMERICS 1), in that order. Fixed here so that an effect added to the library
#: later (drift.vehicle.EFFECTS) does not change the stored results; adding one to the sweep is
#: a NUMERICS bump and a recomputation (``make results``).
CANDIDATES = ("servo_lag", "latency", "combined_slip", "load_transfer", "motor_curve",
              "motor_deadband", "rolling_resistance", "friction_change", "rear_drive")

#: label of "no hidden effect" (rows) and "nothing adopted" (columns).
NOTHING = "(none)"
#: the checks of a row, in the order of the lab issue.
CHECKS = ("ranks_first", "parameter_ok", "interval_ok", "error_ok")
#: package files a case depends on (what generate and rank import; their hash is recorded with each
#: stored case, for information; the key is :data:`NUMERICS`, see :mod:`drift.cache`).
DEPENDS = ("lab/confusion.py", "lab/generate.py", "lab/excitation.py", "lab/rank.py",
           "lab/fit.py", "lab/calibrate.py", "lab/predict.py", "lab/identify.py", "vehicle", "logs",
           "simcar")


# --- checking the inputs -----------------------------------------------------------------------

def check_effects(effects) -> tuple[str, ...]:
    """``effects`` as a tuple of hidden-effect names (a single name allowed; ``()``: null case).

    Raises ``ValueError`` for an effect without a stated strength in :data:`HIDDEN`, a repeated
    one, or more than one (a ranking looks for one missing effect; use
    :func:`drift.lab.rank.greedy` for several).
    """
    if isinstance(effects, str):
        effects = (effects,)
    if not isinstance(effects, (tuple, list)):
        raise TypeError(f"effects must be a tuple of effect names, got {effects!r}")
    effects = tuple(effects)
    unknown = [e for e in effects if e not in HIDDEN]
    if unknown:
        raise ValueError(f"unknown hidden effect(s) {unknown}; known: {sorted(HIDDEN)}")
    if len(set(effects)) != len(effects):
        raise ValueError(f"effect given twice in {effects}")
    if len(effects) > 1:
        raise ValueError(f"a case hides at most one effect, got {effects}")
    return effects


def check_noise(noise) -> str:
    """``noise`` if it is a sensor preset name (``"low"``, ``"high"``), else ``ValueError``."""
    if not isinstance(noise, str) or noise not in SENSOR_PRESETS:
        raise ValueError(f"unknown noise level {noise!r}; known: {sorted(SENSOR_PRESETS)}")
    return noise


def check_size(size: Mapping) -> dict:
    """The size keys of ``size`` (:data:`SIZE_KEYS`) as plain data; ``ValueError`` names a bad one."""
    if not isinstance(size, Mapping):
        raise TypeError(f"size must be a mapping like CI, got {type(size).__name__}")
    missing = [k for k in SIZE_KEYS if k not in size]
    if missing:
        raise ValueError(f"size lacks {missing} (see drift.lab.confusion.CI)")
    out = {"n_train": size["n_train"], "n_held": size["n_held"],
           "duration_s": float(size["duration_s"]), "horizon": size["horizon"],
           "fit_params": list(size["fit_params"])}
    for k in ("n_train", "n_held", "horizon"):
        v = out[k]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"size[{k!r}] must be a positive integer, got {v!r}")
        out[k] = int(v)
    if not out["fit_params"]:
        raise ValueError("size['fit_params'] is empty: name at least one base parameter")
    return out


# --- one case ----------------------------------------------------------------------------------

def truth_and_nominal(hidden: Mapping[str, Mapping[str, float]]):
    """(truth, nominal): Σs with ``hidden`` switched on, Σs with those effects removed."""
    base = sigma_s()
    truth, nominal = base, base
    for name, values in hidden.items():
        truth = truth.with_effect(name, **values)
        if nominal.has_effect(name):
            nominal = nominal.without_effect(name)
    return truth, nominal


def generated(hidden: Mapping, seed: int, size: Mapping, noise: str = "low"):
    """The :class:`~drift.lab.generate.GeneratedData` of a case (closed loop, DART raw format,
    through the adapter)."""
    return hidden_effect_dataset(hidden, seed=seed, noise=check_noise(noise),
                                 n_train=size["n_train"], n_heldout=size["n_held"],
                                 duration_s=size["duration_s"])


def dataset(hidden: Mapping, seed: int, size: Mapping, noise: str = "low"):
    """Generated logs of a case: train, held-out, oracle."""
    g = generated(hidden, seed, size, noise)
    return g.train, g.heldout, g.oracle_model


def heldout_sq(ranking, model, held, size: Mapping) -> np.ndarray:
    """``[N x S]`` squared normalized held-out errors of ``model`` (rows of ``combine(held)``,
    columns :data:`~drift.lab.predict.STATES`; NaN where no prediction): the terms of
    :func:`heldout_error`, ``heldout_error = sqrt(nanmean(heldout_sq))``."""
    df = combine(held)
    k = size["horizon"]
    pred = predict(model, df, (k,), free=False, substeps=stable_substeps(model))[k]
    scale = ranking.fits[REFERENCE].scale.to_numpy()
    return ((pred[list(STATES)].to_numpy() - df[list(STATES)].to_numpy()) / scale) ** 2


def heldout_error(ranking, model, held, size: Mapping) -> float:
    """Normalized held-out error ``E`` of ``model`` on the ranking's terms (same scale, horizon)."""
    return float(np.sqrt(np.nanmean(heldout_sq(ranking, model, held, size))))


def _ranked(effects: tuple, seed: int, size: Mapping, noise: str):
    """(truth, nominal, generated data, ranking) of a case: steps 1 of :func:`rank_case`."""
    effects = check_effects(effects)
    hidden = {e: HIDDEN[e] for e in effects}
    truth, nominal = truth_and_nominal(hidden)
    g = generated(hidden, seed, size, noise)
    if g.oracle_model.parameters() != truth.parameters():
        raise RuntimeError("generator truth differs from the stated one")
    ranking = rank_effects(nominal, g.train, g.heldout,
                           [n for n in CANDIDATES if n not in nominal.effect_names],
                           fit_params=tuple(size["fit_params"]),
                           horizon=size["horizon"], rng=np.random.default_rng(seed))
    return truth, nominal, g, ranking


def rank_case(effects: tuple, seed: int, size: Mapping, noise: str = "low") -> dict:
    """Ranking of the nominal model on data with ``effects`` hidden (the big objects).

    Returns ``{"truth", "nominal", "train", "held", "ranking", "oracle", "size", "calibration",
    "calibrated_error", "oracle_model"}``; ``oracle`` is the oracle's held-out error
    :func:`heldout_error` (of ``oracle_model``, the generator's truth);
    ``calibration`` the :class:`~drift.lab.calibrate.Calibration` of the adopted effect's fit
    through the case's own chain with the same drives (the calibrated model), ``interval`` the
    one with new drives (the interval over repeated experiments; only for an effect with a main
    parameter), :data:`CALIBRATION_BOOT` replicates each, or None (nothing adopted);
    ``calibrated_error`` the held-out error of the calibrated model (nan without one).
    """
    truth, nominal, g, ranking = _ranked(effects, seed, size, noise)
    train, held, oracle = g.train, g.heldout, g.oracle_model
    both = calibrate_adopted(ranking, Chain.of_generated(g), n_boot=CALIBRATION_BOOT, seed=seed,
                             intervals=MAIN.get(ranking.adopted) is not None)
    calibration, interval = both if both is not None else (None, None)
    calibrated_error = math.nan
    if calibration is not None and calibration.model is not None:
        calibrated_error = heldout_error(ranking, calibration.model, held, size)
    return {"truth": truth, "nominal": nominal, "train": train, "held": held,
            "ranking": ranking, "oracle": heldout_error(ranking, oracle, held, size), "size": size,
            "oracle_model": oracle,
            "calibration": calibration, "interval": interval, "calibrated_error": calibrated_error}


def checked_error(c: Mapping) -> tuple[float, str]:
    """(held-out error, which model) of the lab's result for the case: the adopted model
    calibrated through the chain where the case has it, else the adopted fit's model."""
    r = c["ranking"]
    if r.adopted is None:
        return math.nan, "nothing adopted"
    e = c.get("calibrated_error", math.nan)
    if np.isfinite(e):
        return float(e), f"{r.adopted}, calibrated"
    return float(r.errors[r.adopted]), r.adopted


def _ranking_sq(ranking, model, train, held) -> np.ndarray:
    """``[N x S]`` squared normalized held-out errors of ``model`` as :func:`rank_effects`
    scores them (its burn-in, substeps, measured states; a diverged state counted as 10 scales;
    NaN on the rows it does not score): ``sqrt(nanmean)`` is its ``nominal_error`` (of the
    ranked model) or ``errors[name]`` (of a fit's model)."""
    train_df, held_df = combine(train), combine(held)
    reference = ranking.fits[REFERENCE]
    burn_in, substeps = int(reference.options["burn_in"]), int(reference.options["substeps"])
    states = measured_states(train_df, held_df)

    def sq(m):
        return _normalized_sq(_kstep(m, held_df, ranking.horizon, burn_in, substeps), held_df,
                              reference.scale, states)

    valid = np.all(np.isfinite(sq(reference.model)), axis=1)
    out = np.where(np.isfinite(e := sq(model)), e, 100.0)
    out[~valid] = np.nan
    return out


def row_errors(c: Mapping) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The per-row terms of a case's three summary errors: ``(sq, episodes)``.

    ``sq["adopted"]``, ``sq["oracle"]``, ``sq["nominal"]``: ``[N x S]`` squared normalized
    held-out errors (rows of ``combine(c["held"])``, NaN where a row or state is not scored), each
    on the terms of its summary: ``sqrt(nanmean(sq[name]))`` is the row's ``error_adopted``
    (:func:`checked_error`: :func:`heldout_sq` of the calibrated model, or the ranking's terms
    for the uncalibrated fit), ``error_oracle`` (:func:`heldout_sq` of the oracle) and
    ``error_nominal`` (the ranking's ``nominal_error``: :func:`_ranking_sq`); ``episodes``:
    ``[N]`` each row's log. ``c``: :func:`rank_case`'s dict (or :func:`case_errors`'s, without
    the intervals). Raises ``ValueError`` when nothing was adopted.
    """
    r, held, size = c["ranking"], c["held"], c["size"]
    if r.adopted is None:
        raise ValueError(f"nothing adopted: {r.verdict}")
    cal = c.get("calibration")
    if np.isfinite(c.get("calibrated_error", math.nan)):
        adopted = heldout_sq(r, cal.model, held, size)
    else:
        adopted = _ranking_sq(r, r.fits[r.adopted].model, c["train"], held)
    sq = {"adopted": adopted, "oracle": heldout_sq(r, c["oracle_model"], held, size),
          "nominal": _ranking_sq(r, r.model, c["train"], held)}
    return sq, combine(held)["episode"].to_numpy()


def case_errors(effects: tuple, seed: int, noise: str, size: Mapping) -> dict:
    """:func:`row_errors` of a case, recomputed from its stored parameters (for a case whose row
    keeps the summary errors only): the logs generated again, the ranking and the same-drive
    calibration (the adopted model) made again, deterministic as :func:`rank_case` (the
    new-drive calibration, which gives only intervals, and the signatures are skipped).

    Returns ``{"hidden", "seed", "noise", "sq", "episodes", "error_adopted", "error_oracle",
    "error_nominal"}``, the three errors recomputed as the row's (``sqrt(nanmean(sq[name]))``).
    """
    effects = check_effects(effects)
    size = check_size(size)
    truth, nominal, g, ranking = _ranked(effects, int(seed), size, noise)
    c = {"ranking": ranking, "train": g.train, "held": g.heldout, "size": size,
         "oracle_model": g.oracle_model, "calibration": None, "calibrated_error": math.nan}
    both = calibrate_adopted(ranking, Chain.of_generated(g), n_boot=CALIBRATION_BOOT,
                             seed=int(seed), intervals=False)
    if both is not None and both[0].model is not None:
        c["calibration"] = both[0]
        c["calibrated_error"] = heldout_error(ranking, both[0].model, g.heldout, size)
    c["oracle"] = heldout_error(ranking, g.oracle_model, g.heldout, size)
    e_adopted, _ = checked_error(c)
    sq, episodes = row_errors(c)
    return {"hidden": effects[0] if effects else NOTHING, "seed": int(seed), "noise": noise,
            "sq": sq, "episodes": episodes, "error_adopted": float(e_adopted),
            "error_oracle": float(c["oracle"]), "error_nominal": float(ranking.nominal_error)}


def error_ratios(sq: Mapping[str, np.ndarray], episodes, *, block: int,
                 rng: np.random.Generator, n_boot: int = 2000,
                 level: float = 0.95) -> pd.DataFrame:
    """The two error ratios of the acceptance check, adopted / oracle and nominal / adopted,
    with paired block-bootstrap intervals (:mod:`drift.lab.bootstrap`).

    ``sq``: :func:`row_errors`'s arrays. The rows are cut into blocks of ``block`` rows inside
    each log (:func:`~drift.lab.bootstrap.blocks`); per block, each model's sum of squared
    errors and count of scored terms (each model on its own scored terms, so that a replicate
    drawing every block once gives the summary errors exactly); one draw of blocks
    (:func:`~drift.lab.bootstrap.draw_blocks`) for all three models, each replicate's errors by
    :func:`~drift.lab.bootstrap.resampled_rms`. Returns one row per ratio: ``model``,
    ``reference``, ``ratio`` (of the summary errors), ``lo``, ``hi`` (percentile interval at
    ``level``), ``blocks``, ``block``.
    """
    spans = blocks(np.asarray(episodes), int(block))
    starts = spans[:, 0]
    names = ("adopted", "oracle", "nominal")
    sums = np.column_stack([np.add.reduceat(np.nansum(np.asarray(sq[m], float), axis=1), starts)
                            for m in names])                                          # [B x 3]
    counts = np.column_stack([np.add.reduceat(np.isfinite(np.asarray(sq[m], float)).sum(axis=1)
                                              .astype(float), starts) for m in names])
    w = draw_blocks(len(spans), rng=rng, n_boot=int(n_boot))
    reps = resampled_rms(w, sums, counts)                                             # [n_boot x 3]
    point = np.sqrt(sums.sum(axis=0) / counts.sum(axis=0))
    tail = (1.0 - level) / 2.0
    rows = []
    for a, b in (("adopted", "oracle"), ("nominal", "adopted")):
        i, j = names.index(a), names.index(b)
        rr = reps[:, i] / reps[:, j]
        lo, hi = np.quantile(rr[np.isfinite(rr)], [tail, 1.0 - tail])
        rows.append({"model": a, "reference": b, "ratio": float(point[i] / point[j]),
                     "lo": float(lo), "hi": float(hi), "blocks": len(spans), "block": int(block)})
    return pd.DataFrame(rows)


def errors_to_data(e: dict) -> dict:
    """:func:`case_errors`'s dict as a data tree (its arrays stored as they are)."""
    return {**e, "sq": dict(e["sq"]), "episodes": np.asarray(e["episodes"])}


def errors_from_data(tree: dict) -> dict:
    """Inverse of :func:`errors_to_data`."""
    return {**tree, "sq": {k: np.asarray(v, float) for k, v in tree["sq"].items()},
            "episodes": np.asarray(tree["episodes"])}


def _errors_from_params(p: dict) -> dict:
    if p["hidden"] != {e: HIDDEN[e] for e in p["effects"]}:
        raise ValueError(f"the stored strengths {p['hidden']} are not today's {HIDDEN}")
    return case_errors(tuple(p["effects"]), int(p["seed"]), p["noise"], p["size"])


def stored_case_errors(effects: tuple, seed: int, noise: str, size: Mapping) -> dict:
    """:func:`case_errors`, stored (study ``lab_confusion_errors``, keyed as a case is): a
    re-run reads the per-row errors back instead of making the ranking again."""
    effects = check_effects(effects)
    noise = check_noise(noise)
    size = check_size(size)
    params = {"effects": list(effects), "seed": int(seed), "noise": noise, "size": size,
              "hidden": {e: HIDDEN[e] for e in effects}}
    return ERRORS.get(params, lambda: case_errors(effects, int(seed), noise, size))


def _errors_item(item) -> dict:
    return stored_case_errors(*item)


def error_intervals(rows, size: Mapping, *, jobs: int = 1, n_boot: int = 2000,
                    level: float = 0.95, progress: str | None = None
                    ) -> tuple[pd.DataFrame, list[dict]]:
    """The acceptance check's two error ratios of every row that adopted a model, with their
    intervals: ``(table, recomputed)``.

    For each such row (a :func:`run_case` row at ``size``), :func:`stored_case_errors` reads (or
    recomputes and stores) the per-row errors (``jobs`` processes) and :func:`error_ratios`
    bootstraps them in blocks of
    :func:`~drift.lab.bootstrap.block_rows` ``(horizon)`` rows, ``n_boot`` replicates, generator
    ``numpy.random.default_rng(seed)`` of the case's seed. ``table``: one row per case and ratio,
    :func:`error_ratios`'s columns with ``hidden``, ``seed``, ``noise`` and ``state`` (``"<hidden>
    seed <seed>"``, for :func:`~drift.lab.bootstrap.interval_text`); ``recomputed``:
    :func:`case_errors`'s dicts, in the order of the rows, to compare with the stored errors.
    """
    size = check_size(size)
    kept = [r for r in rows if r.get("adopted") is not None]
    items = [((r["hidden"],) if r["hidden"] != NOTHING else (), int(r["seed"]), r["noise"], size)
             for r in kept]
    recomputed = map_runs(_errors_item, items, jobs=jobs, progress=progress)
    tables = []
    for r, e in zip(kept, recomputed):
        t = error_ratios(e["sq"], e["episodes"], block=block_rows(size["horizon"]),
                         rng=np.random.default_rng(int(r["seed"])), n_boot=n_boot, level=level)
        t.insert(0, "state", f"{r['hidden']} seed {int(r['seed'])}")
        t.insert(0, "noise", r["noise"])
        t.insert(0, "seed", int(r["seed"]))
        t.insert(0, "hidden", r["hidden"])
        tables.append(t)
    cols = ["hidden", "seed", "noise", "state", "model", "reference", "ratio", "lo", "hi",
            "blocks", "block"]
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=cols)
    return table, recomputed


def case_signatures(c: Mapping):
    """Signatures of every library candidate of the case on its training logs."""
    cands = [n for n in CANDIDATES if n not in c["nominal"].effect_names]
    return signatures(c["nominal"], c["train"], cands, base_params=tuple(c["size"]["fit_params"]),
                      horizon=c["size"]["horizon"])


def partners(c: Mapping, effect: str) -> set[str]:
    """Candidates flagged as not separable from ``effect`` on the case's training logs."""
    return case_signatures(c).partners(effect)


def top_ranked(ranking) -> str:
    """The candidate ranked first (adopted first, then by held-out error)."""
    return str(ranking.table.iloc[0]["effect"])


def rank_problem(c: Mapping, effect: str, partner_set: set[str] | None = None) -> str | None:
    """None if ``effect`` ranks first (or an inseparable partner does) and something is adopted."""
    r = c["ranking"]
    top = top_ranked(r)
    if r.adopted is None:
        return f"{effect}: nothing adopted: {r.verdict}"
    if top != effect:
        flagged = partners(c, effect) if partner_set is None else partner_set
        if top not in flagged:
            return (f"{effect} hidden, {top} ranked first and is not flagged inseparable:\n"
                    f"{r.table[['effect', 'heldout_error', 'error_drop', 'delta_bic']]}")
    return None


def _interval_calibration(c: Mapping, effect: str):
    """The case's chain calibration (new drives) of ``effect``'s fit, or None (not calibrated)."""
    cal = c.get("interval")
    return cal if cal is not None and cal.fit is c["ranking"].fits[effect] else None


def main_fit(c: Mapping, effect: str):
    """(flat name, truth, fitted value, lower95, upper95) of ``effect``'s main parameter; the
    interval is the chain-calibrated one (new drives) where the case has it, else the fit's own."""
    name = MAIN[effect]
    res = c["ranking"].fits[effect]
    flat = f"{effect}.{name}"
    src = _interval_calibration(c, effect) or res
    return flat, HIDDEN[effect][name], res.values[flat], src.lower[flat], src.upper[flat]


def family_interval(c: Mapping, effect: str) -> tuple[float, float]:
    """(lower, upper) of ``effect``'s main parameter at :data:`FAMILY_LEVEL`: the chain-calibrated
    interval (new drives) where the case has it, else the fit's noise-only 95 % interval."""
    flat, _, _, lo, hi = main_fit(c, effect)
    cal = _interval_calibration(c, effect)
    if cal is not None:
        lower, upper = cal.interval(FAMILY_LEVEL)
        return lower[flat], upper[flat]
    return lo, hi


def parameter_problem(c: Mapping, effect: str) -> str | None:
    """None if the main parameter is fitted within 15 % of the truth (or the effect has none)."""
    if MAIN[effect] is None:
        return None
    flat, true, value, _, _ = main_fit(c, effect)
    if not abs(value - true) <= 0.15 * true:
        return f"{flat}: fitted {value:.4g}, truth {true}"
    return None


def interval_problem(c: Mapping, effect: str) -> str | None:
    """None if the main parameter's interval at :data:`FAMILY_LEVEL` contains the truth (or the
    effect has none)."""
    if MAIN[effect] is None:
        return None
    flat, true, _, lo, hi = main_fit(c, effect)
    flo, fhi = family_interval(c, effect)
    if not flo <= true <= fhi:
        res = c["ranking"].fits[effect]
        return (f"{flat}: simultaneous {FAMILY_LEVEL:.2%} interval [{flo:.4g}, {fhi:.4g}] misses "
                f"the truth {true} (95% [{lo:.4g}, {hi:.4g}]; noise-only "
                f"[{res.lower[flat]:.4g}, {res.upper[flat]:.4g}])")
    return None


def coverage_problem(rows, level: float = 0.95, alpha: float = 0.05) -> str | None:
    """None unless the 95 % intervals of ``rows`` (``covers``; rows without one are left out)
    miss the truth so often that a binomial test rejects their level at ``alpha``: ``m`` misses
    of ``n`` fail when ``P(X >= m) <= alpha`` for ``X ~ Binomial(n, 1 - level)`` (8 intervals:
    at most 2 misses; 24: at most 3)."""
    from scipy.stats import binom

    covers = [bool(r["covers"]) for r in rows if r.get("covers") is not None]
    n, m = len(covers), covers.count(False)
    if n == 0:
        return "no interval to check"
    p = float(binom.sf(m - 1, n, 1.0 - level)) if m > 0 else 1.0
    if p <= alpha:
        return (f"the {level:.0%} intervals miss the truth in {m} of {n} cases: P(>= {m} misses) "
                f"= {p:.3g} <= {alpha} at their level")
    return None


def error_problem(c: Mapping, effect: str) -> str | None:
    """None if the adopted model's held-out error (:func:`checked_error`) is within 10 % of the
    oracle's and 3 x below the nominal's."""
    r = c["ranking"]
    adopted = r.adopted
    if adopted is None:
        return f"{effect}: nothing adopted: {r.verdict}"
    e_adopted, which = checked_error(c)
    if not e_adopted <= 1.10 * c["oracle"]:
        return (f"{effect}: adopted {which} held-out error {e_adopted:.4g} vs oracle "
                f"{c['oracle']:.4g} (uncalibrated fit {r.errors[adopted]:.4g})")
    if not e_adopted * 3.0 <= r.nominal_error:
        return f"{effect}: adopted error {e_adopted:.4g}, nominal {r.nominal_error:.4g}: under 3x"
    return None


def case_row(c: Mapping, effects: tuple, seed: int, noise: str) -> dict:
    """The plain-data row of a case (module docstring, steps 2-4); see :func:`run_case`."""
    effects = check_effects(effects)
    r = c["ranking"]
    table = r.table.set_index("effect")
    hidden = effects[0] if effects else NOTHING
    sig = case_signatures(c)
    top = top_ranked(r)
    e_adopted, _ = checked_error(c)
    row: dict[str, Any] = {
        "hidden": hidden, "seed": int(seed), "noise": noise, "top": top, "adopted": r.adopted,
        "verdict": r.verdict, "library_incomplete": bool(r.library_incomplete),
        "error_adopted": float(e_adopted), "error_oracle": float(c["oracle"]),
        "error_fit": float(r.errors[r.adopted]) if r.adopted else math.nan,
        "error_nominal": float(r.nominal_error), "error_reference": float(r.errors[REFERENCE]),
        "ratio_to_oracle": float(e_adopted / c["oracle"]),
        "nominal_over_adopted": float(r.nominal_error / e_adopted),
        "top_drop": float(table.loc[top, "error_drop"]),
        "identifiable": {str(k): float(v) for k, v in zip(sig.table["effect"], sig.table["identifiable"])},
        "main": None, "truth": math.nan, "value": math.nan, "lower": math.nan, "upper": math.nan,
        "rel_error": math.nan, "covers": None, "lower_family": math.nan,
        "upper_family": math.nan, "covers_family": None,
        "noise_lower": math.nan, "noise_upper": math.nan,
        "covers_noise": None, "bias": math.nan, "corrected": math.nan, "calibration": None,
        "partners": [], "similarity": {},
        "hidden_rank": None, "hidden_drop": math.nan, "hidden_drop_lower95": math.nan,
        "hidden_delta_bic": math.nan, "hidden_passes": None,
        "ranks_first": None, "parameter_ok": None, "interval_ok": None, "error_ok": None,
        "adopts_nothing": None, "problems": [],
    }
    if not effects:
        row["adopts_nothing"] = r.adopted is None
        if r.adopted is not None:
            row["problems"] = [f"nothing hidden, adopted {r.adopted}: {r.verdict}"]
        return row
    flagged = sig.partners(hidden)
    row["partners"] = sorted(flagged)
    row["similarity"] = {str(b): float(sig.similarity.loc[hidden, b]) for b in sig.similarity.columns
                         if b != hidden}
    row["hidden_rank"] = int(table.loc[hidden, "rank"])
    row["hidden_drop"] = float(table.loc[hidden, "error_drop"])
    row["hidden_drop_lower95"] = float(table.loc[hidden, "drop_lower95"])
    row["hidden_delta_bic"] = float(table.loc[hidden, "delta_bic"])
    row["hidden_passes"] = bool(table.loc[hidden, "passes"])
    if MAIN[hidden] is not None:
        flat, true, value, lo, hi = main_fit(c, hidden)
        row.update(main=flat, truth=float(true), value=float(value), lower=float(lo),
                   upper=float(hi), rel_error=float((value - true) / true),
                   covers=bool(lo <= true <= hi))
        flo, fhi = family_interval(c, hidden)
        row.update(lower_family=float(flo), upper_family=float(fhi),
                   covers_family=bool(flo <= true <= fhi))
        res = r.fits[hidden]
        row.update(noise_lower=float(res.lower[flat]), noise_upper=float(res.upper[flat]),
                   covers_noise=bool(res.lower[flat] <= true <= res.upper[flat]))
        cal, inter = c.get("calibration"), c.get("interval")
        if cal is not None and cal.fit is res:
            row.update(bias=float(cal.bias[flat]), corrected=float(cal.corrected[flat]),
                       calibration=f"same drives: {cal.health}; new drives: "
                                   f"{inter.health if inter is not None else 'none'}")
    problems = {"ranks_first": rank_problem(c, hidden, flagged),
                "parameter_ok": parameter_problem(c, hidden),
                "interval_ok": interval_problem(c, hidden),
                "error_ok": error_problem(c, hidden)}
    for k, p in problems.items():
        row[k] = p is None
    row["problems"] = [p for p in problems.values() if p is not None]
    return row


def _compute_row(effects, seed, noise, size) -> dict:
    t0 = time.perf_counter()
    c = rank_case(effects, seed, size, noise)
    row = case_row(c, effects, seed, noise)
    row["seconds"] = time.perf_counter() - t0
    return row


def run_case(effects: tuple, seed: int, noise: str, size: dict) -> dict:
    """One case: generate, rank, score; a plain-data row (stored: :data:`CASE`, committed).

    Row keys: ``hidden`` (effect name or :data:`NOTHING`), ``seed``, ``noise``, ``top`` (ranked
    first), ``adopted`` (or None), ``verdict``; the main parameter ``main`` (flat name or None),
    ``truth``, ``value``, ``lower``, ``upper`` (95 %, calibrated through the chain with new
    drives), ``rel_error``, ``covers``; ``lower_family``, ``upper_family``, ``covers_family``
    (the same interval at :data:`FAMILY_LEVEL`, which ``interval_ok`` checks); ``noise_lower``,
    ``noise_upper``, ``covers_noise``
    (the fit's noise-only interval), ``bias`` (the estimator's bias at the fit for this drive,
    from the same-drive calibration), ``corrected`` (bias-corrected value, as in the calibrated
    model), ``calibration`` (the two calibrations' health, None without them); held-out errors
    ``error_adopted`` (the lab's result: the adopted model calibrated through the chain),
    ``error_fit`` (the adopted fit's model, uncalibrated), ``error_oracle``, ``error_nominal``,
    ``error_reference`` (re-fit only) and
    ``ratio_to_oracle``, ``nominal_over_adopted``; the checks :data:`CHECKS` (booleans, None
    where they do not apply: every check in the null case, the parameter checks of an effect
    without one) and ``adopts_nothing`` (null case only), ``problems`` (the failed checks in
    words); why: ``partners`` (flagged inseparable from the hidden effect), ``similarity``
    (candidate -> cosine with the hidden effect), ``identifiable`` (candidate -> fraction),
    ``hidden_rank``, ``hidden_drop``, ``hidden_drop_lower95``, ``hidden_delta_bic``,
    ``hidden_passes`` (the hidden effect passed the adoption rule), ``top_drop``;
    ``seconds`` (compute time of the case when it was first run).
    """
    effects = check_effects(effects)
    noise = check_noise(noise)
    size = check_size(size)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    params = {"effects": list(effects), "seed": int(seed), "noise": noise, "size": size,
              "hidden": {e: HIDDEN[e] for e in effects}}
    return CASE.get(params, lambda: _compute_row(effects, int(seed), noise, size))


def row_to_data(row: dict) -> dict:
    """A case's row as a data tree: it is plain data already (lists for its tuples)."""
    return dict(row)


def row_from_data(tree: dict) -> dict:
    """Inverse of :func:`row_to_data`."""
    return dict(tree)


def _case_from_params(p: dict) -> dict:
    if p["hidden"] != {e: HIDDEN[e] for e in p["effects"]}:
        raise ValueError(f"the stored strengths {p['hidden']} are not today's {HIDDEN}")
    return _compute_row(tuple(p["effects"]), int(p["seed"]), p["noise"], p["size"])


#: numerics version of a case: bump it when a change alters a row's numbers (a change that alters
#: none keeps the committed cases; docs/results-store.md).
NUMERICS = "1"
#: the stored cases (committed, ``data/results/``), keyed by effects, seed, noise and size; the
#: canary is one case at the notebook's smoke size; ``seconds`` (a measured time) is not compared.
CASE = Study("lab_confusion_case", NUMERICS, row_to_data, row_from_data,
             compute=_case_from_params, store="results", depends=DEPENDS,
             canaries=({"effects": ["servo_lag"], "seed": 0, "noise": "low",
                        "size": {"n_train": 2, "n_held": 1, "duration_s": 10.0, "horizon": 5,
                                 "fit_params": ["tire_d_rear"]},
                        "hidden": {"servo_lag": HIDDEN["servo_lag"]}},),
             volatile=("seconds",))
#: the per-row held-out errors of a stored case (:func:`case_errors`), for the error claims'
#: intervals; keyed as the case; the canary is the case's canary.
ERRORS = Study("lab_confusion_errors", NUMERICS, errors_to_data, errors_from_data,
               compute=_errors_from_params, store="results", depends=DEPENDS,
               canaries=CASE.canaries)


def _run_item(item) -> dict:
    return run_case(*item)


def run_cases(effects_list: Iterable, seeds: Iterable[int], noises: Iterable[str], size: dict,
              jobs: int = 1, progress: str | None = None) -> list[dict]:
    """:func:`run_case` over ``effects_list`` x ``seeds`` x ``noises`` (``jobs`` processes).

    ``effects_list``: hidden-effect tuples (``()``: the null case; a name: that effect alone).
    Rows in the order noise, seed, effects.
    """
    effects_list = [check_effects(e) for e in effects_list]
    seeds, noises = list(seeds), [check_noise(n) for n in noises]
    for what, v in (("effects_list", effects_list), ("seeds", seeds), ("noises", noises)):
        if not v:
            raise ValueError(f"{what} is empty")
    size = check_size(size)
    items = [(e, s, n, size) for n in noises for s in seeds for e in effects_list]
    return map_runs(_run_item, items, jobs=jobs, progress=progress)


# --- tables ------------------------------------------------------------------------------------

def _frame(rows) -> pd.DataFrame:
    rows = list(rows)
    if not rows:
        raise ValueError("no rows")
    need = {"hidden", "noise", "top", "adopted", "seed"}
    for r in rows:
        if not isinstance(r, Mapping) or not need <= set(r):
            raise ValueError(f"a row must be a mapping with the keys {sorted(need)} (run_case's), "
                             f"got {r!r:.200}")
    return pd.DataFrame(rows)


def _order(labels) -> list[str]:
    known = [e for e in HIDDEN if e in labels]
    return known + sorted(x for x in labels if x not in HIDDEN and x != NOTHING) + \
        ([NOTHING] if NOTHING in labels else [])


def confusion(rows, noise: str, by: str = "top") -> pd.DataFrame:
    """Counts of hidden effect (index) x the candidate ranked first (``by="top"``) or adopted
    (``by="adopted"``, :data:`NOTHING` when none), over the rows at ``noise``.

    Columns: every hidden effect of those rows (so that the diagonal is complete), then any
    other pick; for ``by="adopted"`` also :data:`NOTHING`.
    """
    noise = check_noise(noise)
    if by not in ("top", "adopted"):
        raise ValueError(f"by must be 'top' or 'adopted', got {by!r}")
    df = _frame(rows)
    df = df[df["noise"] == noise]
    if df.empty:
        raise ValueError(f"no row at noise {noise!r}")
    picked = df[by].fillna(NOTHING).astype(str)
    hidden = df["hidden"].astype(str)
    rows_order = _order(set(hidden))
    cols = _order(set(hidden) - {NOTHING} | set(picked) | ({NOTHING} if by == "adopted" else set()))
    table = pd.crosstab(hidden, picked).reindex(index=rows_order, columns=cols, fill_value=0)
    table.index.name, table.columns.name = "hidden", by
    return table.astype(int)


def mixups(rows) -> pd.DataFrame:
    """The off-diagonal entries of :func:`confusion`, with why: which pairs get mixed up.

    One row per (noise, kind, hidden, picked): ``kind`` ``"top"`` (another candidate ranked
    first; null cases are left out, nothing can rank first "correctly" there) or ``"adopted"``
    (another effect or nothing adopted, or something adopted with nothing hidden); ``count``,
    ``seeds``; ``similarity`` (mean cosine of the two projected signatures on the training
    logs), ``flagged_inseparable`` (in any of those cases), ``identifiable`` (mean identifiable
    fraction of the hidden effect: 0 when re-fitting the base parameters absorbs it),
    ``hidden_drop``, ``picked_drop`` (mean held-out error drops), ``manoeuvre`` (what would
    separate the pair) and ``reason`` in words.
    """
    df = _frame(rows)
    out = []
    for kind in ("top", "adopted"):
        picked = df[kind].where(df[kind].notna(), NOTHING).astype(str)
        off = df[(picked != df["hidden"]) & ~((kind == "top") & (df["hidden"] == NOTHING))]
        for (noise, hidden, pick), g in off.assign(_pick=picked[off.index]).groupby(
                ["noise", "hidden", "_pick"], sort=False):
            out.append(_mixup(kind, noise, hidden, pick, g))
    cols = ["noise", "kind", "hidden", "picked", "count", "seeds", "similarity",
            "flagged_inseparable", "identifiable", "hidden_drop", "picked_drop", "manoeuvre",
            "reason"]
    res = pd.DataFrame(out, columns=cols)
    return res.sort_values(["noise", "kind", "count"], ascending=[False, False, False],
                           kind="stable").reset_index(drop=True)


def _mean(values) -> float:
    vals = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def _mixup(kind, noise, hidden, pick, g: pd.DataFrame) -> dict:
    recs = g.to_dict("records")
    sim = _mean(r.get("similarity", {}).get(pick) for r in recs) \
        if hidden != NOTHING and pick != NOTHING else math.nan
    flagged = any(pick in (r.get("partners") or []) for r in recs)
    ident = _mean(r.get("identifiable", {}).get(hidden) for r in recs)
    h_drop = _mean(r.get("hidden_drop") for r in recs)
    # the adopted candidate is always ranked first, so ``top_drop`` is the pick's drop
    p_drop = _mean(r.get("top_drop") for r in recs) if pick != NOTHING else math.nan
    if hidden == NOTHING:
        manoeuvre = ""
        reason = (f"nothing hidden, yet {pick} passed the adoption rule "
                  f"(held-out drop {_mean(r.get('top_drop') for r in recs):.1%})")
    elif pick == NOTHING:
        manoeuvre = ""
        reason = (f"no candidate passed the adoption rule: the hidden effect's held-out drop "
                  f"{h_drop:.1%} (lower 95 % {_mean(r.get('hidden_drop_lower95') for r in recs):.1%}"
                  f", dBIC {_mean(r.get('hidden_delta_bic') for r in recs):.3g}); "
                  f"identifiable fraction {ident:.2f}")
    else:
        manoeuvre = separating_manoeuvre(hidden, pick)
        if flagged:
            why = f"flagged inseparable on these logs (signature cosine {sim:+.2f})"
        elif abs(sim) >= 0.5:
            why = f"similar signatures (cosine {sim:+.2f}, under the 0.9 flag)"
        else:
            why = f"signatures differ (cosine {sim:+.2f})"
        reason = (f"{why}; held-out drop {pick} {p_drop:.1%} vs {hidden} {h_drop:.1%}; "
                  f"{hidden}'s identifiable fraction {ident:.2f}")
        if h_drop > p_drop and not any(r.get("hidden_passes") for r in recs):
            # the adopted candidate is ranked first even when the hidden effect predicts better
            reason += (f"; {hidden} predicted better but failed the adoption rule (drop lower "
                       f"95 % {_mean(r.get('hidden_drop_lower95') for r in recs):.1%}, dBIC "
                       f"{_mean(r.get('hidden_delta_bic') for r in recs):.3g})")
    return {"noise": noise, "kind": kind, "hidden": hidden, "picked": pick, "count": len(recs),
            "seeds": sorted(int(r["seed"]) for r in recs), "similarity": sim,
            "flagged_inseparable": flagged, "identifiable": ident, "hidden_drop": h_drop,
            "picked_drop": p_drop, "manoeuvre": manoeuvre, "reason": reason}


def cases_table(rows) -> pd.DataFrame:
    """The rows as a flat table (scalars only: the per-candidate dicts left out, lists joined)."""
    df = _frame(rows)
    df = df.drop(columns=[c for c in ("similarity", "identifiable") if c in df.columns])
    for col in ("partners", "problems"):
        if col in df.columns:
            df[col] = df[col].map(lambda v: "; ".join(v) if isinstance(v, (list, tuple)) else v)
    df["adopted"] = df["adopted"].fillna(NOTHING)
    return df


def check_summary(rows) -> pd.DataFrame:
    """Per noise level: how many cases pass each check (of those where it applies)."""
    df = _frame(rows)
    out = []
    for noise, g in df.groupby("noise", sort=False):
        rec = {"noise": noise, "cases": len(g)}
        for k in CHECKS + ("adopts_nothing",):
            vals = g[k].dropna() if k in g else pd.Series([], dtype=object)
            rec[k] = f"{int(vals.astype(bool).sum())}/{len(vals)}"
        out.append(rec)
    return pd.DataFrame(out)
