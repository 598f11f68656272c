"""Calibration of a forward model against a measured needle-force recording.

Simulator-agnostic: a fit sees a :class:`ForwardModel` (parameter values -> the force at
the recording's sample times) and nothing else.

- :mod:`~needle_dolfinx.calibration.parameters` -- ``--params`` against a scene, scaling.
- :mod:`~needle_dolfinx.calibration.forward` -- the model protocol, runs in a process pool.
- :mod:`~needle_dolfinx.calibration.fit` -- bounded least squares, :class:`FitResult`.
- :mod:`~needle_dolfinx.calibration.statistics` -- RMSE, R², errors, AIC/BIC, puncture.
- :mod:`~needle_dolfinx.calibration.output` -- fit.json, fit.png, compare.json, the folder guard.
- :mod:`~needle_dolfinx.calibration.workflow` -- ``fit`` and ``compare`` on a recording file,
  for any forward-model factory (what the CLI commands call).

The recordings themselves are read by :mod:`needle_dolfinx.recording`.
"""
from needle_dolfinx.calibration.fit import FitResult, fit
from needle_dolfinx.calibration.forward import ForwardModel, ForwardRuns, default_jobs
from needle_dolfinx.calibration.output import (ResultsError, check_results_dir, plot_curves,
                                               prepare_results_dir, write_compare, write_fit)
from needle_dolfinx.calibration.parameters import FitParameter, ParamsError, apply_params, parse_params
from needle_dolfinx.calibration.statistics import (Puncture, compare_curves, covariance,
                                                   detect_puncture, goodness, information_criteria)
from needle_dolfinx.calibration.workflow import (ModelFactory, Prepared, compare_recording,
                                                 default_out, fit_recording, prepare)

__all__ = ["FitResult", "fit", "ForwardModel", "ForwardRuns", "default_jobs", "ResultsError",
           "check_results_dir", "plot_curves", "prepare_results_dir", "write_compare", "write_fit", "FitParameter",
           "ParamsError", "apply_params", "parse_params", "Puncture", "compare_curves",
           "covariance", "detect_puncture", "goodness", "information_criteria", "ModelFactory",
           "Prepared", "compare_recording", "default_out", "fit_recording", "prepare"]
