"""The lab on a second car as its owner uses it: one test per numbered defect of the issue
"the named effect, not a catch-all re-fit" (format defaults, a yaw-rate glitch, dataset names,
figures without an encoder, where the result store goes, progress and the stored ranking).

The car and its recorder are :mod:`drift.simcar.second_car` (simulated: 30 Hz, no time stamps,
no wheel encoder, world-frame velocities, a yaw rate with wrap spikes, reverse driving).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from drift.__main__ import main
from drift.lab.model_io import save_model
from drift.logs import FLAGS, LogFormat, convert, read_tidy, write_raw_csv
from drift.logs.formats import DEFAULTS, REQUIRED_FIELDS, get_format
from drift.simcar.second_car import RECORDER, drive, nominal_model, record


@pytest.fixture(scope="module")
def run():
    """(trajectory, raw log): one 20 s run of the second car with a hidden 0.1 s latency."""
    truth = nominal_model().with_effect("latency", delay=0.1)
    rng = np.random.default_rng(7)
    traj = drive(truth, rng, duration_s=20.0)
    return traj, record(traj, rng, source="second car, one run")


def test_1_format_fields_a_recorder_lacks_have_documented_defaults(tmp_path):
    minimal = {"columns": dict(RECORDER.columns), "pose_rate_hz": 30.0,
               "scale": {"steering": -1.0}, "onboard_every_row": True}
    path = tmp_path / "mocap.json"
    path.write_text(json.dumps(minimal))
    fmt = get_format(str(path))
    assert fmt.name == "mocap"                       # the file's stem names it
    assert fmt.packet_rate_hz == fmt.pose_rate_hz == 30.0
    assert (fmt.car, fmt.pose_point_forward_m, fmt.pose_point_left_m, fmt.yaw_offset_rad) == \
        ("", 0.0, 0.0, 0.0)
    # the defaults the docs state are the dataclass's
    fields = {f.name: f.default for f in dataclasses.fields(LogFormat)}
    assert {k: fields[k] for k in DEFAULTS} == dict(DEFAULTS)
    assert all(fields[k] is dataclasses.MISSING for k in REQUIRED_FIELDS)
    # what is still required is refused by name, pointing at the docs
    path.write_text(json.dumps({"columns": dict(RECORDER.columns)}))
    with pytest.raises(ValueError, match=r"required field\(s\) \['pose_rate_hz'\].*docs/datasets.md"):
        get_format(str(path))


def test_2_a_yaw_rate_glitch_is_flagged_and_the_log_kept(run):
    traj, raw = run
    table = raw.table.copy()
    # a 0.1 s motion-capture glitch (not at the wrap), then 0.2 s of wrong-signed values
    table.loc[300:302, "yaw_rate"] = -203.0
    table.loc[303:308, "yaw_rate"] = -table.loc[303:308, "yaw_rate"] + 5.0
    bad = convert(type(raw)(table=table, fmt=raw.fmt, source="glitch"))
    good = convert(raw)
    spikes = [s for s in bad.segments if s.kind == "yaw_rate_spike"]
    assert spikes and spikes[0].raw_rows[0] == 300 and spikes[-1].raw_rows[1] >= 305
    assert bad.provenance["measured"]["yaw_rate_from_pose_rows"] > 0
    assert len(bad.data) == len(good.data)                         # nothing else is lost
    flagged = (bad.data["flag_mask"].to_numpy() & FLAGS["yaw_rate_spike"]) != 0
    assert 0 < flagged.sum() < 30
    # outside the flagged rows the yaw rate is as without the glitch; inside, near the truth
    np.testing.assert_allclose(bad.data["r"][~flagged], good.data["r"][~flagged], atol=1e-9)
    t = bad.data["t"].to_numpy() + bad.provenance["t0_pose_clock_s"]
    truth = np.interp(t, traj.time, traj.r)
    assert np.abs(bad.data["r"].to_numpy()[flagged] - truth[flagged]).max() < 1.0


def test_3_a_converted_dataset_is_named_after_its_input(run, tmp_path, capsys):
    _, raw = run
    raw_dir = tmp_path / "raw"
    paths = [write_raw_csv(raw, raw_dir / f"lap_{i}.csv") for i in range(3)]
    fmt = RECORDER.to_json(tmp_path / "mocap30.json")
    for p in paths:
        assert main(["logs", "convert", str(p), "--format", str(fmt), "--out",
                     str(tmp_path / "tidy")]) == 0, capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "tidy").glob("*.csv")) == \
        ["lap_0.csv", "lap_1.csv", "lap_2.csv"]
    assert main(["logs", "convert", *map(str, paths), "--format", str(fmt), "--out",
                 str(tmp_path / "all")]) == 0
    table, _ = read_tidy(tmp_path / "all" / "lap_0_to_lap_2.csv")
    assert sorted(pd.unique(table["episode"])) == [0, 1, 2]
