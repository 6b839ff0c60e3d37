"""Algorithm 1 of the paper: multi-direction transfer between a simulator Σc and the real world Σrw.

    4: PILCO in Σc from the initial policy (several instances in parallel, keep the best, §IV;
       ``sim_start``: the first from the given start policy and the others from random policies,
       or all from the start policy with their own seeds)
    5: loop
    6:   PILCO in Σrw from π_c, forward transfer: the Σrw GP's prior mean is the Σc GP   [7]
    7:   PILCO in Σc with predictions mixed with Σrw's (eqs 1-5) -> π_c_new
         (several instances in parallel: one from π_c, the others from random policies; the best
         under the mixed model wins, since the mixed model is what knows about Σrw)
    8:   stop when ||π_c_new - π_c|| < eps, else π_c = π_c_new

Lines 2-3 (optimal control and the RBF fit) are the car's; for the 1-D domain the initial
policies are random, as in the paper. Every stage is kept (data, models, policies) so that the
figures can show them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drift import records

from drift.parallel import map_runs
from drift.pilco import PilcoConfig, PilcoRun, moment_dynamics, pilco, with_learned_noise
from drift.mm.propagate import value_and_grad


@dataclass(frozen=True)
class Alg1Config:
    """Sizes and knobs of Algorithm 1. ``mixing`` goes to :class:`drift.mm.transfer.MixedDynamics`
    (``Q, B, x0, knownness``). ``sim_start`` (line 4, when a start policy is given): ``"first"``
    — instance 0 starts from it, the others from random policies; ``"all"`` — every instance
    starts from it, each with its own seed (its own Σc draws, exploration episode and optimizer
    path)."""

    sim: PilcoConfig = PilcoConfig()
    real: PilcoConfig = PilcoConfig(n_iter=3)
    replan: PilcoConfig = PilcoConfig(n_iter=2)
    n_sim_instances: int = 4
    n_replan_instances: int = 4
    eps: float = 0.05
    max_outer: int = 3
    mixing: dict = field(default_factory=dict)
    sim_start: str = "first"

    def __post_init__(self):
        if self.sim_start not in ("first", "all"):
            raise ValueError(f"sim_start must be 'first' or 'all', got {self.sim_start!r}")
        if self.n_sim_instances < 1 or self.n_replan_instances < 1:
            raise ValueError(f"need at least one instance per line, got n_sim_instances="
                             f"{self.n_sim_instances}, n_replan_instances={self.n_replan_instances}")


@dataclass(frozen=True)
class Stage:
    """One line of Algorithm 1 as run: which world, the PILCO run kept, and the candidates."""

    line: int
    world: str
    run: PilcoRun
    candidates: tuple = ()
    scores: tuple = ()
    rw_model: object = None

    def to_data(self) -> dict:
        """The stage as a data tree (:mod:`drift.records`); :meth:`from_data` is the inverse."""
        return {"line": int(self.line), "world": self.world,
                "run": records.pilco_run_data(self.run),
                "candidates": [records.pilco_run_data(c) for c in self.candidates],
                "scores": [float(v) for v in self.scores],
                "rw_model": records.gp_data(self.rw_model)}

    @classmethod
    def from_data(cls, d: dict) -> "Stage":
        return cls(line=d["line"], world=d["world"], run=records.pilco_run_from(d["run"]),
                   candidates=tuple(records.pilco_run_from(c) for c in d["candidates"]),
                   scores=tuple(d["scores"]), rw_model=records.gp_from(d["rw_model"]))


@dataclass(frozen=True)
class Alg1Result:
    stages: tuple
    converged: bool
    policy_steps: tuple       # ||π_new - π|| after each re-planning

    def stage(self, line: int, k: int = 0) -> Stage:
        return [s for s in self.stages if s.line == line][k]

    def to_data(self) -> dict:
        """The run as a data tree (every stage, :meth:`Stage.to_data`); :meth:`from_data` is
        the inverse."""
        return {"stages": [s.to_data() for s in self.stages], "converged": bool(self.converged),
                "policy_steps": [float(v) for v in self.policy_steps]}

    @classmethod
    def from_data(cls, d: dict) -> "Alg1Result":
        return cls(stages=tuple(Stage.from_data(s) for s in d["stages"]),
                   converged=d["converged"], policy_steps=tuple(d["policy_steps"]))


# ----- instance functions (module level so that they can run in worker processes) ------------

def _sim_instance(job):
    world, cfg, seed, start_policy, episodes, rw_model, mixing, init_policy_fn = job
    rng = np.random.default_rng(seed)
    policy = init_policy_fn(rng) if start_policy is None else start_policy
    episodes = list(episodes)
    if not episodes:
        # initial exploration: one episode of random actions
        episodes.append(world.rollout(lambda x: world.random_action(rng), cfg.H, rng))
    make = None
    if rw_model is not None:
        make = lambda model: moment_dynamics(model, rw_model=rw_model, **mixing)
    return pilco(world, policy, rng, cfg, episodes=episodes, make_dynamics=make)


def _score_sim(world, run: PilcoRun, rng, n_eval: int = 5) -> float:
    """Mean total cost of a policy over ``n_eval`` fresh Σc episodes (Σc is cheap)."""
    H = len(run.episodes[-1].u)
    return float(np.mean([world.rollout(run.policy, H, rng).total_cost for _ in range(n_eval)]))


def _score_mixed(world, run: PilcoRun, rw_model, mixing, H: int, noise: bool = False) -> float:
    """Predicted expected cost of the run's policy under its final mixed model (with the Σc
    model's learned noise when the re-planning propagated it, ``noise``)."""
    dyn = moment_dynamics(run.model, rw_model=rw_model, **mixing)
    if noise:
        dyn = with_learned_noise(dyn, run.model)
    J, _, _ = value_and_grad(run.policy, world.m0, world.S0, world.plant, dyn, world.cost, H,
                             grad=False)
    return float(J)


def instance_seeds(seed: int):
    """The stream of integer seeds one run of Algorithm 1 draws from, in order (its instances and
    its Σrw visits): the same for every caller with the same ``seed``."""
    ss = np.random.SeedSequence(seed)
    return iter(int(s.generate_state(1)[0]) for s in ss.spawn(1000))


def line4(sim_world, init_policy_fn: Callable, cfg: Alg1Config, seeds, *, jobs: int | None = None,
          sim_start_policy=None) -> Stage:
    """Line 4: ``cfg.n_sim_instances`` PILCO runs in Σc in parallel (starts: ``cfg.sim_start``),
    each scored by its policy's mean cost over fresh Σc episodes; the stage keeps the best.
    ``seeds``: the run's :func:`instance_seeds` stream (consumed: one seed per instance, one for
    the scoring)."""
    starts = [sim_start_policy if (k == 0 or cfg.sim_start == "all") else None
              for k in range(cfg.n_sim_instances)]
    jobs4 = [(sim_world, cfg.sim, next(seeds), start, (), None, cfg.mixing, init_policy_fn)
             for start in starts]
    runs = map_runs(_sim_instance, jobs4, jobs=jobs)
    rng = np.random.default_rng(next(seeds))
    scores = [_score_sim(sim_world, r, rng) for r in runs]
    best = int(np.argmin(scores))
    return Stage(line=4, world="sim", run=runs[best], candidates=tuple(runs), scores=tuple(scores))


def algorithm1(sim_world, real_world, init_policy_fn: Callable, cfg: Alg1Config, seed: int,
               *, jobs: int | None = None, sim_start_policy=None) -> Alg1Result:
    """Run Algorithm 1 (lines 4-11). ``init_policy_fn(rng)`` draws a random initial policy;
    ``sim_start_policy`` (the RBF fit of the optimal-control solution, lines 2-3) seeds the
    Σc instances of line 4 as ``cfg.sim_start`` says, when given."""
    seeds = instance_seeds(seed)
    stages = [line4(sim_world, init_policy_fn, cfg, seeds, jobs=jobs,
                    sim_start_policy=sim_start_policy)]
    pi_c, sim_run = stages[0].run.policy, stages[0].run
    real_episodes: list = []
    steps = []
    converged = False
    for _ in range(cfg.max_outer):
        # line 6: PILCO in Σrw from π_c with the Σc GP as the prior mean (forward transfer)
        rng = np.random.default_rng(next(seeds))
        first = real_world.rollout(pi_c, cfg.real.H, rng)     # apply π_c, then improve it
        rw_run = pilco(real_world, pi_c, rng, cfg.real, episodes=real_episodes + [first],
                       prior_mean=sim_run.model)
        real_episodes = list(rw_run.episodes)
        stages.append(Stage(line=6, world="real", run=rw_run))
        rw_model = rw_run.model
        # line 7: re-plan in Σc with mixed predictions; one instance from π_c, others random
        jobs7 = [(sim_world, cfg.replan, next(seeds), pi_c if k == 0 else None,
                  sim_run.episodes, rw_model, cfg.mixing, init_policy_fn)
                 for k in range(cfg.n_replan_instances)]
        runs = map_runs(_sim_instance, jobs7, jobs=jobs)
        scores = [_score_mixed(sim_world, r, rw_model, cfg.mixing, cfg.replan.H,
                               cfg.replan.propagate_noise) for r in runs]
        best = int(np.argmin(scores))
        stages.append(Stage(line=7, world="sim", run=runs[best], candidates=tuple(runs),
                            scores=tuple(scores), rw_model=rw_model))
        new = runs[best].policy
        step = float(np.linalg.norm(new.params - pi_c.params))
        steps.append(step)
        sim_run = runs[best]
        # line 8
        if step < cfg.eps:
            converged = True
            break
        pi_c = new
    return Alg1Result(stages=tuple(stages), converged=converged, policy_steps=tuple(steps))
