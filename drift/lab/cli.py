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
every log (:func:`keep_region`); ``--refit-adopted`` re-fits, in the greedy loop, the effects
adopted in earlier rounds. Written to ``--out``: ``report.md`` (first the verdict and a table
of the rounds, :func:`first_screen`; then every round of the greedy loop, its stop verdict),
``ranking.csv`` (one row per round and candidate: ``round, effect, rank, error_drop,
delta_bic, adopted, plausible``, the fitted parameters and, for a stand-in, why its values are
not plausible), ``final_model.json`` (the model the run arrives at — the last adopted one,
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
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

MODELS = ("sigma_s", "sigma_c", "sigma_rw", "bare")
#: re-fitted too, by default, for a model file that is new (not written by ``drift diagnose``):
#: the steering gains and the CoM position along the wheelbase (``lr`` stays: the wheelbase
#: changes with ``lf``), which a new car's file rarely has right.
NEW_MODEL_FIT = ("steer_left", "steer_right", "lf")
#: the flag kinds whose rows are fitted and scored unless ``--include-flagged`` says otherwise.
INCLUDED_FLAGS = "deadman,yaw_rate_wrap"
#: the name a diagnose output directory's manifest gives its command.
COMMAND = "drift diagnose"
#: why rows of each flag kind are unreliable (report text), for the kinds left out by default.
FLAG_REASONS = {
    "packet_gap": "no on-board packet arrived: commands and measurements are stale holds",
    "clock": "packet arrival disagrees with its stamp: the commands' timing is unknown",
    "pose_outlier": "a motion-capture glitch in the pose the velocities are derived from",
    "truncated": "the file ends inside its last row, which may be cut short",
    "deadman": "dead-man released",
    "yaw_rate_spike": "the recorded yaw rate disagrees with the pose there",
    "yaw_rate_wrap": "the recorded yaw rate was taken across the yaw's wrap (unwrapped exactly)",
}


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
    parser.add_argument("--refit-adopted", action="store_true",
                        help="with --greedy: re-fit the parameters of every effect adopted in an "
                             "earlier round with the base ones in the later rounds (an effect "
                             "adopted while another was missing gives back what it absorbed)")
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


def fit_parameters(args, model) -> tuple[str, ...]:
    """The parameters re-fitted with every candidate: ``--fit`` or the default (module docstring)."""
    from drift.lab.fit import DEFAULT_BASE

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
    return DEFAULT_BASE + (NEW_MODEL_FIT if is_new_model_file(args.model) else ())


def check_wheel_radius(name: str, fmt_radius, model_radius: float) -> None:
    """``ValueError`` when a log's wheel radius (its format's) is not the model's (0.5 %)."""
    if fmt_radius is None or model_radius is None:
        return
    if abs(float(fmt_radius) - model_radius) > 0.005 * model_radius:
        raise ValueError(f"{name}: the log format's wheel radius {float(fmt_radius):g} m is not the "
                         f"model's wheel_radius {model_radius:g} m: omega = wheel_speed / radius "
                         f"would be compared with a model of another radius (a wrong radius "
                         f"shows as wheel slip everywhere); make them agree (the format's "
                         f"wheel_radius_m or the model file's wheel_radius)")


_PIECE = re.compile(r"(.+)@(\d+(?:\.\d*)?)?:(\d+(?:\.\d*)?)?")


def split_piece(text: str) -> tuple[Path, tuple[float, float] | None]:
    """``LOG@START:STOP`` -> ``(Path(LOG), (start, stop))`` in seconds (an end left out: 0 or
    infinity); anything else (a file whose name holds no such suffix) -> ``(Path(text), None)``.
    A piece that is empty or backwards is refused with ``ValueError``, and so is a suffix
    ``@...`` after an existing log that is not ``START:STOP`` in plain non-negative seconds."""
    m = _PIECE.fullmatch(text)
    if Path(text).is_file():
        return Path(text), None
    if m is None:
        head, at, spec = text.rpartition("@")
        if at and Path(head).is_file():
            raise ValueError(f"{text}: the piece @{spec} is not START:STOP in seconds from the "
                             f"log's first row (plain non-negative numbers, either end may be "
                             f"left out: {head}@0:10, {head}@10:)")
        return Path(text), None
    lo = float(m.group(2)) if m.group(2) else 0.0
    hi = float(m.group(3)) if m.group(3) else math.inf
    if not lo < hi:
        raise ValueError(f"{text}: the piece {lo:g}:{hi:g} s is empty (START must be below STOP)")
    return Path(m.group(1)), (lo, hi)


def cut_piece(table, piece: tuple[float, float], name: str):
    """The rows of one log with ``start <= t - t_first < stop`` (seconds; 1 µs tolerance)."""
    import numpy as np

    t = table["t"].to_numpy(dtype=float)
    rel = t - t[0]
    keep = (rel >= piece[0] - 1e-6) & (rel < piece[1] - 1e-6)
    if not keep.any():
        raise ValueError(f"{name}: no row in the piece {piece[0]:g}:{piece[1]:g} s (the log "
                         f"lasts {rel[-1]:.2f} s)")
    if keep.sum() < 2:
        raise ValueError(f"{name}: the piece {piece[0]:g}:{piece[1]:g} s holds one row: no step "
                         f"to fit or score (a piece needs at least two rows)")
    return table[np.asarray(keep)].reset_index(drop=True)


def load_datasets(paths, fmt=None, wheel_radius: float | None = None) -> list[tuple[str, "object"]]:
    """``[(name, tidy DataFrame)]``: one entry per episode, episodes renumbered 0, 1, ... in order.

    A ``.csv`` with a ``.json`` sidecar beside it is a tidy dataset (several episodes each become
    one log); anything else is read as a raw DART log and converted. The same log twice (the
    raw file's SHA-256, which a tidy dataset's sidecar records per episode) is refused with
    ``ValueError`` naming both. ``fmt``: the :class:`~drift.logs.LogFormat` of raw logs (default
    DART); ``wheel_radius`` (m): the model's, checked against each log's format
    (:func:`check_wheel_radius`).
    """
    from drift.data.registry import sha256_file
    from drift.logs import DART, convert_file, read_tidy

    fmt = DART if fmt is None else fmt

    out, seen = [], {}

    def add(name, table, key, piece):
        lo, hi = piece if piece is not None else (0.0, math.inf)
        for other, (a, b) in seen.get(key, []):
            if lo < b and a < hi:
                raise ValueError(
                    f"{other} and {name} are the same log (sha256 {key[:12]}...)"
                    + (" and their pieces overlap" if piece is not None or b < math.inf else "")
                    + ": a log given twice would be both fitted and held out; give it once "
                      "(or pieces that do not overlap, LOG@START:STOP)")
        seen.setdefault(key, []).append((name, (lo, hi)))
        if piece is not None:
            table = cut_piece(table, piece, name)
        out.append((name, table))

    names = dataset_names(paths)
    samples = []
    for p, label in zip(paths, names):
        path, piece = split_piece(str(p))
        spec = "" if piece is None else "@" + str(p).rsplit("@", 1)[1]
        if not path.is_file():
            raise FileNotFoundError(f"dataset {path} does not exist")
        if path.suffix == ".csv" and path.with_suffix(".json").is_file():
            table, meta = read_tidy(path)
            episodes = {int(e["episode"]): e for e in meta.get("episodes", [])
                        if isinstance(e, dict) and "episode" in e}
            for ep, e in episodes.items():
                check_wheel_radius(f"{label}#{ep}", (e.get("format") or {}).get("wheel_radius_m"),
                                   wheel_radius)
            for ep, part in table.groupby("episode", sort=True):
                e = episodes.get(int(ep), {})
                key = e.get("sha256") or f"{sha256_file(path)}#{ep}"
                add(f"{label}#{ep}{spec}", part.reset_index(drop=True), key, piece)
                samples.append((out[-1][0], out[-1][1], e.get("t0_pose_clock_s")))
        else:
            check_wheel_radius(label, fmt.wheel_radius_m, wheel_radius)
            tidy = convert_file(path, fmt)
            add(label + spec, tidy.data, tidy.provenance["sha256"] or sha256_file(path), piece)
            samples.append((out[-1][0], out[-1][1], tidy.provenance.get("t0_pose_clock_s")))
    check_same_samples(samples)
    renumbered = []
    for i, (name, df) in enumerate(out):
        df = df.copy()
        df["episode"] = i
        renumbered.append((name, df))
    return renumbered


def dataset_names(paths) -> list[str]:
    """The name each dataset argument goes by in messages, ``--heldout`` and the report: its
    file name, or the path as given when another argument names another file of that name."""
    files = [split_piece(str(p))[0] for p in paths]
    where: dict[str, set] = {}
    for f in files:
        where.setdefault(f.name, set()).add(f.resolve())
    return [f.name if len(where[f.name]) == 1 else str(f) for f in files]


#: two logs whose pose agrees within these (m, rad) at this many moving control steps (1 s) at
#: the same pose-clock times hold the same samples: one recording, whatever its bytes.
SAME_POSITION_M, SAME_YAW_RAD, SAME_ROWS = 0.005, 0.02, 20


def _moving_pose(table, t0):
    """``(clock, x, y, psi)`` of the rows where the car moves (``STILL``): the samples that
    identify a recording (a car standing still looks alike in any log)."""
    import numpy as np

    t = table["t"].to_numpy(dtype=float) + (float(t0) if t0 is not None else 0.0)
    moving = np.zeros(len(table), dtype=bool)
    for s, still in STILL.items():
        if s in table.columns:
            moving |= np.abs(table[s].to_numpy(dtype=float)) >= still
    return (t, *(table[c].to_numpy(dtype=float) for c in ("x", "y", "psi")), moving)


def check_same_samples(samples) -> None:
    """``ValueError`` when two logs (``[(name, tidy table, pose-clock time of its t = 0 or
    None)]``) hold the same samples: at :data:`SAME_ROWS` or more moving rows of one, the
    other's pose (interpolated at the same pose-clock time) is within :data:`SAME_POSITION_M`
    and :data:`SAME_YAW_RAD`. So a log re-saved with other bytes (line endings, a cut, a tidy
    dataset of it) is found as well as a byte-identical copy."""
    import numpy as np

    poses = [(name, _moving_pose(table, t0)) for name, table, t0 in samples]
    for i, (name, (t, x, y, psi, moving)) in enumerate(poses):
        for other, (u, xo, yo, po, _) in poses[:i]:
            inside = moving & (t >= u[0]) & (t <= u[-1])
            if inside.sum() < SAME_ROWS:
                continue
            ti = t[inside]
            turn = np.angle(np.exp(1j * (psi[inside] - np.interp(ti, u, po))))   # modulo 2 pi
            near = ((np.hypot(x[inside] - np.interp(ti, u, xo), y[inside] - np.interp(ti, u, yo))
                     <= SAME_POSITION_M) & (np.abs(turn) <= SAME_YAW_RAD))
            if near.sum() >= SAME_ROWS:
                raise ValueError(
                    f"{other} and {name} are the same log: the pose agrees at {int(near.sum())} "
                    f"moving control steps at the same times, "
                    f"though the files differ (another copy, cut or re-saved): a log given twice "
                    f"would be both fitted and held out; give it once (or pieces that do not "
                    f"overlap, LOG@START:STOP)")


def leave_out_flagged(logs, include=("deadman", "yaw_rate_wrap")):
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
        kept.append((name, _stretches(df, ~out, number)))
        number = int(kept[-1][1]["episode"].max()) + 1
    n_out = sum(len(d) for _, d in logs) - sum(len(d) for _, d in kept)
    return kept, {"rows": n_out, "of": total, "by_kind": by_kind, "logs_dropped": dropped,
                  "included": sorted(include)}


def _stretches(df, keep, first: int):
    """The rows ``keep`` of ``df``, each run of consecutive kept rows its own episode (numbered
    from ``first``), so that no prediction window spans a left-out row."""
    import numpy as np

    out = df[keep].copy()
    run = np.cumsum(np.r_[True, np.diff(np.flatnonzero(keep)) > 1])
    out["episode"] = first + run - 1
    return out.reset_index(drop=True)


#: the operating regions ``--region`` selects, by the driving direction (rows moving at least
#: 0.05 m/s): forward (throttle not against the motion), reverse, braking (throttle against a
#: forward motion).
REGIONS = ("forward", "reverse", "braking")


def region_rows(df, region: str):
    """Boolean mask of the rows of ``df`` in ``region`` (:data:`REGIONS`)."""
    import numpy as np

    vx = df["vx"].to_numpy(dtype=float)
    thr = df["throttle_cmd"].to_numpy(dtype=float)
    masks = {"forward": (vx > STILL["vx"]) & (thr >= 0.0), "reverse": vx < -STILL["vx"],
             "braking": (vx > STILL["vx"]) & (thr < 0.0)}
    if region not in masks:
        raise ValueError(f"--region {region!r}: regions are {', '.join(REGIONS)}")
    return masks[region]


def keep_region(logs, region: str | None):
    """Logs cut to the rows of ``region`` (each stretch its own episode, as flagged rows are cut),
    and the report's sentence; ``(logs, "")`` without a region. A log with no row there goes."""
    if region is None:
        return logs, ""
    kept, number, rows, total = [], 0, 0, 0
    for name, df in logs:
        mask = region_rows(df, region)
        total += len(df)
        if mask.any():
            kept.append((name, _stretches(df, mask, number)))
            number = int(kept[-1][1]["episode"].max()) + 1
            rows += int(mask.sum())
    if not kept:
        raise ValueError(f"--region {region}: no row of the logs is in it")
    return kept, (f"Region {region} (--region): ranking, fitting and scoring on its {rows} of "
                  f"{total} rows only ({_REGION_TEXT[region]}).")


_REGION_TEXT = {"forward": "vx > 0.05 m/s, the throttle at or above neutral",
                "reverse": "vx < -0.05 m/s", "braking": "vx > 0.05 m/s, the throttle below neutral"}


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
    if left_out.get("region"):
        text += " " + left_out["region"]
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


_HELD = re.compile(r"(.+?)(#\d+)?(@[^@/]*)?")


def _held_keys(h: str, labels, files) -> list[str]:
    """The log names (label, ``#episode``, ``@piece`` as :func:`load_datasets` gives them) that
    one ``--heldout`` value means. Its file part is matched by path to the dataset argument
    naming the same file; a bare file name that is no such path matches by name, and is refused
    (``ValueError``) when arguments of that name are different files."""
    m = _HELD.fullmatch(h)
    part, rest = (h, "") if Path(h).is_file() or m is None else (m.group(1), h[len(m.group(1)):])
    by_path = [lab for lab, f in zip(labels, files) if Path(part).is_file()
               and f.is_file() and f.resolve() == Path(part).resolve()]
    if by_path:
        return [by_path[0] + rest]
    if Path(part).name != part:                  # a path that names no dataset given
        return []
    named = {f.resolve(): lab for lab, f in zip(labels, files) if f.name == part}
    if len(named) > 1:
        raise ValueError(f"--heldout {h}: the datasets given hold {len(named)} different files "
                         f"named {part} ({', '.join(sorted(named.values()))}); give the path")
    return [lab + rest for lab in named.values()]


def _name_forms(name: str, labels) -> set[str]:
    """What a log's ``name`` answers to in ``--heldout``: itself, its dataset, its episode and
    its piece as spelled on the command line (``dataset.csv@10:`` for ``dataset.csv#0@10:``)."""
    label = max((lab for lab in labels if name.startswith(lab)), key=len, default=name)
    rest = name[len(label):]
    episode, _, piece = rest.partition("@")
    forms = {name, label, label + episode}
    if piece:
        forms.add(f"{label}@{piece}")
    return forms


def split(logs, heldout, given=None, dropped=()):
    """Training and held-out lists of ``(name, table)`` by whole log.

    ``given``: the dataset arguments, to match a held-out path to the argument naming the same
    file (default: the logs' names); ``dropped``: names of logs given whose rows were all left
    out (flagged), for the message when one is held out."""
    if heldout:
        if given is None:                   # the logs' datasets, from their names
            given = list(dict.fromkeys(_HELD.fullmatch(n).group(1) for n, _ in logs))
        given = [str(g) for g in given]
        labels = dataset_names(given)
        files = [split_piece(g)[0] for g in given]
        wanted, unknown, gone = set(), [], []
        every = [n for n, _ in logs] + list(dropped)
        for h in heldout:
            keys = _held_keys(str(h), labels, files)
            hits = {n for n in every if _name_forms(n, labels) & set(keys)}
            if not hits:
                unknown.append(str(h))
            elif not hits - set(dropped):
                gone.append(str(h))
            wanted |= hits
        if unknown:
            raise ValueError(f"--heldout names logs that were not given: {sorted(unknown)} (the "
                             f"logs given: {', '.join(labels)})")
        if gone:
            raise ValueError(f"--heldout {', '.join(gone)}: every row of it was left out as "
                             f"flagged (the kinds --include-flagged does not name), so nothing "
                             f"of it is left to hold out")
        held = [(n, d) for n, d in logs if n in wanted]
        train = [(n, d) for n, d in logs if n not in wanted]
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
    if any("#" in n or "@" in n for n in train_names):
        raise ValueError("--calibrate works on whole raw logs of `drift simulate`, not tidy "
                         "datasets or pieces of logs")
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
    """``--effects`` as candidates (None: the default), each checked against the model; and
    ``ValueError`` when nothing would be ranked."""
    from drift.lab.rank import MISSET, misset_candidates
    from drift.vehicle import EFFECTS, get_effect

    have = list(model.effect_names)
    candidates, seen = None, set()
    if args.effects is not None:
        candidates = []
        for n in (n.strip() for n in args.effects.split(",") if n.strip()):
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
    if not pool and (getattr(args, "no_misset", False) or not misset_candidates(model)):
        raise ValueError(f"no candidate effect to rank: the model has every effect given "
                         f"(its effects: {', '.join(have) or 'none'})"
                         + ("" if getattr(args, "no_misset", False) else
                            "; none of them has parameters to re-fit"))
    return candidates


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
    include = tuple(k.strip() for k in (args.include_flagged or "").split(",") if k.strip())
    out = Path(args.out)
    previous = functools.partial(manifest_lists, command=COMMAND)
    inputs = run_inputs(args)
    logs, left_out = leave_out_flagged(load_datasets(args.datasets, fmt, model.params.wheel_radius),
                                       include)
    train, held = split(logs, args.heldout, args.datasets, left_out["logs_dropped"])
    if getattr(args, "region", None):
        held_names = {n for n, _ in held}
        both, left_out["region"] = keep_region(train + held, args.region)
        train = [(n, d) for n, d in both if n not in held_names]
        held = [(n, d) for n, d in both if n in held_names]
    check_moving(train, "training")
    check_moving(held, "held-out")
    chain = None
    if args.calibrate is not None:
        chain = simulated_chain(args.datasets, [n for n, _ in train])
    with fresh_output_directory(out, previous, COMMAND, force=args.force,
                                inputs=inputs) as work:
        _run(args, model, candidates, train, held, chain, left_out, work, fit_params)
        write_manifest(work, COMMAND)
    print(f"wrote {out / 'report.md'}, {out / 'ranking.csv'}, {out / 'final_model.json'}")
    return 0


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
    the adopted effect, the held-out error before and after it, and the candidates that would
    have passed but are stand-ins (values outside their plausible range)."""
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


def _run(args, model, candidates, train, held, chain, left_out, out, fit_params=None) -> None:
    """Steps (1)-(3) of the module docstring, every file written into ``out``."""
    import pandas as pd

    from drift.lab.baselines import persistence
    from drift.lab.fit import DEFAULT_BASE
    from drift.lab.model_io import model_card, save_model
    from drift.lab.predict import predict
    from drift.lab.rank import NONE_OF_THE_ABOVE, REFERENCE, measured_states
    from drift.lab.report import comparison_report
    from drift.lab.store import stored_greedy
    from drift.paths import atomic_write_text

    fit_params = tuple(fit_params or DEFAULT_BASE)
    options = {"fit_params": fit_params, "n_boot": int(getattr(args, "boot", 200))}
    if args.horizon is not None:
        options["horizon"] = int(args.horizon)
    fit_options = {k: int(v) for k, v in (("n_starts", getattr(args, "starts", None)),
                                          ("max_nfev", getattr(args, "max_nfev", None)),
                                          ("stride", getattr(args, "stride", None)))
                   if v is not None}
    for k, v in fit_options.items():
        if v < 1:
            raise ValueError(f"--{k.replace('_', '-').replace('n-starts', 'starts')} must be at "
                             f"least 1, got {v}")
    if fit_options:
        options["fit_options"] = fit_options
    if args.greedy and getattr(args, "refit_adopted", False):
        options["refit_adopted"] = True     # only when asked: the stored loops keep their keys
    rounds = int(getattr(args, "max_rounds", 4)) if args.greedy else 1
    if rounds < 1:
        raise ValueError(f"--max-rounds must be at least 1, got {rounds}")
    store = getattr(args, "result_store", "user")
    store = None if store == "off" else store
    store_md = store_text(store)
    misset = not getattr(args, "no_misset", False)
    horizons = sorted({1, 5, 10, 20} | ({int(args.horizon)} if args.horizon else set()))
    train_df = [d for _, d in train]
    held_all = pd.concat([d for _, d in held], ignore_index=True)
    states = measured_states(pd.concat(train_df, ignore_index=True), held_all)

    label = args.model if args.model in MODELS else Path(args.model).name    # a file by its name
    print(f"model {label} (effects: {', '.join(model.effect_names) or 'none'}); "
          f"{len(train)} training log(s), {len(held)} held out: {', '.join(n for n, _ in held)}")
    print(f"re-fitted with every candidate: {', '.join(fit_params)}")
    print(store_md)
    flagged_md = left_out_text(left_out)
    print(flagged_md)
    # one round without --greedy: the same as the greedy loop's first round and its adoption
    history = stored_greedy(model, train_df, [d for _, d in held], candidates, misset=misset,
                            max_rounds=rounds, store=store, progress=True, **options)
    rankings = list(history.rankings)
    if not rankings:
        raise ValueError("no candidate effect left to rank (every one given is in the model)")
    final = history.model if history.adopted else None
    adopted = list(history.adopted)
    adopting = ([r for r in rankings if r.adopted] or [rankings[0]])[-1]
    ranking = rankings[0]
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
    keep_cols = ("effect", "rank", "heldout_error", "error_drop", "drop_lower95", "drop_upper95",
                 "delta_bic", "delta_aicc", "rank_first_freq", "adopted", "plausible", "health",
                 "parameters", "stand_in", "flags")
    tables = []
    for i, r in enumerate(rankings):
        t = r.table[[c for c in keep_cols if c in r.table.columns]].copy()
        t.insert(0, "round", i + 1)
        tables.append(t)
    all_rounds = pd.concat(tables, ignore_index=True)
    atomic_write_text(out / "ranking.csv", all_rounds.to_csv(index=False))

    # the final model: the last adopted one, else the re-fitted reference of the last round
    final_model = final if final is not None else rankings[-1].fits[REFERENCE].model
    what = (f"{label} + {' + '.join(adopted)}" if adopted
            else f"{label}, re-fitted (nothing adopted)")
    source = f"{COMMAND} {' '.join(Path(p).name for p in args.datasets)}"
    save_model(out / "final_model.json", final_model,
               description=f"{what}; re-fitted: {', '.join(fit_params)}", source=source)
    atomic_write_text(out / "model_card.md",
                      f"{model_card(final_model, 'Model card: the final model')}\n\n"
                      f"{model_card(model, f'Model card: the model given ({label})')}\n")
    # the model of every round: its re-fitted reference and, when one was adopted, the adoption
    (out / "rounds").mkdir()
    for i, r in enumerate(rankings):
        save_model(out / "rounds" / f"round_{i + 1}_refit.json", r.fits[REFERENCE].model,
                   description=f"round {i + 1}: {' + '.join(r.model.effect_names) or 'no effects'},"
                               f" re-fitted ({', '.join(fit_params)})", source=source)
        if r.adopted:
            save_model(out / "rounds" / f"round_{i + 1}_adopted.json", r.fits[r.adopted].model,
                       description=f"round {i + 1}: + {r.adopted}", source=source)

    reference = ranking.fits[REFERENCE].model
    preds = {"persistence": persistence(held_all, (*horizons, "free"), states=states),
             f"{label} (nominal, before re-fit)": predict(model, held_all, horizons),
             f"{label} (re-fit)": predict(reference, held_all, horizons)}
    if final is not None:
        preds[f"+ {' + '.join(adopted)}"] = predict(final, held_all, horizons)
    if calibrated is not None:
        preds[f"+ {' + '.join(adopted)} (calibrated)"] = predict(calibrated, held_all, horizons)
    md = comparison_report(held_all, preds, out, figures=not args.no_figures, states=states,
                           title=f"Diagnosis of {label} on {len(held)} held-out log(s)",
                           episode_names={int(ep): n for n, d in held
                                          for ep in pd.unique(d["episode"])})
    scale = ranking.fits[REFERENCE].scale
    unit = ERROR_UNIT.format(scales=", ".join(f"{s} {scale[s]:.3g}" for s in states))
    rounds_md = []
    for i, r in enumerate(rankings):
        where = ([f"Where the remaining error lives ({NONE_OF_THE_ABOVE}: a ridge model of the "
                  f"residual on the states and commands): {r.residual_where}.", ""]
                 if r.residual_where else [])
        rounds_md += [f"### Round {i + 1}: from {', '.join(r.model.effect_names) or 'no effects'}",
                      "", r.verdict, "", *where, tables[i].drop(columns="round").to_markdown(
                          index=False, floatfmt=".4g"), ""]
    stop = ("Stop: one round (no --greedy)." if not args.greedy else
            f"Stop after round {len(rankings)}: {rankings[-1].verdict}" if rankings[-1].adopted is None
            else f"Stop after round {len(rankings)}: no candidate left or the round limit reached")
    final_md = (
        f"Final model: `final_model.json` ({what}; `drift diagnose --model final_model.json` and "
        f"`RealWorldConfig(sim_model=...)` accept it). "
        + (f"The effect(s) that did it: {', '.join(adopted)} (held-out error "
           + ", ".join(f"round {i + 1} {r.errors[REFERENCE]:.4g} -> {r.errors[r.adopted]:.4g}"
                       for i, r in enumerate(rankings) if r.adopted) + "). "
           if adopted else "No effect was adopted. ")
        + "Every round's models are in `rounds/`; the equation and unit of every parameter of "
          "the final model and of the model given: `model_card.md`.")
    text = "\n".join([
        f"# drift diagnose: {label}", "",
        "## Verdict", "", final_md, "", stop, "", first_screen(rankings), "",
        *[n + "\n" for n in driving_notes(held_all, states)],
        *([left_out["region"], ""] if left_out.get("region") else []),
        f"Training logs: {', '.join(n for n, _ in train)}. Held out: {', '.join(n for n, _ in held)}.",
        "", f"Re-fitted with every candidate: {', '.join(fit_params)}.", "", store_md, "",
        "## Data left out", "", flagged_md, "",
        "## Ranking of the candidate effects", "", unit, "",
        "Candidates `refit:<effect>` re-fit an effect the model already has (mis-set, not "
        "missing)." if misset else "", "",
        *rounds_md, stop, "", final_md, "",
        *(["## Calibration through the data chain", "", cal_md, ""] if chain is not None else []),
        md])
    atomic_write_text(out / "report.md", text + "\n")
    print(all_rounds.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\nverdict: {rankings[-1].verdict if args.greedy else ranking.verdict}")
    print(stop)
