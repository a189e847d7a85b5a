"""A calibration project: ``calibration.toml``, its measurement files, the problem and its solution,
resampling, and planning on it."""

from delta_pin._moved import export_lazily

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "identification.project.measurement_files": (
        "MeasurementData", "joint_columns", "joint_units", "read_measurement_csv", "render_measurement_csv",
    ),
    "identification.project.noise": ("NoiseComponent", "NoiseEstimate"),
    "identification.project.planning": ("PosePlan", "bound", "noise_study", "plan_poses"),
    "identification.project.poses": ("PoseIndex", "pose_index"),
    "identification.project.problem": (
        "NOISE_TOLERANCE", "OUTLIER_PROBABILITY", "CalibrationProblem", "CalibrationSolution", "EvaluationState",
        "Validation",
    ),
    "identification.project.project_file": ("OWN_CANDIDATE", "CalibrationProject", "ModelCandidate", "load_project"),
    "identification.project.resampling": (
        "HeldOutPrediction", "bootstrap", "cross_validate", "fit_and_predict", "held_out_poses", "held_out_rows",
        "solve_with_validation",
    ),
    "identification.project.selection": ("CandidateScore", "ModelSelection", "one_standard_error", "select_model"),
}

export_lazily(__name__, _EXPORTS)

__all__ = sorted({name for names in _EXPORTS.values() for name in names})
