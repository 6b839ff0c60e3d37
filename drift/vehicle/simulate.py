"""The rollout loop: 20 Hz zero-order-hold control, RK4 on a fine inner step.

One loop (:func:`simulate`) serves open-loop command sequences and closed-loop
policies, deterministic and noisy worlds. The integration step is written once
(:func:`rk4_step`, backend-generic) and evaluated either with numpy or as a
compiled CasADi function (:class:`Stepper`, the default, about 70 times faster
per step); both give the same numbers to rounding.

Timing: control step ``dt`` (default 0.05 s, 20 Hz); each control interval is
integrated with ``substeps`` classical RK4 steps of ``h = dt / substeps``
(default 20, ``h = 2.5`` ms). Explicit RK4 is stable while ``h lambda`` stays
inside its stability region (down to about -2.78 on the negative real axis).
The fastest mode is the wheel-slip mode at rest, about -500 1/s for the DART
defaults (10 substeps would do, at ``h lambda = -2.4``); 20 leave room for
higher friction, lighter wheels and Σc's parameter perturbations. Every
:func:`simulate` call checks the step at rest (:func:`check_inner_step`) and
refuses an unstable one, naming the substeps needed, because an unstable RK4
often chatters at a bounded, wrong amplitude instead of overflowing. A state
that still becomes non-finite raises ``FloatingPointError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from drift.vehicle.backend import CA, NP, Backend
from drift.vehicle.model import POSE, Model, State, pose_rates


def augmented_rhs(model: Model, x, u, B: Backend, theta=None):
    """Derivative of the simulator state ``state_names + POSE`` (vector in, vector out)."""
    n = len(model.state_names)
    ode = model.rhs(State.from_array(model.state_names, x), (u[0], u[1]), B, theta)
    pose = pose_rates(B, x[0], x[1], x[2], x[n + 2])
    return B.stack([getattr(ode, s) for s in model.state_names] + list(pose))


def rk4_step(f: Callable, x, inputs: Sequence, h: float):
    """Classical RK4 over ``len(inputs)`` substeps of ``h`` (s), input held per substep.

    ``f(x, u) -> x_dot``; ``inputs[j]`` is the (steering, throttle) pair applied
    in substep ``j``. Works on numpy arrays and CasADi columns alike.
    """
    for u in inputs:
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class Stepper:
    """Compiled (CasADi) control step of one model *structure*, an explicit reusable value.

    All numeric parameters are inputs of the compiled function, so one stepper
    serves every model with the same effects in the same order (e.g. the
    per-episode perturbed models of Σc). ``stepper(model, x, U)`` returns the
    state after one control interval: ``x`` (n + 3,) in ``state_names + POSE``
    order, ``U`` (substeps, 2) the inputs applied in each substep.
    """

    def __init__(self, model: Model, dt: float = 0.05, substeps: int = 20):
        import casadi

        _check_timing(dt, substeps)
        self.dt, self.substeps = float(dt), int(substeps)
        self.effect_names = model.effect_names
        self.theta_names = tuple(model.parameters())
        n = len(model.state_names) + len(POSE)
        x, u = casadi.SX.sym("x", n), casadi.SX.sym("u", 2)
        th = casadi.SX.sym("theta", len(self.theta_names))
        theta = {name: th[i] for i, name in enumerate(self.theta_names)}
        rhs = casadi.Function("rhs", [x, u, th], [augmented_rhs(model, x, u, CA, theta)])
        U = casadi.SX.sym("U", self.substeps, 2)
        f = lambda xx, uu: rhs(xx, casadi.vertcat(*uu), th)
        inputs = [(U[j, 0], U[j, 1]) for j in range(self.substeps)]
        x_next = rk4_step(f, x, inputs, self.dt / self.substeps)
        self._function = casadi.Function("step", [x, U, th], [x_next])

    def theta(self, model: Model) -> np.ndarray:
        """The parameter vector of ``model`` in this stepper's order."""
        if model.effect_names != self.effect_names:
            raise ValueError(f"stepper was built for effects {list(self.effect_names)}, "
                             f"model has {list(model.effect_names)}")
        values = model.parameters()
        return np.array([values[n] for n in self.theta_names], dtype=float)

    def __call__(self, model: Model, x: np.ndarray, U: np.ndarray,
                 theta: np.ndarray | None = None) -> np.ndarray:
        theta = self.theta(model) if theta is None else theta
        return np.array(self._function(x, U, theta), dtype=float).ravel()


@dataclass(frozen=True)
class Trajectory:
    """Result of :func:`simulate`.

    ``time`` (T+1,) s; ``states`` (T+1, n) float64, columns ``names``
    (``model.state_names + POSE``), row k at ``time[k]``; ``commands`` (T, 2)
    the issued (steering, throttle) of each control step (applied after the
    model's delay). Columns are also attributes: ``traj.vx``, ``traj.psi``,
    ``traj.steering``, ``traj.throttle``.
    """

    time: np.ndarray
    names: tuple[str, ...]
    states: np.ndarray
    commands: np.ndarray
    dt: float

    def __getattr__(self, name: str):
        names = self.__dict__.get("names", ())
        if name in names:
            return self.states[:, names.index(name)]
        if name == "steering":
            return self.commands[:, 0]
        if name == "throttle":
            return self.commands[:, 1]
        raise AttributeError(f"trajectory has no {name!r}; states are {list(names)}")

    def __len__(self) -> int:
        return len(self.commands)

    def state(self, k: int) -> State:
        """State at control step ``k`` (0..T) as a :class:`State`."""
        return State.from_array(self.names, self.states[k])

    @property
    def sideslip(self) -> np.ndarray:
        """Sideslip ``beta = atan2(vy, vx)`` (rad), (T+1,)."""
        return np.arctan2(self.vy, self.vx)


def rk4_amplification(model: Model, h: float) -> tuple[float, complex]:
    """Largest RK4 amplification ``|1 + z + z^2/2 + z^3/6 + z^4/24|``, ``z = h lambda``,
    over the decaying modes (``Re lambda < 0``) of the linearisation at rest.

    Rest is the stiffest point of the model: every slip divides by its smallest
    reference speed ``v_eps`` there. Steering and throttle commands of -1, 0 and
    1 are tried (with a servo state, ``delta`` at the commanded angle). The
    Jacobian is taken by complex step on the numpy backend (exact to rounding).
    Returns (amplification, fastest eigenvalue).
    """
    from drift.vehicle.tires import steering_angle

    names = model.state_names
    n = len(names)
    worst, fastest = 0.0, 0.0j
    for steer in (-1.0, 0.0, 1.0):
        for throttle in (-1.0, 0.0, 1.0):
            base = np.zeros(n, dtype=complex)
            if "delta" in names:
                base[names.index("delta")] = steering_angle(NP, model.params, steer)
            u = np.array([steer, throttle])
            A = np.empty((n, n))
            for i in range(n):
                x = base.copy()
                x[i] += 1e-30j
                A[:, i] = np.imag(model.rhs_vector(x, u, NP)) / 1e-30
            eig = np.linalg.eigvals(A)
            eig = eig[eig.real < 0]
            z = h * eig
            amp = np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)
            if len(eig) and np.max(amp) > worst:
                worst = float(np.max(amp))
            if len(eig) and np.max(np.abs(eig)) > abs(fastest):
                fastest = complex(eig[np.argmax(np.abs(eig))])
    return worst, fastest


#: models whose inner step passed :func:`check_inner_step`, keyed by :func:`_stable_key` (a
#: world that draws the same model for every episode checks it once); the values hold the
#: effect objects, so that an ``id`` in a key is not reused while the key is kept
_STABLE: dict = {}
_STABLE_MAX = 256


def _stable_key(model: Model, dt: float, substeps: int):
    return (tuple(sorted(model.parameters().items())),
            tuple((e.name, id(e.effect)) for e in model.effects), float(dt), int(substeps))


def check_inner_step(model: Model, dt: float, substeps: int) -> None:
    """Raise ``ValueError`` if RK4 with ``h = dt / substeps`` is unstable for ``model``
    (a pure function of the model's equations and values: a model that passed is not checked
    again)."""
    key = _stable_key(model, dt, substeps)
    if key in _STABLE:
        return
    # 1 + 1e-12: a decaying mode's amplification exceeds 1 only when RK4 is unstable for it
    # (slow modes sit just below 1 and must not trip the check through rounding)
    amp, fastest = rk4_amplification(model, dt / substeps)
    if amp <= 1.0 + 1e-12:
        if len(_STABLE) >= _STABLE_MAX:
            _STABLE.pop(next(iter(_STABLE)))
        _STABLE[key] = tuple(e.effect for e in model.effects)
        return
    needed = substeps
    while rk4_amplification(model, dt / needed)[0] > 1.0 + 1e-12 and needed < 100000:
        needed *= 2
    raise ValueError(
        f"substeps={substeps} (h = {1e3 * dt / substeps:.3g} ms) makes RK4 unstable for this "
        f"model: its fastest mode at rest is {fastest.real:.4g} 1/s (RK4 amplification "
        f"{amp:.3g}); "
        f"use substeps >= {needed}")


def _check_timing(dt, substeps):
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")


def _check_command(u, where: str) -> np.ndarray:
    arr = np.asarray(u, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{where} must be (steering, throttle), shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where} is not finite: {arr}")
    if np.any(np.abs(arr) > 1.0):
        raise ValueError(f"{where} = {arr} is outside the command range [-1, 1]")
    return arr


def simulate(model: Model, x0: State | Mapping[str, float], controls, dt: float = 0.05,
             rng: np.random.Generator | None = None,
             process_noise: Mapping[str, float] | None = None, *, steps: int | None = None,
             substeps: int = 20, engine: str | Stepper = "casadi",
             u_before: Sequence[float] = (0.0, 0.0)) -> Trajectory:
    """Roll out ``model`` from ``x0`` under commands or a policy.

    Parameters
    ----------
    model : the vehicle model (its ``delay`` shifts the applied commands).
    x0 : initial state; core states ``vx, vy, r, omega`` required, effect states
        and pose ``x, y, psi`` default (see :meth:`Model.initial_state`).
    controls : (T, 2) array of (steering, throttle) per control step, or a
        policy ``policy(t, state) -> (steering, throttle)`` called at each control
        step with the current :class:`State` (then ``steps`` = T is required).
    dt : control interval (s); inputs are held constant (zero-order hold).
    rng, process_noise : optional additive Gaussian noise after each control
        step, ``x_{k+1} += sigma * N(0, 1)`` with ``sigma`` per state name
        (units of the state); needs an explicit ``numpy.random.Generator``.
    substeps : RK4 steps per control interval (checked for stability).
    engine : ``"casadi"`` (compile the step for this call, ~0.06 s, then
        ~0.5 ms per control step), a prebuilt :class:`Stepper` (compiled once,
        reused), or ``"numpy"`` (the numpy backend, ~30 ms per control step).
        All evaluate the same equations and agree to rounding.
    u_before : command taken as issued before ``t = 0`` (seen during the delay).

    Returns a :class:`Trajectory` with T + 1 states (``x0`` included).
    """
    _check_timing(dt, substeps)
    if not isinstance(model, Model):
        raise TypeError(f"model must be a drift.vehicle.Model, got {type(model).__name__}")
    names = model.state_names + POSE
    policy = controls if callable(controls) else None
    if policy is None:
        commands = np.asarray(controls, dtype=float)
        if commands.ndim != 2 or commands.shape[1] != 2:
            raise ValueError(f"controls must have shape (T, 2) (steering, throttle), got "
                             f"shape {commands.shape}")
        bad = ~np.isfinite(commands)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ValueError(f"controls[{row}, {col}] is not finite ({commands[row, col]})")
        out = np.abs(commands) > 1.0
        if out.any():
            row, col = np.argwhere(out)[0]
            raise ValueError(f"controls[{row}, {col}] = {commands[row, col]} is outside [-1, 1]")
        if steps is not None and steps != len(commands):
            raise ValueError(f"steps={steps} disagrees with {len(commands)} rows of controls")
        horizon = len(commands)
    else:
        if not (isinstance(steps, (int, np.integer)) and steps >= 0):
            raise ValueError("a policy needs steps=T (a non-negative integer)")
        horizon = int(steps)
        commands = np.zeros((horizon, 2))
    noise = _noise_vector(process_noise, names, rng)
    before = _check_command(u_before, "u_before")

    h = dt / substeps
    check_inner_step(model, dt, substeps)
    delay_substeps = int(round(model.delay / h))
    if engine == "numpy":
        f = lambda x, u: augmented_rhs(model, x, u, NP)
        step = lambda x, U: rk4_step(f, x, U, h)
    else:
        stepper = Stepper(model, dt, substeps) if engine == "casadi" else engine
        if not isinstance(stepper, Stepper):
            raise ValueError(f"engine must be 'numpy', 'casadi' or a Stepper, got {engine!r}")
        if (stepper.dt, stepper.substeps) != (float(dt), int(substeps)):
            raise ValueError(f"stepper was built for dt={stepper.dt}, substeps={stepper.substeps}")
        theta = stepper.theta(model)
        step = lambda x, U: stepper(model, x, U, theta)

    first = model.initial_state(x0, before if policy is not None else
                                (commands[0] if horizon else before))
    states = np.empty((horizon + 1, len(names)))
    states[0] = first.to_array(names)
    for k in range(horizon):
        t = k * dt
        if policy is not None:
            commands[k] = _check_command(policy(t, State.from_array(names, states[k])),
                                         f"policy output at step {k} (t={t:g} s)")
        # command issued at substep g - delay acts in substep g (zero-order hold)
        U = np.empty((substeps, 2))
        for j in range(substeps):
            issued = (k * substeps + j - delay_substeps) // substeps
            U[j] = commands[issued] if issued >= 0 else before
        x_next = np.asarray(step(states[k], U), dtype=float)
        if noise is not None:
            x_next = x_next + noise * rng.standard_normal(len(names))
        if not np.all(np.isfinite(x_next)):
            raise FloatingPointError(
                f"integration diverged in control step {k} (t={t:g} s): state {dict(zip(names, x_next))}; "
                f"increase substeps (now {substeps})")
        states[k + 1] = x_next
    time = dt * np.arange(horizon + 1)
    return Trajectory(time=time, names=names, states=states, commands=commands, dt=float(dt))


def _noise_vector(process_noise, names, rng):
    if not process_noise:
        return None
    if rng is None or not isinstance(rng, np.random.Generator):
        raise ValueError("process_noise needs rng=numpy.random.Generator (no global seeds)")
    unknown = sorted(set(process_noise) - set(names))
    if unknown:
        raise KeyError(f"process_noise names unknown state(s) {unknown}; states are {list(names)}")
    sigma = np.zeros(len(names))
    for name, value in process_noise.items():
        value = float(value)
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"process_noise[{name!r}] must be a finite std >= 0, got {value}")
        sigma[names.index(name)] = value
    return sigma
