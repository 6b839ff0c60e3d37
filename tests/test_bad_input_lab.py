"""``drift diagnose``, ``drift simulate`` and the lab's model files under bad input (issue 19).

What holds: a run's outputs are one unit (a failed run leaves the old output whole, a new run
leaves no stale file); a constant command is a stated limitation of the residual test; the same
log twice is refused, flagged rows are left out of fitting and scoring and the report says so;
a model file must give every parameter once; every bad input ends with exit status 2 and one
line naming the file and the problem.
"""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drift.__main__ import main
from drift.lab import residuals
from drift.lab.model_io import load_model, save_model
from drift.logs import DART, FLAGS, convert_file, read_raw, write_raw_csv
from drift.logs.synthetic import steady_motion
from drift.vehicle import sigma_c
from test_bad_input_logs import _one_error_line, read_only_dir

FAST = settings(max_examples=20, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
QUICK = ["--effects", "latency", "--no-figures"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Three short simulated logs and their truth.json (one ``drift simulate`` run)."""
    out = tmp_path_factory.mktemp("sim") / "run"
    assert main(["simulate", "--seed", "1", "--duration", "5", "--logs", "3", "--out", str(out)]) == 0
    return out


def _logs(sim):
    return sorted(sim.glob("log_*.csv"))


def _diagnose(*argv) -> int:
    return main(["diagnose", *map(str, argv)])


# -- 2. a constant command; a run's outputs as one unit ----------------------------------------

def test_a_constant_command_is_a_stated_limitation_of_the_residual_test():
    """The steering-ramp logs hold the steering constant: the cross-correlation with it cannot be
    computed (it stopped diagnose with 'All-NaN slice encountered'); it is reported as not tested."""
    rng = np.random.default_rng(0)
    n = 300
    measured = pd.DataFrame({"t": 0.05 * np.arange(n), "episode": 0, "delta_cmd": 0.3,
                             "throttle_cmd": np.repeat(rng.uniform(0.1, 0.7, n // 20), 20)})
    for s in residuals.STATES:                                   # smooth state traces
        measured[s] = np.cumsum(rng.standard_normal(n)) * 0.05
    predicted = measured.copy()
    for s in residuals.STATES:
        predicted[s] = measured[s] + 0.01 * rng.standard_normal(len(measured))
    res = residuals.resid(measured, predicted)
    steer = res.verdicts[res.verdicts.test == "cross-correlation with delta_cmd"]
    assert len(steer) == 4 and not steer.significant.any()
    assert steer.verdict.str.startswith("not tested: delta_cmd is constant").all()
    thr = res.verdicts[res.verdicts.test == "cross-correlation with throttle_cmd"]
    assert not thr.verdict.str.startswith("not tested").any()
    residuals.resid_figure(res)


@pytest.mark.slow
def test_a_failed_diagnose_leaves_the_previous_output_whole(sim, tmp_path, capsys, monkeypatch):
    """A run that fails after the ranking (as the All-NaN one did) used to leave a new
    ranking.csv beside the old report.md; now the previous output stays exactly as it was."""
    out = tmp_path / "diag"
    out.mkdir()
    (out / "report.md").write_text("old report\n")
    (out / "ranking.csv").write_text("old ranking\n")
    (out / "manifest.json").write_text(json.dumps(
        {"command": "drift diagnose", "files": {"report.md": "-", "ranking.csv": "-"}}))
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def fails(*args, **kwargs):
        raise ValueError("All-NaN slice encountered")

    monkeypatch.setattr("drift.lab.report.comparison_report", fails)
    assert _diagnose(*_logs(sim)[:2], *QUICK, "--out", out) == 2
    _one_error_line(capsys, "All-NaN")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["diag"]     # no temporary left


def test_diagnose_refuses_a_foreign_directory(sim, tmp_path, capsys):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me\n")
    assert _diagnose(*_logs(sim)[:2], *QUICK, "--out", foreign) == 2
    _one_error_line(capsys, foreign, "not a previous output of drift diagnose")
    assert (foreign / "notes.txt").read_text() == "keep me\n"
    inside = foreign / _logs(sim)[0].name
    shutil.copyfile(_logs(sim)[0], inside)
    assert _diagnose(inside, _logs(sim)[1], *QUICK, "--force", "--out", foreign) == 2
    _one_error_line(capsys, "holds the input")


@pytest.mark.slow
def test_diagnose_replaces_its_previous_output_whole(sim, tmp_path, capsys):
    """A previous output with a file this run does not write: replaced whole, the stale file
    gone, the manifest listing exactly what is there."""
    out = tmp_path / "diag"
    out.mkdir()
    (out / "lab_resid_old_model.png").write_bytes(b"stale")
    (out / "manifest.json").write_text(json.dumps(
        {"command": "drift diagnose", "files": {"lab_resid_old_model.png": "-"}}))
    assert _diagnose(*_logs(sim)[:2], *QUICK, "--out", out) == 0
    capsys.readouterr()
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["files"]) == sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                                               if p.is_file() and p.name != "manifest.json")
    assert "lab_resid_old_model.png" not in manifest["files"] and "report.md" in manifest["files"]


@FAST
@given(old=st.sets(st.sampled_from(["report.md", "ranking.csv", "a.png", "b.png"]), max_size=4),
       new=st.sets(st.sampled_from(["report.md", "ranking.csv", "c.png"]), min_size=1, max_size=3),
       fails=st.booleans())
def test_an_output_directory_is_replaced_as_one_unit(tmp_path, old, new, fails):
    """The mechanism under diagnose and simulate (:func:`drift.paths.fresh_output_directory`):
    a run that fails leaves the previous output exactly as it was and nothing else behind; a
    run that succeeds leaves exactly its own files, never one of the old run's."""
    import tempfile

    from drift.paths import fresh_output_directory, manifest_lists, write_manifest

    with tempfile.TemporaryDirectory(dir=tmp_path) as root:
        out = Path(root) / "out"
        out.mkdir()
        for name in old:
            (out / name).write_text(f"old {name}\n")
        write_manifest(out, "drift diagnose")
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        previous = functools.partial(manifest_lists, command="drift diagnose")
        try:
            with fresh_output_directory(out, previous, "drift diagnose") as work:
                for name in sorted(new):
                    (work / name).write_text(f"new {name}\n")
                    if fails:
                        raise ValueError("the run fails after writing a file")
                write_manifest(work, "drift diagnose")
        except ValueError:
            assert fails
            assert {p.name: p.read_bytes() for p in out.iterdir()} == before
        else:
            assert sorted(p.name for p in out.iterdir()) == sorted(new | {"manifest.json"})
            assert all((out / n).read_text() == f"new {n}\n" for n in new)
        assert sorted(p.name for p in Path(root).iterdir()) == ["out"]


@pytest.mark.slow
def test_diagnose_on_the_registered_steering_ramp_logs(tmp_path, capsys):
    """The case of the issue: the 81_circles_tape_and_tiles ramps, whose held-out log holds the
    steering constant, give a report (about 15 s)."""
    from test_logs_real import REGISTRY, _local

    ramps = [_local(p) for p in REGISTRY if "/81_circles_tape_and_tiles/" in p]
    assert len(ramps) == 2
    out = tmp_path / "diag"
    assert _diagnose(*ramps, *QUICK, "--out", out) == 0, capsys.readouterr().err
    assert "not tested: delta_cmd is constant" in (out / "report.md").read_text()


# -- 5 and 10. model files -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def model_entries(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.json"
    save_model(path, sigma_c())
    return json.loads(path.read_text())


def _refused(tmp_path, data, *names, error=(ValueError, KeyError, TypeError)) -> str:
    path = tmp_path / "model.json"
    path.write_text(json.dumps(data))
    with pytest.raises(error) as info:
        load_model(path)
    text = info.value.args[0]
    assert text.startswith(f"model file {path}:") and text.count("model file") == 1, text
    assert "np.float64" not in text and "\n" not in text
    for name in names:
        assert name in text, (name, text)
    return text


@FAST
@given(data=st.data())
def test_a_model_file_must_give_every_parameter(tmp_path, model_entries, data):
    entries = json.loads(json.dumps(model_entries))
    names = list(entries["parameters"])
    dropped = data.draw(st.lists(st.sampled_from(names), min_size=1, unique=True))
    for name in dropped:
        del entries["parameters"][name]
    first = next(n for n in names if n in dropped)       # the message lists them in model order
    _refused(tmp_path, entries, "lacks", first, f"lacks {len(dropped)} of")


def test_empty_parameters_and_a_repeated_effect_are_refused(tmp_path, model_entries):
    _refused(tmp_path, {**model_entries, "parameters": {}}, "'parameters' lacks")
    twice = {**model_entries, "effects": model_entries["effects"] + model_entries["effects"][:1]}
    _refused(tmp_path, twice, model_entries["effects"][0], "more than once")


@pytest.mark.parametrize("entry, value, names", [
    ("parameters", {"mass": "heavy"}, ["parameters['mass']", "'heavy'"]),
    ("parameters", {"mass": 1e9}, ["mass", "outside its bounds"]),
    ("process_noise", {"bogus": 0.1}, ["process_noise", "bogus"]),
    ("process_noise", {"vx": -1.0}, ["process_noise['vx']"]),
    ("perturbation", {"mass": -1.0}, ["perturbation['mass']"]),
    ("perturbation", {"mass": "x"}, ["perturbation['mass']"]),
])
def test_a_bad_entry_is_named_once_with_its_file(tmp_path, model_entries, entry, value, names):
    entries = json.loads(json.dumps(model_entries))
    entries[entry].update(value)
    _refused(tmp_path, entries, *names)


def test_a_binary_model_file_is_refused(tmp_path):
    path = tmp_path / "model.json"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\x00")
    with pytest.raises(ValueError, match=r"model file .*model.json is not a text"):
        load_model(path)


# -- 6. tracebacks become one-line errors -------------------------------------------------------

def test_diagnose_on_a_car_that_stands_still(tmp_path, capsys):
    """A ZeroDivisionError in the ranking before; a message now."""
    raws = [write_raw_csv(steady_motion(0.0, 0.0, 0.0, duration_s=d, throttle=0.0),
                          tmp_path / f"still_{d:g}.csv") for d in (6.0, 7.0)]
    assert _diagnose(*raws, *QUICK, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, "does not move")
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("command", ["diagnose", "simulate"])
@pytest.mark.parametrize("kind", ["file", "read_only"])
def test_an_unusable_out_is_refused(sim, tmp_path, capsys, command, kind):
    out = tmp_path / "f" if kind == "file" else read_only_dir(tmp_path)
    (tmp_path / "f").write_text("a file\n")
    argv = ([*_logs(sim)[:2], *QUICK] if command == "diagnose" else ["--duration", "2"])
    assert main([command, *map(str, argv), "--out", str(out)]) == 2
    _one_error_line(capsys, out)
    assert (tmp_path / "f").read_text() == "a file\n"


def test_diagnose_refuses_a_binary_dataset(sim, tmp_path, capsys):
    binary = tmp_path / "log.csv"
    binary.write_bytes(b"\x00\x01\x02\xff" * 100)
    assert _diagnose(_logs(sim)[0], binary, *QUICK, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, binary, "not a text file")


# -- 7. held-out leakage and flagged rows --------------------------------------------------------

@pytest.mark.parametrize("how", ["same path", "a copy", "raw and its tidy dataset"])
def test_the_same_log_twice_is_refused(sim, tmp_path, capsys, how):
    first = _logs(sim)[0]
    if how == "same path":
        second = first
    elif how == "a copy":
        second = tmp_path / "renamed.csv"
        shutil.copyfile(first, second)
    else:
        assert main(["logs", "convert", str(first), "--out", str(tmp_path / "tidy")]) == 0
        second = tmp_path / "tidy" / first.name           # named after its input
    capsys.readouterr()
    assert _diagnose(first, second, _logs(sim)[1], *QUICK, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, "same log", "both fitted and held out")


def _with_packet_gap(src, dst, start: int = 200, rows: int = 200):
    """``src`` with the on-board packets frozen for ``rows`` pose rows (2 s at 100 Hz): stale
    commands the adapter flags as a packet gap."""
    raw = read_raw(src)
    table = raw.table.copy()
    onboard = [DART.column(r) for r in DART.onboard_roles]
    table.loc[start:start + rows - 1, onboard] = table.loc[start - 1, onboard].to_numpy()
    return write_raw_csv(type(raw)(table, DART, str(dst)), dst)


def test_flagged_rows_are_split_out(sim, tmp_path):
    from drift.lab.cli import leave_out_flagged, left_out_text

    gap = _with_packet_gap(_logs(sim)[0], tmp_path / "gap.csv")
    tidy = convert_file(gap, DART).data
    flagged = (tidy.flag_mask & FLAGS["packet_gap"]) != 0
    assert 30 <= flagged.sum() <= 45
    logs, left = leave_out_flagged([("gap.csv", tidy)])
    (_, kept), = logs
    assert left["rows"] == flagged.sum() and left["by_kind"]["packet_gap"] == flagged.sum()
    assert len(kept) == len(tidy) - flagged.sum() and (kept.flag_mask == 0).all()
    assert kept.episode.nunique() == 2                    # cut in two at the gap
    _, none_left = leave_out_flagged([("gap.csv", tidy)], include=("packet_gap", "deadman"))
    assert none_left["rows"] == 0
    text = left_out_text(left)
    assert f"{left['rows']} of {len(tidy)} rows" in text and "stale" in text and "deadman" in text


@pytest.mark.slow
def test_diagnose_leaves_the_packet_gap_out_and_says_so(sim, tmp_path, capsys):
    gap = _with_packet_gap(_logs(sim)[0], tmp_path / "gap.csv")
    n = int(((convert_file(gap, DART).data.flag_mask & FLAGS["packet_gap"]) != 0).sum())
    assert _diagnose(gap, _logs(sim)[1], *QUICK, "--out", tmp_path / "d") == 0
    printed = capsys.readouterr().out
    report = (tmp_path / "d" / "report.md").read_text()
    for text in (printed, report):
        assert f"{n} of " in text and f"packet_gap {n} row(s)" in text and "stale" in text


# -- 9. stale output ---------------------------------------------------------------------------

def test_simulate_refuses_a_foreign_directory_and_rewrites_its_own(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--duration", "2", "--logs", "2", "--out", str(out)]) == 0
    assert main(["simulate", "--duration", "2", "--logs", "1", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["log_000.csv", "truth.json"]   # no log_001
    capsys.readouterr()
    (out / "notes.txt").write_text("mine\n")
    assert main(["simulate", "--duration", "2", "--out", str(out)]) == 2
    _one_error_line(capsys, out, "--force")
    assert (out / "notes.txt").is_file()
    assert main(["simulate", "--duration", "2", "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["log_000.csv", "truth.json"]


@pytest.mark.parametrize("how", ["unlisted", "changed"])
def test_calibrate_notices_a_stale_log(sim, tmp_path, capsys, how):
    run = tmp_path / "run"
    shutil.copytree(sim, run)
    logs = _logs(run)
    if how == "unlisted":       # another run's log (not a re-saved copy: that is refused as such)
        assert main(["simulate", "--seed", "2", "--duration", "5", "--out", str(tmp_path / "o")]) == 0
        logs.append(run / "log_009.csv")
        shutil.copyfile(tmp_path / "o" / "log_000.csv", logs[-1])
        capsys.readouterr()
    else:
        logs[1].write_text(logs[1].read_text().replace("\n", "\r\n"))
    assert _diagnose(*logs, *QUICK, "--calibrate", "3", "--out", tmp_path / "d") == 2
    _one_error_line(capsys, logs[-1] if how == "unlisted" else logs[1],
                    "not a log of the run" if how == "unlisted" else "differs from the log")
