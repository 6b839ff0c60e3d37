"""``python -m drift diagnose DATASET... [--model NAME] [--effects a,b,...] [--heldout ...] [--out DIR]``

Compare a vehicle model with measured logs, rank the physical effects that could be missing, and
write a report. Datasets are the adapter's tidy output (``.csv`` with its ``.json`` sidecar) or raw
DART-format logs (converted on the fly). Logs are split into training and held-out by whole log:
the ``--heldout`` ones (file names or paths), else the last third of the logs given (at least one).

Steps: (1) the comparison of the model (and of persistence) with the held-out logs — tables,
residual tests, error by operating region, worst segments, engineering plots
(:func:`drift.lab.report.comparison_report`); (2) the ranking of the candidate effects
(:func:`drift.lab.rank.rank_effects`, or the greedy loop with ``--greedy``); (3) the comparison
again with the adopted model. Written to ``--out``: ``report.md``, ``ranking.csv`` (one row per
candidate: ``effect, rank, error_drop, delta_bic, adopted`` and the fitted parameters), the
figures and tables. With ``--calibrate N`` (logs written by ``python -m drift simulate``, whose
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
"""

from __future__ import annotations

import sys
from pathlib import Path

MODELS = ("sigma_s", "sigma_c", "sigma_rw", "bare")
#: the name a diagnose output directory's manifest gives its command.
COMMAND = "drift diagnose"
#: why rows of each flag kind are unreliable (report text), for the kinds left out by default.
FLAG_REASONS = {
    "packet_gap": "no on-board packet arrived: commands and measurements are stale holds",
    "clock": "packet arrival disagrees with its stamp: the commands' timing is unknown",
    "pose_outlier": "a motion-capture glitch in the pose the velocities are derived from",
    "truncated": "the file ends inside its last row, which may be cut short",
    "deadman": "dead-man released",
}


def add_arguments(parser) -> None:
    parser.add_argument("datasets", nargs="+", metavar="DATASET",
                        help="tidy dataset CSVs (drift logs convert) or raw DART-format logs")
    parser.add_argument("--model", default="sigma_s", choices=MODELS,
                        help="the model to diagnose (default sigma_s)")
    parser.add_argument("--effects", default=None,
                        help="comma-separated candidate effects (default: every library effect "
                             "not in the model; python -m drift effects lists them)")
    parser.add_argument("--heldout", action="append", default=None, metavar="DATASET",
                        help="a log to hold out (name or path); may be repeated")
    parser.add_argument("--horizon", type=int, default=None, metavar="K",
                        help="scoring and fitting horizon in control steps (default: the lab's)")
    parser.add_argument("--greedy", action="store_true",
                        help="adopt effects one after another until the adoption rule fails")
    parser.add_argument("--calibrate", type=int, default=None, metavar="N",
                        help="calibrate the adopted fit through the logs' data chain with N "
                             "bootstrap replicates (logs of `drift simulate` only: needs its "
                             "truth.json beside them)")
    parser.add_argument("--no-figures", action="store_true", help="tables and report only (faster)")
    parser.add_argument("--include-flagged", default="deadman", metavar="KINDS",
                        help="comma-separated flag kinds whose rows are fitted and scored anyway "
                             "(default deadman; '' leaves every flagged row out)")
    parser.add_argument("--out", default="diagnosis", help="output directory (default ./diagnosis)")
    parser.add_argument("--force", action="store_true",
                        help="replace --out even when it is not a previous diagnose output")


def make_model(name: str):
    """The named model: Σs, Σc's nominal model, Σrw's nominal model, or the bare single track."""
    from drift.vehicle import Model, sigma_c, sigma_s

    if name == "sigma_s":
        return sigma_s()
    if name == "sigma_c":
        return sigma_c().model
    if name == "sigma_rw":
        from drift.simcar import sigma_rw

        return sigma_rw().model
    if name == "bare":
        return Model()
    raise ValueError(f"unknown model {name!r}; choose from {MODELS}")


def load_datasets(paths) -> list[tuple[str, "object"]]:
    """``[(name, tidy DataFrame)]``: one entry per episode, episodes renumbered 0, 1, ... in order.

    A ``.csv`` with a ``.json`` sidecar beside it is a tidy dataset (several episodes each become
    one log); anything else is read as a raw DART log and converted. The same log twice (the
    raw file's SHA-256, which a tidy dataset's sidecar records per episode) is refused with
    ``ValueError`` naming both.
    """
    from drift.data.registry import sha256_file
    from drift.logs import DART, convert_file, read_tidy

    out, seen = [], {}

    def add(name, table, key):
        if key in seen:
            raise ValueError(f"{seen[key]} and {name} are the same log (sha256 {key[:12]}...): "
                             f"a log given twice would be both fitted and held out; give it once")
        seen[key] = name
        out.append((name, table))

    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise FileNotFoundError(f"dataset {p} does not exist")
        if path.suffix == ".csv" and path.with_suffix(".json").is_file():
            table, meta = read_tidy(path)
            raw_hash = {int(e["episode"]): e.get("sha256") for e in meta.get("episodes", [])}
            for ep, part in table.groupby("episode", sort=True):
                key = raw_hash.get(int(ep)) or f"{sha256_file(path)}#{ep}"
                add(f"{path.name}#{ep}", part.reset_index(drop=True), key)
        else:
            tidy = convert_file(path, DART)
            add(path.name, tidy.data, tidy.provenance["sha256"] or sha256_file(path))
    renumbered = []
    for i, (name, df) in enumerate(out):
        df = df.copy()
        df["episode"] = i
        renumbered.append((name, df))
    return renumbered


def leave_out_flagged(logs, include=("deadman",)):
    """Logs without their flagged rows (kinds not in ``include``), and the count of what went.

    Each log's kept rows are cut into runs of consecutive rows, each run its own episode
    (numbered 0, 1, ... over all logs), so no prediction window spans left-out rows; a log
    with no row kept is dropped. Returns ``(logs, left_out)`` with ``left_out`` = {"rows": n,
    "of": total, "by_kind": {kind: rows}, "logs_dropped": [names]} (a row with two flags
    counts under both kinds).
    """
    import numpy as np

    from drift.logs import FLAGS

    unknown = sorted(set(include) - set(FLAGS))
    if unknown:
        raise ValueError(f"--include-flagged names unknown flag kind(s) {unknown}; kinds are "
                         f"{sorted(FLAGS)}")
    bits = sum(bit for kind, bit in FLAGS.items() if kind not in include)
    kept, number, total, dropped = [], 0, 0, []
    by_kind = {kind: 0 for kind in FLAGS if kind not in include}
    for name, df in logs:
        total += len(df)
        mask = df["flag_mask"].to_numpy(dtype=np.int64) if "flag_mask" in df.columns \
            else np.zeros(len(df), dtype=np.int64)
        out = (mask & bits) != 0
        for kind in by_kind:
            by_kind[kind] += int(((mask & FLAGS[kind]) != 0).sum())
        if out.all():
            dropped.append(name)
            continue
        keep = df[~out].copy()
        run = np.cumsum(np.r_[True, np.diff(np.flatnonzero(~out)) > 1])
        keep["episode"] = number + run - 1
        number += int(run[-1])
        kept.append((name, keep.reset_index(drop=True)))
    n_out = sum(len(d) for _, d in logs) - sum(len(d) for _, d in kept)
    return kept, {"rows": n_out, "of": total, "by_kind": by_kind, "logs_dropped": dropped,
                  "included": sorted(include)}


def left_out_text(left_out) -> str:
    """The report's sentence on the rows :func:`leave_out_flagged` left out."""
    from drift.lab.compare import DT

    kinds = [f"{k} {n} row(s) ({FLAG_REASONS.get(k, 'flagged')})"
             for k, n in left_out["by_kind"].items() if n]
    text = (f"{left_out['rows']} of {left_out['of']} rows ({left_out['rows'] * DT:.1f} s) left "
            f"out of fitting and scoring because the adapter flagged them"
            + (": " + "; ".join(kinds) if kinds else "") + ".")
    if left_out["logs_dropped"]:
        text += f" Logs with no row left: {', '.join(left_out['logs_dropped'])}."
    if left_out["included"]:
        text += (f" Rows flagged {', '.join(left_out['included'])} are kept (--include-flagged"
                 + ("; dead-man released: the throttle is cut and throttle_cmd records the 0 "
                    "the car got" if "deadman" in left_out["included"] else "") + ").")
    return text


#: below these the car stands still (m/s for vx and vy, rad/s for r): nothing to fit or score.
STILL = {"vx": 0.05, "vy": 0.05, "r": 0.05}


def check_moving(logs, which: str) -> None:
    """``ValueError`` when the car stands still in every row of ``logs`` (``[(name, table)]``)."""
    peak = {s: max(float(d[s].abs().max()) for _, d in logs) for s in STILL}
    if all(peak[s] < STILL[s] for s in STILL):
        names = ", ".join(n for n, _ in logs)
        raise ValueError(f"{names}: the car does not move in the {which} log(s) (largest |vx| "
                         f"{peak['vx']:.3g} m/s, |vy| {peak['vy']:.3g} m/s, |r| {peak['r']:.3g} "
                         f"rad/s): nothing to fit or score there")


def split(logs, heldout):
    """Training and held-out lists of ``(name, table)`` by whole log."""
    if heldout:
        keys = {Path(h).name for h in heldout}
        is_held = lambda n: n in keys or n.split("#")[0] in keys
        unknown = keys - {n for n, _ in logs} - {n.split("#")[0] for n, _ in logs}
        if unknown:
            raise ValueError(f"--heldout names logs that were not given: {sorted(unknown)}")
        held = [(n, d) for n, d in logs if is_held(n)]
        train = [(n, d) for n, d in logs if not is_held(n)]
    else:
        k = max(1, len(logs) // 3)
        train, held = logs[:-k], logs[-k:]
    if not train or not held:
        raise ValueError(f"need at least one training and one held-out log; got {len(logs)} log(s) "
                         f"({len(train)} training, {len(held)} held out)")
    return train, held


def simulated_chain(paths, train_names):
    """The :class:`~drift.lab.calibrate.Chain` of the training logs, from the ``truth.json`` of
    the ``drift simulate`` run that wrote them (one directory for all of them)."""
    import json

    from drift.lab.calibrate import Chain

    from drift.data.registry import sha256_file

    dirs = {Path(p).resolve().parent for p in paths}
    if len(dirs) != 1 or not (next(iter(dirs)) / "truth.json").is_file():
        raise ValueError("--calibrate needs the logs' data chain: the truth.json that `python -m "
                         "drift simulate` writes beside its logs (one directory for all the "
                         "logs); real logs have no simulator of their recorder here")
    truth_path = next(iter(dirs)) / "truth.json"
    truth = json.loads(truth_path.read_text())
    if any("#" in n for n in train_names):
        raise ValueError("--calibrate works on the raw logs of `drift simulate`, not tidy datasets")
    listed = {e["file"]: e.get("sha256") for e in truth.get("logs", [])}
    for p in paths:
        name = Path(p).name
        if name not in listed:
            raise ValueError(f"{p}: not a log of the run {truth_path} describes (it lists "
                             f"{sorted(listed)}): a stale file from another run")
        if listed[name] is not None and sha256_file(Path(p)) != listed[name]:
            raise ValueError(f"{p}: differs from the log {truth_path} describes (sha256 "
                             f"{listed[name][:12]}...): not the file that run wrote")
    return Chain.of_simulated(truth, list(train_names))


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


def main(args) -> int:
    from drift.paths import describe_os_error

    try:
        return _main(args)
    except OSError as exc:
        message = describe_os_error(exc) if exc.errno is not None else exc.args[0]
        print(f"error: {message}", file=sys.stderr)
        return 2
    except (KeyError, ValueError) as exc:
        message = exc.args[0] if exc.args else str(exc)
        print(f"error: {message}", file=sys.stderr)
        return 2


def _main(args) -> int:
    import functools

    from drift.paths import fresh_output_directory, manifest_lists, write_manifest

    model = make_model(args.model)
    candidates = None
    if args.effects:
        from drift.vehicle import get_effect

        candidates = [get_effect(n.strip()) for n in args.effects.split(",") if n.strip()]
    include = tuple(k.strip() for k in (args.include_flagged or "").split(",") if k.strip())
    logs, left_out = leave_out_flagged(load_datasets(args.datasets), include)
    train, held = split(logs, args.heldout)
    check_moving(train, "training")
    check_moving(held, "held-out")
    chain = None
    if args.calibrate is not None:
        if args.calibrate < 3:
            raise ValueError(f"--calibrate needs at least 3 replicates, got {args.calibrate}")
        chain = simulated_chain(args.datasets, [n for n, _ in train])
    out = Path(args.out)
    previous = functools.partial(manifest_lists, command=COMMAND)
    with fresh_output_directory(out, previous, COMMAND, force=args.force,
                                inputs=args.datasets) as work:
        _run(args, model, candidates, train, held, chain, left_out, work)
        write_manifest(work, COMMAND)
    print(f"wrote {out / 'report.md'}, {out / 'ranking.csv'}")
    return 0


def _run(args, model, candidates, train, held, chain, left_out, out) -> None:
    """Steps (1)-(3) of the module docstring, every file written into ``out``."""
    import pandas as pd

    from drift.lab.baselines import persistence
    from drift.lab.predict import predict
    from drift.lab.rank import adopt, greedy, rank_effects
    from drift.lab.report import comparison_report
    from drift.paths import atomic_write_text

    options = {} if args.horizon is None else {"horizon": int(args.horizon)}
    horizons = sorted({1, 5, 10, 20} | ({int(args.horizon)} if args.horizon else set()))
    train_df = [d for _, d in train]
    held_all = pd.concat([d for _, d in held], ignore_index=True)

    print(f"model {args.model} (effects: {', '.join(model.effect_names) or 'none'}); "
          f"{len(train)} training log(s), {len(held)} held out: {', '.join(n for n, _ in held)}")
    flagged_md = left_out_text(left_out)
    print(flagged_md)
    if args.greedy:
        history = greedy(model, train_df, [d for _, d in held], candidates, **options)
        ranking = history.rankings[0]
        final = history.model
        adopted = list(history.adopted)
        last = [r for r in history.rankings if r.adopted] or [ranking]
        adopting = last[-1]
    else:
        ranking = rank_effects(model, train_df, [d for _, d in held], candidates, **options)
        final = adopt(model, ranking) if ranking.adopted else None
        adopted = [ranking.adopted] if ranking.adopted else []
        adopting = ranking
    calibrated, cal_md = None, ""
    if chain is not None:
        from drift.lab.calibrate import calibrate_adopted

        both = calibrate_adopted(adopting, chain, n_boot=args.calibrate)
        if both is None:
            cal_md = "Nothing adopted: no fit to calibrate."
        else:
            calibration, interval = both
            cal_table = calibration_table(interval, calibration)
            atomic_write_text(out / "calibration.csv", cal_table.to_csv(index=False))
            calibrated = calibration.model
            head = (f"The adopted fit ({adopting.adopted}) calibrated through the logs' data "
                    f"chain ({args.calibrate} replicates each: new drives for the 95 % interval, "
                    f"the same drives for the bias-corrected value; {interval.health}; "
                    f"{calibration.health}).")
            cal_md = "\n".join([head, "", cal_table.to_markdown(index=False, floatfmt=".4g")])
            print(cal_table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    table = ranking.table
    keep = [c for c in ("effect", "rank", "error_drop", "drop_lower95", "drop_upper95", "delta_bic",
                        "delta_aicc", "rank_first_freq", "adopted", "health", "parameters", "flags")
            if c in table.columns]
    atomic_write_text(out / "ranking.csv", table[keep].to_csv(index=False))

    from drift.lab.rank import REFERENCE

    reference = ranking.fits[REFERENCE].model
    preds = {"persistence": persistence(held_all, (*horizons, "free")),
             f"{args.model} (re-fit)": predict(reference, held_all, horizons)}
    if final is not None:
        preds[f"+ {' + '.join(adopted)}"] = predict(final, held_all, horizons)
    if calibrated is not None:
        preds[f"+ {' + '.join(adopted)} (calibrated)"] = predict(calibrated, held_all, horizons)
    md = comparison_report(held_all, preds, out, figures=not args.no_figures,
                           title=f"Diagnosis of {args.model} on {len(held)} held-out log(s)")
    text = "\n".join([
        f"# drift diagnose: {args.model}", "",
        f"Training logs: {', '.join(n for n, _ in train)}. Held out: {', '.join(n for n, _ in held)}.", "",
        "## Data left out", "", flagged_md, "",
        "## Ranking of the candidate effects", "", ranking.verdict, "",
        table[keep].to_markdown(index=False, floatfmt=".4g"), "",
        *(["## Calibration through the data chain", "", cal_md, ""] if chain is not None else []),
        md])
    atomic_write_text(out / "report.md", text + "\n")
    print(table[keep].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\nverdict: {ranking.verdict}")
