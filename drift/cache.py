"""Results cached on disk, keyed by what produced them (the code and the parameters).

``cached(name, params, compute)`` returns ``compute()``'s value, computing it only when no result
exists for the key ``sha256(code version, name, params)``. The code version is a hash of the
``drift`` source that produced the result: by default the whole package (except the presentation
modules), or only the files named by ``depends`` (paths relative to the package, directories
included recursively), so that a change elsewhere does not invalidate an expensive result. A
result is written atomically (a half-written file is never read), so an interrupted sweep of seeds
resumes: finished seeds are read back, the others computed.

Two stores: ``"cache"`` (``data/cache/results/``, not committed; ``DRIFT_CACHE`` moves it,
``DRIFT_CACHE=off`` disables both stores) and ``"results"`` (``data/results/``, committed: the
small results of the long learning runs, so that a fresh ``make figures`` re-renders them in
minutes; ``DRIFT_RESULTS`` moves it). A committed result is only used while the code that made it
is unchanged; ``make results`` recomputes everything into a fresh directory.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

from drift.paths import DATA_DIR, atomic_write_bytes


# Modules that only present, run or key results: a change to them does not change a result.
PRESENTATION = {"cache.py", "plotting.py", "figures_oned.py", "figures_car.py", "car_bench.py",
                "notebooks.py", "sweep.py",
                "bench.py", "__main__.py"}


@lru_cache(maxsize=32)
def code_version(depends: tuple[str, ...] | None = None) -> str:
    """sha256 over ``.py`` files of the drift package (relative path and content).

    ``depends=None``: every file except the presentation modules listed in ``PRESENTATION``
    and the command-line front ends (``cli.py``). Otherwise only the named files and
    directories (relative to the package, e.g. ``("mm", "gp", "pilco.py")``); a name that does
    not exist raises ``FileNotFoundError``.
    """
    root = Path(__file__).resolve().parent
    if depends is None:
        files = [p for p in root.rglob("*.py")
                 if str(p.relative_to(root)) not in PRESENTATION and p.name != "cli.py"]
    else:
        files = []
        for name in depends:
            target = root / name
            if target.is_dir():
                files.extend(p for p in target.rglob("*.py") if p.name != "cli.py")
            elif target.is_file():
                files.append(target)
            else:
                raise FileNotFoundError(f"cached(depends=...) names {name!r}, which is not a file "
                                        f"or directory of the drift package")
    h = hashlib.sha256()
    for path in sorted(set(files)):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir(store: str = "cache") -> Path | None:
    """Directory of ``store`` (``"cache"`` or ``"results"``), or None when caching is off."""
    env = os.environ.get("DRIFT_CACHE", "")
    if env.lower() == "off":
        return None
    if store == "results":
        res = os.environ.get("DRIFT_RESULTS", "")
        return Path(res) if res else DATA_DIR / "results"
    if store != "cache":
        raise ValueError(f"store must be 'cache' or 'results', got {store!r}")
    return Path(env) if env else DATA_DIR / "cache" / "results"


def key(name: str, params: dict, depends: tuple[str, ...] | None = None) -> str:
    blob = json.dumps({"code": code_version(depends), "name": name, "params": params},
                      sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def cached(name: str, params: dict, compute: Callable[[], Any], *,
           depends: tuple[str, ...] | None = None, store: str = "cache") -> Any:
    """``compute()``, or its stored result for ``(code version, name, params)``.

    ``depends``: the package files the result depends on (see :func:`code_version`);
    ``store``: ``"cache"`` or ``"results"`` (see the module docstring).
    """
    d = cache_dir(store)
    if d is None:
        return compute()
    depends = None if depends is None else tuple(depends)
    path = d / f"{name}-{key(name, params, depends)}.pkl"
    if path.is_file():
        with path.open("rb") as f:
            return pickle.load(f)
    value = compute()
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
    return value
