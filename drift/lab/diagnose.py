"""Diagnose a vehicle model on measured logs, as one library call: :func:`diagnose` returns a
frozen :class:`Diagnosis`, and :func:`write_outputs` writes the report, the tables, the
figures and ``final_model.json`` from it (``drift diagnose``, :mod:`drift.lab.cli`, is these
two calls behind its arguments).

Inputs: the logs (file paths, or pieces already loaded, or a :class:`~drift.lab.logset.LogSet`
already split: :func:`drift.lab.logset.select_logs`), the model (a :class:`~drift.vehicle.Model`,
a built-in name of :data:`MODELS` or a model file of :mod:`drift.lab.model_io`), the held-out
logs (names or paths; default the last third) and the :class:`Options` (those of the command
line: candidates, re-fitted parameters, greedy loop, region, refit-adopted, fit budget, result
store, calibration).

Steps of :func:`diagnose` (the writers' numbers follow them):

1. the ranking of the candidate effects through the result store
   (:func:`drift.lab.store.stored_greedy`: one round, or the greedy loop with
   ``Options.greedy``; the "mis-set, not missing" candidates ``refit:<effect>`` unless
   ``Options.misset`` is False);
2. the final model: the last adopted one, else the re-fitted reference of the last round;
3. with ``Options.calibrate``, the adopted fit calibrated through the logs' data chain
   (:mod:`drift.lab.calibrate`);
4. the held-out predictions of persistence, the model given (nominal and re-fitted), the
   adopted model and the calibrated one, at 1, 5, 10, 20 steps (and the horizon);
5. per round, which candidate helps where: each hypothesis's held-out error and its drop in
   each driving region (forward, braking, reverse, at rest, all), with paired block-bootstrap
   intervals (:func:`drift.lab.regions.candidates_by_region`).

:func:`write_outputs` writes into a directory: ``report.md`` (its first screen: the verdict,
the held-out error of the reference against the adopted model, the operating region of the
largest residual and the driving region where the final model's residual is largest; then every
round with its table of which candidate helps where, :func:`report_text`), ``ranking.csv``,
``regions.csv``,
``final_model.json``, ``model_card.md``, ``rounds/``, ``calibration.csv`` and the comparison's
tables and figures (:func:`drift.lab.report.comparison_report`); every file atomic. The library
prints nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from drift.lab.logset import INCLUDED_FLAGS, LogSet, left_out_text, select_logs

MODELS = ("sigma_s", "sigma_c", "sigma_rw", "bare")
#: re-fitted too, by default, for a model file that is new (not written by ``drift diagnose``):
#: the steering gains and the CoM position along the wheelbase (``lr`` stays: the wheelbase
#: changes with ``lf``), which a new car's file rarely has right.
NEW_MODEL_FIT = ("steer_left", "steer_right", "lf")
#: the name a diagnose output directory's manifest gives its command.
COMMAND = "drift diagnose"


def make_model(name: str):
    """The named model (Σs, Σc's nominal model, Σrw's nominal model, the bare single track) or
    the model of a model file (:func:`drift.lab.model_io.load_model`; a stochastic world's
    nominal model)."""
    from drift.vehicle import Model, sigma_c, sigma_s

    if name not in MODELS and (Path(name).suffix == ".json" or Path(name).exists()):
        from drift.lab.model_io import load_model
        from drift.vehicle.worlds import NoisyModel

        model = load_model(name)
        return model.model if isinstance(model, NoisyModel) else model

    if name == "sigma_s":
        return sigma_s()
    if name == "sigma_c":
        return sigma_c().model
    if name == "sigma_rw":
        from drift.simcar import sigma_rw

        return sigma_rw().model
    if name == "bare":
        return Model()
    raise ValueError(f"unknown model {name!r}: not a built-in ({', '.join(MODELS)}) and not a "
                     f"model file (drift.lab.model_io JSON)")


def is_new_model_file(name: str) -> bool:
    """Whether ``--model`` is a model file not written by ``drift diagnose`` (a new car's)."""
    import json

    if name in MODELS:
        return False
    try:
        source = json.loads(Path(name).read_text(encoding="utf-8")).get("source", "")
    except (OSError, ValueError, AttributeError):
        return True
    return not str(source).startswith(COMMAND)

def model_label(name: str) -> str:
    """The name the report gives a model argument: a built-in's name, a model file's file name."""
    return name if name in MODELS else Path(name).name


def default_fit_params(name: str | None) -> tuple[str, ...]:
    """The parameters re-fitted with every candidate by default: :data:`drift.lab.fit.DEFAULT_BASE`,
    with :data:`NEW_MODEL_FIT` for a model file not written by ``drift diagnose``."""
    from drift.lab.fit import DEFAULT_BASE

    return DEFAULT_BASE + (NEW_MODEL_FIT if name is not None and is_new_model_file(name) else ())


def resolve_candidates(names: Sequence[str] | None, model, misset: bool = True) -> list | None:
    """The candidate effects ``names`` (None: the default, every library effect not in the
    model) as :func:`drift.lab.store.stored_greedy` takes them, each checked against the model
    (``refit:<effect>`` of one of its own effects with parameters; a library effect it lacks);
    ``ValueError`` when nothing would be ranked."""
    from drift.lab.rank import MISSET, misset_candidates
    from drift.vehicle import EFFECTS, get_effect

    have = list(model.effect_names)
    candidates, seen = None, set()
    if names is not None:
        candidates = []
        for n in names:
            if n in seen:
                raise ValueError(f"--effects names {n!r} twice")
            seen.add(n)
            if n.startswith(MISSET):
                own = n[len(MISSET):]
                if own not in have:
                    raise ValueError(f"--effects {n}: {own!r} is not an effect of the model "
                                     f"(its effects: {', '.join(have) or 'none'}); refit: "
                                     f"re-fits one of them")
                if not model.effect(own).effect.params:
                    raise ValueError(f"--effects {n}: the effect {own!r} has no parameters to "
                                     f"re-fit")
                candidates.append(n)
                continue
            e = get_effect(n)
            if e.name in have:
                raise ValueError(f"--effects {n}: the model has this effect already (its "
                                 f"effects: {', '.join(have)}); {MISSET}{n} re-fits it")
            candidates.append(e)
    pool = ([e for name, e in EFFECTS.items() if name not in have] if candidates is None
            else candidates)
    if not pool and (not misset or not misset_candidates(model)):
        raise ValueError(f"no candidate effect to rank: the model has every effect given "
                         f"(its effects: {', '.join(have) or 'none'})"
                         + ("; none of them has parameters to re-fit" if misset else ""))
    return candidates


@dataclass(frozen=True)
class Options:
    """What a diagnosis does (the command line's options; None: the lab's default).

    ``candidates``: effect names (``refit:<effect>`` among them) or effects, None: every library
    effect not in the model; ``fit_params``: re-fitted with every candidate (None:
    :func:`default_fit_params`); ``misset``: rank the ``refit:<effect>`` candidates too;
    ``greedy``, ``max_rounds``: the greedy loop and its round limit (one round without it);
    ``refit_adopted``: re-fit the parameters of the effects adopted in earlier rounds jointly
    with the later rounds' (default True, :func:`drift.lab.rank.greedy`); ``horizon``: scoring and
    fitting horizon (control steps); ``n_starts``, ``max_nfev``, ``stride``: the fit budget;
    ``n_boot``: bootstrap resamples of the held-out rows; ``store``: the result store
    (:func:`drift.cache.cache_dir`'s ``"user"``, ``"cache"``, ``"results"``; None: off);
    ``calibrate``: bootstrap replicates of the calibration through the data chain (None: none);
    ``region``, ``include_flagged``: the logs' rows kept (:func:`drift.lab.logset.select_logs`,
    when the logs are not yet a :class:`~drift.lab.logset.LogSet`); ``progress``: a progress bar
    on a terminal (shown, not data)."""

    candidates: Sequence | None = None
    fit_params: Sequence[str] | None = None
    misset: bool = True
    greedy: bool = False
    max_rounds: int = 4
    refit_adopted: bool = True
    horizon: int | None = None
    n_starts: int | None = None
    max_nfev: int | None = None
    stride: int | None = None
    n_boot: int = 200
    store: str | None = "user"
    calibrate: int | None = None
    region: str | None = None
    include_flagged: str | Sequence[str] = INCLUDED_FLAGS
    progress: bool = False


@dataclass(frozen=True)
class Diagnosis:
    """Result of :func:`diagnose`: everything the report, the tables, the figures and
    ``final_model.json`` are written from (:func:`write_outputs`).

    ``label``: the model given as the report names it; ``model``: the model given;
    ``fit_params``: re-fitted with every candidate; ``logs``: the
    :class:`~drift.lab.logset.LogSet` (training and held-out logs, rows left out as flagged or
    outside the region); ``states``: the measured states, fitted and scored; ``options``;
    ``rankings``: one :class:`~drift.lab.rank.Ranking` per round; ``adopted``: the adopted
    effects in order; ``final_model``: the last adopted model, else the re-fitted reference of
    the last round; ``horizons``, ``predictions``: the held-out predictions (model name ->
    horizon -> table, :mod:`drift.lab.compare`'s contract); ``calibration``, ``interval``: the
    calibration of the adopted fit (same drives, new drives) or None; ``source``: what
    ``final_model.json`` names as its source; ``regions``: per round, which candidate helps
    where (:func:`drift.lab.regions.candidates_by_region`: every hypothesis's held-out error
    and drop by driving region, with intervals)."""

    label: str
    model: Any
    fit_params: tuple[str, ...]
    logs: LogSet
    states: tuple[str, ...]
    options: Options
    rankings: tuple
    adopted: tuple[str, ...]
    final_model: Any
    horizons: tuple[int, ...]
    predictions: Mapping[str, Mapping]
    calibration: Any = None
    interval: Any = None
    source: str = ""
    regions: tuple = ()

    @property
    def held_all(self):
        """The held-out logs as one tidy table."""
        import pandas as pd

        return pd.concat([d for _, d in self.logs.held], ignore_index=True)

    @property
    def calibrated(self) -> bool:
        """Whether a calibration through the data chain was asked for."""
        return self.options.calibrate is not None

    @property
    def adopting(self):
        """The ranking of the round whose adoption the calibration took (the last adopting
        round, else the first)."""
        return ([r for r in self.rankings if r.adopted] or [self.rankings[0]])[-1]

    @property
    def what(self) -> str:
        """The final model in words: the model given and the effects adopted."""
        return (f"{self.label} + {' + '.join(self.adopted)}" if self.adopted
                else f"{self.label}, re-fitted (nothing adopted)")

    @property
    def verdict(self) -> str:
        """The last round's verdict."""
        return self.rankings[-1].verdict

    @property
    def stop(self) -> str:
        """Why the loop stopped."""
        last = self.rankings[-1]
        if not self.options.greedy:
            return "Stop: one round (no --greedy)."
        if last.adopted is None:
            return f"Stop after round {len(self.rankings)}: {last.verdict}"
        return f"Stop after round {len(self.rankings)}: no candidate left or the round limit reached"

    def round_tables(self) -> list:
        """Per round, the ranking's table in the columns ``ranking.csv`` keeps (with ``round``)."""
        keep = ("effect", "rank", "heldout_error", "error_drop", "drop_lower95", "drop_upper95",
                "delta_bic", "delta_aicc", "rank_first_freq", "adopted", "plausible", "health",
                "parameters", "stand_in", "flags")
        tables = []
        for i, r in enumerate(self.rankings):
            t = r.table[[c for c in keep if c in r.table.columns]].copy()
            t.insert(0, "round", i + 1)
            tables.append(t)
        return tables

    def ranking_table(self):
        """``ranking.csv``: one row per round and candidate."""
        import pandas as pd

        return pd.concat(self.round_tables(), ignore_index=True)

    def region_table(self):
        """``regions.csv``: one row per round, hypothesis and driving region (None without)."""
        import pandas as pd

        if not self.regions:
            return None
        return pd.concat([t.assign(round=i + 1)[["round", *t.columns]]
                          for i, t in enumerate(self.regions)], ignore_index=True)

    def calibration_table(self):
        """``calibration.csv`` (None without a calibrated fit)."""
        return None if self.calibration is None else calibration_table(self.interval,
                                                                        self.calibration)


def _greedy_options(options: Options, fit_params: tuple[str, ...]) -> tuple[dict, int]:
    """The keyword options of :func:`drift.lab.store.stored_greedy` (the stored loop's key is
    made of them: an option left at the default is not passed) and the round limit."""
    kw = {"fit_params": fit_params, "n_boot": int(options.n_boot)}
    if options.horizon is not None:
        kw["horizon"] = int(options.horizon)
    fit_options = {k: int(v) for k, v in (("n_starts", options.n_starts),
                                          ("max_nfev", options.max_nfev),
                                          ("stride", options.stride)) if v is not None}
    for k, v in fit_options.items():
        if v < 1:
            raise ValueError(f"--{k.replace('_', '-').replace('n-starts', 'starts')} must be at "
                             f"least 1, got {v}")
    if fit_options:
        kw["fit_options"] = fit_options
    if options.greedy:
        # the loop's key has it only where it changes the loop (drift.lab.store.loop_key_options)
        kw["refit_adopted"] = bool(options.refit_adopted)
    rounds = int(options.max_rounds) if options.greedy else 1
    if rounds < 1:
        raise ValueError(f"--max-rounds must be at least 1, got {rounds}")
    return kw, rounds


def diagnose(logs, model, heldout: Sequence[str] | None = None, options: Options = Options(), *,
             label: str | None = None, fmt=None) -> Diagnosis:
    """Rank the effects missing from ``model`` on ``logs`` and arrive at a final model.

    Parameters
    ----------
    logs : dataset paths (tidy datasets, raw logs, pieces ``LOG@START:STOP``), or logs already
        loaded ``[(name, tidy DataFrame)]``, or a :class:`~drift.lab.logset.LogSet` already
        split (then ``heldout``, ``options.region`` and ``options.include_flagged`` are its).
    model : a :class:`~drift.vehicle.Model`, a built-in name (:data:`MODELS`) or a model file.
    heldout : the held-out logs (names or paths, ``dataset.csv#2``, ``run.csv@10:``); default
        the last third.
    options : :class:`Options`.
    label : the model's name in the report (default: the built-in's or the file's name, else
        ``"model"``).
    fmt : the :class:`~drift.logs.LogFormat` of raw logs (default DART).

    Returns the :class:`Diagnosis` (steps in the module docstring). ``ValueError`` for bad
    input, naming the file and the problem.
    """
    import numpy as np
    import pandas as pd

    from drift.lab.baselines import persistence
    from drift.lab.predict import predict
    from drift.lab.rank import REFERENCE, measured_states
    from drift.lab.regions import candidates_by_region
    from drift.lab.store import stored_greedy

    name = model if isinstance(model, (str, Path)) else None
    if name is not None:
        model = make_model(str(name))
    label = label or (model_label(str(name)) if name is not None else "model")
    fit_params = tuple(options.fit_params or default_fit_params(None if name is None else str(name)))
    candidates = (None if options.candidates is None else
                  resolve_candidates([c for c in options.candidates if isinstance(c, str)], model,
                                     options.misset)
                  if all(isinstance(c, str) for c in options.candidates)
                  else list(options.candidates))
    if not isinstance(logs, LogSet):
        logs = select_logs(list(logs), heldout, fmt=fmt, wheel_radius=model.params.wheel_radius,
                           include_flagged=options.include_flagged, region=options.region,
                           calibrate=options.calibrate is not None)
    if options.calibrate is not None and logs.chain is None:
        raise ValueError("--calibrate needs the logs' data chain (LogSet.chain)")
    kw, rounds = _greedy_options(options, fit_params)
    horizons = tuple(sorted({1, 5, 10, 20} | ({int(options.horizon)} if options.horizon else set())))
    train_df = [d for _, d in logs.train]
    held_all = pd.concat([d for _, d in logs.held], ignore_index=True)
    states = measured_states(pd.concat(train_df, ignore_index=True), held_all)

    # 1. the ranking (one round without greedy: the greedy loop's first round and its adoption)
    history = stored_greedy(model, train_df, [d for _, d in logs.held], candidates,
                            misset=options.misset, max_rounds=rounds, store=options.store,
                            progress=options.progress, **kw)
    rankings = tuple(history.rankings)
    if not rankings:
        raise ValueError("no candidate effect left to rank (every one given is in the model)")
    adopted = tuple(history.adopted)
    # 2. the final model: the last adopted one, else the re-fitted reference of the last round
    final = history.model if adopted else None
    final_model = final if final is not None else rankings[-1].fits[REFERENCE].model
    # 3. the calibration of the adopted fit
    calibration = interval = None
    if options.calibrate is not None:
        from drift.lab.calibrate import calibrate_adopted

        adopting = ([r for r in rankings if r.adopted] or [rankings[0]])[-1]
        both = calibrate_adopted(adopting, logs.chain, n_boot=options.calibrate)
        if both is not None:
            calibration, interval = both
    # 4. the held-out predictions
    reference = rankings[0].fits[REFERENCE].model
    preds = {"persistence": persistence(held_all, (*horizons, "free"), states=states),
             f"{label} (nominal, before re-fit)": predict(model, held_all, horizons),
             f"{label} (re-fit)": predict(reference, held_all, horizons)}
    if final is not None:
        preds[f"+ {' + '.join(adopted)}"] = predict(final, held_all, horizons)
    if calibration is not None:
        preds[f"+ {' + '.join(adopted)} (calibrated)"] = predict(calibration.model, held_all,
                                                                 horizons)
    # 5. which candidate helps where: every round's hypotheses by driving region
    regions = tuple(candidates_by_region(r, train_df, [d for _, d in logs.held],
                                         rng=np.random.default_rng(i), n_boot=int(options.n_boot))
                    for i, r in enumerate(rankings))
    datasets = logs.datasets or tuple(n for n, _ in (*logs.train, *logs.held))
    source = f"{COMMAND} {' '.join(Path(p).name for p in datasets)}"
    return Diagnosis(label, model, fit_params, logs, states, options, rankings, adopted,
                     final_model, horizons, preds, calibration, interval, source, regions)


def calibration_table(interval, calibration):
    """One row per parameter: the fit, the corrected value (same drives), the 95 % interval (new
    drives), the fit's noise-only interval and the bias (same drives)."""
    import pandas as pd

    t = interval.table()
    return pd.DataFrame({"parameter": list(t.index), "value": t["value"].to_numpy(),
                         "corrected": [calibration.corrected[n] for n in t.index],
                         "lower95": t["lower95"].to_numpy(), "upper95": t["upper95"].to_numpy(),
                         "noise_lower95": t["noise_lower95"].to_numpy(),
                         "noise_upper95": t["noise_upper95"].to_numpy(),
                         "bias": [calibration.bias[n] for n in t.index]})


#: what the report says about the held-out error's unit.
ERROR_UNIT = ("`heldout_error` is the normalized k-step prediction error E, dimensionless: each "
              "measured state's error is divided by that state's standard deviation over the "
              "training logs ({scales}), then the RMS is taken over the held-out rows and the "
              "states; `error_drop` = 1 - E_candidate / E_reference, `delta_bic` the change of "
              "the training BIC (negative: better after paying for the parameters).")


def display_path(path) -> str:
    """A path as a report shows it: relative to the project checkout when inside it (a report
    committed with the project names no machine's directories), ``~/...`` under the user's home,
    else as it is."""
    from drift.paths import REPO_ROOT

    p = Path(path).resolve()
    for base, prefix in ((Path(REPO_ROOT).resolve(), ""), (Path.home().resolve(), "~/")):
        try:
            return prefix + p.relative_to(base).as_posix()
        except ValueError:
            continue
    return str(p)


def store_text(store: str | None) -> str:
    """The report's sentence on where the rankings are kept (:func:`drift.cache.cache_dir`)."""
    from drift.cache import cache_dir

    where = None if store is None else cache_dir(store)
    if where is None:
        return "Result store: off (every ranking computed, nothing kept)."
    return (f"Result store: `{display_path(where)}` (--result-store {store}; every round's ranking is kept "
            f"there, so the same inputs give it back at once; $DRIFT_CACHE moves it).")


def first_screen(rankings) -> str:
    """The report's table of the rounds, for its first screen: per round the model ranked from,
    the adopted effect, the held-out error before and after it, and every candidate whose fitted
    values are outside their plausible range (the ones among them that passed the adoption rule
    are the report's "Stand-ins, not adopted" line, :func:`drift.lab.rank.stand_ins`)."""
    import pandas as pd

    from drift.lab.rank import REFERENCE

    rows = []
    for i, r in enumerate(rankings):
        t = r.table
        stand = t[~t["plausible"].astype(bool)]["effect"].tolist() if "plausible" in t else []
        rows.append({"round": i + 1, "from": " + ".join(r.model.effect_names) or "no effects",
                     "adopted": r.adopted or "(none)", "heldout_error_before": r.errors[REFERENCE],
                     "heldout_error_after": r.errors[r.adopted] if r.adopted else float("nan"),
                     "not plausible (stand-ins)": ", ".join(stand)})
    return pd.DataFrame(rows).to_markdown(index=False, floatfmt=".4g")


def driving_notes(held_all, states) -> list[str]:
    """Report sentences on what the logs hold that the model or the scoring lacks: unmeasured
    states, reverse driving and braking (not modelled apart from a negative drive force)."""
    import numpy as np

    from drift.lab.predict import STATES

    notes = []
    missing = [s for s in STATES if s not in states]
    if missing:
        notes.append(f"Not measured: {', '.join(missing)} (the logs have no such column: no wheel "
                     f"encoder). Left out of fitting and scoring; the model's wheel speed starts "
                     f"each window at rolling (omega = vx / R) and runs freely through the "
                     f"burn-in (drift.lab.predict).")
    vx = held_all["vx"].to_numpy(dtype=float)
    thr = held_all["throttle_cmd"].to_numpy(dtype=float)
    moving = np.abs(vx) > 0.05
    reverse = float(np.mean(vx < -0.05))
    braking = float(np.mean(moving & (thr * vx < 0)))
    if reverse > 0.01 or braking > 0.01:
        notes.append(f"{100 * reverse:.0f} % of the held-out rows are reverse driving and "
                     f"{100 * braking:.0f} % braking (throttle against the motion). The model has "
                     f"no reverse gear logic or brake: a negative throttle is a negative drive force "
                     f"(the motor run backwards, plugging while the car still moves forward), as "
                     f"for the DART car. A hobby speed controller brakes there instead and "
                     f"reverses only after a pause at neutral: the library's effect "
                     f"brake_reverse (a candidate unless --effects leaves it out). The error by "
                     f"region (variable vx, signed) shows those rows apart.")
    return notes


def refit_text(result: Diagnosis) -> str:
    """The report's words on the joint re-fit of the adopted effects in the later rounds
    (:func:`drift.lab.rank.greedy`'s ``refit_adopted``); "" where there is no later round."""
    if not (result.options.greedy and result.options.max_rounds > 1):
        return ""
    if result.options.refit_adopted:
        return (" From the round after its adoption on, each adopted effect's parameters too, "
                "jointly with every later hypothesis (as forward stepwise regression re-fits the "
                "terms already in; --no-refit-adopted: kept as adopted).")
    return (" The adopted effects' parameters stay as their round fitted them "
            "(--no-refit-adopted).")


def final_text(result: Diagnosis) -> str:
    """The report's paragraph on the final model: what it is, the effect(s) that did it."""
    from drift.lab.rank import REFERENCE

    rankings = result.rankings
    return (
        f"Final model: `final_model.json` ({result.what}; `drift diagnose --model final_model.json` "
        f"and `RealWorldConfig(sim_model=...)` accept it). "
        + (f"The effect(s) that did it: {', '.join(result.adopted)} (held-out error "
           + ", ".join(f"round {i + 1} {r.errors[REFERENCE]:.4g} -> {r.errors[r.adopted]:.4g}"
                       for i, r in enumerate(rankings) if r.adopted) + "). "
           if result.adopted else "No effect was adopted. ")
        + "Every round's models are in `rounds/`; the equation and unit of every parameter of "
          "the final model and of the model given: `model_card.md`.")


def stand_ins_text(result: Diagnosis) -> str:
    """The first screen's sentence on the stand-ins: candidates that passed the adoption rule
    with fitted values outside their plausible ranges, so were not adopted
    (:func:`drift.lab.rank.stand_ins`); "" when there is none."""
    from drift.lab.rank import stand_ins

    named = [f"{r.effect} (round {i + 1})" for i, ranking in enumerate(result.rankings)
             for r in stand_ins(ranking.table).itertuples()]
    if not named:
        return ""
    return ("Stand-ins, not adopted (each passed the adoption rule, but with fitted values "
            "outside their plausible ranges: a stand-in for an effect the model lacks, the "
            "reasons in the round's table): " + ", ".join(named) + ".")


def screen_horizon(result: Diagnosis) -> int:
    """The horizon of the first screen and of the comparison's regions: the largest <= 10."""
    small = [h for h in result.horizons if h <= 10]
    return small[-1] if small else min(result.horizons)


def _reference_and_adopted(result: Diagnosis) -> list[str]:
    """The predictions the first screen compares: persistence, the re-fitted model given, the
    adopted model and the calibrated one (those that exist)."""
    names = ["persistence", f"{result.label} (re-fit)"]
    if result.adopted:
        names.append(f"+ {' + '.join(result.adopted)}")
        if result.calibration is not None:
            names.append(f"+ {' + '.join(result.adopted)} (calibrated)")
    return names


def error_table(result: Diagnosis):
    """The first screen's held-out error: RMSE per state at :func:`screen_horizon` of
    persistence, the re-fitted model given (the reference) and the adopted model, every model
    scored on the same rows (as the comparison's section 1)."""
    from drift.lab.compare import compare, wide_table

    k = screen_horizon(result)
    wide = wide_table(compare(result.held_all, result.predictions, states=result.states))
    wide = wide[(wide["horizon"].astype(str) == str(k))
                & wide["model"].isin(_reference_and_adopted(result))]
    return (wide.set_index("model").loc[_reference_and_adopted(result)].drop(columns="horizon")
            .reset_index())


def region_note(result: Diagnosis) -> str:
    """The first screen's sentence on where the final model's largest residual lives: of its
    :func:`screen_horizon`-step prediction, the state with the largest NRMSE, and the operating
    region (bin of :func:`drift.lab.regions.error_by_region`, at least 20 rows) where that
    state's RMSE is largest."""
    import numpy as np

    from drift.lab.compare import compare
    from drift.lab.regions import error_by_region

    k = screen_horizon(result)
    name = _reference_and_adopted(result)[2 if result.adopted else 1]
    pred = result.predictions[name][k]
    held = result.held_all
    table = compare(held, {name: {k: pred}}, states=result.states)
    state = str(table.sort_values("nrmse", ascending=False)["state"].iloc[0])
    by = error_by_region(held, pred, rng=np.random.default_rng(0), states=(state,))
    by = by[(by["state"] == state) & (by["count"] >= 20)]
    if by.empty:
        return f"Region: no operating region holds 20 rows of {state}'s {k}-step error."
    w = by.loc[by["rmse"].idxmax()]
    overall = float(table.set_index("state").loc[state, "rmse"])
    unit = "" if str(w["unit"]) in ("", "1", "-") else f" {w['unit']}"
    return (f"Region: the largest residual of {name} ({k}-step prediction) is in {state} (its "
            f"largest NRMSE), where {w['variable']} is in {w['bin']}{unit}: RMSE "
            f"{w['rmse']:.3g} (95 % [{w['ci_lo']:.3g}, {w['ci_hi']:.3g}], {int(w['count'])} rows) "
            f"against {overall:.3g} over every held-out row.")


#: the words above each round's table of which candidate helps where.
HELPS_WHERE = ("Which candidate helps where: the held-out error drop of each candidate against "
               "the re-fit only, on the held-out rows of each driving region (forward; braking: "
               "throttle below neutral while rolling forward; reverse; still: moving less than "
               "0.05 m/s; all: every row, the round's own drop and interval), with its 95 % "
               "interval (the region's 0.5 s blocks resampled, none with fewer than 5 blocks); "
               "the re-fit's own row gives its error E there, and (none of the above), the "
               "residual model on the round's best, is measured against the re-fit too. A "
               "candidate that helps most where its effect does not act has moved a shared "
               "parameter. `regions.csv` has the numbers; `--region` fits and scores on one "
               "region alone.")


def _percent(x: float) -> str:
    """A drop as the tables show it: whole percent, no "-0 %"."""
    return f"{round(100 * x)}%"


def _cell(row, reference: bool) -> str:
    """One cell of :func:`helps_where_table`: the reference's error, else the drop and its
    interval (or why there is none)."""
    import numpy as np

    if reference:
        return f"E {row['heldout_error']:.3g}"
    if not np.isfinite(row["drop_lower95"]):
        return f"{_percent(row['error_drop'])} (no interval: {int(row['blocks'])} blocks)"
    return (f"{_percent(row['error_drop'])} [{_percent(row['drop_lower95'])}, "
            f"{_percent(row['drop_upper95'])}]")


def helps_where_table(table, ranking):
    """One round's table of which candidate helps where, as the report shows it: rows the
    re-fit only (its error E), the candidates in the ranking's order and "none of the above";
    columns the driving regions with their rows; cells the drop and its 95 % interval.
    ``table``: :func:`drift.lab.regions.candidates_by_region`'s; ``ranking``: its round's."""
    import pandas as pd

    from drift.lab.rank import REFERENCE

    order = [REFERENCE] + [e for e in ranking.table["effect"] if e != REFERENCE]
    t = table.set_index(["effect", "region"])
    regions = list(dict.fromkeys(table["region"]))
    columns = {r: f"{r} ({int(t.loc[(REFERENCE, r), 'rows'])} rows)" for r in regions}
    rows = {}
    for name in [n for n in order if n in set(table["effect"])]:
        rows[name] = {columns[r]: _cell(t.loc[(name, r)], name == REFERENCE) for r in regions}
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("candidate")


def where_residual(table, ranking, name: str, label: str, min_rows: int = 20
                   ) -> tuple[str | None, str]:
    """Where the residual of hypothesis ``name`` of a round is: the driving region (of at least
    ``min_rows`` held-out rows) where its held-out error is largest and, when "none of the
    above" (the round's residual model) corrects that hypothesis, the region where it removes
    most of the remaining error. ``table``: the round's
    :func:`drift.lab.regions.candidates_by_region`; ``ranking``: the round's; ``label``: the
    hypothesis in words. Returns ``(region, sentence)``; the region is None when no region
    holds ``min_rows`` rows."""
    from drift.lab.rank import ADOPTION, NONE_OF_THE_ABOVE, REFERENCE, residual_base

    t = table[table["region"] != "all"]
    everywhere = table[(table["effect"] == name) & (table["region"] == "all")].iloc[0]
    mine = t[(t["effect"] == name) & (t["rows"] >= min_rows)].set_index("region")
    if mine.empty:
        return None, f"Where the residual is: no driving region holds {min_rows} held-out rows."
    region = str(mine["heldout_error"].idxmax())
    w = mine.loc[region]
    text = (f"Where the residual is: the held-out error of {label} is largest in {region} "
            f"driving, E {w['heldout_error']:.3g} against {everywhere['heldout_error']:.3g} over "
            f"every row ({w['rows'] / everywhere['rows']:.0%} of the rows, {w['share']:.0%} of its "
            f"error)")
    cands = [n for n in ranking.fits if n != REFERENCE]
    none = t[t["effect"] == NONE_OF_THE_ABOVE].set_index("region")
    if not none.empty and residual_base(ranking.errors, cands) == name:
        removed = (1.0 - none["heldout_error"] / mine["heldout_error"]).dropna()
        threshold = ADOPTION["drop_threshold"]
        if removed.empty or removed.max() < threshold:
            text += (f"; {NONE_OF_THE_ABOVE}, a residual model on it, removes less than "
                     f"{threshold:.0%} of that error in every region: no structure left to "
                     f"point at")
        else:
            text += (f"; {NONE_OF_THE_ABOVE}, a residual model on it, points at "
                     f"{removed.idxmax()} driving, where it removes {removed.max():.0%} of that "
                     f"error")
    return region, text + "."


def residual_region(result: Diagnosis, min_rows: int = 20) -> tuple[str | None, str]:
    """:func:`where_residual` of the final model: the adopted hypothesis of the last round that
    adopted one, else the last round's re-fit only (the final model then)."""
    from drift.lab.rank import REFERENCE

    adopting = [i for i, r in enumerate(result.rankings) if r.adopted]
    i = adopting[-1] if adopting else len(result.rankings) - 1
    ranking = result.rankings[i]
    return where_residual(result.regions[i], ranking, ranking.adopted or REFERENCE,
                          f"the final model ({result.what})", min_rows)


def report_text(result: Diagnosis, comparison_md: str) -> str:
    """``report.md``: the first screen (title, the verdict, the table of the rounds, the
    held-out error of the reference against the adopted model, the region of the largest
    residual, the notes on the logs), then the data left out, every round's ranking, the stop
    verdict, the calibration and the comparison (``comparison_md``,
    :func:`drift.lab.report.comparison_report`)."""
    from drift.lab.rank import NONE_OF_THE_ABOVE, REFERENCE

    rankings, states = result.rankings, result.states
    left_out = result.logs.left_out
    final_md, stop = final_text(result), result.stop
    stand = stand_ins_text(result)
    scale = rankings[0].fits[REFERENCE].scale
    unit = ERROR_UNIT.format(scales=", ".join(f"{s} {scale[s]:.3g}" for s in states))
    tables = result.round_tables()
    rounds_md = []
    for i, r in enumerate(rankings):
        where = ([f"Where the remaining error lives ({NONE_OF_THE_ABOVE}: a ridge model of the "
                  f"residual on the states and commands): {r.residual_where}.", ""]
                 if r.residual_where else [])
        helps = ([HELPS_WHERE, "", helps_where_table(result.regions[i], r).to_markdown(), ""]
                 if i < len(result.regions) else [])
        rounds_md += [f"### Round {i + 1}: from {', '.join(r.model.effect_names) or 'no effects'}",
                      "", r.verdict, "", *where, tables[i].drop(columns="round").to_markdown(
                          index=False, floatfmt=".4g"), "", *helps]
    cal_md = ""
    if result.calibrated:
        if result.calibration is None:
            cal_md = "Nothing adopted: no fit to calibrate."
        else:
            head = (f"The adopted fit ({result.adopting.adopted}) calibrated through the logs' "
                    f"data chain ({result.options.calibrate} replicates each: new drives for the "
                    f"95 % interval, the same drives for the bias-corrected value; "
                    f"{result.interval.health}; {result.calibration.health}).")
            cal_md = "\n".join([head, "", result.calibration_table().to_markdown(
                index=False, floatfmt=".4g")])
    k = screen_horizon(result)
    errors_md = (f"Held-out error, {k}-step RMSE per state ({', '.join(states)}; vx, vy in m/s, "
                 f"r, omega in rad/s): persistence, the re-fitted model given and the adopted one:")
    train_names = ", ".join(n for n, _ in result.logs.train)
    held_names = ", ".join(n for n, _ in result.logs.held)
    text = "\n".join([
        f"# drift diagnose: {result.label}", "",
        "## Verdict", "", final_md, "", *([stand, ""] if stand else []), stop, "",
        first_screen(rankings), "",
        errors_md, "", error_table(result).to_markdown(index=False, floatfmt=".4g"), "",
        region_note(result), "",
        *([residual_region(result)[1], ""] if result.regions else []),
        *[n + "\n" for n in driving_notes(result.held_all, states)],
        *([left_out["region"], ""] if left_out.get("region") else []),
        f"Training logs: {train_names}. Held out: {held_names}.",
        "", f"Re-fitted with every candidate: {', '.join(result.fit_params)}.{refit_text(result)}",
        "",
        store_text(result.options.store), "",
        "## Data left out", "", left_out_text(left_out), "",
        "## Ranking of the candidate effects", "", unit, "",
        "Candidates `refit:<effect>` re-fit an effect the model already has (mis-set, not "
        "missing)." if result.options.misset else "", "",
        *rounds_md, stop, "", final_md, "",
        *(["## Calibration through the data chain", "", cal_md, ""] if result.calibrated else []),
        comparison_md])
    return text + "\n"


def write_models(result: Diagnosis, out) -> list[Path]:
    """``final_model.json``, ``model_card.md`` and every round's models in ``rounds/``
    (its re-fitted reference and, when one was adopted, the adoption)."""
    from drift.lab.model_io import model_card, save_model
    from drift.lab.rank import REFERENCE
    from drift.paths import atomic_write_text

    out = Path(out)
    fit, source = ", ".join(result.fit_params), result.source
    written = [save_model(out / "final_model.json", result.final_model,
                          description=f"{result.what}; re-fitted: {fit}", source=source),
               atomic_write_text(out / "model_card.md",
                                 f"{model_card(result.final_model, 'Model card: the final model')}"
                                 f"\n\n{model_card(result.model, f'Model card: the model given ({result.label})')}\n")]
    (out / "rounds").mkdir(exist_ok=True)
    for i, r in enumerate(result.rankings):
        written.append(save_model(
            out / "rounds" / f"round_{i + 1}_refit.json", r.fits[REFERENCE].model,
            description=f"round {i + 1}: {' + '.join(r.model.effect_names) or 'no effects'},"
                        f" re-fitted ({fit})", source=source))
        if r.adopted:
            written.append(save_model(out / "rounds" / f"round_{i + 1}_adopted.json",
                                      r.fits[r.adopted].model,
                                      description=f"round {i + 1}: + {r.adopted}", source=source))
    return written


def write_report(result: Diagnosis, out, *, figures: bool = True) -> Path:
    """The comparison's tables and figures (:func:`drift.lab.report.comparison_report`, on the
    held-out logs, each log's name beside its episodes) and ``report.md``."""
    from drift.lab.report import comparison_report
    from drift.paths import atomic_write_text

    import pandas as pd

    held = result.logs.held
    md = comparison_report(result.held_all, result.predictions, Path(out), figures=figures,
                           states=result.states,
                           title=f"Diagnosis of {result.label} on {len(held)} held-out log(s)",
                           episode_names={int(ep): n for n, d in held
                                          for ep in pd.unique(d["episode"])})
    return atomic_write_text(Path(out) / "report.md", report_text(result, md))


def write_outputs(result: Diagnosis, out, *, figures: bool = True) -> Path:
    """Every output of a diagnosis into ``out`` (created when absent): ``calibration.csv``
    (with a calibrated fit), ``ranking.csv``, ``regions.csv`` (which candidate helps where), the models (:func:`write_models`), the
    comparison and ``report.md`` (:func:`write_report`; ``figures`` False: tables and report
    only). Each file atomic; returns the report's path."""
    from drift.paths import atomic_write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cal = result.calibration_table()
    if cal is not None:
        atomic_write_text(out / "calibration.csv", cal.to_csv(index=False))
    atomic_write_text(out / "ranking.csv", result.ranking_table().to_csv(index=False))
    regions = result.region_table()
    if regions is not None:
        atomic_write_text(out / "regions.csv", regions.to_csv(index=False))
    write_models(result, out)
    return write_report(result, out, figures=figures)


def write_output_directory(result: Diagnosis, out, *, figures: bool = True, force: bool = False,
                           inputs: Sequence = ()) -> Path:
    """:func:`write_outputs` as one unit, as ``drift diagnose`` writes: into a fresh directory
    that replaces ``out`` only when every file is written (:func:`drift.paths.fresh_output_directory`:
    ``out`` absent, empty or a previous diagnose output, else refused unless ``force``; none of
    ``inputs`` inside it), with ``manifest.json``. Returns the report's path."""
    import functools

    from drift.paths import fresh_output_directory, manifest_lists, write_manifest

    previous = functools.partial(manifest_lists, command=COMMAND)
    with fresh_output_directory(out, previous, COMMAND, force=force, inputs=inputs) as work:
        write_outputs(result, work, figures=figures)
        write_manifest(work, COMMAND)
    return Path(out) / "report.md"
