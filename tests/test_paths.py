"""drift.paths: the repository layout, the shared-directory lookups and the atomic writers."""

from __future__ import annotations

import os
import stat

import pytest

from drift import paths


def test_repo_root_is_the_checkout():
    assert (paths.REPO_ROOT / "pyproject.toml").is_file()
    assert (paths.REPO_ROOT / "drift" / "paths.py").is_file()
    assert paths.NOTEBOOKS_DIR == paths.REPO_ROOT / "notebooks"
    assert paths.FIGURES_DIR == paths.REPO_ROOT / "figures"
    assert paths.DATA_DIR == paths.REPO_ROOT / "data"


def test_shared_dir_follows_the_environment(tmp_path, monkeypatch):
    (tmp_path / "reference").mkdir()
    (tmp_path / "datasets").mkdir()
    monkeypatch.setenv("DRIFT_SHARED", str(tmp_path))
    monkeypatch.delenv("DRIFT_DATA_MIRROR", raising=False)
    assert paths.shared_dir() == tmp_path
    assert paths.reference_dir() == tmp_path / "reference"
    assert paths.datasets_mirror() == tmp_path / "datasets"
    mirror = tmp_path / "mirror"
    mirror.mkdir()
    monkeypatch.setenv("DRIFT_DATA_MIRROR", str(mirror))
    assert paths.datasets_mirror() == mirror


def test_shared_dir_default_is_beside_the_checkout(monkeypatch):
    monkeypatch.delenv("DRIFT_SHARED", raising=False)
    default = paths.REPO_ROOT.parent / "shared"
    if default.is_dir():
        assert paths.shared_dir() == default
    else:
        with pytest.raises(FileNotFoundError, match="DRIFT_SHARED"):
            paths.shared_dir()


def test_missing_directories_name_the_variable_to_set(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_SHARED", str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match="DRIFT_SHARED"):
        paths.shared_dir()
    with pytest.raises(FileNotFoundError, match="DRIFT_SHARED"):
        paths.reference_dir()
    monkeypatch.delenv("DRIFT_DATA_MIRROR", raising=False)
    with pytest.raises(FileNotFoundError, match="DRIFT_DATA_MIRROR"):
        paths.datasets_mirror()
    monkeypatch.setenv("DRIFT_SHARED", str(tmp_path))  # exists, but holds no reference/
    with pytest.raises(FileNotFoundError, match="reference"):
        paths.reference_dir()
    monkeypatch.setenv("DRIFT_DATA_MIRROR", str(tmp_path / "no-mirror"))
    with pytest.raises(FileNotFoundError, match="DRIFT_DATA_MIRROR"):
        paths.datasets_mirror()


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    assert paths.atomic_write_text(target, "first\r\n") == target
    assert target.read_bytes() == b"first\r\n"  # no newline translation
    paths.atomic_write_bytes(target, b"\x00second")
    assert target.read_bytes() == b"\x00second"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.txt"
    paths.atomic_write_text(target, "old")
    with pytest.raises(TypeError, match="bytes"):
        paths.atomic_write_bytes(target, "not bytes")
    with pytest.raises(UnicodeEncodeError):
        paths.atomic_write_text(target, "\udcff", encoding="utf-8")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
