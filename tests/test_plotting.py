"""Figures and tables are written reproducibly: the same figure gives the same bytes."""

import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from drift.plotting import save_figure


def test_the_same_figure_writes_the_same_pdf_and_png(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [1, 0, 2])
    first = [p.read_bytes() for p in save_figure(fig, tmp_path / "a", "fig")]
    time.sleep(1.1)                       # a creation date would now differ
    second = [p.read_bytes() for p in save_figure(fig, tmp_path / "b", "fig")]
    plt.close(fig)
    assert [len(b) > 0 for b in first] == [True, True]
    assert first == second
