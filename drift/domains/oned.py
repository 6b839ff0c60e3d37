"""The paper's 1-D domain (§V-A, eq 6).

State ``x`` (m), action ``u`` with ``|u| <= 1``, dynamics ``x_dot = -a u^2`` for ``u >= 0`` and
``-b u^2`` for ``u < 0``; ``a = 3`` in both worlds, ``b = 5`` in the simulator Σc and ``1.25`` in the
"real world" Σrw (here a second simulator, as in the paper). Cost ``1 - exp(-x^2 / (2 sigma^2))``,
``sigma = 0.25``; episodes start at ``x0 = 3``; control at 20 Hz with zero-order hold, so one step
is exactly ``x' = x + dt x_dot(u)``. In Σc the fastest way to ``x = 0`` is ``u = -1`` (5 m/s), in
Σrw it is ``u = +1`` (3 m/s against 1.25 m/s).

Choices the paper leaves open, stated here: the initial state is ``N(3, 0.1^2)``; each step has
Gaussian process noise of standard deviation ``0.01`` m (so a GP can learn a noise level);
the policy is ``u = sin(A x + b)`` (the linear policy squashed to ``|u| <= 1`` by gSin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.mm.loss import SaturatingCost
from drift.mm.policy import LinearPolicy
from drift.mm.propagate import Plant

DT = 0.05          # s, 20 Hz
X0 = 3.0           # m
X0_STD = 0.1       # m
SIGMA_COST = 0.25  # m
NOISE_STD = 0.01   # m per step
A_BOTH = 3.0       # m/s
B_SIM = 5.0        # m/s
B_REAL = 1.25      # m/s


def velocity(u, a, b):
    """Eq 6: ``x_dot = -a u^2`` for ``u >= 0``, ``-b u^2`` for ``u < 0`` (m/s)."""
    u = np.asarray(u, dtype=float)
    return np.where(u >= 0.0, -a * u**2, -b * u**2)


@dataclass(frozen=True)
class Episode:
    """One roll-out: states ``x (H+1, D0)``, actions ``u (H, U)``, per-step cost ``c (H,)``
    of the states ``x_1..x_H``."""

    x: np.ndarray
    u: np.ndarray
    cost: np.ndarray

    @property
    def total_cost(self) -> float:
        return float(np.sum(self.cost))


@dataclass(frozen=True)
class OneDWorld:
    """A world of the 1-D domain: ``b = 5`` (Σc) or ``b = 1.25`` (Σrw)."""

    a: float = A_BOTH
    b: float = B_SIM
    dt: float = DT
    x0: float = X0
    x0_std: float = X0_STD
    noise_std: float = NOISE_STD
    sigma_cost: float = SIGMA_COST
    name: str = "sim"

    @property
    def cost(self) -> SaturatingCost:
        return SaturatingCost(W=np.array([[1.0 / self.sigma_cost**2]]), z=np.zeros(1))

    @property
    def plant(self) -> Plant:
        return Plant.simple(1)

    @property
    def m0(self) -> np.ndarray:
        return np.array([self.x0])

    @property
    def S0(self) -> np.ndarray:
        return np.array([[self.x0_std**2]])

    def step(self, x, u, rng):
        """``x' = x + dt x_dot(u) + noise`` (u clipped to [-1, 1])."""
        u = np.clip(u, -1.0, 1.0)
        return x + self.dt * velocity(u, self.a, self.b) + self.noise_std * rng.standard_normal(np.shape(x))

    def stage_cost(self, x):
        return 1.0 - np.exp(-np.asarray(x)[..., 0] ** 2 / (2 * self.sigma_cost**2))

    def random_action(self, rng: np.random.Generator) -> np.ndarray:
        """``u ~ U[-1, 1]``: the exploration action of the initial episode."""
        return rng.uniform(-1.0, 1.0, size=1)

    def rollout(self, policy, H: int, rng: np.random.Generator) -> Episode:
        """Run ``policy`` (a callable ``x (1,) -> u (1,)``) for ``H`` steps from ``N(x0, x0_std^2)``."""
        x = np.empty((H + 1, 1))
        u = np.empty((H, 1))
        x[0] = self.x0 + self.x0_std * rng.standard_normal(1)
        for t in range(H):
            u[t] = np.clip(policy(x[t]), -1.0, 1.0)
            x[t + 1] = self.step(x[t], u[t], rng)
        return Episode(x=x, u=u, cost=self.stage_cost(x[1:]))


def bang_bang_cost(world: OneDWorld, u_sign: float, H: int) -> float:
    """Noise-free total cost of full action ``u_sign`` until ``x`` reaches 0, then ``u = 0``
    (the two candidate strategies of Fig 3; starts at ``world.x0``)."""
    x, total = world.x0, 0.0
    for _ in range(H):
        if x > 0:
            x = max(x + world.dt * float(velocity(u_sign, world.a, world.b)), 0.0)
        total += float(world.stage_cost(np.array([x])))
    return total


def sim_world() -> OneDWorld:
    """Σc of the 1-D domain (b = 5)."""
    return OneDWorld(b=B_SIM, name="sim")


def real_world() -> OneDWorld:
    """Σrw of the 1-D domain (b = 1.25) — a second simulator, as in the paper's §V-A."""
    return OneDWorld(b=B_REAL, name="real")


def random_linear_policy(rng: np.random.Generator, scale: float = 1.0) -> LinearPolicy:
    """Random initial policy ``u = sin(A x + b)`` with ``A, b ~ N(0, scale^2)``."""
    return LinearPolicy(A=scale * rng.standard_normal((1, 1)), b=scale * rng.standard_normal(1),
                        max_u=np.ones(1))


def random_actions(rng: np.random.Generator):
    """A policy that ignores the state and draws ``u ~ U[-1, 1]`` (initial exploration)."""
    return lambda x: rng.uniform(-1.0, 1.0, size=1)
