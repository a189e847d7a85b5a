"""Robot models, loop closures, closed-chain kinematics and calibration parameters on Pinocchio.

The core names no robot: it loads a URDF (loops declared in it or in a ``robot.yaml`` sidecar)
or a :class:`BuiltinRobot` record. The built-in robots (the Delta 4, the linear delta printer,
the hexapod) are :mod:`delta_pin.robots`, a client of this core.

Lengths are in [m] and angles in [rad] throughout; parameter keys name their boundary unit
(``_mm``, ``_deg``) and :func:`to_si` / :func:`from_si` convert.
"""

from . import _moved

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "delta_pin.calibration_parameters": (
        "BASE_KEYS", "GROUPS", "CalibrationParameter", "ParameterSet", "base_parameters", "expand_keys", "from_si",
        "group_keys", "joint_offset", "offset_key", "placement_parameters", "robot_parameter", "robot_parameters",
        "to_si", "unit_direction", "unit_scale",
    ),
    "delta_pin.closed_chain": ("ClosedChainKinematics", "FrameDerivatives", "FrameDerivativesBatch", "RowError"),
    "delta_pin.errors": (
        "ConvergenceError", "DeltaPinError", "InvalidInputError", "JointRoleError", "ModelFileError",
        "UnknownNameError", "UnreachablePoseError",
    ),
    "delta_pin.joint_compliance": (
        "COMPLIANCE_GROUP", "Payload", "compliance_joint", "compliance_key", "generalized_gravity", "is_compliance_key",
    ),
    "delta_pin.inverse_kinematics": ("solve_inverse_kinematics", "solve_pose_inverse_kinematics"),
    "delta_pin.joint_roles": ("MimicJoint", "actuated_readings", "select_joints"),
    "delta_pin.loop_closure": ("LoopClosure",),
    "delta_pin.robot_model": ("BuiltinRobot", "RobotModel", "load_robot", "load_robot_file"),
    "delta_pin.sidecar_loops": ("Sidecar", "read_sidecar"),
}

_moved.export_lazily(__name__, _EXPORTS, fallback=_moved.moved_name)

__all__ = sorted({name for names in _EXPORTS.values() for name in names})

