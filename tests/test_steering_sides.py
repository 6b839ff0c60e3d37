"""``steering_sides``: which way a car steers while it turns fast."""

import numpy as np
import pytest

from drift.studies.car_metrics import steering_sides


def test_shares_of_a_known_sequence():
    r = np.array([2.0, 2.0, -2.0, -2.0, 0.5, 3.0])
    delta = np.array([0.3, -0.2, -0.4, 0.01, 0.9, 0.2])
    out = steering_sides(delta, r, r_min=1.5, threshold=0.05)
    # fast samples: 0, 1, 2, 3, 5 -> into: 0, 2, 5; counter: 1; near zero: 3 (the slow one left out)
    assert out == {"samples": 5, "into": 3 / 5, "counter": 1 / 5, "near zero": 1 / 5}


def test_no_fast_samples_and_bad_shapes():
    assert steering_sides([0.1], [0.2])["samples"] == 0
    with pytest.raises(ValueError, match="one shape"):
        steering_sides([0.1, 0.2], [2.0])
