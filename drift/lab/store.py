"""The lab's rankings in the result store: a greedy loop computed once per input.

:func:`stored_greedy` is :func:`drift.lab.rank.greedy` with its result kept in the result store
(:mod:`drift.cache`, study :data:`GREEDY`): the same model, logs, candidates and options give the
stored :class:`~drift.lab.rank.History` back instead of re-fitting every hypothesis. The lab
notebooks and ``drift diagnose`` call it, so a fresh clone's ``make figures`` re-renders the lab
figures from the committed results (``data/results/``) and a second ``drift diagnose`` on the
same logs is instant (``data/cache/results/``).

The key is made of what determines the loop, as data: the model (its
:func:`~drift.lab.model_io.model_dict`), the SHA-256 of each training and held-out log (column
names, dtypes and values, in order), the candidate effects by name, and every option (the joint re-fit of the adopted effects
only where it changes the loop, :func:`loop_key_options`). A user's
:class:`~drift.vehicle.Effect` object (not the library's) is named by its name, class and the
SHA-256 of its class's source (for a class of a notebook cell, which has no source file: its
methods' bytecode, constants and names) with its parameters; a random generator is not data
(``rng_seed`` is). What cannot be named is computed and not stored.

Unlike the studies of :data:`drift.cache.STUDIES`, this one cannot be recomputed from its
parameters alone (they hold the logs' hashes, not the logs), so it has no canary; its numbers
are guarded by the test ``tests/test_lab_store.py`` (a stored loop equals a computed one, and a
committed small loop recomputes to the same numbers). Bump :data:`NUMERICS` when a change of the
lab alters a ranking's numbers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
from collections.abc import Iterable, Mapping

import numpy as np
import pandas as pd

from drift.cache import Study
from drift.lab.fit import FitResult
from drift.lab.model_io import model_dict, model_from_dict
from drift.lab.rank import MISSET, History, Ranking, combine, greedy
from drift.vehicle import EFFECTS, Effect, get_effect

#: numerics version of the stored lab rankings (bump when a change alters their numbers or text).
#: 4: each candidate's plausible range and the stand-in flag (columns ``plausible``, ``stand_in``;
#: a stand-in does not pass), the library's ``brake_reverse`` effect.
NUMERICS = "4"
#: numerics version of the stored fits (:data:`FIT`).
FIT_NUMERICS = "1"


def frame_sha256(df: pd.DataFrame) -> str:
    """SHA-256 of a table's column names, dtypes and values (row order kept, index ignored)."""
    h = hashlib.sha256()
    h.update(repr([(str(c), str(t)) for c, t in df.dtypes.items()]).encode())
    h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


def _model_data(model) -> dict:
    d = model_dict(model)
    return {"effects": d["effects"], "parameters": d["parameters"]}


def _model(data, user: Mapping | None = None) -> object:
    """The model of its model-file data; ``user``: a user's effects by name."""
    from drift.lab.model_io import at_once
    from drift.vehicle import Model

    user = user or {}
    objs = [user.get(n) or get_effect(n) for n in data["effects"]]
    model = at_once(Model(), dict(data["parameters"]), effects=objs)
    if model is None:           # say what is wrong with it
        model = model_from_dict({"effects": list(data["effects"]),
                                 "parameters": dict(data["parameters"])}, where="stored lab model")
    return model


def _fit_data(res: FitResult) -> dict:
    return {"model": _model_data(res.model), "start_model": _model_data(res.start_model),
            "values": dict(res.values), "lower": dict(res.lower), "upper": dict(res.upper),
            "std": dict(res.std), "cost": res.cost, "start_cost": res.start_cost,
            "residual_variance": res.residual_variance, "n_samples": res.n_samples,
            "n_windows": res.n_windows, "n_params": res.n_params, "health": res.health,
            "flags": list(res.flags), "scale": {str(k): float(v) for k, v in res.scale.items()},
            "k_fit": res.k_fit, "seconds": res.seconds, "nfev": res.nfev, "message": res.message,
            "covariance_z": None if res.covariance_z is None else np.asarray(res.covariance_z),
            "options": {**{k: v for k, v in res.options.items() if k != "bounds"},
                        "bounds": {k: [float(a), float(b)]
                                   for k, (a, b) in dict(res.options.get("bounds") or {}).items()}}}


def _fit(d, user: Mapping | None = None) -> FitResult:
    options = dict(d["options"])
    options["bounds"] = {k: (float(a), float(b)) for k, (a, b) in options.get("bounds", {}).items()}
    return FitResult(model=_model(d["model"], user), start_model=_model(d["start_model"], user),
                     values=dict(d["values"]), lower=dict(d["lower"]), upper=dict(d["upper"]),
                     std=dict(d["std"]), cost=float(d["cost"]), start_cost=float(d["start_cost"]),
                     residual_variance=float(d["residual_variance"]),
                     n_samples=int(d["n_samples"]), n_windows=int(d["n_windows"]),
                     n_params=int(d["n_params"]), health=str(d["health"]),
                     flags=tuple(d["flags"]), scale=pd.Series(d["scale"], dtype=float),
                     k_fit=int(d["k_fit"]), seconds=float(d["seconds"]), nfev=int(d["nfev"]),
                     message=str(d["message"]),
                     covariance_z=None if d["covariance_z"] is None else np.asarray(d["covariance_z"]),
                     options=options)


def _table_data(t: pd.DataFrame) -> dict:
    cols = {}
    for c in t.columns:
        v = t[c]
        kind = "bool" if v.dtype == bool else "int" if v.dtype.kind in "iu" else \
            "float" if v.dtype.kind == "f" else "str"
        vals = [None if (kind == "str" and not isinstance(x, str)) else x for x in v.tolist()]
        cols[str(c)] = {"kind": kind, "values": vals, "dtype": str(v.dtype)}
    return {"columns": [str(c) for c in t.columns], "data": cols}


def _column(c) -> pd.Series:
    kind, values = c["kind"], c["values"]
    if kind == "float":
        return pd.Series([np.nan if x is None else x for x in values], dtype=float)
    if kind in ("bool", "int"):
        return pd.Series(values, dtype=bool if kind == "bool" else np.int64)
    out = pd.Series(values, dtype=object)
    return out if c.get("dtype", "object") == "object" else out.astype(c["dtype"])


def _table(d) -> pd.DataFrame:
    return pd.DataFrame({c: _column(d["data"][c]) for c in d["columns"]}, columns=d["columns"])


def _ranking_data(r: Ranking) -> dict:
    return {"table": _table_data(r.table), "adopted": r.adopted, "verdict": r.verdict,
            "fits": {k: _fit_data(v) for k, v in r.fits.items()}, "model": _model_data(r.model),
            "errors": dict(r.errors), "nominal_error": r.nominal_error,
            "library_incomplete": r.library_incomplete, "horizon": r.horizon, "seconds": r.seconds,
            "effects": list(r.effects), "skipped": dict(r.skipped),
            "residual_where": r.residual_where}


def _ranking(d, user: Mapping) -> Ranking:
    return Ranking(table=_table(d["table"]), adopted=d["adopted"], verdict=d["verdict"],
                   fits={k: _fit(v, user) for k, v in d["fits"].items()},
                   model=_model(d["model"], user),
                   errors={k: float(v) for k, v in d["errors"].items()},
                   nominal_error=float(d["nominal_error"]),
                   library_incomplete=bool(d["library_incomplete"]), horizon=int(d["horizon"]),
                   seconds=float(d["seconds"]),
                   effects={n: user.get(n) or get_effect(n) for n in d["effects"]},
                   skipped=dict(d["skipped"]), residual_where=d.get("residual_where", ""))


def history_to_data(h: History) -> dict:
    """The data tree of a :class:`~drift.lab.rank.History` (models as model-file mappings)."""
    return {"rankings": [_ranking_data(r) for r in h.rankings], "adopted": list(h.adopted),
            "model": _model_data(h.model)}


def history_from_data(d, user_effects: Iterable[Effect] = ()) -> History:
    """Inverse of :func:`history_to_data`; ``user_effects``: the user's :class:`Effect` objects
    the stored loop's models and candidates name (a library effect needs none)."""
    user = {e.name: e for e in user_effects}
    return History(tuple(_ranking(r, user) for r in d["rankings"]), tuple(d["adopted"]),
                   _model(d["model"], user))


@dataclasses.dataclass(frozen=True)
class _Tree:
    """A stored loop's data tree, decoded by :func:`stored_greedy` (which knows the user's effects)."""

    tree: dict


def _decodes(tree, decode, what: str) -> None:
    """``ValueError`` when ``decode(tree)`` fails (a tree that reads but does not decode is
    damage), except for an unknown effect: a tree naming a user's effect is decoded by the
    caller, which knows the effect."""
    try:
        decode(tree)
    except KeyError as exc:
        if not str(exc.args[0] if exc.args else "").startswith("unknown effect"):
            raise ValueError(f"not a stored {what} ({exc.__class__.__name__}: {exc})") from None
    except Exception as exc:        # noqa: BLE001 - any failure to decode is damage
        raise ValueError(f"not a stored {what} ({exc.__class__.__name__}: {exc})") from None


def _check_tree(tree) -> _Tree:
    """The tree, decoded whole as a check (:func:`_decodes`)."""
    if not isinstance(tree, dict) or not {"rankings", "adopted", "model"} <= set(tree):
        raise ValueError("not a stored greedy loop")
    if isinstance(tree["rankings"], list) and not tree["rankings"]:
        raise ValueError("not a stored greedy loop (no round)")
    _decodes(tree, history_from_data, "greedy loop")
    return _Tree(tree)


def _check_round(tree) -> _Tree:
    """One stored round, decoded whole as a check (:func:`_decodes`)."""
    if not isinstance(tree, dict) or not {"table", "fits", "verdict"} <= set(tree):
        raise ValueError("not a stored ranking")
    _decodes(tree, lambda t: _ranking(t, {}), "ranking")
    return _Tree(tree)


#: the stored greedy loops (committed in ``data/results/`` for the notebooks; see the module doc).
GREEDY = Study("lab_greedy", NUMERICS, history_to_data, _check_tree, store="results",
               depends=("lab", "vehicle"))


def _code_digest(cls) -> str | None:
    """What a class's own methods compute, without its file name or line numbers (a class of a
    notebook cell has no source file): their bytecode, constants and names, recursively."""
    import types

    def code(c):
        parts = [c.co_code.hex(), repr(c.co_names), repr(c.co_varnames)]
        for k in c.co_consts:
            parts.append(code(k) if isinstance(k, types.CodeType) else repr(k))
        return "|".join(parts)

    out = []
    for klass in cls.__mro__:
        if klass is Effect or klass is object:
            break
        for name, value in sorted(vars(klass).items()):
            f = getattr(value, "__func__", value)
            if isinstance(f, types.FunctionType):
                out.append(f"{klass.__qualname__}.{name}:{code(f.__code__)}")
    return "\n".join(out) if out else None


def _candidate_names(candidates) -> list | None:
    """Candidates as data: a library effect by its name; a user's :class:`Effect` by its name,
    class and the SHA-256 of its class's source and parameters (None when the source cannot be
    read: then the loop is not storable)."""
    import inspect

    names = []
    for c in candidates:
        if isinstance(c, str):
            names.append(c if c.startswith(MISSET) else get_effect(c).name)
        elif isinstance(c, Effect) and EFFECTS.get(c.name) is c:
            names.append(c.name)
        elif isinstance(c, Effect):
            try:
                source = inspect.getsource(type(c))
            except (OSError, TypeError):         # a class defined in a notebook cell
                source = _code_digest(type(c))
            if source is None:
                return None
            specs = repr([(p.name, p.default, p.lower, p.upper) for p in c.params])
            names.append({"user_effect": c.name, "class": type(c).__qualname__,
                          "sha256": hashlib.sha256((source + specs + repr(vars(c))).encode()
                                                   ).hexdigest()})
        else:
            return None
    return names


def through_store(study: Study, params: dict | None, compute, store: str | None):
    """``study.get(params, compute, store=store)``, or ``compute()`` alone when ``store`` is
    None, the parameters are not data (``params`` None) or the store cannot be written."""
    if store is None or params is None or not _writable(store):
        return compute()
    return study.get(params, compute, store=store)


def _writable(store: str) -> bool:
    """Whether ``store``'s directory can be written (an installed package's may not be): else
    the computation runs and its result is only returned."""
    import os

    from drift.cache import cache_dir

    d = cache_dir(store)
    if d is None:
        return False
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK)


def greedy_params(model, train, heldout, candidates, options: Mapping) -> dict | None:
    """The store parameters of a greedy loop (module docstring), or None when not storable."""
    if candidates is None:
        # the loop's default candidates by name (every library effect the model lacks), so that
        # an effect added to the library later makes another key, not a stale stored loop
        candidates = [e for name, e in EFFECTS.items() if name not in model.effect_names]
    names = _candidate_names(list(candidates))
    if names is None:
        return None
    opts = {}
    for k, v in options.items():
        if k == "rng":
            return None                 # a generator's state is not data
        opts[k] = list(v) if isinstance(v, (tuple, list)) else (dict(v) if isinstance(v, Mapping) else v)
    return {"model": _model_data(model),
            "train": [frame_sha256(combine(train))],
            "heldout": [frame_sha256(combine(heldout))],
            "candidates": names, "options": opts}


#: the defaults of :func:`~drift.lab.rank.greedy` that a loop's key depends on.
_GREEDY_DEFAULTS = {k: inspect.signature(greedy).parameters[k].default
                    for k in ("refit_adopted", "max_rounds")}


def loop_key_options(options: Mapping) -> dict:
    """The options of a greedy loop as its key has them: the joint re-fit of the adopted effects
    (``refit_adopted``) only where it changes the loop, at its default True with more than one
    round. At False (the loop before that rule) the key has no such entry, as the loops stored
    before the rule have none, so they stay valid for the loop they are."""
    opts = {k: v for k, v in options.items() if k != "refit_adopted"}
    refit = bool(options.get("refit_adopted", _GREEDY_DEFAULTS["refit_adopted"]))
    if refit and int(options.get("max_rounds", _GREEDY_DEFAULTS["max_rounds"])) > 1:
        opts["refit_adopted"] = True
    return opts


def stored_greedy(model, train, heldout, candidates: Iterable | None = None, *,
                  store: str | None = "results", **options) -> History:
    """:func:`drift.lab.rank.greedy` through the result store (module docstring).

    ``store``: ``"results"`` (committed), ``"cache"`` (local) or None (compute, store nothing);
    ``rng_seed``: the loop's random generator ``numpy.random.default_rng(rng_seed)`` (a
    generator itself is not data; default: the loop's own); ``options`` as for
    :func:`~drift.lab.rank.greedy` (``max_rounds`` among them)."""
    cands = None if candidates is None else list(candidates)
    rng_seed = options.pop("rng_seed", None)
    if rng_seed is not None:
        options["rng_seed"] = int(rng_seed)
    run_options = {k: v for k, v in options.items() if k != "rng_seed"}
    if rng_seed is not None:
        run_options["rng"] = np.random.default_rng(int(rng_seed))
    progress = bool(options.pop("progress", False))     # shown, not data
    run_options.pop("progress", None)
    user = [c for c in (cands or ()) if isinstance(c, Effect) and EFFECTS.get(c.name) is not c]
    rank = None if store is None or rng_seed is not None else stored_rank(store, user)
    compute = lambda: greedy(model, train, heldout, cands, rank=rank, progress=progress,
                             **run_options)
    params = None if store is None else greedy_params(model, train, heldout, cands,
                                                      loop_key_options(options))
    got = through_store(GREEDY, params, compute, store)
    return _decoded(GREEDY, params, got, lambda t: history_from_data(t, user), compute, store)


def _decoded(study, params, got, decode, compute, store):
    """``got`` (what :func:`through_store` gave) decoded; a stored tree that does not decode
    with the user's effects is damage: quarantined, recomputed and stored again."""
    if not isinstance(got, _Tree):
        return got
    try:
        return decode(got.tree)
    except Exception as exc:        # noqa: BLE001 - a stored result that does not decode: damage
        from drift.cache import cache_dir, quarantine

        path = cache_dir(store) / f"{study.name}-{study.key(params)}.json"
        quarantine([path, path.with_suffix(".npz")],
                   f"its data does not decode ({exc.__class__.__name__}: {exc})")
    return through_store(study, params, compute, store)       # recomputed and stored again


#: every round of a stored greedy loop on its own (:func:`stored_rank`): a longer loop, or a
#: plain ranking before a greedy one, finds the rounds it shares with an earlier run.
ROUND = Study("lab_round", NUMERICS, _ranking_data, _check_round, store="results",
              depends=("lab", "vehicle"))


def stored_rank(store: str, user_effects: Iterable[Effect] = ()):
    """A ``rank`` for :func:`~drift.lab.rank.greedy` that keeps each round in ``store``
    (:data:`ROUND`; key: the round's model, logs, candidates, mis-set candidates and options; a
    round with a random generator is computed and not stored). ``user_effects``: the user's
    :class:`Effect` objects a stored round may name."""
    from drift.lab import rank as lab_rank

    user = {e.name: e for e in user_effects}

    def rank(model, train, heldout, candidates=None, **options):
        shown = {k: options.pop(k) for k in ("progress",) if k in options}
        compute = lambda: lab_rank.rank_effects(model, train, heldout, candidates, **shown,
                                                **options)
        if options.get("rng") is not None:
            return compute()
        options.pop("rng", None)
        params = greedy_params(model, train, heldout, candidates, options)
        got = through_store(ROUND, params, compute, store)
        return _decoded(ROUND, params, got, lambda t: _ranking(t, user), compute, store)

    return rank


#: the stored fits of a model's base parameters (the notebooks' nominal models).
FIT = Study("lab_fit", FIT_NUMERICS, _fit_data, _fit, store="results", depends=("lab", "vehicle"))


def stored_fit(model, train, params, *, store: str | None = "results", **options) -> FitResult:
    """:func:`drift.lab.fit.fit` through the result store (key: the model, the training logs'
    SHA-256, ``params`` and ``options``; an ``rng`` option is not data: then not stored)."""
    from drift.lab.fit import fit

    compute = lambda: fit(model, train, list(params), **options)
    key = None
    if store is not None and "rng" not in options:
        key = {"model": _model_data(model), "train": [frame_sha256(combine(train))],
               "params": list(params),
               "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()}}
    return through_store(FIT, key, compute, store)
