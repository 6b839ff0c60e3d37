"""The result store (drift.cache): data files keyed by study, parameters and numerics version."""

from __future__ import annotations

import io
import json
import pickle

import numpy as np
import pytest

from drift import cache


@pytest.fixture
def stores(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    return tmp_path


def counting_study(store="cache", numerics="1", **kw):
    calls = []

    def compute(params):
        calls.append(params)
        return {"value": len(calls), "x": np.arange(3.0) * len(calls)}

    s = cache.Study("t", numerics, lambda v: v, lambda tree: tree, compute=compute, store=store, **kw)
    return s, calls


def test_computed_once_then_read_back_as_data(stores):
    s, calls = counting_study()
    first = s.get({"a": 1})
    again = s.get({"a": 1})
    assert again["value"] == first["value"] == 1
    np.testing.assert_array_equal(again["x"], first["x"])
    assert s.get({"a": 2})["value"] == 2                           # other parameters
    assert len(calls) == 2
    files = sorted(p.suffix for p in (stores / "cache").iterdir())
    assert files == [".json", ".json", ".npz", ".npz"]             # no pickle


def test_stores_are_separate_and_off_disables(stores, monkeypatch):
    s, calls = counting_study(store="results")
    s.get({})
    assert list((stores / "results").glob("t-*.json")) and not (stores / "cache").exists()
    s.get({})
    assert len(calls) == 1
    monkeypatch.setenv("DRIFT_CACHE", "off")
    s.get({})
    assert len(calls) == 2
    monkeypatch.setenv("DRIFT_CACHE", str(stores / "cache"))
    with pytest.raises(ValueError, match="store"):
        counting_study(store="elsewhere")[0].get({})


def test_the_key_is_name_params_and_numerics_not_the_code(monkeypatch):
    k = cache.key("t", {"a": 1, "b": (1, 2)}, "1")
    assert k == cache.key("t", {"b": [1, 2], "a": np.int64(1)}, "1")    # canonical parameters
    assert k != cache.key("t", {"a": 1, "b": (1, 2)}, "2")              # numerics version
    assert k != cache.key("u", {"a": 1, "b": (1, 2)}, "1")
    assert k != cache.key("t", {"a": 2, "b": (1, 2)}, "1")
    # the source code is not part of the key: hashing it is never even asked for
    monkeypatch.setattr(cache, "code_version", lambda *a: pytest.fail("the key hashed the code"))
    assert cache.key("t", {"a": 1, "b": (1, 2)}, "1") == k
    with pytest.raises(TypeError, match="params.c"):
        cache.key("t", {"c": object()}, "1")
    with pytest.raises(TypeError, match="non-finite"):
        cache.key("t", {"c": float("nan")}, "1")


def test_a_new_numerics_version_recomputes(stores):
    s1, calls = counting_study(numerics="1")
    s1.get({})
    s2 = cache.Study("t", "2", s1.encode, s1.decode, compute=s1.compute, store="cache")
    s2.get({})
    assert len(calls) == 2


def test_a_failed_computation_stores_nothing(stores):
    def boom(params):
        raise RuntimeError("interrupted")

    s = cache.Study("t", "1", lambda v: v, lambda t: t, compute=boom)
    with pytest.raises(RuntimeError):
        s.get({})
    d = stores / "cache"
    assert not d.exists() or not any(d.iterdir())
    assert s.get({}, lambda: 5) == 5


def test_data_trees_round_trip_and_refuse_objects():
    value = {"f": [1.5, float("nan"), float("inf"), -float("inf")], "i": 3, "b": True, "n": None,
             "s": "Σrw", "a": np.arange(6).reshape(2, 3), "same": np.arange(6).reshape(2, 3),
             "t": (1, (2, 3)), "np": np.float64(0.25), "nb": np.bool_(False)}
    tree, arrays = cache.to_tree(value)
    assert len(arrays) == 1                             # identical arrays are stored once
    text = json.dumps(tree, allow_nan=False)            # strict JSON
    back = cache.decode_tree(json.loads(text), arrays)
    assert back["t"] == [1, [2, 3]] and back["np"] == 0.25 and back["nb"] is False
    assert np.isnan(back["f"][1]) and back["f"][2:] == [np.inf, -np.inf]
    assert cache.differences(back, cache.decode_tree(tree, arrays)) == []
    for bad in (object(), {1: 2}, {"$array": "a0"}, np.array([object()])):
        with pytest.raises(TypeError):
            cache.to_tree({"x": bad})


def test_differences_bit_for_bit_or_within_a_tolerance():
    a = {"x": np.array([1.0, np.nan]), "y": 2.0, "z": [1, "a"]}
    b = {"x": np.array([1.0 + 1e-15, np.nan]), "y": 2.0, "z": [1, "a"]}
    assert cache.differences(a, a) == []
    assert any("arrays differ" in d for d in cache.differences(a, b))
    assert cache.differences(a, b, rtol=1e-12) == []
    assert cache.differences(a, {**a, "z": [1, "b"]}) == [".z[1]: 'a' against 'b'"]
    assert cache.differences(a, {"x": a["x"]})[0].startswith(".: keys ['y', 'z']")


def test_loading_never_unpickles(stores):
    """An npz holding an object array (which only a pickle can hold) is refused, not loaded."""
    s, calls = counting_study()
    s.get({})
    npz = next((stores / "cache").glob("t-*.npz"))
    buf = io.BytesIO()
    np.savez(buf, a0=np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    npz.write_bytes(buf.getvalue())
    meta_path = npz.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    import hashlib
    meta["arrays"]["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()   # a consistent fake
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(cache.BadResultFile, match="plain arrays"):
        cache.read_file(meta_path)
    with pytest.warns(cache.ResultStoreWarning):
        assert s.get({})["value"] == 2
    meta_path.write_bytes(pickle.dumps({"format": cache.FORMAT}))
    with pytest.raises(cache.BadResultFile, match="JSON"):
        cache.read_file(meta_path)
