"""The verdict on a second car a vehicle engineer would trust (issue 27, "done when").

The simulated second car (:mod:`drift.simcar.second_car`: 30 Hz motion capture, no encoder, no
time stamps) has a hidden 0.1 s latency **and** a speed controller that brakes and reverses
(:class:`~drift.vehicle.effects.BrakeReverse`), the driver braking and resting at neutral before
reversing: about a third of the rows brake or reverse. ``drift diagnose --greedy`` from the
car's nominal model file must adopt the latency (delay within 15 %) and the brake/reverse effect,
and name no candidate whose fitted values leave their plausible range as the answer, though the
resistance re-fit that stands in for the brake is among the candidates. The latency is adopted
first, while the brake is still missing (fitted 0.084 s: 16 % short); the greedy loop's default
joint re-fit of the adopted effects in the later rounds gives it back what the brake had taken
(0.087 s with the brake, :func:`drift.lab.rank.greedy`).
"""

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drift.__main__ import main
from drift.lab.model_io import load_model, save_model
from drift.logs import write_raw_csv
from drift.simcar.second_car import RECORDER, drive, nominal_model, record

DELAY, BRAKE = 0.1, 1.5


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Four 30 s runs as raw files, the recorder's format, the owner's model file, and the
    fraction of rows that brake or reverse."""
    d = tmp_path_factory.mktemp("verdict")
    truth = (nominal_model().with_effect("latency", delay=DELAY)
             .with_effect("brake_reverse", brake_ratio=BRAKE))
    paths, share = [], []
    for i in range(4):
        rng = np.random.default_rng(200 + i)
        traj = drive(truth, rng, duration_s=30.0, reverse_fraction=0.3, brake_stops=True)
        vx, throttle = traj.vx[:-1], traj.commands[:, 1]
        share.append(np.mean((vx < -0.05) | ((throttle < -0.02) & (vx > 0.05))))
        paths.append(write_raw_csv(record(traj, rng), d / f"run_{i}.csv"))
    fmt = RECORDER.to_json(d / "mocap30.json")
    model = save_model(d / "my_car.json", nominal_model(), description="my car")
    return paths, fmt, model, float(np.mean(share))


def test_diagnose_greedy_adopts_the_latency_and_the_brake_and_no_stand_in(files, tmp_path,
                                                                          capsys):
    paths, fmt, model, share = files
    assert 0.25 < share < 0.45, share                      # about a third brakes or reverses
    out = tmp_path / "diag"
    code = main(["diagnose", *map(str, paths), "--format", str(fmt), "--model", str(model),
                 "--heldout", paths[-1].name, "--greedy", "--max-rounds", "2",
                 "--effects", "latency,brake_reverse,refit:rolling_resistance",
                 "--no-misset", "--fit", "motor_force", "--horizon", "5", "--starts", "1",
                 "--max-nfev", "10", "--stride", "10", "--boot", "50", "--no-figures",
                 "--result-store", "off", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ranking = pd.read_csv(out / "ranking.csv")
    adopted = ranking[ranking["adopted"].astype(bool)]
    assert set(adopted["effect"]) == {"latency", "brake_reverse"}, ranking[["round", "effect"]]
    assert adopted["plausible"].astype(bool).all()
    # no stand-in named as the answer, though one was a candidate every round
    assert not ranking[ranking["effect"] == "refit:rolling_resistance"]["adopted"].any()
    final = load_model(out / "final_model.json")
    delay = final.effect("latency").values.delay
    assert abs(delay - DELAY) <= 0.15 * DELAY, delay
    # docs/lab.md quotes the round-1 value (fitted while the brake is missing) and the final one
    first = ranking[(ranking["round"] == 1) & (ranking["effect"] == "latency")]["parameters"].iloc[0]
    round1 = float(first.split("delay=")[1].split()[0])
    short = f"{1 - round1 / DELAY:.0%}".replace("%", " %")
    doc = re.sub(r"\s+", " ", (Path(__file__).resolve().parents[1] / "docs" / "lab.md")
                 .read_text(encoding="utf-8"))
    for expected in (f"fitted {round1:.3f} s while the brake is missing — {short} short — and "
                     f"{delay:.3f} s once it is re-fitted with the brake",
                     f"({delay:.3f} s; with `--no-refit-adopted` {round1:.3f} s, {short} short: "
                     "the round-1 value"):
        assert expected in doc, f"docs/lab.md should say: {expected}"
    assert final.effect("brake_reverse").values.brake_ratio == pytest.approx(BRAKE, rel=0.25)
    text = (out / "report.md").read_text()
    # the first screen: the verdict, the table of the rounds, the note on reverse and braking
    head = text.split("## Data left out")[0]
    assert head.index("## Verdict") < head.index("The effect(s) that did it: ")
    assert "heldout_error_before" in head and "not plausible (stand-ins)" in head
    assert "of the held-out rows are reverse driving" in head
    assert "The effect(s) that did it: " in text
    assert "each adopted effect's parameters too, jointly with every later hypothesis" in text
    did_it = text.split("The effect(s) that did it: ")[1].split(" (")[0]
    assert set(did_it.split(", ")) == {"latency", "brake_reverse"}
    assert json.loads((out / "final_model.json").read_text())["effects"]
    card = (out / "model_card.md").read_text()                    # the final model's card
    assert "## Effect `brake_reverse`" in card and "## Effect `latency`" in card


def test_region_rows_and_the_cut_into_stretches():
    from drift.lab.cli import keep_region, region_rows

    df = pd.DataFrame({"vx": [1.0, 1.0, -1.0, -1.0, 0.0, 1.0, 1.0],
                       "throttle_cmd": [0.5, -0.3, -0.5, -0.5, 0.0, 0.2, 0.0], "episode": 0})
    assert region_rows(df, "forward").tolist() == [True, False, False, False, False, True, True]
    assert region_rows(df, "braking").tolist() == [False, True, False, False, False, False, False]
    assert region_rows(df, "reverse").tolist() == [False, False, True, True, False, False, False]
    logs, text = keep_region([("a.csv", df), ("b.csv", df)], "forward")
    # each log's kept rows cut into stretches, each its own episode, numbered over all logs
    assert [d["episode"].tolist() for _, d in logs] == [[0, 1, 1], [2, 3, 3]]
    assert "Region forward (--region)" in text and "6 of 14 rows" in text
    with pytest.raises(ValueError, match="--region braking: no row"):
        keep_region([("a.csv", df.assign(throttle_cmd=0.5))], "braking")


def test_with_region_forward_the_latency_alone_is_adopted(files, tmp_path, capsys):
    """The done-when's alternative: on the forward-driving rows only there is no brake or
    reverse to find; the latency is adopted alone, its delay within 15 %."""
    paths, fmt, model, _ = files
    out = tmp_path / "forward"
    code = main(["diagnose", *map(str, paths), "--format", str(fmt), "--model", str(model),
                 "--heldout", paths[-1].name, "--greedy", "--max-rounds", "2", "--region",
                 "forward", "--effects", "latency,brake_reverse", "--no-misset", "--fit",
                 "motor_force", "--horizon", "5", "--starts", "1", "--max-nfev", "10",
                 "--stride", "10", "--boot", "50", "--no-figures", "--result-store", "off",
                 "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ranking = pd.read_csv(out / "ranking.csv")
    assert ranking[ranking["adopted"].astype(bool)]["effect"].tolist() == ["latency"]
    delay = load_model(out / "final_model.json").effect("latency").values.delay
    assert abs(delay - DELAY) <= 0.15 * DELAY, delay
    assert "Region forward (--region)" in (out / "report.md").read_text()
