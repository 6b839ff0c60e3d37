"""Gaussian-process models: SE-ARD regression trained by evidence maximization (paper §II)."""

from drift.gp.regression import (
    GPFitError,
    GPModel,
    bench_case_training,
    fit,
    hypcurb_and_grad,
    nlml_and_grad,
    se_kernel,
)
from drift.gp.subset import fit_subset, greedy_variance_subset, subset_accuracy

__all__ = [
    "GPFitError",
    "GPModel",
    "bench_case_training",
    "fit",
    "hypcurb_and_grad",
    "nlml_and_grad",
    "se_kernel",
    "fit_subset",
    "greedy_variance_subset",
    "subset_accuracy",
]
