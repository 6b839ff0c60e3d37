"""Forward and reverse transfer between worlds, under Gaussian inputs, with exact gradients.

**Forward transfer** (Cutler & How, ICRA 2015; paper ref [7]). The real-world GP uses the simulator
GP's posterior mean as its prior mean: ``f_rw(x) = mu_sim(x) + r(x)`` with
``mu_sim(x) = sum_i beta_sim,i k_sim(x, X_sim,i)`` and the residual GP
``r(x) = sum_j beta_rw,j k_rw(x, X_rw,j)``, ``beta_rw = (K_rw + sn^2 I)^-1 (y_rw - mu_sim(X_rw))``.
Its posterior variance is the residual GP's, ``var_rw(x) = sf_rw^2 - k_rw(x)^T iK_rw k_rw(x)``
(the prior mean is a fixed function). For ``x ~ N(m, s)``, output ``a``:

* ``M_a = E[mu_sim,a] + E[r_a]`` (each the gp0 mean);
* ``S_ab = Cov[mu_sim,a + r_a, mu_sim,b + r_b] + delta_ab E[var_rw,a]``; the covariance has four
  blocks ``Cov[mu_sim,a, mu_sim,b]``, ``Cov[mu_sim,a, r_b]``, ``Cov[r_a, mu_sim,b]``,
  ``Cov[r_a, r_b]``, each of the gp0 form ``beta^T Q beta - M M`` with the cross matrix
  ``Q_ij = E[k_a(x, X_i) k_b(x, X'_j)]`` between two training sets and two sets of length scales:
  ``Q_ij = |R|^(-1/2) k_a(X_i, m) k_b(X'_j, m) exp(z^T R^-1 s z / 2)``,
  ``R = s (Lambda_a^-1 + Lambda_b^-1) + I``, ``z = Lambda_a^-1 (X_i - m) + Lambda_b^-1 (X'_j - m)``;
* ``V_a = inv(s) Cov[x, f_a]`` = sum of the two gp0 ``V``.

This is computed exactly by :func:`drift.mm.gpmm.gp_moments_stacked` on 2E outputs (E simulator
expansions on ``X_sim``, E residual expansions on ``X_rw``, only the latter with the latent-variance
term), followed by the linear map ``f = [I I] out``.

**Reverse transfer** (paper eqs 1-5). For each predicted state-action distribution, a scalar
``p_rw = f(||Sigma*_rw||_F / ||sigma_n^2||)`` with the generalised logistic
``f(x) = (1 + Q exp(B (x - x0)))^(-1/Q)`` (eq 4; Table I: Q = 1.5, B = 400, x0 = 0.02) mixes the
simulator and real-world predictions: eqs 1-3 (mean, covariance of the two-component mixture,
input-output covariance). ``Sigma*_rw`` is the real-world GP's *latent* uncertainty (observation
noise excluded), in one of three readings (``knownness``):

* ``"expected_latent"`` (default): ``diag(E_x[var_rw,a(x)])`` under the input distribution;
* ``"predictive"``: the full predictive covariance ``S_rw`` under the input distribution (it also
  contains the spread of the GP mean caused by the input uncertainty);
* ``"mean_input"``: ``diag(var_rw,a(m))`` at the input mean.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from drift.mm.checks import MomentMatchingError, check_gaussian, sym
from drift.mm.gpmm import StackedSets, gp_moments, gp_moments_stacked

TABLE_I = {"Q": 1.5, "B": 400.0, "x0": 0.02}


def generalized_logistic(x, Q=TABLE_I["Q"], B=TABLE_I["B"], x0=TABLE_I["x0"]):
    """Eq 4, ``f(x) = (1 + Q exp(B (x - x0)))^(-1/Q)``, and ``df/dx``; overflow-safe."""
    x = np.asarray(x, dtype=float)
    z = B * (x - x0) + np.log(Q)
    log_f = -np.logaddexp(0.0, z) / Q
    f = np.exp(log_f)
    sig = 0.5 * (1.0 + np.tanh(0.5 * z))             # logistic(z), stable
    return f, -B * sig * f / Q


@dataclass(frozen=True)
class TransferDynamics:
    """Real-world dynamics GP with the simulator GP's posterior mean as prior mean (forward transfer).

    ``sim`` and ``rw`` are component dicts with keys ``X, beta, log_l, log_sf2`` (and ``iK`` for
    ``rw``); both predict the same E outputs. Build from trained models with :meth:`from_models`.
    """

    X_sim: np.ndarray      # (n_sim, D)
    beta_sim: np.ndarray   # (n_sim, E)
    X_rw: np.ndarray       # (n_rw, D)
    beta_rw: np.ndarray    # (n_rw, E) residual weights
    log_l: np.ndarray      # (D, 2E): simulator outputs, then residual outputs
    log_sf2: np.ndarray    # (2E,)
    iK_rw: np.ndarray      # (E, n_rw, n_rw)
    noise_var: np.ndarray  # (E,) learned noise variances of the real-world GP

    @classmethod
    def from_components(cls, sim: dict, rw: dict, noise_var) -> "TransferDynamics":
        n1, D = sim["X"].shape
        E = sim["beta"].shape[1]
        if rw["beta"].shape[1] != E or rw["X"].shape[1] != D:
            raise MomentMatchingError("simulator and real-world GPs must share inputs and outputs")
        return cls(X_sim=sim["X"], beta_sim=sim["beta"], X_rw=rw["X"], beta_rw=rw["beta"],
                   log_l=np.hstack([sim["log_l"], rw["log_l"]]),
                   log_sf2=np.concatenate([sim["log_sf2"], rw["log_sf2"]]), iK_rw=rw["iK"],
                   noise_var=np.asarray(noise_var, dtype=float))

    @classmethod
    def from_models(cls, rw_model) -> "TransferDynamics":
        """From a trained real-world GP (``drift.gp.GPModel``) whose ``prior_mean`` is the
        simulator GP (a zero-mean ``GPModel``)."""
        sim_model = rw_model.prior_mean
        if sim_model is None or getattr(sim_model, "prior_mean", None) is not None:
            raise MomentMatchingError("forward transfer needs a real-world GP whose prior mean is a "
                                      "zero-mean simulator GP")
        comp = lambda g, with_iK: dict(X=g.X, beta=g.beta, log_l=g.log_hyp[:-2],
                                       log_sf2=2 * g.log_hyp[-2], **({"iK": g.iK} if with_iK else {}))
        return cls.from_components(comp(sim_model, False), comp(rw_model, True),
                                   np.exp(2 * rw_model.log_hyp[-1]))

    @property
    def E(self) -> int:
        return self.beta_sim.shape[1]

    @cached_property
    def stacked(self) -> StackedSets:
        """The 2E outputs' training sets (E simulator expansions on ``X_sim``, E residual
        expansions on ``X_rw`` with the latent term), stacked once for every evaluation."""
        E = self.E
        return StackedSets.from_sets(
            [self.X_sim] * E + [self.X_rw] * E,
            [self.beta_sim[:, a] for a in range(E)] + [self.beta_rw[:, a] for a in range(E)],
            [None] * E + [self.iK_rw[a] for a in range(E)])

    @property
    def input_dim(self) -> int:
        return self.X_sim.shape[1]

    def moments(self, m, s):
        """``(M, S, V, vjp)`` of ``f_rw`` at ``x ~ N(m, s)``; ``vjp -> (m_bar, s_bar)``."""
        E = self.E
        Mo, So, Vo, vjp_o = gp_moments_stacked(self.stacked, self.log_l, self.log_sf2, m, s)
        A = np.hstack([np.eye(E), np.eye(E)])            # f_a = mu_sim,a + r_a
        M = A @ Mo
        S = sym(A @ So @ A.T)
        V = Vo @ A.T

        def vjp(M_bar, S_bar, V_bar):
            return vjp_o(A.T @ M_bar, A.T @ np.asarray(S_bar, float) @ A, np.asarray(V_bar, float) @ A)

        return M, S, V, vjp

    def latent_variance(self, m, s):
        """``E_x[var_rw,a(x)]`` (E,) and its vjp ``(lv_bar) -> (m_bar, s_bar)``."""
        E = self.E
        X = self.X_rw
        zb = np.zeros((X.shape[0], E))
        _, S, _, vjp_o = gp_moments(X, zb, self.log_l[:, E:], self.log_sf2[E:], m, s, self.iK_rw)
        lv = np.diag(S).copy()                         # beta = 0: S_aa = sf2 - tr(iK Q_aa)

        def vjp(lv_bar):
            g = vjp_o(None, np.diag(lv_bar), None)
            return g.m, g.s

        return lv, vjp

    def latent_variance_at_mean(self, m):
        """``var_rw,a(m)`` (E,) at a deterministic input, and its vjp ``(lv_bar) -> m_bar``."""
        E = self.E
        X = self.X_rw
        ell2 = np.exp(2 * self.log_l[:, E:])
        sf2 = np.exp(self.log_sf2[E:])
        lv = np.empty(E)
        dk = []
        for a in range(E):
            d = X - m
            k = sf2[a] * np.exp(-0.5 * np.sum(d**2 / ell2[:, a], axis=1))
            iKk = self.iK_rw[a] @ k
            lv[a] = sf2[a] - k @ iKk
            # d var / dm = -2 (iK k)^T dk/dm,  dk_i/dm = k_i (X_i - m) / l^2
            dk.append(-2.0 * ((iKk * k) @ (d / ell2[:, a])))

        def vjp(lv_bar):
            return sum(lv_bar[a] * dk[a] for a in range(E))

        return lv, vjp


@dataclass(frozen=True)
class MixedDynamics:
    """Reverse transfer: simulator and real-world predictions mixed by ``p_rw`` (eqs 1-5).

    ``sim`` is the simulator's dynamics (``GPDynamics``), ``rw`` the real-world one
    (``TransferDynamics``). ``knownness`` picks the reading of ``Sigma*_rw`` (module docstring).
    """

    sim: object
    rw: TransferDynamics
    Q: float = TABLE_I["Q"]
    B: float = TABLE_I["B"]
    x0: float = TABLE_I["x0"]
    knownness: str = "expected_latent"

    def __post_init__(self):
        if self.knownness not in ("expected_latent", "predictive", "mean_input"):
            raise MomentMatchingError(f"unknown knownness reading {self.knownness!r}")

    @property
    def input_dim(self) -> int:
        return self.rw.input_dim

    def ratio(self, m, s):
        """The covariance ratio of eq 5 and its vjp ``(ratio_bar) -> (m_bar, s_bar)``."""
        nn = np.linalg.norm(self.rw.noise_var)
        if self.knownness == "expected_latent":
            lv, vjp_lv = self.rw.latent_variance(m, s)
            fro = np.linalg.norm(lv)
            vjp = lambda rb: vjp_lv(rb * lv / (fro * nn))
        elif self.knownness == "mean_input":
            lv, vjp_lv = self.rw.latent_variance_at_mean(m)
            fro = np.linalg.norm(lv)
            vjp = lambda rb: (vjp_lv(rb * lv / (fro * nn)), np.zeros_like(s))
        else:
            _, Sr, _, vjp_r = self.rw.moments(m, s)
            fro = np.linalg.norm(Sr)
            vjp = lambda rb: vjp_r(np.zeros(len(Sr)), rb * Sr / (fro * nn), np.zeros((len(m), len(Sr))))
        return fro / nn, vjp

    def p_rw(self, m, s) -> float:
        """Mixing probability at the input ``N(m, s)`` (eqs 4-5)."""
        r, _ = self.ratio(m, s)
        return float(generalized_logistic(r, self.Q, self.B, self.x0)[0])

    def moments(self, m, s):
        """Mixed ``(M, S, V, vjp)`` (eqs 1-3); ``vjp -> (m_bar, s_bar)``."""
        m, s = check_gaussian(m, s, "dynamics input", psd=False)
        Ms, Ss, Vs, vjp_s = self.sim.moments(m, s)
        Mr, Sr, Vr, vjp_r = self.rw.moments(m, s)
        r, vjp_ratio = self.ratio(m, s)
        p, dp = generalized_logistic(r, self.Q, self.B, self.x0)
        p, dp = float(p), float(dp)
        # convex combinations, so that p = 0 and p = 1 give each world's prediction exactly
        M = (1.0 - p) * Ms + p * Mr                                # eq 1
        ds_, dr_ = Ms - M, Mr - M
        bs = np.outer(ds_, ds_) + Ss                              # eq 2
        br = np.outer(dr_, dr_) + Sr
        S = sym((1.0 - p) * bs + p * br)
        V = (1.0 - p) * Vs + p * Vr                                # eq 3

        def vjp(M_bar, S_bar, V_bar):
            M_bar = np.asarray(M_bar, float)
            S_bar = sym(np.asarray(S_bar, float))
            V_bar = np.asarray(V_bar, float)
            # S = (1-p) bs + p br
            bs_bar, br_bar = (1 - p) * S_bar, p * S_bar
            p_bar = np.sum(S_bar * (br - bs)) + np.sum(V_bar * (Vr - Vs)) + M_bar @ (Mr - Ms)
            Ss_bar, Sr_bar = bs_bar, br_bar
            ds_bar = 2 * bs_bar @ ds_
            dr_bar = 2 * br_bar @ dr_
            # ds_ = Ms - M, dr_ = Mr - M
            M_tot = M_bar - ds_bar - dr_bar
            Ms_bar = ds_bar + (1 - p) * M_tot
            Mr_bar = dr_bar + p * M_tot
            # M depends on p too: dM/dp = Mr - Ms (already in p_bar via M_bar; add the part
            # coming through ds_, dr_)
            p_bar += (-ds_bar - dr_bar) @ (Mr - Ms)
            Vs_bar, Vr_bar = (1 - p) * V_bar, p * V_bar
            ms_, ss_ = vjp_s(Ms_bar, Ss_bar, Vs_bar)
            mr_, sr_ = vjp_r(Mr_bar, Sr_bar, Vr_bar)
            mq, sq = vjp_ratio(p_bar * dp)
            return ms_ + mr_ + mq, sym(ss_ + sr_ + sq)

        return M, S, V, vjp
