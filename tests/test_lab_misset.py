"""Acceptance cases "mis-set, not missing": an effect the model has, with a wrong parameter.

The truth is Σs with one of its own effects' parameters changed (the lab issue's examples: the
motor curve, the combined-slip weight); the nominal model is Σs at its defaults, so nothing is
missing. The lab must rank the ``refit:<effect>`` candidate first, adopt it by the same rule as a
missing effect, and recover the parameter within 15 % (the acceptance suite's tolerance).
"""

from __future__ import annotations

import numpy as np
import pytest

from drift.lab.confusion import CANDIDATES
from drift.lab.generate import hidden_effect_dataset
from drift.lab.rank import MISSET, misset_candidates, rank_effects
from drift.vehicle import EFFECTS, sigma_s

SIZE = {"n_train": 3, "n_heldout": 2, "duration_s": 20.0}
RANK = {"fit_params": ("tire_d_rear", "motor_force"), "horizon": 5, "n_boot": 100}


@pytest.mark.parametrize("effect, parameter, value", [
    ("motor_curve", "v_free", 4.0),
    ("combined_slip", "slip_weight", 1.5),
])
def test_a_misset_parameter_is_found_refitted_and_recovered(effect, parameter, value):
    g = hidden_effect_dataset({effect: {parameter: value}}, seed=0, **SIZE)
    assert g.oracle_model.effect(effect).values[parameter] == value
    r = rank_effects(sigma_s(), g.train, g.heldout, ["latency", "motor_deadband"], misset=True,
                     rng=np.random.default_rng(0), **RANK)
    assert r.adopted == MISSET + effect, r.verdict
    assert r.table.iloc[0]["effect"] == MISSET + effect
    fitted = r.fits[MISSET + effect].values[f"{effect}.{parameter}"]
    assert abs(fitted - value) < 0.15 * value, (fitted, r.verdict)


def test_misset_candidates_name_the_models_own_effects_with_parameters():
    assert misset_candidates(sigma_s()) == [MISSET + n for n in sigma_s().effect_names]
    assert misset_candidates(sigma_s(), exclude=["motor_curve"]) == [
        MISSET + "rolling_resistance", MISSET + "combined_slip"]
    g = hidden_effect_dataset({}, seed=0, n_train=1, n_heldout=1, duration_s=3.0)
    with pytest.raises(ValueError, match="not an effect of the model"):
        rank_effects(sigma_s(), g.train, g.heldout, [MISSET + "latency"])


def test_the_confusion_sweep_ranks_a_fixed_candidate_list():
    # the stored cases (NUMERICS 1) were ranked against these, in this order; a new library
    # effect must not enter the sweep unless NUMERICS is bumped
    assert set(CANDIDATES) <= set(EFFECTS)
    assert list(CANDIDATES) == [n for n in EFFECTS if n in CANDIDATES]
