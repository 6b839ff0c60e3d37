"""hypCurb.m and gpr.m reference numbers (GNU Octave, ``reference/pilco-matlab/hypCurb.json``)."""

from __future__ import annotations

import numpy as np
import pytest

from drift.gp import hypcurb_and_grad, nlml_and_grad

VALUE_RTOL = 1e-9
GRAD_RTOL = 1e-7


@pytest.fixture
def hypcurb_reference(load_reference):
    return load_reference("hypCurb")


def _cases(reference):
    cases = reference["cases"]
    assert len(cases) >= 2, "hypCurb.json documents two cases"
    for case in cases:
        inputs = case["inputs"]
        X = np.asarray(inputs["x"], dtype=np.float64)
        assert X.shape == (case["n"], case["D"])
        yield case["name"], np.asarray(inputs["lh"]), X, np.asarray(inputs["y"]), inputs, case["outputs"]


def test_hypcurb_value_and_gradient(hypcurb_reference):
    for name, lh, X, y, inputs, outputs in _cases(hypcurb_reference):
        f, df = hypcurb_and_grad(lh, X, y, curb_std=np.asarray(inputs["curb_std"]),
                                 curb_ls=inputs["curb_ls"], curb_snr=inputs["curb_snr"])
        np.testing.assert_allclose(f, outputs["f"], rtol=VALUE_RTOL, err_msg=name)
        np.testing.assert_allclose(df, outputs["df"], rtol=GRAD_RTOL, err_msg=name)


def test_gpr_nlml_value_and_gradient(hypcurb_reference):
    for name, lh, X, y, _, outputs in _cases(hypcurb_reference):
        nlml, dnlml = nlml_and_grad(lh, X, y)
        np.testing.assert_allclose(nlml, outputs["nlml"], rtol=VALUE_RTOL, err_msg=name)
        np.testing.assert_allclose(dnlml, outputs["dnlml"], rtol=GRAD_RTOL, err_msg=name)


def test_reference_case_with_active_penalty_is_penalized(hypcurb_reference):
    """Case 2 is the one where the curb matters (f = 444.38 against nlml = 24.10)."""
    penalized = [name for name, *_, outputs in _cases(hypcurb_reference) if outputs["f"] - outputs["nlml"] > 1.0]
    assert penalized, "no reference case exercises the penalty"
    for name, lh, X, y, inputs, outputs in _cases(hypcurb_reference):
        f, _ = hypcurb_and_grad(lh, X, y, curb_std=np.asarray(inputs["curb_std"]),
                                curb_ls=inputs["curb_ls"], curb_snr=inputs["curb_snr"])
        nlml, _ = nlml_and_grad(lh, X, y)
        np.testing.assert_allclose(f - nlml, outputs["f"] - outputs["nlml"], rtol=1e-9, atol=1e-12, err_msg=name)
