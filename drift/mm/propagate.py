"""Long-term prediction and the expected cumulative cost with its exact gradient
(as propagate.m / propagated.m / value.m of the reference PILCO).

One step of :func:`propagate`, state ``x ~ N(m, s)`` of dimension D0:

1. angles ``x[angi]`` are augmented with ``[sin, cos]`` (gTrig), appended after the state;
2. the policy acts on the augmented entries ``poli`` and gives ``u``; the cross-covariance of the
   augmented state with ``u`` is ``S[:, poli] C_u``;
3. the dynamics model acts on ``[aug[dyni]; u]`` and gives ``delta ~ N(Md, Sd)`` with the
   cross-covariance ``S[:, inputs] V``;
4. ``x_next = delta + x`` on the entries ``difi`` and ``delta`` elsewhere.

No process or measurement noise is added (the reference's last commit removed it). Every step
returns its vector-Jacobian product, so :func:`value_and_grad` is one forward and one backward
sweep (reverse mode): its cost is a small multiple of the forward pass, independent of the number
of policy parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from drift.mm import fused
from drift.mm.checks import MomentMatchingError, blocks, check_finite, check_gaussian, sym
from drift.mm.gpmm import StackedSets, gp_moments_stacked
from drift.mm.loss import SaturatingCost, loss_sat
from drift.mm.squash import gtrig


@dataclass(frozen=True)
class Plant:
    """Index bookkeeping of the state (0-based), as the reference's ``plant`` struct.

    ``D0`` state dimension; ``angi`` angle entries (gTrig-augmented); ``poli`` entries of the
    augmented state the policy sees; ``dyni`` entries the dynamics model sees (the action is
    appended); ``difi`` entries predicted as differences (``x + delta``).
    """

    D0: int
    poli: tuple
    dyni: tuple
    difi: tuple
    angi: tuple = ()

    def __post_init__(self):
        D1 = self.D0 + 2 * len(self.angi)
        for name in ("poli", "dyni"):
            idx = tuple(int(i) for i in getattr(self, name))
            if any(i < 0 or i >= D1 for i in idx):
                raise MomentMatchingError(f"plant.{name} {idx} out of range for the augmented "
                                          f"state of dimension {D1}")
            object.__setattr__(self, name, idx)
        for name in ("difi", "angi"):
            idx = tuple(int(i) for i in getattr(self, name))
            if any(i < 0 or i >= self.D0 for i in idx):
                raise MomentMatchingError(f"plant.{name} {idx} out of range for state dim {self.D0}")
            object.__setattr__(self, name, idx)

    @classmethod
    def simple(cls, D0: int) -> "Plant":
        """No angles; the policy and dynamics see the whole state; all entries are differences."""
        r = tuple(range(D0))
        return cls(D0=D0, poli=r, dyni=r, difi=r)


@dataclass(frozen=True)
class GPDynamics:
    """The dynamics GP as moment matching needs it: one SE-GP per state entry (gp0).

    ``X (n, D)``, ``beta (n, E)``, ``log_l (D, E)``, ``log_sf2 (E,)``, ``iK (E, n, n)``.
    Build it with :meth:`from_data` or from a trained :class:`drift.gp.GPModel` (``from_model``).
    """

    X: np.ndarray
    beta: np.ndarray
    log_l: np.ndarray
    log_sf2: np.ndarray
    iK: np.ndarray
    #: the training set stacked once per output with ``beta_a beta_a^T - iK_a`` (derived from the
    #: fields above, for every evaluation of this model: see :class:`drift.mm.gpmm.StackedSets`)
    stacked: StackedSets = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self.stacked is None:
            E = self.beta.shape[1]
            object.__setattr__(self, "stacked", StackedSets.from_sets(
                [self.X] * E, [self.beta[:, a] for a in range(E)], list(self.iK)))

    @classmethod
    def from_data(cls, X, Y, hyp) -> "GPDynamics":
        """Posterior of zero-mean SE-GPs with log-hyperparameters ``hyp (D+2, E)`` (reference layout)."""
        X = check_finite("dynamics inputs X", X)
        Y = check_finite("dynamics targets Y", Y)
        hyp = check_finite("dynamics hyp", hyp)
        n, D = X.shape
        E = Y.shape[1]
        if Y.shape[0] != n or hyp.shape != (D + 2, E):
            raise MomentMatchingError(f"dynamics shapes inconsistent: X {X.shape}, Y {Y.shape}, "
                                      f"hyp {hyp.shape} (expected {(D + 2, E)})")
        from drift.mm.policy import se_posterior

        _, iK, beta = se_posterior(X, Y, hyp, "dynamics")
        return cls(X=X, beta=beta, log_l=hyp[:D].copy(), log_sf2=2 * hyp[D].copy(), iK=iK)

    @classmethod
    def from_model(cls, model) -> "GPDynamics":
        """From a trained GP with attributes ``X, beta, iK, log_hyp`` (zero prior mean)."""
        if getattr(model, "prior_mean", None) is not None:
            raise MomentMatchingError("a GP with a prior mean needs drift.mm.transfer, not GPDynamics")
        D = model.X.shape[1]
        return cls(X=model.X, beta=model.beta, log_l=model.log_hyp[:D].copy(),
                   log_sf2=2 * model.log_hyp[D].copy(), iK=model.iK)

    @property
    def input_dim(self) -> int:
        return self.X.shape[1]

    def moments(self, m, s):
        """gp0: ``(M, S, V, vjp)``; ``vjp(M_bar, S_bar, V_bar) -> (m_bar, s_bar)``."""
        return gp_moments_stacked(self.stacked, self.log_l, self.log_sf2, m, s)


@dataclass(frozen=True)
class WithNoise:
    """Dynamics whose predicted change also carries ``noise_var (E,)`` on its diagonal: a GP's
    learned noise variance treated as process noise and propagated. The reference PILCO does not
    (its last version removed it; :func:`propagate` adds no noise), so this is an option, off
    unless asked for (the learning study of ``docs/sigma-c.md``). The added variance does not
    depend on the input distribution, so the vector-Jacobian product is the inner one's."""

    inner: object
    noise_var: np.ndarray

    @classmethod
    def from_model(cls, dynamics, model) -> "WithNoise":
        """``dynamics`` with the noise variances ``sn^2`` of the trained ``model`` (its
        ``log_hyp``'s last row)."""
        return cls(dynamics, np.exp(2.0 * np.asarray(model.log_hyp)[-1]))

    @property
    def input_dim(self) -> int:
        return self.inner.input_dim

    def moments(self, m, s):
        M, S, V, vjp = self.inner.moments(m, s)
        return M, S + np.diag(self.noise_var), V, vjp


@lru_cache(maxsize=256)
def _index(idx: tuple):
    """``(idx, np.ix_(idx, idx))`` as arrays, for indexing a state's mean and covariance."""
    arr = np.array(idx, dtype=np.intp)
    arr.flags.writeable = False
    return arr, np.ix_(arr, arr)


def propagate(m, s, plant: Plant, dynamics, policy, *, deferred: bool = False):
    """One step ``N(m, s) -> N(M, S)`` (propagated.m). Returns ``(M, S, vjp)`` with
    ``vjp(M_bar, S_bar) -> (m_bar, s_bar, p_bar)`` (``p_bar`` wrt ``policy.params``).
    ``deferred``: a policy with ``moments_deferred`` returns its cotangent before the map to its
    parameters (``policy.params_bar``), for a roll-out that sums the steps' cotangents first."""
    m, s = check_gaussian(m, s, "state", psd=False)
    D0 = plant.D0
    if len(m) != D0:
        raise MomentMatchingError(f"state has dimension {len(m)}, plant expects {D0}")
    # 1. angles -> [sin, cos]
    if plant.angi:
        Mt, Vt, Ct, vjp_t = gtrig(m, s, plant.angi, 1.0)
        sCt = s @ Ct
        ma = np.concatenate([m, Mt])
        sa = sym(blocks(s, sCt, Vt))
    else:
        ma, sa = m, s
    D1 = len(ma)
    # 2. policy
    poli, ix_poli = _index(plant.poli)
    moments = policy.moments_deferred if deferred else policy.moments
    Mu, Su, Cu, vjp_u = moments(ma[poli], sa[ix_poli])
    U = len(Mu)
    qu = sa[:, poli] @ Cu
    m2 = np.concatenate([ma, Mu])
    s2 = sym(blocks(sa, qu, Su))
    # 3. dynamics on [aug(dyni); u]
    ii, ix_ii = _index(plant.dyni + tuple(range(D1, D1 + U)))
    Md, Sd, Vd, vjp_d = dynamics.moments(m2[ii], s2[ix_ii])
    if len(Md) != D0:
        raise MomentMatchingError(f"dynamics model predicts {len(Md)} outputs, state has {D0}")
    cd = s2[:, ii] @ Vd                               # Cov[x2, delta]  (D2, D0)
    # 4. next state
    difi, ix_difi = _index(plant.difi)
    M = Md.copy()
    M[difi] += m2[difi]
    S = Sd.copy()
    S[ix_difi] += s2[ix_difi]
    S[difi, :] += cd[difi, :]
    S[:, difi] += cd[difi, :].T
    S = sym(S)

    def vjp(M_bar, S_bar):
        M_bar = np.asarray(M_bar, dtype=float)
        S_bar = np.asarray(S_bar, dtype=float)
        D2 = len(m2)
        m2_bar = np.zeros(D2)
        s2_bar = np.zeros((D2, D2))
        # 4.
        m2_bar[difi] += M_bar[difi]
        s2_bar[ix_difi] += S_bar[ix_difi]
        cd_bar = np.zeros_like(cd)
        cd_bar[difi, :] = S_bar[difi, :] + S_bar[:, difi].T
        # 3.
        s2_bar[:, ii] += cd_bar @ Vd.T
        Vd_bar = s2[:, ii].T @ cd_bar
        mi_bar, si_bar = vjp_d(M_bar, S_bar, Vd_bar)
        m2_bar[ii] += mi_bar
        s2_bar[ix_ii] += si_bar
        # 2.
        ma_bar = m2_bar[:D1].copy()
        Mu_bar = m2_bar[D1:]
        qu_bar = s2_bar[:D1, D1:] + s2_bar[D1:, :D1].T
        sa_bar = s2_bar[:D1, :D1].copy()
        Su_bar = s2_bar[D1:, D1:]
        sa_bar[:, poli] += qu_bar @ Cu.T
        Cu_bar = sa[:, poli].T @ qu_bar
        mp_bar, sp_bar, p_bar = vjp_u(Mu_bar, Su_bar, Cu_bar)
        ma_bar[poli] += mp_bar
        sa_bar[ix_poli] += sp_bar
        # 1.
        if plant.angi:
            m_bar = ma_bar[:D0].copy()
            s_bar = sa_bar[:D0, :D0].copy()
            X_bar = sa_bar[:D0, D0:] + sa_bar[D0:, :D0].T
            s_bar += X_bar @ Ct.T
            mt_bar, st_bar = vjp_t(ma_bar[D0:], sa_bar[D0:, D0:], s @ X_bar)
            m_bar += mt_bar
            s_bar += st_bar
        else:
            m_bar, s_bar = ma_bar, sa_bar
        return m_bar, sym(s_bar), p_bar

    return M, S, vjp


@dataclass(frozen=True)
class Rollout:
    """Predicted state distributions and costs of a policy (t = 0..H; cost t = 1..H)."""

    M: np.ndarray          # (H+1, D0)
    S: np.ndarray          # (H+1, D0, D0)
    cost: np.ndarray       # (H,) gamma^t E[cost(x_t)], t = 1..H
    cost_var: np.ndarray   # (H,) Var[cost(x_t)]

    @property
    def J(self) -> float:
        return float(np.sum(self.cost))


def value_and_grad(policy, m0, S0, plant: Plant, dynamics, cost: SaturatingCost, H: int,
                   gamma: float = 1.0, *, grad: bool = True, compiled: bool = True,
                   expl: float = 0.0):
    """Expected cumulative cost ``J = sum_{t=1..H} gamma^t E[cost(x_t)]`` and ``dJ/dp`` (value.m).

    The cost of the initial state is not counted (as value.m). Returns ``(J, dJdp, rollout)``;
    ``dJdp`` is None when ``grad=False``. Where :func:`drift.mm.fused.plan` covers the problem
    (an RBF policy, a dynamics GP, the saturating cost) the loops run compiled, with the same
    bits; ``compiled=False`` forces the step-by-step Python path below (for tests).

    ``expl``: the reference PILCO's exploration parameter ``b`` (``cost.expl`` of its loss
    functions, e.g. ``loss_cp.m``): ``J`` and ``dJ/dp`` are then those of
    ``sum_t gamma^t (E[cost(x_t)] + b std[cost(x_t)])`` (``b > 0`` avoids predicted
    uncertainty, ``b < 0`` seeks it; a step whose cost variance is below 1e-12, which the
    reference sets to 0, adds nothing). ``rollout.J`` stays the expected cost. With ``expl = 0``
    (the default) nothing is added and the bits are those without it.
    """
    if H < 1:
        raise MomentMatchingError(f"horizon H must be >= 1, got {H}")
    expl = float(expl)
    if not np.isfinite(expl):
        raise MomentMatchingError(f"the exploration parameter expl must be finite, got {expl}")
    m, s = check_gaussian(m0, S0, "initial state")
    plan = fused.plan(policy, plant, dynamics, cost) if compiled else None
    if plan is not None:
        # the same steps in one compiled call (drift.mm.fused: the same bits, no Python per step)
        Ms, Ss, costs, cvars, raw, risk = fused.value_and_grad(plan, m, s, H, gamma, grad, expl)
        roll = Rollout(M=Ms, S=Ss, cost=costs, cost_var=cvars)
        J = roll.J if expl == 0.0 else roll.J + float(np.sum(risk))
        return J, (policy.params_bar(raw) if grad else None), roll
    Ms, Ss, costs, cvars, vjps, dL = [m], [s], [], [], [], []
    risk = []
    # the policy's cotangents are summed over the steps before the map to its parameters
    deferred = hasattr(policy, "moments_deferred")
    for t in range(1, H + 1):
        m, s, vjp = propagate(m, s, plant, dynamics, policy, deferred=deferred)
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(s))):
            raise MomentMatchingError(f"the predicted state became non-finite at step {t}")
        out = loss_sat(cost, m, s, derivatives=False)
        w = gamma**t
        costs.append(w * out["L"])
        cvars.append(out["S"])
        if expl != 0.0 and out["S"] > 0.0:
            # d std = dS / (2 std) (loss_cp.m's exploration term)
            sd = np.sqrt(out["S"])
            risk.append(w * expl * sd)
            f = expl / (2.0 * sd)
            dL.append((w * (out["dLdm"] + f * out["dSdm"]), w * (out["dLds"] + f * out["dSds"])))
        else:
            dL.append((w * out["dLdm"], w * out["dLds"]))
        vjps.append(vjp)
        Ms.append(m)
        Ss.append(s)
    roll = Rollout(M=np.array(Ms), S=np.array(Ss), cost=np.array(costs), cost_var=np.array(cvars))
    J = roll.J if expl == 0.0 else roll.J + float(np.sum(risk))
    if not grad:
        return J, None, roll
    p_bar = 0.0
    m_bar, s_bar = np.zeros_like(m), np.zeros_like(s)
    for t in range(H, 0, -1):
        m_bar = m_bar + dL[t - 1][0]
        s_bar = s_bar + dL[t - 1][1]
        m_bar, s_bar, pb = vjps[t - 1](m_bar, s_bar)
        p_bar = p_bar + pb
    return J, policy.params_bar(p_bar) if deferred else p_bar, roll
