"""Measurements of car roll-outs that the paper describes in words: counter-steering and the
three phases of the learned drift (:func:`drift_phases`).

The paper says of the learned drift policies that the car "quickly initiate[s] a drifting motion
by turning into the drift, briefly counter steering, and then settling on a near constant steering
angle" (Fig 6), and that the policy learned on the real car has "a longer period of
counter-steering (see δ in Figure 8 from 0.7-1.5 seconds)" than the simulator's (Fig 8).

Definition used here. The drift turns with the sign of the target yaw rate ``r_ss``. A steering
command *turns into* the drift when it has that sign and *counter-steers* when it has the other
one. A step counts as counter-steering when ``-sign(r_ss) * steering > threshold`` (a normalized
command; default 0.05, i.e. 5 % of full lock, so that a policy hovering at zero does not count).
:func:`counter_steer` reports, per episode, the counter-steering seconds, the first and last
counter-steering time, and the number of separate counter-steering intervals (one long interval
is the paper's description; many one-step blips are chatter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.domains.car import DT  # control period of the car tasks (s)


@dataclass(frozen=True)
class CounterSteer:
    """Counter-steering of one episode (see the module doc). Times in s from the episode start;
    ``first``/``last`` are NaN when the episode never counter-steers."""

    seconds: float
    first: float
    last: float
    intervals: int
    longest: float


def counter_steer(steering, turn_sign: float, *, dt: float = DT, threshold: float = 0.05,
                  window: tuple[float, float] | None = None) -> CounterSteer:
    """Counter-steering of one sequence of normalized steering commands ``steering (H,)``.

    ``turn_sign`` is the sign of the target yaw rate; ``window = (t0, t1)`` restricts the
    measurement to ``t0 <= t < t1`` (the whole episode by default).
    """
    d = np.asarray(steering, dtype=float).ravel()
    if d.size == 0:
        raise ValueError("counter_steer: empty steering sequence")
    if not np.all(np.isfinite(d)):
        raise ValueError("counter_steer: steering contains NaN or inf")
    if turn_sign == 0 or not np.isfinite(turn_sign):
        raise ValueError(f"counter_steer: turn_sign must be a non-zero number, got {turn_sign}")
    t = np.arange(d.size) * dt
    keep = np.ones(d.size, bool) if window is None else (t >= window[0]) & (t < window[1])
    cs = (-np.sign(turn_sign) * d > threshold) & keep
    if not cs.any():
        return CounterSteer(0.0, float("nan"), float("nan"), 0, 0.0)
    # runs of consecutive counter-steering steps
    edges = np.diff(np.concatenate([[0], cs.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    times = t[cs]
    return CounterSteer(seconds=float(cs.sum() * dt), first=float(times[0]), last=float(times[-1]),
                        intervals=len(starts), longest=float((stops - starts).max() * dt))


def counter_steer_table(groups: dict, turn_sign: float, **kw):
    """One row per (group, episode): ``groups`` maps a label to episodes (with ``u (H, U)``,
    steering in column 0). Returns a DataFrame ``group, episode, seconds, first, last,
    intervals, longest``."""
    import pandas as pd

    rows = []
    for label, episodes in groups.items():
        for i, ep in enumerate(episodes):
            c = counter_steer(np.asarray(ep.u)[:, 0], turn_sign, **kw)
            rows.append({"group": label, "episode": i, **c.__dict__})
    return pd.DataFrame(rows)


def counter_steer_summary(groups: dict, turn_sign: float, **kw):
    """Per group of :func:`counter_steer_table`: episodes, mean counter-steering seconds, how many
    episodes counter-steer at all, mean number of intervals, mean longest interval, median first
    and last counter-steering time."""
    table = counter_steer_table(groups, turn_sign, **kw)
    return table.groupby("group", sort=False).agg(
        episodes=("seconds", "size"), counter_steer_s_mean=("seconds", "mean"),
        episodes_with_counter_steer=("seconds", lambda s: int((s > 0).sum())),
        intervals_mean=("intervals", "mean"), longest_interval_s_mean=("longest", "mean"),
        first_s_median=("first", "median"), last_s_median=("last", "median")).reset_index()


@dataclass(frozen=True)
class DriftPhases:
    """The three phases of the paper's Fig 6 description in one episode (see :func:`drift_phases`):
    ``turn_in`` the first clear steering command (beyond the threshold) turns into the drift
    within ``turn_in_s``; ``counter_steer`` a counter-steer follows it, brief (at most
    ``brief_s`` in all) and over before the final window; ``constant`` the steering over the
    final window has a standard deviation of at most ``constant_std`` (normalized command);
    ``all`` the three together. ``final_std`` is that standard deviation."""

    turn_in: bool
    counter_steer: bool
    constant: bool
    final_std: float

    @property
    def all(self) -> bool:
        return self.turn_in and self.counter_steer and self.constant


def drift_phases(steering, turn_sign: float, *, dt: float = DT, threshold: float = 0.05,
                 turn_in_s: float = 1.0, brief_s: float = 1.0, final_s: float = 1.0,
                 constant_std: float = 0.1) -> DriftPhases:
    """"Turning into the drift, briefly counter steering, and then settling on a near constant
    steering angle" (paper §V-B), measured on one sequence of normalized steering commands
    ``steering (H,)`` of a drift turning with the sign ``turn_sign`` (of the target yaw rate).
    The thresholds are ours (the paper gives none): they are the keyword arguments."""
    d = np.asarray(steering, dtype=float).ravel()
    c = counter_steer(d, turn_sign, dt=dt, threshold=threshold)      # validates the input
    t = np.arange(d.size) * dt
    s = np.sign(turn_sign) * d
    clear = np.flatnonzero(np.abs(d) > threshold)
    first = clear[0] if clear.size else None
    turn_in = first is not None and s[first] > 0 and t[first] < turn_in_s
    t_final = d.size * dt - final_s
    cs = -s > threshold
    after = cs & (t > (t[first] if first is not None else np.inf))
    counter = bool(after.any()) and c.seconds <= brief_s + 1e-9 and bool(np.all(t[cs] < t_final))
    final_std = float(np.std(d[t >= t_final]))
    return DriftPhases(turn_in=bool(turn_in), counter_steer=counter,
                       constant=final_std <= constant_std, final_std=final_std)


def drift_phase_table(groups: dict, turn_sign: float, **kw):
    """One row per (group, episode) of :func:`drift_phases` (steering in column 0 of ``u``):
    ``group, episode, turn_in, counter_steer, constant, all, final_std``."""
    import pandas as pd

    rows = []
    for label, episodes in groups.items():
        for i, ep in enumerate(episodes):
            p = drift_phases(np.asarray(ep.u)[:, 0], turn_sign, **kw)
            rows.append({"group": label, "episode": i, "turn_in": p.turn_in,
                         "counter_steer": p.counter_steer, "constant": p.constant, "all": p.all,
                         "final_std": p.final_std})
    return pd.DataFrame(rows)


def steering_sides(steering, yaw_rate, *, r_min: float = 1.5, threshold: float = 0.05) -> dict:
    """Which way a car steers while it turns fast: of the samples with ``|yaw_rate| > r_min``
    (rad/s), the share steering *into* the turn (``steering`` of the yaw rate's sign, beyond
    ``threshold`` of full lock), the share *counter-steering* (the other sign, beyond it) and the
    share near zero, with the number of such samples. The sign convention must be the same for
    both (a left turn and a left steer positive, as in the tidy logs of :mod:`drift.logs`)."""
    delta = np.asarray(steering, dtype=float)
    r = np.asarray(yaw_rate, dtype=float)
    if delta.shape != r.shape:
        raise ValueError(f"steering and yaw_rate must have one shape, got {delta.shape} and {r.shape}")
    fast = np.isfinite(r) & np.isfinite(delta) & (np.abs(r) > r_min)
    n = int(fast.sum())
    if n == 0:
        return {"samples": 0, "into": np.nan, "counter": np.nan, "near zero": np.nan}
    side = np.sign(r[fast]) * delta[fast]
    return {"samples": n, "into": float(np.mean(side > threshold)),
            "counter": float(np.mean(side < -threshold)),
            "near zero": float(np.mean(np.abs(side) <= threshold))}


#: updates a learning curve must stay flat after its convergence update for the runs to count as
#: converged (:func:`convergence_update`), fixed before any verdict was read from it.
FLAT_UPDATES = 3


@dataclass(frozen=True)
class Convergence:
    """Where a group of learning curves is flat (:func:`convergence_update`): ``update`` the
    first update from which the runs' mean stays within ``2 SE`` of its value there up to the
    last update; ``flat_updates`` how many updates follow it; ``converged`` when that is at least
    :data:`FLAT_UPDATES`; ``mean`` the runs' mean cost at each update and ``largest_step_se``
    the largest later change from ``update``, in SE of the paired per-run differences."""

    update: int
    flat_updates: int
    converged: bool
    mean: np.ndarray
    largest_step_se: float


def convergence_update(costs, *, flat_updates: int = FLAT_UPDATES) -> Convergence:
    """The convergence rule of every car learning study (``docs/sigma-c.md``), stated before the
    verdicts: ``costs (runs, updates + 1)`` the mean executed cost of each run's policy after
    each update (index 0: the start policy). The convergence update is the first update ``k >=
    1`` such that for every later update ``j`` the runs' mean changes by at most two standard
    errors of the paired differences ``costs[:, j] - costs[:, k]``; the last update always
    qualifies (nothing follows it), so a group whose curves still move ends there, with
    ``converged`` False. With one run (a smoke run) the standard error is undefined and the
    last update is returned, not converged."""
    c = np.asarray(costs, dtype=float)
    if c.ndim != 2 or c.shape[1] < 2:
        raise ValueError(f"costs must be (runs, updates + 1) with at least one update, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("costs hold a non-finite value: a learning run without finite evaluated costs")
    K = c.shape[1] - 1
    mean = c.mean(axis=0)
    if c.shape[0] < 2:
        return Convergence(K, 0, False, mean, np.nan)
    for k in range(1, K + 1):
        d = c[:, k + 1:] - c[:, [k]]
        se = d.std(axis=0, ddof=1) / np.sqrt(len(c))
        steps = np.abs(d.mean(axis=0)) / np.where(se > 0, se, np.inf)
        steps = np.where((se == 0) & (d.mean(axis=0) != 0), np.inf, steps)
        if np.all(steps <= 2.0):
            return Convergence(k, K - k, K - k >= flat_updates, mean,
                               float(steps.max()) if steps.size else 0.0)
    raise AssertionError("unreachable: the last update always qualifies")


def rise_from_best(curve) -> tuple[float, int]:
    """How far a run's curve rose from its best update to its last, in standard errors of the
    paired differences over its executions (common random numbers): ``curve (updates + 1,
    n_eval)`` total costs. Returns ``(rise in SE, best update)`` (0 when the last is the best;
    the best update is taken among updates ``>= 1``)."""
    c = np.asarray(curve, dtype=float)
    if c.ndim != 2 or c.shape[0] < 2 or c.shape[1] < 2:
        raise ValueError(f"curve must be (updates + 1, n_eval) with an update and two executions, got {c.shape}")
    best = 1 + int(np.argmin(c[1:].mean(axis=1)))
    d = c[-1] - c[best]
    se = d.std(ddof=1) / np.sqrt(len(d))
    if d.mean() == 0:
        return 0.0, best
    return (float(d.mean() / se) if se > 0 else float(np.inf)), best


def learning_curve_table(runs):
    """Per run and update of ``runs`` (:class:`drift.studies.car_sim.LearningRun`): the executed
    cost's mean and std over the update's executions and the cost the model predicted for that
    policy (NaN for the start policy)."""
    import pandas as pd

    return pd.DataFrame([{"run": r.seed, "update": k, "executed mean": r.curve[k].mean(),
                          "executed std": r.curve[k].std(),
                          "predicted": r.predicted[k - 1] if k else np.nan}
                         for r in runs for k in range(r.n_updates + 1)])


#: the paper's words a convergence claim quotes (Fig 6's text on the policy it shows)
CONVERGENCE_QUOTE = "after several policy improvement steps are made"


def convergence_claim(ledger, claim_id: str, item: str, runs, *, figure: str, label: str = "",
                      quote: str = CONVERGENCE_QUOTE):
    """Record in ``ledger`` (:class:`drift.claims.Ledger`) that the curves of ``runs`` converged by
    :func:`convergence_update` (kind ``model``: at least :data:`FLAT_UPDATES` flat updates after
    the convergence update); returns the claim."""
    conv = convergence_update(np.array([r.curve.mean(axis=1) for r in runs]))
    last = runs[0].n_updates
    return ledger.claim(claim_id, item, quote, conv.flat_updates, ">=", FLAT_UPDATES, kind="model",
                        what="updates after the convergence update (car_metrics.convergence_update)",
                        figure=figure,
                        note=(f"{label}: " if label else "") + f"convergence update {conv.update} of "
                             f"{last}; runs' mean total cost there {conv.mean[conv.update]:.2f}, at the "
                             f"last update {conv.mean[-1]:.2f}")
