"""The diagnosis as a library call (drift.lab.diagnose): its result object, the writers, the
same report as ``drift diagnose``, the report's first screen and the worst segments' label."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from lab_helpers import simulated_log
from test_lab_cli import logs as sim_logs  # noqa: F401 - drift simulate's logs, a fixture

from drift.__main__ import main
from drift.lab.diagnose import Diagnosis, Options, diagnose, stand_ins_text, write_outputs
from drift.lab.model_io import load_model
from drift.vehicle import sigma_s

NOISE = {"vx": 0.01, "vy": 0.01, "r": 0.02, "omega": 0.5}
#: the smallest budget that still finds a hidden latency of 0.08 s
QUICK = Options(candidates=["latency", "friction_change"], fit_params=("motor_force",),
                misset=False, horizon=5, n_starts=1, max_nfev=10, stride=10, n_boot=20,
                store=None)
QUICK_ARGS = ["--effects", "latency,friction_change", "--fit", "motor_force", "--no-misset",
              "--horizon", "5", "--starts", "1", "--max-nfev", "10", "--stride", "10",
              "--boot", "20", "--result-store", "off"]


@pytest.fixture(scope="module")
def pieces():
    """Three logs of a car with a 0.08 s latency that Σs lacks, already loaded."""
    truth = sigma_s().with_effect("latency", delay=0.08)
    rng = np.random.default_rng(7)
    return [(f"run_{i}.csv", simulated_log(truth, 240, rng, 0, NOISE)) for i in range(3)]


@pytest.fixture(scope="module")
def found(pieces):
    return diagnose(pieces, sigma_s(), ["run_2.csv"], QUICK, label="Σs")


def test_the_result_holds_the_split_the_rounds_and_the_final_model(found):
    assert isinstance(found, Diagnosis)
    assert [n for n, _ in found.logs.train] == ["run_0.csv", "run_1.csv"]
    assert [n for n, _ in found.logs.held] == ["run_2.csv"]
    assert found.logs.left_out["rows"] == 0 and found.logs.left_out["of"] == 720
    assert found.adopted == ("latency",) and len(found.rankings) == 1
    assert found.rankings[0].adopted == "latency"
    assert "latency" in found.final_model.effect_names
    assert abs(found.final_model.effect("latency").values.delay - 0.08) < 0.02
    assert found.fit_params == ("motor_force",) and found.states == ("vx", "vy", "r", "omega")
    assert set(found.predictions) == {"persistence", "Σs (nominal, before re-fit)",
                                      "Σs (re-fit)", "+ latency"}
    assert found.stop == "Stop: one round (no --greedy)."
    table = found.ranking_table()
    assert table.loc[table["adopted"].astype(bool), "effect"].tolist() == ["latency"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        found.adopted = ()


def test_the_writers_write_the_report_and_the_final_model(found, tmp_path):
    report = write_outputs(found, tmp_path / "d", figures=False)
    out = tmp_path / "d"
    assert report == out / "report.md"
    text = report.read_text(encoding="utf-8")
    assert text.startswith("# drift diagnose: Σs\n") and "adopt latency" in text
    final = load_model(out / "final_model.json")
    assert final.effect("latency").values.delay == found.final_model.effect("latency").values.delay
    assert json.loads((out / "final_model.json").read_text())["source"] == (
        "drift diagnose run_0.csv run_1.csv run_2.csv")
    assert "## Effect `latency`" in (out / "model_card.md").read_text()
    assert pd.read_csv(out / "ranking.csv").shape[0] == found.ranking_table().shape[0]
    assert sorted(p.name for p in (out / "rounds").iterdir()) == ["round_1_adopted.json",
                                                                  "round_1_refit.json"]
    assert not list(out.glob("*.png"))                                # figures=False


@pytest.mark.slow
def test_the_writers_draw_every_figure_the_report_names(found, tmp_path):
    text = write_outputs(found, tmp_path, figures=True).read_text(encoding="utf-8")
    for figure in ("lab_error_vs_horizon", "lab_overlay", "lab_worst_latency"):
        assert (tmp_path / f"{figure}.png").stat().st_size > 0, figure
    named = {f.split("`")[0] for f in text.split("`lab_")[1:]}   # every figure and table named
    assert named and all(list(tmp_path.glob(f"lab_{n}*")) for n in named)
    assert len(list(tmp_path.glob("lab_heatmap_*.png"))) >= 4


def test_the_first_screen_gives_the_verdict_the_error_table_and_the_region(found, tmp_path):
    text = write_outputs(found, tmp_path, figures=False).read_text(encoding="utf-8")
    head = text.split("## Data left out")[0]
    assert len(head.splitlines()) < 40                      # a screen, before the long tables
    verdict = head.split("## Verdict")[1]
    assert "The effect(s) that did it: latency" in verdict
    error = verdict.split("Held-out error, 10-step RMSE per state")[1].split("\n\nRegion: ")[0]
    rows = {line.split("|")[1].strip(): [float(v) for v in line.split("|")[2:-1]]
            for line in error.splitlines() if line.startswith("| ") and "model" not in line}
    assert list(rows) == ["persistence", "Σs (re-fit)", "+ latency"]
    assert all(len(v) == 4 for v in rows.values())                  # vx, vy, r, omega
    # the numbers of the comparison's table (same rows scored)
    wide = text.split("### 1. Prediction error")[1].split("Fit %")[0]
    cells = next(c for c in ([v.strip() for v in ln.split("|")[1:-1]] for ln in wide.splitlines())
                 if c[:2] == ["+ latency", "10"])
    assert [float(v) for v in cells[2:]] == pytest.approx(rows["+ latency"], rel=1e-3)
    assert sum(rows["+ latency"]) < sum(rows["Σs (re-fit)"])     # the latency lowers the error
    region = head.split("\nRegion: ")[1].split("\n")[0]
    assert region.startswith("the largest residual of + latency (10-step prediction) is in ")
    assert "rows)" in region and "RMSE" in region


def test_stand_ins_are_named_as_such_on_the_first_screen():
    from types import SimpleNamespace

    from drift.lab.rank import REFERENCE, stand_ins

    table = pd.DataFrame({"effect": [REFERENCE, "motor_deadband", "latency", "motor_lag"],
                          "plausible": [True, False, True, False],
                          "error_drop": [0.0, 0.21, 0.15, 0.05],
                          "drop_lower95": [0.0, 0.05, 0.04, 0.01],
                          "delta_bic": [0.0, -30.0, -20.0, -1.0]})
    assert stand_ins(table)["effect"].tolist() == ["motor_deadband"]   # motor_lag: rule fails
    result = SimpleNamespace(rankings=[SimpleNamespace(table=table.iloc[:3]),
                                       SimpleNamespace(table=table)])
    text = stand_ins_text(result)
    assert text.startswith("Stand-ins, not adopted")
    assert "motor_deadband (round 1), motor_deadband (round 2)." in text
    assert "latency" not in text and "motor_lag" not in text
    assert stand_ins_text(SimpleNamespace(rankings=[SimpleNamespace(table=table.iloc[:1])])) == ""


def test_the_worst_segments_are_labelled_by_the_log_as_the_report_names_it(tmp_path):
    """A log listed as ``data.csv#0`` was shown as "episode 2" (the data's own numbering)."""
    from drift.lab.baselines import persistence
    from drift.lab.report import comparison_report

    rng = np.random.default_rng(2)
    data = pd.concat([simulated_log(sigma_s(), 120, rng, ep, NOISE) for ep in (2, 3)],
                     ignore_index=True)
    md = comparison_report(data, {"persistence": persistence(data, (1, 10))}, tmp_path,
                           figures=False, episode_names={2: "data.csv#0", 3: "data.csv#1"})
    worst = md.split("segments (score:")[1].split("\n\n")[1]
    header = [c.strip() for c in worst.splitlines()[0].split("|")[1:-1]]
    assert header[0] == "log" and "episode" not in header
    logs = {line.split("|")[1].strip() for line in worst.splitlines()[2:]}
    assert logs and logs <= {"data.csv#0", "data.csv#1"}
    saved = pd.read_csv(tmp_path / "lab_worst_persistence.csv")
    assert set(zip(saved["episode"], saved["log"])) <= {(2, "data.csv#0"), (3, "data.csv#1")}


def test_the_command_and_the_library_write_the_same_report(sim_logs, tmp_path, capsys):
    held = sim_logs[-1].name
    assert main(["diagnose", *map(str, sim_logs), "--heldout", held, *QUICK_ARGS,
                 "--no-figures", "--out", str(tmp_path / "cli")]) == 0
    said = capsys.readouterr().out
    result = diagnose(sim_logs, "sigma_s", [held], QUICK)
    write_outputs(result, tmp_path / "lib", figures=False)
    for name in ("report.md", "ranking.csv", "final_model.json", "model_card.md"):
        assert ((tmp_path / "cli" / name).read_text(encoding="utf-8")
                == (tmp_path / "lib" / name).read_text(encoding="utf-8")), name
    assert f"verdict: {result.verdict}" in said and result.stop in said
    text = (tmp_path / "lib" / "report.md").read_text(encoding="utf-8")
    worst = text.split("segments (score:")[1].split("\n\n")[1]
    assert worst.splitlines()[0].split("|")[1].strip() == "log" and f"| {held} " in worst
