"""The result store: results kept on disk as data, keyed by what produced them.

A *study* (:class:`Study`) is one kind of cached computation, declared next to the function that
calls it, e.g. ``car_sim.LEARNING_RUN``. ``study.get(params)`` returns its result for
``params``, computing it only when no stored result exists for the key::

    key = sha256(canonical JSON of {schema, name, numerics, params})[:24]

``numerics`` is the study's declared numerics version (a string in its module, ``NUMERICS``):
bumped by hand when a change alters the study's numbers. A change that alters no number (a
refactor, a faster kernel giving the same bits) keeps the key, so no committed result is
recomputed; a change that does alter numbers is caught by the canaries (:func:`verify`, the test
``tests/test_store_canaries.py``): small committed results at smoke sizes, recomputed and compared.
The contributor workflow is in ``docs/results-store.md``.

File format (schema :data:`SCHEMA`), two files per result in the store directory:

* ``<name>-<key>.json`` (UTF-8, strict JSON): ``format`` = :data:`FORMAT`, ``schema``, ``name``,
  ``key``, ``numerics``, ``params``, ``data`` (the result as a data tree, see below),
  ``arrays`` (null, or ``{"file": "<name>-<key>.npz", "sha256": ...}``) and ``created``
  (for information only: UTC time, compute seconds, the hash of the study's source files
  (:func:`code_version`), Python, NumPy and platform).
* ``<name>-<key>.npz``: the arrays the tree refers to (NumPy's zip of ``.npy`` files, read with
  ``allow_pickle=False``), only when the tree has arrays.

A data tree is JSON (null, booleans, integers, finite floats, strings, lists, objects with string
keys) plus two tagged objects: ``{"$array": "a3"}`` (member ``a3`` of the npz; identical arrays
are stored once) and ``{"$float": "nan" | "inf" | "-inf"}``. Loading reads JSON and ``.npy``
members only: it cannot execute code. The study's ``decode`` rebuilds the library objects from
the tree (``encode`` is its inverse), so a renamed class changes one function, not the files.

Robustness. The json is written last and is the commit point; each file is written to a temporary
file ``.<file>.<pid>.<random>.tmp`` and renamed, so a reader never sees a half-written file. A
file that cannot be read or does not validate (damaged, truncated, another schema or study, an npz
whose sha256 differs) is reported (:class:`ResultStoreWarning`, naming the file), moved to
``<store>/quarantine/`` and recomputed. Before a write, temporary files of writers that died
(their pid no longer runs on this machine) or older than :data:`STALE_TMP_S` are removed; live
writers in parallel processes (:mod:`drift.parallel`) keep theirs.

A third store, ``"user"`` (the user's cache directory, :func:`user_cache_dir`; ``DRIFT_CACHE``
moves it too), is where ``drift diagnose`` keeps its rankings by default, outside the package.
Two stores of the project: ``"cache"`` (``data/cache/results/``, not committed; ``DRIFT_CACHE`` moves it,
``DRIFT_CACHE=off`` disables both stores) and ``"results"`` (``data/results/``, committed: the
results of the long computations, so that a fresh ``make figures`` re-renders them; ``DRIFT_RESULTS``
moves it). Canaries live in ``data/results/canary/`` (:func:`canary_dir`).
"""

from __future__ import annotations

import datetime
import hashlib
import io
import json
import logging
import math
import os
import platform
import secrets
import time
import warnings
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np

from drift.paths import DATA_DIR, atomic_write_bytes

logger = logging.getLogger(__name__)

#: version of the file format above; a file of another schema is foreign (recomputed).
SCHEMA = 1
#: the ``format`` field of every result file.
FORMAT = "drift-result"
#: a temporary file older than this (s) is stale whoever wrote it: no write takes that long.
STALE_TMP_S = 3600.0
#: where the studies are declared: name -> "module:attribute" of its :class:`Study`. A name not
#: here cannot be verified or have canaries; loading never imports anything a file names.
STUDIES = {
    "oned_alg1": "drift.studies.oned:ALG1_RUN",
    "car_learning_run": "drift.studies.car_sim:LEARNING_RUN",
    "car_update_diagnosis": "drift.studies.car_sim:UPDATE_DIAGNOSIS",
    "car_particle_diagnosis": "drift.studies.car_particles:PARTICLE_DIAGNOSIS",
    "car_gp_error_diagnosis": "drift.studies.car_gp_errors:GP_ERROR_DIAGNOSIS",
    "car_alg1": "drift.studies.car_rw:ALG1_RUN",
    "car_forward_only": "drift.studies.car_rw:FORWARD_ONLY_RUN",
    "car_replan_diagnosis": "drift.studies.car_replan:REPLAN_DIAGNOSIS",
    "car_scratch": "drift.studies.car_rw:SCRATCH_RUN",
    "lab_confusion_case": "drift.lab.confusion:CASE",
    "lab_confusion_errors": "drift.lab.confusion:ERRORS",
}
#: studies whose results are stored but not recomputed from their parameters alone (their
#: inputs are logs, known by hash): :func:`scan` decodes them too.
STORED_ONLY = {
    "lab_greedy": "drift.lab.store:GREEDY",
    "lab_round": "drift.lab.store:ROUND",
    "lab_fit": "drift.lab.store:FIT",
}


class ResultStoreWarning(UserWarning):
    """A stored result was damaged or foreign: moved to quarantine and recomputed."""


class BadResultFile(ValueError):
    """A result file that cannot be read or does not validate (the message says why)."""


# --- where the stores are --------------------------------------------------------------------------

#: the stores :func:`cache_dir` knows.
STORES = ("cache", "results", "user")


def user_cache_dir() -> Path:
    """The user's cache directory for drift's results, outside any checkout or installed
    package: ``$XDG_CACHE_HOME/drift/results``, else ``~/.cache/drift/results``."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(base).expanduser() if base else Path.home() / ".cache") / "drift" / "results"


def cache_dir(store: str = "cache") -> Path | None:
    """Directory of ``store``, or None when caching is off: ``"cache"`` (the checkout's
    ``data/cache/results``), ``"results"`` (committed, ``data/results``) or ``"user"`` (the
    user's cache directory, :func:`user_cache_dir`: what an installed command such as ``drift
    diagnose`` writes, never into its package). ``DRIFT_CACHE`` moves ``"cache"`` and
    ``"user"``; ``DRIFT_RESULTS`` moves ``"results"``."""
    env = os.environ.get("DRIFT_CACHE", "")
    if env.lower() == "off":
        return None
    if store == "results":
        res = os.environ.get("DRIFT_RESULTS", "")
        return Path(res) if res else DATA_DIR / "results"
    if store not in STORES:
        raise ValueError(f"store must be one of {list(STORES)}, got {store!r}")
    if env:
        return Path(env)
    return DATA_DIR / "cache" / "results" if store == "cache" else user_cache_dir()


def canary_dir() -> Path:
    """The committed canaries: ``data/results/canary/`` (not moved by ``DRIFT_RESULTS``)."""
    return DATA_DIR / "results" / "canary"


@lru_cache(maxsize=32)
def code_version(depends: tuple[str, ...] | None = None) -> str:
    """sha256 (16 hex digits) over the ``.py`` files named by ``depends`` (paths relative to the
    package, directories recursively; None: the whole package). Recorded in a result's metadata
    for information; it is not part of the key. A name that does not exist raises
    ``FileNotFoundError``."""
    root = Path(__file__).resolve().parent
    files: list[Path] = []
    for name in depends if depends is not None else ("",):
        target = root / name
        if target.is_dir():
            files.extend(target.rglob("*.py"))
        elif target.is_file():
            files.append(target)
        else:
            raise FileNotFoundError(f"depends names {name!r}, which is not a file or directory "
                                    f"of the drift package")
    h = hashlib.sha256()
    for path in sorted(set(files)):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


# --- keys ------------------------------------------------------------------------------------------

def canonical(value: Any, where: str = "params") -> Any:
    """``value`` as plain JSON data: tuples as lists, NumPy scalars as Python numbers; raises
    ``TypeError`` for anything else that is not JSON (so a key never depends on a ``repr``)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value):
            raise TypeError(f"{where}: a non-finite float ({value}) cannot be part of a key")
        return float(value)
    if isinstance(value, (list, tuple)):
        return [canonical(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: key {k!r} is not a string")
            out[k] = canonical(v, f"{where}.{k}")
        return out
    raise TypeError(f"{where}: {type(value).__name__} is not plain data (JSON)")


def key(name: str, params: dict, numerics: str) -> str:
    """The store key of ``(name, params, numerics)`` under :data:`SCHEMA` (24 hex digits)."""
    blob = json.dumps({"schema": SCHEMA, "name": name, "numerics": numerics,
                       "params": canonical(params)}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


# --- data trees ------------------------------------------------------------------------------------

_ARRAY_KINDS = "biufU"          # bool, integers, floats, unicode strings: no objects


def to_tree(value: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """``value`` (dicts with string keys, lists/tuples, scalars, None, ndarrays) as a JSON tree
    and the arrays it refers to (member name -> array; identical arrays once)."""
    arrays: dict[str, np.ndarray] = {}
    names: dict[str, str] = {}          # sha256 of dtype, shape and bytes -> member name

    def walk(v, where):
        if v is None or isinstance(v, (bool, str)):
            return v
        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, (int, np.integer)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            f = float(v)
            return f if math.isfinite(f) else {"$float": "nan" if f != f else ("inf" if f > 0 else "-inf")}
        if isinstance(v, np.ndarray):
            if v.dtype.kind not in _ARRAY_KINDS:
                raise TypeError(f"{where}: array of dtype {v.dtype} cannot be stored as data")
            a = np.ascontiguousarray(v)
            digest = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()
            if digest not in names:
                names[digest] = f"a{len(arrays)}"
                arrays[names[digest]] = a
            return {"$array": names[digest]}
        if isinstance(v, (list, tuple)):
            return [walk(x, f"{where}[{i}]") for i, x in enumerate(v)]
        if isinstance(v, dict):
            out = {}
            for k, x in v.items():
                if not isinstance(k, str) or k.startswith("$"):
                    raise TypeError(f"{where}: key {k!r} is not a string without a leading '$'")
                out[k] = walk(x, f"{where}.{k}")
            return out
        raise TypeError(f"{where}: {type(v).__name__} is not data; the study's encode must "
                        f"turn it into dicts, lists, scalars and arrays")

    return walk(value, "data"), arrays


def decode_tree(tree: Any, arrays) -> Any:
    """Inverse of :func:`to_tree`: ``arrays`` maps member names to arrays (an ``NpzFile``)."""
    if isinstance(tree, list):
        return [decode_tree(v, arrays) for v in tree]
    if isinstance(tree, dict):
        if set(tree) == {"$array"}:
            return arrays[tree["$array"]]
        if set(tree) == {"$float"}:
            return float(tree["$float"])
        return {k: decode_tree(v, arrays) for k, v in tree.items()}
    return tree


def differences(a: Any, b: Any, *, rtol: float = 0.0, atol: float = 0.0, where: str = "",
                limit: int = 10) -> list[str]:
    """Where two decoded data trees differ (at most ``limit`` lines): structure, strings, ints
    and booleans exactly; floats and float arrays within ``|a - b| <= atol + rtol |b|``
    (``rtol = atol = 0``: bit for bit, NaN equal to NaN)."""
    out: list[str] = []

    def close(x, y):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind != "f" or y.dtype.kind != "f" or (rtol == 0 and atol == 0):
            return np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
        return np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=True)

    def walk(x, y, path):
        if len(out) >= limit:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            if set(x) != set(y):
                out.append(f"{path or '.'}: keys {sorted(set(x) ^ set(y))} in one only")
            for k in sorted(set(x) & set(y)):
                walk(x[k], y[k], f"{path}.{k}")
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                out.append(f"{path}: {len(x)} items against {len(y)}")
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{path}[{i}]")
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if np.shape(x) != np.shape(y) or not close(x, y):
                diff = ""
                if np.shape(x) == np.shape(y) and np.asarray(x).dtype.kind == "f":
                    diff = f", max |difference| {np.nanmax(np.abs(np.asarray(x) - y)):.3g}"
                out.append(f"{path}: arrays differ (shapes {np.shape(x)}, {np.shape(y)}{diff})")
        elif isinstance(x, float) and isinstance(y, float):
            if not close(x, y):
                out.append(f"{path}: {x!r} against {y!r}")
        elif type(x) is not type(y) or x != y:
            out.append(f"{path}: {x!r:.80} against {y!r:.80}")

    walk(a, b, where)
    return out


# --- files -----------------------------------------------------------------------------------------

def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync, rename onto ``path``.

    :func:`drift.paths.atomic_write_bytes` with a temporary file whose name carries the
    writer's pid, so that :func:`remove_stale_tmp` can tell a killed writer's from a live one's.
    """
    # _write_chunks looked up at each call: a test replaces it to stop a writer mid-write
    atomic_write_bytes(path, data, tmp=_tmp_name(path),
                       write=lambda handle, b: _write_chunks(handle, b))


def _write_chunks(handle, data: bytes, chunk: int = 1 << 20) -> None:
    # in chunks, so that a test can stop a writer between two of them
    for i in range(0, len(data), chunk):
        handle.write(data[i:i + chunk])


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_tmp(directory: Path, now: float | None = None) -> list[Path]:
    """Remove the temporary files of ``directory`` whose writer is dead or that are older than
    :data:`STALE_TMP_S`; return them. A name without a pid (another writer's) goes by age."""
    now = time.time() if now is None else now
    removed = []
    for p in directory.glob(".*.tmp"):
        parts = p.name.split(".")
        pid = int(parts[-3]) if len(parts) >= 4 and parts[-3].isdigit() else None
        try:
            old = now - p.stat().st_mtime > STALE_TMP_S
        except FileNotFoundError:
            continue
        if old or (pid is not None and pid != os.getpid() and not _pid_alive(pid)):
            p.unlink(missing_ok=True)
            removed.append(p)
    if removed:
        logger.info("removed %d stale temporary file(s) in %s", len(removed), directory)
    return removed


def quarantine(files, why: str) -> list[Path]:
    """Move ``files`` (those that exist) to ``quarantine/`` beside them, warn naming them and
    ``why``; return the new paths. Safe when another process moved them first."""
    moved = []
    for f in files:
        f = Path(f)
        if not f.exists():
            continue
        dest_dir = f.parent / "quarantine"
        dest_dir.mkdir(exist_ok=True)
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S")
        dest = dest_dir / f"{f.name}.{stamp}.{secrets.token_hex(2)}"
        try:
            os.replace(f, dest)
        except FileNotFoundError:
            continue
        moved.append(dest)
    if moved:
        warnings.warn(f"result file {Path(files[0]).name} in {Path(files[0]).parent}: {why}; "
                      f"moved to quarantine/, recomputing", ResultStoreWarning, stacklevel=3)
    return moved


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)    # fixed zip timestamps: the same arrays, the same bytes
    return buf.getvalue()


def read_file(json_path: Path) -> dict:
    """Read and validate one result (its json and npz) into its metadata with ``data`` decoded.

    Raises :class:`BadResultFile` for anything that is not a complete result of this schema."""
    json_path = Path(json_path)
    try:
        meta = json.loads(json_path.read_bytes().decode("utf-8"),
                          parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    except RecursionError:
        raise BadResultFile("not a readable JSON file (nested too deeply)") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BadResultFile(f"not a readable JSON file ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise BadResultFile(f"not a {FORMAT} file")
    if meta.get("schema") != SCHEMA:
        raise BadResultFile(f"schema {meta.get('schema')!r}, this code reads schema {SCHEMA}")
    missing = {"name", "key", "numerics", "params", "data", "arrays"} - set(meta)
    if missing:
        raise BadResultFile(f"fields {sorted(missing)} missing")
    if json_path.name != f"{meta['name']}-{meta['key']}.json":
        raise BadResultFile(f"holds {meta['name']}-{meta['key']}, not what its name says")
    arrays: dict[str, np.ndarray] = {}
    if meta["arrays"] is not None:
        file = meta["arrays"].get("file") if isinstance(meta["arrays"], dict) else None
        if not isinstance(file, str) or Path(file).name != file or not file.endswith(".npz"):
            raise BadResultFile(f"names the array file {meta['arrays']!r} (a file name beside it "
                                f"is expected)" if not isinstance(meta["arrays"], dict)
                                else f"names the array file {file!r}")
        npz = json_path.with_name(file)
        try:
            blob = npz.read_bytes()
        except OSError as exc:
            raise BadResultFile(f"its array file cannot be read ({exc})") from None
        if hashlib.sha256(blob).hexdigest() != meta["arrays"].get("sha256"):
            raise BadResultFile(f"{npz.name} is damaged or not its own (sha256 differs)")
        try:
            with np.load(io.BytesIO(blob), allow_pickle=False) as z:
                arrays = {n: z[n] for n in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise BadResultFile(f"{npz.name} is not a NumPy archive of plain arrays ({exc})") from None
    try:
        meta["data"] = decode_tree(meta["data"], arrays)
    except RecursionError:
        raise BadResultFile("its data is nested too deeply") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise BadResultFile(f"its data refers to a missing array ({exc})") from None
    return meta


def write_file(directory: Path, name: str, params: dict, numerics: str, data: Any,
               created: dict | None = None) -> Path:
    """Write one result (the npz, then the json) and return the json's path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(directory)
    k = key(name, params, numerics)
    tree, arrays = to_tree(data)
    meta = {"format": FORMAT, "schema": SCHEMA, "name": name, "key": k, "numerics": numerics,
            "params": canonical(params), "arrays": None, "created": created or {}, "data": tree}
    stem = f"{name}-{k}"
    if arrays:
        blob = _npz_bytes(arrays)
        _write_atomic(directory / f"{stem}.npz", blob)
        meta["arrays"] = {"file": f"{stem}.npz", "sha256": hashlib.sha256(blob).hexdigest()}
    text = json.dumps(meta, indent=1, sort_keys=False, allow_nan=False, ensure_ascii=False)
    _write_atomic(directory / f"{stem}.json", (text + "\n").encode("utf-8"))
    return directory / f"{stem}.json"


def _created(study: "Study", seconds: float) -> dict:
    return {"utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "seconds": round(seconds, 3), "code": code_version(study.depends),
            "python": platform.python_version(), "numpy": np.__version__,
            "platform": platform.platform(terse=True), "machine": platform.machine()}


# --- studies ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Study:
    """One kind of stored result.

    ``name``: file prefix; ``numerics``: the declared numerics version (bump it when a change
    alters the numbers; see the module docstring); ``encode(result) -> data tree`` and
    ``decode(tree) -> result`` (inverse); ``compute(params) -> result`` from the parameters
    alone (used by :meth:`get` when no other ``compute`` is given, and by :func:`verify`; None
    when the parameters do not determine the computation); ``store``: ``"results"`` or
    ``"cache"``; ``depends``: package files whose hash is recorded at compute time (information
    only); ``canaries``: parameter sets at smoke size whose results are committed in
    :func:`canary_dir`; ``volatile``: top-level keys of the data tree that :func:`verify` does
    not compare (e.g. a measured time).
    """

    name: str
    numerics: str
    encode: Callable[[Any], Any]
    decode: Callable[[Any], Any]
    compute: Callable[[dict], Any] | None = None
    store: str = "results"
    depends: tuple[str, ...] | None = None
    canaries: tuple = ()
    volatile: tuple[str, ...] = ()

    def key(self, params: dict) -> str:
        return key(self.name, params, self.numerics)

    def get(self, params: dict, compute: Callable[[], Any] | None = None, *,
            store: str | None = None) -> Any:
        """The stored result for ``params``, or ``compute()`` (default ``self.compute(params)``)
        stored and returned, in ``store`` (default ``self.store``). A damaged or foreign file
        is quarantined and recomputed."""
        if compute is None:
            if self.compute is None:
                raise TypeError(f"study {self.name!r} has no compute(params); pass compute")
            compute = lambda: self.compute(params)
        d = cache_dir(self.store if store is None else store)
        if d is None:
            return compute()
        path = d / f"{self.name}-{self.key(params)}.json"
        if path.is_file():
            try:
                meta = read_file(path)
                if meta["numerics"] != self.numerics or meta["name"] != self.name:
                    raise BadResultFile("another study or numerics version")
                return self.decode(meta["data"])
            except BadResultFile as exc:
                quarantine([path, path.with_suffix(".npz")], str(exc))
            except Exception as exc:   # a tree this study's decode does not accept: foreign
                quarantine([path, path.with_suffix(".npz")],
                           f"its data does not decode ({exc.__class__.__name__}: {exc})")
        t0 = time.perf_counter()
        value = compute()
        write_file(d, self.name, params, self.numerics, self.encode(value),
                   _created(self, time.perf_counter() - t0))
        return value


def _decoder(name: str) -> Study:
    """The study of ``name`` among :data:`STUDIES` and :data:`STORED_ONLY`."""
    import importlib

    module, attr = {**STUDIES, **STORED_ONLY}[name].split(":")
    return getattr(importlib.import_module(module), attr)


def study(name: str) -> Study:
    """The declared :class:`Study` called ``name`` (:data:`STUDIES`)."""
    import importlib

    if name not in STUDIES:
        raise KeyError(f"no study {name!r}; the studies are {sorted(STUDIES)}")
    module, attr = STUDIES[name].split(":")
    return getattr(importlib.import_module(module), attr)


# --- checking a store ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Entry:
    """One file of a store as :func:`scan` finds it: ``status`` is ``"ok"``, ``"stale"`` (a
    result of another numerics version than the study declares now: unused), ``"bad"`` (with
    ``why``), ``"orphan"`` (an npz without its json), ``"pickle"`` or ``"foreign"``."""

    path: Path
    status: str
    name: str = ""
    why: str = ""


def scan(directory: Path) -> list[Entry]:
    """Every file of a store directory (not its subfolders), classified (see :class:`Entry`)."""
    directory = Path(directory)
    out = []
    jsons = set()
    for p in sorted(directory.glob("*.json")):
        jsons.add(p.with_suffix(".npz").name)         # its npz belongs to it, good or bad
        try:
            meta = read_file(p)
        except BadResultFile as exc:
            out.append(Entry(p, "bad", why=str(exc)))
            continue
        name = meta["name"]
        if name in STUDIES and study(name).numerics != meta["numerics"]:
            out.append(Entry(p, "stale", name, f"numerics {meta['numerics']!r}, the study "
                                               f"declares {study(name).numerics!r}"))
            continue
        if name in STUDIES or name in STORED_ONLY:  # reads but does not decode: damaged too
            try:
                _decoder(name).decode(meta["data"])
            except Exception as exc:    # noqa: BLE001 - any failure to decode is damage
                out.append(Entry(p, "bad", name, f"its data does not decode "
                                                 f"({exc.__class__.__name__}: {exc})"))
                continue
        out.append(Entry(p, "ok", name))
    for p in sorted(directory.iterdir()):
        if not p.is_file() or p.suffix == ".json" or p.name.startswith("."):
            continue
        if p.suffix == ".npz":
            if p.name not in jsons:
                out.append(Entry(p, "orphan", why="an array file without its json"))
        elif p.suffix == ".pkl":
            out.append(Entry(p, "pickle", why="a pickle: this store never loads pickles"))
        else:
            out.append(Entry(p, "foreign", why="not a result file"))
    return out


class CannotRecompute(RuntimeError):
    """A study's ``compute(params)`` cannot recompute these parameters (e.g. they name a file by
    its content's hash only)."""


def stores_off():
    """Both stores switched off (``DRIFT_CACHE=off``) inside the ``with`` block: compute, store
    nothing."""
    from drift.parallel import environment

    return environment({"DRIFT_CACHE": "off"})


@dataclass(frozen=True)
class Check:
    """One result recomputed by :func:`verify`: ``differences`` empty when it matched;
    ``skipped`` says why it was not recomputed (its study cannot compute it from its
    parameters)."""

    path: Path
    name: str
    differences: tuple[str, ...] = ()
    skipped: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.differences


def verify(paths, *, rtol: float = 0.0, atol: float = 0.0) -> list[Check]:
    """Recompute each stored result of ``paths`` (json files) from its parameters with today's
    code and compare it with the stored data (:func:`differences`; bit for bit by default). The
    stores are switched off meanwhile, so nothing stored is read or written."""
    checks = []
    for path in paths:
        path = Path(path)
        meta = read_file(path)
        s = study(meta["name"])
        if meta["numerics"] != s.numerics:
            checks.append(Check(path, s.name, skipped=f"numerics {meta['numerics']!r}, the study "
                                                      f"declares {s.numerics!r}"))
            continue
        if s.compute is None:
            checks.append(Check(path, s.name, skipped="its study cannot compute from parameters"))
            continue
        t0 = time.perf_counter()
        try:
            with stores_off():
                value = s.compute(meta["params"])
        except CannotRecompute as exc:
            checks.append(Check(path, s.name, skipped=str(exc)))
            continue
        old, new = meta["data"], decode_tree(*to_tree(s.encode(value)))
        if isinstance(old, dict) and isinstance(new, dict):
            old = {k: v for k, v in old.items() if k not in s.volatile}
            new = {k: v for k, v in new.items() if k not in s.volatile}
        diff = differences(new, old, rtol=rtol, atol=atol)
        checks.append(Check(path, s.name, tuple(diff), seconds=time.perf_counter() - t0))
    return checks


def write_canaries(names=None, directory: Path | None = None) -> list[Path]:
    """Compute the canaries of the studies ``names`` (None: all) with today's code and write them
    to ``directory`` (default :func:`canary_dir`), replacing the studies' earlier canaries."""
    directory = canary_dir() if directory is None else Path(directory)
    written = []
    for name in names or sorted(STUDIES):
        s = study(name)
        for old in list(directory.glob(f"{name}-*.json")) + list(directory.glob(f"{name}-*.npz")):
            old.unlink()
        for params in s.canaries:
            t0 = time.perf_counter()
            with stores_off():
                value = s.compute(params)
            written.append(write_file(directory, name, params, s.numerics, s.encode(value),
                                      _created(s, time.perf_counter() - t0)))
    return written


def canary_files(name: str, directory: Path | None = None) -> list[Path]:
    """The committed canary json files of study ``name`` under its current key(s)."""
    directory = canary_dir() if directory is None else Path(directory)
    s = study(name)
    return [directory / f"{name}-{s.key(p)}.json" for p in s.canaries]
