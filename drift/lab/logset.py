"""The logs of one diagnosis: loading, pieces, the same log twice, flagged rows, operating
regions and the split into training and held-out logs (:func:`select_logs`, :class:`LogSet`).

Datasets are the adapter's tidy output (``.csv`` with its ``.json`` sidecar; each episode one
log, named ``dataset.csv#2``) or raw logs of a :class:`~drift.logs.LogFormat` (default DART),
converted on reading; a piece of a log is ``LOG@START:STOP`` (seconds from its first row).
The same log twice (by content hash, or by the same samples) is refused: it would sit in both
the training and the held-out set. Rows the adapter flagged (``flag_mask``) are left out,
except the kinds :data:`INCLUDED_FLAGS` (or the caller's) names, each log cut at its left-out
rows into separate stretches (episodes). Logs are split by whole log: the held-out ones named,
else the last third (at least one). Every problem is a ``ValueError`` (or
``FileNotFoundError``) naming the file; the raw data are only read.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

#: the flag kinds whose rows are fitted and scored unless ``--include-flagged`` says otherwise.
INCLUDED_FLAGS = "deadman,yaw_rate_wrap"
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


@dataclass(frozen=True)
class LogSet:
    """The logs of one diagnosis, split by whole log (:func:`select_logs`).

    ``train``, ``held``: ``((name, tidy DataFrame), ...)``, the names as the report and
    ``--heldout`` spell them (``dataset.csv#0``, ``run.csv@10:``), episodes numbered over all
    logs; ``left_out``: the rows left out (:func:`leave_out_flagged`'s count, with the region's
    sentence under ``"region"`` when one was kept, :func:`keep_region`); ``chain``: the training
    logs' data chain (:func:`simulated_chain`) or None; ``datasets``: the datasets as given (the
    final model's ``source`` names their files)."""

    train: tuple
    held: tuple
    left_out: Mapping[str, Any] = field(default_factory=lambda: {
        "rows": 0, "of": 0, "by_kind": {}, "logs_dropped": [], "included": []})
    chain: Any = None
    datasets: tuple[str, ...] = ()


def select_logs(datasets: Sequence, heldout: Sequence[str] | None = None, *, fmt=None,
                wheel_radius: float | None = None,
                include_flagged: str | Sequence[str] = INCLUDED_FLAGS,
                region: str | None = None, calibrate: bool = False) -> LogSet:
    """The :class:`LogSet` of ``datasets``: file paths (tidy datasets, raw logs, pieces
    ``LOG@START:STOP``; :func:`load_datasets` with ``fmt`` and the model's ``wheel_radius``) or
    logs already loaded, ``[(name, tidy DataFrame)]``.

    Steps: (1) load; (2) leave out the flagged rows but the kinds ``include_flagged`` names
    (comma-separated or a sequence); (3) split by whole log (:func:`split`, ``heldout`` names
    or paths; default the last third); (4) with ``region``, keep that region's rows of every
    log (:func:`keep_region`); (5) refuse a set where the car never moves; (6) with
    ``calibrate``, the training logs' data chain (:func:`simulated_chain`, paths only).
    """
    include = (tuple(k.strip() for k in include_flagged.split(",") if k.strip())
               if isinstance(include_flagged, str) else tuple(include_flagged))
    loaded = all(isinstance(d, tuple) and len(d) == 2 for d in datasets)
    given = [str(n) for n, _ in datasets] if loaded else [str(p) for p in datasets]
    # 1-2. load, leave out the flagged rows
    logs = ([(str(n), d) for n, d in datasets] if loaded
            else load_datasets(datasets, fmt, wheel_radius))
    logs, left_out = leave_out_flagged(logs, include)
    # 3. split by whole log
    train, held = split(logs, heldout, None if loaded else given, left_out["logs_dropped"])
    # 4. one operating region
    if region:
        held_names = {n for n, _ in held}
        both, left_out["region"] = keep_region(train + held, region)
        train = [(n, d) for n, d in both if n not in held_names]
        held = [(n, d) for n, d in both if n in held_names]
    # 5. something to fit and score
    check_moving(train, "training")
    check_moving(held, "held-out")
    # 6. the data chain of the calibration
    chain = simulated_chain(given, [n for n, _ in train]) if calibrate else None
    return LogSet(tuple(train), tuple(held), left_out, chain, tuple(given))
