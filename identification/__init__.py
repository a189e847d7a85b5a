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

from delta_pin._moved import export_lazily
from identification import _moved  # noqa: F401  (the old module paths, for one release)

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "identification.errors": (
        "IdentificationError", "InputFileError", "InvalidValueError", "SetupError", "SolverError", "UnobservableError",
    ),
    "identification.fit.least_squares": ("LOSSES", "FitProblem", "FitResult", "fit_problem"),
    "identification.fit.observability": ("Combination", "ObservabilityReport", "analyse_observability"),
    "identification.measurements": (
        "MEASUREMENT_TYPES", "ContactMeasurement", "DistanceMeasurement", "EdgeMeasurement", "Measurement",
        "PointMeasurement", "PoseMeasurement", "Residual", "RimTarget",
    ),
    "identification.project.measurement_files": ("MeasurementData", "read_measurement_csv", "render_measurement_csv"),
    "identification.project.problem": ("CalibrationProblem", "CalibrationSolution", "Validation"),
    "identification.project.project_file": ("CalibrationProject", "load_project"),
    "identification.project.resampling": ("solve_with_validation",),
}

export_lazily(__name__, _EXPORTS)

# the subpackage, callable as the fit function (light: it imports nothing heavy until called)
from identification import fit as fit  # noqa: E402

__all__ = sorted({name for names in _EXPORTS.values() for name in names} | {"fit"})
