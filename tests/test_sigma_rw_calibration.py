"""The committed Σrw calibration (``data/calibration/sigma_rw.json``, written by
``notebooks/sigma_rw_calibration.py``): it loads into ``sigma_rw``, its values are within bounds,
its provenance names registered files with their sha256, and the steady-drift claim the notebook
asserts holds when recomputed from the file.

The steady-drift check needs the dataset mirror; it is skipped without one, except under CI.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from drift.data import FetchError, load_registry
from drift.paths import DATA_DIR
from drift.realworld.calibrate import (
    STEADY_CLAIMS,
    STEADY_TOLERANCE,
    default_split,
    is_drift_run,
    load_logs,
    steady_drift,
)
from drift.simcar import SIGMA_RW_EFFECTS, sigma_rw

PATH = DATA_DIR / "calibration" / "sigma_rw.json"


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false")


@pytest.fixture(scope="module")
def written():
    with open(PATH, encoding="utf-8") as f:
        return json.load(f)


def test_the_calibration_loads_into_sigma_rw_with_every_parameter(written):
    world = sigma_rw(PATH)
    assert world.model.effect_names == SIGMA_RW_EFFECTS
    params = world.model.parameters()
    assert set(written["parameters"]) == set(params)
    for name, value in written["parameters"].items():
        assert params[name] == pytest.approx(value, rel=1e-12), name
    assert set(world.process_noise) >= {"vx", "vy", "r", "omega"}
    assert all(np.isfinite(v) and v > 0 for v in world.process_noise.values())


def test_values_and_intervals_are_within_the_parameter_bounds(written):
    specs = sigma_rw(PATH).model.parameter_specs()
    for name, value in written["parameters"].items():
        assert specs[name].lower <= value <= specs[name].upper, name
    fitted = written["source"]["fitted"]
    assert fitted, "no fitted parameter recorded"
    for key, row in fitted.items():
        stage, name = key.split(":", 1)
        assert stage in ("grip", "drift floor"), key
        assert specs[name].lower <= row["value"] <= specs[name].upper, key
        assert row["lower95"] <= row["value"] <= row["upper95"], key
    # the drift-floor stage's values are the ones Σrw holds
    for key, row in fitted.items():
        stage, name = key.split(":", 1)
        if stage == "drift floor":
            assert written["parameters"][name] == pytest.approx(row["value"], rel=1e-12), key
    assert written["parameters"]["friction_change.mu_scale"] < 1.0   # a low-friction drift floor


def test_provenance_names_registered_files_with_their_sha256_split_by_file(written):
    reg = load_registry()
    files = written["source"]["files"]
    train_paths, validation_paths = default_split()
    assert [f["path"] for f in files] == train_paths + validation_paths
    for f in files:
        assert f["path"] in reg, f["path"]
        assert f["sha256"] == reg[f["path"]].sha256, f["path"]
        assert f["role"] in ("train", "validation")
    roles = {f["path"]: f["role"] for f in files}
    assert sum(is_drift_run(p) and r == "train" for p, r in roles.items()) == 1
    assert sum(is_drift_run(p) and r == "validation" for p, r in roles.items()) == 1
    assert written["source"]["horizon"]["grip"]["k_fit"] >= 10


def test_steady_drift_of_the_committed_calibration_is_within_the_claimed_tolerance(written):
    """Recomputed: Σrw from the file, driven by the drift runs' logged commands (what the
    notebook asserts: the quantities in STEADY_CLAIMS, within 15 % for both runs)."""
    drifts = [p for p in default_split()[0] + default_split()[1] if is_drift_run(p)]
    try:
        logs = load_logs(drifts)
    except (FetchError, FileNotFoundError) as exc:
        if _in_ci():
            pytest.fail(f"CI needs the dataset mirror: {exc}")
        pytest.skip(f"dataset mirror not available: {exc}")
    table = steady_drift(sigma_rw(PATH).model, logs)
    assert len(table) == 2 * 5
    claimed = table[table.quantity.isin(STEADY_CLAIMS)]
    assert len(claimed) == 2 * len(STEADY_CLAIMS)
    bad = claimed[claimed.rel_error.abs() > STEADY_TOLERANCE]
    assert bad.empty, bad.to_string()
    # the file's own record agrees with the recomputation
    recorded = {(r["file"], r["quantity"]): r["simulated"] for r in written["source"]["steady_drift"]}
    for r in table.itertuples():
        assert r.simulated == pytest.approx(recorded[(r.file, r.quantity)], rel=1e-6, abs=1e-9)


def test_bad_calibration_input_is_refused_by_name():
    from drift.realworld.calibrate import calibrate_sigma_rw

    with pytest.raises(KeyError, match="not a registered"):
        calibrate_sigma_rw({"dart-jetracer/nope.csv": None}, {"x": None})
    with pytest.raises(ValueError, match="non-empty"):
        calibrate_sigma_rw({}, {})
    rel = default_split()[0][0]
    frame = pd.DataFrame({"t": [0.0]})
    with pytest.raises(ValueError, match="in both train and validation"):
        calibrate_sigma_rw({rel: frame}, {rel: frame})
    with pytest.raises(TypeError, match="tidy DataFrame"):
        calibrate_sigma_rw({rel: [1, 2]}, {default_split()[1][0]: frame})


def test_the_calibrated_simulated_car_runs_and_its_log_converts():
    """The simulated car over the committed Σrw (RK4 at its 2.5 ms inner step) records a log the
    adapter reads, labelled as generated."""
    from drift.logs import convert
    from drift.simcar import sigma_rw_car

    car = sigma_rw_car(np.random.default_rng(0), PATH)
    raw = car.run(lambda x: (-1.0, 1.0), steps=20)
    tidy = convert(raw).data
    assert "generated by Σrw simulator" in car.last_run.source
    assert len(tidy) == 21 and np.isfinite(tidy[["vx", "vy", "r", "omega"]].to_numpy()).all()
    assert tidy.omega.iloc[-1] > 10.0        # full throttle spins the wheels up within 1 s
