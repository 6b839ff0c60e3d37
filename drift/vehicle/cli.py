"""``python -m drift effects [--csv]``: the library of physical effects of the vehicle model."""

from __future__ import annotations

import sys

import pandas as pd


def effects_table() -> pd.DataFrame:
    """One row per (effect, parameter): unit, default, bounds, plausible range and meaning."""
    from drift.vehicle.effects import EFFECTS, plausible_text

    rows = []
    for name, effect in EFFECTS.items():
        doc = (type(effect).__doc__ or "").strip().splitlines()
        summary = doc[0] if doc else ""
        if not effect.params:
            rows.append(dict(effect=name, parameter="", unit="", default="", lower="", upper="",
                             plausible="", meaning=summary))
        for p in effect.params:
            rows.append(dict(effect=name, parameter=p.name, unit=p.unit, default=p.default,
                             lower=p.lower, upper=p.upper, plausible=plausible_text(effect, p),
                             meaning=p.meaning))
    return pd.DataFrame(rows)


def add_arguments(parser) -> None:
    parser.add_argument("--csv", action="store_true", help="print CSV instead of a table")


def main(args) -> int:
    table = effects_table()
    if args.csv:
        sys.stdout.write(table.to_csv(index=False))
    else:
        print(table.to_markdown(index=False))
    return 0
