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

__all__ = [
    "GPFitError",
    "GPModel",
    "bench_case_training",
    "fit",
    "hypcurb_and_grad",
    "nlml_and_grad",
    "se_kernel",
]
