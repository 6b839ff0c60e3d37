"""A model the lab arrives at, as a JSON file another part of drift (or another tool) can load.

:func:`save_model` writes a :class:`~drift.vehicle.Model` (or a stochastic
:class:`~drift.vehicle.worlds.NoisyModel`) as::

    {"description": "...", "source": "...",
     "effects": ["motor_curve", ...],            # in the model's order
     "parameters": {"mass": 1.58, "friction_change.mu_scale": 0.58, ...},
     "process_noise": {"vx": 0.02, ...},         # NoisyModel only
     "perturbation": {"mass": 0.03, ...}}        # NoisyModel only

and :func:`load_model` reads it back (the same model: effects in the same order,
every parameter bit for bit, since JSON floats round-trip). The write is atomic;
a file with unknown keys, an unknown effect or parameter, or a value out of its
bounds is refused with a message naming the file and the entry.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path

from drift.paths import atomic_write_text
from drift.vehicle.model import Model
from drift.vehicle.worlds import NoisyModel

_KEYS = {"description", "source", "effects", "parameters", "process_noise", "perturbation"}


def model_dict(model: Model | NoisyModel, description: str = "", source: str = "") -> dict:
    """The JSON-ready mapping :func:`save_model` writes."""
    noisy = model if isinstance(model, NoisyModel) else None
    base = noisy.model if noisy is not None else model
    if not isinstance(base, Model):
        raise TypeError(f"model must be a drift Model or NoisyModel, got {type(model).__name__}")
    out = {"description": str(description), "source": str(source),
           "effects": list(base.effect_names),
           "parameters": {k: float(v) for k, v in base.parameters().items()}}
    if noisy is not None:
        out["process_noise"] = {k: float(v) for k, v in noisy.process_noise.items()}
        out["perturbation"] = {k: float(v) for k, v in noisy.perturbation.items()}
    return out


def save_model(path: str | os.PathLike[str], model: Model | NoisyModel, *, description: str = "",
               source: str = "") -> Path:
    """Write ``model`` to ``path`` as JSON (atomically); returns the path."""
    path = Path(path)
    atomic_write_text(path, json.dumps(model_dict(model, description, source), indent=1,
                                       ensure_ascii=False) + "\n")
    return path


def _numbers(where: str, name: str, values) -> dict[str, float]:
    if not isinstance(values, Mapping):
        raise ValueError(f"{where}: {name!r} must be an object of name -> number, got "
                         f"{type(values).__name__}")
    out = {}
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: {name}[{k!r}] must be a finite number, got {v!r}")
        out[str(k)] = float(v)
    return out


def _plain(where: str, exc: Exception) -> str:
    """``where: message`` of a refused entry, said once, with numbers as plain numbers."""
    text = exc.args[0] if exc.args else str(exc)
    text = re.sub(r"np\.(?:float|int)\d*\(([^()]*)\)", r"\1", str(text))
    return text if text.startswith(f"{where}:") else f"{where}: {text}"


def at_once(skeleton: Model, values: Mapping[str, float], effects=None) -> Model | None:
    """The model with ``skeleton``'s effects (or ``effects``: Effect objects in order) and the
    flat-named ``values`` (every parameter), built in one step so that only the final
    combination is checked; None when that is invalid too (the caller's error stands)."""
    from dataclasses import fields

    from drift.vehicle.model import EnabledEffect
    from drift.vehicle.params import VehicleParams

    objs = [e.effect for e in skeleton.effects] if effects is None else list(effects)
    base_names = {f.name for f in fields(VehicleParams)}
    base = {k: float(v) for k, v in values.items() if k in base_names}
    per: dict[str, dict[str, float]] = {}
    for k, v in values.items():
        if k not in base_names and "." in k:
            e, q = k.split(".", 1)
            per.setdefault(e, {})[q] = float(v)
    if set(per) - {e.name for e in objs} or len(base) + sum(map(len, per.values())) != len(values):
        return None
    try:
        model = Model(params=VehicleParams(**base),
                      effects=tuple(EnabledEffect(e, e.values(per.get(e.name, {}))) for e in objs))
    except (KeyError, ValueError, TypeError):
        return None
    return model if set(model.parameters()) == set(values) else None


def model_from_dict(data: Mapping, where: str = "model mapping") -> Model | NoisyModel:
    """The model of a :func:`model_dict` mapping: a :class:`NoisyModel` when it has
    ``process_noise`` or ``perturbation``, else a :class:`Model`.

    Refused (``ValueError``/``KeyError``/``TypeError``, the message starting with ``where``
    and naming the entry): unknown keys, an effect listed twice or unknown, a parameter
    missing (every parameter of the model must be given: a default would silently stand in
    for a value the file was meant to hold), unknown or out of its bounds, noise or
    perturbation entries that are unknown or not finite non-negative numbers.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must hold a JSON object (a model file's mapping), got "
                         f"{type(data).__name__}")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ValueError(f"{where} has unknown key(s) {unknown}; expected {sorted(_KEYS)}")
    for required in ("effects", "parameters"):
        if required not in data:
            raise ValueError(f"{where} lacks {required!r}")
    effects = data["effects"]
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise ValueError(f"{where}: 'effects' must be a list of effect names, got {effects!r}")
    repeated = sorted({e for e in effects if effects.count(e) > 1})
    if repeated:
        raise ValueError(f"{where}: effect(s) {repeated} listed more than once in 'effects'")
    model = Model()
    for name in effects:
        try:
            model = model.with_effect(name)
        except (KeyError, ValueError) as exc:
            raise type(exc)(_plain(where, exc)) from None
    values = _numbers(where, "parameters", data["parameters"])
    missing = [n for n in model.parameters() if n not in values]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise ValueError(f"{where}: 'parameters' lacks {len(missing)} of the model's "
                         f"{len(model.parameters())} parameters ({shown}); every parameter must be "
                         f"given")
    try:
        model = model.with_parameters(values)
    except (KeyError, ValueError) as exc:
        # setting the values one group after another can pass through an invalid combination
        # (a CoM height checked against the old peak friction): build the model at once
        model = at_once(model, values)
        if model is None:
            raise type(exc)(_plain(where, exc)) from None
    if "process_noise" not in data and "perturbation" not in data:
        return model
    try:
        return NoisyModel(model, _numbers(where, "process_noise", data.get("process_noise", {})),
                          _numbers(where, "perturbation", data.get("perturbation", {})))
    except (KeyError, ValueError, TypeError) as exc:
        raise (KeyError if isinstance(exc, KeyError) else ValueError)(_plain(where, exc)) from None


def load_model(path: str | os.PathLike[str]) -> Model | NoisyModel:
    """The model written by :func:`save_model` to ``path``.

    Raises ``FileNotFoundError`` or ``ValueError``/``KeyError``/``TypeError`` with a
    one-line message that starts ``model file PATH`` (unreadable, not UTF-8 JSON, or
    refused by :func:`model_from_dict`).
    """
    path = Path(path)
    where = f"model file {path}"
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{where} does not exist") from None
    except OSError as exc:
        raise ValueError(f"{where} cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where} is not a text (UTF-8 JSON) file: byte 0x{exc.object[exc.start]:02x} "
                         f"at byte {exc.start}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where} is not valid JSON: {exc}") from None
    return model_from_dict(data, where=where)


def model_card(model: Model, title: str = "Model card") -> str:
    """The model card of ``model`` (markdown): for each base parameter its value, unit, the
    equation it enters (:data:`drift.vehicle.params.EQUATIONS`) and meaning; for each enabled
    effect, its equation (the first paragraph of its docstring) and its parameters with value,
    unit and plausible range. What a user needs to map a car's published parameters onto the
    model's (``drift diagnose`` writes the card of the model it was given and of the final
    model)."""
    from drift.vehicle.effects import plausible_text
    from drift.vehicle.params import EQUATIONS

    params = model.params
    rows = [(s.name, f"{getattr(params, s.name):.6g}", s.unit, EQUATIONS.get(s.name, ""),
             s.meaning) for s in type(params).specs()]
    out = [f"# {title}", "", "## Base parameters", "",
           _markdown(rows, ("parameter", "value", "unit", "enters", "meaning")), ""]
    for e in model.effects:
        doc = (type(e.effect).__doc__ or "").strip().split("\n\n")
        out += [f"## Effect `{e.name}`", "", " ".join(doc[0].split()), ""]
        if e.effect.params:
            rows = [(p.name, f"{e.values[p.name]:.6g}", p.unit, plausible_text(e.effect, p),
                     p.meaning) for p in e.effect.params]
            out += [_markdown(rows, ("parameter", "value", "unit", "plausible", "meaning")), ""]
    return "\n".join(out)


def _markdown(rows, header) -> str:
    """A markdown table (no dependencies)."""
    line = lambda cells: "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
    return "\n".join([line(header), line(["---"] * len(header)), *map(line, rows)])
