"""``drift diagnose``, ``drift logs convert`` and ``drift results`` under bad input, round two
(issue 28).

What holds: a log is the same log by its samples, not its bytes (a re-saved, cut or converted
copy is refused as held out); no file of the user's and no input of a run is overwritten; a
column named twice, velocities in another frame than declared and stored results that read but
do not decode are refused or quarantined; every bad argument ends with exit status 2 and one
line naming the problem before any computation, Ctrl-C with one line and status 130 (SIGTERM
143); a killed run leaves nothing behind and one ``--out`` takes one run at a time; a result's
bits do not depend on how the command was started.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drift import cache
from drift.__main__ import main
from drift.lab.cli import split
from drift.lab.model_io import save_model
from drift.logs import DART, LogFormat, LogFormatError, convert_file, read_tidy, write_raw_csv
from drift.vehicle import sigma_c
from test_bad_input_logs import _one_error_line, _sha
from test_logs_real import DRIFTS, _local

FAST = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
QUICK = ["--effects", "latency", "--no-misset", "--no-figures", "--result-store", "off"]


def _diagnose(*argv) -> int:
    return main(["diagnose", *map(str, argv)])


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """Copies of the two registered drifting logs (``a.csv``, ``b.csv``), writable."""
    d = tmp_path_factory.mktemp("real")
    for name, rel in zip(("a.csv", "b.csv"), DRIFTS):
        shutil.copyfile(_local(rel), d / name)
        os.chmod(d / name, 0o644)
    return d / "a.csv", d / "b.csv"


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Three short simulated logs (one ``drift simulate`` run)."""
    out = tmp_path_factory.mktemp("sim") / "run"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--seed", "1", "--duration", "5", "--logs", "3", "--out", str(out)]) == 0
    return sorted(out.glob("log_*.csv"))


# -- 1. held-out identity on the samples, not the bytes ------------------------------------------

def _resaved(a: Path, how: str, d: Path) -> Path:
    data = a.read_bytes()
    if how == "LF line endings":
        return _write(d / "a_lf.csv", data.replace(b"\r\n", b"\n"))
    if how == "one more newline":
        return _write(d / "a_nl.csv", data + b"\n")
    if how == "its first 10 s":
        return _write(d / "a_head.csv", b"".join(data.splitlines(keepends=True)[:1001]))
    assert how == "a tidy dataset without raw hashes"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["logs", "convert", str(a), "--name", "dataset", "--out", str(d / "tidy")]) == 0
    sidecar = d / "tidy" / "dataset.json"
    meta = json.loads(sidecar.read_text())
    for e in meta["episodes"]:
        e["sha256"] = None
    sidecar.write_text(json.dumps(meta))
    return d / "tidy" / "dataset.csv"


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("how", ["LF line endings", "one more newline", "its first 10 s",
                                 "a tidy dataset without raw hashes"])
def test_a_log_saved_again_with_other_bytes_is_the_same_log(real, tmp_path, capsys, how):
    """Byte hashes let the same log in as held out (scored on its own training data); the
    samples find it."""
    a, b = real
    copy = _resaved(a, how, tmp_path)
    assert _sha(copy) != _sha(a)
    capsys.readouterr()
    held = copy.name if copy.name != "dataset.csv" else "dataset.csv#0"
    assert _diagnose(a, b, copy, "--heldout", held, *QUICK, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, "same log", "a.csv", copy.name, "both fitted and held out")
    assert not (tmp_path / "d").exists()


def test_pieces_of_one_log_that_do_not_overlap_are_two_logs():
    """What the identity by samples must still allow: ``LOG@0:10`` and ``LOG@10:``."""
    from drift.lab.cli import check_same_samples, cut_piece

    t = 0.05 * np.arange(400)
    table = pd.DataFrame({"t": t, "x": np.cos(t), "y": np.sin(t), "psi": t + np.pi / 2,
                          "vx": 1.0, "vy": 0.0, "r": 1.0})
    first, second = cut_piece(table, (0.0, 10.0), "a"), cut_piece(table, (10.0, np.inf), "a")
    check_same_samples([("a@0:10", first, 5.0), ("a@10:", second, 5.0)])
    with pytest.raises(ValueError, match="same log"):
        check_same_samples([("a@0:10", first, 5.0), ("a@9:", cut_piece(table, (9.0, 20.0), "a"), 5.0)])
    still = table.assign(vx=0.0, r=0.0)             # a car standing still: alike in any log
    check_same_samples([("p", still, 0.0), ("q", still, 0.0)])


# -- 2. convert never replaces a user's file -----------------------------------------------------

@pytest.mark.parametrize("mine", ["dataset.csv", "dataset.json", "both"])
def test_convert_refuses_to_replace_a_users_file(sim, tmp_path, capsys, mine):
    out = tmp_path / "mine"
    out.mkdir()
    names = ["dataset.csv", "dataset.json"] if mine == "both" else [mine]
    for name in names:
        (out / name).write_text(f"my own {name}\n")
    assert main(["logs", "convert", str(sim[0]), "--name", "dataset", "--out", str(out)]) == 2
    _one_error_line(capsys, "not part of a dataset written by drift logs convert")
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    assert all((out / n).read_text() == f"my own {n}\n" for n in names)


def test_convert_replaces_its_own_previous_dataset(sim, tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["logs", "convert", str(sim[0]), "--name", "dataset", "--out", str(out)]) == 0
    assert main(["logs", "convert", str(sim[1]), "--name", "dataset", "--out", str(out)]) == 0
    capsys.readouterr()
    _, meta = read_tidy(out / "dataset.csv")
    assert meta["episodes"][0]["sha256"] == _sha(sim[1])


@pytest.mark.parametrize("argv, problem", [
    (["--name", ""], "plain file name"), (["--name", "../.."], "plain file name"),
    (["--name", ".hidden"], "plain file name"), (["SAME"], "given twice"),
    (["COPY"], "the same file as")])
def test_convert_refuses_a_name_outside_out_and_one_file_twice(sim, tmp_path, capsys, argv, problem):
    copy = tmp_path / "copy.csv"
    shutil.copyfile(sim[0], copy)
    argv = [str(sim[0]) if a == "SAME" else str(copy) if a == "COPY" else a for a in argv]
    out = tmp_path / "box" / "out"
    assert main(["logs", "convert", str(sim[0]), *argv, "--out", str(out)]) == 2
    _one_error_line(capsys, problem)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["copy.csv"]


# -- 3. no input of any kind inside what a run replaces ------------------------------------------

@pytest.mark.parametrize("what", ["model", "format"])
@pytest.mark.parametrize("force", [True, False])
def test_diagnose_never_replaces_its_own_inputs(sim, tmp_path, capsys, what, force):
    """``--model work/my_car.json --out work --force`` deleted the model file; without
    ``--force`` a previous output's final_model.json was replaced by the run started from it."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "manifest.json").write_text(json.dumps(
        {"command": "drift diagnose", "files": {"final_model.json": "-", "fmt.json": "-"}}))
    args = [*sim[:2], *QUICK]
    if what == "model":
        save_model(work / "final_model.json", sigma_c().model, source="drift diagnose x")
        args += ["--model", work / "final_model.json"]
    else:
        DART.to_json(work / "fmt.json")
        args += ["--format", work / "fmt.json"]
    before = {p.name: p.read_bytes() for p in work.iterdir()}
    capsys.readouterr()
    assert _diagnose(*args, *(["--force"] if force else []), "--out", work) == 2
    _one_error_line(capsys, "holds the input", "would be replaced")
    assert {p.name: p.read_bytes() for p in work.iterdir()} == before


# -- 4. a column named twice -------------------------------------------------------------------

def test_a_column_named_twice_is_refused(real, tmp_path, capsys):
    """Two ``vicon x`` columns (the first a constant 99) converted with x = 99 m."""
    lines = real[0].read_text().splitlines()[:600]
    rows = ["vicon x," + lines[0]] + ["99," + line for line in lines[1:]]
    raw = tmp_path / "twice.csv"
    raw.write_text("\n".join(rows) + "\n")
    assert main(["logs", "convert", str(raw), "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys, raw, "'vicon x'", "more than once")
    assert not (tmp_path / "out").exists()


# -- 5. velocities in another frame than the format declares -------------------------------------

@pytest.fixture(scope="module")
def second_car(tmp_path_factory):
    """A 15 s drive of the simulated second car (world-frame velocities) as a raw file."""
    from drift.simcar.second_car import RECORDER, drive, nominal_model, record

    rng = np.random.default_rng(7)
    raw = record(drive(nominal_model(), rng, duration_s=15.0), rng, source="second car")
    return write_raw_csv(raw, tmp_path_factory.mktemp("car2") / "run.csv"), RECORDER


def test_velocities_in_another_frame_than_declared_are_refused(second_car):
    path, fmt = second_car
    convert_file(path, fmt)                         # as declared: accepted
    swapped = {("vx_body" if r == "vx_world" else "vy_body" if r == "vy_world" else r): c
               for r, c in fmt.columns.items()}
    body = LogFormat.from_dict({**fmt.to_dict(), "columns": swapped})
    with pytest.raises(LogFormatError, match=r"declared body-frame, disagree with the pose's.*"
                                             r"read as world-frame they would differ by"):
        convert_file(path, body)


# -- 6 and 14. --heldout by the path given; what was given but left out ---------------------------

def _tables(*names):
    t = 0.05 * np.arange(40)
    return [(n, pd.DataFrame({"t": t, "x": t})) for n in names]


def test_heldout_matches_the_path_given_and_refuses_an_ambiguous_name(tmp_path, monkeypatch):
    """``--heldout other/b.csv`` also held out a different ``L/b.csv`` given too."""
    for d in ("L", "other"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "b.csv").write_text(d)
    (tmp_path / "a.csv").write_text("a")
    monkeypatch.chdir(tmp_path)
    given = ["a.csv", "L/b.csv", "other/b.csv"]
    logs = _tables("a.csv", "L/b.csv", "other/b.csv")
    train, held = split(logs, ["other/b.csv"], given)
    assert [n for n, _ in held] == ["other/b.csv"]
    assert [n for n, _ in train] == ["a.csv", "L/b.csv"]
    with pytest.raises(ValueError, match=r"2 different files named b.csv .*give the path"):
        split(logs, ["b.csv"], given)
    train, held = split(logs, [str(tmp_path / "L" / "b.csv")], given)     # another spelling
    assert [n for n, _ in held] == ["L/b.csv"]


def test_heldout_names_a_log_given_whose_rows_were_all_left_out(tmp_path):
    logs = _tables("a.csv", "c.csv")
    with pytest.raises(ValueError, match=r"--heldout b.csv: every row of it was left out as flagged"):
        split(logs, ["b.csv"], ["a.csv", "b.csv", "c.csv"], dropped=["b.csv"])


def test_heldout_spells_a_tidy_datasets_piece_as_on_the_command_line():
    logs = _tables("a.csv", "dataset.csv#0@10:", "dataset.csv#1@10:")
    _, held = split(logs, ["dataset.csv@10:"], ["a.csv", "dataset.csv@10:"])
    assert [n for n, _ in held] == ["dataset.csv#0@10:", "dataset.csv#1@10:"]
    _, held = split(logs, ["dataset.csv#1@10:"], ["a.csv", "dataset.csv@10:"])
    assert [n for n, _ in held] == ["dataset.csv#1@10:"]


def _held_out_by_diagnose(monkeypatch, *argv) -> tuple[int, list, list]:
    """``drift diagnose argv`` up to its work (stubbed): (status, training names, held-out
    names)."""
    seen = []
    monkeypatch.setattr("drift.lab.cli._run", lambda args, model, candidates, train, held, *rest,
                        **kw: seen.append(([n for n, _ in train], [n for n, _ in held])))
    code = _diagnose(*argv, *QUICK)
    train, held = seen[0] if seen else ([], [])
    return code, train, held


def test_diagnose_holds_out_the_file_given_not_every_file_of_its_name(sim, tmp_path, capsys,
                                                                      monkeypatch):
    for d, log in (("L", sim[1]), ("other", sim[2])):
        (tmp_path / d).mkdir()
        shutil.copyfile(log, tmp_path / d / "b.csv")
    monkeypatch.chdir(tmp_path)
    logs = [sim[0], "L/b.csv", "other/b.csv"]
    code, train, held = _held_out_by_diagnose(monkeypatch, *logs, "--heldout", "other/b.csv",
                                              "--out", "d")
    assert code == 0 and len(held) == 1 and held[0].startswith("other/b.csv"), (train, held)
    assert _diagnose(*logs, "--heldout", "b.csv", *QUICK, "--out", "d") == 2
    _one_error_line(capsys, "2 different files named b.csv", "give the path")


def test_diagnose_says_a_held_out_log_was_left_out_as_flagged(sim, tmp_path, capsys, monkeypatch):
    from drift.lab import logset
    from drift.logs import FLAGS

    load = logset.load_datasets

    def flagged(*args, **kwargs):           # every row of the third log: the dead-man switch
        logs = load(*args, **kwargs)
        name, table = logs[2]
        logs[2] = (name, table.assign(flag_mask=FLAGS["deadman"]))
        return logs

    monkeypatch.setattr(logset, "load_datasets", flagged)      # what the command reads with
    assert _diagnose(*sim, "--heldout", sim[2].name, "--include-flagged", "", *QUICK,
                     "--out", tmp_path / "d") == 2
    line = _one_error_line(capsys, f"--heldout {sim[2].name}", "left out as flagged")
    assert "not given" not in line


def test_diagnose_holds_out_a_tidy_datasets_piece_as_spelled_on_the_command_line(
        sim, tmp_path, monkeypatch):
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["logs", "convert", str(sim[0]), str(sim[1]), "--name", "dataset",
                     "--out", str(tmp_path / "t")]) == 0
    tidy = f"{tmp_path / 't' / 'dataset.csv'}@1:"
    code, train, held = _held_out_by_diagnose(monkeypatch, sim[2], tidy, "--heldout",
                                              "dataset.csv@1:", "--out", tmp_path / "d")
    assert code == 0 and held == ["dataset.csv#0@1:", "dataset.csv#1@1:"], (train, held)


# -- 7. stored lab results that read but do not decode -------------------------------------------

def _stored_greedy(tmp_path, monkeypatch, rankings):
    """A lab_greedy result of the store whose rankings are ``rankings`` (params: a fake key)."""
    from drift.lab.store import GREEDY

    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "cache"))
    params = {"case": "issue 28"}
    store = cache.cache_dir("cache")
    model = {"effects": [], "parameters": {}}
    path = cache.write_file(store, GREEDY.name, params, GREEDY.numerics,
                            {"rankings": rankings, "adopted": [], "model": model})
    return GREEDY, params, path


def test_a_stored_loop_that_does_not_decode_is_quarantined_and_recomputed(tmp_path, monkeypatch):
    study, params, path = _stored_greedy(tmp_path, monkeypatch, [{"foo": 1}])

    class Recomputed(Exception):
        pass

    def compute():
        raise Recomputed

    with pytest.warns(cache.ResultStoreWarning, match="does not decode"), pytest.raises(Recomputed):
        study.get(params, compute, store="cache")
    assert not path.exists() and list((path.parent / "quarantine").glob(path.name + ".*"))


def test_results_check_decodes_what_it_checks(tmp_path, monkeypatch, capsys):
    _, _, path = _stored_greedy(tmp_path, monkeypatch, [{"foo": 1}])
    assert main(["results", "check", "--store", str(path.parent)]) == 1
    out = capsys.readouterr().out
    assert f"bad      {path.name}: its data does not decode" in out and "1 bad" in out


@pytest.mark.slow
def test_diagnose_recomputes_a_stored_loop_that_does_not_decode(sim, tmp_path, monkeypatch):
    """The case as a user met it: ``data.rankings`` of the stored loop edited to ``[{"foo": 1}]``;
    every later run with those inputs failed ("error: table") or ended in a traceback (10 s)."""
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "cache"))
    argv = [*sim[:2], "--effects", "latency", "--no-misset", "--starts", "1", "--max-nfev", "2",
            "--stride", "40", "--boot", "20", "--no-figures", "--result-store", "cache"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert _diagnose(*argv, "--out", tmp_path / "first") == 0
        (stored,) = (tmp_path / "cache").glob("lab_greedy-*.json")
        meta = json.loads(stored.read_text())
        meta["data"]["rankings"] = [{"foo": 1}]
        stored.write_text(json.dumps(meta))
        with pytest.warns(cache.ResultStoreWarning, match="does not decode"):
            assert _diagnose(*argv, "--out", tmp_path / "again") == 0
    assert ((tmp_path / "again" / "ranking.csv").read_text()
            == (tmp_path / "first" / "ranking.csv").read_text())
    assert list((tmp_path / "cache" / "quarantine").glob(stored.name + ".*"))


# -- 8 to 11. tracebacks that are one line now ----------------------------------------------------

@pytest.mark.parametrize("effects, problem", [
    ("motor_curve", "the model has this effect already"),
    ("refit:latency", "'latency' is not an effect of the model"),
    ("refit:bogus", "'bogus' is not an effect of the model"),
    ("latency,latency", "twice"), (",", "names no effect")])
def test_an_empty_or_bad_candidate_list_is_one_line(sim, tmp_path, capsys, effects, problem):
    assert _diagnose(*sim[:2], "--heldout", sim[1].name, "--effects", effects,
                     "--out", tmp_path / "d") == 2
    _one_error_line(capsys, problem)


def test_a_refit_candidate_given_once_is_ranked_once(monkeypatch):
    """``--effects refit:motor_curve`` was 'given twice': the loop added it as well."""
    from drift.lab import rank

    seen = []

    def ranking(current, train, held, cands, misset=(), **options):
        seen.append((list(cands), list(misset)))
        return type("R", (), {"adopted": None})()

    monkeypatch.setattr(rank, "rank_effects", ranking)
    rank.greedy(sigma_c().model, [], [], ["refit:motor_curve"], misset=True)
    (cands, misset), = seen
    assert cands == ["refit:motor_curve"] and "refit:motor_curve" not in misset


@pytest.mark.parametrize("data, problem", [
    ([1, 2], "must hold a JSON object"),
    ({"effects": [], "parameters": [1]}, "'parameters' must be an object"),
    ("PROCESS_NOISE", "'process_noise' must be an object")])
def test_a_model_file_of_the_wrong_type_is_one_line(sim, tmp_path, capsys, data, problem):
    path = tmp_path / "model.json"
    if data == "PROCESS_NOISE":
        save_model(path, sigma_c())
        data = {**json.loads(path.read_text()), "process_noise": "high"}
    path.write_text(json.dumps(data))
    assert _diagnose(*sim[:2], *QUICK, "--model", path, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, path, problem)


@pytest.mark.parametrize("change, problem", [
    ({"columns": {"x": 5}}, "columns['x'] must be a column name"),
    ({"pose_rate_hz": "100"}, "pose_rate_hz must be a number, got '100'"),
    ({"pose_rate_hz": True}, "pose_rate_hz must be a number, got True"),
    ({"yaw_offset_rad": 1e300}, "yaw_offset_rad must be within [-pi, pi]"),
    ({"yaw_wrapped": "yes"}, "yaw_wrapped must be true or false"),
    ({"car": None, "pose_rate_hz": None}, "required field(s) ['pose_rate_hz']")])
@pytest.mark.parametrize("command", ["diagnose", "convert"])
def test_a_format_file_names_the_field_that_is_wrong(sim, tmp_path, capsys, change, problem, command):
    data = DART.to_dict()
    for k, v in change.items():
        if v is None:
            del data[k]
        else:
            data[k] = {**data[k], **v} if isinstance(v, dict) else v
    fmt = tmp_path / "fmt.json"
    fmt.write_text(json.dumps(data))
    argv = (["diagnose", *map(str, sim[:2]), *QUICK] if command == "diagnose"
            else ["logs", "convert", str(sim[0])])
    assert main([*argv, "--format", str(fmt), "--out", str(tmp_path / "d")]) == 2
    _one_error_line(capsys, fmt, problem)


@pytest.mark.parametrize("argv, problem", [
    (["check", "--store", "no/such/dir"], "no such directory"),
    (["check", "--store", "FILE"], "is not a directory"),
    (["verify", "--name", "bogus"], "no such study"),
    (["canaries", "--name", "bogus"], "no such study"),
    (["verify", "--sample", "-1"], "--sample must be at least 1")])
def test_results_commands_refuse_bad_arguments_in_one_line(tmp_path, capsys, argv, problem):
    (tmp_path / "f").write_text("a file\n")
    argv = [str(tmp_path / "f") if a == "FILE" else a for a in argv]
    assert main(["results", *argv]) == 2
    _one_error_line(capsys, problem)


@pytest.mark.parametrize("damage", ["arrays a string", "arrays.file a path", "nested deeply"])
def test_a_damaged_result_file_is_classified_not_a_traceback(tmp_path, damage):
    path = cache.write_file(tmp_path, "oned_alg1", {"k": 1}, "x", {"a": np.arange(3.0)})
    meta = json.loads(path.read_text())
    if damage == "arrays a string":
        meta["arrays"] = "file.npz"
    elif damage == "arrays.file a path":
        meta["arrays"]["file"] = "../elsewhere/" + meta["arrays"]["file"]
    text = json.dumps(meta)
    if damage == "nested deeply":
        text = text.replace('"data": ', '"data": ' + "[" * 100000, 1)
        text = text[:-1] + "]" * 100000 + "}"
    path.write_text(text)
    (entry,) = [e for e in cache.scan(tmp_path) if e.path == path]
    assert entry.status == "bad" and entry.why


# -- 12. Ctrl-C ---------------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["logs", "diagnose"])
def test_ctrl_c_is_one_line_and_status_130(sim, tmp_path, capsys, monkeypatch, command):
    """Interrupted in the middle of the work: one line, status 130, ``--out`` as it was."""
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    out = tmp_path / "d"
    if command == "logs":
        monkeypatch.setattr("drift.logs.adapter.convert", interrupted)
        argv = ["logs", "convert", str(sim[0])]
    else:
        monkeypatch.setattr("drift.lab.cli._run", interrupted)
        argv = ["diagnose", *map(str, sim[:2]), *QUICK]
    try:
        code = main([*argv, "--out", str(out)])
    except KeyboardInterrupt:           # not raised on: it would stop the whole test session
        pytest.fail("Ctrl-C came out of main() as a KeyboardInterrupt (a traceback)")
    assert code == 130
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"interrupted: python -m drift {command} stopped before "
                                        f"it finished"]
    assert not out.exists() and not list(tmp_path.glob(".d.*"))


# -- 13 and 15. messages that say what is wrong, before any computation ---------------------------

@pytest.mark.parametrize("piece", ["@-5:10", "@a:b", "@1e1:", "@0:inf", "@0: 10"])
def test_a_bad_piece_says_what_is_wrong_with_it(sim, tmp_path, capsys, piece):
    assert _diagnose(f"{sim[0]}{piece}", sim[1], *QUICK, "--out", tmp_path / "d") == 2
    line = _one_error_line(capsys, piece, "is not START:STOP")
    assert "does not exist" not in line


@pytest.mark.parametrize("argv, problem", [
    (["--boot", "0"], "--boot must be at least 1, got 0"),
    (["--boot", "-3"], "--boot must be at least 1, got -3"),
    (["--horizon", "0"], "--horizon must be at least 1, got 0"),
    (["--starts", "0"], "--starts must be at least 1"),
    (["--max-rounds", "0"], "--max-rounds must be at least 1"),
    (["--calibrate", "2"], "--calibrate needs at least 3"),
    (["--fit", ","], "--fit ',' names no parameter"),
    (["--fit", "mass,wheel_radius"], "--fit wheel_radius: the wheel radius is the logs'")])
def test_arguments_are_checked_before_any_computation(sim, tmp_path, capsys, monkeypatch, argv,
                                                      problem):
    def no_loading(*args, **kwargs):
        raise AssertionError("the logs were read before the arguments were checked")

    monkeypatch.setattr("drift.lab.logset.load_datasets", no_loading)
    assert _diagnose(*sim[:2], *QUICK, *argv, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, problem)


def test_a_piece_of_one_row_is_refused(sim, tmp_path, capsys, monkeypatch):
    """A piece that holds one row has no step to fit or score; beside other training logs it
    was taken as one without a note."""
    monkeypatch.setattr("drift.lab.cli._run", lambda *a, **k: None)
    assert _diagnose(f"{sim[0]}@0:0.01", *sim[1:], "--heldout", sim[2].name, *QUICK,
                     "--out", tmp_path / "d") == 2
    _one_error_line(capsys, "@0:0.01", "holds one row")


def test_a_file_name_that_is_not_utf8_is_named_before_the_work(sim, tmp_path, capsys):
    odd = tmp_path / os.fsdecode(b"log_\xff.csv")
    shutil.copyfile(sim[0], odd)
    assert _diagnose(odd, sim[1], *QUICK, "--out", tmp_path / "d") == 2
    _one_error_line(capsys, "is not valid UTF-8", "log_\\udcff.csv")


def test_a_full_disk_names_the_output(sim, tmp_path, capsys, monkeypatch):
    import errno

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("drift.lab.cli._run", full)
    out = tmp_path / "d"
    assert _diagnose(*sim[:2], *QUICK, "--out", out) == 2
    _one_error_line(capsys, out, "No space left on device")


# -- runs killed, and two runs into one --out at once --------------------------------------------

def test_a_killed_runs_work_directory_is_removed_by_the_next_run(sim, tmp_path, capsys, monkeypatch):
    """SIGKILL leaves ``.OUT.*.new`` (no clean-up runs); no later run removed it."""
    monkeypatch.setattr("drift.lab.cli._run", lambda *a, **k: None)
    left = tmp_path / ".d.killed.new"
    left.mkdir()
    (left / "report.md").write_text("half\n")
    assert _diagnose(*sim[:2], *QUICK, "--out", tmp_path / "d") == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_a_second_run_into_the_same_out_is_refused_while_the_first_writes(sim, tmp_path, capsys):
    """Two runs into one ``--out`` both printed "wrote" and the later silently won."""
    import fcntl

    busy = tmp_path / ".d.first.new"        # the first run's work directory, locked by it
    busy.mkdir()
    fd = os.open(busy, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        assert _diagnose(*sim[:2], *QUICK, "--out", tmp_path / "d") == 2
        _one_error_line(capsys, tmp_path / "d", "another run is writing this output directory")
    finally:
        os.close(fd)
    assert sorted(p.name for p in tmp_path.iterdir()) == [busy.name]


def test_sigterm_is_one_line_status_143_and_leaves_no_work_directory(sim, tmp_path):
    """SIGTERM left a hidden ``.OUT.*.new`` directory that no later run removed."""
    import signal
    import time

    out = tmp_path / "d"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"command": "drift diagnose", "files": {}}))
    code = ("import sys, time, drift.lab.cli as c; c._run = lambda *a, **k: time.sleep(120); "
            "from drift.__main__ import main; sys.exit(main(sys.argv[1:]))")
    run = subprocess.Popen([sys.executable, "-c", code, "diagnose", *map(str, sim[:2]), *QUICK,
                            "--out", str(out)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".d.*.new")) and time.monotonic() < deadline:
            assert run.poll() is None, run.stderr.read()
            time.sleep(0.05)
        assert list(tmp_path.glob(".d.*.new")), "the run did not reach its work in 60 s"
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=60)
    finally:
        run.kill()
    assert run.returncode == 143, err
    assert err.strip().splitlines() == ["terminated: python -m drift diagnose stopped before it "
                                        "finished"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json"]


# -- fuzz: diagnose's arguments, the store's files ------------------------------------------------

TOKENS = st.sampled_from([
    ["--boot", "0"], ["--boot", "5"], ["--boot", "-1"], ["--horizon", "0"], ["--horizon", "3"],
    ["--starts", "0"], ["--max-nfev", "1"], ["--stride", "-2"], ["--greedy"], ["--max-rounds", "0"],
    ["--effects", "latency"], ["--effects", "bogus"], ["--effects", ","], ["--effects", "motor_curve"],
    ["--effects", "refit:latency"], ["--effects", "refit:motor_curve"], ["--no-misset"],
    ["--fit", "mass"], ["--fit", "bogus"], ["--fit", ","], ["--fit", "wheel_radius"],
    ["--include-flagged", ""],
    ["--include-flagged", "bogus"], ["--model", "bare"], ["--model", "bogus"],
    ["--model", "MODEL"], ["--format", "bogus"], ["--format", "FORMAT"], ["--heldout", "LOG1"],
    ["--heldout", "nothing.csv"], ["--heldout", "LOG0@0:2"], ["LOG0@0:2"], ["LOG0@2:"],
    ["LOG0@2:1"], ["LOG0@x:"], ["LOG0"], ["--calibrate", "1"], ["--force"], ["--out", "OUT/in"]])
#: values that are wrong whatever else is given: the option's last one (argparse keeps it) ...
BAD_LAST = {"--boot": {"0", "-1"}, "--horizon": {"0"}, "--starts": {"0"}, "--stride": {"-2"},
            "--max-rounds": {"0"}, "--effects": {"bogus", ","},
            "--fit": {"bogus", ",", "wheel_radius"},
            "--include-flagged": {"bogus"}, "--model": {"bogus"}, "--format": {"bogus"},
            "--calibrate": {"1"}}
#: ... any ``--heldout`` of these, and any dataset after the first two (each is the first again)
BAD_HELDOUT = {"nothing.csv", "LOG0@0:2"}
#: values whose verdict depends on the model (an effect it has or not): not judged
MODEL_BOUND = {("--effects", "motor_curve"), ("--effects", "refit:latency"),
               ("--effects", "refit:motor_curve"), ("--model", "bare"), ("--model", "MODEL")}


def _verdict(tokens) -> str | None:
    """'bad' when the tokens hold an argument that is wrong whatever else is given, 'good' when
    every one is right in any combination, None when it depends (the model's effects)."""
    last = {t[0]: t[1] for t in tokens if len(t) == 2}
    if (any(last.get(k) in v for k, v in BAD_LAST.items())
            or any(t[0] == "--heldout" and t[1] in BAD_HELDOUT for t in tokens)
            or any(not t[0].startswith("--") for t in tokens)):
        return "bad"
    return None if any(tuple(t) in MODEL_BOUND for t in tokens) else "good"


@FAST
@given(tokens=st.lists(TOKENS, max_size=5))
def test_fuzz_diagnose_arguments_exit_2_in_one_line_or_reach_the_work(sim, tokens, monkeypatch):
    """Any combination of good and bad arguments: exit 2 with one line naming the problem
    before the work when one is wrong, else the run reaches its work (stubbed here: the fits
    are another test's); nothing of the user's touched either way."""
    reached = []
    monkeypatch.setattr("drift.lab.cli._run", lambda *a, **k: reached.append(a))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "OUT").mkdir()
        (tmp / "OUT" / "mine.txt").write_text("mine\n")
        model = save_model(tmp / "model.json", sigma_c().model)
        fmt = DART.to_json(tmp / "fmt.json")
        swap = {"LOG0": str(sim[0]), "LOG1": sim[1].name, "MODEL": str(model), "FORMAT": str(fmt),
                "OUT": str(tmp / "OUT")}
        argv = [str(sim[0]), str(sim[1])]
        for token in tokens:
            argv += [next((a.replace(k, v) for k, v in swap.items() if a.startswith(k)), a)
                     for a in token]
        before = [_sha(p) for p in (model, fmt, *sim)]
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(["diagnose", *argv, *(["--out", str(tmp / "d")]
                                                  if "--out" not in argv else [])])
            except SystemExit as exc:           # argparse: a value that is not a number
                code = exc.code
        assert (tmp / "OUT" / "mine.txt").read_text() == "mine\n"
        assert [_sha(p) for p in (model, fmt, *sim)] == before
        verdict = _verdict(tokens)
        if verdict == "bad" or (code == 2 and not reached and verdict is None):
            assert code == 2 and not reached, (code, err.getvalue())
            lines = err.getvalue().strip().splitlines()
            assert lines and lines[-1].startswith(("error: ", "python -m drift diagnose: error:")), \
                err.getvalue()
            assert "Traceback" not in err.getvalue()
        else:
            assert code == 0 and len(reached) == 1, (code, err.getvalue())


@FAST
@given(path=st.lists(st.sampled_from(["data", "a", 0, "params", "arrays", "file", "sha256",
                                      "name", "key", "schema", "numerics"]), min_size=1, max_size=3),
       value=st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.text(max_size=5),
                       st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3),
                                                                            st.integers(), max_size=2)))
def test_fuzz_result_store_files_are_classified_never_a_traceback(tmp_path, path, value):
    """Any one field of a stored result replaced: ``scan`` classifies the file (ok or bad, with
    why) and ``Study.get`` gives the stored value or quarantines and recomputes."""
    with tempfile.TemporaryDirectory(dir=tmp_path) as d:
        d = Path(d)
        study = cache.Study("fuzz", "1", encode=lambda v: {"a": np.asarray(v, float)},
                            decode=lambda t: [float(x) for x in t["a"]], store="cache")
        params = {"k": 1}
        json_path = cache.write_file(d, study.name, params, study.numerics, study.encode([1.0, 2.0]))
        meta = json.loads(json_path.read_text())
        node = meta
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node[path[-1]] = value
        json_path.write_text(json.dumps(meta))
        (entry,) = [e for e in cache.scan(d) if e.path == json_path]
        assert entry.status in ("ok", "bad") and (entry.status == "ok" or entry.why)
        recomputed = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", cache.ResultStoreWarning)
            os.environ["DRIFT_CACHE"] = str(d)
            try:
                got = study.get(params, lambda: recomputed.append(1) or [1.0, 2.0], store="cache")
            finally:
                del os.environ["DRIFT_CACHE"]
        if entry.status == "bad":           # quarantined, recomputed, stored whole again
            assert recomputed and got == [1.0, 2.0]
            assert list((d / "quarantine").glob(json_path.name + ".*"))
        assert study.decode(cache.read_file(json_path)["data"]) == got


# -- the bits do not depend on how the command was started ---------------------------------------

#: the thread counts of OpenMP and the BLAS libraries numpy may load
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

@pytest.mark.slow
def test_the_canary_check_without_the_makefiles_environment():
    """``drift results verify`` run as a user runs it (no OMP_NUM_THREADS=1 from the Makefile)
    gives the committed bits: drift sets its BLAS threads itself (about 30 s)."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS + ("DRIFT_THREADS",)}
    done = subprocess.run([sys.executable, "-m", "drift", "results", "verify", "--name", "oned_alg1"],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "1 of 1 the same" in done.stdout, done.stdout + done.stderr


def test_drift_computes_with_one_blas_thread_however_it_was_started():
    env = {**os.environ, **{k: "4" for k in THREAD_VARS}}
    code = f"import os, drift, numpy; print([os.environ[k] for k in {THREAD_VARS!r}])"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(["1"] * len(THREAD_VARS))


@pytest.mark.parametrize("rate", [50.0, 200.0])
def test_a_declared_rate_that_contradicts_the_stamps_is_blamed_on_the_declaration(real, rate):
    """It was reported as stamp jitter or a yaw-rate filter problem."""
    fmt = LogFormat.from_dict({**DART.to_dict(), "pose_rate_hz": rate})
    with pytest.raises(LogFormatError, match=rf"declares pose_rate_hz = {rate:g} Hz, but the time "
                                             r"stamps give 100\.\d Hz.*the declared rate is wrong"):
        convert_file(real[0], fmt)
