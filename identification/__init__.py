"""Calibration of any robot on Pinocchio: measurement kinds, the fit, observability, projects.

The package has a generic core and clients on top of it.

The core names no robot:

* :mod:`identification.measurements`: the measurement kinds ``point``, ``pose``, ``distance``,
  ``contact`` and ``edge``, each an exact residual and Jacobian through the loops;
* :mod:`identification.fit.least_squares`: the least-squares fit with its statistics (std,
  correlations, chi-square against a stated noise, bounds, robust losses) and the stage
  protocol :class:`FitProblem` every problem follows (``keys`` and ``evaluate(x, keys)``);
* :mod:`identification.fit.observability`: every combination the data cannot separate, and the
  largest separable set;
* :mod:`identification.project.project_file`: ``calibration.toml``, its problem and solution;
  ``delta-calib calibrate``.

The Delta 4 paper's procedure is one client: its set-up file (:mod:`campaign_setup`), campaign
files, protocols, simulator, the two stages (:mod:`plane_stage` and :mod:`edge_stage`, whose
readings are the core's ``distance`` and ``edge`` kinds), the Cramer-Rao bound, the planner and
the studies. The printer firmware export, result comparison and run records sit beside it.

Only the names below are public; import the rest from their modules.
"""

from identification import _moved  # noqa: F401  (the old module paths, for one release)
from identification.errors import (
    IdentificationError,
    InputFileError,
    InvalidValueError,
    SetupError,
    SolverError,
    UnobservableError,
)
from identification.fit.least_squares import LOSSES, FitProblem, FitResult, fit, fit_problem
from identification.fit.observability import Combination, ObservabilityReport, analyse_observability
from identification.measurements import (
    MEASUREMENT_TYPES,
    ContactMeasurement,
    DistanceMeasurement,
    EdgeMeasurement,
    Measurement,
    PointMeasurement,
    PoseMeasurement,
    Residual,
    RimTarget,
)
from identification.project.measurement_files import MeasurementData, read_measurement_csv, render_measurement_csv
from identification.project.problem import CalibrationProblem, CalibrationSolution, Validation
from identification.project.project_file import CalibrationProject, load_project
from identification.project.resampling import solve_with_validation

__all__ = [
    "CalibrationProblem",
    "CalibrationProject",
    "CalibrationSolution",
    "Combination",
    "ContactMeasurement",
    "DistanceMeasurement",
    "EdgeMeasurement",
    "FitProblem",
    "FitResult",
    "IdentificationError",
    "InputFileError",
    "InvalidValueError",
    "LOSSES",
    "MEASUREMENT_TYPES",
    "Measurement",
    "MeasurementData",
    "ObservabilityReport",
    "PointMeasurement",
    "PoseMeasurement",
    "Residual",
    "RimTarget",
    "SetupError",
    "SolverError",
    "UnobservableError",
    "Validation",
    "analyse_observability",
    "fit",
    "fit_problem",
    "load_project",
    "read_measurement_csv",
    "render_measurement_csv",
    "solve_with_validation",
]
