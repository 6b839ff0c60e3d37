"""Hardware logging adapter: raw lab logs -> tidy, validated datasets at the control rate.

* :mod:`drift.logs.formats`: :class:`LogFormat`, the declarative description of
  a recorder's log (how to add a format is in its docstring), and the built-in
  :data:`DART` format.
* :mod:`drift.logs.raw`: :class:`RawLog` and :func:`read_raw`.
* :mod:`drift.logs.adapter`: :func:`convert` (the processing steps are in its
  docstring), :func:`write_tidy`, :func:`read_tidy`.
* :mod:`drift.logs.live`: the :class:`LiveCar` protocol a car implements.
* :mod:`drift.logs.synthetic`: :func:`render_dart`, a trajectory written as the
  DART recorder would write it (for simulated cars and tests).

Command line: ``python -m drift logs convert RAW... --format dart --out DIR``.
"""

from drift.logs.adapter import (
    COLUMN_UNITS,
    FLAGS,
    ConvertOptions,
    Segment,
    TidyLog,
    convert,
    convert_file,
    local_polynomial,
    read_tidy,
    validate,
    write_tidy,
)
from drift.logs.formats import DART, FORMATS, LogFormat, LogFormatError, get_format
from drift.logs.live import LiveCar, Policy
from drift.logs.raw import RawLog, read_raw, write_raw_csv

__all__ = [
    "COLUMN_UNITS", "DART", "FLAGS", "FORMATS", "ConvertOptions", "LiveCar", "LogFormat",
    "LogFormatError", "Policy", "RawLog", "Segment", "TidyLog", "convert", "convert_file",
    "get_format", "local_polynomial", "read_raw", "read_tidy", "validate", "write_raw_csv",
    "write_tidy",
]
