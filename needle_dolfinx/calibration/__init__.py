"""Calibration of a forward model against a measured needle-force recording.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration`.
"""
from needle_dolfinx.calibration.fit import FitResult, fit
from needle_dolfinx.calibration.forward import ForwardModel, ForwardRuns, default_jobs
from needle_dolfinx.calibration.fit_files import ResultsError, plot_curves, write_compare, write_fit
from needle_dolfinx.calibration.parameters import FitParameter, ParamsError, apply_params, parse_params
from needle_dolfinx.calibration.statistics import (Puncture, compare_curves, covariance,
                                                   detect_puncture, goodness, information_criteria)
from needle_dolfinx.calibration.workflow import (ModelFactory, Prepared, compare_recording,
                                                 default_out, fit_recording, prepare)

__all__ = ["FitResult", "fit", "ForwardModel", "ForwardRuns", "default_jobs", "ResultsError",
           "plot_curves", "write_compare", "write_fit", "FitParameter",
           "ParamsError", "apply_params", "parse_params", "Puncture", "compare_curves",
           "covariance", "detect_puncture", "goodness", "information_criteria", "ModelFactory",
           "Prepared", "compare_recording", "default_out", "fit_recording", "prepare"]
