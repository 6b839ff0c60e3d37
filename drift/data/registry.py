"""The registry of real-car datasets, and fetching a registered file with its hash checked.

The raw logs are never committed into the project. ``data/registry.csv`` lists
every registered file once, with

=============  ===========================================================
column         meaning
=============  ===========================================================
``path``       path relative to the dataset mirror root, e.g.
               ``dart-jetracer/81_drifting_tapes_and_tiles/<file>.csv``
``bytes``      file size in bytes
``sha256``     SHA-256 of the file's bytes (hex)
``content``    ``vicon+onboard``, ``onboard-only`` or ``vicon-processed``
``surface``    floor the log was recorded on (from the dataset README)
``url``        upstream raw-file URL at the pinned commit
``license``    licence of the file
``citation``   what to cite when the file is used
=============  ===========================================================

It is generated from the dataset's ``MANIFEST.tsv`` by :func:`build_registry`
(``python -m drift data build-registry``) and committed as data.

:func:`fetch` returns a verified local copy of a registered file:

1. look for it under the mirror directory (``drift.paths.datasets_mirror()``:
   ``$DRIFT_DATA_MIRROR`` or ``../shared/datasets`` beside the checkout);
   verify its SHA-256 and return the mirror path itself (nothing is copied,
   the mirror file is only read);
2. otherwise look in the cache directory (``data/cache/``, not committed) and
   verify the copy there;
3. otherwise download the upstream URL with ``urllib`` into the cache,
   hashing while writing to a temporary file that is renamed onto the final
   name (``os.replace``) only when the hash matches.

A hash mismatch is refused with :class:`ChecksumError`, naming the file and
both hashes. Verification results are remembered in memory for the life of
the process, keyed by (resolved path, size, modification time in ns), so a
file that changes on disk is hashed again.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import io
import os
import secrets
import urllib.parse
import urllib.request
from dataclasses import dataclass, fields
from pathlib import Path

from drift import paths

REGISTRY_PATH: Path = paths.DATA_DIR / "registry.csv"
CACHE_DIR: Path = paths.DATA_DIR / "cache"

# Provenance of the DART logs, as ../shared/datasets/dart-jetracer/README.md states it.
DART_PREFIX = "dart-jetracer"
DART_REPOSITORY = "Lorenzo-Lyons/DART"
DART_COMMIT = "4b52523294ad324efcfcb7d47f50ea8cbd1f6982"
DART_SOURCE_DIR = "System_identification/Data"
DART_LICENSE = "MIT (Copyright (c) 2024 Lorenzo Lyons; keep the LICENSE file with any copy)"
DART_CITATION = ("DART: Delft's Autonomous-driving Robotic Testbed, IEEE Xplore document 10588526 "
                 "(https://ieeexplore.ieee.org/document/10588526), linked from the README of "
                 "https://github.com/Lorenzo-Lyons/DART")

# Recording surface per top-level folder, from the README's "Files and contents" table.
DART_SURFACES = {
    "10_step_input_data_rubbery_floor": "rubbery floor",
    "19_step_input_data": "lab floor",
    "29_step_input_data": "lab floor",
    "30_step_steering_data": "lab floor",
    "40_sinusoidal_steering_data": "lab floor",
    "50_tire_model_data": "lab floor",
    "80_circles_rubbery_floor": "rubbery floor",
    "81_circles_tape_and_tiles": "tape and tiles",
    "81_drifting_tapes_and_tiles": "tape and tiles",
    "83_16_april_2025_slippery_floor": "slippery floor",
    "91_free_driving_16_sept_2024": "lab floor",
}

_MANIFEST_COLUMNS = ("path", "bytes", "content", "sha256")
_CHUNK = 1 << 20


class ChecksumError(ValueError):
    """A file's SHA-256 differs from the registry's; the message names the file and both hashes."""


class FetchError(OSError):
    """A registered file is in no mirror and could not be downloaded."""


@dataclass(frozen=True)
class RegistryEntry:
    """One registered file (one row of ``data/registry.csv``; columns as the module docstring)."""

    path: str
    bytes: int
    sha256: str
    content: str
    surface: str
    url: str
    license: str
    citation: str


REGISTRY_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(RegistryEntry))


def dart_url(rel_path: str) -> str:
    """Raw GitHub URL of a DART file at the pinned commit.

    ``rel_path`` is the path inside the dataset folder (as in ``MANIFEST.tsv``);
    the upstream file is ``System_identification/Data/<rel_path>`` of
    ``Lorenzo-Lyons/DART`` at commit ``4b52523…``.
    """
    quoted = urllib.parse.quote(f"{DART_SOURCE_DIR}/{rel_path}", safe="/")
    return f"https://raw.githubusercontent.com/{DART_REPOSITORY}/{DART_COMMIT}/{quoted}"


def build_registry(manifest: str | os.PathLike[str]) -> list[RegistryEntry]:
    """Registry entries for every file listed in the DART ``MANIFEST.tsv``, in manifest order.

    The manifest is tab-separated with at least the columns ``path``, ``bytes``,
    ``content`` and ``sha256``. Each entry's path is prefixed with
    ``dart-jetracer/`` (the dataset's folder under the mirror root); the
    surface comes from :data:`DART_SURFACES` by top-level folder.

    Raises ``ValueError`` naming the manifest, line and column for a missing
    column, an empty or malformed value, an unknown folder or a repeated path.
    """
    manifest = Path(manifest)
    text = manifest.read_text(encoding="utf-8")
    reader = csv.DictReader(io.StringIO(text), delimiter="\t")
    missing = [c for c in _MANIFEST_COLUMNS if c not in (reader.fieldnames or ())]
    if missing:
        raise ValueError(f"{manifest}: missing column(s) {missing}; header is {reader.fieldnames}")
    entries: list[RegistryEntry] = []
    seen: set[str] = set()
    for line, row in enumerate(reader, start=2):
        where = f"{manifest}: line {line}"
        for column in _MANIFEST_COLUMNS:
            if not (row[column] or "").strip():
                raise ValueError(f"{where}, column '{column}': empty value")
        rel = row["path"].strip()
        if rel in seen:
            raise ValueError(f"{where}, column 'path': {rel!r} is listed twice")
        seen.add(rel)
        folder = rel.split("/", 1)[0]
        if folder not in DART_SURFACES:
            raise ValueError(f"{where}, column 'path': folder {folder!r} has no known surface "
                             f"(known: {sorted(DART_SURFACES)})")
        sha = row["sha256"].strip().lower()
        if len(sha) != 64 or any(ch not in "0123456789abcdef" for ch in sha):
            raise ValueError(f"{where}, column 'sha256': {sha!r} is not a SHA-256 hex digest")
        try:
            size = int(row["bytes"])
        except ValueError:
            raise ValueError(f"{where}, column 'bytes': {row['bytes']!r} is not an integer") from None
        entries.append(RegistryEntry(
            path=f"{DART_PREFIX}/{rel}", bytes=size, sha256=sha, content=row["content"].strip(),
            surface=DART_SURFACES[folder], url=dart_url(rel), license=DART_LICENSE,
            citation=DART_CITATION))
    if not entries:
        raise ValueError(f"{manifest}: no files listed")
    return entries


def registry_csv(entries: list[RegistryEntry]) -> str:
    """The registry as CSV text (header :data:`REGISTRY_COLUMNS`, one row per entry, ``\\n`` line ends)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(REGISTRY_COLUMNS)
    for entry in entries:
        writer.writerow([getattr(entry, name) for name in REGISTRY_COLUMNS])
    return out.getvalue()


def write_registry(entries: list[RegistryEntry], path: str | os.PathLike[str] = REGISTRY_PATH) -> Path:
    """Write the registry CSV atomically to ``path`` (default ``data/registry.csv``)."""
    return paths.atomic_write_text(path, registry_csv(entries))


def load_registry(path: str | os.PathLike[str] = REGISTRY_PATH) -> dict[str, RegistryEntry]:
    """Read a registry CSV into ``{path: entry}`` (file order kept).

    Raises ``ValueError`` naming the file, line and column for a wrong header or
    a malformed row.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset registry not found: {path}")
    reader = csv.DictReader(io.StringIO(path.read_text(encoding="utf-8")))
    if tuple(reader.fieldnames or ()) != REGISTRY_COLUMNS:
        raise ValueError(f"{path}: header {reader.fieldnames} is not {list(REGISTRY_COLUMNS)}")
    entries: dict[str, RegistryEntry] = {}
    for line, row in enumerate(reader, start=2):
        if None in row or any(v is None for v in row.values()):
            raise ValueError(f"{path}: line {line}: expected {len(REGISTRY_COLUMNS)} fields")
        try:
            size = int(row["bytes"])
        except ValueError:
            raise ValueError(f"{path}: line {line}, column 'bytes': {row['bytes']!r} "
                             f"is not an integer") from None
        entry = RegistryEntry(**{**row, "bytes": size})
        if entry.path in entries:
            raise ValueError(f"{path}: line {line}, column 'path': {entry.path!r} is listed twice")
        entries[entry.path] = entry
    return entries


def lookup(rel_path: str, registry: dict[str, RegistryEntry] | None = None) -> RegistryEntry:
    """The registry entry of ``rel_path``; ``KeyError`` with the closest registered paths if absent."""
    registry = load_registry() if registry is None else registry
    try:
        return registry[rel_path]
    except KeyError:
        close = difflib.get_close_matches(rel_path, list(registry), n=3, cutoff=0.5)
        hint = f"; did you mean {close}?" if close else ""
        raise KeyError(f"{rel_path!r} is not in the dataset registry{hint}") from None


def find_by_sha256(sha256: str, registry: dict[str, RegistryEntry] | None = None) -> RegistryEntry | None:
    """The registry entry whose file has this SHA-256, or ``None``."""
    registry = load_registry() if registry is None else registry
    for entry in registry.values():
        if entry.sha256 == sha256:
            return entry
    return None


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


# (resolved path, size, mtime_ns) -> sha256 of files already hashed by this process.
_VERIFIED: dict[tuple[str, int, int], str] = {}


def _file_sha256(path: Path) -> str:
    """SHA-256 of ``path``, remembered by (resolved path, size, mtime_ns) for this process."""
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _VERIFIED:
        _VERIFIED[key] = sha256_file(path)
    return _VERIFIED[key]


def verify(path: str | os.PathLike[str], entry: RegistryEntry) -> Path:
    """Check that ``path`` holds ``entry``'s bytes; return the path or raise :class:`ChecksumError`."""
    path = Path(path)
    actual = _file_sha256(path)
    if actual != entry.sha256:
        raise ChecksumError(f"{path} (registered as {entry.path}): sha256 is {actual}, "
                            f"the registry expects {entry.sha256}")
    return path


def _download(entry: RegistryEntry, target: Path, timeout_s: float) -> Path:
    """Download ``entry.url`` to ``target``: temp file in the same folder, hash checked, then renamed."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.part")
    digest = hashlib.sha256()
    try:
        with urllib.request.urlopen(entry.url, timeout=timeout_s) as response, open(tmp, "xb") as out:
            for chunk in iter(lambda: response.read(_CHUNK), b""):
                digest.update(chunk)
                out.write(chunk)
            out.flush()
            os.fsync(out.fileno())
        if digest.hexdigest() != entry.sha256:
            raise ChecksumError(f"download of {entry.path} from {entry.url}: sha256 is "
                                f"{digest.hexdigest()}, the registry expects {entry.sha256}; "
                                f"nothing was written")
        os.replace(tmp, target)
    except OSError as exc:
        raise FetchError(f"could not download {entry.path} from {entry.url}: {exc}") from exc
    finally:
        tmp.unlink(missing_ok=True)
    return target


def default_mirror() -> Path | None:
    """``drift.paths.datasets_mirror()``; ``None`` when the default mirror directory does not exist.

    A ``$DRIFT_DATA_MIRROR`` that names no directory is a mistake, not "no
    mirror": ``FileNotFoundError`` (from ``drift.paths``) names it.
    """
    if os.environ.get(paths.DATA_MIRROR_ENV):
        return paths.datasets_mirror()
    try:
        return paths.datasets_mirror()
    except FileNotFoundError:
        return None


def fetch(rel_path: str, *, mirror: str | os.PathLike[str] | None = None,
          cache_dir: str | os.PathLike[str] = CACHE_DIR,
          registry: dict[str, RegistryEntry] | None = None,
          download: bool = True, timeout_s: float = 60.0) -> Path:
    """Local path of the registered file ``rel_path``, its SHA-256 verified.

    Steps (module docstring): mirror (``mirror`` or :func:`default_mirror`),
    then ``cache_dir``, then a download into ``cache_dir`` (skipped when
    ``download`` is false). The mirror file is returned in place, never
    copied or modified.

    Raises ``KeyError`` for an unregistered path, ``FileNotFoundError`` for a
    mirror (argument or ``$DRIFT_DATA_MIRROR``) that is not a directory,
    :class:`ChecksumError` for a
    file whose bytes differ from the registry (mirror, cache or download), and
    :class:`FetchError` when no mirror holds the file and it cannot be
    downloaded.
    """
    entry = lookup(rel_path, registry)
    if mirror is not None and not Path(mirror).is_dir():
        raise FileNotFoundError(f"dataset mirror {mirror} is not a directory")
    mirror_dir = Path(mirror) if mirror is not None else default_mirror()
    tried = [] if mirror_dir is not None else [f"no mirror (set ${paths.DATA_MIRROR_ENV})"]
    if mirror_dir is not None:
        candidate = mirror_dir / entry.path
        if candidate.is_file():
            return verify(candidate, entry)
        tried.append(str(candidate))
    cached = Path(cache_dir) / entry.path
    if cached.is_file():
        return verify(cached, entry)
    tried.append(str(cached))
    if not download:
        raise FetchError(f"{entry.path} is not in the mirror or the cache (looked at {tried}) "
                         f"and downloading is off")
    return _download(entry, cached, timeout_s)
