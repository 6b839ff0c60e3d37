"""The lab on a second car's recorder, as the lab issue tried it: one test per numbered defect.

The recorder is :mod:`drift.simcar.second_car` (simulated; 30 Hz, no time stamps, no wheel
encoder, world-frame velocities, a yaw rate with wrap spikes, reverse driving). Defects, as the
issue numbers them: (1) no wheel encoder, (2) no time stamps, (3) recorded velocities and yaw
rate with wrap spikes, (4) the wheel radius, (5) ``--model FILE``, (6) ``--fit``, (7) every
greedy round and the final model, (8) the smaller ones of the report.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drift.__main__ import main
from drift.lab.cli import NEW_MODEL_FIT, check_wheel_radius, fit_parameters, split
from drift.lab.fit import DEFAULT_BASE
from drift.lab.model_io import load_model, save_model
from drift.lab.predict import predict
from drift.lab.regions import operating_variables
from drift.logs import DART, FLAGS, LogFormat, convert, write_raw_csv
from drift.simcar.second_car import RECORDER, drive, nominal_model, record

DELAY = 0.1


@pytest.fixture(scope="module")
def runs():
    """(truth, [(trajectory, raw log)]): four 30 s runs of the second car with a hidden latency."""
    truth = nominal_model().with_effect("latency", delay=DELAY)
    out = []
    for i in range(4):
        rng = np.random.default_rng(100 + i)
        traj = drive(truth, rng, duration_s=30.0)
        out.append((traj, record(traj, rng, source=f"second car run {i}")))
    return truth, out


@pytest.fixture(scope="module")
def files(runs, tmp_path_factory):
    """The runs as CSV files, the recorder's format as JSON and the user's model file."""
    d = tmp_path_factory.mktemp("second_car")
    paths = [write_raw_csv(raw, d / f"run_{i}.csv") for i, (_, raw) in enumerate(runs[1])]
    fmt = RECORDER.to_json(d / "mocap30.json")
    model = save_model(d / "my_car.json", nominal_model(), description="my car, by hand")
    return paths, fmt, model


def test_1_no_wheel_encoder_converts_without_inventing_a_wheel_speed(runs):
    traj, raw = runs[1][0]
    assert not RECORDER.has("wheel_speed")
    tidy = convert(raw)
    assert "omega" not in tidy.data.columns and "wheel_speed" not in tidy.data.columns
    assert tidy.provenance["measured"]["wheel_speed"] is False
    # the lab predicts without it: omega is an internal state of the windows, never scored
    pred = predict(nominal_model(), tidy.data, (5,), free=False)[5]
    assert np.isfinite(pred[["vx", "vy", "r"]].to_numpy()[30:]).all()


def test_2_no_time_stamps_frames_at_the_declared_rate(runs):
    traj, raw = runs[1][0]
    assert not RECORDER.has("pose_time")
    tidy = convert(raw)
    assert "declared rate" in tidy.provenance["pose"]["method"]
    assert tidy.data["t"].iloc[1] == pytest.approx(0.05)
    n = len(raw.table)
    assert tidy.provenance["duration_s"] <= (n - 1) / 30.0


def test_3_recorded_velocities_and_yaw_rate_wrap_spikes_are_handled_and_flagged(runs):
    traj, raw = runs[1][0]
    assert raw.table["yaw_rate"].abs().max() > 150        # the wrap spikes: 2 pi x 30 rad/s
    tidy = convert(raw)
    rec = tidy.provenance["measured"]
    assert rec["velocity"] == "recorded (world frame)" and rec["yaw_rate"] == "recorded"
    assert rec["yaw_rate_wraps"] >= 1 and rec["yaw_rate_spikes"] == 0
    kinds = {s.kind for s in tidy.segments}
    assert kinds == {"yaw_rate_wrap"}
    assert (tidy.data["flag_mask"] & FLAGS["yaw_rate_wrap"]).any()
    t = tidy.data["t"].to_numpy() + tidy.provenance["t0_pose_clock_s"]
    # r: the recorder differences the yaw backwards (half a frame, 17 ms, of lag) and noisily
    for s, tol in (("vx", 0.03), ("vy", 0.03), ("r", 0.25)):
        truth = np.interp(t, traj.time, getattr(traj, s))
        assert np.sqrt(np.mean((tidy.data[s].to_numpy() - truth) ** 2)) < tol, s
    assert np.abs(tidy.data["r"]).max() < 10.0           # no spike left in r
    # a corrupted sample that is not a wrap is skipped and flagged
    table = raw.table.copy()
    table.loc[300, "yaw_rate"] += 40.0
    bad = convert(type(raw)(table=table, fmt=raw.fmt, source="corrupted"))
    assert bad.provenance["measured"]["yaw_rate_spikes"] == 1
    assert "yaw_rate_spike" in {s.kind for s in bad.segments}
    np.testing.assert_allclose(bad.data["r"].abs().max(), tidy.data["r"].abs().max(), rtol=0.2)


def test_4_wheel_radius_only_with_an_encoder_and_checked_against_the_model():
    base = dict(name="x", car="c", columns={"x": "x", "y": "y", "yaw": "yaw", "steering": "s",
                                            "throttle": "t"},
                pose_rate_hz=30.0, packet_rate_hz=30.0, pose_point_forward_m=0.0,
                pose_point_left_m=0.0, yaw_offset_rad=0.0)
    LogFormat(**base)                                      # no encoder, no radius: fine
    with pytest.raises(ValueError, match="no wheel_speed column"):
        LogFormat(**base, wheel_radius_m=0.05)
    with pytest.raises(ValueError, match="wheel_radius_m is needed"):
        LogFormat(**{**base, "columns": {**base["columns"], "wheel_speed": "w"}})
    check_wheel_radius("log.csv", 0.0233, 0.0233)
    with pytest.raises(ValueError, match="not the model's wheel_radius"):
        check_wheel_radius("log.csv", DART.wheel_radius_m, 0.045)


def test_4_diagnose_refuses_a_wheel_radius_that_is_not_the_models(tmp_path, capsys):
    from drift.lab.generate import hidden_effect_dataset

    g = hidden_effect_dataset({}, seed=0, n_train=1, n_heldout=1, duration_s=5.0,
                              raw_dir=tmp_path / "raw")
    model = save_model(tmp_path / "m.json", nominal_model())     # the second car: R = 0.045 m
    code = main(["diagnose", *map(str, sorted((tmp_path / "raw").glob("*.csv"))), "--model",
                 str(model), "--no-figures", "--out", str(tmp_path / "d")])
    assert code == 2
    assert "not the model's wheel_radius 0.045 m" in capsys.readouterr().err
    assert g.raw


def test_5_6_7_8_diagnose_with_a_model_file_finds_the_hidden_latency(files, tmp_path, capsys):
    paths, fmt, model = files
    out = tmp_path / "diag"
    code = main(["diagnose", *map(str, paths), "--format", str(fmt), "--model", str(model),
                 "--effects", "latency,servo_lag", "--heldout", paths[-1].name, "--greedy",
                 "--fit", "tire_d_rear,motor_force,steer_left,steer_right", "--horizon", "5",
                 "--starts", "1", "--max-nfev", "10", "--no-figures", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ranking = pd.read_csv(out / "ranking.csv")
    first = ranking[ranking["round"] == 1].set_index("effect")
    # (5) the user's model file, (the done-when) the hidden latency found
    assert bool(first.loc["latency", "adopted"]) and first.loc["latency", "rank"] == 1
    delay = float(first.loc["latency", "parameters"].split("=")[1].split()[0])
    assert abs(delay - DELAY) < 0.25 * DELAY, delay
    doc = " ".join((Path(__file__).resolve().parents[1] / "docs" / "lab.md")
                   .read_text(encoding="utf-8").split())
    expected = f"(measured: {delay:.3f} s on {len(paths) - 1} × 30 s of training logs"
    assert expected in doc, f"docs/lab.md should say: {expected}"
    # (6) --fit: these and only these re-fitted with every candidate
    ref = first.loc["(re-fit only)", "parameters"]
    assert [p.split("=")[0] for p in ref.split("; ")] == ["tire_d_rear", "motor_force",
                                                          "steer_left", "steer_right"]
    assert not any(c.startswith("omega_") for c in ranking.columns)
    # (7) every round, the stop verdict and the final model
    assert ranking["round"].max() >= 2
    text = (out / "report.md").read_text()
    for k in range(1, ranking["round"].max() + 1):
        assert f"### Round {k}:" in text
    assert "Stop after round" in text
    final = load_model(out / "final_model.json")
    assert final.has_effect("latency")
    assert final.params.wheel_radius == nominal_model().params.wheel_radius
    # (8) the report's smaller points
    assert "(nominal, before re-fit)" in text
    assert "dimensionless" in text and "standard deviation over the training logs" in text
    assert "reverse driving" in text and "no reverse gear logic or brake" in text
    assert "Not measured: omega" in text
    assert "refit:" in text                                    # mis-set candidates ranked too
    # the final model is accepted by --model (a diagnose output: the default --fit is the base)
    code = main(["diagnose", *map(str, paths), "--format", str(fmt), "--model",
                 str(out / "final_model.json"), "--effects", "servo_lag", "--no-misset",
                 "--heldout", paths[-1].name, "--fit", "tire_d_rear", "--horizon", "5",
                 "--no-figures", "--out", str(tmp_path / "again")])
    assert code == 0, capsys.readouterr().err


def test_6_default_fit_of_a_new_model_file_includes_steering_and_geometry(files, tmp_path):
    _, _, model = files

    class Args:
        fit = None

    Args.model = str(model)
    assert fit_parameters(Args, nominal_model()) == DEFAULT_BASE + NEW_MODEL_FIT
    Args.model = "sigma_s"
    assert fit_parameters(Args, nominal_model()) == DEFAULT_BASE
    written = json.loads(model.read_text())
    written["source"] = "drift diagnose run_0.csv"
    diag = tmp_path / "final.json"
    diag.write_text(json.dumps(written))
    Args.model = str(diag)
    assert fit_parameters(Args, nominal_model()) == DEFAULT_BASE
    Args.fit = "lf,no_such"
    with pytest.raises(ValueError, match="no_such"):
        fit_parameters(Args, nominal_model())


def test_8_heldout_names_an_episode_of_a_tidy_dataset():
    logs = [(f"dataset.csv#{k}", pd.DataFrame({"t": [0.0]})) for k in range(3)]
    train, held = split(logs, ["dataset.csv#2"])
    assert [n for n, _ in held] == ["dataset.csv#2"] and len(train) == 2


def test_8_sideslip_of_reverse_driving_is_not_lumped_at_180_degrees():
    data = pd.DataFrame({"episode": 0, "vx": [1.0, -1.0, -1.0], "vy": [0.1, 0.1, -0.1],
                         "r": 0.0, "delta_cmd": 0.0, "throttle_cmd": 0.0})
    ops = operating_variables(data)
    np.testing.assert_allclose(ops["beta"], np.degrees([math.atan(0.1), math.atan(0.1),
                                                        -math.atan(0.1)]))
    assert list(ops["vx"]) == [1.0, -1.0, -1.0] and ops["slip"].isna().all()
