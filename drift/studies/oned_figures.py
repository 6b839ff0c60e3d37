"""Drawing Fig 4 (the eight stages of Algorithm 1 on the 1-D domain) from an :class:`Alg1Result`."""

from __future__ import annotations

import numpy as np
import matplotlib.pyplot as plt

from drift.domains import oned
from drift.pilco import moment_dynamics, transitions
from drift.plotting import MIX_COLOR, REAL_COLOR, SIM_COLOR, SIMULATED_RW_NOTE

X_SLICE = 1.5      # m: the state at which the GP is drawn against u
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


def _data(ax, episodes, color, label):
    X, Y = transitions(episodes)
    ax.plot(X[:, 1], Y[:, 0] / oned.DT, ".", ms=2.5, color=color, alpha=0.6, label=label)


def _panel(ax, title, mean, sd, color, world):
    ax.fill_between(U_GRID, mean - 2 * sd, mean + 2 * sd, color=color, alpha=0.2, lw=0)
    ax.plot(U_GRID, mean, color=color, lw=1.5)
    ax.plot(U_GRID, oned.velocity(U_GRID, world.a, world.b), "k--", lw=0.8)
    ax.set_title(title, loc="left")
    ax.set_ylim(-6.5, 1.5)
    ax.set_xlim(-1, 1)


def draw_fig4(result, cfg):
    """Eight panels a-h: the GP (or mixed) prediction of x_dot against u at x = 1.5 m, with data.

    (a, b) Σc before and after learning; (c, d) the first Σrw visit (forward transfer); (e, f) the
    re-planning in Σc that first chose u0 > 0 (numbered when it was not the first), with the Σrw
    data sent back so far and p_rw(u); (g, h) the Σrw visit that followed it."""
    sim, real = oned.sim_world(), oned.real_world()
    s4 = result.stage(4)
    rw_stages = [s for s in result.stages if s.line == 6]
    replans = [s for s in result.stages if s.line == 7]
    # the re-planning that first chose u0 > 0 (else the last one), and the Σrw visits around it:
    # (c, d) the first visit (forward transfer), (g, h) the visit after that re-planning
    k = next((i for i, s in enumerate(replans) if s.run.policy(np.array([oned.X0]))[0] > 0),
             len(replans) - 1)
    rp = replans[k]
    fig, axes = plt.subplots(2, 4, figsize=(11, 5), sharex=True, sharey=True)
    axes = axes.ravel()
    # a, b: Σc
    m, s = _gp_slice(s4.run.iterations[0].model)
    _panel(axes[0], "(a) Σc, random policy", m, s, SIM_COLOR, sim)
    _data(axes[0], s4.run.episodes[:1], SIM_COLOR, "Σc data")
    m, s = _gp_slice(s4.run.model)
    _panel(axes[1], f"(b) Σc, learned (cost {s4.run.real_costs[-1]:.1f})", m, s, SIM_COLOR, sim)
    _data(axes[1], s4.run.episodes, SIM_COLOR, "Σc data")
    # c, d: Σrw, forward transfer
    for ax, st, first, label in ((axes[2], rw_stages[0], True, "(c)"), (axes[3], rw_stages[0], False, "(d)")):
        model = st.run.iterations[0].model if first else st.run.model
        m, s = _gp_slice(model)
        what = "π_c applied" if first else f"learned (cost {st.run.real_costs[-1]:.1f})"
        _panel(ax, f"{label} Σrw, {what}", m, s, REAL_COLOR, real)
        _data(ax, st.run.episodes[:1] if first else st.run.episodes, REAL_COLOR, "Σrw data")
    # e, f: re-planning in Σc with mixed predictions
    for ax, run, label in ((axes[4], rp.run.iterations[0], "(e)"), (axes[5], rp.run, "(f)")):
        model = run.model
        m, s, p = _mixed_slice(model, rp.rw_model, cfg.mixing)
        what = "mixed model" if label == "(e)" else "re-planned"
        _panel(ax, f"{label} Σc + Σrw data, {what}" + (f" (#{k + 1})" if k else ""), m, s,
               MIX_COLOR, real)
        _data(ax, list(rp.run.episodes), SIM_COLOR, "Σc data")
        _data(ax, list(rw_stages[k].run.episodes), REAL_COLOR, "Σrw data")
        ins = ax.inset_axes([0.08, 0.08, 0.4, 0.3])
        ins.plot(U_GRID, p, color="k", lw=1)
        ins.set_ylim(-0.05, 1.05)
        ins.set_title("p_rw(u)", fontsize=7)
        ins.tick_params(labelsize=6)
    # g, h: back to Σrw with the re-planned policy
    if len(rw_stages) > k + 1:
        st = rw_stages[k + 1]
        n_before = len(rw_stages[k].run.episodes) + 1    # earlier data + the re-planned policy's first
        for ax, first, label in ((axes[6], True, "(g)"), (axes[7], False, "(h)")):
            model = st.run.iterations[0].model if first else st.run.model
            m, s = _gp_slice(model)
            what = "re-planned π applied" if first else f"learned (cost {st.run.real_costs[-1]:.1f})"
            _panel(ax, f"{label} Σrw, {what}", m, s, REAL_COLOR, real)
            _data(ax, st.run.episodes[:n_before] if first else st.run.episodes, REAL_COLOR, "Σrw data")
    else:
        for ax in axes[6:]:
            ax.text(0.5, 0.5, "loop stopped\nafter one visit", ha="center", va="center",
                    transform=ax.transAxes)
    for ax in axes[4:]:
        ax.set_xlabel("u")
    for ax in axes[::4]:
        ax.set_ylabel(r"$\dot x$ (m/s)")
    fig.suptitle(f"Algorithm 1 on the 1-D domain; {SIMULATED_RW_NOTE} — here the second 1-D world "
                 f"(b = 1.25). Dashed: true dynamics.", fontsize=9)
    fig.tight_layout()
    return fig
