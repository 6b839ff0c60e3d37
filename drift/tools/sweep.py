"""Run one notebook over a parameter grid: ``python -m drift sweep NOTEBOOK --grid B=100,400 ...``.

A sweep executes the notebook once per point of the cartesian product of the
grid, with papermill, and collects the scalar results each run writes. The
notebook must assign ``summary_path`` (and ``figures_dir``) in its parameters
cell; at the end it writes a JSON object of scalar results there, e.g.::

    if summary_path:
        pathlib.Path(summary_path).write_text(json.dumps({"rw_episodes": n_rw}))

Layout of ``out_dir``::

    points/<key>/notebook.ipynb     the executed notebook of one point
    points/<key>/figures/           its figures
    points/<key>/result.json        {"notebook", "parameters", "summary", "wall_s"}
    sweep.csv, sweep.md             one row per point: grid values, then the summary
    sweep_<metric>.png, .pdf        heatmap of one metric over the first two grid axes

``<key>`` is a hash of the notebook's source text and the point's full
parameters, so a point is keyed by what produced it. The sweep is resumable:
a point whose ``result.json`` exists is not run again; ``result.json`` is
written (atomically) only after the notebook succeeded, so an interrupted or
failed point is simply run the next time.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from drift.paths import atomic_write_bytes, atomic_write_text
from drift.tools.notebooks import (FIGURES_PARAMETER, RUNTIME_PARAMETERS, SUMMARY_PARAMETER,
                                   NotebookError, NotebookStructureError, load_smoke_parameters,
                                   map_unordered, parameter_names, read_notebook, run_notebook)

log = logging.getLogger(__name__)

RESULT_FILE = "result.json"
_SCALARS = (bool, int, float, str)


class SweepError(RuntimeError):
    """Some points of a sweep failed; the message lists each with its error."""


def _check_scalar(value: Any, where: str) -> None:
    if not isinstance(value, _SCALARS):
        raise ValueError(f"{where}: expected a number, bool or string, found {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, found {value}")


def validate_grid(grid: Mapping[str, Sequence[Any]]) -> dict[str, list[Any]]:
    """Return ``grid`` as ``{name: [values]}`` after checking it.

    Each axis needs a non-empty list of distinct scalar values; ``figures_dir``
    and ``summary_path`` are set per point and cannot be swept.
    """
    if not grid:
        raise ValueError("grid is empty: give at least one axis, e.g. {'B': [100, 400]}")
    checked: dict[str, list[Any]] = {}
    for name, values in grid.items():
        if name in RUNTIME_PARAMETERS:
            raise ValueError(f"grid axis {name!r} is set by the sweep for each point and cannot be swept")
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise ValueError(f"grid axis {name!r}: expected a non-empty list of values, found {values!r}")
        for i, value in enumerate(values):
            _check_scalar(value, f"grid axis {name!r}, value {i}")
        if len(set(values)) != len(values):
            raise ValueError(f"grid axis {name!r} repeats a value: {list(values)}")
        checked[name] = list(values)
    return checked


def validate_summary(summary: Any, where: str) -> dict[str, Any]:
    """Check that a notebook's summary is a JSON object of finite scalars; return it."""
    if not isinstance(summary, dict) or not summary:
        raise ValueError(f"{where}: the summary must be a non-empty JSON object of scalar results, "
                         f"found {summary!r}")
    for key, value in summary.items():
        _check_scalar(value, f"{where}, key {key!r}")
    return summary


def point_key(source: str, parameters: Mapping[str, Any]) -> str:
    """Hex key of one point: sha256 of the notebook source and its parameters (sorted JSON), 16 digits."""
    text = json.dumps({"source": source, "parameters": dict(parameters)}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _run_point(notebook: Path, parameters: dict[str, Any], point_dir: Path) -> tuple[Path, str | None]:
    """Execute one point; write ``result.json`` when it succeeds. Returns (point_dir, error or None)."""
    partial = point_dir / "summary.partial.json"
    partial.unlink(missing_ok=True)
    start = time.perf_counter()
    try:
        run_notebook(notebook, {**parameters, FIGURES_PARAMETER: str(point_dir / "figures"),
                                SUMMARY_PARAMETER: str(partial)},
                     point_dir / "notebook.ipynb")
        if not partial.exists():
            raise ValueError(f"notebook {notebook.name} did not write its summary to summary_path")
        try:
            summary = json.loads(partial.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"notebook {notebook.name} wrote a summary that is not JSON ({exc})") from exc
        validate_summary(summary, f"summary of notebook {notebook.name}")
    except (NotebookError, NotebookStructureError, ValueError) as exc:
        return point_dir, str(exc)
    result = {"notebook": notebook.name, "parameters": parameters, "summary": summary,
              "wall_s": time.perf_counter() - start}
    atomic_write_text(point_dir / RESULT_FILE, json.dumps(result, indent=1) + "\n")
    partial.unlink()
    return point_dir, None


def run_sweep(notebook: str | Path, grid: Mapping[str, Sequence[Any]],
              base_parameters: Mapping[str, Any] | None, out_dir: str | Path, jobs: int = 1, *,
              metric: str | None = None):
    """Execute ``notebook`` at every point of the cartesian product of ``grid``; return the table.

    Parameters of a point are ``base_parameters`` updated with the point's
    grid values (axes in the order of ``grid``, the last varying fastest),
    plus ``figures_dir`` and ``summary_path`` inside the point's directory.
    Points run in ``jobs`` processes with ``OMP_NUM_THREADS=1``
    (:func:`drift.tools.notebooks.map_unordered`); finished points are reused.

    Returns a ``pandas.DataFrame`` with one row per point, in grid order: the
    grid columns, the summary columns, ``wall_s``, ``point``. Writes it to
    ``out_dir/sweep.csv`` and ``sweep.md``; with ``metric``, also draws
    :func:`draw_heatmap`. Raises :class:`SweepError` listing the failed
    points after all the others have run (nothing is then collected).
    """
    import pandas as pd

    notebook = Path(notebook)
    out_dir = Path(out_dir).resolve()  # the notebook runs in its own directory
    grid = validate_grid(grid)
    base = dict(base_parameters or {})
    clash = sorted(set(base) & (set(grid) | set(RUNTIME_PARAMETERS)))
    if clash:
        raise ValueError(f"base parameters {clash} are also grid axes or set by the sweep")
    for name, value in base.items():
        if isinstance(value, Path):
            raise ValueError(f"base parameter {name!r}: pass a string, not a Path (it is part of the key)")
    nb = read_notebook(notebook)
    declared = parameter_names(nb, notebook.name)
    missing = [n for n in (*grid, *base, SUMMARY_PARAMETER) if n not in declared]
    if missing:
        raise NotebookStructureError(
            f"notebook {notebook.name}: sweep parameters {missing} are not assigned in its "
            f"parameters cell (it assigns {list(declared)})")
    source = notebook.read_text(encoding="utf-8")

    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    point_dirs = [out_dir / "points" / point_key(source, {**base, **p}) for p in points]
    pending = [(notebook, {**base, **p}, d) for p, d in zip(points, point_dirs)
               if not (d / RESULT_FILE).exists()]
    log.info("sweep %s: %d points, %d to run, %d already done", notebook.name, len(points),
             len(pending), len(points) - len(pending))
    failures = []
    for point_dir, error in map_unordered(_run_point, pending, jobs):
        log.info("%s point %s", "done" if error is None else "FAILED", point_dir.name)
        if error is not None:
            failures.append(f"point {point_dir.name}: {error}")
    if failures:
        raise SweepError(f"{len(failures)} of {len(pending)} sweep points of {notebook.name} failed "
                         f"(finished points are kept; run again to retry):\n" + "\n\n".join(failures))

    rows = []
    for point, point_dir in zip(points, point_dirs):
        result = json.loads((point_dir / RESULT_FILE).read_text(encoding="utf-8"))
        clash = sorted(set(result["summary"]) & set(point))
        if clash:
            raise ValueError(f"summary keys {clash} of {point_dir.name} repeat grid axis names")
        rows.append({**point, **result["summary"], "wall_s": result["wall_s"], "point": point_dir.name})
    table = pd.DataFrame(rows)
    atomic_write_text(out_dir / "sweep.csv", table.to_csv(index=False))
    atomic_write_text(out_dir / "sweep.md", table.to_markdown(index=False) + "\n")
    if metric is not None:
        draw_heatmap(table, grid, metric, out_dir)
    return table


def draw_heatmap(table, grid: Mapping[str, Sequence[Any]], metric: str, out_dir: str | Path, *,
                 label: str | None = None, title: str | None = None,
                 name: str | None = None) -> list[Path]:
    """Draw ``metric`` over the first two grid axes; write ``<name>.png`` and ``.pdf`` (default
    name ``sweep_<metric>``). ``label``: the colour bar's words for the metric (default its
    column name); ``title``: the figure's (default: the label, the averaged axes and the seeds
    of the table's ``seed`` column when it has one).

    Rows are the first axis, columns the second (a single column for a 1-D
    grid); further axes are averaged over, and the title says so. Returns the
    two paths.
    """
    from matplotlib.figure import Figure

    grid = validate_grid(grid)
    if metric not in table.columns:
        raise ValueError(f"metric {metric!r} is not a column of the sweep table; "
                         f"columns: {list(table.columns)}")
    values = table[metric]
    if values.dtype.kind not in "biuf":
        raise ValueError(f"metric {metric!r} is not numeric (dtype {values.dtype})")
    axes = list(grid)
    row_axis = axes[0]
    col_axis = axes[1] if len(axes) > 1 else None
    others = axes[2:]
    frame = table.assign(_col=table[col_axis] if col_axis else metric)
    mean = frame.pivot_table(index=row_axis, columns="_col", values=metric, aggfunc="mean")
    mean = mean.reindex(index=grid[row_axis], columns=grid[col_axis] if col_axis else [metric])

    fig = Figure(figsize=(1.6 + 1.1 * mean.shape[1], 1.2 + 0.6 * mean.shape[0]), layout="constrained")
    ax = fig.add_subplot()
    data = mean.to_numpy(dtype=float)
    image = ax.imshow(data, aspect="auto", cmap="viridis")
    ax.set_xticks(range(mean.shape[1]), [str(v) for v in mean.columns])
    ax.set_yticks(range(mean.shape[0]), [str(v) for v in mean.index])
    ax.set_xlabel(col_axis or "")
    ax.set_ylabel(row_axis)
    for (i, j), value in _enumerate2d(data):  # dark text on the light (high) end of viridis
        ax.text(j, i, f"{value:.3g}", ha="center", va="center", fontsize=8,
                color="k" if image.norm(value) > 0.6 else "w")
    label = label or metric
    fig.colorbar(image, ax=ax, label=label)
    if title is None:
        seeds = sorted(set(table["seed"])) if "seed" in table.columns else []
        title = (label + (f" (mean over {', '.join(others)})" if others else "")
                 + (f", seed {', '.join(str(v) for v in seeds)}" if seeds else ""))
    ax.set_title(title, fontsize=9)
    paths = []
    for fmt in ("png", "pdf"):
        buffer = io.BytesIO()
        # no creation date in the PDF, as drift.plotting.save_figure: the same table, the same bytes
        fig.savefig(buffer, format=fmt, dpi=150,
                    metadata={"CreationDate": None} if fmt == "pdf" else {})
        paths.append(atomic_write_bytes(Path(out_dir) / f"{name or 'sweep_' + metric}.{fmt}",
                                        buffer.getvalue()))
    return paths


def _enumerate2d(array):
    for i, row in enumerate(array):
        for j, value in enumerate(row):
            yield (i, j), value


def parse_value(text: str) -> Any:
    """A command-line value: JSON when it parses (``3``, ``0.02``, ``true``), Python's ``True``,
    ``False`` and ``None`` as themselves, else the string itself."""
    python_literals = {"True": True, "False": False, "None": None}
    if text.strip() in python_literals:
        return python_literals[text.strip()]
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return text
    return value if isinstance(value, _SCALARS) else text


def _parse_assignment(text: str, option: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise SystemExit(f"{option} expects NAME=VALUE, got {text!r}")
    return name.strip(), value


def add_arguments(parser) -> None:
    parser.add_argument("notebook", help="notebook source, e.g. notebooks/fig04_oned.py")
    parser.add_argument("--grid", action="append", required=True, metavar="NAME=V1,V2,...",
                        help="one grid axis; repeat for more (the first two are drawn)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a fixed parameter for every point; may be repeated")
    parser.add_argument("--smoke", action="store_true",
                        help="start from the notebook's parameters in notebooks/smoke.json")
    parser.add_argument("--out", required=True, help="output directory (resumes what is there)")
    parser.add_argument("--metric", help="summary value drawn as the heatmap")
    parser.add_argument("--jobs", type=int, default=1, metavar="N", help="points run at once")


def main(args) -> int:
    notebook = Path(args.notebook)
    grid = {}
    for text in args.grid:
        name, values = _parse_assignment(text, "--grid")
        grid[name] = [parse_value(v) for v in values.split(",")]
    base = dict(load_smoke_parameters().get(notebook.stem, {})) if args.smoke else {}
    for name in grid:
        base.pop(name, None)
    for text in args.set:
        name, value = _parse_assignment(text, "--set")
        base[name] = parse_value(value)
    if not log.handlers:  # progress lines on stderr
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    try:
        table = run_sweep(notebook, grid, base, args.out, args.jobs, metric=args.metric)
    except SweepError as exc:
        print(exc)
        return 1
    print(table.to_markdown(index=False))
    print(f"\nwrote {Path(args.out) / 'sweep.csv'} and sweep.md"
          + (f", sweep_{args.metric}.png/.pdf" if args.metric else ""))
    return 0
