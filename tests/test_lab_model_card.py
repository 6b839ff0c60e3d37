"""The model card (issue 27): each parameter of a model with its unit and the equation it enters,
so that an owner can map a car's published parameters onto the model's."""

from drift.lab.model_io import model_card
from drift.simcar.second_car import nominal_model
from drift.vehicle.params import EQUATIONS, VehicleParams


def test_every_base_parameter_names_the_equation_it_enters():
    assert set(EQUATIONS) == {s.name for s in VehicleParams.specs()}
    assert all(EQUATIONS.values())


def test_the_card_lists_every_parameter_with_its_unit_equation_and_plausible_range():
    model = nominal_model().with_effect("brake_reverse")
    card = model_card(model, "Model card: my car")
    assert card.startswith("# Model card: my car")
    rows = {line.split(" | ")[0].lstrip("| "): line for line in card.splitlines()
            if line.startswith("| ") and not line.startswith("| ---")}
    for spec in VehicleParams.specs():
        assert f" {spec.unit} | " in rows[spec.name], spec.name
    # the first mapping of the issue: the motor's back-EMF scales with throttle, drag does not
    assert "no resistance when coasting" in rows["motor_force"]
    for e in model.effects:
        assert f"## Effect `{e.name}`" in card
        for p in e.effect.params:
            assert rows[p.name].count(" | ") >= 4, p.name
    assert "[0.2, 3]" in rows["brake_ratio"] and "0.15 m g" in rows["c_roll"]
