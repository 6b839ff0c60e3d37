"""A raw log as its recorder wrote it (:class:`RawLog`), read from a file or handed over by a car.

:func:`read_raw` parses a CSV file and checks what can be checked without the
physics: the file is not empty, every column the format names is there, and
those columns are numbers. The values themselves (finite, ordered time stamps,
no gaps, commands in range…) are checked by :func:`drift.logs.adapter.validate`,
which also runs on logs that never were files (a live car's :class:`RawLog`).
The raw file is only read, never written.
"""

from __future__ import annotations

import difflib
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from drift.logs.formats import DART, LogFormat, LogFormatError


@dataclass(frozen=True)
class RawLog:
    """One recording in the car's own format, before any processing.

    ``table``: one row per pose frame, columns named as ``fmt.columns`` says
    (other columns are carried along and ignored); treat it as read-only.
    ``source``: the file it was read from, or a description of where it came
    from (a live car). ``sha256``/``bytes``: of the file's bytes (``None`` when
    not from a file). ``surface``: the floor it was recorded on (``"unknown"``
    if nobody said). ``registry_path``: the file's path in the dataset registry
    when its hash is registered. ``first_line``: file line number of table row
    0 (2 for a CSV with one header line), used in error messages.
    ``unterminated``: the file's last line has no newline, so the file may have
    been cut short inside its last row (the conversion flags that row).
    """

    table: pd.DataFrame
    fmt: LogFormat
    source: str
    sha256: str | None = None
    bytes: int | None = None
    surface: str = "unknown"
    registry_path: str | None = None
    first_line: int | None = None
    unterminated: bool = False

    def line(self, row: int) -> int | None:
        """File line number of data row ``row`` (``None`` when not from a file)."""
        return None if self.first_line is None else self.first_line + row

    def error(self, problem: str, *, row: int | None = None, role: str | None = None,
              column: str | None = None) -> LogFormatError:
        """A :class:`LogFormatError` about this log; ``role`` names the column by its role."""
        if role is not None:
            column = self.fmt.column(role)
        return LogFormatError(self.source, problem, row=row, column=column,
                              line=None if row is None else self.line(row))


def missing_column_error(source: str, fmt: LogFormat, header: list[str]) -> LogFormatError | None:
    """Error for the first role whose column is absent from ``header`` (with close matches), or None."""
    for role in fmt.columns:
        name = fmt.column(role)
        if name not in header:
            close = difflib.get_close_matches(name, header, n=2, cutoff=0.6)
            hint = f"; found similar {close}" if close else ""
            return LogFormatError(source, f"missing column (role '{role}' of format "
                                          f"'{fmt.name}'){hint}; header is {header}", column=name)
    return None


def _registry_match(sha256: str):
    """Registry entry with this hash, or None (also None when no registry file exists)."""
    from drift.data.registry import find_by_sha256
    try:
        return find_by_sha256(sha256)
    except FileNotFoundError:
        return None


def _repeated_names(data: bytes) -> list[str]:
    """The column names the CSV header (its first line) gives more than once, in order (pandas
    would rename the second ``name.1`` and the first would be read silently)."""
    import csv

    # the first line as pandas reads it: a lone carriage return ends a line too (csv.reader
    # refuses one inside a field)
    first = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n", 1)[0]
    first = first.decode("utf-8", errors="replace")
    names = next(csv.reader([first]), [])
    return list(dict.fromkeys(n for n in names if names.count(n) > 1))

def read_raw(path: str | os.PathLike[str], fmt: LogFormat = DART, *,
             surface: str | None = None) -> RawLog:
    """Read a raw CSV log written in format ``fmt``.

    The bytes are read once; the hash recorded is of exactly the bytes parsed.
    ``surface`` defaults to the registry's surface when the file's SHA-256 is
    registered, else ``"unknown"``.

    Raises :class:`LogFormatError` for a file that cannot be read (naming the
    reason), is not UTF-8 text (a binary file, NUL bytes), is empty, has a
    header without data rows, a missing column (naming it, with similar names
    found) or a value that is not a number (naming row and column).
    """
    path = Path(path)
    source = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(source, f"cannot read the file: {exc.strerror or exc}") from None
    if not data.strip():
        raise LogFormatError(source, "file is empty")
    text_problem = _not_text(data)
    if text_problem is not None:
        raise LogFormatError(source, text_problem)
    try:
        table = pd.read_csv(io.BytesIO(data))
    except pd.errors.EmptyDataError:
        raise LogFormatError(source, "file is empty (no header)") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise LogFormatError(source, f"not a valid CSV: {' '.join(str(exc).split())}") from None
    repeated = _repeated_names(data)
    if repeated:
        raise LogFormatError(source, f"the header names the column(s) {repeated} more than once: "
                                     f"which one holds the data is ambiguous; give each column "
                                     f"one name")
    sha = hashlib.sha256(data).hexdigest()
    entry = _registry_match(sha)
    header = [str(c) for c in table.columns]
    missing = missing_column_error(source, fmt, header)
    if missing is not None:
        if entry is not None:
            missing.args = (f"{missing.args[0]} (the dataset registry lists this file as "
                            f"{entry.content!r})",)
        raise missing
    if len(table) == 0:
        raise LogFormatError(source, "no data rows after the header")
    for role in fmt.columns:
        name = fmt.column(role)
        column = table[name]
        if column.dtype.kind in "fiub":
            table[name] = column.astype(np.float64)
            continue
        numeric = pd.to_numeric(column, errors="coerce")
        bad = np.flatnonzero(numeric.isna().to_numpy() & column.notna().to_numpy())
        if bad.size:
            row = int(bad[0])
            raise LogFormatError(source, f"not a number: {column.iloc[row]!r}", row=row,
                                 column=name, line=row + 2)
        table[name] = numeric.astype(np.float64)
    if surface is None:
        surface = entry.surface if entry is not None else "unknown"
    return RawLog(table=table, fmt=fmt, source=source, sha256=sha, bytes=len(data),
                  surface=surface, registry_path=entry.path if entry is not None else None,
                  first_line=2, unterminated=not data.endswith((b"\n", b"\r")))


def _not_text(data: bytes) -> str | None:
    """Why ``data`` is not a UTF-8 text file (a NUL byte, an invalid byte), or None."""
    nul = data.find(b"\0")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        return f"not a text file: NUL byte at byte {nul} (line {line})"
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        return (f"not a UTF-8 text file: byte 0x{data[exc.start]:02x} at byte {exc.start} "
                f"(line {line}) ({exc.reason})")
    return None


def write_raw_csv(raw: RawLog, path: str | os.PathLike[str]) -> Path:
    """Write ``raw.table`` as a CSV in the recorder's layout (atomically; floats round-trip)."""
    from drift.paths import atomic_write_text
    return atomic_write_text(path, raw.table.to_csv(index=False))
