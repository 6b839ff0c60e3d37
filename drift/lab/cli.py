"""``drift diagnose DATASET... [--model NAME|FILE] [--fit P,...] [--effects a,b,...] [--heldout ...] [--out DIR]``

Compare a vehicle model with measured logs, rank the physical effects that could be missing, and
write a report. Datasets are the adapter's tidy output (``.csv`` with its ``.json`` sidecar) or raw
DART-format logs (converted on the fly; ``--format`` names another recorder's
:class:`~drift.logs.LogFormat`). Logs are split into training and held-out by whole log: the
``--heldout`` ones (file names or paths; one episode of a tidy dataset is ``dataset.csv#2``, as
the report names it), else the last third of the logs given (at least one).

The model (``--model``) is a built-in name (:data:`MODELS`) or a model file
(:func:`drift.lab.model_io.save_model`'s JSON: your own car's parameters and effects; the final
model of a previous run is one). ``--fit`` names the parameters re-fitted with every candidate
(default :data:`drift.lab.fit.DEFAULT_BASE`; for a model file not written by ``drift
diagnose`` — a new car — also :data:`NEW_MODEL_FIT`, the steering gains and the CoM position).
A state the logs do not measure (no wheel encoder: no ``omega``) is left out of fitting and
scoring, and the report says so. A dataset whose wheel radius (its format's) is not the
model's is refused: its ``omega`` would be compared with another radius's.

Steps: (1) the comparison of the model (and of persistence) with the held-out logs — tables,
residual tests, error by operating region, worst segments, engineering plots
(:func:`drift.lab.report.comparison_report`); (2) the ranking of the candidate effects
(:func:`drift.lab.rank.rank_effects`, or the greedy loop with ``--greedy``; with the "mis-set,
not missing" candidates ``refit:<effect>`` unless ``--no-misset``); (3) the comparison again
with the adopted model. ``--region forward|reverse|braking`` keeps only that region's rows of
every log (:func:`drift.lab.logset.keep_region`); in the greedy loop the effects adopted in
earlier rounds are re-fitted with every later round's hypotheses (``--no-refit-adopted``: not).
Written to ``--out``: ``report.md`` (its first screen: the verdict with the stand-ins named as
such, a table of the rounds, the held-out error of the re-fitted model against the adopted one,
the operating region of the largest residual and the driving region where the final model's
residual is; then every round of the greedy loop with its table of which candidate helps where,
its stop verdict), ``ranking.csv`` (one row per round and candidate: ``round, effect, rank,
error_drop, delta_bic, adopted, plausible``, the fitted parameters and, for a stand-in, why its
values are not plausible), ``regions.csv`` (the same per driving region: forward, braking,
reverse, still, all, :func:`drift.lab.regions.candidates_by_region`), ``final_model.json`` (the model the run arrives at — the last adopted one,
else the re-fitted reference — accepted by ``--model`` and by
``RealWorldConfig(sim_model=...)``), ``model_card.md`` (each parameter's unit and the equation
it enters, :func:`drift.lab.model_io.model_card`), the figures and tables. With ``--calibrate N`` (logs written by ``python -m drift simulate``, whose
``truth.json`` describes their data chain): the adopted fit (with ``--greedy`` the last one)
calibrated through that chain
(:mod:`drift.lab.calibrate`, ``N`` replicates twice: new drives for the intervals, the same
drives for the bias-corrected model), written to ``calibration.csv`` (``parameter, value,
corrected, lower95, upper95, noise_lower95, noise_upper95, bias``) and compared with the
others. Exit status 0 on success, 2 on bad input (one line ``error: ...`` naming the file and
the problem).

Bad input is refused, never half-used: the same log given twice (by content hash, also inside
tidy datasets) would sit in both the training and the held-out set. Rows the adapter flagged
(``flag_mask``) are left out of fitting and scoring, except the kinds named by
``--include-flagged`` (default ``deadman``: with the dead-man released the throttle is cut and
``throttle_cmd`` records the 0 the car got, so those rows are real data); each log is cut at
its left-out rows into separate stretches, and the report says how many rows were left out
and why. A run's outputs are written as one unit: into a fresh directory that replaces
``--out`` only when the run succeeds (:func:`drift.paths.fresh_output_directory`), so a failed
run leaves no partial output and a new ``ranking.csv`` never sits beside an old
``report.md``; ``manifest.json`` lists every file with its SHA-256. ``--out`` may be absent,
empty or a previous ``diagnose`` output (its manifest lists everything in it); anything else is
refused unless ``--force``.

This module is the command's layer only: it checks the arguments, reads the logs
(:func:`drift.lab.logset.select_logs`: loading, pieces, the same log twice, flagged rows, region,
split), runs :func:`drift.lab.diagnose.diagnose` (a frozen :class:`~drift.lab.diagnose.Diagnosis`)
and its writers (:func:`drift.lab.diagnose.write_outputs`) in the fresh output directory, and
prints what was found. A notebook or a script makes the same two calls.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# the library behind the command, under the names the command and its tests use
from drift.lab.diagnose import (COMMAND, MODELS, NEW_MODEL_FIT, Options,  # noqa: F401
                                calibration_table, default_fit_params, diagnose, display_path,
                                driving_notes, first_screen, is_new_model_file, make_model,
                                model_label, resolve_candidates, store_text, write_outputs)
from drift.lab.logset import (FLAG_REASONS, INCLUDED_FLAGS, REGIONS, STILL,  # noqa: F401
                              LogSet, check_moving, check_same_samples, check_wheel_radius,
                              cut_piece, dataset_names, keep_region, leave_out_flagged,
                              left_out_text, load_datasets, region_rows, select_logs,
                              simulated_chain, split, split_piece)


def add_arguments(parser) -> None:
    parser.add_argument("datasets", nargs="+", metavar="DATASET",
                        help="tidy dataset CSVs (drift logs convert) or raw DART-format logs; "
                             "a piece of a log: LOG@START:STOP (seconds from its first row, "
                             "either end may be left out, e.g. run.csv@0:10 and run.csv@10:)")
    parser.add_argument("--model", default="sigma_s", metavar="NAME|FILE",
                        help=f"the model to diagnose: {', '.join(MODELS)} or a model file "
                             "(drift.lab.model_io JSON, e.g. a previous final_model.json; "
                             "default sigma_s)")
    parser.add_argument("--fit", default=None, metavar="PARAM,...",
                        help="parameters re-fitted with every candidate (default: "
                             "tire_d_front,tire_d_rear,motor_force; for a new model file also "
                             + ",".join(NEW_MODEL_FIT) + ")")
    parser.add_argument("--format", default="dart",
                        help="log format of raw logs: a built-in name (dart) or a LogFormat JSON "
                             "file (drift.logs.formats); tidy datasets carry their own")
    parser.add_argument("--no-misset", action="store_true",
                        help="do not rank the 'mis-set, not missing' candidates refit:<effect>")
    parser.add_argument("--effects", default=None,
                        help="comma-separated candidate effects (default: every library effect "
                             "not in the model; python -m drift effects lists them)")
    parser.add_argument("--heldout", action="append", default=None, metavar="DATASET",
                        help="a log to hold out (name or path; one episode of a tidy dataset: "
                             "dataset.csv#2); may be repeated")
    parser.add_argument("--horizon", type=int, default=None, metavar="K",
                        help="scoring and fitting horizon in control steps (default: the lab's)")
    parser.add_argument("--greedy", action="store_true",
                        help="adopt effects one after another until the adoption rule fails")
    parser.add_argument("--max-rounds", type=int, default=4, metavar="N",
                        help="at most N rounds of the greedy loop (default 4)")
    parser.add_argument("--refit-adopted", action=argparse.BooleanOptionalAction, default=True,
                        help="with --greedy: re-fit the parameters of every effect adopted in an "
                             "earlier round jointly with the base ones and each candidate in the "
                             "later rounds, as forward stepwise regression does (default; an "
                             "effect adopted while another was missing gives back what it "
                             "absorbed of it); --no-refit-adopted keeps the adopted values as "
                             "their round fitted them")
    budget = parser.add_argument_group("fit budget (every hypothesis is fitted with the same)")
    budget.add_argument("--starts", type=int, default=None, metavar="N",
                        help="multi-start: random starts per fit (default 4)")
    budget.add_argument("--max-nfev", type=int, default=None, metavar="N",
                        help="iterations of each least-squares run (default 15)")
    budget.add_argument("--stride", type=int, default=None, metavar="ROWS",
                        help="rows between the starts of the fitted windows (default: the horizon)")
    budget.add_argument("--boot", type=int, default=200, metavar="N",
                        help="bootstrap resamples of the held-out rows (default 200)")
    parser.add_argument("--result-store", default="user",
                        choices=("user", "cache", "results", "off"),
                        help="where every round's ranking is kept, so that the same inputs give "
                             "it back at once (default user: the user's cache directory, "
                             "$XDG_CACHE_HOME/drift/results or ~/.cache/drift/results, moved by "
                             "$DRIFT_CACHE; cache: the checkout's data/cache/results; results: "
                             "the committed store of the notebooks; off)")
    parser.add_argument("--calibrate", type=int, default=None, metavar="N",
                        help="calibrate the adopted fit through the logs' data chain with N "
                             "bootstrap replicates (logs of `drift simulate` only: needs its "
                             "truth.json beside them)")
    parser.add_argument("--no-figures", action="store_true", help="tables and report only (faster)")
    parser.add_argument("--region", default=None, choices=REGIONS,
                        help="rank, fit and score on the rows of one operating region only "
                             "(forward, reverse or braking driving)")
    parser.add_argument("--include-flagged", default=INCLUDED_FLAGS, metavar="KINDS",
                        help="comma-separated flag kinds whose rows are fitted and scored anyway "
                             f"(default {INCLUDED_FLAGS}; '' leaves every flagged row out)")
    parser.add_argument("--out", default="diagnosis", help="output directory (default ./diagnosis)")
    parser.add_argument("--force", action="store_true",
                        help="replace --out even when it is not a previous diagnose output")


def fit_parameters(args, model) -> tuple[str, ...]:
    """The parameters re-fitted with every candidate: ``--fit`` or the default (module docstring)."""
    if args.fit:
        names = tuple(dict.fromkeys(n.strip() for n in args.fit.split(",") if n.strip()))
        specs = model.parameter_specs()
        unknown = [n for n in names if n not in specs]
        if unknown:
            raise ValueError(f"--fit names unknown parameter(s) {unknown}; the model's are "
                             f"{sorted(specs)} (python -m drift effects lists the effects')")
        if "wheel_radius" in names:     # the next run would refuse the model it wrote
            raise ValueError("--fit wheel_radius: the wheel radius is the logs' (their format's "
                             "wheel_radius_m turns wheel speed into omega), not fitted: a fitted "
                             "one would disagree with every log the next run reads")
        return names
    return default_fit_params(args.model)


def main(args) -> int:
    from drift.paths import describe_os_error

    try:
        return _main(args)
    except OSError as exc:
        message = describe_os_error(exc) if exc.errno is not None else exc.args[0]
        if exc.errno is not None and exc.filename is None:     # name where it was writing
            message = f"{args.out}: {message}"
        print(f"error: {message}", file=sys.stderr)
        return 2
    except (KeyError, ValueError) as exc:
        message = exc.args[0] if exc.args else str(exc)
        print(f"error: {message}", file=sys.stderr)
        return 2


def check_arguments(args) -> None:
    """``ValueError`` for an argument out of its range or a file name that cannot be printed,
    before anything is read or computed."""
    for name in ("starts", "max_nfev", "stride", "boot", "horizon", "max_rounds"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if getattr(args, "calibrate", None) is not None and args.calibrate < 3:
        raise ValueError(f"--calibrate needs at least 3 replicates, got {args.calibrate}")
    texts = [*map(str, args.datasets), *map(str, args.heldout or ()), str(args.model),
             str(args.format), str(args.out)]
    for text in texts:
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:
            raise ValueError(f"the file name {ascii(text)} is not valid UTF-8: rename the file "
                             f"(it is printed in the report and the messages)") from None
    if args.fit is not None and not [n for n in args.fit.split(",") if n.strip()]:
        raise ValueError(f"--fit {args.fit!r} names no parameter")
    if args.effects is not None and not [n for n in args.effects.split(",") if n.strip()]:
        raise ValueError(f"--effects {args.effects!r} names no effect")


def candidate_effects(args, model) -> list | None:
    """``--effects`` as candidates (None: the default), each checked against the model
    (:func:`drift.lab.diagnose.resolve_candidates`)."""
    names = (None if args.effects is None else
             [n.strip() for n in args.effects.split(",") if n.strip()])
    return resolve_candidates(names, model, misset=not getattr(args, "no_misset", False))


def run_inputs(args) -> list[str]:
    """Every file the run reads: the datasets (and a tidy one's sidecar), the model file, the
    format file, the held-out paths; none may be inside what the run replaces."""
    files = []
    for text in (*map(str, args.datasets), *map(str, args.heldout or ())):
        path = split_piece(text)[0]
        files += [path, path.with_suffix(".json")]
    for text in (str(args.model), str(args.format)):
        if Path(text).exists():
            files.append(Path(text))
    return [str(f) for f in files if f.exists()]




def _main(args) -> int:
    import functools

    from drift.logs import get_format
    from drift.paths import fresh_output_directory, manifest_lists, write_manifest

    check_arguments(args)
    model = make_model(args.model)
    fit_params = fit_parameters(args, model)
    fmt = get_format(args.format)
    candidates = candidate_effects(args, model)
    out = Path(args.out)
    previous = functools.partial(manifest_lists, command=COMMAND)
    inputs = run_inputs(args)
    logs = select_logs(args.datasets, args.heldout, fmt=fmt,
                       wheel_radius=model.params.wheel_radius,
                       include_flagged=args.include_flagged or "",
                       region=getattr(args, "region", None),
                       calibrate=args.calibrate is not None)
    with fresh_output_directory(out, previous, COMMAND, force=args.force,
                                inputs=inputs) as work:
        _run(args, model, candidates, logs.train, logs.held, logs.chain, logs.left_out, work,
             fit_params)
        write_manifest(work, COMMAND)
    print(f"wrote {out / 'report.md'}, {out / 'ranking.csv'}, {out / 'final_model.json'}")
    return 0


def options_of(args, candidates, fit_params) -> Options:
    """The :class:`~drift.lab.diagnose.Options` of the arguments (the logs' own, region and
    flagged rows, already applied by :func:`drift.lab.logset.select_logs`)."""
    return Options(candidates=candidates, fit_params=fit_params,
                   misset=not getattr(args, "no_misset", False), greedy=bool(args.greedy),
                   max_rounds=int(getattr(args, "max_rounds", 4)),
                   refit_adopted=bool(getattr(args, "refit_adopted", True)),
                   horizon=args.horizon, n_starts=getattr(args, "starts", None),
                   max_nfev=getattr(args, "max_nfev", None), stride=getattr(args, "stride", None),
                   n_boot=int(getattr(args, "boot", 200)),
                   store=None if getattr(args, "result_store", "user") == "off"
                   else getattr(args, "result_store", "user"),
                   calibrate=getattr(args, "calibrate", None), progress=True)


def _run(args, model, candidates, train, held, chain, left_out, out, fit_params=None) -> None:
    """The work of the command: :func:`drift.lab.diagnose.diagnose` on the logs, every file
    written into ``out`` (:func:`drift.lab.diagnose.write_outputs`), what it found printed."""
    options = options_of(args, candidates, tuple(fit_params or default_fit_params(None)))
    logs = LogSet(tuple(train), tuple(held), left_out, chain, tuple(map(str, args.datasets)))
    label = model_label(args.model)
    print(f"model {label} (effects: {', '.join(model.effect_names) or 'none'}); "
          f"{len(train)} training log(s), {len(held)} held out: {', '.join(n for n, _ in held)}")
    print(f"re-fitted with every candidate: {', '.join(options.fit_params)}")
    print(store_text(options.store))
    print(left_out_text(left_out))
    result = diagnose(logs, model, options=options, label=label)
    write_outputs(result, out, figures=not args.no_figures)
    cal = result.calibration_table()
    if cal is not None:
        print(cal.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(result.ranking_table().to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\nverdict: {result.verdict}")
    print(result.stop)
