"""Robot models, loop closures, closed-chain kinematics and calibration parameters on Pinocchio.

Lengths are in [m] and angles in [rad] throughout; parameter keys name their boundary unit
(``_mm``, ``_deg``) and :func:`to_si` / :func:`from_si` convert.
"""

from .calibration_parameters import (
    BASE_KEYS,
    DELTA_CALIBRATION_KEYS,
    OFFSET_KEYS,
    SENSOR_KEYS,
    CalibrationParameter,
    ParameterSet,
    base_parameters,
    delta_parameters,
    from_si,
    joint_offset,
    placement_parameters,
    to_si,
    unit_scale,
)
from .closed_chain import ClosedChainKinematics, FrameDerivatives
from .delta_geometry import DeltaGeometry, delta_closed_form_ik, delta_urdf
from .errors import (
    ConvergenceError,
    DeltaPinError,
    InvalidInputError,
    ModelFileError,
    UnknownNameError,
    UnreachablePoseError,
)
from .inverse_kinematics import solve_inverse_kinematics
from .loop_closure import LoopClosure
from .robot_model import RobotModel, load_robot

__all__ = [
    "BASE_KEYS",
    "CalibrationParameter",
    "ClosedChainKinematics",
    "ConvergenceError",
    "DELTA_CALIBRATION_KEYS",
    "DeltaGeometry",
    "DeltaPinError",
    "FrameDerivatives",
    "InvalidInputError",
    "LoopClosure",
    "ModelFileError",
    "OFFSET_KEYS",
    "ParameterSet",
    "RobotModel",
    "SENSOR_KEYS",
    "UnknownNameError",
    "UnreachablePoseError",
    "base_parameters",
    "delta_closed_form_ik",
    "delta_parameters",
    "delta_urdf",
    "from_si",
    "joint_offset",
    "load_robot",
    "placement_parameters",
    "solve_inverse_kinematics",
    "to_si",
    "unit_scale",
]
