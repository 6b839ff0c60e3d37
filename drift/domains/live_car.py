"""A car behind the live-car protocol as a PILCO world: the "real world" of Algorithm 1.

:class:`LiveCarWorld` talks to a :class:`drift.logs.LiveCar` — the real car, or the simulated car
(:class:`drift.simcar.SimulatedCar` over Σrw) that stands in for it here — and learns from what
the lab's adapter makes of the car's raw log, exactly as it would with the real car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.domains.car import DT, DriftTask, Episode
from drift.mm.propagate import Plant


@dataclass
class LiveCarWorld:
    """A car behind the live-car protocol (:class:`drift.logs.LiveCar`) as a PILCO world.

    Each roll-out resets the car, drives it with the policy for ``H`` control steps, converts the
    raw log it returns with the lab's adapter (:func:`drift.logs.convert`) and learns from the
    converted, measured states — exactly what would happen with the real car; a simulated car
    (:class:`drift.simcar.SimulatedCar` over Σrw) stands in for it here. The policy sees the
    car's own state estimate ``[vx, vy, r, omega]``, as PILCO state ``(vx, vy, r, omega R)``.
    Drift task only (its state needs no pose). ``seconds`` counts the driving time used. When
    the car leaves its arena the log ends early: the episode keeps the steps driven and is
    charged the maximum cost (1) for each step it did not complete.
    """

    car: object
    task: DriftTask
    wheel_radius: float
    options: object = None
    name: str = "sigma_rw"
    seconds: float = 0.0
    episodes: int = 0

    cost = property(lambda self: self.task.cost)
    m0 = property(lambda self: self.task.m0)
    S0 = property(lambda self: self.task.S0)

    @property
    def plant(self) -> Plant:
        return Plant.simple(len(self.task.state_names))

    def random_action(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=len(self.task.action_names))

    def rollout(self, policy, H: int, rng: np.random.Generator) -> Episode:
        """One episode on the car: reset, drive ``H`` steps, convert the raw log, return the
        measured episode (``traj`` is the tidy table, with the measured pose)."""
        from drift.logs import ConvertOptions, convert

        R = self.wheel_radius

        def drive(estimate):
            e = np.asarray(estimate, dtype=float)
            xs = np.array([e[0], e[1], e[2], e[3] * R])
            a = np.clip(np.asarray(policy(xs), dtype=float).ravel(), -1.0, 1.0)
            return np.array(self.task.commands(a))

        self.car.reset()
        raw = self.car.run(drive, H, DT)
        log = convert(raw, episode=self.episodes, options=self.options or ConvertOptions())
        tidy = log.data
        tidy.attrs["provenance"] = dict(log.provenance)   # where the episode came from
        self.episodes += 1
        ok = tidy[["vx", "vy", "r", "omega", "delta_cmd"]].notna().all(axis=1).to_numpy()
        if not ok.all():
            first_bad = int(np.argmin(ok))
            tidy = tidy.iloc[:first_bad]
        x = np.column_stack([tidy.vx, tidy.vy, tidy.r, tidy.omega * R])[:H + 1]
        u = tidy[["delta_cmd"]].to_numpy()[:len(x) - 1]
        if len(x) < 2:
            raise RuntimeError(f"the car's log converted to {len(x)} usable rows; nothing to learn from")
        self.seconds += (len(x) - 1) * DT
        # an episode cut short (the car left the arena) is charged the full cost for the rest
        cost = np.concatenate([self.task.stage_cost(x[1:]), np.ones(H - (len(x) - 1))])
        traj = tidy.iloc[:len(x)].copy()
        traj.attrs = dict(tidy.attrs)
        return Episode(x=x, u=u, cost=cost, traj=traj)
