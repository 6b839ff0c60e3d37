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
    laps = [type(raw)(table=raw.table.iloc[10 * i:].reset_index(drop=True), fmt=raw.fmt,
                      source=f"lap {i}") for i in range(3)]     # three files, not one thrice
    paths = [write_raw_csv(lap, raw_dir / f"lap_{i}.csv") for i, lap in enumerate(laps)]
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


# -- 4-6: diagnose on a no-encoder log, where its store goes, progress and the stored ranking ---

#: a tiny fit budget: these tests check the plumbing, not the fit.
TINY = ("--fit", "motor_force", "--starts", "1", "--max-nfev", "2", "--boot", "20", "--horizon", "5")


@pytest.fixture(scope="module")
def short_logs(tmp_path_factory):
    """Two 8 s runs of the second car (hidden 0.1 s latency) as raw files, its format, its model."""
    d = tmp_path_factory.mktemp("owner")
    truth = nominal_model().with_effect("latency", delay=0.1)
    paths = []
    for i in range(2):
        rng = np.random.default_rng(40 + i)
        paths.append(write_raw_csv(record(drive(truth, rng, duration_s=8.0), rng),
                                   d / f"run_{i}.csv"))
    fmt = RECORDER.to_json(d / "mocap30.json")
    model = save_model(d / "my_car.json", nominal_model(), description="my car")
    return paths, fmt, model


def _diagnose(short_logs, out, *extra):
    paths, fmt, model = short_logs
    return main(["diagnose", *map(str, paths), "--format", str(fmt), "--model", str(model),
                 "--heldout", paths[-1].name, *TINY, *extra, "--out", str(out)])


def test_4_figures_without_an_encoder(short_logs, tmp_path, monkeypatch):
    """The fast variant of the end-to-end run below: the report draws every figure of a model
    compared with a no-encoder log (no omega column); rendering the files is left out."""
    import drift.plotting
    from drift.lab.predict import predict
    from drift.lab.report import comparison_report
    from drift.logs import convert_file

    paths, fmt, _ = short_logs
    data = convert_file(paths[0], get_format(str(fmt))).data
    assert "omega" not in data.columns
    drawn = []
    monkeypatch.setattr(drift.plotting, "save_figure", lambda fig, out, name: drawn.append(name) or [])
    preds = {"nominal": predict(nominal_model(), data, (5,))}
    md = comparison_report(data, preds, tmp_path, figures=True, states=("vx", "vy", "r"),
                           episode_names={0: "run_0.csv#0"})
    assert {"lab_overlay", "lab_worst_nominal", "lab_error_vs_horizon"} <= set(drawn)
    assert "`lab_overlay`" in md
    worst = md.split("Worst ")[1].split("\n\n")[1]          # the worst-segment table
    assert "| log " in worst and "run_0.csv#0" in worst     # by the log's name, not an episode
    md = comparison_report(data, preds, tmp_path / "none", figures=False, states=("vx", "vy", "r"))
    assert "lab_overlay" not in md and "lab_heatmap" not in md


@pytest.mark.slow
def test_4_5_diagnose_with_figures_end_to_end_on_a_no_encoder_log(short_logs, tmp_path,
                                                                  monkeypatch, capsys):
    from drift import paths as drift_paths

    monkeypatch.delenv("DRIFT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    project_store = drift_paths.DATA_DIR / "cache" / "results"
    before = set(project_store.glob("lab_*")) if project_store.is_dir() else set()
    assert _diagnose(short_logs, tmp_path / "d", "--effects", "latency", "--no-misset") == 0, \
        capsys.readouterr().err
    out = tmp_path / "d"
    text = (out / "report.md").read_text()
    assert "Not measured: omega" in text
    for name in ("lab_overlay", "lab_error_vs_horizon"):
        assert (out / f"{name}.png").is_file(), name
    named = {f.split("`")[0] for f in text.split("`lab_")[1:]}
    assert named and all(list(out.glob(f"lab_{n}*")) for n in named)   # every figure it names
    # (5) the result store is the user's cache directory, not the package's, and the report says so
    store = tmp_path / "xdg" / "drift" / "results"
    assert list(store.glob("lab_round-*.json")) and list(store.glob("lab_greedy-*.json"))
    assert (set(project_store.glob("lab_*")) if project_store.is_dir() else set()) == before
    assert f"Result store: `{store}`" in text


def test_5_the_default_store_is_the_users_cache_directory(tmp_path, monkeypatch):
    import argparse

    from drift.cache import cache_dir
    from drift.lab import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert parser.parse_args(["x.csv"]).result_store == "user"
    monkeypatch.delenv("DRIFT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir("user") == tmp_path / "xdg" / "drift" / "results"
    assert f"`{tmp_path / 'xdg' / 'drift' / 'results'}`" in cli.store_text("user")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir("user") == tmp_path / "home" / ".cache" / "drift" / "results"
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "mine"))          # DRIFT_CACHE still wins
    assert cache_dir("user") == tmp_path / "mine"
    monkeypatch.setenv("DRIFT_CACHE", "off")
    assert cache_dir("user") is None and "off" in cli.store_text("user")


def test_6_progress_per_round_and_candidate_and_greedy_reuses_the_stored_ranking(
        short_logs, tmp_path, monkeypatch):
    import io
    import sys

    from drift.lab import rank
    from drift.lab.store import stored_greedy
    from drift.logs import convert_file

    paths, fmt, _ = short_logs
    train, held = (convert_file(p, get_format(str(fmt))).data for p in paths)
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "store"))
    options = dict(misset=False, store="user", fit_params=("motor_force",), horizon=5, n_boot=20,
                   fit_options={"n_starts": 1, "max_nfev": 2, "stride": 20}, progress=True)
    plain = stored_greedy(nominal_model(), [train], [held], ["latency", "servo_lag"],
                          max_rounds=1, **options)
    assert plain.adopted == ("latency",)
    calls = []
    real = rank.rank_effects
    monkeypatch.setattr(rank, "rank_effects",
                        lambda model, *a, **k: calls.append(model.effect_names) or real(model, *a, **k))

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    shown = Terminal()
    monkeypatch.setattr(sys, "stderr", shown)
    loop = stored_greedy(nominal_model(), [train], [held], ["latency", "servo_lag"],
                         max_rounds=2, **options)
    # round 1 came from the store: only round 2 (from the adopted latency) was ranked
    assert calls == [nominal_model().effect_names + ("latency",)]
    pd.testing.assert_frame_equal(loop.rankings[0].table, plain.rankings[0].table)
    # a progress bar per round, naming the candidate being fitted
    assert "round 2" in shown.getvalue() and "servo_lag" in shown.getvalue()
    assert "round 1" not in shown.getvalue()
