"""``python -m drift diagnose`` on logs written by ``python -m drift simulate``."""

from __future__ import annotations

import pandas as pd
import pytest

from drift.__main__ import main


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--effect", "latency:delay=0.08", "--seed", "3", "--duration", "10",
                 "--logs", "3", "--out", str(out)]) == 0
    return sorted(out.glob("log_*.csv"))


def test_diagnose_finds_the_hidden_latency(logs, tmp_path, capsys):
    out = tmp_path / "diag"
    code = main(["diagnose", *map(str, logs), "--effects", "latency,friction_change",
                 "--heldout", logs[-1].name, "--no-figures", "--out", str(out)])
    assert code == 0
    ranking = pd.read_csv(out / "ranking.csv")
    assert {"effect", "rank", "error_drop", "delta_bic", "adopted", "parameters"} <= set(ranking.columns)
    top = ranking[ranking["rank"] == 1].iloc[0]
    assert top["effect"] == "latency" and bool(top["adopted"])
    assert "latency.delay=0.0" in top["parameters"]
    text = (out / "report.md").read_text()
    assert "adopt latency" in text
    assert "verdict: adopt latency" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["no_such_file.csv"], "does not exist"),
    (["{0}", "{1}", "--effects", "warp_drive"], "warp_drive"),
    (["{0}"], "at least one training and one held-out log"),
    (["{0}", "{1}", "--heldout", "other.csv"], "not given"),
])
def test_bad_input_exits_2_with_a_message(logs, tmp_path, capsys, argv, message):
    argv = [a.format(*map(str, logs)) for a in argv]
    assert main(["diagnose", *argv, "--no-figures", "--out", str(tmp_path / "d")]) == 2
    assert message in capsys.readouterr().err
