"""Execute the paper notebooks: ``python -m drift notebooks [--smoke] [--only NAME] [--jobs N]``.

The notebooks are jupytext percent-format ``.py`` files in ``notebooks/`` (the
source; paired ``.ipynb`` files are generated, never committed). Each one
follows one convention, checked here before anything runs:

1. the first cell is markdown (it states the figure or table it reproduces
   and the paper's claim);
2. exactly one code cell is tagged ``parameters`` (``# %% tags=["parameters"]``)
   and it assigns ``figures_dir`` (default ``"../figures"``, relative to
   ``notebooks/``, where the figures go);
3. only parameters assigned in that cell can be passed in.

Execution goes through papermill with the ``python3`` kernel, in the
notebook's own directory; the executed notebook (with outputs) is written to
``out/notebooks/<stem>.ipynb``, or ``out/smoke/notebooks/`` for smoke runs,
whose figures go to ``out/smoke/figures/`` so the real ``figures/`` is only
written by full runs; smoke runs also keep their learning results in
``out/smoke/results/`` and ``out/smoke/cache/`` (unless ``DRIFT_RESULTS`` /
``DRIFT_CACHE`` say otherwise), never in the committed ``data/results/``.
Paths handed to a notebook are absolute and computed at run time; none is
stored. Smoke parameters (small and fast, for the test
suite) are in ``notebooks/smoke.json`` as ``{"notebook_stem": {name: value}}``.

With ``--jobs N > 1`` notebooks run in N worker processes with
``OMP_NUM_THREADS=1`` (and the BLAS equivalents), so N kernels share the cores
instead of each spawning one thread per core. A notebook that reads what another
one writes names it in its jupytext header (``drift: after: [fig08_alg1_car]``,
:func:`notebook_after`) and runs once that one has finished, when both are run.

Every file a notebook writes (through :func:`drift.paths.atomic_write_bytes`, which appends it to
the file ``$DRIFT_WRITTEN`` names, set here per notebook) is listed in the manifest
``figures/outputs.csv`` (:func:`update_outputs`: ``notebook, file``; a run replaces the rows of the
notebooks it ran), and a test fails on a committed file under ``figures/`` that no notebook
writes, so nothing stale stays there.

At the end the notebooks' claims (:mod:`drift.claims`, ``figures/claims/``) are merged into
``figures/claims.csv`` and checked against ``notebooks/known_differences.csv``, and the
reproduction report and the README's results block are written
(:func:`drift.tools.reproduction.finish`). The command exits non-zero when a notebook failed
or the claims disagree with the known differences, and its last lines are the claims summary
(the paper's claims first, then the model's checks and the lab's promises, each
``N claims: X reproduced, Y known differences (…)``) and its wall time.
"""

from __future__ import annotations

import ast
import csv
import io
import json
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from drift.paths import FIGURES_DIR, NOTEBOOKS_DIR, OUT_DIR, WRITTEN_ENV, atomic_write_text

KERNEL_NAME = "python3"
SMOKE_FILE = NOTEBOOKS_DIR / "smoke.json"
PARAMETERS_TAG = "parameters"
FIGURES_PARAMETER = "figures_dir"
SUMMARY_PARAMETER = "summary_path"  # used by drift.tools.sweep
# Paths that the runners compute and pass at run time; never stored.
RUNTIME_PARAMETERS = (FIGURES_PARAMETER, SUMMARY_PARAMETER)
T = TypeVar("T")

# Set in each worker process (and so inherited by its kernel) when several
# notebooks run at once; one BLAS/OpenMP thread per kernel.
SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "DRIFT_THREADS": "1",
}


class NotebookStructureError(ValueError):
    """A notebook breaks the notebook convention (see the module docstring)."""


class NotebookError(RuntimeError):
    """A notebook failed while executing; the message names the notebook and the cell."""


@dataclass(frozen=True)
class NotebookRun:
    """Outcome of one notebook execution: ``error`` is None when it succeeded."""

    name: str
    output_path: Path
    wall_s: float
    error: str | None = None
    written: tuple[str, ...] = ()      # the files it wrote (absolute paths, each once)

    @property
    def ok(self) -> bool:
        return self.error is None


def notebook_paths(directory: Path = NOTEBOOKS_DIR) -> list[Path]:
    """The notebook sources ``directory/*.py``, sorted by name (fig02 before fig04 ...)."""
    return sorted(p for p in Path(directory).glob("*.py") if p.is_file())


def read_notebook(path: str | os.PathLike[str]):
    """Read a percent-format ``.py`` notebook with ``jupytext.read`` and check its structure.

    Returns the ``nbformat.NotebookNode``. Raises ``FileNotFoundError`` for a
    missing file and :class:`NotebookStructureError` for a broken convention.
    """
    import jupytext

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"notebook not found: {path}")
    nb = jupytext.read(path, fmt="py:percent")
    check_structure(nb, path.name)
    return nb


def _parameter_cells(nb) -> list[int]:
    return [i for i, cell in enumerate(nb.cells)
            if PARAMETERS_TAG in cell.get("metadata", {}).get("tags", [])]


def check_structure(nb, name: str) -> None:
    """Raise :class:`NotebookStructureError` unless ``nb`` follows the convention.

    Checks: at least one cell; the first cell is markdown; exactly one cell
    is tagged ``parameters``, it is a code cell, and it assigns ``figures_dir``.
    """
    if not nb.cells:
        raise NotebookStructureError(f"notebook {name} has no cells")
    first = nb.cells[0]
    if first.cell_type != "markdown":
        raise NotebookStructureError(
            f"notebook {name}: the first cell must be markdown (what it reproduces and the "
            f"paper's claim), found a {first.cell_type} cell")
    tagged = _parameter_cells(nb)
    if len(tagged) != 1:
        raise NotebookStructureError(
            f"notebook {name}: expected exactly one cell tagged 'parameters', found {len(tagged)}"
            + (f" (cells {tagged})" if tagged else ""))
    cell = nb.cells[tagged[0]]
    if cell.cell_type != "code":
        raise NotebookStructureError(
            f"notebook {name}: the 'parameters' cell (cell {tagged[0]}) must be a code cell")
    if FIGURES_PARAMETER not in parameter_names(nb, name):
        raise NotebookStructureError(
            f"notebook {name}: the parameters cell must assign {FIGURES_PARAMETER} "
            f"(default \"../figures\")")


def parameter_names(nb, name: str = "notebook") -> tuple[str, ...]:
    """Names assigned at top level in the ``parameters`` cell, in order of appearance.

    IPython magics and shell lines (``%...``, ``!...``) are ignored.
    """
    tagged = _parameter_cells(nb)
    if len(tagged) != 1:
        raise NotebookStructureError(
            f"notebook {name}: expected exactly one cell tagged 'parameters', found {len(tagged)}")
    source = "\n".join(line for line in nb.cells[tagged[0]].source.splitlines()
                       if not line.lstrip().startswith(("%", "!")))
    try:
        tree = ast.parse(source)
    except SyntaxError as exc:
        raise NotebookStructureError(
            f"notebook {name}: the parameters cell is not valid Python ({exc.msg}, line {exc.lineno})"
        ) from exc
    names: list[str] = []
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        for target in targets:
            for sub in ast.walk(target):
                if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store) and sub.id not in names:
                    names.append(sub.id)
    return tuple(names)


def load_smoke_parameters(path: Path = SMOKE_FILE) -> dict[str, dict[str, Any]]:
    """Parse ``notebooks/smoke.json``: ``{"notebook_stem": {parameter: value}}``.

    A missing file means no notebook has smoke parameters. Raises ``ValueError``
    naming the file and the entry when the content has another shape, or when
    an entry sets a path that is computed at run time (``figures_dir``,
    ``summary_path``).
    """
    path = Path(path)
    if not path.exists():
        return {}
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path.name}: not valid JSON ({exc})") from exc
    if not isinstance(content, dict):
        raise ValueError(f"{path.name}: expected an object {{notebook_stem: {{parameter: value}}}}, "
                         f"found {type(content).__name__}")
    for stem, params in content.items():
        if not isinstance(params, dict):
            raise ValueError(f"{path.name}: entry {stem!r} must be an object of parameters, "
                             f"found {type(params).__name__}")
        stored = sorted(set(params) & set(RUNTIME_PARAMETERS))
        if stored:
            raise ValueError(f"{path.name}: entry {stem!r} sets {stored}; these paths are computed "
                             f"at run time and never stored")
    return content


def _first_line(source: str) -> str:
    return next((line for line in source.splitlines() if line.strip()), "")


def _execution_error(path: Path, nb, exc, output_path: Path) -> NotebookError:
    """A :class:`NotebookError` for papermill's ``PapermillExecutionError`` ``exc``."""
    from papermill.exceptions import strip_color

    # papermill's cell index counts the injected-parameters cell; find the
    # failing cell in the source notebook by its text instead.
    index = next((i for i, cell in enumerate(nb.cells) if cell.source == exc.source), exc.cell_index)
    trace = strip_color("\n".join(exc.traceback))
    return NotebookError(
        f"notebook {path.name} failed in cell {index} (cells counted from 0, markdown included; "
        f"its first line: {_first_line(exc.source)!r}): {exc.ename}: {exc.evalue}\n"
        f"executed notebook with outputs: {output_path}\n{trace}")


def run_notebook(path: str | os.PathLike[str], parameters: Mapping[str, Any],
                 output_path: str | os.PathLike[str], *, cwd: str | os.PathLike[str] | None = None
                 ) -> Path:
    """Execute the notebook ``path`` with ``parameters`` and write it with outputs to ``output_path``.

    The notebook is read with ``jupytext.read``, checked (:func:`check_structure`),
    and executed with ``papermill.execute_notebook(..., kernel_name="python3")``
    in ``cwd`` (default: the notebook's directory). ``pathlib.Path`` values are
    passed as strings. Returns ``output_path``.

    Raises :class:`NotebookStructureError` before execution for a broken
    convention or a parameter the parameters cell does not assign, and
    :class:`NotebookError` naming the notebook and the failing cell when a
    cell raises (or the kernel cannot run it).
    """
    import papermill
    from papermill.exceptions import PapermillExecutionError

    path = Path(path)
    output_path = Path(output_path)
    nb = read_notebook(path)
    declared = parameter_names(nb, path.name)
    unknown = [name for name in parameters if name not in declared]
    if unknown:
        raise NotebookStructureError(
            f"notebook {path.name}: parameters {unknown} are not assigned in its parameters cell "
            f"(it assigns {list(declared)})")
    values = {name: str(value) if isinstance(value, os.PathLike) else value
              for name, value in parameters.items()}
    nb.metadata["kernelspec"] = {"name": KERNEL_NAME, "display_name": "Python 3", "language": "python"}
    output_path.parent.mkdir(parents=True, exist_ok=True)
    for attempt in range(1 + KERNEL_START_RETRIES):
        try:
            papermill.execute_notebook(
                nb, str(output_path), parameters=values, kernel_name=KERNEL_NAME,
                language="python", cwd=str(cwd if cwd is not None else path.parent),
                progress_bar=False, log_output=False)
            return output_path
        except PapermillExecutionError as exc:
            raise _execution_error(path, nb, exc, output_path) from exc
        except Exception as exc:  # kernel start-up, I/O: still name the notebook
            if attempt < KERNEL_START_RETRIES and _kernel_did_not_start(exc):
                continue            # no cell ran: start a new kernel
            raise NotebookError(f"notebook {path.name} could not be executed: "
                                f"{type(exc).__name__}: {exc}") from exc
    return output_path


#: new kernels tried when one dies before answering (no cell has run then): two kernels started
#: at once may pick the same free TCP port (jupyter_client's port race, ZMQError "Address
#: already in use").
KERNEL_START_RETRIES = 2


def _kernel_did_not_start(exc: BaseException) -> bool:
    """Whether ``exc`` says the kernel died before replying to its first request."""
    text = f"{type(exc).__name__}: {exc}"
    return "Kernel died before replying to kernel_info" in text or "Address already in use" in text


def limit_threads() -> None:
    """Worker initializer: one BLAS/OpenMP thread, inherited by the kernels it starts."""
    os.environ.update(SINGLE_THREAD_ENV)


def map_unordered(function: Callable[..., T], tasks: Sequence[tuple], jobs: int) -> Iterator[T]:
    """Yield ``function(*task)`` for every task, each result as soon as it is ready.

    With ``jobs == 1`` (or a single task) the calls run here, in order, with the
    environment unchanged. Otherwise they run in ``min(jobs, len(tasks))``
    spawned processes whose environment has :data:`SINGLE_THREAD_ENV`, and the
    results come in the order they finish. ``function`` must be a module-level
    function and tasks and results picklable.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if jobs == 1 or len(tasks) <= 1:
        for task in tasks:
            yield function(*task)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), initializer=limit_threads,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        for future in as_completed([pool.submit(function, *task) for task in tasks]):
            yield future.result()


def _run_one(path: Path, parameters: dict[str, Any], output_path: Path) -> NotebookRun:
    start = time.perf_counter()
    log = Path(output_path).with_suffix(".written")
    log.parent.mkdir(parents=True, exist_ok=True)
    log.unlink(missing_ok=True)
    before = os.environ.get(WRITTEN_ENV)
    os.environ[WRITTEN_ENV] = str(log.resolve())   # inherited by the kernel: what it writes
    try:
        run_notebook(path, parameters, output_path)
        error = None
    except (NotebookError, NotebookStructureError) as exc:
        error = str(exc)
    finally:
        if before is None:
            os.environ.pop(WRITTEN_ENV, None)
        else:
            os.environ[WRITTEN_ENV] = before
    written = tuple(dict.fromkeys(log.read_text(encoding="utf-8").split())) if log.exists() else ()
    return NotebookRun(path.stem, output_path, time.perf_counter() - start, error, written)


OUTPUTS_FILE = "outputs.csv"
OUTPUTS_COLUMNS = ("notebook", "file")


def read_outputs(figures_dir: str | os.PathLike[str]) -> dict[str, tuple[str, ...]]:
    """``figures_dir/outputs.csv`` (the manifest) as ``{notebook: files}``, each file relative to
    ``figures_dir``; none when it does not exist."""
    path = Path(figures_dir) / OUTPUTS_FILE
    if not path.exists():
        return {}
    out: dict[str, list[str]] = {}
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if not rows or tuple(rows[0]) != OUTPUTS_COLUMNS:
        raise ValueError(f"{path}: expected the columns {list(OUTPUTS_COLUMNS)}")
    for notebook, file in rows[1:]:
        out.setdefault(notebook, []).append(file)
    return {k: tuple(v) for k, v in out.items()}


def update_outputs(figures_dir: str | os.PathLike[str], runs: Sequence[NotebookRun]) -> Path:
    """Rewrite the manifest ``figures_dir/outputs.csv``: for each successful run of ``runs``, the
    files under ``figures_dir`` it wrote replace that notebook's rows; the other notebooks' rows
    are kept (a run of ``--only NAME`` updates NAME's). Sorted by notebook, then file."""
    figures_dir = Path(figures_dir).resolve()
    outputs = dict(read_outputs(figures_dir))
    for run in runs:
        if not run.ok:
            continue
        files = []
        for w in run.written:
            p = Path(w)
            if p.is_relative_to(figures_dir) and p.is_file():
                files.append(p.relative_to(figures_dir).as_posix())
        outputs[run.name] = tuple(sorted(set(files)))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(OUTPUTS_COLUMNS)
    for notebook in sorted(outputs):
        for file in outputs[notebook]:
            writer.writerow((notebook, file))
    return atomic_write_text(figures_dir / OUTPUTS_FILE, buf.getvalue())


AFTER_KEY = ("drift", "after")


def notebook_after(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """The stems of the notebooks whose output ``path`` reads: its jupytext header's
    ``drift: after:`` list (none when absent)."""
    nb = read_notebook(path)
    after = nb.metadata.get(AFTER_KEY[0], {}).get(AFTER_KEY[1], [])
    if isinstance(after, str) or not all(isinstance(a, str) for a in after):
        raise NotebookStructureError(f"notebook {Path(path).name}: 'drift: after:' must be a list "
                                     f"of notebook names, got {after!r}")
    return tuple(Path(a).stem for a in after)


def waves(paths: Sequence[Path]) -> list[list[Path]]:
    """``paths`` in groups that run one after the other: each notebook in a later group than
    the notebooks (among ``paths``) that it runs :func:`notebook_after`; in each group in the
    given order. Raises :class:`NotebookStructureError` when notebooks wait on each other."""
    stems = {Path(p).stem for p in paths}
    need = {Path(p).stem: set(notebook_after(p)) & stems for p in paths}
    done: set[str] = set()
    left, out = [Path(p) for p in paths], []
    while left:
        ready = [p for p in left if need[p.stem] <= done]
        if not ready:
            raise NotebookStructureError(f"notebooks wait on each other ('drift: after:'): "
                                         f"{[p.stem for p in left]}")
        out.append(ready)
        done |= {p.stem for p in ready}
        left = [p for p in left if p not in ready]
    return out


def run_notebooks(paths: Sequence[Path], parameters: Mapping[str, Mapping[str, Any]],
                  output_dir: Path, jobs: int = 1):
    """Execute several notebooks; yield a :class:`NotebookRun` for each as it finishes.

    ``parameters`` maps a notebook stem to its parameters (a stem that is
    missing gets none). Executed notebooks go to ``output_dir/<stem>.ipynb``.
    With ``jobs > 1`` they run in that many processes, each with
    ``OMP_NUM_THREADS=1``; with ``jobs == 1`` they run one after another here,
    with the environment unchanged. A notebook whose header names others
    (:func:`notebook_after`) starts once they have finished (:func:`waves`).
    A failing notebook does not stop the others; its ``NotebookRun.error``
    holds the message.
    """
    for wave in waves(paths):
        tasks = [(p, dict(parameters.get(p.stem, {})), Path(output_dir) / f"{p.stem}.ipynb")
                 for p in wave]
        yield from map_unordered(_run_one, tasks, jobs)


def _select(paths: list[Path], only: list[str] | None) -> list[Path]:
    if not only:
        return paths
    by_stem = {p.stem: p for p in paths}
    wanted = [Path(name).stem for name in only]
    missing = [name for name in wanted if name not in by_stem]
    if missing:
        raise SystemExit(f"unknown notebook(s) {missing}; available: {sorted(by_stem)}")
    return [by_stem[name] for name in wanted]


def add_arguments(parser) -> None:
    parser.add_argument("--smoke", action="store_true",
                        help="use the small parameters of notebooks/smoke.json; figures go to "
                             "out/smoke/figures/, not figures/, and results to out/smoke/")
    parser.add_argument("--only", action="append", metavar="NAME",
                        help="run only this notebook (stem or file name); may be repeated")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="notebooks run at once, each in its own process (default 1)")


def main(args) -> int:
    from drift.tools import reproduction

    start = time.perf_counter()
    paths = _select(notebook_paths(), args.only)
    if not paths:
        print(f"no notebooks in {NOTEBOOKS_DIR.name}/")
        return 0
    if args.smoke:
        base = OUT_DIR / "smoke"
        figures_dir, output_dir = base / "figures", base / "notebooks"
        smoke = load_smoke_parameters()
        # the kernels inherit the environment: keep the smoke runs' small results out of the
        # committed store (data/results/) and the user's cache
        os.environ.setdefault("DRIFT_RESULTS", str(base / "results"))
        os.environ.setdefault("DRIFT_CACHE", str(base / "cache"))
    else:
        figures_dir, output_dir, smoke = FIGURES_DIR, OUT_DIR / "notebooks", {}
    figures_dir.mkdir(parents=True, exist_ok=True)
    parameters = {p.stem: {**smoke.get(p.stem, {}), FIGURES_PARAMETER: str(figures_dir.resolve())}
                  for p in paths}
    failed, runs = [], []
    for run in run_notebooks(paths, parameters, output_dir, jobs=args.jobs):
        runs.append(run)
        print(f"{'ok' if run.ok else 'FAIL':4} {run.name:<32} {run.wall_s:8.1f} s   {run.output_path}",
              flush=True)
        if not run.ok:
            failed.append(run)
    for run in failed:
        print(f"\n{run.error}")
    print(f"\n{len(paths) - len(failed)} of {len(paths)} notebooks succeeded")
    update_outputs(figures_dir, runs)
    claims = reproduction.finish(figures_dir, smoke=args.smoke, known_path=reproduction.KNOWN_FILE,
                                 readme=None if args.smoke else reproduction.README)
    print(f"wall time: {time.perf_counter() - start:.0f} s")
    return 1 if failed or claims else 0
