"""The README's recomputation time of the car results is the one their stored results recorded
(figures/table_car_compute.csv, written by notebooks/sigma_c_sensitivity.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_states_the_car_recomputation_time_of_the_table():
    table = pd.read_csv(ROOT / "figures" / "table_car_compute.csv")
    total = table[table["study"] == "all car results"].iloc[0]
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"recomputing the car results takes about ([0-9.]+) h of two processes "
                  r"\(([0-9]+) results\)", text)
    assert m, "the README must state the car results' recomputation time (see figures/table_car_compute.md)"
    assert float(m.group(1)) == round(float(total["two at a time (h)"]), 1)
    assert int(m.group(2)) == int(total["results"])
