"""Where one car learning run spends its time, end to end.

``python -m drift.tools.run_split [--seed N] [--updates N] [--out FILE]`` runs one car learning
run of the Fig 6 configuration (:class:`drift.studies.car_sim.CarStudyConfig`, computed, not
read from the result store) with wall-clock timers around its parts, and prints a Markdown table
(written to ``FILE`` too): the optimal-control prior, the dynamics GP fits, the policy
optimisation and, inside it, the J + dJ/dp roll-outs, the predictions of the updated policies,
the executions in Σc and, inside them, the RK4 stability check. The timers wrap whole calls (a
few hundred per run), so they cost nothing measurable; the run's numbers are those of
:func:`drift.studies.car_sim._learning_run`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import platform
import time
from collections import Counter, defaultdict
from dataclasses import replace

#: (label, module, attribute, parent label or None): the parts timed, in the table's order
PARTS = (
    ("optimal-control prior", "drift.studies.car_sim", "ocp_policy", None),
    ("dynamics GP fits", "drift.pilco", "learn_model", None),
    ("policy optimisation (L-BFGS)", "drift.pilco", "optimize_policy", None),
    ("J + dJ/dp roll-outs", "drift.mm.propagate", "value_and_grad", "policy optimisation (L-BFGS)"),
    ("Σc executions (training and evaluation)", "drift.domains.car", "CarWorld.rollout", None),
    ("RK4 stability check", "drift.vehicle.simulate", "check_inner_step",
     "Σc executions (training and evaluation)"),
)


@contextlib.contextmanager
def timers():
    """Wrap :data:`PARTS` with wall-clock timers; yields ``(seconds, calls)`` dicts by label
    (a J + dJ/dp roll-out outside the policy optimisation counts as a prediction)."""
    seconds, calls, active, undo = defaultdict(float), Counter(), [], []
    for label, module, attr, parent in PARTS:
        owner = importlib.import_module(module)
        name = attr
        if "." in attr:
            cls, name = attr.split(".")
            owner = getattr(owner, cls)
        real = getattr(owner, name)

        def wrapped(*a, _real=real, _label=label, _parent=parent, **k):
            inside = _parent is None or _parent in active
            key = _label if inside else "predictions of the updated policies"
            active.append(_label)
            t0 = time.perf_counter()
            try:
                return _real(*a, **k)
            finally:
                active.pop()
                seconds[key] += time.perf_counter() - t0
                calls[key] += 1

        setattr(owner, name, functools.wraps(real)(wrapped))
        undo.append((owner, name, real))
    # modules that imported value_and_grad by name call it through their own reference
    pilco = importlib.import_module("drift.pilco")
    undo.append((pilco, "value_and_grad", pilco.value_and_grad))
    pilco.value_and_grad = importlib.import_module("drift.mm.propagate").value_and_grad
    try:
        yield seconds, calls
    finally:
        for owner, name, real in reversed(undo):
            setattr(owner, name, real)


def split(seed: int = 0, updates: int | None = None, **sizes) -> tuple[float, dict, dict]:
    """Run one learning run under :func:`timers`: ``(total s, seconds, calls)``; ``sizes``
    replace fields of the study's configuration (the tests' small runs)."""
    from drift.studies import car_sim

    cfg = replace(car_sim.CarStudyConfig(), **sizes)
    if updates is not None:
        cfg = replace(cfg, n_iter=updates)
    with timers() as (seconds, calls):
        t0 = time.perf_counter()
        car_sim._learning_run(seed, cfg, "ocp")
        total = time.perf_counter() - t0
    return total, dict(seconds), dict(calls)


def table(total: float, seconds: dict, calls: dict, *, updates: int) -> str:
    import numpy as np

    labels = [p[0] for p in PARTS] + ["predictions of the updated policies"]
    parents = {p[0]: p[3] for p in PARTS}
    rows = ["| part | calls | seconds | share of the run |", "| --- | --- | --- | --- |"]
    top = 0.0
    for label in labels:
        if label not in seconds:
            continue
        s = seconds[label]
        if parents.get(label) is None:
            top += s
        name = f"  of which: {label}" if parents.get(label) else label
        rows.append(f"| {name} | {calls[label]} | {s:.1f} | {s / total:.0%} |")
    rows.append(f"| the rest (bookkeeping, the run's own code) | | {total - top:.1f} | "
                f"{(total - top) / total:.0%} |")
    rows.append(f"| **one learning run** | | **{total:.1f}** | 100% |")
    head = (f"Machine: {platform.system()} {platform.machine()}, Python "
            f"{platform.python_version()}, numpy {np.__version__}. One car learning run of the "
            f"Fig 6 configuration ({updates} updates), computed, wall clock of each part.")
    return head + "\n\n" + "\n".join(rows) + "\n"


def main(argv=None) -> int:
    from drift.studies import car_sim

    ap = argparse.ArgumentParser(prog="python -m drift.tools.run_split", description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates", type=int, default=None, help="PILCO updates (default: the study's)")
    ap.add_argument("--out", default=None, help="also write the table to this Markdown file")
    args = ap.parse_args(argv)
    updates = args.updates if args.updates is not None else car_sim.CarStudyConfig().n_iter
    if updates < 1:
        ap.error("--updates must be at least 1")
    text = table(*split(args.seed, updates), updates=updates)
    print(text)
    if args.out:
        from drift.paths import atomic_write_text

        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
