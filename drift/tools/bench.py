"""Benchmark harness: ``python -m drift bench [--only NAME] [--repeats N] [--out FILE]``.

A benchmark case is a :class:`Case`: ``setup()`` builds the inputs once,
``run(state)`` is the timed work, ``teardown(state)`` (optional) cleans up.
:func:`time_case` runs it once to warm up, then ``repeats`` timed runs, then
one more run under ``tracemalloc`` for the peak of memory allocated by Python
and numpy during a run (started with drift's pool of reusable arrays emptied, so
that the peak counts every array a run needs).

The standard cases are registered in :data:`CASES` by name and by a
``"module:function"`` target that returns a :class:`Case`; they are imported
only when measured. The CLI measures each case in a fresh process, so that
its maximum resident set size (``getrusage``) belongs to that case alone (plus
the interpreter and imports), and prints a Markdown table.
"""

from __future__ import annotations

import importlib
import platform
import resource
import statistics
import sys
import time
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path

from drift.benchcase import Case
from drift.paths import NOTEBOOKS_DIR, atomic_write_text

FIGS67 = "Figs 6-7 full recomputation (45 learning runs)"
# (name shown in the table, "module:function" returning a Case)
CASES: list[tuple[str, str]] = [
    ("bench-car J+dJ/dp", "drift.mm.bench_problem:case_bench_car"),
    ("bench-car-small J+dJ/dp", "drift.mm.bench_problem:case_bench_car_small"),
    ("Σrw forward-transfer J+dJ/dp (240 Σc + 720 Σrw points, H=60)",
     "drift.tools.bench:case_forward_transfer"),
    ("exp of 1e6 float64, numpy (glibc)", "drift.tools.bench:case_exp_numpy"),
    ("exp of 1e6 float64, drift's vectorised kernel", "drift.tools.bench:case_exp_kernel"),
    ("GP training n=200 D=5 E=4", "drift.gp.regression:bench_case_training"),
    ("OCP drift on Σs (LGR 30x4)", "drift.tools.car_bench:bench_case_ocp_drift"),
    ("OCP turning on Σs (LGR 20x3)", "drift.tools.car_bench:bench_case_ocp_turn"),
    ("car PILCO update (GP n=300, 25 L-BFGS its, H=60)", "drift.tools.car_bench:bench_case_pilco_iteration"),
    ("1-D notebook (full parameters)", "drift.tools.bench:case_oned_notebook"),
    (FIGS67, "drift.tools.car_bench:bench_case_figs67"),
]
#: Cases measured only when named with ``--only`` (they take an hour or more).
OPT_IN = {FIGS67}

MIN_REPEATS = 5


@dataclass(frozen=True)
class Timing:
    """Wall times of ``repeats`` runs of one case [s] and its memory [bytes].

    ``traced_peak_bytes``: tracemalloc peak during one run (Python and numpy
    allocations of this process). ``max_rss_bytes``: the largest maximum
    resident set size of this process and of its waited-for child processes
    (a notebook's kernel is one) since the process started.
    """

    name: str
    repeats: int
    median_s: float
    min_s: float
    max_s: float
    iqr_s: float
    traced_peak_bytes: int
    max_rss_bytes: int


class CaseUnavailable(Exception):
    """A registered case cannot be built yet (its module, function or input is missing)."""


def max_rss_bytes() -> int:
    """Max resident set size of this process and of its largest finished child, in bytes."""
    scale = 1 if sys.platform == "darwin" else 1024  # ru_maxrss is bytes on macOS, KiB on Linux
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) * scale


def time_case(case: Case, repeats: int = MIN_REPEATS) -> Timing:
    """Time ``case``: one warm-up run, ``repeats`` timed runs (``perf_counter``), one traced run.

    Returns median, min, max and interquartile range of the timed runs, the
    tracemalloc peak of the traced run and :func:`max_rss_bytes` after it.
    """
    if repeats < MIN_REPEATS and repeats != 1:
        raise ValueError(f"repeats must be >= {MIN_REPEATS} for a median and quartiles (or 1: one "
                         f"run, no warm-up, as a single case), got {repeats}")
    state = case.setup()
    if case.single or repeats == 1:
        try:
            start = time.perf_counter()
            case.run(state)
            t = time.perf_counter() - start
        finally:
            if case.teardown is not None:
                case.teardown(state)
        return Timing(case.name, 1, t, t, t, 0.0, 0, max_rss_bytes())
    try:
        case.run(state)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            case.run(state)
            times.append(time.perf_counter() - start)
        tracemalloc.start()
        try:
            case.run(state)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    finally:
        if case.teardown is not None:
            case.teardown(state)
    q1, _, q3 = statistics.quantiles(times, n=4, method="inclusive")
    return Timing(case.name, repeats, statistics.median(times), min(times), max(times), q3 - q1,
                  peak, max_rss_bytes())


def load_case(target: str) -> Case:
    """Build the case that ``target`` (``"module:function"``) names.

    Raises :class:`CaseUnavailable` with the import error's message when the
    module or the function does not exist, or when the function itself says
    that the case cannot be built.
    """
    module_name, sep, function_name = target.partition(":")
    if not sep:
        raise ValueError(f"case target must be 'module:function', got {target!r}")
    # The one tolerant import of drift: the registry names cases of modules
    # that are written separately and may not exist yet; the benchmark table
    # must still show every other case, and say which is missing and why.
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        module = _former_module(module_name)
        if module is None:
            raise CaseUnavailable(f"{type(exc).__name__}: {exc}") from exc
    function = getattr(module, function_name, None)
    if function is None and module_name in ("drift.tools.bench", "drift.bench"):
        # a baseline tree older than a case of this harness: the harness's own definition, which
        # measures the baseline's library (see compare)
        function = globals().get(function_name)
    if function is None:
        raise CaseUnavailable(f"{module_name} has no function {function_name}")
    case = function()
    if not isinstance(case, Case):
        # a Case of another copy of this harness (a baseline tree's): the same fields
        if not all(hasattr(case, f) for f in ("name", "setup", "run")):
            raise TypeError(f"{target} returned {type(case).__name__}, not a drift.tools.bench.Case")
        case = Case(case.name, case.setup, case.run, getattr(case, "teardown", None),
                    getattr(case, "single", False))
    return case


def _former_module(module_name: str):
    """A baseline tree older than ``drift/tools/`` (see :func:`compare`) has the runner modules at
    the top level of drift: ``drift.tools.X`` is its ``drift.X``. None when that is missing too."""
    if not module_name.startswith("drift.tools."):
        return None
    try:
        return importlib.import_module("drift." + module_name.removeprefix("drift.tools."))
    except ImportError:
        return None


def _measure(name: str, target: str, repeats: int) -> Timing | str:
    """Measure one registered case; a string is the reason it is not available."""
    try:
        case = load_case(target)
    except CaseUnavailable as exc:
        return str(exc)
    timing = time_case(case, repeats)
    # The table shows the registered name, whatever the case calls itself.
    return Timing(name, *[getattr(timing, f) for f in Timing.__dataclass_fields__ if f != "name"])


def case_oned_notebook() -> Case:
    """The 1-D notebook ``notebooks/fig04_oned.py`` executed with its full (default) parameters.

    Each run includes starting the kernel and computes everything (an empty result cache);
    figures go to a temporary directory. Seven runs of a few minutes each: select it with
    ``--only`` when wanted.
    """
    import shutil
    import tempfile

    from drift.tools.notebooks import FIGURES_PARAMETER, run_notebook

    path = NOTEBOOKS_DIR / "fig04_oned.py"
    if not path.is_file():
        raise CaseUnavailable(f"notebook {path.relative_to(NOTEBOOKS_DIR.parent)} does not exist")

    import os
    import uuid

    def setup() -> Path:
        return Path(tempfile.mkdtemp(prefix="drift-bench-"))

    def run(tmp: Path) -> Path:
        # a fresh result cache for every run, so each run computes Algorithm 1 from scratch
        os.environ["DRIFT_CACHE"] = str(tmp / f"cache-{uuid.uuid4().hex}")
        try:
            return run_notebook(path, {FIGURES_PARAMETER: str(tmp / "figures")},
                                tmp / path.with_suffix(".ipynb").name)
        finally:
            os.environ.pop("DRIFT_CACHE", None)

    return Case("1-D notebook (full parameters)", setup, run, teardown=shutil.rmtree)


def machine_line() -> str:
    """One line naming the machine and the versions that matter for the timings."""
    import os

    import numpy

    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, "
            f"Python {platform.python_version()}, numpy {numpy.__version__}")


def markdown_table(results: list[tuple[str, Timing | str]]) -> str:
    """The benchmark table in Markdown: one row per case, times in s, memory in MiB."""
    from tabulate import tabulate

    mib = 2.0 ** 20
    rows = []
    for name, result in results:
        if isinstance(result, Timing):
            rows.append([name, f"{result.median_s:.4g}", f"{result.min_s:.4g}", f"{result.max_s:.4g}",
                         f"{result.iqr_s:.2g}", result.repeats, f"{result.traced_peak_bytes / mib:.1f}",
                         f"{result.max_rss_bytes / mib:.0f}", "ok"])
        else:
            rows.append([name, "", "", "", "", "", "", "", f"not available: {result}"])
    headers = ["case", "median [s]", "min [s]", "max [s]", "IQR [s]", "runs",
               "traced peak [MiB]", "max RSS [MiB]", "status"]
    return tabulate(rows, headers=headers, tablefmt="github", disable_numparse=True)


def add_arguments(parser) -> None:
    parser.add_argument("--only", action="append", metavar="NAME",
                        help="measure only this case (its full name); may be repeated")
    parser.add_argument("--repeats", type=int, default=MIN_REPEATS, metavar="N",
                        help=f"timed runs per case (at least {MIN_REPEATS})")
    parser.add_argument("--out", help="also write the table to this Markdown file")
    parser.add_argument("--strict", action="store_true", help="exit 1 if a case is not available")
    parser.add_argument("--baseline", metavar="REV",
                        help="measure the git revision REV and this checkout alternately")
    parser.add_argument("--rounds", type=int, default=3, metavar="N",
                        help="with --baseline: alternations of old and new (default 3); with "
                             "--repeats 1 each round times one run (the notebook case)")


def _measure_tree(tree: str | None, name: str, target: str, repeats: int) -> Timing | str:
    """:func:`_measure` in a fresh Python process whose ``drift`` is the package in ``tree`` (a
    checkout's root; None: this one), with this file as the harness. The notebook case's
    kernels inherit ``PYTHONPATH``, so they run ``tree``'s code too."""
    import json
    import os
    import subprocess

    # a baseline tree older than drift/benchcase.py gets this tree's (the harness imports it)
    code = ("import importlib.util, json, sys\n"
            "try:\n"
            "    import drift.benchcase\n"
            "except ImportError:\n"
            "    s = importlib.util.spec_from_file_location('drift.benchcase', sys.argv[5])\n"
            "    sys.modules[s.name] = importlib.util.module_from_spec(s)\n"
            "    s.loader.exec_module(sys.modules[s.name])\n"
            "spec = importlib.util.spec_from_file_location('_drift_bench_harness', sys.argv[1])\n"
            "h = importlib.util.module_from_spec(spec)\n"
            "sys.modules[spec.name] = h; spec.loader.exec_module(h)\n"
            "import drift\n"
            "r = h._measure(sys.argv[2], sys.argv[3], int(sys.argv[4]))\n"
            "print(drift.__file__)\n"
            "print(json.dumps(r if isinstance(r, str) else h.asdict(r)))\n")
    from drift.paths import SHARED_ENV, shared_dir

    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in [env.get("PYTHONPATH")] if p])
        env.setdefault(SHARED_ENV, str(shared_dir()))   # the worktree has no ../shared beside it
    # run in the tree's root: "python -c" puts the working directory first on sys.path
    root = Path(tree) if tree is not None else Path(__file__).resolve().parents[2]
    benchcase = Path(__file__).resolve().parents[1] / "benchcase.py"
    out = subprocess.run([sys.executable, "-c", code, __file__, name, target, str(repeats),
                          str(benchcase)],
                         env=env, capture_output=True, text=True, cwd=root)
    if out.returncode != 0:
        return f"failed: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}"
    lines = out.stdout.strip().splitlines()
    if not Path(lines[-2]).resolve().is_relative_to(root.resolve()):
        raise RuntimeError(f"the measured process imported drift from {lines[-2]}, not from {root}")
    r = json.loads(lines[-1])
    return r if isinstance(r, str) else Timing(**r)


def compare(baseline: str, names: list[str], rounds: int, repeats: int) -> str:
    """Old and new code measured alternately, ``rounds`` times each, in the same hour: the
    baseline is the git revision ``baseline`` (a temporary worktree), the new one this checkout.
    Each measurement is a fresh process (:func:`_measure_tree`); the table gives the median over
    rounds of each round's median, and new / old."""
    import subprocess
    import tempfile
    from statistics import median

    root = Path(__file__).resolve().parents[2]
    tmp = Path(tempfile.mkdtemp(prefix="drift-baseline-"))
    subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(tmp / "tree"),
                    baseline], check=True, capture_output=True)
    try:
        times: dict[tuple[str, str], list[float]] = {}
        notes: dict[tuple[str, str], str] = {}
        targets = dict(CASES)
        for _ in range(rounds):
            for name in names:
                for label, tree in (("old", tmp / "tree"), ("new", None)):
                    r = _measure_tree(None if tree is None else str(tree), name, targets[name],
                                      repeats)
                    if isinstance(r, Timing):
                        times.setdefault((name, label), []).append(r.median_s)
                    else:
                        notes[(name, label)] = r
    finally:
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force",
                        str(tmp / "tree")], capture_output=True)
    from tabulate import tabulate

    rows = []
    for name in names:
        old, new = times.get((name, "old")), times.get((name, "new"))
        cell = lambda ts, label: (f"{median(ts):.4g}" if ts else notes.get((name, label), ""))
        ratio = f"{median(new) / median(old):.2f}" if old and new else ""
        rows.append([name, cell(old, "old"), cell(new, "new"), ratio,
                     len(old or []), len(new or [])])
    per_round = ("one run (no warm-up)" if repeats == 1
                 else f"the median of {repeats} runs after a warm-up run")
    head = (f"Machine: {machine_line()}. Old: {baseline}; new: this checkout. Each cell: the median "
            f"over rounds (alternating old, new) of a round's {per_round} [s].")
    return head + "\n\n" + tabulate(rows, headers=["case", "old [s]", "new [s]", "new / old",
                                                   "old rounds", "new rounds"],
                                     tablefmt="github", disable_numparse=True) + "\n"


def main(args) -> int:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if args.repeats == 1 and not getattr(args, "baseline", None):
        raise SystemExit("--repeats 1 is for --baseline (the median is then over rounds)")
    names = [name for name, _ in CASES]
    unknown = [n for n in args.only or [] if n not in names]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; cases: {names}")
    selected = [(n, t) for n, t in CASES if (n in args.only if args.only else n not in OPT_IN)]
    if getattr(args, "baseline", None):
        text = compare(args.baseline, [n for n, _ in selected], getattr(args, "rounds", 3),
                       args.repeats)
        print(text, end="")
        if args.out:
            atomic_write_text(args.out, text)
        return 0
    results = []
    for name, target in selected:
        # a fresh process per case: its max RSS is this case's alone
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            results.append((name, pool.submit(_measure, name, target, args.repeats).result()))
    text = (f"Machine: {machine_line()}. Times: wall clock of one run after a warm-up run; "
            f"max RSS: of the measuring process or its child (kernel).\n\n{markdown_table(results)}\n")
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)
    missing = [n for n, r in results if not isinstance(r, Timing)]
    return 1 if args.strict and missing else 0


def case_forward_transfer() -> Case:
    """J + dJ/dp on Σrw with forward transfer, the size of line 6 of a 1-D Algorithm 1 run: the
    simulator GP on 240 Σc transitions as the prior mean of a GP on 720 Σrw transitions, a random
    linear policy, H = 60 (the 1-D configuration's horizon)."""
    import numpy as np

    from drift.domains import oned
    from drift.pilco import learn_model, moment_dynamics
    from drift.mm.propagate import value_and_grad

    H = 60

    def setup():
        rng = np.random.default_rng(0)
        sim, real = oned.sim_world(), oned.real_world()
        episodes = lambda world, k: [world.rollout(oned.random_actions(rng), H, rng)
                                     for _ in range(k)]
        sim_model = learn_model(episodes(sim, 240 // H), rng, restarts=1)
        rw_model = learn_model(episodes(real, 720 // H), rng, prior_mean=sim_model, restarts=1)
        dynamics = moment_dynamics(rw_model)
        if dynamics.X_sim.shape[0] != 240 or dynamics.X_rw.shape[0] != 720:
            raise RuntimeError("the forward-transfer benchmark expects 240 + 720 training points")
        return real, oned.random_linear_policy(rng), dynamics

    def run(state):
        real, policy, dynamics = state
        return value_and_grad(policy, real.m0, real.S0, real.plant, dynamics, real.cost, H)[:2]

    return Case(name="Σrw forward-transfer J+dJ/dp (240 Σc + 720 Σrw points, H=60)", setup=setup,
                run=run)


def _exp_case(name: str, fn) -> Case:
    import numpy as np

    def setup():
        return np.random.default_rng(0).uniform(-30.0, 0.0, 1_000_000)

    return Case(name=name, setup=setup, run=fn)


def case_exp_numpy() -> Case:
    """numpy's float64 exp over 1e6 entries (the floor the moment matching had: glibc's scalar
    exp where numpy has no SIMD exp for float64)."""
    import numpy as np

    return _exp_case("exp numpy", np.exp)


def case_exp_kernel() -> Case:
    """drift's vectorised float64 exp (drift.mm.kernels) over the same 1e6 entries."""
    from drift.mm.kernels import vexp

    return _exp_case("exp kernel", vexp)
