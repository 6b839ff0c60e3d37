"""A benchmark case: what a library module that defines a benchmark problem returns.

The harness that times the cases, registers them and prints the table is
:mod:`drift.tools.bench`; the library defines its problems with :class:`Case` from here, so that
no library module imports a tool.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Case:
    """One benchmark: ``run(setup())`` is timed; ``teardown(state)`` runs once at the end.

    ``single``: a case too long to repeat (a full recomputation): one timed run, no warm-up and
    no traced run (its traced peak is reported as 0), whatever ``repeats`` says."""

    name: str
    setup: Callable[[], Any]
    run: Callable[[Any], Any]
    teardown: Callable[[Any], None] | None = None
    single: bool = False
