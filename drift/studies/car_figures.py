"""Drawing the car figures (paper Figs 6, 7, 8, 9) from learning runs; presentation only.

Every function takes the computed episodes (:class:`drift.domains.car.Episode`, with their
simulator trajectories) and draws; no number is made here.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon
from matplotlib.ticker import MaxNLocator

LIGHT = "#9ecae1"      # the initial policy (the paper's light lines)
DARK = "#08519c"       # the improved policy (dark lines)
RANDOM = "#fdae6b"
PRIOR = "#08519c"


def car_outline(x: float, y: float, psi: float, length: float = 0.26, width: float = 0.18):
    """Corners of the car's rectangle (m) at pose ``(x, y, psi)``; DART: 0.26 m x 0.18 m."""
    c, s = np.cos(psi), np.sin(psi)
    half = np.array([[length / 2, width / 2], [-length / 2, width / 2],
                     [-length / 2, -width / 2], [length / 2, -width / 2]])
    return np.column_stack([x + c * half[:, 0] - s * half[:, 1], y + s * half[:, 0] + c * half[:, 1]])


def draw_topdown(ax, traj, color, label=None, cars_every: float | None = None, velocity=False):
    """Top-down path of a trajectory; optional car outlines every ``cars_every`` seconds with the
    velocity vector (m/s drawn as 0.25 m per m/s)."""
    ax.plot(traj.x, traj.y, color=color, label=label, lw=1.5)
    if cars_every:
        step = max(1, int(round(cars_every / traj.dt)))
        for k in range(0, len(traj.time), step):
            ax.add_patch(Polygon(car_outline(traj.x[k], traj.y[k], traj.psi[k]), closed=True,
                                 fill=False, ec=color, lw=0.8))
            if velocity:
                c, s = np.cos(traj.psi[k]), np.sin(traj.psi[k])
                vX = traj.vx[k] * c - traj.vy[k] * s
                vY = traj.vx[k] * s + traj.vy[k] * c
                ax.arrow(traj.x[k], traj.y[k], 0.25 * vX, 0.25 * vY, color="k", width=0.004,
                         head_width=0.03, length_includes_head=True)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


STATE_PANELS = (("vx", "$V_x$ (m/s)"), ("vy", "$V_y$ (m/s)"), ("r", r"$\dot\psi$ (rad/s)"),
                ("steering", r"steering command $\delta$ (±1: full lock)"))


#: the panels of the mean ± std figures: the states of :data:`STATE_PANELS` and the wheel's
#: surface speed (the fourth PILCO state, not in the cost).
MEAN_PANELS = STATE_PANELS + (("vw", r"wheel speed $\omega r_w$ (m/s)"),)


def _series(ep, name):
    tr = ep.traj
    if name == "steering":
        return tr.time[:-1], tr.commands[:, 0]
    if name == "vw":
        return tr.time, np.asarray(ep.x)[:, 3]
    return tr.time, getattr(tr, name)


def _target_value(target, name):
    return {"vx": target.vx, "vy": target.vy, "r": target.r, "steering": target.steering,
            "vw": target.vw}[name]


def draw_rollout_pair(initial_ep, learned_ep, target, *, labels=("initial policy", "learned policy"),
                      title="(a)"):
    """One roll-out of each policy: top-down path and the states against time (Figs 6a, 8a)."""
    fig = plt.figure(figsize=(11, 4.8))
    grid = fig.add_gridspec(2, 3, width_ratios=[1.3, 1, 1])
    ax0 = fig.add_subplot(grid[:, 0])
    draw_topdown(ax0, initial_ep.traj, LIGHT, labels[0])
    draw_topdown(ax0, learned_ep.traj, DARK, labels[1])
    # below the axes: inside, it covers the y label, the ticks and the paths
    ax0.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), fontsize=8, frameon=False)
    ax0.set_title(f"{title} top-down path")
    for i, (name, ylabel) in enumerate(STATE_PANELS):
        ax = fig.add_subplot(grid[i // 2, 1 + i % 2])
        for ep, color in ((initial_ep, LIGHT), (learned_ep, DARK)):
            t, v = _series(ep, name)
            ax.plot(t, v, color=color, lw=1.5)
        ref = {"vx": target.vx, "vy": target.vy, "r": target.r, "steering": target.steering}[name]
        ax.axhline(ref, color="k", ls=":", lw=0.8)
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def draw_mean_std(initial_eps, learned_eps, target, *, labels=("initial policy", "learned policy"),
                  title="(b)"):
    """Mean and one standard deviation of the states over all executions (Figs 6b, 8b): the
    initial policy's band hatched with a dashed mean, the learned policy's filled with a solid
    mean, both means drawn over both bands so neither hides the other; dotted: the target."""
    fig, axes = plt.subplots(1, len(MEAN_PANELS), figsize=(16, 3.4))
    for ax, (name, ylabel) in zip(axes, MEAN_PANELS):
        lines = []
        for eps, color, label, style in ((initial_eps, LIGHT, labels[0], "--"),
                                         (learned_eps, DARK, labels[1], "-")):
            t = _series(eps[0], name)[0]
            V = np.array([_series(e, name)[1] for e in eps])
            m, s = V.mean(axis=0), V.std(axis=0)
            if style == "--":            # a light hatch: the dashed mean stays visible on it
                ax.fill_between(t, m - s, m + s, facecolor="none", edgecolor=color, hatch="//",
                                lw=0.0, alpha=0.35)
            else:
                ax.fill_between(t, m - s, m + s, color=color, alpha=0.25, lw=0)
            lines.append((t, m, color, style, label))
        for t, m, color, style, label in lines:
            ax.plot(t, m, color=color, lw=2.2, ls=style, zorder=3, label=label + " (mean ± std)")
        ax.axhline(_target_value(target, name), color="k", ls=":", lw=0.8, label="drift target")
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t (s)")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=3, fontsize=8,
               frameon=False)
    axes[0].set_title(title, loc="left", fontsize=9, pad=22)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return fig


def _curve_band(ax, runs, color, label, dx: float = 0.0):
    """Mean ± 1 std over ``runs`` of each policy's mean executed cost (``run.curve (k, n_eval)``;
    runs of different lengths are averaged where they have a policy), drawn at ``k + dx`` (so
    that groups side by side do not hide each other); each run's own curve thin; a point that
    averages fewer runs than the group has is labelled with its count. Returns the x values."""
    n = max(len(r.curve) for r in runs)
    C = np.full((len(runs), n), np.nan)
    for i, r in enumerate(runs):
        C[i, :len(r.curve)] = np.asarray(r.curve).mean(axis=1)
    k = np.arange(n)
    m, s = np.nanmean(C, axis=0), np.nanstd(C, axis=0)
    count = np.isfinite(C).sum(axis=0)
    ax.fill_between(k + dx, m - s, m + s, color=color, alpha=0.15, lw=0)
    for row in C:
        ax.plot(k + dx, row, color=color, lw=0.6, alpha=0.5)
    ax.plot(k + dx, m, "o-", color=color, lw=1.8, ms=4, label=label)
    for ki, ci, mi in zip(k, count, m):
        if 0 < ci < len(runs):
            ax.annotate(f"n={ci}", (ki + dx, mi), xytext=(3, 4), textcoords="offset points",
                        fontsize=6.5, color=color)
    return k


def draw_learning_curves(groups, *, kept=None, title="learning curves", ylabel="total cost"):
    """The evaluated cost of each update's policy (mean over a run's executions), mean ± 1 std
    over the runs, for each group; dashed: the cost the model predicted for the same policy
    (mean over the runs). ``groups`` maps a label to ``(runs, color)`` (runs of
    :class:`drift.studies.car_sim.LearningRun`); ``kept`` marks the update whose policy the
    figure's claims use."""
    fig, ax = plt.subplots(figsize=(7.6, 4.6))
    for label, (runs, color) in groups.items():
        k = _curve_band(ax, runs, color, f"{label}: executed (mean ± std over {len(runs)} runs)")
        P = np.array([r.predicted for r in runs])
        ax.plot(k[1:], P.mean(axis=0), "s--", color=color, lw=1.0, ms=3,
                label=f"{label}: predicted by the GP model")
    if kept is not None:
        ax.axvline(kept, color="0.3", ls=":", lw=1.0)
        ax.annotate(f"policy kept: update {kept}", (kept, ax.get_ylim()[1]), xytext=(-4, -12),
                    textcoords="offset points", fontsize=8, color="0.3", ha="right")
    ax.set_xlabel("PILCO update (0: the initial policy)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.tight_layout()
    return fig


def draw_episodes(initial_eps, learned_eps, target, t_end: float, *,
                  labels=("initial policy", "learned policy"), title="(b)"):
    """Every episode to its own end (Fig 8b): thin lines, an ``x`` where an episode ended before
    ``t_end`` (the car left the arena), dotted: the target; the states of :data:`STATE_PANELS`."""
    fig, axes = plt.subplots(1, len(STATE_PANELS), figsize=(14, 3.6))
    for ax, (name, ylabel) in zip(axes, STATE_PANELS):
        for eps, color, label in ((initial_eps, LIGHT, labels[0]), (learned_eps, DARK, labels[1])):
            for i, ep in enumerate(eps):
                t, v = _series(ep, name)
                ax.plot(t, v, color=color, lw=0.9, alpha=0.8, label=label if i == 0 else None)
                if t[-1] < t_end - 0.051:
                    ax.plot(t[-1], v[-1], "x", color=color, ms=6, mew=1.5)
        ax.axhline(_target_value(target, name), color="k", ls=":", lw=0.8)
        ax.set_xlim(0, t_end)
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t (s)")
    axes[0].plot([], [], "kx", label="episode ended: left the arena")
    axes[0].plot([], [], "k:", lw=0.8, label="drift target")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=4, fontsize=8,
               frameon=False)
    axes[0].set_title(title, loc="left", fontsize=9, y=1.0, pad=22)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return fig


def draw_rw_curves(groups, *, title="learning curves", ylabel="total cost of a 3 s episode (eq 7)",
                   stage_len: int | None = None):
    """Learning curves of runs that keep a ``curve (k, n_eval)``: the mean over the executions of
    each policy in the order it ran, mean ± 1 std over the runs (runs of different lengths are
    averaged where they have a policy; a point of fewer runs says how many). ``groups`` maps a
    label to ``(runs, color)``. A run with ``final_eval`` gets its final policy's own evaluation
    (the cost tables') as an open star after its last point; a run whose ``info`` counts
    ``replans`` gets each re-planning in Σc (Algorithm 1's line 7, after every ``stage_len``
    Σrw updates) marked as a dotted line between the policies it separates."""
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    width = 0.12 * (len(groups) - 1)
    finals = replans = False
    for j, (label, (runs, color)) in enumerate(groups.items()):
        dx = -width / 2 + 0.12 * j
        _curve_band(ax, runs, color, f"{label} (up to {len(runs)} runs; thin: each run)", dx=dx)
        for r in runs:
            n = len(r.curve)
            if getattr(r, "final_eval", None):
                ax.plot(n - 1 + dx + 0.25, np.mean([e.total_cost for e in r.final_eval]), "*",
                        mfc="none", mec=color, ms=8, mew=1.0)
                finals = True
            k_re = int((getattr(r, "info", None) or {}).get("replans", 0))
            for k in range(1, k_re + 1) if stage_len else ():
                x = min(k * stage_len, n - 1) + 0.5 + dx
                ax.axvline(x, color=color, ls=":", lw=0.9, alpha=0.7)
                replans = True
    from matplotlib.lines import Line2D
    handles, labels = ax.get_legend_handles_labels()
    if finals:
        handles.append(Line2D([], [], marker="*", mfc="none", mec="k", ls="", ms=8))
        labels.append("a run's final policy, its own evaluation (the cost table's)")
    if replans:
        handles.append(Line2D([], [], color="k", ls=":", lw=0.9))
        labels.append("Algorithm 1 re-plans in Σc (line 7); at the end: then stops by ε")
    ax.set_xlabel("policy on Σrw (0: the first; then after each Σrw update), groups side by side")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
              frameon=False)
    fig.tight_layout()
    return fig


def draw_turning(prior_runs, random_runs, final_prior, final_random, solved_cost: float,
                 final_window_s: float = 0.5):
    """Fig 7: (a) paths of the learned policies, a solved and an unsolved run of each group where
    there is one; (b) instantaneous and (c) cumulative cost of every run's first execution (solid:
    solved runs, thin: unsolved); (d) the runs' final-window costs (``final_prior``,
    ``final_random``: per run, the mean over its executions), side by side, in bins with the
    "solved" threshold as an edge."""
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.0), gridspec_kw={"width_ratios": [1.25, 1, 1, 1]})
    groups = (("random init", random_runs, final_random, RANDOM),
              ("OC prior", prior_runs, final_prior, PRIOR))
    for label, runs, final, color in groups:
        solved = [r for r, f in zip(runs, final) if f < solved_cost]
        unsolved = [r for r, f in zip(runs, final) if f >= solved_cost]
        for runs_of, what, ls in ((solved, "solved", "-"), (unsolved, "unsolved", "--")):
            if runs_of:
                draw_topdown(axes[0], runs_of[0].learned[0].traj, color,
                             f"{label}, {what} (run {runs_of[0].seed})")
                axes[0].lines[-1].set_linestyle(ls)
        for run, f in zip(runs, final):
            ep = run.learned[0]
            t = ep.traj.time[1:]
            ok = f < solved_cost
            for ax, y in ((axes[1], ep.cost), (axes[2], np.cumsum(ep.cost))):
                # unsolved: dashed (random) or dash-dotted (prior), thin and faint, so that two
                # overlapping dashed lines do not blend into a third colour
                ax.plot(t, y, color=color, alpha=0.8 if ok else 0.35, lw=1.4 if ok else 0.7,
                        ls="-" if ok else ("--" if color == RANDOM else "-."))
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("(a) learned policies, first execution", loc="left", fontsize=9)
    axes[1].set_ylabel("instantaneous cost (eq 7)")
    axes[2].set_ylabel("cumulative cost")
    axes[1].set_title("(b) every run's instantaneous cost", loc="left", fontsize=9)
    axes[2].set_title("(c) every run's cumulative cost", loc="left", fontsize=9)
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], color=RANDOM, lw=1.4, label="random init, solved"),
               Line2D([], [], color=RANDOM, lw=0.7, ls="--", alpha=0.6, label="random init, not solved"),
               Line2D([], [], color=PRIOR, lw=1.4, label="OC prior, solved"),
               Line2D([], [], color=PRIOR, lw=0.7, ls="-.", alpha=0.6, label="OC prior, not solved")]
    for ax in axes[1:3]:
        ax.legend(handles=handles, fontsize=6.5, loc="upper left" if ax is axes[2] else "upper right")
    for ax in axes[1:3]:
        ax.set_xlabel("t (s)")
    edges = np.r_[0.0, solved_cost, np.linspace(0.25, 1.0, 4)]
    # bars on the cost axis itself: each bin as wide as it is (unequal bins are not categories)
    for i, (label, runs, final, color) in enumerate(groups):
        counts, _ = np.histogram(np.clip(final, 0, 1), bins=edges)
        w = np.diff(edges)
        axes[3].bar(edges[:-1] + w * (0.05 + 0.45 * i), counts, width=w * 0.45, align="edge",
                    color=color, label=label)
    axes[3].axvline(solved_cost, color="k", ls=":", lw=0.8)
    axes[3].annotate(f"solved ← {solved_cost:g} → not solved", (solved_cost, 0.6),
                     xycoords=("data", "axes fraction"), xytext=(3, 0), textcoords="offset points",
                     ha="left", va="center", fontsize=7.5)
    axes[3].set_xticks(edges)
    axes[3].set_xticklabels([f"{e:.3g}" for e in edges], rotation=30, fontsize=7)
    axes[3].set_xlim(0, 1.0)
    axes[3].set_xlabel(f"final-window cost: mean eq-7 cost over the last {final_window_s:g} s,\n"
                       "averaged over the run's executions", fontsize=8)
    axes[3].set_ylabel("learning runs")
    axes[3].yaxis.set_major_locator(MaxNLocator(integer=True))      # counts: whole runs
    axes[3].set_title("(d)", loc="left", fontsize=9)
    axes[3].legend(fontsize=7.5)
    fig.tight_layout()
    return fig


def draw_snapshots(tidy, every_s: float = 0.25, radius: float | None = None, center=None,
                   target_radius: float | None = None, title: str = "", ended_s: float | None = None,
                   fit_s: float = 1.0):
    """Fig 9: the car every ``every_s`` seconds, top-down, from a converted episode (columns
    ``t, x, y, psi, vx, vy``: the measured pose), as an oriented rectangle with its velocity
    vector; the circle fitted to the last ``fit_s`` seconds (``radius`` m, centred at
    ``center``); the target circle of ``target_radius`` through the start, tangent to the
    start heading, on the side the car turns to (where the paper's car drifts, not concentric
    with the fit); ``ended_s``: the episode ended early there (the car left the arena), marked."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(6.6, 6))
    ax.plot(tidy.x, tidy.y, color="0.7", lw=1)
    step = max(1, int(round(every_s / float(tidy.t.iloc[1] - tidy.t.iloc[0]))))
    rows = tidy.iloc[::step]
    cmap = plt.get_cmap("viridis")
    norm = Normalize(float(rows.t.iloc[0]), float(rows.t.iloc[-1]))
    for i, (_, row) in enumerate(rows.iterrows()):
        color = cmap(norm(row.t))
        ax.add_patch(Polygon(car_outline(row.x, row.y, row.psi), closed=True, fill=False, ec=color, lw=1.2))
        c, s = np.cos(row.psi), np.sin(row.psi)
        vX, vY = row.vx * c - row.vy * s, row.vx * s + row.vy * c
        ax.arrow(row.x, row.y, 0.2 * vX, 0.2 * vY, color=color, width=0.005, head_width=0.03,
                 length_includes_head=True)
        if i % 4 == 0 and i > 0:        # every 4th snapshot, off the outline (the start: a marker)
            ax.annotate(f"{row.t:.1f} s", (row.x, row.y), fontsize=7, xytext=(14, 10),
                        textcoords="offset points", color="0.2",
                        arrowprops=dict(arrowstyle="-", color="0.6", lw=0.5),
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.04, pad=0.02,
                 label="time of the snapshot (s)")
    ax.add_line(Line2D([], [], color="k", marker=r"$\rightarrow$", ls="", ms=12,
                       label=f"velocity (length: 0.2 s of travel)"))
    ax.add_line(Line2D([], [], color="k", marker="s", mfc="none", ls="", ms=8,
                       label=f"car outline every {every_s:g} s"))
    th = np.linspace(0, 2 * np.pi, 200)
    first = tidy.iloc[0]
    ax.plot(first.x, first.y, "k^", ms=7, label=f"start, t = {float(first.t):.1f} s (from rest)")
    side = 1.0
    if radius is not None and center is not None:
        ax.plot(center[0] + radius * np.cos(th), center[1] + radius * np.sin(th), "k--", lw=0.8,
                label=f"circle fitted to the last {fit_s:g} s: r = {radius:.2f} m")
        h = np.array([np.cos(first.psi), np.sin(first.psi)])      # the side the car turned to
        side = np.sign(h[0] * (center[1] - first.y) - h[1] * (center[0] - first.x)) or 1.0
    if target_radius is not None:
        c0 = (first.x - side * target_radius * np.sin(first.psi),
              first.y + side * target_radius * np.cos(first.psi))
        ax.plot(c0[0] + target_radius * np.cos(th), c0[1] + target_radius * np.sin(th), ":",
                color="tab:red", lw=1.0, label=f"target: {target_radius:.2f} m circle from the start")
    if ended_s is not None:
        last = tidy.iloc[-1]
        ax.plot(last.x, last.y, "rx", ms=9, mew=2, label=f"left the arena at {ended_s:.1f} s (episode ends)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, frameon=False)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
