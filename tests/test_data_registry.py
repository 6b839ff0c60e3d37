"""The dataset registry: generated from the manifest, and fetch() verifying every byte it hands out."""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import replace
from pathlib import Path

import pytest

from drift import paths
from drift.data import ChecksumError, FetchError, build_registry, fetch, load_registry, write_registry
from drift.data import cli
from drift.data.registry import (
    DART_COMMIT,
    REGISTRY_COLUMNS,
    REGISTRY_PATH,
    dart_url,
    lookup,
    registry_csv,
    sha256_file,
)


def _in_ci() -> bool:
    """CI run (``CI`` set to anything but '', '0', 'false'; the rule of conftest.in_ci)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


MANIFEST_HEADER = "path\tbytes\trows\tduration_s\tcontent\tsha256\tgit_blob_sha1\n"


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _manifest(tmp_path: Path, files: dict[str, bytes], content: str = "vicon+onboard") -> Path:
    lines = [f"{rel}\t{len(data)}\t1\t0.1\t{content}\t{_sha(data)}\t{'0' * 40}\n" for rel, data in files.items()]
    path = tmp_path / "MANIFEST.tsv"
    path.write_text(MANIFEST_HEADER + "".join(lines))
    return path


FILES = {
    "81_drifting_tapes_and_tiles/run a.csv": b"vicon time,vicon x\n1.0,2.0\n",
    "19_step_input_data/b.csv": b"elapsed time sensors\n0.1\n",
}


@pytest.fixture
def small(tmp_path):
    """A two-file registry with a mirror holding both files: (registry dict, mirror dir, cache dir)."""
    entries = build_registry(_manifest(tmp_path, FILES))
    mirror = tmp_path / "mirror"
    for rel, data in FILES.items():
        target = mirror / "dart-jetracer" / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return {e.path: e for e in entries}, mirror, tmp_path / "cache"


def test_build_registry_pins_url_license_citation_and_surface(tmp_path):
    entries = build_registry(_manifest(tmp_path, FILES))
    assert [e.path for e in entries] == [f"dart-jetracer/{rel}" for rel in FILES]
    drift_entry = entries[0]
    assert drift_entry.url == (
        "https://raw.githubusercontent.com/Lorenzo-Lyons/DART/4b52523294ad324efcfcb7d47f50ea8cbd1f6982/"
        "System_identification/Data/81_drifting_tapes_and_tiles/run%20a.csv")
    assert drift_entry.bytes == len(FILES["81_drifting_tapes_and_tiles/run a.csv"])
    assert drift_entry.surface == "tape and tiles" and entries[1].surface == "lab floor"
    assert drift_entry.license.startswith("MIT") and "10588526" in drift_entry.citation
    path = write_registry(entries, tmp_path / "registry.csv")
    assert list(load_registry(path).values()) == entries


def _set_field(text: str, *, line: int, field: int, value: str) -> str:
    lines = text.splitlines(keepends=True)
    cells = lines[line].rstrip("\n").split("\t")
    cells[field] = value
    lines[line] = "\t".join(cells) + "\n"
    return "".join(lines)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("sha256", "sha"), "missing column"),
    (lambda t: t.replace("81_drifting", "99_unknown"), "no known surface"),
    (lambda t: t + t.splitlines(keepends=True)[1], "listed twice"),
    (lambda t: _set_field(t, line=1, field=1, value="ten"), "not an integer"),
    (lambda t: _set_field(t, line=2, field=4, value=""), "empty value"),
    (lambda t: t.replace(_sha(FILES["19_step_input_data/b.csv"]), "abc"), "not a SHA-256"),
    (lambda t: t.splitlines(keepends=True)[0], "no files listed"),
])
def test_build_registry_refuses_a_bad_manifest(tmp_path, edit, message):
    path = _manifest(tmp_path, FILES)
    path.write_text(edit(path.read_text()))
    with pytest.raises(ValueError, match=message):
        build_registry(path)


def test_committed_registry_is_well_formed():
    reg = load_registry()
    assert len(reg) == 95
    for entry in reg.values():
        assert entry.path.startswith("dart-jetracer/")
        assert entry.url == dart_url(entry.path.removeprefix("dart-jetracer/"))
        assert f"/{DART_COMMIT}/System_identification/Data/" in entry.url
        assert len(entry.sha256) == 64 and entry.bytes > 0
        assert entry.content in {"vicon+onboard", "onboard-only", "vicon-processed"}
    assert REGISTRY_PATH.read_text().splitlines()[0] == ",".join(REGISTRY_COLUMNS)


def _mirror_or_skip() -> Path:
    try:
        mirror = paths.datasets_mirror()
    except FileNotFoundError as exc:
        if _in_ci():
            pytest.fail(f"CI needs the dataset mirror: {exc}")
        pytest.skip(f"dataset mirror not available: {exc}")
    return mirror


def test_committed_registry_is_what_the_manifest_generates():
    manifest = _mirror_or_skip() / "dart-jetracer" / "MANIFEST.tsv"
    assert registry_csv(build_registry(manifest)) == REGISTRY_PATH.read_text()


def test_every_registered_file_in_the_mirror_verifies():
    mirror = _mirror_or_skip()
    reg = load_registry()
    for rel, entry in reg.items():
        path = fetch(rel, mirror=mirror, download=False)
        assert path == mirror / rel and path.stat().st_size == entry.bytes


def test_fetch_returns_the_mirror_file_in_place(small):
    reg, mirror, cache = small
    rel = "dart-jetracer/81_drifting_tapes_and_tiles/run a.csv"
    before = (mirror / rel).stat().st_mtime_ns
    assert fetch(rel, mirror=mirror, cache_dir=cache, registry=reg) == mirror / rel
    assert not cache.exists()  # nothing copied
    assert (mirror / rel).stat().st_mtime_ns == before


def test_fetch_refuses_a_corrupted_mirror_file_naming_both_hashes(small):
    reg, mirror, cache = small
    rel = "dart-jetracer/19_step_input_data/b.csv"
    bad = b"elapsed time sensors\n0.2\n"
    (mirror / rel).write_bytes(bad)
    with pytest.raises(ChecksumError) as info:
        fetch(rel, mirror=mirror, cache_dir=cache, registry=reg, download=False)
    message = str(info.value)
    assert rel in message and _sha(bad) in message and reg[rel].sha256 in message


def test_verification_is_redone_when_the_file_changes(small):
    reg, mirror, cache = small
    rel = "dart-jetracer/19_step_input_data/b.csv"
    assert fetch(rel, mirror=mirror, registry=reg) == mirror / rel
    path = mirror / rel
    path.write_bytes(b"elapsed time sensors\n0.9\n")  # same size, new content
    os.utime(path, ns=(time.time_ns(), path.stat().st_mtime_ns + 1_000_000))
    with pytest.raises(ChecksumError):
        fetch(rel, mirror=mirror, registry=reg)


def test_fetch_downloads_into_the_cache_atomically_and_reuses_it(small, tmp_path):
    reg, _, cache = small
    rel = "dart-jetracer/81_drifting_tapes_and_tiles/run a.csv"
    upstream = tmp_path / "upstream.csv"
    upstream.write_bytes(FILES["81_drifting_tapes_and_tiles/run a.csv"])
    reg = {**reg, rel: replace(reg[rel], url=upstream.as_uri())}
    empty_mirror = tmp_path / "empty"
    empty_mirror.mkdir()
    got = fetch(rel, mirror=empty_mirror, cache_dir=cache, registry=reg)
    assert got == cache / rel and sha256_file(got) == reg[rel].sha256
    assert [p.name for p in got.parent.iterdir()] == [got.name]  # no temporary file left
    upstream.unlink()
    assert fetch(rel, mirror=empty_mirror, cache_dir=cache, registry=reg, download=False) == got


def test_a_download_with_the_wrong_hash_writes_nothing(small, tmp_path):
    reg, _, cache = small
    rel = "dart-jetracer/19_step_input_data/b.csv"
    upstream = tmp_path / "tampered.csv"
    upstream.write_bytes(b"tampered\n")
    reg = {**reg, rel: replace(reg[rel], url=upstream.as_uri())}
    empty_mirror = tmp_path / "empty"
    empty_mirror.mkdir()
    with pytest.raises(ChecksumError, match=_sha(b"tampered\n")):
        fetch(rel, mirror=empty_mirror, cache_dir=cache, registry=reg)
    assert not (cache / rel).exists()
    assert not any(p.is_file() for p in cache.rglob("*"))


def test_fetch_failures_name_what_was_tried(small, tmp_path):
    reg, _, cache = small
    rel = "dart-jetracer/19_step_input_data/b.csv"
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FetchError, match="downloading is off"):
        fetch(rel, mirror=empty, cache_dir=cache, registry=reg, download=False)
    reg = {**reg, rel: replace(reg[rel], url=(tmp_path / "absent.csv").as_uri())}
    with pytest.raises(FetchError, match="could not download"):
        fetch(rel, mirror=empty, cache_dir=cache, registry=reg)
    with pytest.raises(KeyError, match="did you mean"):
        lookup("dart-jetracer/19_step_input_data/c.csv", reg)
    with pytest.raises(FileNotFoundError, match="not a directory"):
        fetch(rel, mirror=tmp_path / "nowhere", registry=reg)


def test_an_unset_mirror_variable_falls_back_but_a_wrong_one_is_an_error(small, monkeypatch, tmp_path):
    reg, _, cache = small
    rel = "dart-jetracer/19_step_input_data/b.csv"
    monkeypatch.setenv(paths.DATA_MIRROR_ENV, str(tmp_path / "no-such-mirror"))
    with pytest.raises(FileNotFoundError, match=paths.DATA_MIRROR_ENV):
        fetch(rel, cache_dir=cache, registry=reg, download=False)


def test_cli_select_patterns():
    names = ["dart-jetracer/81_drifting_tapes_and_tiles/a.csv", "dart-jetracer/19_step_input_data/b.csv"]
    assert cli.select(names, ["drifting"]) == names[:1]
    assert cli.select(names, ["dart-jetracer/1?_*"]) == names[1:]
    assert cli.select(names, ["*.csv"]) == names
    assert cli.select(names, ["nothing"]) == []


def test_cli_fetch_and_list(capsys):
    mirror = _mirror_or_skip()
    from drift.__main__ import main
    assert main(["data", "fetch", "drifting", "--mirror", str(mirror), "--no-download"]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 files verified" in out
    assert main(["data", "fetch", "no-such-file", "--no-download"]) == 2
    assert main(["data", "list", "--mirror", str(mirror)]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert listing[0].startswith("95 registered files")
    assert sum(line.startswith("mirror") for line in listing) == 95
