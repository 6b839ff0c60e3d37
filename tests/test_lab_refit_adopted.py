"""The greedy loop re-fits the adopted effects jointly with every later round (issue 27).

As forward stepwise regression re-fits the terms already in when it adds one, the parameters of an
effect adopted in round ``i`` are re-fitted with the base ones and every hypothesis of rounds
``i + 1, ...`` (:func:`drift.lab.rank.greedy`'s ``refit_adopted``, default True;
``drift diagnose --no-refit-adopted`` keeps the values as adopted). The end-to-end case (a latency
adopted while the brake was missing) is ``tests/test_lab_second_car_verdict.py``; these check the
rule itself without fitting, the command's flag and the result store's key.
"""

from types import SimpleNamespace

import pytest

from drift.lab.fit import DEFAULT_BASE
from drift.lab.rank import MISSET, REFERENCE, greedy
from drift.lab.store import loop_key_options
from drift.vehicle import sigma_s


def recording_rank(order):
    """A ``rank`` for :func:`greedy` that adopts the effects of ``order`` one per round, without
    fitting, and records the ``fit_params`` of every round."""
    seen = []

    def rank(model, train, heldout, candidates=None, *, misset=(), **options):
        seen.append(tuple(options["fit_params"]))
        name = order[len(seen) - 1] if len(seen) <= len(order) else None
        if name is None:
            return SimpleNamespace(model=model, adopted=None, fits={})
        if name.startswith(MISSET):
            fitted = model       # a re-fit of the model's own effect: the same effects
        else:
            fitted = model.with_effect(name)
        return SimpleNamespace(model=model, adopted=name,
                               fits={name: SimpleNamespace(model=fitted), REFERENCE: None})

    return rank, seen


@pytest.mark.parametrize("refit", [True, False])
def test_the_adopted_effects_parameters_join_the_later_rounds_fit(refit):
    rank, seen = recording_rank(["servo_lag", f"{MISSET}motor_curve", "latency"])
    nominal = sigma_s()
    kw = {} if refit else {"refit_adopted": False}
    h = greedy(nominal, [], [], ["servo_lag", "latency", "motor_deadband",
                                 f"{MISSET}motor_curve"], max_rounds=4, rank=rank,
               fit_params=DEFAULT_BASE, **kw)
    assert h.adopted == ("servo_lag", f"{MISSET}motor_curve", "latency")
    assert len(seen) == 4 and seen[0] == DEFAULT_BASE
    servo = tuple(f"servo_lag.{p.name}" for p in nominal.with_effect("servo_lag")
                  .effect("servo_lag").effect.params)
    motor = tuple(f"motor_curve.{p.name}" for p in nominal.effect("motor_curve").effect.params)
    latency = ("latency.delay",)
    if refit:        # the default: each round re-fits what the earlier rounds adopted
        assert seen[1:] == [DEFAULT_BASE + servo, DEFAULT_BASE + servo + motor,
                            DEFAULT_BASE + servo + motor + latency]
    else:            # --no-refit-adopted: the base parameters alone, every round
        assert seen == [DEFAULT_BASE] * 4


def test_the_command_re_fits_the_adopted_effects_unless_told_not_to():
    import argparse

    from drift.lab.cli import add_arguments, options_of

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plain = parser.parse_args(["a.csv", "--greedy"])
    assert plain.refit_adopted is True
    assert options_of(plain, None, DEFAULT_BASE).refit_adopted is True
    off = parser.parse_args(["a.csv", "--greedy", "--no-refit-adopted"])
    assert options_of(off, None, DEFAULT_BASE).refit_adopted is False
    assert "--no-refit-adopted" in parser.format_help()


def test_the_loop_key_names_the_joint_re_fit_only_where_it_changes_the_loop():
    """At False (the loop before the rule) the key is the one the loops stored before it have;
    with one round the re-fit changes nothing and is not in the key."""
    base = {"fit_params": list(DEFAULT_BASE), "max_rounds": 3}
    assert loop_key_options({**base, "refit_adopted": False}) == base
    assert loop_key_options(base) == {**base, "refit_adopted": True}
    assert loop_key_options({**base, "refit_adopted": True}) == {**base, "refit_adopted": True}
    assert loop_key_options({"max_rounds": 1}) == {"max_rounds": 1}
    assert loop_key_options({}) == {"refit_adopted": True}           # greedy's 4 rounds
