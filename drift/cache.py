"""Results cached on disk, keyed by what produced them (the code and the parameters).

``cached(name, params, compute)`` returns ``compute()``'s value, computing it only when no result
exists for the key ``sha256(code version, name, params)``. The code version is a hash of the
``drift`` package's source, so a change of the library recomputes. A result is written atomically
(a half-written file is never read), so an interrupted sweep of seeds resumes: finished seeds are
read back, the others computed. Results live in ``data/cache/results/`` (not committed; set
``DRIFT_CACHE`` to move it, ``DRIFT_CACHE=off`` to disable).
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
PRESENTATION = {"cache.py", "plotting.py", "figures_oned.py", "notebooks.py", "sweep.py",
                "bench.py", "__main__.py"}


@lru_cache(maxsize=1)
def code_version() -> str:
    """sha256 over the drift package's ``.py`` files (path and content), except the
    presentation modules listed in ``PRESENTATION`` and the command-line front ends."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if str(rel) in PRESENTATION or path.name == "cli.py":
            continue
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path | None:
    env = os.environ.get("DRIFT_CACHE", "")
    if env.lower() == "off":
        return None
    return Path(env) if env else DATA_DIR / "cache" / "results"


def key(name: str, params: dict) -> str:
    blob = json.dumps({"code": code_version(), "name": name, "params": params}, sort_keys=True,
                      default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def cached(name: str, params: dict, compute: Callable[[], Any]) -> Any:
    """``compute()``, or its stored result for ``(code version, name, params)``."""
    d = cache_dir()
    if d is None:
        return compute()
    path = d / f"{name}-{key(name, params)}.pkl"
    if path.is_file():
        with path.open("rb") as f:
            return pickle.load(f)
    value = compute()
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
    return value
