"""The result store on bad files: damaged, foreign and half-written files are reported, moved to
quarantine/ and recomputed; stale temporary files of killed writers are removed."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from drift import cache


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def make_study(calls):
    def compute(params):
        calls.append(1)
        return {"n": len(calls), "x": np.linspace(0.0, 1.0, 50)}

    return cache.Study("t", "1", lambda v: v, lambda tree: {"n": tree["n"], "x": tree["x"]},
                       compute=compute, store="cache")


def stored(store):
    return next(store.glob("t-*.json")), next(store.glob("t-*.npz"))


def damage_truncated_npz(json_path, npz_path):
    npz_path.write_bytes(npz_path.read_bytes()[:40])


def damage_flipped_byte(json_path, npz_path):
    blob = bytearray(npz_path.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    npz_path.write_bytes(bytes(blob))


def damage_missing_npz(json_path, npz_path):
    npz_path.unlink()


def damage_truncated_json(json_path, npz_path):
    json_path.write_bytes(json_path.read_bytes()[:25])


def foreign_pickle(json_path, npz_path):
    json_path.write_bytes(pickle.dumps({"n": 99}))


def foreign_schema(json_path, npz_path):
    meta = json.loads(json_path.read_text())
    json_path.write_text(json.dumps({**meta, "schema": 99}))


def foreign_other_result(json_path, npz_path):
    meta = json.loads(json_path.read_text())
    json_path.write_text(json.dumps({**meta, "key": "0" * 24}))


def foreign_data(json_path, npz_path):
    meta = json.loads(json_path.read_text())
    json_path.write_text(json.dumps({**meta, "data": {"unexpected": 1}}))


BAD = [damage_truncated_npz, damage_flipped_byte, damage_missing_npz, damage_truncated_json,
       foreign_pickle, foreign_schema, foreign_other_result, foreign_data]


@pytest.mark.parametrize("spoil", BAD, ids=[f.__name__ for f in BAD])
def test_a_bad_file_is_reported_moved_aside_and_recomputed(store, spoil):
    calls = []
    s = make_study(calls)
    s.get({})
    json_path, npz_path = stored(store)
    spoil(json_path, npz_path)
    with pytest.warns(cache.ResultStoreWarning, match=json_path.name):
        assert s.get({})["n"] == 2                                  # recomputed
    moved = sorted(p.name for p in (store / "quarantine").iterdir())
    assert moved and all(m.startswith(json_path.stem) for m in moved)
    assert s.get({})["n"] == 2 and len(calls) == 2                  # and stored again, readable
    assert cache.read_file(json_path)["data"]["n"] == 2


def test_scan_classifies_the_files_of_a_store(store):
    calls = []
    s = make_study(calls)
    s.get({"a": 1})
    s.get({"a": 2})
    (store / "old.pkl").write_bytes(pickle.dumps(1))
    (store / "notes.txt").write_text("x")
    j2 = cache.write_file(store, "t", {"a": 3}, "1", {"n": 0, "x": np.zeros(2)})
    damage_truncated_json(j2, None)
    orphan = cache.write_file(store, "t", {"a": 4}, "1", {"n": 0, "x": np.ones(2)})
    orphan.unlink()
    status = sorted(e.status for e in cache.scan(store))
    assert status == ["bad", "foreign", "ok", "ok", "orphan", "pickle"]


def test_stale_temporary_files_are_removed_live_ones_kept(store):
    store.mkdir(parents=True)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        of_dead = store / f".t-x.json.{dead.pid}.ab12.tmp"
        of_live = store / f".t-y.json.{live.pid}.cd34.tmp"
        old = store / ".t-z.json.f00d.tmp"                          # no pid (another writer's)
        young = store / ".t-w.json.beef.tmp"
        for p in (of_dead, of_live, old, young):
            p.write_bytes(b"partial")
        stamp = time.time() - 2 * cache.STALE_TMP_S
        os.utime(old, (stamp, stamp))
        removed = cache.remove_stale_tmp(store)
        assert sorted(removed) == sorted([of_dead, old])
        assert of_live.exists() and young.exists()
    finally:
        live.kill()
        live.wait()


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from drift import cache

    ready = sys.argv[1]
    real = cache._write_chunks

    def first_chunk_then_hang(handle, data, chunk=1 << 16):
        handle.write(data[:chunk])
        handle.flush()
        open(ready, "w").close()
        time.sleep(120)

    cache._write_chunks = first_chunk_then_hang
    s = cache.Study("t", "1", lambda v: v, lambda t: t, store="cache",
                    compute=lambda p: {"x": np.random.default_rng(0).standard_normal(200_000)})
    s.get({})
""")


def test_a_writer_killed_mid_write_leaves_no_result_and_its_tmp_is_cleaned(store, tmp_path):
    ready = tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(ready)], env=os.environ.copy())
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert proc.poll() is None, "the writer exited before it started writing"
            assert time.monotonic() < deadline, "the writer did not start writing"
            time.sleep(0.05)
        tmps = list(store.glob(".*.tmp"))
        assert len(tmps) == 1 and tmps[0].stat().st_size > 0          # half-written, mid-write
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not list(store.glob("t-*"))                               # nothing readable was left
    calls = []
    s = cache.Study("t", "1", lambda v: v, lambda t: t, store="cache",
                    compute=lambda p: calls.append(1) or {"x": np.zeros(3)})
    np.testing.assert_array_equal(s.get({})["x"], np.zeros(3))       # recomputed
    assert calls == [1]
    assert not list(store.glob(".*.tmp"))                            # the killed writer's tmp: gone
