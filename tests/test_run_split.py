"""The end-to-end split of a car learning run (``python -m drift.tools.run_split``)."""

import importlib

from drift.tools import run_split


def test_the_split_times_every_part_and_puts_the_code_back():
    before = {(m, a): getattr(importlib.import_module(m), a.split(".")[-1]) if "." not in a else None
              for _, m, a, _ in run_split.PARTS}
    total, seconds, calls = run_split.split(0, 1, H=20, opt_iter=2, max_points=60, n_basis=10,
                                            n_eval=2)
    # one update: one GP fit, one optimisation, one prediction; 1 + 1 training and 2 x 2
    # evaluation executions
    assert calls["dynamics GP fits"] == 1 and calls["policy optimisation (L-BFGS)"] == 1
    assert calls["predictions of the updated policies"] == 1
    assert calls["Σc executions (training and evaluation)"] == 2 + 2 * 2
    assert calls["J + dJ/dp roll-outs"] >= 2
    top = sum(s for label, s in seconds.items()
              if label in {p[0] for p in run_split.PARTS if p[3] is None}
              or label == "predictions of the updated policies")
    assert 0 < top <= total
    assert seconds["J + dJ/dp roll-outs"] <= seconds["policy optimisation (L-BFGS)"]
    for (m, a), f in before.items():
        if f is not None:
            assert getattr(importlib.import_module(m), a) is f
    text = run_split.table(total, seconds, calls, updates=1)
    assert "| **one learning run** |" in text and "of which: J + dJ/dp roll-outs" in text
