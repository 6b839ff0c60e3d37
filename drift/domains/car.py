"""The car domains of the paper (§V-B): steady-state drifting (eq 7, Figs 6, 8) and turning (Fig 7).

A :class:`CarWorld` wraps a stochastic vehicle world (:class:`~drift.vehicle.NoisyModel`: Σc, or
Σrw) as a PILCO world: ``rollout(policy, H, rng)``, the initial state distribution ``m0, S0``,
the ``plant`` index bookkeeping and the saturating ``cost``.

The PILCO state is the paper's (§V-B): body-frame velocities ``vx``, ``vy`` (m/s), yaw rate ``r``
(rad/s) and the wheel speed, here as the wheel *surface* speed ``vw = omega R`` (m/s) so that all
four entries have comparable scales (``omega`` itself is ~130 rad/s in a drift). Internal states of
the simulator (the servo angle of Σc's ``servo_lag``, the pose) are not part of it: the learner sees
what the car's sensors give, and the GP absorbs the rest as noise, as on the real car.

Drift task (eq 7): ``c(x) = 1 - exp(-|(vx, vy, r) - (vx_ss, vy_ss, r_ss)|^2 / (2 sigma^2))`` with
the steady state of a drift equilibrium (:func:`drift.vehicle.solve_equilibrium`, radius 0.8 m),
the throttle held constant at the equilibrium's, the steering learned; episodes start at rest.
The paper gives no ``sigma``; we use ``sigma = 1`` (units of the mixed vector; a stated choice).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drift.mm.loss import SaturatingCost
from drift.mm.propagate import Plant
from drift.vehicle import NoisyModel, State, Stepper, simulate, solve_equilibrium

DT = 0.05                      # s, 20 Hz control
STATE_NAMES = ("vx", "vy", "r", "vw")
STATE_UNITS = ("m/s", "m/s", "rad/s", "m/s")


@dataclass(frozen=True)
class DriftTarget:
    """The steady drift the task aims at: ``vx, vy`` (m/s), ``r`` (rad/s), the constant throttle
    and, for reference, the equilibrium steering command, radius (m) and wheel surface speed."""

    vx: float
    vy: float
    r: float
    throttle: float
    steering: float
    radius: float
    vw: float

    @property
    def z(self) -> np.ndarray:
        """Cost target in the PILCO state ``(vx, vy, r, vw)`` (``vw`` is not weighted)."""
        return np.array([self.vx, self.vy, self.r, self.vw])

    @classmethod
    def from_model(cls, model, radius: float = 0.8, throttle: float = 0.7) -> "DriftTarget":
        """Drift-branch equilibrium of ``model`` (a :class:`~drift.vehicle.Model`) at ``radius``
        with the given constant ``throttle``, clockwise as in the DART drift logs."""
        eq = solve_equilibrium(model, radius=radius, throttle=throttle, branch="drift")
        s = eq.state
        return cls(vx=float(s.vx), vy=float(s.vy), r=float(s.r), throttle=float(throttle),
                   steering=float(eq.steering), radius=float(eq.radius),
                   vw=float(s.omega) * model.params.wheel_radius)


@dataclass(frozen=True)
class Episode:
    """One roll-out: PILCO states ``x (H+1, 4)``, actions ``u (H, U)``, per-step cost ``cost (H,)``
    of ``x_1..x_H``, the full simulator trajectory ``traj`` (pose included) and whether the car
    left the arena (the episode is then shorter)."""

    x: np.ndarray
    u: np.ndarray
    cost: np.ndarray
    traj: object = field(repr=False, default=None)

    @property
    def total_cost(self) -> float:
        return float(np.sum(self.cost))


def pilco_state(names, states: np.ndarray, wheel_radius: float) -> np.ndarray:
    """``(vx, vy, r, vw)`` rows from simulator state rows (columns ``names``)."""
    idx = [names.index(n) for n in ("vx", "vy", "r", "omega")]
    x = np.asarray(states)[..., idx].astype(float)
    x[..., 3] *= wheel_radius
    return x


@dataclass(frozen=True)
class DriftTask:
    """Eq 7: reach and hold ``target`` from rest; steering learned, throttle held at the target's.

    PILCO state ``(vx, vy, r, vw)``; cost width ``sigma`` on ``(vx, vy, r)``; ``x0_std`` the
    std of the measured initial state (the car at rest). ``observe_steering``: the PILCO state
    has the front wheels' steering angle ``delta`` (rad, the simulator's servo state) as a fifth
    entry, not weighted in the cost (a variant: the paper's state is the first four)."""

    target: DriftTarget
    sigma: float = 1.0
    x0_std: float = 0.01
    observe_steering: bool = False

    action_names = ("steering",)

    @property
    def state_names(self) -> tuple[str, ...]:
        return STATE_NAMES + (("delta",) if self.observe_steering else ())

    @property
    def cost(self) -> SaturatingCost:
        extra = len(self.state_names) - 4
        W = np.diag([1.0, 1.0, 1.0, 0.0] + [0.0] * extra) / self.sigma ** 2
        return SaturatingCost(W=W, z=np.concatenate([self.target.z, np.zeros(extra)]))

    @property
    def m0(self) -> np.ndarray:
        return np.zeros(len(self.state_names))

    @property
    def S0(self) -> np.ndarray:
        return self.x0_std ** 2 * np.eye(len(self.state_names))

    def stage_cost(self, x: np.ndarray) -> np.ndarray:
        """Eq 7 at PILCO states ``x (..., 4)``."""
        d = np.asarray(x)[..., :3] - self.target.z[:3]
        return 1.0 - np.exp(-np.sum(d ** 2, axis=-1) / (2 * self.sigma ** 2))

    def initial_state(self, rng: np.random.Generator, wheel_radius: float) -> dict:
        """At rest plus ``x0_std`` noise (the wheel rolling at the matching speed)."""
        n = self.x0_std * rng.standard_normal(4)
        x0 = {"vx": n[0], "vy": n[1], "r": n[2], "omega": (n[0] + n[3]) / wheel_radius}
        if self.observe_steering:            # the draw of the paper's four states unchanged
            x0["delta"] = self.x0_std * rng.standard_normal()
        return x0

    def commands(self, a: np.ndarray) -> tuple[float, float]:
        return float(a[0]), self.target.throttle


@dataclass(frozen=True)
class TurnTask:
    """Paper Fig 7: from ``v_start`` forward, reverse the direction of travel in minimum time and
    keep moving at ``v_end`` the opposite way; steering and throttle learned.

    The car must *turn around*: drive forward at ``v_end`` in the opposite direction. The cost
    is eq 7's saturating form on the world-frame velocity ``(vX, vY)``, target ``(-v_end, 0)``,
    and on the body-frame forward speed ``vx``, target ``+v_end``, width ``sigma_v`` (m/s).
    Without the ``vx`` term, reversing at 3 m/s without turning would cost as little as the
    turn (a random policy found exactly that: ``docs/sigma-c.md``). Summing the cost over the
    horizon rewards arriving early ("minimum time").
    PILCO state ``(vx, vy, r, vw, vX, vY)``: the body-frame state plus the world-frame velocity
    (which carries the heading). From the start, the target is 5 m/s away: the cost is flat
    there, which is what makes the task hard for a randomly initialized policy."""

    v_start: float = 2.0
    v_end: float = 3.0
    sigma_v: float = 1.0
    x0_std: float = 0.01

    state_names = STATE_NAMES + ("vX", "vY")
    action_names = ("steering", "throttle")

    @property
    def z(self) -> np.ndarray:
        return np.array([self.v_end, 0.0, 0.0, 0.0, -self.v_end, 0.0])

    @property
    def cost(self) -> SaturatingCost:
        W = np.diag([1.0, 0.0, 0.0, 0.0, 1.0, 1.0]) / self.sigma_v ** 2
        return SaturatingCost(W=W, z=self.z)

    @property
    def m0(self) -> np.ndarray:
        return np.array([self.v_start, 0.0, 0.0, self.v_start, self.v_start, 0.0])

    @property
    def S0(self) -> np.ndarray:
        return self.x0_std ** 2 * np.eye(6)

    def stage_cost(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x)
        d2 = ((x[..., 0] - self.v_end) ** 2 + (x[..., 4] + self.v_end) ** 2
              + x[..., 5] ** 2) / self.sigma_v ** 2
        return 1.0 - np.exp(-d2 / 2)

    def initial_state(self, rng: np.random.Generator, wheel_radius: float) -> dict:
        n = self.x0_std * rng.standard_normal(5)
        vx = self.v_start + n[0]
        return {"vx": vx, "vy": n[1], "r": n[2], "omega": (vx + n[3]) / wheel_radius, "psi": n[4]}

    def commands(self, a: np.ndarray) -> tuple[float, float]:
        return float(a[0]), float(a[1])


@dataclass
class CarWorld:
    """A vehicle world as a PILCO world: ``world`` the stochastic simulator (Σc or Σrw),
    ``task`` a :class:`DriftTask` or :class:`TurnTask`, ``name`` a label."""

    world: NoisyModel
    task: DriftTask | TurnTask
    substeps: int = 20
    name: str = "sigma_c"
    _stepper: Stepper | None = field(default=None, init=False, repr=False, compare=False)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_stepper"] = None         # compiled CasADi functions are rebuilt in each process
        return d

    @property
    def stepper(self) -> Stepper:
        if self._stepper is None:
            self._stepper = Stepper(self.world.model, DT, self.substeps)
        return self._stepper

    @property
    def wheel_radius(self) -> float:
        return self.world.model.params.wheel_radius

    cost = property(lambda self: self.task.cost)
    m0 = property(lambda self: self.task.m0)
    S0 = property(lambda self: self.task.S0)

    @property
    def plant(self) -> Plant:
        return Plant.simple(len(self.task.state_names))

    def random_action(self, rng: np.random.Generator) -> np.ndarray:
        """Uniform in [-1, 1] per action: the exploration of an initial random episode."""
        return rng.uniform(-1.0, 1.0, size=len(self.task.action_names))

    def observe(self, names, states: np.ndarray) -> np.ndarray:
        """PILCO states of the task from simulator state rows (columns ``names``)."""
        x = pilco_state(names, states, self.wheel_radius)
        if "delta" in self.task.state_names:
            x = np.concatenate([x, np.asarray(states)[..., [names.index("delta")]].astype(float)],
                               axis=-1)
        if "vX" in self.task.state_names:
            s = np.asarray(states)
            vx, vy, psi = (s[..., names.index(n)] for n in ("vx", "vy", "psi"))
            world = np.stack([vx * np.cos(psi) - vy * np.sin(psi),
                              vx * np.sin(psi) + vy * np.cos(psi)], axis=-1)
            x = np.concatenate([x, world], axis=-1)
        return x

    def rollout(self, policy, H: int, rng: np.random.Generator) -> Episode:
        """One episode of ``H`` steps: a model drawn from the world, the task's initial state,
        ``policy (D,) -> action (U,)`` at every control step, the world's process noise."""
        return self.rollout_controller(lambda k, names, s: policy(self.observe(names, s)), H, rng)

    def rollout_controller(self, action_of, H: int, rng: np.random.Generator) -> Episode:
        """:meth:`rollout` with a controller that sees more than the PILCO state:
        ``action_of(k, names, s) -> action (U,)`` at control step ``k`` from the simulator's
        whole state ``s`` (columns ``names``: the model's states and the pose), e.g. a
        time-varying tracking law."""
        model = self.world.sample(rng)
        x0 = self.task.initial_state(rng, self.wheel_radius)
        names = model.state_names + ("x", "y", "psi")

        def control(t, state: State):
            s = state.to_array(names)
            a = np.clip(np.asarray(action_of(int(round(t / DT)), names, s), dtype=float).ravel(),
                        -1.0, 1.0)
            return self.task.commands(a)

        traj = simulate(model, x0, control, DT, rng=rng, process_noise=self.world.process_noise,
                        steps=H, substeps=self.substeps, engine=self.stepper)
        x = self.observe(traj.names, traj.states)
        u = traj.commands[:, :len(self.task.action_names)].copy()
        return Episode(x=x, u=u, cost=self.task.stage_cost(x[1:]), traj=traj)

