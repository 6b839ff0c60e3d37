"""drift.tools.sweep: grid runs of a notebook, resume, collection, the heatmap, the CLI.

The machinery is tested on tiny notebooks written here; when the 1-D notebook
exists, its real 2x2 smoke grid over B and x0 runs too.
"""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest

from drift.__main__ import main as drift_main
from drift.tools.notebooks import NOTEBOOKS_DIR, NotebookStructureError, load_smoke_parameters
from drift.tools.sweep import (SweepError, draw_heatmap, parse_value, run_sweep, validate_grid,
                               validate_summary)

TINY = '''\
# %% [markdown]
# # Table 0: a tiny sweep

# %% tags=["parameters"]
figures_dir = "../figures"
summary_path = None
log_path = "runs.log"
a = 1
b = 10
c = 0.5

# %%
import json
import pathlib
with open(log_path, "a") as log:
    log.write(f"{a} {b}\\n")
if a == 2 and b < 0:
    raise ValueError("a == 2 fails on purpose")
pathlib.Path(figures_dir).mkdir(parents=True, exist_ok=True)
pathlib.Path(figures_dir, "point.txt").write_text("x")

# %%
if not (a == 3 and b < 0):
    pathlib.Path(summary_path).write_text(json.dumps({"score": a * 10 + b + c, "even": b % 2 == 0}))
assert c > 0
'''


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.py"
    path.write_text(TINY)
    return path


def _runs(log_path):
    return log_path.read_text().splitlines() if log_path.exists() else []


def test_sweep_runs_every_point_collects_and_resumes(tiny, tmp_path):
    out, log_path = tmp_path / "out", tmp_path / "runs.log"
    base = {"c": 0.25, "log_path": str(log_path)}
    table = run_sweep(tiny, {"a": [1, 2], "b": [10, 21]}, base, out, jobs=2, metric="score")
    assert list(table[["a", "b"]].itertuples(index=False, name=None)) == [(1, 10), (1, 21), (2, 10), (2, 21)]
    assert table["score"].tolist() == [20.25, 31.25, 30.25, 41.25]
    assert table["even"].tolist() == [True, False, True, False]
    assert sorted(_runs(log_path)) == ["1 10", "1 21", "2 10", "2 21"]
    assert pd.read_csv(out / "sweep.csv")["score"].tolist() == table["score"].tolist()
    header = (out / "sweep.md").read_text().splitlines()[0]
    assert [c.strip() for c in header.strip("|").split("|")] == ["a", "b", "score", "even", "wall_s", "point"]
    assert (out / "sweep_score.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "sweep_score.pdf").read_bytes()[:4] == b"%PDF"
    for point in table["point"]:
        assert (out / "points" / point / "figures" / "point.txt").is_file()
        assert (out / "points" / point / "notebook.ipynb").is_file()

    # nothing to do the second time
    again = run_sweep(tiny, {"a": [1, 2], "b": [10, 21]}, base, out, jobs=2)
    assert len(_runs(log_path)) == 4
    pd.testing.assert_frame_equal(again, table)

    # a point without its result, and a wider grid: only those run
    (out / "points" / table["point"][1] / "result.json").unlink()
    wider = run_sweep(tiny, {"a": [1, 2], "b": [10, 21, 30]}, base, out, jobs=1)
    assert sorted(_runs(log_path)[4:]) == ["1 21", "1 30", "2 30"]
    assert len(wider) == 6 and wider["score"].tolist()[:3] == [20.25, 31.25, 40.25]

    # a changed base parameter is another point
    run_sweep(tiny, {"a": [1]}, {**base, "c": 1.0}, out)
    assert _runs(log_path)[-1] == "1 10"
    assert len(_runs(log_path)) == 8


def test_cli_resumes_and_prints_the_table(tiny, tmp_path, capsys, monkeypatch):
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")  # a relative --out: the notebook runs elsewhere
    out, log_path = tmp_path / "work" / "out", tmp_path / "runs.log"
    argv = ["sweep", str(tiny), "--grid", "a=1", "--grid", "b=10,21", "--set", f"log_path={log_path}",
            "--set", "c=0.25", "--out", "out", "--metric", "score"]
    assert drift_main(argv) == 0
    assert drift_main(argv) == 0
    assert len(_runs(log_path)) == 2
    printed = capsys.readouterr().out
    assert "31.25" in printed and "sweep.csv" in printed
    assert (out / "sweep_score.png").is_file()


def test_failed_points_are_reported_and_the_rest_kept(tiny, tmp_path):
    out, log_path = tmp_path / "out", tmp_path / "runs.log"
    with pytest.raises(SweepError, match="2 of 3 sweep points") as info:
        run_sweep(tiny, {"a": [1, 2, 3], "b": [-1]}, {"log_path": str(log_path)}, out)
    message = str(info.value)
    assert "a == 2 fails on purpose" in message
    assert "did not write its summary" in message
    assert len(list(out.glob("points/*/result.json"))) == 1
    assert not (out / "sweep.csv").exists()


def test_the_notebook_must_declare_the_sweep_parameters(tiny, tmp_path):
    with pytest.raises(NotebookStructureError, match=r"\['z'\]"):
        run_sweep(tiny, {"z": [1, 2]}, {}, tmp_path / "out")
    no_summary = tmp_path / "plain.py"
    no_summary.write_text(TINY.replace("summary_path = None\n", ""))
    with pytest.raises(NotebookStructureError, match="summary_path"):
        run_sweep(no_summary, {"a": [1]}, {}, tmp_path / "out")


@pytest.mark.parametrize("grid, problem", [
    ({}, "grid is empty"),
    ({"a": []}, "non-empty list"),
    ({"a": "12"}, "non-empty list"),
    ({"a": [1, 1]}, "repeats a value"),
    ({"a": [1, [2]]}, "value 1"),
    ({"a": [math.nan]}, "finite"),
    ({"figures_dir": ["x"]}, "cannot be swept"),
])
def test_bad_grids_are_refused(grid, problem):
    with pytest.raises(ValueError, match=problem):
        validate_grid(grid)


def test_base_parameters_may_not_repeat_the_grid(tiny, tmp_path):
    with pytest.raises(ValueError, match=r"\['a'\]"):
        run_sweep(tiny, {"a": [1]}, {"a": 2}, tmp_path / "out")


@pytest.mark.parametrize("summary, problem", [
    ([1.0], "JSON object"),
    ({}, "JSON object"),
    ({"J": math.nan}, "'J'.*finite"),
    ({"J": [1.0]}, "'J'.*number"),
])
def test_bad_summaries_are_refused(summary, problem):
    with pytest.raises(ValueError, match=problem):
        validate_summary(summary, "summary of x")


def test_heatmap_averages_over_further_axes(tmp_path):
    grid = {"B": [100, 400], "x0": [0.01, 0.02], "seed": [0, 1]}
    rows = [{"B": B, "x0": x0, "seed": s, "J": B + 1000 * x0 + s}
            for B in grid["B"] for x0 in grid["x0"] for s in grid["seed"]]
    paths = draw_heatmap(pd.DataFrame(rows), grid, "J", tmp_path)
    assert [p.name for p in paths] == ["sweep_J.png", "sweep_J.pdf"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert b"CreationDate" not in paths[1].read_bytes()      # the same table draws the same bytes
    one_axis = pd.DataFrame({"B": [1, 2], "J": [0.5, 0.7], "name": ["p", "q"]})
    assert draw_heatmap(one_axis, {"B": [1, 2]}, "J", tmp_path / "one")[0].is_file()
    with pytest.raises(ValueError, match="not numeric"):
        draw_heatmap(one_axis, {"B": [1, 2]}, "name", tmp_path)
    with pytest.raises(ValueError, match="'K' is not a column"):
        draw_heatmap(one_axis, {"B": [1, 2]}, "K", tmp_path)


def test_command_line_values():
    assert parse_value("3") == 3 and isinstance(parse_value("3"), int)
    assert parse_value("0.02") == 0.02
    assert parse_value("true") is True
    assert parse_value("moment_matching") == "moment_matching"
    assert parse_value("[1, 2]") == "[1, 2]"
    assert parse_value("False") is False and parse_value("True") is True and parse_value("None") is None


ONED = NOTEBOOKS_DIR / "fig04_oned.py"


@pytest.mark.skipif(not ONED.is_file(), reason="notebooks/fig04_oned.py does not exist yet")
def test_oned_notebook_smoke_grid(tmp_path):
    """The real 2x2 grid of `make sweep` (B, x0) with the notebook's smoke parameters."""
    grid = {"B": [100, 400], "x0": [0.02, 0.05]}
    base = {k: v for k, v in load_smoke_parameters().get(ONED.stem, {}).items() if k not in grid}
    table = run_sweep(ONED, grid, base, tmp_path / "sweep", jobs=2)
    assert len(table) == 4
    metrics = [c for c in table.columns if c not in (*grid, "wall_s", "point") and table[c].dtype.kind in "biuf"]
    assert metrics, f"the 1-D notebook's summary has no numeric result: {list(table.columns)}"
    for column in metrics:
        assert table[column].notna().all()
    assert draw_heatmap(table, grid, metrics[0], tmp_path / "sweep")[0].is_file()
    assert json.loads((tmp_path / "sweep" / "points" / table["point"][0] / "result.json").read_text())[
        "parameters"]["B"] == 100
