"""Fig 1: the framework Σs -> Σc -> Σrw (paper §IV), drawn with the modules that implement it.

The drawing is annotated with every run of Algorithm 1 on the car as the table gives them
(``figures/table_fig08_costs``, written by ``notebooks/fig08_alg1_car.py``), so that every number
on the figure is a number of a table, and no run is picked.
"""

from __future__ import annotations

import textwrap

import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch, Rectangle

#: (key, title, the module lines) of the three boxes, left to right
BOXES = (
    ("s", r"$\Sigma_s$: simple model", ("drift.vehicle.sigma_s_world", "optimal control: drift.ocp",
                                        "RBF fit of π*: drift.ocp.rbf_init")),
    ("c", r"$\Sigma_c$: complex simulator", ("drift.vehicle.sigma_c", "PILCO: drift.pilco",
                                             "moment matching: drift.mm")),
    ("rw", r"$\Sigma_{rw}$", ("live-car protocol: drift.logs.LiveCar",
                                              "logs: drift.logs.convert",
                                              "PILCO, prior mean: the Σc GP")),
)
BOX_W, BOX_H, GAP, Y0 = 3.4, 1.6, 2.2, 1.2


def annotation(table) -> str:
    """The lines under the drawing for ``table_fig08_costs`` (a DataFrame, one row per run): every
    run, none picked."""
    runs = list(table.itertuples(index=False))
    col = {c: i for i, c in enumerate(table.columns)}
    get = lambda r, c: r[col[c]]
    better = sum(float(get(r, "final policy on Σrw")) < float(get(r, "Σc policy on Σrw")) for r in runs)
    stopped = sum(str(get(r, "stopped by ε")) == "True" for r in runs)
    items = [f"run {get(r, 'run')}: {get(r, 'Σrw episodes')} Σrw episodes "
                     f"({float(get(r, 'Σrw seconds')):.1f} s), {get(r, 're-plannings')} re-planning(s), "
                     f"cost {float(get(r, 'Σc policy on Σrw')):.1f} → {float(get(r, 'final policy on Σrw')):.1f}"
             for r in runs]
    each = "\n".join("; ".join(items[i:i + 3]) for i in range(0, len(items), 3))
    return (f"{len(runs)} runs of Algorithm 1 with Σrw, a simulator calibrated to real logs, as the car "
            f"(table_fig08_costs), total Σrw cost with the Σc policy → with the final one (means of "
            f"evaluated episodes):\n{each}.\n"
            f"The final policy is cheaper in {better} of {len(runs)} runs; {stopped} of {len(runs)} "
            f"stopped by ‖π_new − π‖ < ε.")


def draw_framework(table=None, rw_world: str = "simulator calibrated to real logs"):
    """Fig 1: three boxes and the transfers between them; ``table``: ``table_fig08_costs`` for
    the annotation (none: no annotation); ``rw_world``: what Σrw is here, the Σrw box's heading
    (the paper's Σrw is the real world).
    Returns ``(fig, boxes)``, ``boxes`` the list of ``(frame, text)`` pairs, each text meant to
    fit inside its frame: a box's patch, or the gap between two boxes for a transfer's label
    (:func:`overflowing` checks them)."""
    width = 3 * BOX_W + 2 * GAP
    fig, ax = plt.subplots(figsize=(12, 3.5 if table is None else 4.3))
    ax.set_xlim(-0.1, width + 0.1)
    ax.set_ylim(0, 3.5)
    ax.axis("off")
    boxes = []
    for i, (key, title, lines) in enumerate(BOXES):
        x = i * (BOX_W + GAP)
        patch = FancyBboxPatch((x, Y0), BOX_W, BOX_H, boxstyle="round,pad=0.06",
                               fc="#fee6ce" if key == "rw" else "#eff3ff", ec="k")
        ax.add_patch(patch)
        if key == "rw":              # the heading says what Σrw is here; the paper's is the real car
            title = title + ":\n" + "\n".join(textwrap.wrap(rw_world, 34))
            lines = lines + ("(the paper's Σrw: the real car)",)
        body = "\n".join(lines)
        text = ax.text(x + BOX_W / 2, Y0 + BOX_H / 2, f"{title}\n{body}", ha="center",
                       va="center", fontsize=8.5, linespacing=1.4)
        boxes.append((patch, text))

    def arrow(x0, x1, y, label, above):
        ax.add_patch(FancyArrowPatch((x0, y), (x1, y), arrowstyle="-|>", mutation_scale=18, lw=1.6))
        text = ax.text((x0 + x1) / 2, y + (0.1 if above else -0.1), label, ha="center",
                       va="bottom" if above else "top", fontsize=8, linespacing=1.3)
        lo, hi = min(x0, x1), max(x0, x1)
        gap = Rectangle((lo, 0.0), hi - lo, 3.5, fill=False, lw=0, visible=False)
        ax.add_patch(gap)
        boxes.append((gap, text))

    left_c, right_c = BOX_W + GAP, 2 * BOX_W + GAP
    arrow(BOX_W + 0.12, left_c - 0.12, Y0 + BOX_H / 2,
          "π*: the optimal-\ncontrol policy as an\nRBF network (l. 2–3)", above=True)
    arrow(right_c + 0.12, right_c + GAP - 0.12, Y0 + BOX_H - 0.35,
          "forward transfer:\nπ and the Σc GP\n(TransferDynamics)", above=True)
    arrow(right_c + GAP - 0.12, right_c + 0.12, Y0 + 0.35,
          "reverse transfer:\nΣrw data mixed by\np_rw, eqs 1–5\n(MixedDynamics)", above=False)
    if table is not None:
        ax.text(width / 2, 0.2, annotation(table), ha="center", va="top", fontsize=7.5,
                style="italic", linespacing=1.4)
    ax.set_title("Fig 1: the framework (paper §IV, Algorithm 1) and the modules that implement it",
                 fontsize=9)
    return fig, boxes


def overflowing(fig, boxes) -> list[str]:
    """The first lines of the texts of ``boxes`` (:func:`draw_framework`) that do not fit inside
    their frame, measured on the drawn figure."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    out = []
    for patch, text in boxes:
        outer, inner = patch.get_window_extent(renderer), text.get_window_extent(renderer)
        if not (outer.x0 <= inner.x0 and inner.x1 <= outer.x1 and outer.y0 <= inner.y0
                and inner.y1 <= outer.y1):
            out.append(text.get_text().splitlines()[0])
    return out
