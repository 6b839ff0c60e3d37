"""The model-vs-measurement lab: compare a model with logs, find the missing effect, add it.

Layers:

* :mod:`drift.lab.predict`: the one way every model is compared with logs:
  k-step-ahead prediction and free simulation (:func:`predict`), with the
  stated treatment of delays and hidden internal states.
* :mod:`drift.lab.fit`: bounded, multi-start multiple-shooting fit of chosen
  parameters over k-step windows (:func:`fit` -> :class:`FitResult`).
* :mod:`drift.lab.rank`: candidate effects ranked by held-out error drop and
  dBIC with a stated adoption rule (:func:`rank_effects` -> :class:`Ranking`),
  :func:`adopt` and the greedy loop :func:`greedy`.
* :mod:`drift.lab.identify`: each effect's signature on the logs after what
  re-fitting the base parameters absorbs, similarities and separating
  manoeuvres (:func:`signatures`).
* :mod:`drift.lab.compare`, :mod:`~drift.lab.residuals`, :mod:`~drift.lab.regions`,
  :mod:`~drift.lab.engineering`, :mod:`~drift.lab.residual_model`,
  :mod:`~drift.lab.baselines`, :mod:`~drift.lab.report`: metrics (RMSE, NRMSE, fit %),
  residual tests, error by operating region and worst segments, vehicle-engineering
  plots, the residual model, persistence / ARX baselines, the comparison report.
* :mod:`drift.lab.generate`, :mod:`~drift.lab.excitation`: data with hidden effects,
  driven in closed loop and written through the DART raw format.
* :mod:`drift.lab.model_io`: the model the lab arrives at as a JSON file (:func:`save_model`,
  :func:`load_model`), e.g. to use it as Σc in Algorithm 1 (:mod:`drift.studies.car_rw`).
* Command line: ``python -m drift diagnose`` (:mod:`drift.lab.cli`), ``python -m drift
  simulate`` (:mod:`drift.lab.simulate_cli`), ``python -m drift effects``.
"""

# The functions ``predict``, ``fit`` and ``compare`` are not re-exported here: they would shadow
# their modules (``import drift.lab.predict`` must give the module). Call them as
# ``drift.lab.predict.predict``, ``drift.lab.fit.fit`` and ``drift.lab.compare.compare``.
from drift.lab.fit import DEFAULT_BASE, FitResult, state_scale
from drift.lab.identify import Signatures, separating_manoeuvre, signatures
from drift.lab.predict import BURN_IN, HORIZONS, REQUIRED, STATES, rmse, stable_substeps
from drift.lab.rank import ADOPTION, History, Ranking, adopt, combine, greedy, rank_effects

# -- data generation (drift.lab.generate) -----------------------------------------------------
from drift.lab.generate import GeneratedData, hidden_effect_dataset

# -- metrics, residual tests, regions, engineering plots, residual model, baselines -----------
from drift.lab.baselines import linear_arx, persistence
from drift.lab.compare import LabDataError
from drift.lab.report import comparison_report
from drift.lab.residual_model import fit_residual_model
from drift.lab.residuals import resid

__all__ = ["DEFAULT_BASE", "FitResult", "state_scale", "Signatures", "separating_manoeuvre",
           "signatures", "BURN_IN", "HORIZONS", "REQUIRED", "STATES", "rmse", "stable_substeps",
           "ADOPTION", "History", "Ranking", "adopt", "combine", "greedy", "rank_effects",
           "GeneratedData", "hidden_effect_dataset", "linear_arx", "persistence", "LabDataError",
           "comparison_report", "fit_residual_model", "resid"]
