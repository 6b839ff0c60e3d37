"""Drawing Fig 4 (the eight stages of Algorithm 1 on the 1-D domain) from an :class:`Alg1Result`."""

from __future__ import annotations

import numpy as np
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from drift.domains import oned
from drift.pilco import moment_dynamics, transitions
from drift.plotting import MIX_COLOR, REAL_COLOR, SIM_COLOR, SIMULATED_RW_NOTE
from drift.studies.oned import fig4_panels

X_SLICE = 1.5      # the state (dimensionless) at which the GP is drawn against u
U_GRID = np.linspace(-1.0, 1.0, 201)


def _gp_slice(model):
    X = np.column_stack([np.full_like(U_GRID, X_SLICE), U_GRID])
    mean, var = model.predict(X)
    return mean[:, 0] / oned.DT, np.sqrt(np.maximum(var[:, 0], 0)) / oned.DT


def _mixed_slice(sim_model, rw_model, mixing):
    dyn = moment_dynamics(sim_model, rw_model=rw_model, **mixing)
    mean, sd, p = [], [], []
    for u in U_GRID:
        m = np.array([X_SLICE, u])
        M, S, _, _ = dyn.moments(m, np.zeros((2, 2)))
        mean.append(M[0])
        sd.append(np.sqrt(max(S[0, 0], 0.0)))
        p.append(dyn.p_rw(m, np.zeros((2, 2))))
    return np.array(mean) / oned.DT, np.array(sd) / oned.DT, np.array(p)


def _data(ax, episodes, color, label, **style):
    X, Y = transitions(episodes)
    kw = dict(marker=".", ls="", ms=2.5, color=color, alpha=0.6)
    kw.update(style)
    ax.plot(X[:, 1], Y[:, 0] / oned.DT, label=label, **kw)


def _panel(ax, title, mean, sd, color, world):
    ax.fill_between(U_GRID, mean - 2 * sd, mean + 2 * sd, color=color, alpha=0.2, lw=0)
    ax.plot(U_GRID, mean, color=color, lw=1.5)
    ax.plot(U_GRID, oned.velocity(U_GRID, world.a, world.b), "k--", lw=0.8)
    ax.set_title(title, loc="left")
    ax.set_xlim(-1, 1)
    return float(np.max(mean + 2 * sd))          # the band's top: the shared y range holds it


def _numbers(ax, u0, cost, how):
    """u0 and the cost of the panel's policy, bottom right, on a white box."""
    text = how if u0 is None else f"u0 = {u0:+.2f}, cost {cost:.1f}\n{how}"
    ax.text(0.98, 0.03, text, transform=ax.transAxes, ha="right", va="bottom", fontsize=7,
            bbox=dict(boxstyle="round,pad=0.25", fc="white", ec="0.7", alpha=0.9))
    if u0 is not None:
        ax.axvline(u0, color="0.35", lw=0.8, ls=":")


def draw_fig4(result, cfg, numbers: dict):
    """Eight panels a-h: the GP (or mixed) prediction of x_dot against u at x = 1.5, with data.

    (a, b) Σc before and after learning; (c, d) the first Σrw visit (forward transfer); (e, f) the
    re-planning in Σc that first chose u0 > 0 (numbered when it was not the first): (e) the mixed
    model it starts from, with the data it has, (f) after it, with the Σc episode of the
    re-planned policy marked; p_rw(u) of (e) and (f) in the strips below them; (g, h) the Σrw
    visit that followed it. ``numbers``: :func:`drift.studies.oned.fig4_numbers` (u0, cost and
    what the cost is, per panel), written on each panel, u0 also as a dotted line."""
    sim, real = oned.sim_world(), oned.real_world()
    st = fig4_panels(result)
    s4, rw_stages, k = st["s4"], st["rw"], st["k"]
    rp = st["replans"][k]
    fig = plt.figure(figsize=(11, 6.4))
    grid = fig.add_gridspec(3, 4, height_ratios=[1, 1, 0.34], hspace=0.5, wspace=0.2)
    axes = [fig.add_subplot(grid[r, c]) for r in range(2) for c in range(4)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
        ax.sharey(axes[0])
    strips = [fig.add_subplot(grid[2, c], sharex=axes[0]) for c in range(2)]
    # a, b: Σc
    m, s = _gp_slice(s4.run.iterations[0].model)
    _panel(axes[0], "(a) Σc, random actions", m, s, SIM_COLOR, sim)
    _data(axes[0], s4.run.episodes[:1], SIM_COLOR, "Σc data")
    m, s = _gp_slice(s4.run.model)
    _panel(axes[1], "(b) Σc, learned", m, s, SIM_COLOR, sim)
    _data(axes[1], s4.run.episodes, SIM_COLOR, "Σc data")
    # c, d: Σrw, forward transfer
    for ax, st6, first, label in ((axes[2], rw_stages[0], True, "(c)"),
                                  (axes[3], rw_stages[0], False, "(d)")):
        model = st6.run.iterations[0].model if first else st6.run.model
        m, s = _gp_slice(model)
        _panel(ax, f"{label} Σrw, " + ("π_c applied" if first else "learned"), m, s, REAL_COLOR, real)
        _data(ax, st6.run.episodes[:1] if first else st6.run.episodes, REAL_COLOR, "Σrw data")
    # e, f: re-planning in Σc with mixed predictions: (e) before it, (f) after it
    n_new = len(rp.run.iterations)                  # Σc episodes the re-planning ran
    before, new = list(rp.run.episodes[:-n_new]), list(rp.run.episodes[-n_new:])
    tag = f" #{k + 1}" if k else ""
    before_note = (f"re-planning #1{'–#' + str(k) if k > 1 else ''} kept u0 < 0" if k else "")
    for ax, strip, model, label in ((axes[4], strips[0], rp.run.iterations[0].model, "(e)"),
                                    (axes[5], strips[1], rp.run.model, "(f)")):
        m, s, p = _mixed_slice(model, rp.rw_model, cfg.mixing)
        what = "start" if label == "(e)" else "re-planned"
        _panel(ax, f"{label} re-planning{tag} in Σc: {what}", m, s, MIX_COLOR, real)
        if label == "(e)" and before_note:
            ax.text(0.02, 0.97, before_note, transform=ax.transAxes, ha="left",
                    va="top", fontsize=7)
        _data(ax, before, SIM_COLOR, "Σc data")
        _data(ax, list(rw_stages[k].run.episodes), REAL_COLOR, "Σrw data")
        if label == "(f)":
            _data(ax, new, "k", "Σc data of the re-planned policy", ms=4, alpha=0.9,
                  marker="o", mfc=SIM_COLOR, mec="k", mew=0.4)
        strip.plot(U_GRID, p, color="k", lw=1)
        strip.set_ylim(-0.05, 1.05)
        strip.set_yticks([0, 0.5, 1])
        strip.set_ylabel(r"$p_{(rw)}$")
        strip.set_title(f"{label}: p_rw(u), eq 5", loc="left")
        strip.set_xlabel("action u (dimensionless)")
    # g, h: back to Σrw with the re-planned policy
    if st["after"] is not None:
        st6 = st["after"]
        n_before = len(rw_stages[k].run.episodes) + 1    # earlier data + the re-planned policy's first
        for ax, first, label in ((axes[6], True, "(g)"), (axes[7], False, "(h)")):
            model = st6.run.iterations[0].model if first else st6.run.model
            m, s = _gp_slice(model)
            _panel(ax, f"{label} Σrw, " + ("re-planned π applied" if first else "learned"), m, s,
                   REAL_COLOR, real)
            _data(ax, st6.run.episodes[:n_before] if first else st6.run.episodes, REAL_COLOR, "Σrw data")
    else:
        for ax in axes[6:]:
            ax.text(0.5, 0.5, "loop stopped\nafter one visit", ha="center", va="center",
                    transform=ax.transAxes)
    for ax, letter in zip(axes, "abcdefgh"):
        if letter in numbers:
            _numbers(ax, *numbers[letter])
        ax.tick_params(labelleft=ax in axes[::4], labelbottom=ax in axes[4:] and ax not in axes[4:6])
    for ax in axes[6:]:
        ax.set_xlabel("action u (dimensionless)")
    for ax in axes[::4]:
        ax.set_ylabel(r"$\dot x$ (state units / s)")
    top = max([1.5] + [float(np.max(line.get_ydata())) for ax in axes for line in ax.lines
                       if len(line.get_ydata()) == len(U_GRID)]
              + [float(np.max(c.get_paths()[0].vertices[:, 1])) for ax in axes
                 for c in ax.collections if c.get_paths() and len(c.get_paths()[0].vertices) > 2])
    axes[0].set_ylim(-6.5, top + 0.3)             # shared: no band clipped at the top
    legend = fig.add_subplot(grid[2, 2:])
    legend.axis("off")
    handles = [Patch(fc=SIM_COLOR, alpha=0.5, label="Σc GP, mean ± 2σ"),
               Patch(fc=REAL_COLOR, alpha=0.5, label="Σrw GP (prior mean: Σc GP), mean ± 2σ"),
               Patch(fc=MIX_COLOR, alpha=0.5, label="mixed prediction (eqs 1–5)"),
               Line2D([], [], ls="--", color="k", lw=0.8, label="true dynamics of the world"),
               Line2D([], [], ls="", marker=".", color=SIM_COLOR, label="Σc data"),
               Line2D([], [], ls="", marker=".", color=REAL_COLOR, label="Σrw data"),
               Line2D([], [], ls="", marker="o", mfc=SIM_COLOR, mec="k", mew=0.4, ms=4,
                      label="Σc data of the re-planned policy"),
               Line2D([], [], ls=":", color="0.35", lw=0.8, label="u0: the policy's first action")]
    legend.legend(handles=handles, loc="center", ncol=2, fontsize=7, frameon=False)
    fig.suptitle(f"Algorithm 1 on the 1-D domain: the GP's prediction of ẋ against u at x = "
                 f"{X_SLICE:g} (x and u dimensionless). {SIMULATED_RW_NOTE} — here the second 1-D world (b = 1.25).\n"
                 f"Each panel: its policy's first action u0 and total cost over the "
                 f"{cfg.real.H}-step horizon (an evaluated mean, or predicted where so marked).",
                 fontsize=9)
    fig.subplots_adjust(top=0.88, bottom=0.07, left=0.06, right=0.99)
    return fig
