"""``python -m drift data``: list, fetch and verify the registered real-car datasets.

Commands::

    python -m drift data list [--mirror DIR]
    python -m drift data fetch (--all | PATTERN...) [--mirror DIR] [--no-download]
    python -m drift data build-registry [--manifest TSV] [--out CSV]

A PATTERN is a shell-style pattern matched against the registered path; a
pattern without wildcards matches every path that contains it.
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
from pathlib import Path

from drift.data import registry as reg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-commands ``list``, ``fetch`` and ``build-registry``."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p_list = sub.add_parser("list", help="list the registered files and where they are available")
    p_list.add_argument("--mirror", type=Path, help="mirror directory (default: drift.paths.datasets_mirror())")
    p_fetch = sub.add_parser("fetch", help="fetch registered files and verify their sha256")
    which = p_fetch.add_mutually_exclusive_group(required=True)
    which.add_argument("--all", action="store_true", help="every registered file")
    which.add_argument("patterns", nargs="*", default=[], metavar="PATTERN", help="paths to fetch")
    p_fetch.add_argument("--mirror", type=Path, help="mirror directory (default: drift.paths.datasets_mirror())")
    p_fetch.add_argument("--cache-dir", type=Path, default=reg.CACHE_DIR, help="download cache (default: data/cache)")
    p_fetch.add_argument("--no-download", action="store_true", help="use the mirror and the cache only")
    p_build = sub.add_parser("build-registry", help="regenerate data/registry.csv from the dataset MANIFEST.tsv")
    p_build.add_argument("--manifest", type=Path,
                         help="MANIFEST.tsv (default: <mirror>/dart-jetracer/MANIFEST.tsv)")
    p_build.add_argument("--out", type=Path, default=reg.REGISTRY_PATH, help="registry CSV to write")


def select(paths: list[str], patterns: list[str]) -> list[str]:
    """Registered paths matching any pattern (``fnmatch``; no wildcard means "contains")."""
    def matches(path: str, pattern: str) -> bool:
        if any(ch in pattern for ch in "*?["):
            return fnmatch.fnmatchcase(path, pattern)
        return pattern in path
    return [p for p in paths if any(matches(p, pat) for pat in patterns)]


def _list(args: argparse.Namespace) -> int:
    entries = reg.load_registry()
    mirror = args.mirror if args.mirror is not None else reg.default_mirror()
    print(f"{len(entries)} registered files; mirror: {mirror if mirror else 'none'}; cache: {reg.CACHE_DIR}")
    print(f"{'where':<7} {'bytes':>9}  {'content':<15} {'surface':<15} path")
    for entry in entries.values():
        where = "-"
        if mirror is not None and (Path(mirror) / entry.path).is_file():
            where = "mirror"
        elif (reg.CACHE_DIR / entry.path).is_file():
            where = "cache"
        print(f"{where:<7} {entry.bytes:>9}  {entry.content:<15} {entry.surface:<15} {entry.path}")
    return 0


def _fetch(args: argparse.Namespace) -> int:
    entries = reg.load_registry()
    chosen = list(entries) if args.all else select(list(entries), args.patterns)
    if not chosen:
        print(f"no registered path matches {args.patterns}", file=sys.stderr)
        return 2
    failures = 0
    for rel in chosen:
        try:
            path = reg.fetch(rel, mirror=args.mirror, cache_dir=args.cache_dir, registry=entries,
                             download=not args.no_download)
        except (reg.ChecksumError, reg.FetchError) as exc:
            failures += 1
            print(f"FAILED  {exc}", file=sys.stderr)
            continue
        print(f"ok      {path}")
    print(f"{len(chosen) - failures} of {len(chosen)} files verified")
    return 1 if failures else 0


def _build(args: argparse.Namespace) -> int:
    manifest = args.manifest
    if manifest is None:
        manifest = Path(reg.paths.datasets_mirror()) / reg.DART_PREFIX / "MANIFEST.tsv"
    entries = reg.build_registry(manifest)
    out = reg.write_registry(entries, args.out)
    print(f"wrote {len(entries)} entries to {out}")
    return 0


def main(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the process exit status (2 for a missing directory or file)."""
    try:
        return {"list": _list, "fetch": _fetch, "build-registry": _build}[args.action](args)
    except (FileNotFoundError, KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
