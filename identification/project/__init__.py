"""A calibration project: ``calibration.toml``, its measurement files, the problem and its solution,
resampling, and planning on it."""

from identification.project.measurement_files import (
    MeasurementData,
    joint_columns,
    joint_units,
    read_measurement_csv,
    render_measurement_csv,
)
from identification.project.noise import NoiseComponent, NoiseEstimate
from identification.project.planning import (
    PosePlan,
    bound,
    noise_study,
    plan_poses,
)
from identification.project.poses import PoseIndex, pose_index
from identification.project.problem import (
    NOISE_TOLERANCE,
    OUTLIER_PROBABILITY,
    CalibrationProblem,
    CalibrationSolution,
    EvaluationState,
    Validation,
)
from identification.project.project_file import (
    OWN_CANDIDATE,
    CalibrationProject,
    ModelCandidate,
    load_project,
)
from identification.project.resampling import (
    HeldOutPrediction,
    bootstrap,
    cross_validate,
    fit_and_predict,
    held_out_poses,
    held_out_rows,
    solve_with_validation,
)
from identification.project.selection import (
    CandidateScore,
    ModelSelection,
    one_standard_error,
    select_model,
)

__all__ = [
    "CalibrationProblem",
    "CalibrationProject",
    "CalibrationSolution",
    "CandidateScore",
    "EvaluationState",
    "HeldOutPrediction",
    "MeasurementData",
    "ModelCandidate",
    "ModelSelection",
    "NOISE_TOLERANCE",
    "OUTLIER_PROBABILITY",
    "OWN_CANDIDATE",
    "NoiseComponent",
    "NoiseEstimate",
    "PoseIndex",
    "PosePlan",
    "Validation",
    "bootstrap",
    "bound",
    "cross_validate",
    "fit_and_predict",
    "held_out_poses",
    "held_out_rows",
    "joint_columns",
    "joint_units",
    "load_project",
    "noise_study",
    "one_standard_error",
    "plan_poses",
    "pose_index",
    "read_measurement_csv",
    "render_measurement_csv",
    "select_model",
    "solve_with_validation",
]
