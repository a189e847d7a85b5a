"""Robot models, loop closures, closed-chain kinematics and calibration parameters on Pinocchio.

The core names no robot: it loads a URDF (loops declared in it or in a ``robot.yaml`` sidecar)
or a :class:`BuiltinRobot` record. The built-in robots (the Delta 4, the linear delta printer,
the hexapod) are :mod:`delta_pin.robots`, a client of this core.

Lengths are in [m] and angles in [rad] throughout; parameter keys name their boundary unit
(``_mm``, ``_deg``) and :func:`to_si` / :func:`from_si` convert.
"""

from typing import Any

from . import _moved
from .calibration_parameters import (
    BASE_KEYS,
    GROUPS,
    CalibrationParameter,
    ParameterSet,
    base_parameters,
    expand_keys,
    from_si,
    group_keys,
    joint_offset,
    offset_key,
    placement_parameters,
    robot_parameter,
    robot_parameters,
    to_si,
    unit_direction,
    unit_scale,
)
from .closed_chain import ClosedChainKinematics, FrameDerivatives, FrameDerivativesBatch, RowError
from .errors import (
    ConvergenceError,
    DeltaPinError,
    InvalidInputError,
    ModelFileError,
    UnknownNameError,
    UnreachablePoseError,
)
from .inverse_kinematics import solve_inverse_kinematics, solve_pose_inverse_kinematics
from .loop_closure import LoopClosure
from .robot_model import BuiltinRobot, RobotModel, load_robot, load_robot_file
from .sidecar_loops import Sidecar, read_sidecar

__all__ = [
    "BASE_KEYS",
    "BuiltinRobot",
    "CalibrationParameter",
    "ClosedChainKinematics",
    "ConvergenceError",
    "DeltaPinError",
    "FrameDerivatives",
    "FrameDerivativesBatch",
    "GROUPS",
    "InvalidInputError",
    "LoopClosure",
    "ModelFileError",
    "ParameterSet",
    "RobotModel",
    "RowError",
    "Sidecar",
    "UnknownNameError",
    "UnreachablePoseError",
    "base_parameters",
    "expand_keys",
    "from_si",
    "group_keys",
    "joint_offset",
    "load_robot",
    "load_robot_file",
    "offset_key",
    "placement_parameters",
    "read_sidecar",
    "robot_parameter",
    "robot_parameters",
    "solve_inverse_kinematics",
    "solve_pose_inverse_kinematics",
    "to_si",
    "unit_direction",
    "unit_scale",
]


def __getattr__(name: str) -> Any:
    # the built-in robots' names, imported from here before they moved to delta_pin.robots
    return _moved.moved_name(__name__, name)
