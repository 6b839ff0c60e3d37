"""The car in the "real world": Σrw and its calibration to the real DART logs.

The simulated car and its sensors, and :func:`sigma_rw` (the world that stands in
for the real car), are :mod:`drift.simcar`; their names are re-exported here.

* :mod:`drift.realworld.calibrate`: :func:`calibrate_sigma_rw`, the fit of Σrw to
  the real DART logs (split by whole file, validated per state and horizon).
  Its result is committed as ``data/calibration/sigma_rw.json``
  (``sigma_rw("data/calibration/sigma_rw.json")``), written by
  ``notebooks/sigma_rw_calibration.py``: a simulator calibrated to real logs,
  not the car.
"""

from drift.simcar.car import (SIGMA_RW_EFFECTS, FrameStepper, RunInfo, SimulatedCar, sigma_rw,
                              sigma_rw_car)
from drift.simcar.sensors import HIGH, LOW, SENSOR_PRESETS, SensorModel, get_sensor

__all__ = ["SIGMA_RW_EFFECTS", "FrameStepper", "RunInfo", "SimulatedCar", "sigma_rw",
           "sigma_rw_car", "HIGH", "LOW", "SENSOR_PRESETS", "SensorModel", "get_sensor",
           "resolve_calibration"]


def resolve_calibration(calibration: str | None) -> tuple[str | None, str]:
    """A notebook's ``calibration`` parameter as ``(file or None, one-line description)``:
    ``"default"`` is the committed ``data/calibration/sigma_rw.json`` when it exists (else the
    uncalibrated placeholder, None); a path or None is kept."""
    from pathlib import Path

    from drift.paths import DATA_DIR

    if calibration == "default":
        path = DATA_DIR / "calibration" / "sigma_rw.json"
        calibration = str(path) if path.is_file() else None
    if calibration:
        return calibration, f"Σrw: calibrated to the real DART logs ({Path(calibration).name})"
    return None, "Σrw: UNCALIBRATED placeholder (effect defaults): not fitted to the real logs"
