"""``python -m drift logs convert``: writes the dataset and its sidecar, prints a summary, and writes
nothing at all when one of the logs is bad."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pandas as pd

from drift.__main__ import main
from drift.logs import DART, LogFormat, read_tidy, write_raw_csv
from drift.logs.synthetic import steady_motion


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _raw_files(tmp_path):
    a = steady_motion(0.68, 0.78, -3.7, duration_s=3.0, throttle=0.9)
    table = a.table.copy()
    clock = table["elapsed time sensors"].to_numpy()
    first = clock[clock > 0][0]
    packet = np.where(clock > 0, np.round((clock - first) * 10), -1)
    table.loc[(packet >= 10) & (packet < 13), "safety_value"] = 0.0  # a dead-man drop
    a = type(a)(table, a.fmt, a.source)
    b = steady_motion(1.2, 0.0, 0.4, duration_s=2.0)
    return [write_raw_csv(a, tmp_path / "raw" / "a.csv"), write_raw_csv(b, tmp_path / "raw" / "b.csv")]


def test_convert_writes_dataset_sidecar_and_summary(tmp_path, capsys):
    raws = _raw_files(tmp_path)
    hashes = [_sha(p) for p in raws]
    out = tmp_path / "out"
    assert main(["logs", "convert", *map(str, raws), "--format", "dart", "--out", str(out),
                 "--surface", "test floor"]) == 0
    printed = capsys.readouterr().out
    assert [_sha(p) for p in raws] == hashes  # raw files untouched
    table, meta = read_tidy(out / "a_to_b.csv")          # named after its inputs
    assert sorted(table.episode.unique()) == [0, 1]
    assert [e["source"] for e in meta["episodes"]] == ["../raw/a.csv", "../raw/b.csv"]
    assert [e["sha256"] for e in meta["episodes"]] == hashes
    assert meta["episodes"][0]["surface"] == "test floor"
    kinds = [s["kind"] for s in meta["episodes"][0]["segments"]]
    assert kinds == ["deadman"] and meta["episodes"][1]["segments"] == []
    rows0 = meta["episodes"][0]["rows"]
    assert (table.episode == 0).sum() == rows0
    assert "episode 0" in printed and "episode 1" in printed
    assert f"{rows0} rows at 20 Hz" in printed and "flagged deadman" in printed
    assert "drop while driving" in printed and "ranges: x [" in printed
    assert len(printed.splitlines()) < 25  # one screen


def test_a_bad_log_stops_the_conversion_before_anything_is_written(tmp_path, capsys):
    raws = _raw_files(tmp_path)
    lines = raws[1].read_text().splitlines(keepends=True)
    cells = lines[40].split(",")
    cells[1] = "nan"  # vicon x in file line 41, data row 39
    lines[40] = ",".join(cells)
    raws[1].write_text("".join(lines))
    out = tmp_path / "out"
    assert main(["logs", "convert", *map(str, raws), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(raws[1]) in err and "row 39 (line 41)" in err and "column 'vicon x'" in err
    assert not out.exists()


def test_a_format_file_and_the_rate_option(tmp_path, capsys):
    raw = steady_motion(0.9, 0.1, 1.0, duration_s=3.0)
    names = {role: f"c{k}" for k, role in enumerate(DART.columns)}
    fmt = LogFormat.from_dict({**DART.to_dict(), "name": "renamed", "columns": names})
    renamed = raw.table.rename(columns={DART.column(r): names[r] for r in DART.columns})
    raw_path = tmp_path / "r.csv"
    raw_path.write_text(renamed.to_csv(index=False))
    fmt_path = fmt.to_json(tmp_path / "renamed.json")
    out = tmp_path / "out"
    assert main(["logs", "convert", str(raw_path), "--format", str(fmt_path), "--out", str(out),
                 "--rate", "10", "--name", "ten"]) == 0
    table, meta = read_tidy(out / "ten.csv")
    assert meta["episodes"][0]["format"]["name"] == "renamed"
    np.testing.assert_allclose(np.diff(table.t), 0.1, atol=1e-12)
    np.testing.assert_allclose(table.vx, 0.9, atol=1e-3)
    # converting again overwrites in place, leaving no temporary files
    assert main(["logs", "convert", str(raw_path), "--format", str(fmt_path), "--out", str(out),
                 "--rate", "10", "--name", "ten"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ten.csv", "ten.json"]
    pd.testing.assert_frame_equal(read_tidy(out / "ten.csv")[0], table)
    assert json.loads((out / "ten.json").read_text())["episodes"][0]["rate_hz"] == 10.0
    capsys.readouterr()
    assert main(["logs", "convert", str(raw_path), "--format", "nope", "--out", str(out)]) == 2
    assert "unknown log format" in capsys.readouterr().err
    assert math.isclose(meta["episodes"][0]["options"]["rate_hz"], 10.0)
