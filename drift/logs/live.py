"""The live-car interface: what a car (real, or a simulator standing in for one) must offer.

The learning code talks to a car through :class:`LiveCar` only: ``reset()``,
then ``run(policy, steps, dt)``, which drives ``steps`` control steps of
``dt`` seconds and returns the :class:`~drift.logs.raw.RawLog` exactly as the
car's recorder writes it. That raw log then goes through the same adapter as
a file from the lab (:func:`drift.logs.convert`), so a real car replaces the
simulated one without touching the learning code.

Only the protocol lives here; the simulator that implements it is a separate
piece of drift.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from drift.logs.raw import RawLog


@runtime_checkable
class Policy(Protocol):
    """A control policy as the car calls it once per control step.

    ``x`` [4]: the car's current state estimate (``vx``, ``vy`` in m/s, ``r``,
    ``omega`` in rad/s; the tidy dataset's units and order). Returns ``u`` [2]:
    (``delta_cmd``, ``throttle_cmd``), normalized to [-1, 1].
    """

    def __call__(self, x: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class LiveCar(Protocol):
    """A car that can be reset and driven by a policy, returning its raw log."""

    def reset(self) -> None:
        """Bring the car to its start condition (at rest, or the episode's initial state)."""
        ...

    def run(self, policy: Policy, steps: int, dt: float) -> RawLog:
        """Drive ``steps`` control steps of ``dt`` s under ``policy``; return the raw recording."""
        ...
