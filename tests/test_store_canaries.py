"""The committed results against today's code.

* Committed results are data files (no pickle under ``data/``) of today's numerics versions.
* The canaries (``data/results/canary/``: one small result per study at smoke size) recompute to
  the same bits: a change that alters a study's numbers fails here, with what to do.
* A refactor of ``drift/mm`` that changes every byte of its source but no number keeps the keys
  of the committed results and their numbers (so it costs no recomputation).
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from drift import cache
from drift.paths import DATA_DIR


def test_committed_results_are_data_of_todays_numerics():
    pickles = [p for p in DATA_DIR.rglob("*.pkl") if "cache" not in p.relative_to(DATA_DIR).parts]
    assert not pickles, f"pickles under data/: {pickles[:3]}"
    bad = [e for e in cache.scan(DATA_DIR / "results") if e.status != "ok"]
    assert not bad, ("data/results/ holds files that are not results of today's numerics "
                     "versions (`python -m drift results check`); after a NUMERICS bump run "
                     "`make results` and commit its results in their place:\n"
                     + "\n".join(f"{e.status} {e.path.name}: {e.why}" for e in bad[:10]))


@pytest.mark.parametrize("name", sorted(cache.STUDIES))
def test_the_canaries_recompute_to_the_same_bits(name):
    s = cache.study(name)
    assert s.canaries, f"study {name!r} declares no canary"
    module = cache.STUDIES[name].split(":")[0]
    paths = cache.canary_files(name)
    missing = [p.name for p in paths if not p.is_file()]
    assert not missing, (
        f"no committed canary {missing} for study {name!r} at NUMERICS {s.numerics!r} (its "
        f"canary parameters or numerics version changed): if the numbers are meant to change, "
        f"bump NUMERICS in {module}, run `python -m drift results canaries --name {name}` "
        f"and `make results`")
    for check in cache.verify(paths):
        assert not check.skipped, check.skipped
        assert check.ok, (
            f"today's code changes the results of study {name!r} ({check.path.name}):\n  "
            + "\n  ".join(check.differences)
            + f"\nIf that is meant: bump NUMERICS in {module}, run `python -m drift results "
              f"canaries --name {name}` and `make results` (docs/results-store.md).")


PRODUCE = textwrap.dedent("""
    import sys
    from drift import cache
    s = cache.study("oned_alg1")
    p = s.canaries[0]
    with cache.stores_off():
        value = s.compute(p)
    print(cache.write_file(sys.argv[1], s.name, p, s.numerics, s.encode(value)).name)
    print(cache.code_version(s.depends))
""")


@pytest.mark.slow          # two fresh compilations of the kernel: minutes
def test_a_bit_identical_refactor_of_the_kernel_keeps_keys_and_numbers(tmp_path):
    """``drift/mm`` re-emitted from its syntax tree (every comment gone, every line laid out
    anew: the same program) computes the same bits under the same key. Both packages are fresh
    copies (no compiled caches), so that both compile alike."""
    package = Path(cache.__file__).resolve().parent
    skip = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc")

    def produce(label, refactor):
        root = tmp_path / label
        shutil.copytree(package, root / "drift", ignore=skip)
        if refactor:
            for path in (root / "drift" / "mm").glob("*.py"):
                path.write_text(ast.unparse(ast.parse(path.read_text())) + "\n")
        env = {**os.environ, "PYTHONPATH": str(root), "DRIFT_CACHE": "off"}
        out = subprocess.run([sys.executable, "-c", PRODUCE, str(root / "out")], env=env,
                             cwd=root, capture_output=True, text=True, check=True)
        file_name, code = out.stdout.split()
        return cache.read_file(root / "out" / file_name), code

    before, code_before = produce("before", refactor=False)
    after, code_after = produce("after", refactor=True)
    assert code_before != code_after                       # the kernel's source did change
    assert before["key"] == after["key"]                   # the committed result is still found
    assert cache.differences(after["data"], before["data"]) == []      # the same bits
