"""``python -m drift logs``: convert raw vehicle logs into a tidy dataset.

Command::

    python -m drift logs convert RAW... --format dart --out DIR [--name NAME]
                                 [--rate 20] [--surface S] [--first-episode 0]

Each RAW file becomes one episode (numbered from ``--first-episode`` in the
order given); ``DIR/<name>.csv`` holds them all (``--name``, default the raw file's stem,
``FIRST_to_LAST`` for several: :func:`drift.logs.adapter.dataset_name`) and ``DIR/<name>.json`` the
provenance (processing steps and parameters, clock alignment, flagged
segments). ``--format`` is a built-in format name or a format JSON file
(:class:`drift.logs.LogFormat`). Every file is converted before anything is
written, so a bad file leaves no partial dataset; the CSV and its sidecar are
replaced together; a raw file is only read, and an output that would land on
one is refused. Bad input (a bad or unreadable log, a binary file, an ``--out``
that is a file or cannot be written) prints one line ``error: FILE: problem``
and the exit status is 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drift.logs.adapter import ConvertOptions, TidyLog, convert_file, dataset_name, write_tidy
from drift.logs.formats import FORMATS, LogFormatError, get_format
from drift.paths import describe_os_error


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-command ``convert``."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    conv = sub.add_parser("convert", help="convert raw logs into a tidy dataset at the control rate")
    conv.add_argument("raw", nargs="+", type=Path, metavar="RAW", help="raw log files")
    conv.add_argument("--format", default="dart",
                      help=f"built-in format ({', '.join(sorted(FORMATS))}) or a format JSON file")
    conv.add_argument("--out", type=Path, required=True, help="output directory")
    conv.add_argument("--name", default=None,
                      help="dataset file name stem (default: the raw file's stem; for several "
                           "files FIRST_to_LAST)")
    conv.add_argument("--rate", type=float, default=ConvertOptions.rate_hz, help="control rate in Hz")
    conv.add_argument("--surface", default=None,
                      help="recording surface (default: the registry's, when the file is registered)")
    conv.add_argument("--first-episode", type=int, default=0, help="number of the first episode")


def summary(logs: list[TidyLog]) -> str:
    """One-screen text summary: per episode duration, rate, ranges and flagged segments."""
    lines = []
    for log in logs:
        p, d = log.provenance, log.data
        lines.append(f"episode {p['episode']}: {p['source']}")
        lines.append(f"  car {p['car']}; surface {p['surface']}; registry {p['registry_path'] or '-'}")
        lines.append(f"  {p['rows']} rows at {p['rate_hz']:g} Hz, {p['duration_s']:.2f} s; "
                     f"{p['pose']['rows']} pose rows, {p['packets']['count']} on-board packets; "
                     f"clock offset {p['clock']['offset_s']:.4f} s")
        ranges = "  ".join(f"{c} [{d[c].min():.3g}, {d[c].max():.3g}]"
                           for c in d.columns if c not in ("t", "episode", "flag_mask"))
        lines.append(f"  ranges: {ranges}")
        if not log.segments:
            lines.append("  flagged segments: none")
        for seg in log.segments:
            rows = f"rows {seg.rows[0]}-{seg.rows[1]}" if seg.rows else "no output row"
            lines.append(f"  flagged {seg.kind}: t {seg.t_start:.2f}..{seg.t_end:.2f} s ({rows}): {seg.note}")
    return "\n".join(lines)


def check_arguments(args: argparse.Namespace) -> None:
    """``ValueError`` for a ``--name`` that is not a plain visible file name (``''``, ``../..``,
    ``.hidden``: it would write outside ``--out`` or a hidden file; None: named after the input)
    or a raw file given twice (two episodes of one recording)."""
    name = args.name
    if name is not None and (not name or name != Path(name).name or name.startswith(".")
                             or name in ("..", ".")):
        raise ValueError(f"--name {name!r}: give a plain file name stem (no directory, not "
                         f"hidden), e.g. dataset")
    seen: dict = {}
    for path in args.raw:
        key = Path(path).resolve() if Path(path).exists() else Path(path)
        if key in seen:
            raise ValueError(f"{path}: given twice (as {seen[key]} too): one raw file is one "
                             f"episode")
        seen[key] = path


def main(args: argparse.Namespace) -> int:
    """Convert, write, print the summary; returns the exit status (2 for a bad log)."""
    try:
        check_arguments(args)
        fmt = get_format(args.format)
        options = ConvertOptions(rate_hz=args.rate)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    logs = []
    for k, path in enumerate(args.raw):
        try:
            logs.append(convert_file(path, fmt, episode=args.first_episode + k, surface=args.surface,
                                     options=options))
        except (LogFormatError, FileNotFoundError, IsADirectoryError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    first = {}
    for log in logs:                    # the same bytes under two names
        sha = log.provenance.get("sha256")
        if sha is not None and sha in first:
            print(f"error: {log.provenance['source']}: the same file as {first[sha]} (sha256 "
                  f"{sha[:12]}...): one recording is one episode", file=sys.stderr)
            return 2
        first[sha] = log.provenance["source"]
    try:
        csv_path, json_path = write_tidy(logs, args.out, args.name or dataset_name(args.raw))
    except OSError as exc:
        print(f"error: cannot write the dataset: {describe_os_error(exc)}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary(logs))
    print(f"wrote {csv_path} and {json_path}")
    return 0
