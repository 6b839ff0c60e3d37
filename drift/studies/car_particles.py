"""Particle roll-outs of a learning run's own dynamics GPs: a diagnostic of the car learner
(issue "the car keeps learning", item 2: "as a diagnostic variant only, particle roll-outs of the
same GP (as MC-PILCO does), to see whether a unimodal prediction is what misleads the
optimiser where a drift either holds or spins out").

PILCO predicts a policy's cost by moment matching: every step's state distribution is one
Gaussian. Where a drift either holds or spins out, the true distribution of the GP model's own
roll-outs can have two modes, which a Gaussian averages. A particle roll-out samples the same GP
model instead: each particle ``x`` steps to ``x + mu(x, u) + sqrt(var(x, u) + sn^2) e`` with
``u`` the policy's action at ``x``, ``mu`` and ``var`` the GP's posterior mean and latent
variance at that one input (no moment matching), ``sn^2`` its learned noise when the learner
propagates it, ``e`` standard normal; the cost is the mean over particles of the same saturating
cost. So the particle estimate is the GP model's own expected cost without the Gaussian
approximation of the state (up to its Monte Carlo error, which is reported).

:func:`particle_diagnosis` recomputes a learning run (as
:func:`drift.studies.car_sim.update_diagnosis` does) and lets every update's model predict every
earlier policy both ways. If the particle estimates rank the policies as the executions do where
moment matching inverts them, the unimodal approximation misleads the optimiser; if they invert
them too, the error is the GP model's mean, not its propagation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drift.cache import Study
from drift.studies import car_sim
from drift.studies.car_sim import CarStudyConfig

#: the package files the diagnosis depends on (information, as car_sim.DEPENDS)
DEPENDS = car_sim.DEPENDS + ("studies/car_particles.py",)
NUMERICS = "1"
#: particles per prediction (the Monte Carlo SE of a 60-step cost is then about 0.1-0.3)
N_PARTICLES = 400


def policy_actions(policy, X: np.ndarray) -> np.ndarray:
    """The RBF policy's actions at the states ``X (N, d)``, vectorised: ``(N, U)``, equal to
    ``policy(x)`` row by row (the network's mean at a deterministic input, then its squashing)."""
    from drift.mm.policy import POLICY_JITTER, RBFPolicy

    if type(policy) is not RBFPolicy:
        raise TypeError(f"policy_actions takes an RBFPolicy, got {type(policy).__name__}")
    X = np.asarray(X, dtype=float)
    C = policy.inputs
    d = C.shape[1]
    if X.ndim != 2 or X.shape[1] != d:
        raise ValueError(f"states must be (N, {d}), got {X.shape}")
    beta = policy.posterior[2]                          # (n, U)
    U = beta.shape[1]
    M = np.empty((X.shape[0], U))
    for a in range(U):
        ell2 = np.exp(2.0 * policy.hyp[:d, a])
        sf2 = np.exp(2.0 * policy.hyp[d, a])
        z = (X[:, None, :] - C[None, :, :]) ** 2 / ell2
        M[:, a] = sf2 * np.exp(-0.5 * z.sum(axis=2)) @ beta[:, a]
    # the squashing of the network's output, whose variance is POLICY_JITTER at a deterministic
    # input (as policy(x) computes it: sin of a Gaussian, E[sin z] = exp(-v/2) sin m)
    e = np.broadcast_to(policy.max_u, (U,))
    j = POLICY_JITTER
    if policy.squash == "gSin":
        return e * np.exp(-0.5 * j) * np.sin(M)
    if policy.squash == "gSat":
        return e * (9.0 * np.exp(-0.5 * j) * np.sin(M) + np.exp(-4.5 * j) * np.sin(3.0 * M)) / 8.0
    raise ValueError(f"unknown squashing {policy.squash!r}")


def particle_cost(policy, model, world, H: int, rng: np.random.Generator, *,
                  n_particles: int = N_PARTICLES, noise: bool = True) -> tuple[float, float]:
    """``(mean, SE)`` over ``n_particles`` of the total saturating cost of ``H`` steps of the GP
    ``model``'s own dynamics under ``policy`` from ``world``'s initial distribution (the state
    is the dynamics' whole input with the action appended and every entry a difference, as the
    car's plant; ``noise``: the learned noise ``sn^2`` is added to each step's variance, as
    :class:`drift.mm.propagate.WithNoise` does)."""
    plant = world.plant
    D = len(world.m0)
    if (tuple(plant.dyni) != tuple(range(D)) or tuple(plant.poli) != tuple(range(D))
            or tuple(plant.difi) != tuple(range(D)) or plant.angi):
        raise ValueError("particle_cost takes the car's plant (whole state, differences, no angles)")
    X = rng.multivariate_normal(world.m0, world.S0, size=n_particles)
    sn2 = np.exp(2.0 * np.asarray(model.log_hyp)[-1]) if noise else np.zeros(D)
    W, z = world.cost.W, world.cost.z
    total = np.zeros(n_particles)
    for _ in range(H):
        u = np.clip(policy_actions(policy, X), -1.0, 1.0)
        mu, var = model.predict(np.hstack([X, u]))
        X = X + mu + np.sqrt(var + sn2) * rng.standard_normal(X.shape)
        dz = X - z
        total += 1.0 - np.exp(-0.5 * np.einsum("ni,ij,nj->n", dz, W, dz))
    return float(total.mean()), float(total.std(ddof=1) / np.sqrt(n_particles))


@dataclass(frozen=True)
class ParticleDiagnosis:
    """Each update's model predicting every earlier policy of one learning run, twice:
    ``moment[k - 1, j]`` by moment matching (PILCO's prediction, as
    :class:`drift.studies.car_sim.UpdateDiagnosis`), ``particles[k - 1, j]`` by
    :func:`particle_cost` with its Monte Carlo SE ``particles_se`` (NaN for ``j > k``).
    ``policies_match``: the recomputed run's policies equal the stored run's, bit for bit."""

    seed: int
    moment: np.ndarray
    particles: np.ndarray
    particles_se: np.ndarray
    policies_match: bool

    def to_data(self) -> dict:
        return {"seed": int(self.seed), "moment": self.moment, "particles": self.particles,
                "particles_se": self.particles_se, "policies_match": bool(self.policies_match)}

    @classmethod
    def from_data(cls, d: dict) -> "ParticleDiagnosis":
        f = lambda k: np.asarray(d[k], dtype=float)
        return cls(seed=d["seed"], moment=f("moment"), particles=f("particles"),
                   particles_se=f("particles_se"), policies_match=bool(d["policies_match"]))


def _particle_diagnosis(seed: int, cfg: CarStudyConfig, init: str,
                        n_particles: int = N_PARTICLES) -> ParticleDiagnosis:
    from drift.mm.propagate import value_and_grad

    world, _, run, policies, dynamics_of = car_sim._pilco_of_run(seed, cfg, init)

    def predict(it, policy):
        J = value_and_grad(policy, world.m0, world.S0, world.plant, dynamics_of(it.model),
                           world.cost, cfg.H, grad=False)[0]
        # common random numbers: the same particles' draws for every (model, policy)
        mean, se = particle_cost(policy, it.model, world, cfg.H, np.random.default_rng([seed, 11]),
                                 n_particles=n_particles, noise=cfg.propagate_noise)
        return J, mean, se

    out = car_sim.earlier_policies(run, policies, predict, width=3)
    moment, particles, se = out[..., 0], out[..., 1], out[..., 2]
    return ParticleDiagnosis(seed=seed, moment=moment, particles=particles, particles_se=se,
                             policies_match=car_sim.matches_stored_run(seed, cfg, init, policies))


#: the particle diagnosis of a learning run (:class:`ParticleDiagnosis`), stored
PARTICLE_DIAGNOSIS = Study(
    "car_particle_diagnosis", NUMERICS, ParticleDiagnosis.to_data, ParticleDiagnosis.from_data,
    compute=lambda p: _particle_diagnosis(
        int(p["seed"]), CarStudyConfig(**{**car_sim._LATER_OPTIONS, **p["cfg"]}), p["init"]),
    store="results", depends=DEPENDS, volatile=("policies_match",),
    canaries=({"seed": 0, "init": "ocp",
               "cfg": car_sim._cfg_key(CarStudyConfig(H=10, n_iter=2, opt_iter=2, max_points=40,
                                                      n_basis=5, n_eval=1))},))


def particle_diagnosis(seed: int, cfg: CarStudyConfig, init: str = "ocp") -> ParticleDiagnosis:
    """:class:`ParticleDiagnosis` of the learning run of ``seed``, ``cfg``, ``init`` (stored)."""
    return PARTICLE_DIAGNOSIS.get({"seed": int(seed), "init": init, "cfg": car_sim._cfg_key(cfg)})
