"""``drift logs convert`` and the adapter under bad input, on corrupted copies of a real DART log.

What holds (issue 19): the raw file is never modified, not even when the output would land on it;
the CSV and its sidecar are written and read as a pair; pose glitches under the hard limits are
flagged, never dropped or repaired; every bad input ends with exit status 2 and one line
``error: FILE: problem``, never a traceback, and leaves no partial output.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drift.__main__ import main
from drift.logs import DART, FLAGS, convert, read_raw, read_tidy, write_tidy
from drift.logs.adapter import convert_file
from test_logs_real import DRIFTS, _local

FAST = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def real_path():
    """The registered drifting-clockwise log (mirror path, read-only)."""
    return _local(DRIFTS[0])


@pytest.fixture(scope="module")
def short_bytes(real_path):
    """The first 600 lines of the real log (about 6 s of driving): small enough to fuzz."""
    lines = real_path.read_bytes().splitlines(keepends=True)
    return b"".join(lines[:1] + lines[900:1500])


def _convert(*argv) -> int:
    named = () if "--name" in argv else ("--name", "dataset")     # the files these tests read
    return main(["logs", "convert", *map(str, argv), *named])


def _one_error_line(capsys, *names) -> str:
    """The single stderr line of a refused command; it names every one of ``names``."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and "np.float64" not in err
    for name in names:
        assert str(name) in lines[0], (name, err)
    return lines[0]


# -- 1. the raw file is never modified ---------------------------------------------------------

@pytest.mark.parametrize("how", ["copy", "symlink", "hardlink"])
def test_convert_never_writes_over_its_raw_input(real_path, tmp_path, capsys, how):
    """``cp RAW d/dataset.csv; drift logs convert d/dataset.csv --out d`` used to replace the raw
    file by the tidy one; it is refused and the raw bytes stay as they were."""
    d = tmp_path / "d"
    d.mkdir()
    raw = d / "dataset.csv"
    if how == "copy":
        shutil.copyfile(real_path, raw)
    else:
        private = tmp_path / "private.csv"
        shutil.copyfile(real_path, private)
        (os.symlink if how == "symlink" else os.link)(private, raw)
    before = _sha(raw)
    assert _convert(raw, "--out", d) == 2
    _one_error_line(capsys, raw, "raw input")
    assert _sha(raw) == before
    assert sorted(p.name for p in d.iterdir()) == ["dataset.csv"]


# -- 3. dataset CSV and sidecar as a pair ------------------------------------------------------

def test_a_sidecar_that_cannot_be_written_leaves_no_new_csv(real_path, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "dataset.json").mkdir(parents=True)        # the sidecar's place is taken
    assert _convert(real_path, "--out", out) == 2
    _one_error_line(capsys, "dataset")
    assert sorted(p.name for p in out.iterdir()) == ["dataset.json"]   # no CSV, no temporaries


def test_a_failed_rewrite_keeps_the_old_pair(real_path, short_bytes, tmp_path, capsys):
    """The second file of a rewrite fails: the first is put back, the old pair stays whole."""
    out = tmp_path / "out"
    assert _convert(real_path, "--out", out) == 0
    old_csv = (out / "dataset.csv").read_bytes()
    os.replace(out / "dataset.json", tmp_path / "old.json")
    (out / "dataset.json").mkdir()
    short = tmp_path / "short.csv"
    short.write_bytes(short_bytes)
    assert _convert(short, "--out", out) == 2
    _one_error_line(capsys, "dataset.json")
    assert (out / "dataset.csv").read_bytes() == old_csv
    assert sorted(p.name for p in out.iterdir()) == ["dataset.csv", "dataset.json"]


def test_a_full_disk_while_writing_the_pair_changes_nothing(real_path, short_bytes, tmp_path,
                                                             capsys, monkeypatch):
    """The second temporary file cannot be written (ENOSPC): neither file is replaced and no
    temporary file is left."""
    out = tmp_path / "out"
    assert _convert(real_path, "--out", out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    short = tmp_path / "short.csv"
    short.write_bytes(short_bytes)
    calls = []
    real_fsync = os.fsync

    def full(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_fsync(fd)

    monkeypatch.setattr("drift.paths.os.fsync", full)
    assert _convert(short, "--out", out) == 2
    _one_error_line(capsys, "dataset.json", "No space left on device")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_read_tidy_refuses_a_csv_that_is_not_its_sidecars(real_path, short_bytes, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    short = tmp_path / "short.csv"
    short.write_bytes(short_bytes)
    write_tidy([convert_file(real_path, DART)], first)
    write_tidy([convert_file(short, DART)], second)
    read_tidy(first / "dataset.csv")
    shutil.copyfile(second / "dataset.csv", first / "dataset.csv")   # a new CSV, the old sidecar
    with pytest.raises(ValueError, match="does not match its sidecar"):
        read_tidy(first / "dataset.csv")
    sidecar = json.loads((second / "dataset.json").read_text())
    del sidecar["csv_sha256"]                          # a version-2 sidecar must hold the hash
    (second / "dataset.json").write_text(json.dumps(sidecar))
    with pytest.raises(ValueError, match="records no csv_sha256"):
        read_tidy(second / "dataset.csv")
    sidecar["schema"] = "drift.logs tidy dataset, version 1"   # written before the hash existed
    (second / "dataset.json").write_text(json.dumps(sidecar))
    assert len(read_tidy(second / "dataset.csv")[0]) == sidecar["episodes"][0]["rows"]


# -- 4. pose glitches under the hard limits ----------------------------------------------------

@pytest.fixture(scope="module")
def real_raw(real_path):
    raw = read_raw(real_path)
    return raw, convert(raw)


def _glitched(raw, column: str, row: int, size: float, keep: bool):
    table = raw.table.copy()
    if keep:
        table.loc[row:, column] += size
    else:
        table.loc[row, column] += size
    if column == "vicon yaw":
        table[column] = math.pi - np.mod(math.pi - table[column], 2 * math.pi)
    return dataclasses.replace(raw, table=table)


def test_the_real_log_has_no_pose_glitch(real_raw):
    assert [s.kind for s in real_raw[1].segments if s.kind == "pose_outlier"] == []


@settings(FAST, max_examples=10)
@given(case=st.sampled_from([("vicon yaw", 0.45, True), ("vicon yaw", 0.3, False),
                             ("vicon x", 0.15, False), ("vicon y", -0.12, False),
                             ("vicon x", 0.15, True)]),
       row=st.integers(600, 1400), scale=st.floats(0.8, 1.0))
def test_pose_glitches_under_the_limits_are_flagged_never_dropped(real_raw, case, row, scale):
    """A 0.45 rad yaw step (under the 0.5 rad limit) or a 0.15 m x spike converts; the rows it
    spoils are flagged ``pose_outlier`` (a kept yaw step: to the end of the log, whose heading it
    offsets); every other row is exactly the clean conversion's, and no row is added or lost."""
    raw, clean = real_raw
    column, size, keep = case
    tidy = convert(_glitched(raw, column, row, size * scale, keep))
    d, c = tidy.data, clean.data
    assert len(d) == len(c) and np.array_equal(d.t, c.t)
    segs = [s for s in tidy.segments if s.kind == "pose_outlier"]
    assert len(segs) == 1 and segs[0].raw_rows[0] <= row <= segs[0].raw_rows[1]
    flagged = (d.flag_mask & FLAGS["pose_outlier"]) != 0
    assert flagged.sum() == segs[0].rows[1] - segs[0].rows[0] + 1 >= 3
    if column == "vicon yaw" and keep:
        assert flagged.iloc[-1]
    kept = {"vicon x": "x", "vicon y": "y", "vicon yaw": "psi"}[column] if keep else None
    cols = [c for c in ("x", "y", "psi", "vx", "vy", "r") if c != kept]   # a kept step stays
    np.testing.assert_allclose(d.loc[~flagged, cols], c.loc[~flagged, cols], atol=1e-9)
    assert np.abs(d.loc[flagged, ["vx", "vy", "r"]] - c.loc[flagged, ["vx", "vy", "r"]]).max().max() > 0.05


# -- 6. tracebacks become one-line errors -------------------------------------------------------

@pytest.mark.parametrize("content, problem", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a text file"),
    (b"vicon time,vicon x\n1.0,\x002.0\n", "NUL byte"),
    ("vicon time,vicon x\n1.0,2.0\xe9\n".encode("latin-1"), "not a UTF-8 text file"),
])
def test_a_binary_raw_file_is_refused(tmp_path, capsys, content, problem):
    raw = tmp_path / "raw.csv"
    raw.write_bytes(content)
    assert _convert(raw, "--out", tmp_path / "out") == 2
    _one_error_line(capsys, raw, problem)
    assert not (tmp_path / "out").exists()


def test_an_unreadable_raw_file_is_refused(real_path, tmp_path, capsys, monkeypatch):
    raw = tmp_path / "raw.csv"
    shutil.copyfile(real_path, raw)
    real_read = Path.read_bytes

    def denied(self):                      # chmod 000 does not stop root: refuse as the OS would
        if self == raw:
            raise PermissionError(13, "Permission denied", str(self))
        return real_read(self)

    monkeypatch.setattr(Path, "read_bytes", denied)
    assert _convert(raw, "--out", tmp_path / "out") == 2
    _one_error_line(capsys, raw, "Permission denied")


def read_only_dir(tmp_path) -> Path:
    """A directory this process cannot write into (``/sys`` refuses even root)."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    probe = d / "probe"
    try:
        probe.mkdir()
    except OSError:
        return d / "out"
    probe.rmdir()
    return Path("/sys/drift-read-only-test-dir")


@pytest.mark.parametrize("kind", ["file", "below_a_file", "read_only"])
def test_an_unusable_out_is_refused(real_path, tmp_path, capsys, kind):
    out = {"file": tmp_path / "f", "below_a_file": tmp_path / "f" / "sub",
           "read_only": read_only_dir(tmp_path)}[kind]
    (tmp_path / "f").write_text("not a directory\n")
    assert _convert(real_path, "--out", out) == 2
    _one_error_line(capsys, out if kind != "below_a_file" else tmp_path / "f")
    assert (tmp_path / "f").read_text() == "not a directory\n"


# -- 10. a cut-off last line; a rate above the pose rate ---------------------------------------

def test_a_file_cut_inside_its_last_field_converts_with_a_flag(short_bytes, tmp_path, capsys):
    raw = tmp_path / "cut.csv"
    raw.write_bytes(short_bytes[:-4])              # inside the last field, no final newline
    assert _convert(raw, "--out", tmp_path / "out") == 0
    assert "flagged truncated" in capsys.readouterr().out
    _, meta = read_tidy(tmp_path / "out" / "dataset.csv")
    segs = meta["episodes"][0]["segments"]
    assert [s["kind"] for s in segs if s["kind"] == "truncated"] == ["truncated"]
    whole = tmp_path / "whole.csv"
    whole.write_bytes(short_bytes)
    assert all(s.kind != "truncated" for s in convert_file(whole, DART).segments)


def test_a_rate_above_the_pose_rate_is_refused(short_bytes, tmp_path, capsys):
    raw = tmp_path / "raw.csv"
    raw.write_bytes(short_bytes)
    assert _convert(raw, "--out", tmp_path / "out", "--rate", "1000") == 2
    _one_error_line(capsys, raw, "above the log's pose rate")
    assert not (tmp_path / "out").exists()


# -- the fuzz test: byte-level corruptions of a real log ---------------------------------------

def _corrupt(data: bytes, op: str, at: float, length: int, byte: int) -> bytes:
    if not data:
        return data
    i = int(at * (len(data) - 1))
    if op == "flip":
        return data[:i] + bytes([data[i] ^ (1 << (byte % 8))]) + data[i + 1:]
    if op == "digit":                    # another digit where a digit was: still a number
        j = next((k for k in range(i, len(data)) if 48 <= data[k] <= 57), None)
        return data if j is None else data[:j] + bytes([48 + byte % 10]) + data[j + 1:]
    if op == "set":
        return data[:i] + bytes([byte]) + data[i + 1:]
    if op == "insert":
        return data[:i] + bytes([byte]) * length + data[i:]
    if op == "delete":
        return data[:i] + data[i + length:]
    if op == "duplicate":
        return data[:i] + data[i:i + length] + data[i:]
    if op == "truncate":
        return data[:i]
    raise AssertionError(op)


OPS = st.sampled_from(["digit", "digit", "flip", "set", "insert", "delete", "duplicate",
                       "truncate"])


@FAST
@given(ops=st.lists(st.tuples(OPS, st.floats(0, 1), st.integers(1, 400), st.integers(0, 255)),
                    min_size=1, max_size=3))
def test_fuzz_byte_corruptions_exit_0_or_2_and_never_touch_the_raw_file(short_bytes, ops):
    """Any byte-level corruption of a real log: exit 0 (a dataset pair that reads back) or 2
    (one error line, no output at all); never a traceback; the raw file's hash unchanged."""
    data = short_bytes
    for op in ops:
        data = _corrupt(data, *op)
    with tempfile.TemporaryDirectory() as tmp:
        raw, out = Path(tmp) / "raw.csv", Path(tmp) / "out"
        raw.write_bytes(data)
        before = _sha(raw)
        import contextlib
        import io

        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = _convert(raw, "--out", out)
        assert _sha(raw) == before
        if code == 0:
            table, meta = read_tidy(out / "dataset.csv")
            assert len(table) == meta["episodes"][0]["rows"]
            assert sorted(p.name for p in out.iterdir()) == ["dataset.csv", "dataset.json"]
        else:
            assert code == 2
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"error: {raw}"), err.getvalue()
            assert "np.float64" not in lines[0], lines[0]
            assert not out.exists()


def test_a_lone_carriage_return_in_the_header_is_not_a_traceback(tmp_path, short_bytes):
    """Found by the fuzz test: a header line with a carriage return inside it (csv.reader refuses
    it as a field) reads as pandas reads it, one line ending there."""
    head, rest = short_bytes.split(b"\n", 1)
    cut = head.index(b",") + 1
    raw = tmp_path / "raw.csv"
    raw.write_bytes(head[:cut] + b"\r" + head[cut:] + b"\n" + rest)
    before = _sha(raw)
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = _convert(raw, "--out", tmp_path / "out")
    assert _sha(raw) == before
    assert code == 2 and err.getvalue().startswith(f"error: {raw}"), err.getvalue()
