"""Identifiability before fitting: each candidate effect's signature on *these* logs.

For a current model, logs and candidate effects (:func:`signatures`):

1. **Windows** as in :mod:`drift.lab.fit` (``horizon`` steps, one window every
   ``horizon`` rows), residual scales ``s`` per state.
2. **Signature of an effect** ``e``: the change of the normalized k-step
   predictions when ``e`` is switched on at its default strength,
   ``g_e = (x_hat[model + e] - x_hat[model]) / s`` (a vector over windows,
   steps and states), and, per parameter ``theta`` of ``e``, the sensitivity
   ``d x_hat / d z`` in the fit's well-scaled coordinate ``z``
   (:class:`drift.lab.fit.Transform`, forward differences).
3. **What re-fitting absorbs**: both are projected onto the orthogonal
   complement of the base-parameter Jacobian columns ``J_b`` (the parameters
   re-fitted with every hypothesis): ``g_perp = g - J_b J_b^+ g``. The
   *identifiable fraction* ``|g_perp| / |g|`` is 0 when re-calibrating the base
   parameters can mimic the effect on these logs, 1 when it cannot.
4. **Similarity** of two effects: the cosine of their projected signatures.
   Pairs above ``threshold`` (default 0.9) are flagged as not separable on these
   logs, with the manoeuvre that would separate them (:data:`SEPARATING`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from drift.lab.fit import (DEFAULT_BASE, K_FIT, Transform, as_episodes, feasible_start,
                           state_scale)
from drift.lab.predict import BURN_IN, SUBSTEPS, rollout_windows, window_starts
from drift.vehicle import EFFECTS, Model, get_effect

#: which part of the car each library effect acts on (for the separating manoeuvre).
CHANNEL = {"servo_lag": "steering", "latency": "timing", "combined_slip": "grip",
           "load_transfer": "grip", "friction_change": "grip", "rear_drive": "grip",
           "motor_curve": "drive", "motor_deadband": "drive", "rolling_resistance": "drive"}

#: manoeuvre that separates two effects, by their channels (order-free).
SEPARATING = {
    frozenset(["steering", "timing"]): "steering steps of several sizes: a delay shifts the whole "
                                       "response, a servo lag rounds it and its rate limit slows "
                                       "only the large steps",
    frozenset(["timing"]): "steering and throttle steps: a delay shifts both responses alike",
    frozenset(["steering"]): "steering steps of several sizes and a fast steering sine sweep",
    frozenset(["grip"]): "steady circles at increasing speed (lateral limit) and power-on turns "
                         "(throttle while cornering: combined slip and load transfer differ there)",
    frozenset(["drive"]): "throttle steps at several levels and coasting: a deadband shows at small "
                          "throttle, the motor curve at high wheel speed, resistance while coasting",
    frozenset(["grip", "drive"]): "straight-line throttle steps (drive only) against steady circles "
                                  "at constant throttle (grip only)",
    frozenset(["grip", "steering"]): "steady circles (grip, no servo transient) against steering "
                                     "steps at low lateral acceleration (servo only)",
    frozenset(["grip", "timing"]): "steady circles (no transient: no delay visible) against "
                                   "steering steps at low speed",
    frozenset(["drive", "steering"]): "straight-line throttle steps against steering steps at "
                                      "constant throttle",
    frozenset(["drive", "timing"]): "throttle steps at several levels: a delay shifts every step "
                                    "alike, a drive effect changes the steady speed",
}


def separating_manoeuvre(a: str, b: str) -> str:
    """The manoeuvre that would separate effects ``a`` and ``b`` (a rule of :data:`SEPARATING`)."""
    ca, cb = CHANNEL.get(a), CHANNEL.get(b)
    if ca is None or cb is None:
        return ("a manoeuvre that excites one effect's mechanism and not the other's (no rule for "
                "a user effect)")
    return SEPARATING[frozenset([ca, cb])]


@dataclass(frozen=True)
class Signatures:
    """Result of :func:`signatures`.

    ``table``: one row per effect: ``effect``, ``strength`` (RMS of the
    normalized signature ``g``), ``identifiable`` (``|g_perp|/|g|``), per-parameter
    identifiable fractions; ``similarity``: effects x effects cosine matrix of the
    projected signatures; ``inseparable``: flagged pairs with their similarity and
    the separating manoeuvre.
    """

    table: pd.DataFrame
    similarity: pd.DataFrame
    inseparable: pd.DataFrame

    def partners(self, effect: str) -> set[str]:
        """Effects flagged as not separable from ``effect`` on these logs."""
        out = set()
        for _, row in self.inseparable.iterrows():
            if effect in (row["a"], row["b"]):
                out.add(row["b"] if row["a"] == effect else row["a"])
        return out


def _project_out(J: np.ndarray, g: np.ndarray) -> np.ndarray:
    if J.size == 0:
        return g
    coef, *_ = np.linalg.lstsq(J, g, rcond=None)
    return g - J @ coef


def signatures(model: Model, data, candidates: Iterable | None = None, *,
               base_params: Sequence[str] = DEFAULT_BASE, horizon: int = K_FIT,
               threshold: float = 0.9, burn_in: int = BURN_IN,
               substeps: int = SUBSTEPS) -> Signatures:
    """Signatures, identifiable fractions and similarities of candidate effects (module docstring).

    ``data``: tidy DataFrame or list of them (the logs that would be fitted).
    ``candidates``: effect names or objects (default: library effects not in ``model``).
    """
    if not (0.0 < threshold < 1.0):
        raise ValueError(f"threshold must lie in (0, 1), got {threshold}")
    eps = as_episodes(data)
    scale = state_scale(eps).to_numpy()
    starts = window_starts(eps, burn_in, horizon, horizon, full=True)
    if len(starts) == 0:
        raise ValueError(f"no window of {horizon} steps after a burn-in of {burn_in}: logs too short")
    if candidates is None:
        candidates = [e for n, e in EFFECTS.items() if n not in model.effect_names]
    effects = [get_effect(c) for c in candidates]
    if not effects:
        raise ValueError("no candidate effect")

    def rollout(m, names=(), Z=None, tf=None):
        theta = None
        if names:
            th = tf.to_theta(Z)
            theta = {n: th[:, i] for i, n in enumerate(names)}
        p = rollout_windows(m, eps, starts, horizon, theta=theta, burn_in=burn_in,
                            substeps=substeps)
        return (p / scale).reshape(p.shape[0], -1)

    base = rollout(model)[0]
    rows, projected = [], {}
    for e in effects:
        m = feasible_start(model, e)[0]     # the defaults, or the nearest valid start
        own = tuple(f"{e.name}.{p.name}" for p in e.params)
        names = tuple(base_params) + own
        tf = Transform.build(m, names)
        z0 = tf.to_z(np.array([m.parameters()[n] for n in names]))
        lo, hi = tf.z_bounds
        step = 1e-5 * np.maximum(1.0, np.abs(z0))
        sign = np.where(z0 + step > hi, -1.0, 1.0)
        Z = np.vstack([z0] + [z0 + sign[i] * step[i] * np.eye(len(z0))[i] for i in range(len(z0))])
        P = rollout(m, names, Z, tf)
        ok = np.isfinite(base) & np.all(np.isfinite(P), axis=0)
        g = np.where(ok, P[0] - base, 0.0)
        J = np.where(ok[:, None], ((P[1:] - P[0]) / (sign * step)[:, None]).T, 0.0)
        Jb = J[:, :len(base_params)]
        g_perp = _project_out(Jb, g)
        projected[e.name] = g_perp
        row = {"effect": e.name, "strength": float(np.sqrt(np.mean(g ** 2))),
               "identifiable": float(np.linalg.norm(g_perp) / max(np.linalg.norm(g), 1e-300))}
        for i, n in enumerate(own):
            col = J[:, len(base_params) + i]
            row[f"identifiable[{n}]"] = float(np.linalg.norm(_project_out(Jb, col)) /
                                              max(np.linalg.norm(col), 1e-300))
        rows.append(row)
    names = [e.name for e in effects]
    sim = np.eye(len(names))
    for i, a in enumerate(names):
        for j, b in enumerate(names[:i]):
            na, nb = np.linalg.norm(projected[a]), np.linalg.norm(projected[b])
            c = float(projected[a] @ projected[b] / (na * nb)) if na > 0 and nb > 0 else 0.0
            sim[i, j] = sim[j, i] = c
    similarity = pd.DataFrame(sim, index=names, columns=names)
    flagged = [{"a": names[j], "b": names[i], "similarity": sim[i, j],
                "manoeuvre": separating_manoeuvre(names[j], names[i])}
               for i in range(len(names)) for j in range(i) if abs(sim[i, j]) >= threshold]
    return Signatures(table=pd.DataFrame(rows), similarity=similarity,
                      inseparable=pd.DataFrame(flagged, columns=["a", "b", "similarity", "manoeuvre"]))
