"""The re-planning diagnosis of Algorithm 1 on Σrw (:mod:`drift.studies.car_replan`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from drift.studies import car_replan, car_rw


def test_every_candidate_is_scored_as_algorithm1_scored_it_and_executed_on_sigma_rw():
    cfg = replace(car_rw.CANARY_CONFIG, n_replan_instances=2, propagate_noise=True)
    d = car_replan._replan_diagnosis(0, cfg)       # raises if a mixed score is not Alg 1's own
    assert d.mixed.shape == (1, 2) and d.winner.tolist() == [int(np.argmin(d.mixed[0]))]
    for name in ("forward", "sim", "executed", "p_mean"):
        assert np.all(np.isfinite(getattr(d, name))), name
    assert np.all((0 <= d.p_min) & (d.p_min <= d.p_mean) & (d.p_mean <= d.p_max) & (d.p_max <= 1))
    assert np.all((0 <= d.ratio_min) & (d.ratio_min <= d.ratio_mean))
    assert np.all(d.executed_se > 0) and np.isfinite(d.start_executed).all()
    assert d.step.shape == (1,) and d.eps > 0
    # where the mixing is off (p_rw = 0 at every step) the mixed prediction is the Σc GP's own
    off = d.p_max[0] == 0
    np.testing.assert_array_equal(d.mixed[0][off], d.sim[0][off])
    back = car_replan.ReplanDiagnosis.from_data(d.to_data())
    assert back.winner.dtype.kind == "i" and np.array_equal(back.mixed, d.mixed)


class _Mixed:
    input_dim = 3
    Q, B, x0 = 1.5, 400.0, 0.02

    def ratio(self, m, s):
        return float(m[0]), None

    def moments(self, m, s):
        return "moments", m, s


def test_the_recorder_records_p_rw_and_passes_the_moments_through():
    rec = car_replan._Recorder(_Mixed())
    assert rec.input_dim == 3
    out = rec.moments(np.array([0.25, 0.0, 0.0]), np.eye(3))
    rec.moments(np.array([0.75, 0.0, 0.0]), np.eye(3))
    from drift.mm.transfer import generalized_logistic

    assert out[0] == "moments" and rec.ratio == [0.25, 0.75]
    assert rec.p == [float(generalized_logistic(x, 1.5, 400.0, 0.02)[0]) for x in (0.25, 0.75)]
