"""Every reference case of ../shared/reference/pilco-matlab (MATLAB PILCO run in Octave) and the
bench problems, matched: values to rtol 1e-9, derivatives to rtol 1e-7 (norm-wise, see
``mm_helpers.assert_close``); J of the bench problems to atol 1e-9 and dJ/dp to rtol 1e-8.

Deliberate differences, each shown by a test below:
* derivatives with respect to a covariance are compared by their symmetric part (the only part a
  symmetric perturbation sees): the reference stores some of them one-sided;
* congp forces the policy's log sf, log sn to log 1, log 0.01, so the stored ``p_vector`` differs
  from ours exactly in those two entries per action, where the stored hyp had other values.
"""

from __future__ import annotations

import numpy as np
import pytest

from mm_helpers import arrays, assert_close, col, jacobian, propagate_setup, sym_last2
from drift.mm.gpmm import gp_moments
from drift.mm.loss import SaturatingCost, loss_sat
from drift.mm.policy import RBFPolicy, gp2_moments
from drift.mm.propagate import GPDynamics, propagate, value_and_grad
from drift.mm.squash import gsat, gsin, gtrig

VAL, DER = 1e-9, 1e-7


def _cases(load_reference, name):
    return load_reference(name)["cases"]


def _check_jac(J, O, names, s_inputs=("s", "v")):
    for (out, inp), val in J.items():
        key = names[(out, inp)]
        ref = O[key].reshape(val.shape)
        if inp in s_inputs:
            val, ref = sym_last2(val), sym_last2(ref)
        assert_close(val, ref, DER, key)


def test_gp0(load_reference):
    for case in _cases(load_reference, "gp0"):
        I, O = arrays(case["inputs"]), arrays(case["outputs"])
        X, Y, hyp, m = I["X"], I["Y"], I["hyp"], I["m"]
        D, E = X.shape[1], Y.shape[1]
        s = I["s"].reshape(D, D)
        dyn = GPDynamics.from_data(X, Y, hyp)
        M, S, V, vjp = gp_moments(dyn.X, dyn.beta, dyn.log_l, dyn.log_sf2, m, s, dyn.iK)
        assert_close(M, O["M"], VAL, "M")
        assert_close(S, O["S"], VAL, "S")
        assert_close(V, O["V"], VAL, "V")
        J = jacobian(vjp, {"M": (E,), "S": (E, E), "V": (D, E)}, lambda g: {"m": g.m, "s": g.s})
        _check_jac(J, O, {(o, i): f"d{o}d{i}" for o in "MSV" for i in "ms"})


def test_gp2_all_derivatives(load_reference):
    for case in _cases(load_reference, "gp2"):
        I, O = arrays(case["inputs"]), arrays(case["outputs"])
        X, Y, hyp, m = I["X"], col(I["Y"]), col(I["hyp"]), I["m"]
        D, E = X.shape[1], Y.shape[1]
        M, S, V, vjp = gp2_moments(X, Y, hyp, m, I["s"].reshape(D, D))
        assert_close(M, O["M"], VAL, "M")
        assert_close(S, O["S"], VAL, "S")
        assert_close(V, O["V"], VAL, "V")
        J = jacobian(vjp, {"M": (E,), "S": (E, E), "V": (D, E)}, lambda g: g)
        keys = {"m": "m", "s": "s", "X": "X_inputs", "Y": "Y_targets", "hyp": "hyp"}
        _check_jac(J, O, {(o, i): f"d{o}d{k}" for o in "MSV" for i, k in keys.items()})


@pytest.mark.parametrize("name,fn", [("gSin", gsin), ("gSat", gsat), ("gTrig", gtrig)])
def test_squashing(load_reference, name, fn):
    for case in _cases(load_reference, name):
        I, O = arrays(case["inputs"]), arrays(case["outputs"])
        if "S" in O:                                   # gSat names its covariance S
            O = {("V" + k[1:] if k.startswith("S") else
                  k.replace("dS", "dV")): v for k, v in O.items()}
        m, v = I["m"], I["v"]
        M, V, C, vjp = fn(m, v, I["i_0based"].astype(int).ravel(), I["e"].ravel())
        assert_close(M, O["M"], VAL, "M")
        assert_close(V, O["V"], VAL, "V")
        assert_close(C, O["C"], VAL, "C")
        K, d = len(M), len(m)
        J = jacobian(lambda **kw: vjp(**kw), {"M": (K,), "V": (K, K), "C": (d, K)},
                     lambda g: {"m": g[0], "v": g[1]})
        _check_jac(J, O, {(o, i): f"d{o}d{i}" for o in "MVC" for i in "mv"})


def test_gsin_reference_derivative_is_one_sided(load_reference):
    """The deliberate deviation: the reference's dV/dv of gSin is not symmetric in (a, b), ours is;
    both give the same change for every symmetric perturbation."""
    case = _cases(load_reference, "gSin")[0]
    I, O = arrays(case["inputs"]), arrays(case["outputs"])
    K = len(I["e"].ravel())
    ref = O["dVdv"].reshape(K, K, *I["v"].shape)
    assert np.max(np.abs(ref - np.swapaxes(ref, -1, -2))) > 1e-3
    _, _, _, vjp = gsin(I["m"], I["v"], I["i_0based"].astype(int).ravel(), I["e"].ravel())
    bar = np.zeros((K, K))
    bar[0, 1] = 1.0
    ours = vjp(V_bar=bar)[1]
    np.testing.assert_allclose(ours, ours.T, atol=0)
    dv = np.random.default_rng(0).normal(size=I["v"].shape)
    dv = dv + dv.T
    assert abs(np.sum(ours * dv) - np.sum(ref[0, 1] * dv)) < 1e-12


def test_loss_sat(load_reference):
    for case in _cases(load_reference, "lossSat"):
        I, O = arrays(case["inputs"]), arrays(case["outputs"])
        out = loss_sat(SaturatingCost(I["W"], I["z"]), I["m"], I["s"])
        for k in ("L", "S", "C", "dLdm", "dSdm", "dCdm"):
            assert_close(out[k], O[k], VAL if k in "LSC" else DER, k)
        for k in ("dLds", "dSds", "dCds"):
            assert_close(sym_last2(out[k]), sym_last2(O[k].reshape(out[k].shape)), DER, k)


def test_policy_concat_congp(load_reference):
    for case in _cases(load_reference, "policy_conCat_congp"):
        I, O = arrays(case["inputs"]), arrays(case["outputs"])
        squash = "gSat" if "gSat" in case["name"] else "gSin"
        pol = RBFPolicy(I["policy_inputs"], col(I["policy_targets"]), col(I["policy_hyp"]),
                        I["maxU"], squash)
        m, s = I["m"], I["s"]
        d, U = len(m), pol.targets.shape[1]
        Mv, Sv, Cv, _ = pol.unsquashed_moments(m, s)
        assert_close(Mv, O["unsquashed_M"], VAL, "unsquashed M")
        assert_close(Sv, O["unsquashed_S"], VAL, "unsquashed S")
        assert_close(Cv, O["unsquashed_C"], VAL, "unsquashed C")
        M, S, C, vjp = pol.moments(m, s)
        assert_close(M, O["M"], VAL, "M")
        assert_close(S, O["S"], VAL, "S")
        assert_close(C, O["C"], VAL, "C")
        # parameter order: the stored p_vector, except the forced log sf / log sn entries
        hyp_rows = np.arange(pol.hyp.size).reshape(pol.hyp.shape, order="F")
        free = np.ones(pol.params.size, bool)
        free[hyp_rows[d:].ravel()] = False
        np.testing.assert_array_equal(pol.params[free], O["p_vector"][free])
        np.testing.assert_array_equal(pol.params[~free], np.tile([0.0, np.log(0.01)], U))
        J = jacobian(lambda **kw: vjp(kw.get("M_bar"), kw.get("S_bar"), kw.get("C_bar")),
                     {"M": (U,), "S": (U, U), "C": (d, U)},
                     lambda g: {"m": g[0], "s": g[1], "p": g[2]})
        _check_jac(J, O, {(o, i): f"d{o}d{i}" for o in "MSC" for i in "msp"})


def test_propagate_and_value(load_reference):
    for case in _cases(load_reference, "propagate_value"):
        O = arrays(case["outputs"])
        squash = "gSat" if "gSat" in case["name"] else "gSin"
        plant, dyn, pol, cost, m0, S0, gamma = propagate_setup(case["inputs"], squash)
        H = len(O["cost_traj"])
        J, dJ, roll = value_and_grad(pol, m0, S0, plant, dyn, cost, H, gamma)
        assert_close(roll.M, O["M_traj"], VAL, "M_traj")
        assert_close(roll.S, O["S_traj"], VAL, "S_traj")
        assert_close(roll.cost, O["cost_traj"], VAL, "cost_traj")
        assert_close(roll.cost_var, O["cost_var_traj"], VAL, "cost_var_traj")
        assert abs(J - float(O["J"])) <= VAL * abs(float(O["J"]))
        assert_close(dJ, O["dJdp_vector"], DER, "dJdp")
        # one step with all its derivatives (propagated.m)
        M, S, vjp = propagate(m0, S0, plant, dyn, pol)
        assert_close(M, O["step1_M"], VAL, "step1 M")
        assert_close(S, O["step1_S"], VAL, "step1 S")
        D0 = len(m0)
        J1 = jacobian(lambda **kw: vjp(kw.get("M_bar", np.zeros(D0)),
                                       kw.get("S_bar", np.zeros((D0, D0)))),
                      {"M": (D0,), "S": (D0, D0)}, lambda g: {"m": g[0], "s": g[1], "p": g[2]})
        _check_jac(J1, O, {(o, i): f"step1_d{o}d{i}" for o in "MS" for i in "msp"})


@pytest.mark.parametrize("k", [0, 1])
def test_bench_problem(bench_reference, k):
    case = bench_reference["cases"][k]
    O = arrays(case["outputs"])
    plant, dyn, pol, cost, m0, S0, gamma = propagate_setup(case["inputs"])
    np.testing.assert_array_equal(pol.params, O["p_vector"])
    J, dJ, roll = value_and_grad(pol, m0, S0, plant, dyn, cost, len(O["cost_traj"]), gamma)
    assert abs(J - float(O["J"])) <= 1e-9, case["name"]
    np.testing.assert_allclose(dJ, O["dJdp_vector"], rtol=1e-8, atol=1e-8 * np.max(np.abs(O["dJdp_vector"])))
    assert_close(roll.M[-1], O["M_final"], 1e-9, "M_final")
