"""Where things live: the one paths module of drift.

Every other module asks here for a directory instead of building paths of its
own, so the project never holds an absolute machine path.

Layout (relative to ``REPO_ROOT``, the checkout that holds ``pyproject.toml``;
drift is installed editable, so the package directory sits inside it)::

    figures/     FIGURES_DIR    figures written by the notebooks
    data/        DATA_DIR       cached computation and fetched datasets
    notebooks/   NOTEBOOKS_DIR  jupytext percent-format notebook sources
    out/         OUT_DIR        executed notebooks, sweeps (never committed)
    ../shared/   shared_dir()   read-only material beside the checkout:
                                reference/ (reference numbers) and datasets/

Directories outside the checkout can be moved with environment variables:
``DRIFT_SHARED`` (the shared directory) and ``DRIFT_DATA_MIRROR`` (a local
mirror of the registered datasets).

The module also holds the atomic file writers that the rest of drift uses:
a reader never sees a half-written file, and a crash leaves the old file.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

REPO_ROOT: Path = Path(__file__).resolve().parent.parent
FIGURES_DIR: Path = REPO_ROOT / "figures"
DATA_DIR: Path = REPO_ROOT / "data"
NOTEBOOKS_DIR: Path = REPO_ROOT / "notebooks"
OUT_DIR: Path = REPO_ROOT / "out"

SHARED_ENV = "DRIFT_SHARED"
DATA_MIRROR_ENV = "DRIFT_DATA_MIRROR"


def _directory_from_env(env: str, default: Path, what: str) -> Path:
    """Return ``$env`` (when set and non-empty) or ``default``; it must be a directory.

    Raises ``FileNotFoundError`` naming the directory that was looked for and
    the environment variable that moves it.
    """
    value = os.environ.get(env, "")
    path = Path(value).expanduser() if value else default
    if not path.is_dir():
        origin = f"${env}" if value else f"the default (set ${env} to move it)"
        raise FileNotFoundError(
            f"{what} not found: {path} is not a directory; it comes from {origin}")
    return path


def shared_dir() -> Path:
    """The read-only shared directory: ``$DRIFT_SHARED`` or ``REPO_ROOT/../shared``."""
    return _directory_from_env(SHARED_ENV, REPO_ROOT.parent / "shared",
                               "shared directory (holds reference/ and datasets/)")


def reference_dir() -> Path:
    """Reference numbers: ``shared_dir()/reference`` (``pilco-matlab/``, ``bench/``)."""
    path = shared_dir() / "reference"
    if not path.is_dir():
        raise FileNotFoundError(
            f"reference directory not found: {path} is not a directory; "
            f"set ${SHARED_ENV} to a shared directory that contains reference/")
    return path


def datasets_mirror() -> Path:
    """Local mirror of the registered datasets: ``$DRIFT_DATA_MIRROR`` or ``shared_dir()/datasets``."""
    value = os.environ.get(DATA_MIRROR_ENV, "")
    if value:
        return _directory_from_env(DATA_MIRROR_ENV, Path(), "dataset mirror")
    try:
        default = shared_dir() / "datasets"
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"dataset mirror not found ({exc}); set ${DATA_MIRROR_ENV} to a mirror directory") from exc
    return _directory_from_env(DATA_MIRROR_ENV, default, "dataset mirror")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    Steps: (1) create the parent directory if needed; (2) write a temporary
    file in the same directory (same file system, so the rename is atomic),
    created with mode 0o666 less the umask like any new file; (3) flush and
    ``fsync`` it; (4) ``os.replace`` it onto ``path``. On any error the
    temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"atomic_write_bytes({path}): data must be bytes, not {type(data).__name__}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (as :func:`atomic_write_bytes`); no newline translation."""
    if not isinstance(text, str):
        raise TypeError(f"atomic_write_text({path}): text must be str, not {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))
