"""Shared test fixtures and the ``slow`` marker.

Tests marked ``@pytest.mark.slow`` are skipped unless pytest runs with
``--run-slow`` (``make test-full``). Reference numbers come from the shared
directory beside the checkout (``drift.paths.reference_dir()``); when it is
missing a test that needs it is skipped on a developer's machine and fails
under CI (environment variable ``CI`` set), where it must always be present.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from drift import paths


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow (make test-full)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow (make test-full)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def in_ci() -> bool:
    """True when the environment variable ``CI`` is set to anything but '', '0' or 'false'."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


# The property tests (hypothesis) explore new inputs on every local run; under CI they draw the same
# examples every time (derandomize), so that a submission's verdict does not depend on chance.
from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("ci", derandomize=True, database=None)
if in_ci():
    _hypothesis_settings.load_profile("ci")


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """The reference directory (``../shared/reference``); skip without it, fail without it in CI."""
    try:
        return paths.reference_dir()
    except FileNotFoundError as exc:
        if in_ci():
            pytest.fail(f"reference numbers are required in CI: {exc}")
        pytest.skip(str(exc))


def _read_json(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"reference file not found: {path}")
    return json.loads(path.read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def load_reference(reference_dir):
    """``load_reference(name)``: parsed JSON of ``reference/pilco-matlab/<name>.json`` (a fresh copy per call)."""
    def load(name: str):
        return _read_json(reference_dir / "pilco-matlab" / f"{name}.json")
    return load


@pytest.fixture(scope="session")
def bench_reference(reference_dir):
    """Parsed ``reference/bench/bench_car.json`` (shared by the session's tests: do not modify it)."""
    return _read_json(reference_dir / "bench" / "bench_car.json")


@pytest.fixture(scope="session", autouse=True)
def _isolated_result_stores(tmp_path_factory):
    """Tests (and the notebooks they execute) never read or write the repository's result
    stores: both point into a fresh temporary directory for the whole session."""
    root = tmp_path_factory.mktemp("stores")
    saved = {k: os.environ.get(k) for k in ("DRIFT_CACHE", "DRIFT_RESULTS")}
    os.environ["DRIFT_CACHE"] = str(root / "cache")
    os.environ["DRIFT_RESULTS"] = str(root / "results")
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
