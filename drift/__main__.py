"""Command-line entry point: ``python -m drift COMMAND ...``.

Each command lives in its own module, imported only when it is used, so a
command's dependencies never slow down another.
"""

from __future__ import annotations

import importlib
import sys

# command name -> (module, one-line help). Each module defines
# ``add_arguments(parser)`` and ``main(args) -> int``.
COMMANDS = {
    "logs": ("drift.logs.cli", "convert raw vehicle logs into tidy datasets"),
    "data": ("drift.data.cli", "fetch and verify the registered real-car datasets"),
    "notebooks": ("drift.tools.notebooks", "execute the paper notebooks with papermill"),
    "sweep": ("drift.tools.sweep", "run a notebook over a parameter grid"),
    "bench": ("drift.tools.bench", "time the standard benchmark problems"),
    "effects": ("drift.vehicle.cli", "list the vehicle model's physical effects and their parameters"),
    "simulate": ("drift.lab.simulate_cli",
                 "simulate a car with chosen effects; write DART-format raw logs and the truth"),
    "diagnose": ("drift.lab.cli", "compare a model with logs and rank the physical effect that is missing"),
    "results": ("drift.tools.results_cli", "check, verify and re-make the stored results (data/results/)"),
}


def main(argv: list[str] | None = None) -> int:
    import argparse

    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m drift", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser.print_help()
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    name = argv[0]
    module = importlib.import_module(COMMANDS[name][0])
    cmd_parser = argparse.ArgumentParser(prog=f"python -m drift {name}",
                                         description=COMMANDS[name][1])
    module.add_arguments(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        # one line, not the traceback: outputs are written whole (atomically) or not at all
        print(f"interrupted: python -m drift {name} stopped before it finished", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
