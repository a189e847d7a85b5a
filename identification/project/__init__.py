"""A calibration project: ``calibration.toml``, its measurement files, the problem and its solution,
resampling, and planning on it."""

from identification.project.measurement_files import (
    MeasurementData,
    joint_columns,
    joint_units,
    read_measurement_csv,
    render_measurement_csv,
)
from identification.project.planning import (
    PosePlan,
    bound,
    noise_study,
    plan_poses,
)
from identification.project.problem import (
    OUTLIER_Z,
    CalibrationProblem,
    CalibrationSolution,
    EvaluationState,
    Validation,
)
from identification.project.project_file import (
    CalibrationProject,
    load_project,
)
from identification.project.resampling import (
    bootstrap,
    held_out_rows,
    solve_with_validation,
)

__all__ = [
    "CalibrationProblem",
    "CalibrationProject",
    "CalibrationSolution",
    "EvaluationState",
    "MeasurementData",
    "OUTLIER_Z",
    "PosePlan",
    "Validation",
    "bootstrap",
    "bound",
    "held_out_rows",
    "joint_columns",
    "joint_units",
    "load_project",
    "noise_study",
    "plan_poses",
    "read_measurement_csv",
    "render_measurement_csv",
    "solve_with_validation",
]
