# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Fig 5 — the state variables of the drifting car, its steady drifts, and the optimal-control prior on Σs
#
# **Paper (§V-B, Fig 5).** The state is the body-frame forward and side velocities $V_x$, $V_y$,
# the turn rate $\dot\psi$ and the wheel speed $\omega$; $V$ is the total speed, $\beta$ the slip
# (drift) angle and $R$ the radius of the desired circle. The task is "a steady-state drifting
# motion", "a constant sideways velocity", on a circle of about 0.8 m (Fig 9), initiated from rest
# by the optimal-control policy of $\Sigma_s$ (§III, GPOPS; here CasADi + IPOPT with
# Legendre–Gauss–Radau collocation, `drift.ocp`).
#
# This notebook draws Fig 5 with the numbers of the model's steady drift at $R = 0.8$ m, tabulates
# the family of steady circles against $R$ (drift branch and normal-cornering branch, with the
# largest real part of the linearisation's eigenvalues), and solves the drift-initiation problem
# on $\Sigma_s$, replaying its open-loop 20 Hz commands in the simulator.
#
# **Recorded at the end** (the claims ledger, `drift.claims`): the $R = 0.8$ m drift of
# $\Sigma_s$ has a large sideslip ($> 20°$) with a saturated rear axle and spinning wheels, unlike
# normal cornering; its stability (below); the optimal-control problem is solved
# (`Solve_Succeeded`) and ends on the target drift. Asserted (a bug if it fails): the open-loop
# replay stays within stated bounds of the collocated trajectory.
#
# **On stability — what the model says.** The classic result (rear-wheel-drive car, the
# controller of the paper's ref. [18]) is that a steady drift countersteers and is open-loop
# unstable. We find that for the rear-driven variant of the model (effect `rear_drive`,
# positive eigenvalue, recorded below). The DART car of this project, and so $\Sigma_s$, is
# four-wheel drive: its spinning front wheels pull the nose into the turn, and its drifts steer
# into the turn and are *stable* at fixed commands (negative real parts, recorded below), as the
# DART logs show (a 20 s drift at constant full lock and full throttle). The paper does not state
# the stability of its own car's drift; the policy search is needed because of the mismatch
# between the worlds, not because the equilibrium is unstable.

# %% tags=["parameters"]
figures_dir = "../figures"
radius = 0.8
throttle = 1.0
horizon_s = 3.0
intervals = 30
degree = 4
radii_drift = [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6]
radii_normal = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6]
radii_rear_drive = [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6]
normal_throttle = 0.3
rear_drive_throttle = 0.6
check_claims = True           # False: a smoke run, its claims rows are marked "smoke"

# %%
import time

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Arc, FancyArrowPatch, Polygon

from drift.ocp import LGR, solve
from drift.ocp.tasks import drift_target, drift_task, equilibrium_family, replay
from drift.plotting import save_figure, save_table, use_style
from drift.vehicle import sigma_s
from drift.vehicle.equilibrium import saturation_slip_angle

use_style()
model = sigma_s()
eq = drift_target(model, radius=radius, throttle=throttle)
q = model.quantities(eq.state, (eq.steering, eq.throttle))
print(f"Σs drift at R = {radius} m, throttle {throttle}: vx = {eq.state.vx:.3f} m/s, "
      f"vy = {eq.state.vy:.3f} m/s, r = {eq.state.r:.3f} rad/s, omega R = "
      f"{eq.wheel_surface_speed:.3f} m/s, V = {eq.speed:.3f} m/s, "
      f"beta = {np.degrees(eq.sideslip):.1f} deg, steering {eq.steering:.3f}, "
      f"max Re(lambda) = {eq.eigenvalues.real.max():.3f} 1/s")

# %% [markdown]
# ## Fig 5: the state variables, drawn at the model's 0.8 m drift
# Seen from above; the car drives clockwise ($\dot\psi < 0$) on the circle of radius $R$ around the
# centre C. The velocity $V$ of the centre of mass is tangent to the circle; the body points into
# the circle by the sideslip $\beta$; $V_x = V\cos\beta$ and $V_y = V\sin\beta$ are its body-frame
# components (arrows to scale: 1 m/s = 0.15 m on the drawing).

# %%
def rotate(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.asarray(points) @ np.array([[c, s], [-s, c]])


def arrow(ax, start, vec, color, label, offset=(0.0, 0.0), **kw):
    end = np.asarray(start) + np.asarray(vec)
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=12, color=color,
                                 lw=1.6, **kw))
    ax.annotate(label, end + np.asarray(offset), color=color, fontsize=10)


p = model.params
V, beta = eq.speed, eq.sideslip
com = np.array([-radius, 0.0])           # clockwise: velocity points up (+y) at the left of C
heading = np.pi / 2 - beta               # velocity angle = heading + beta
scale = 0.15                             # metres of drawing per m/s
length, width = 0.34, 0.19               # drawn car (enlarged)

fig, ax = plt.subplots(figsize=(5.6, 5.0))
theta = np.linspace(0.0, 2 * np.pi, 400)
ax.plot(radius * np.cos(theta), radius * np.sin(theta), ls="--", color="0.6", lw=1)
ax.plot([0, com[0]], [0, com[1]], color="0.3", lw=1)
ax.plot(0, 0, "k+", ms=8)
ax.annotate("C", (0.03, 0.03))
ax.annotate(f"R = {radius:g} m", (com[0] / 2 - 0.1, 0.03))
body = rotate([[-length / 2, -width / 2], [length / 2, -width / 2], [length / 2, width / 2],
               [-length / 2, width / 2]], heading) + com
ax.add_patch(Polygon(body, closed=True, fc="0.85", ec="k", lw=1.2))
wheel = np.array([[-0.035, -0.012], [0.035, -0.012], [0.035, 0.012], [-0.035, 0.012]])
for ax_x, steer in ((length / 2 - 0.05, eq.delta), (-length / 2 + 0.05, 0.0)):
    for side in (-1, 1):
        centre = rotate([[ax_x, side * (width / 2 - 0.015)]], heading)[0] + com
        ax.add_patch(Polygon(rotate(wheel, heading + steer) + centre, closed=True, fc="k"))
e_x = np.array([np.cos(heading), np.sin(heading)])
e_y = np.array([-np.sin(heading), np.cos(heading)])
arrow(ax, com, scale * V * np.array([0.0, 1.0]), "tab:red", "$V$", (0.02, 0.0))
arrow(ax, com, scale * eq.state.vx * e_x, "tab:blue", "$V_x$", (0.02, -0.03))
arrow(ax, com, scale * eq.state.vy * e_y, "tab:green", "$V_y$", (-0.09, 0.0))
ax.add_patch(Arc(com, 0.36, 0.36, theta1=np.degrees(heading), theta2=90.0, color="tab:purple"))
ax.annotate(r"$\beta$", com + 0.2 * np.array([np.cos(heading + beta / 2),
                                               np.sin(heading + beta / 2)]) + [0.0, 0.02],
            color="tab:purple", fontsize=11)
ax.add_patch(Arc(com, 0.62, 0.62, theta1=200.0, theta2=300.0, color="tab:orange", lw=1.4))
tip = com + 0.31 * np.array([np.cos(np.radians(200.0)), np.sin(np.radians(200.0))])
ax.add_patch(FancyArrowPatch(tip + [0.0, -0.001], tip + [0.01, 0.03], arrowstyle="-|>",
                             mutation_scale=12, color="tab:orange"))
ax.annotate(r"$\dot\psi$", tip + [-0.12, 0.0], color="tab:orange", fontsize=11)
rear_wheel = rotate([[-length / 2 + 0.05, -(width / 2 - 0.015)]], heading)[0] + com
ax.annotate(r"$\omega$: wheel speed", rear_wheel, xytext=com + [0.2, -0.4], fontsize=8,
            arrowprops=dict(arrowstyle="-", color="0.4", lw=0.7))      # clear of the ψ̇ arc
ax.set_aspect("equal")
ax.set_xlim(-radius - 0.45, 0.25)
ax.set_ylim(-0.5, 0.55)
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_title(f"Σs steady drift, R = {radius:g} m: V = {V:.2f} m/s, "
             f"β = {np.degrees(beta):.0f}°, ψ̇ = {eq.state.r:.2f} rad/s")
save_figure(fig, figures_dir, "fig05_state_variables")

# %% [markdown]
# ## Steady circles against the radius
# Drift branch of $\Sigma_s$ at constant full throttle (the task's throttle), normal cornering of
# $\Sigma_s$ at throttle 0.3, and the drift branch of the rear-driven variant at throttle 0.6 for
# the stability contrast. Solved with `drift.vehicle.solve_equilibrium` (radii where a branch has
# no physical solution with commands in [-1, 1] are left out).

# %%
t0 = time.perf_counter()
family = pd.DataFrame(
    [dict(model="Σs (4WD)", **row) for row in equilibrium_family(model, radii_drift, "drift",
                                                                  throttle=throttle)]
    + [dict(model="Σs (4WD)", **row) for row in equilibrium_family(
        model, radii_normal, "normal", throttle=normal_throttle)]
    + [dict(model="rear drive", **row) for row in equilibrium_family(
        model.with_effect("rear_drive"), radii_rear_drive, "drift", throttle=rear_drive_throttle)])
print(f"{len(family)} equilibria in {time.perf_counter() - t0:.1f} s, "
      f"{int((~family.found).sum())} not found")
family = family[family.found].drop(columns="found").reset_index(drop=True)
save_table(family, figures_dir, "table_equilibria")
family.round(3)

# %%
groups = [("Σs (4WD)", "drift", "tab:red", f"Σs drift, throttle {throttle:g}"),
          ("Σs (4WD)", "normal", "tab:blue", f"Σs normal cornering, throttle {normal_throttle:g}"),
          ("rear drive", "drift", "tab:purple", f"rear-drive drift, throttle {rear_drive_throttle:g}")]
panels = [("vx", "$V_x$ (m/s)"), ("vy", "$V_y$ (m/s)"), ("r", r"$\dot\psi$ (rad/s)"),
          ("sideslip_deg", r"$\beta$ (deg)"), ("omega", r"wheel speed $\omega$ (rad/s)"),
          ("steering", "steering command (−1 … 1)"), ("throttle", "throttle command (0 … 1)"),
          ("max_re_eig", r"max Re $\lambda$ (1/s)")]
# colour: the model and branch; marker: each solved equilibrium, filled when stable (max Re λ < 0)
# and hollow when unstable — one meaning per marker
fig, axes = plt.subplots(2, 4, figsize=(11, 5.4), sharex=True)
for ax, (col, label) in zip(axes.flat, panels):
    for mdl, branch, color, name in groups:
        g = family[(family.model == mdl) & (family.branch == branch)]
        ax.plot(g.radius, g[col], "-", color=color, lw=1.2)
        ax.plot(g.radius[g.stable], g[col][g.stable], "o", color=color, ms=3.5)
        ax.plot(g.radius[~g.stable], g[col][~g.stable], "o", mfc="white", mec=color, ms=3.5)
    ax.set_ylabel(label)
    if col == "max_re_eig":
        ax.axhline(0.0, color="k", lw=0.8)
for ax in axes[1]:
    ax.set_xlabel("radius R (m)")
from matplotlib.lines import Line2D
handles = ([Line2D([], [], color=c, lw=1.2, label=n) for _, _, c, n in groups]
           + [Line2D([], [], ls="", marker="o", color="0.3", ms=4, label="stable (max Re λ < 0)"),
              Line2D([], [], ls="", marker="o", mfc="white", mec="0.3", ms=4,
                     label="unstable (max Re λ > 0)")])
fig.legend(handles=handles, loc="upper center", ncol=5, fontsize=7.5, frameon=False,
           bbox_to_anchor=(0.5, 0.955))
fig.suptitle("Steady circles (clockwise) against the radius: one marker per solved equilibrium")
fig.tight_layout(rect=(0, 0, 1, 0.92))
save_figure(fig, figures_dir, "fig05_equilibria")

# %% [markdown]
# ## The optimal-control prior: from rest into the 0.8 m drift on Σs
# `drift_task` (cost: the exponent of eq 7 integrated over 3 s plus a small steering-rate
# regulariser, throttle held constant) on a Legendre–Gauss–Radau mesh graded towards $t = 0$
# (the wheels spin up within milliseconds). The 20 Hz zero-order-hold commands are replayed open
# loop in the simulator (`drift.vehicle.simulate`, RK4) and overlaid.

# %%
problem = drift_task(model, radius=radius, horizon=horizon_s, throttle=throttle, target=eq)
solution = solve(problem, LGR.graded(intervals, degree))
print(f"{problem.name}: {solution.summary()}, objective {solution.objective:.4f}")
played = replay(solution)
print("open-loop replay, max |simulated - collocated|:",
      {k: round(v, 4) for k, v in played.max_gap.items()})

t = np.linspace(0.0, solution.t_final, 301)
x, u = solution.sample(t)
traj = played.trajectory
names = problem.state_names
fig, axes = plt.subplots(1, 4, figsize=(11, 2.8))
for ax, name, label, goal in ((axes[0], "vx", "$V_x$ (m/s)", eq.state.vx),
                              (axes[1], "vy", "$V_y$ (m/s)", eq.state.vy),
                              (axes[2], "r", r"$\dot\psi$ (rad/s)", eq.state.r)):
    ax.plot(t, x[:, names.index(name)], color="k", label="collocation (LGR)")
    ax.plot(traj.time, getattr(traj, name), ".", color="tab:red", ms=3, label="Σs replay, 20 Hz")
    ax.axhline(goal, color="0.5", ls=":", lw=1, label="target drift")
    ax.set_ylabel(label)
    ax.set_xlabel("t (s)")
axes[0].legend(fontsize=7)
axes[3].plot(t, u[:, 0], color="k", label="steering")
axes[3].step(traj.time[:-1], traj.steering, where="post", color="tab:red", lw=0.8,
             label="20 Hz commands")
axes[3].set_ylabel("steering command")
axes[3].set_xlabel("t (s)")
axes[3].legend(fontsize=7)
fig.suptitle(f"Drift initiation from rest on Σs (R = {radius:g} m, throttle {throttle:g})")
fig.tight_layout()
save_figure(fig, figures_dir, "fig05_drift_ocp")

# %% [markdown]
# ## The claims, recorded
# In the claims ledger (`figures/claims/fig05_drift_states.csv`), each verdict computed from the
# measured value and the threshold. The paper states the task (a steady drift at constant
# sideways velocity, from rest, by the optimal-control policy); the stability of the drift is what
# this model says (the paper is silent on it), so those rows quote the literature the paper cites.

# %%
from drift.claims import Ledger

drift_row = family[(family.model == "Σs (4WD)") & (family.branch == "drift")
                   & np.isclose(family.radius, radius)].iloc[0]
normal_row = family[(family.model == "Σs (4WD)") & (family.branch == "normal")
                    & np.isclose(family.radius, radius)].iloc[0]
rear = family[family.model == "rear drive"]
end = solution.sample([solution.t_final])[0][0]
gap = played.max_gap
# the open-loop replay of the 20 Hz commands: a bug in the simulator or the transcription if not
assert gap["vx"] < 0.01 and gap["vy"] < 0.01 and gap["r"] < 0.1, gap
assert len(rear) > 0, "no rear-drive equilibrium found"
ledger = Ledger("fig05_drift_states", figures_dir, full=check_claims)
task = "control the car in a steady-state drift, where the car maintains a constant sideways velocity"
states, eqs, ocp = "fig05_state_variables.png", "fig05_equilibria.png", "fig05_drift_ocp.png"
ledger.claim("fig05.drift_sideslip", "Fig 5", task, float(np.degrees(eq.sideslip)), ">", 20.0,
             kind="model", what=f"sideslip β of Σs's steady drift at R = {radius:g} m", unit="deg", figure=states)
ledger.claim("fig05.rear_axle_saturated", "Fig 5", task, float(abs(q.alpha_r)), ">",
             float(saturation_slip_angle(q.tire_r)),
             kind="model", what="|rear slip angle| (against the tire's saturation slip angle)", unit="rad",
             figure=states)
ledger.claim("fig05.wheels_spin", "Fig 5", task, float(eq.wheel_surface_speed / eq.state.vx), ">", 1.3,
             kind="model", what="wheel surface speed ωR over vx (power-on drift)", figure=eqs)
ledger.claim("fig05.normal_cornering_small_slip", "Fig 5", task, float(abs(normal_row.sideslip_deg)),
             "<", 5.0, kind="model", what=f"|sideslip| of normal cornering at R = {radius:g} m", unit="deg",
             figure=eqs)
# [18] stabilizes the drift by feedback: its premise is that the open-loop drift equilibrium is
# unstable (max Re λ > 0). Σs's 4WD drift is stable here (docs/sigma-c.md), against that premise:
# recorded as what it is, a known difference of our model; the rear-drive variant is unstable.
ledger.claim("fig05.drift_unstable_4wd", "Fig 5 (stability)",
             "Recent work demonstrated an LQR and backstepping control approach to stabilizing a "
             "car under steady-state drift conditions [18]", float(eq.eigenvalues.real.max()), ">",
             0.0, kind="model", what=f"max Re λ of Σs's 4WD drift at R = {radius:g} m (unstable, as [18]'s premise: > 0)",
             unit="1/s", figure=eqs)
ledger.claim("fig05.rear_drive_unstable", "Fig 5 (stability)",
             "Recent work demonstrated an LQR and backstepping control approach to stabilizing a "
             "car under steady-state drift conditions [18]", float(rear.max_re_eig.min()), ">", 0.0,
             kind="model", what="smallest max Re λ of the rear-drive drifts over R (unstable: > 0)", unit="1/s",
             figure=eqs)
ledger.claim("fig05.ocp_solved", "Fig 5 (optimal-control prior)",
             "GPOPS is used to solve for π_s*, the optimal policy in the deterministic simulation",
             solution.status, "==", "Solve_Succeeded", kind="model", what="IPOPT status", figure=ocp)
ledger.claim("fig05.ocp_ends_on_target", "Fig 5 (optimal-control prior)",
             "GPOPS is used to solve for π_s*, the optimal policy in the deterministic simulation",
             float(np.max(np.abs(end[:3] - eq.state.to_array(names)[:3]))), "<=", 0.01,
             kind="model", what="largest |vx, vy, r at the end − target drift|", unit="m/s or rad/s", figure=ocp)
ledger.table()
