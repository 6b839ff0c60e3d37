"""``python -m drift simulate``: raw logs in the DART format from a simulated car, with the truth beside them.

Command::

    python -m drift simulate [--model NAME] [--effect NAME[:param=value,...]]...
                             [--noise LEVEL] [--seed S] [--duration SECONDS] [--logs N]
                             [--mix RECIPE] [--dt SECONDS] [--arena A,B]
                             [--calibration JSON] --out DIR [--force]

``--model``: ``sigma_s`` (default), ``sigma_c``, ``sigma_rw`` or ``bare`` (the
single-track model without effects). Each ``--effect`` switches an effect on
(or changes its parameters), e.g. ``--effect latency:delay=0.08
--effect servo_lag:tau=0.1,rate=8``. ``--noise``: sensor preset ``low`` or
``high``. ``--mix``: the excitation recipe (``standard``, ``aggressive``,
``gentle``, ``circles``). Each of the ``--logs`` logs is a closed-loop drive
of ``--duration`` s from rest (:func:`drift.lab.generate.drive_logs`),
written atomically as ``DIR/log_000.csv``... in the DART recorder's layout;
``DIR/truth.json`` holds the model, its effects and every parameter, the
noise preset, seed, recipe, each log's manoeuvres and SHA-256, and the drift
version. The logs are simulated, never real data; convert them with
``python -m drift logs convert DIR/log_*.csv --format dart --out TIDY``.

``DIR`` is written as one unit (:func:`drift.paths.fresh_output_directory`): a
fresh directory takes its place when every file is written, so it never holds
logs that its ``truth.json`` does not describe. ``DIR`` may be absent, empty or
a previous ``simulate`` output (its ``truth.json`` lists everything in it);
another non-empty directory (or a file) is refused unless ``--force``.

Bad input (an unknown model, effect, parameter or recipe, a value that is no
number or out of bounds, an ``--out`` that cannot be written) prints
``error: ...`` naming it and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

MODELS = ("sigma_s", "sigma_c", "sigma_rw", "bare")
#: the name a simulate output directory's manifest gives its command.
COMMAND = "drift simulate"


def parse_effect(text: str) -> tuple[str, dict[str, float]]:
    """``"NAME"`` or ``"NAME:param=value,..."`` -> (name, {param: value}); ``ValueError`` if malformed."""
    name, _, rest = text.partition(":")
    name = name.strip()
    if not name:
        raise ValueError(f"--effect {text!r}: no effect name (expected NAME[:param=value,...])")
    values: dict[str, float] = {}
    if rest.strip():
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise ValueError(f"--effect {text!r}: {item!r} is not param=value")
            try:
                number = float(value)
            except ValueError:
                raise ValueError(f"--effect {text!r}: value {value.strip()!r} of {key!r} is not a "
                                 f"number") from None
            if not math.isfinite(number):
                raise ValueError(f"--effect {text!r}: value of {key!r} is not finite")
            if key in values:
                raise ValueError(f"--effect {text!r}: parameter {key!r} given twice")
            values[key] = number
    return name, values


def build_world(model: str, effects: list[tuple[str, dict[str, float]]], calibration=None):
    """(world, nominal Model) for a model name with extra effects; errors name the culprit."""
    from drift.simcar.car import sigma_rw
    from drift.vehicle import Model, NoisyModel, sigma_c, sigma_s

    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; models are {list(MODELS)}")
    if calibration is not None and model != "sigma_rw":
        raise ValueError("--calibration applies to --model sigma_rw only")
    world = {"sigma_s": lambda: sigma_s(), "sigma_c": lambda: sigma_c(),
             "sigma_rw": lambda: sigma_rw(calibration), "bare": lambda: Model()}[model]()
    nominal = world.model if isinstance(world, NoisyModel) else world
    seen = set()
    for name, values in effects:
        if name in seen:
            raise ValueError(f"effect {name!r} given twice; put all its parameters in one --effect")
        seen.add(name)
        nominal = nominal.with_effect(name, **values)
    if isinstance(world, NoisyModel):
        return NoisyModel(nominal, world.process_noise, world.perturbation), nominal
    return nominal, nominal


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``python -m drift simulate``."""
    parser.add_argument("--model", default="sigma_s", help=f"world: {', '.join(MODELS)} (default sigma_s)")
    parser.add_argument("--effect", action="append", default=[], metavar="NAME[:param=value,...]",
                        help="switch an effect on (or set its parameters); repeatable")
    parser.add_argument("--noise", default="low", help="sensor noise preset: low or high (default low)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per log (default 20)")
    parser.add_argument("--logs", type=int, default=1, help="number of logs (default 1)")
    parser.add_argument("--mix", default="standard",
                        help="manoeuvre recipe: standard, aggressive, gentle, circles (default standard)")
    parser.add_argument("--dt", type=float, default=0.05, help="control interval in s (default 0.05)")
    parser.add_argument("--arena", default=None, metavar="A,B",
                        help="half-sizes (m) of the arena; leaving it ends a log early")
    parser.add_argument("--calibration", default=None, type=Path,
                        help="Σrw calibration JSON (with --model sigma_rw)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--force", action="store_true",
                        help="replace --out even when it is not a previous simulate output")


def _arena(text: str | None):
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--arena {text!r}: expected two numbers A,B (half-sizes in m)") from None
    if len(values) != 2:
        raise ValueError(f"--arena {text!r}: expected two numbers A,B (half-sizes in m)")
    return values


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Simulate and write; returns the truth record. Raises ``ValueError``/``KeyError`` on bad
    input, ``OSError`` (``FileExistsError``...) for an ``--out`` that cannot be written."""
    from drift.lab.excitation import get_recipe
    from drift.paths import fresh_output_directory
    from drift.simcar.sensors import get_sensor

    effects = [parse_effect(e) for e in args.effect]
    world, nominal = build_world(args.model, effects, args.calibration)
    sensor = get_sensor(args.noise)
    recipe = get_recipe(args.mix)
    if args.logs < 1:
        raise ValueError(f"--logs must be >= 1, got {args.logs}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    label = "Σrw" if args.model == "sigma_rw" else f"{args.model} model"
    out = Path(args.out)
    inputs = [] if args.calibration is None else [args.calibration]
    with fresh_output_directory(out, previous_output, COMMAND, force=getattr(args, "force", False),
                                inputs=inputs) as work:
        return _write(args, work, world, nominal, effects, sensor, recipe, label)


def previous_output(directory: Path) -> bool:
    """Whether ``directory`` holds a ``simulate`` run and nothing else: a ``truth.json`` of this
    command that lists every other file in it."""
    try:
        truth = json.loads((directory / "truth.json").read_text(encoding="utf-8"))
        listed = {e["file"] for e in truth["logs"]} | {"truth.json"}
        ours = str(truth["generated_by"]).startswith("python -m drift simulate")
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return ours and {p.name for p in directory.iterdir()} <= listed


def _write(args, out, world, nominal, effects, sensor, recipe, label) -> dict[str, Any]:
    """Simulate the logs and write them and ``truth.json`` into ``out``; returns the truth."""
    import hashlib

    import drift
    from drift.lab.generate import drive_logs
    from drift.logs.raw import write_raw_csv
    from drift.paths import atomic_write_text
    from drift.vehicle import NoisyModel

    logs = drive_logs(world, [recipe.name] * args.logs, seed=args.seed, noise=sensor,
                      duration_s=args.duration, dt=args.dt, label=label, arena=_arena(args.arena))
    entries = []
    for i, (raw, info, schedule) in enumerate(logs):
        path = write_raw_csv(raw, out / f"log_{i:03d}.csv")
        entry = {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                 "source": raw.source, "left_arena": info.left_arena,
                 "steps_done": info.steps_done, "t_exit_s": info.t_exit, "schedule": schedule}
        if isinstance(world, NoisyModel) and world.perturbation:
            entry["episode_parameters"] = info.model.parameters()
        entries.append(entry)
    truth = {
        "generated_by": f"python -m drift simulate (drift {drift.__version__})",
        "note": f"generated by {label} simulator: simulated data, not a real car",
        "model": args.model,
        "effects_given": {name: values for name, values in effects},
        "effects": list(nominal.effect_names),
        "parameters": nominal.parameters(),
        "process_noise": dict(world.process_noise) if isinstance(world, NoisyModel) else {},
        "perturbation": dict(world.perturbation) if isinstance(world, NoisyModel) else {},
        "calibration": None if args.calibration is None else str(args.calibration),
        "noise": sensor.as_dict(), "seed": args.seed, "recipe": recipe.as_dict(),
        "duration_s": args.duration, "dt": args.dt, "arena": _arena(args.arena),
        "format": "dart", "logs": entries,
    }
    atomic_write_text(out / "truth.json", json.dumps(truth, indent=2, ensure_ascii=False) + "\n")
    return truth


def main(args: argparse.Namespace) -> int:
    """Run the command; prints one line per log; 2 on bad input."""
    try:
        truth = run(args)
    except OSError as exc:
        from drift.paths import describe_os_error

        message = describe_os_error(exc) if exc.errno is not None else exc
        print(f"error: {message}", file=sys.stderr)
        return 2
    except (ValueError, KeyError, TypeError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {message}", file=sys.stderr)
        return 2
    for entry in truth["logs"]:
        note = f", left the arena at {entry['t_exit_s']:.2f} s" if entry["left_arena"] else ""
        print(f"{entry['file']}: {entry['steps_done']} control steps{note}")
    print(f"wrote {len(truth['logs'])} log(s) and truth.json to {args.out} "
          f"({truth['note']})")
    return 0
