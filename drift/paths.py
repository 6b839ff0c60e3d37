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
a reader never sees a half-written file, and a crash leaves the old file;
:func:`atomic_write_files` replaces several files as one unit, and
:func:`fresh_output_directory` a whole run's output directory.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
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


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, tmp: Path | None = None,
                       write=None) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    ``tmp``: the temporary file's path (default ``.<name>.<random>.tmp`` beside ``path``);
    ``write(handle, data)``: how the bytes are written (default ``handle.write``).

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
    if tmp is None:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as handle:
            (handle.write if write is None else lambda b: write(handle, b))(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    record_written(path)
    return path


#: when set, the file to which :func:`record_written` appends every path written (the notebook
#: runner sets it for each notebook, so it knows what each one wrote: ``figures/outputs.csv``)
WRITTEN_ENV = "DRIFT_WRITTEN"


def record_written(path: str | os.PathLike[str]) -> None:
    """Append ``path`` (absolute) to the file ``$DRIFT_WRITTEN`` names, when it is set."""
    log = os.environ.get(WRITTEN_ENV)
    if log:
        with open(log, "a", encoding="utf-8") as handle:
            handle.write(f"{Path(path).resolve()}\n")


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (as :func:`atomic_write_bytes`); no newline translation."""
    if not isinstance(text, str):
        raise TypeError(f"atomic_write_text({path}): text must be str, not {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_files(files: Mapping[str | os.PathLike[str], bytes]) -> list[Path]:
    """Write several files as one unit: every target is replaced, or none is; returns the paths.

    Steps: (1) write and ``fsync`` a temporary file beside each target (a full disk or an
    unwritable directory fails here, before any target changes); (2) keep a hard link (or a
    copy) of each existing target; (3) ``os.replace`` each temporary file onto its target; on
    an error (a target that is a directory, say) the targets already replaced are put back
    from step 2 (or removed when they did not exist) and the error is raised; (4) remove the
    step-2 links. Only a crash inside step 3 can leave a mixed set; a reader that must know
    checks a hash one file holds of the other (:func:`drift.logs.read_tidy` does).
    """
    import shutil

    targets = [Path(p) for p in files]
    if len(set(targets)) != len(targets):
        raise ValueError(f"atomic_write_files: a target repeats: {[str(p) for p in targets]}")
    temps: list[Path] = []
    backups: dict[Path, Path | None] = {}
    done: list[Path] = []
    try:
        for path, data in zip(targets, files.values()):                              # 1
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise TypeError(f"atomic_write_files({path}): data must be bytes")
            tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
                temps.append(tmp)
                with os.fdopen(fd, "wb") as handle:
                    handle.write(data)
                    handle.flush()
                    os.fsync(handle.fileno())
            except OSError as exc:      # name the file asked for, not the temporary one
                raise type(exc)(exc.errno, exc.strerror, str(path)) from None
        for path in targets:                                                          # 2
            backups[path] = None
            if path.is_file():
                keep = path.with_name(f".{path.name}.{secrets.token_hex(6)}.keep")
                try:
                    os.link(path, keep)
                except OSError:
                    shutil.copy2(path, keep)
                backups[path] = keep
        for path, tmp in zip(targets, temps):                                         # 3
            os.replace(tmp, path)
            done.append(path)
    except BaseException:
        for path in done:
            if backups.get(path) is not None:
                os.replace(backups.pop(path), path)
            else:
                path.unlink(missing_ok=True)
        for tmp in temps:
            tmp.unlink(missing_ok=True)
        for keep in backups.values():
            if keep is not None:
                keep.unlink(missing_ok=True)
        raise
    for keep in backups.values():                                                     # 4
        if keep is not None:
            keep.unlink(missing_ok=True)
    return targets


MANIFEST_NAME = "manifest.json"


def write_manifest(directory: str | os.PathLike[str], command: str) -> Path:
    """Write ``directory/manifest.json``: ``command`` and the SHA-256 of every file below it."""
    import hashlib
    import json

    directory = Path(directory)
    files = {p.relative_to(directory).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(directory.rglob("*")) if p.is_file() and p.name != MANIFEST_NAME}
    return atomic_write_text(directory / MANIFEST_NAME,
                             json.dumps({"command": command, "files": files}, indent=1) + "\n")


def manifest_lists(directory: str | os.PathLike[str], command: str) -> bool:
    """Whether ``directory`` is what :func:`write_manifest` described for ``command``: its
    manifest names that command and the directory holds no file the manifest does not list."""
    import json

    directory = Path(directory)
    try:
        manifest = json.loads((directory / MANIFEST_NAME).read_text(encoding="utf-8"))
        listed = {Path(name).parts[0] for name in manifest["files"]} | {MANIFEST_NAME}
        return manifest["command"] == command and {p.name for p in directory.iterdir()} <= listed
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return False


@contextmanager
def fresh_output_directory(target: str | os.PathLike[str], previous: Callable[[Path], bool],
                           what: str, *, force: bool = False,
                           inputs: Sequence[str | os.PathLike[str]] = ()) -> Iterator[Path]:
    """A run's output directory written as one unit.

    Yields a new empty directory beside ``target``; the caller writes every output there.
    When the block ends without an error the directory takes ``target``'s place: a previous
    ``target`` is renamed aside, the new one renamed in, the old one removed. On an error the
    new directory is removed and ``target`` is left as it was. So a reader never sees new
    files mixed with old ones, and a failed run leaves no partial output.

    ``target`` may be absent, empty, or a previous output of the command (``previous(target)``
    says so; ``what`` names the command in messages); any other directory raises
    ``FileExistsError`` naming it, unless ``force`` (then it is replaced: its old contents are
    removed). Whatever ``force`` says, a directory that holds one of ``inputs`` is refused
    (``ValueError``), and so is a ``target`` that is a file (``NotADirectoryError``) or one
    that another run is writing now (``FileExistsError``: the run's work directory is locked).
    These errors, and one creating the directory, are raised before the block runs. The work
    directories that killed runs into ``target`` left (SIGKILL: no cleanup ran) are removed.
    """
    import errno
    import shutil

    target = Path(target)
    if target.exists() and not target.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a directory", str(target))
    if target.is_dir():
        root = target.resolve()
        for p in inputs:
            if root in Path(p).resolve().parents:
                raise ValueError(f"{target}: the output directory holds the input {p}, which "
                                 f"would be replaced; choose another output directory")
        if any(target.iterdir()) and not previous(target) and not force:
            raise FileExistsError(errno.EEXIST, f"is not empty and not a previous output of "
                                                f"{what}; choose another directory or pass "
                                                f"--force to replace it", str(target))
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fresh, lock = _locked_work_directory(target)
    except OSError as exc:              # name the directory asked for, not the temporary one
        raise type(exc)(exc.errno, f"cannot create the output directory ({exc.strerror})",
                        str(target)) from None
    try:
        _remove_leftovers(target, fresh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(fresh, 0o777 & ~umask)             # as a plain mkdir would make it
        yield fresh
        old = None
        if target.is_dir():
            old = target.with_name(f".{target.name}.{secrets.token_hex(6)}.old")
            os.replace(target, old)
        os.replace(fresh, target)
    except BaseException:
        shutil.rmtree(fresh, ignore_errors=True)
        raise
    finally:
        os.close(lock)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _locked_work_directory(target: Path) -> tuple[Path, int]:
    """A new hidden directory ``.NAME.*.new`` beside ``target`` and an open descriptor of it that
    holds an exclusive ``flock``: while the run lives, the lock says the directory is in use
    (the kernel drops it when the process ends, however it ends)."""
    import fcntl
    import tempfile

    while True:                         # again when another run took it for a leftover first
        fresh = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".new", dir=target.parent))
        try:
            fd = os.open(fresh, os.O_RDONLY)
        except FileNotFoundError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        except OSError:                 # a file system without locks: the run goes on unlocked
            return fresh, fd
        try:
            if os.stat(fresh).st_ino == os.fstat(fd).st_ino:
                return fresh, fd
        except FileNotFoundError:
            pass
        os.close(fd)


def _remove_leftovers(target: Path, fresh: Path) -> None:
    """Remove the work directories of runs into ``target`` that were killed (SIGKILL, a power
    cut: no cleanup ran), known by their unheld lock, and the previous outputs a finished run
    had still to remove; ``FileExistsError`` when another run is writing ``target`` now."""
    import errno
    import fcntl
    import glob
    import shutil

    for p in target.parent.glob(f".{glob.escape(target.name)}.*.new"):
        if p == fresh or not p.is_dir():
            continue
        try:
            fd = os.open(p, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FileExistsError(errno.EBUSY, "another run is writing this output directory now "
                                               "(wait for it, or choose another directory)",
                                  str(target)) from None
        except OSError:                 # no locks here: whose it is cannot be told, so it stays
            pass
        else:
            shutil.rmtree(p, ignore_errors=True)
        finally:
            os.close(fd)
    if target.is_dir():                 # a finished run's replaced output, not yet removed
        for p in target.parent.glob(f".{glob.escape(target.name)}.*.old"):
            shutil.rmtree(p, ignore_errors=True)


def describe_os_error(exc: OSError) -> str:
    """One line for a failed file operation: ``PATH: problem`` (e.g. ``out: Permission denied``)."""
    where = exc.filename if exc.filename is not None else ""
    problem = exc.strerror or (exc.args[0] if exc.args else type(exc).__name__)
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    return f"{where}: {problem}" if where else str(problem)
