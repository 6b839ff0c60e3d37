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
others. Exit status 0 on success, 2 on bad input (with a message naming it).
"""

from __future__ import annotations

import sys
from pathlib import Path

MODELS = ("sigma_s", "sigma_c", "sigma_rw", "bare")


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
    parser.add_argument("--out", default="diagnosis", help="output directory (default ./diagnosis)")


def make_model(name: str):
    """The named model: Σs, Σc's nominal model, Σrw's nominal model, or the bare single track."""
    from drift.vehicle import Model, sigma_c, sigma_s

    if name == "sigma_s":
        return sigma_s()
    if name == "sigma_c":
        return sigma_c().model
    if name == "sigma_rw":
        from drift.realworld import sigma_rw

        return sigma_rw().model
    if name == "bare":
        return Model()
    raise ValueError(f"unknown model {name!r}; choose from {MODELS}")


def load_datasets(paths) -> list[tuple[str, "object"]]:
    """``[(name, tidy DataFrame)]``: one entry per episode, episodes renumbered 0, 1, ... in order.

    A ``.csv`` with a ``.json`` sidecar beside it is a tidy dataset (several episodes each become
    one log); anything else is read as a raw DART log and converted.
    """
    from drift.logs import DART, convert_file, read_tidy

    out = []
    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise FileNotFoundError(f"dataset {p} does not exist")
        if path.suffix == ".csv" and path.with_suffix(".json").is_file():
            table, _ = read_tidy(path)
            for ep, part in table.groupby("episode", sort=True):
                out.append((f"{path.name}#{ep}", part.reset_index(drop=True)))
        else:
            out.append((path.name, convert_file(path, DART).data))
    renumbered = []
    for i, (name, df) in enumerate(out):
        df = df.copy()
        df["episode"] = i
        renumbered.append((name, df))
    return renumbered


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

    dirs = {Path(p).resolve().parent for p in paths}
    if len(dirs) != 1 or not (next(iter(dirs)) / "truth.json").is_file():
        raise ValueError("--calibrate needs the logs' data chain: the truth.json that `python -m "
                         "drift simulate` writes beside its logs (one directory for all the "
                         "logs); real logs have no simulator of their recorder here")
    truth = json.loads((next(iter(dirs)) / "truth.json").read_text())
    if any("#" in n for n in train_names):
        raise ValueError("--calibrate works on the raw logs of `drift simulate`, not tidy datasets")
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
    try:
        return _main(args)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        message = exc.args[0] if exc.args else str(exc)
        print(f"error: {message}", file=sys.stderr)
        return 2


def _main(args) -> int:
    import pandas as pd

    from drift.lab.baselines import persistence
    from drift.lab.predict import predict
    from drift.lab.rank import adopt, greedy, rank_effects
    from drift.lab.report import comparison_report
    from drift.paths import atomic_write_text

    model = make_model(args.model)
    candidates = None
    if args.effects:
        from drift.vehicle import get_effect

        candidates = [get_effect(n.strip()) for n in args.effects.split(",") if n.strip()]
    logs = load_datasets(args.datasets)
    train, held = split(logs, args.heldout)
    chain = None
    if args.calibrate is not None:
        if args.calibrate < 3:
            raise ValueError(f"--calibrate needs at least 3 replicates, got {args.calibrate}")
        chain = simulated_chain(args.datasets, [n for n, _ in train])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    options = {} if args.horizon is None else {"horizon": int(args.horizon)}
    horizons = sorted({1, 5, 10, 20} | ({int(args.horizon)} if args.horizon else set()))
    train_df = [d for _, d in train]
    held_all = pd.concat([d for _, d in held], ignore_index=True)

    print(f"model {args.model} (effects: {', '.join(model.effect_names) or 'none'}); "
          f"{len(train)} training log(s), {len(held)} held out: {', '.join(n for n, _ in held)}")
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
        "## Ranking of the candidate effects", "", ranking.verdict, "",
        table[keep].to_markdown(index=False, floatfmt=".4g"), "",
        *(["## Calibration through the data chain", "", cal_md, ""] if chain is not None else []),
        md])
    atomic_write_text(out / "report.md", text + "\n")
    print(table[keep].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\nverdict: {ranking.verdict}")
    print(f"wrote {out / 'report.md'}, {out / 'ranking.csv'}")
    return 0
