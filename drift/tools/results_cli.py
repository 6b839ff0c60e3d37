"""``python -m drift results``: check, verify and re-make the stored results (:mod:`drift.cache`).

* ``check [--store DIR]``: classify every file of the store (``data/results/`` by default): results
  of today's numerics versions, stale ones (another numerics version: no longer used), damaged or
  foreign files, pickles, array files without their json. Exit status 1 when any is not ok.
* ``verify [--sample K] [--name STUDY] [--rtol R --atol A]``: recompute results with today's code and
  compare them with the stored ones, bit for bit unless a tolerance is given. Without
  ``--sample``: the committed canaries (``data/results/canary/``, small results at smoke sizes,
  one per study); with it: ``K`` results of the store drawn at random (``--seed``), which may take
  as long as they took to compute. Exit status 1 when one differs; the message says which
  ``NUMERICS`` to bump.
* ``canaries [--name STUDY]``: compute the canaries with today's code and write them to
  ``data/results/canary/`` (after a change that alters numbers, with the bumped ``NUMERICS``).

See ``docs/results-store.md`` for the contributor workflow.
"""

from __future__ import annotations

import random
from pathlib import Path

from drift import cache


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("check", help="classify the files of a store")
    p.add_argument("--store", type=Path, default=None, help="store directory (default data/results)")
    p = sub.add_parser("verify", help="recompute stored results and compare")
    p.add_argument("--sample", type=int, default=None, metavar="K",
                   help="K results of the store instead of the canaries")
    p.add_argument("--name", action="append", default=None, help="only this study (repeatable)")
    p.add_argument("--store", type=Path, default=None, help="store directory (default data/results)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the sample")
    p.add_argument("--rtol", type=float, default=0.0, help="relative tolerance (default 0: bits)")
    p.add_argument("--atol", type=float, default=0.0, help="absolute tolerance (default 0)")
    p = sub.add_parser("canaries", help="recompute and write the committed canaries")
    p.add_argument("--name", action="append", default=None, help="only this study (repeatable)")


def _store(path: Path | None) -> Path:
    """The store directory: ``--store`` (which must be a directory) or ``data/results``."""
    store = Path(path) if path is not None else cache.DATA_DIR / "results"
    if not store.is_dir():
        raise ValueError(f"{store}: " + ("is not a directory" if store.exists()
                                         else "no such directory") + " (--store names a store)")
    return store


def _check_names(names) -> None:
    """``ValueError`` naming a ``--name`` that is no study."""
    unknown = [n for n in names or () if n not in cache.STUDIES]
    if unknown:
        raise ValueError(f"--name {', '.join(unknown)}: no such study; the studies are "
                         f"{', '.join(sorted(cache.STUDIES))}")


def _check(args) -> int:
    entries = cache.scan(_store(args.store))
    counts: dict[str, int] = {}
    for e in entries:
        counts[e.status] = counts.get(e.status, 0) + 1
        if e.status != "ok":
            print(f"{e.status:8s} {e.path.name}: {e.why}")
    print(", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "empty store")
    return int(any(e.status != "ok" for e in entries))


def _modules(name: str) -> str:
    return cache.STUDIES[name].split(":")[0]


def _verify(args) -> int:
    _check_names(args.name)
    if args.sample is not None and args.sample < 1:
        raise ValueError(f"--sample must be at least 1, got {args.sample}")
    if not (args.rtol >= 0 and args.atol >= 0):
        raise ValueError(f"--rtol and --atol must be at least 0, got {args.rtol} and {args.atol}")
    names = args.name or sorted(cache.STUDIES)
    if args.sample is None:
        paths = [p for n in names for p in cache.canary_files(n)]
        missing = [p for p in paths if not p.is_file()]
        if missing:
            for p in missing:
                print(f"missing canary {p.name}: run `python -m drift results canaries "
                      f"--name {p.name.rsplit('-', 1)[0]}`")
            return 1
    else:
        ok = [e.path for e in cache.scan(_store(args.store)) if e.status == "ok" and e.name in names]
        paths = random.Random(args.seed).sample(ok, min(args.sample, len(ok)))
    failed = 0
    for c in cache.verify(paths, rtol=args.rtol, atol=args.atol):
        if c.skipped:
            print(f"skipped  {c.path.name}: {c.skipped}")
        elif c.ok:
            print(f"same     {c.path.name} ({c.seconds:.0f} s)")
        else:
            failed += 1
            print(f"DIFFERS  {c.path.name}:\n    " + "\n    ".join(c.differences))
            print(f"    today's code changes the results of study {c.name!r}: bump NUMERICS in "
                  f"{_modules(c.name)}, run `python -m drift results canaries --name {c.name}` "
                  f"and `make results`")
    print(f"{len(paths) - failed} of {len(paths)} the same")
    return int(failed > 0)


def _canaries(args) -> int:
    _check_names(args.name)
    for p in cache.write_canaries(args.name):
        print(f"wrote {p}")
    return 0


def main(args) -> int:
    """Exit status 0 or 1 (see the module docstring), 2 for bad input (one line ``error: ...``)."""
    import sys

    from drift.paths import describe_os_error

    try:
        return {"check": _check, "verify": _verify, "canaries": _canaries}[args.action](args)
    except OSError as exc:
        print(f"error: {describe_os_error(exc)}", file=sys.stderr)
    except cache.BadResultFile as exc:
        print(f"error: a stored result is damaged: {exc}", file=sys.stderr)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
    return 2
