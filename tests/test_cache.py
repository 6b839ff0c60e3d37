"""The result cache (drift.cache): computed once, read back, keyed by code and parameters."""

from __future__ import annotations

import pytest

from drift import cache


@pytest.fixture
def stores(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    return tmp_path


def test_computed_once_then_read_back(stores):
    calls = []
    compute = lambda: calls.append(1) or {"value": len(calls)}
    assert cache.cached("t", {"a": 1}, compute) == {"value": 1}
    assert cache.cached("t", {"a": 1}, compute) == {"value": 1}
    assert cache.cached("t", {"a": 2}, compute) == {"value": 2}      # other parameters
    assert len(calls) == 2
    assert len(list((stores / "cache").glob("t-*.pkl"))) == 2


def test_stores_are_separate_and_off_disables(stores, monkeypatch):
    calls = []
    compute = lambda: calls.append(1) or len(calls)
    cache.cached("t", {}, compute, store="results")
    assert list((stores / "results").glob("t-*.pkl")) and not (stores / "cache").exists()
    cache.cached("t", {}, compute, store="results")
    assert len(calls) == 1
    monkeypatch.setenv("DRIFT_CACHE", "off")
    cache.cached("t", {}, compute, store="results")
    assert len(calls) == 2
    with pytest.raises(ValueError, match="store"):
        monkeypatch.setenv("DRIFT_CACHE", str(stores / "cache"))
        cache.cached("t", {}, compute, store="elsewhere")


def test_depends_scopes_the_code_version():
    assert cache.code_version(("mm",)) != cache.code_version(("gp",))
    assert cache.code_version(("mm", "gp")) == cache.code_version(("gp", "mm"))
    assert cache.code_version(("mm",)) != cache.code_version()
    assert cache.key("t", {}, ("mm",)) != cache.key("t", {}, ("gp",))
    with pytest.raises(FileNotFoundError, match="no_such_module"):
        cache.code_version(("no_such_module.py",))


def test_a_failed_computation_stores_nothing(stores):
    def boom():
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        cache.cached("t", {}, boom)
    d = stores / "cache"
    assert not d.exists() or not any(d.iterdir())
    assert cache.cached("t", {}, lambda: 5) == 5
