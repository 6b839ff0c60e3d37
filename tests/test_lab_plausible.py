"""A re-fit that leaves the plausible range is a symptom, not an answer (issue 27).

Each effect parameter has a plausible range (``drift effects`` lists it); a candidate whose fitted
values leave it, or that moves a base parameter more than ``BASE_FACTOR`` from the model's value
where the re-fit alone did not, is flagged a stand-in and never adopted.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from drift.lab.rank import BASE_FACTOR, greedy, implausible, rank_effects
from drift.logs import convert
from drift.simcar.second_car import drive, nominal_model, record
from drift.vehicle import EFFECTS, Param
from drift.vehicle.effects import Latency


def _fit(model, **values):
    return SimpleNamespace(model=model, values=values)


def test_every_plausible_range_holds_the_default_inside_the_bounds():
    car = nominal_model().params
    for name, effect in EFFECTS.items():
        ranges = effect.plausible(car)
        for p in effect.params:
            lo, hi = ranges[p.name]
            assert p.lower <= lo < hi <= p.upper, (name, p.name)
    with pytest.raises(ValueError, match="plausible range"):
        Param("x", "-", 0.5, 0.0, 1.0, "a value", plausible=(0.6, 0.9))


def test_the_resistance_stand_in_of_the_issue_is_named_with_its_reasons():
    """The values the issue reports for ``refit:rolling_resistance`` on the real second car."""
    model = nominal_model()
    refit = model.with_effect("rolling_resistance", c_roll=4.9, v_roll=5.0, c_drag=0.75)
    force = model.params.motor_force
    res = _fit(refit, motor_force=2.2 * force, **{"rolling_resistance.c_roll": 4.9,
                                                  "rolling_resistance.v_roll": 5.0,
                                                  "rolling_resistance.c_drag": 0.75})
    reasons = implausible(res, _fit(model, motor_force=1.1 * force), model)
    text = "; ".join(reasons)
    assert len(reasons) == 4, text
    assert "c_roll = 4.9 N outside its plausible range [0, 3.83]" in text     # 0.15 m g, 2.6 kg
    assert "v_roll = 5 m/s outside its plausible range [0.01, 1] (at its upper bound)" in text
    assert "c_drag = 0.75" in text and "motor_force" in text and "2.20x" in text
    # the re-fit alone moved the motor force as far: not the candidate's doing
    assert not any("motor_force" in r for r in
                   implausible(res, _fit(model, motor_force=2.1 * force), model))
    # physical values: no reason
    ok = _fit(model.with_effect("latency", delay=0.09), motor_force=1.2 * force,
              **{"latency.delay": 0.09})
    assert implausible(ok, _fit(model, motor_force=force), model) == []
    assert BASE_FACTOR == 2.0


class NarrowLatency(Latency):
    """A latency whose plausible range excludes the hidden 0.1 s (a stand-in by construction)."""

    name = "narrow_latency"
    params = (Param("delay", "s", 0.02, 0.0, 1.0, "time from command to actuation",
                    plausible=(0.0, 0.03)),)


@pytest.fixture(scope="module")
def logs():
    truth = nominal_model().with_effect("latency", delay=0.1)
    out = []
    for i in range(2):
        rng = np.random.default_rng(40 + i)
        out.append(convert(record(drive(truth, rng, duration_s=10.0), rng)).data)
    return out


OPTIONS = dict(fit_params=("motor_force",), horizon=5, n_boot=50,
               fit_options={"n_starts": 1, "max_nfev": 8, "stride": 10})


def test_a_candidate_outside_its_plausible_range_is_not_adopted_and_the_verdict_says_why(logs):
    r = rank_effects(nominal_model(), logs[:1], logs[1:], [NarrowLatency()], **OPTIONS)
    row = r.table.set_index("effect").loc["narrow_latency"]
    assert row["error_drop"] >= 0.10 and row["delta_bic"] < 0     # it would pass ...
    assert not row["plausible"] and not row["passes"]              # ... but it is a stand-in
    assert "narrow_latency.delay" in row["stand_in"] and "[0, 0.03]" in row["stand_in"]
    assert r.adopted is None
    assert "stand-in for an effect the model lacks): narrow_latency (drop" in r.verdict
    # the greedy loop adopts the physical one instead, never the stand-in
    h = greedy(nominal_model(), logs[:1], logs[1:], [NarrowLatency(), "latency"], max_rounds=2,
               **OPTIONS)
    assert h.adopted[:1] == ("latency",) and "narrow_latency" not in h.adopted
    assert bool(h.rankings[0].table.set_index("effect").loc["latency", "plausible"])
