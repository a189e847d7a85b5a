"""Joint compliance: the sag of each actuated joint under the load it holds.

A compliant joint deflects in proportion to the torque (or force) its motor holds against
gravity, so its true value is

    q_true = q_read + offset - k g(q)

with ``g`` the generalized gravity of the open tree (``pinocchio.computeGeneralizedGravity``:
the torque the motor holds at that pose, ``dV/dq`` of the potential energy) and ``k`` the
compliance, positive for a joint that sags. ``g`` comes from the URDF's inertias plus an
optional point-mass :class:`Payload`, with gravity :data:`STANDARD_GRAVITY` along the world's -z
and the base at its nominal placement (no rotation). Keys name their boundary unit:
``<joint>_k_deg_per_Nm`` (revolute) and ``<joint>_k_mm_per_N`` (prismatic); SI inside
(rad per N m, m per N).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import InvalidInputError, UnknownNameError
from .robot_model import RobotModel

__all__ = [
    "COMPLIANCE_GROUP",
    "COMPLIANCE_SUFFIXES",
    "STANDARD_GRAVITY",
    "Payload",
    "compliance_joint",
    "compliance_key",
    "generalized_gravity",
    "is_compliance_key",
]

#: Gravity's magnitude, along the world's -z, in [m/s^2].
STANDARD_GRAVITY = 9.81
#: The group of every actuated joint's compliance key.
COMPLIANCE_GROUP = "compliance"
#: Key suffixes of a revolute and of a prismatic joint's compliance.
COMPLIANCE_SUFFIXES = ("k_deg_per_Nm", "k_mm_per_N")

_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")
_REVOLUTE = (
    "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned",
    "JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned",
)


@dataclass(frozen=True)
class Payload:
    """A point mass the robot carries, fixed on one of its frames.

    Attributes:
        frame: The frame it is fixed on.
        mass: Its mass, in [kg].
        com: Its position in that frame, in [m].
    """

    frame: str
    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)


def is_compliance_key(key: str) -> bool:
    """Whether a key has the form of a compliance key (``<joint>_k_deg_per_Nm`` or ``_k_mm_per_N``)."""
    return any(key.endswith("_" + suffix) and len(key) > len(suffix) + 1 for suffix in COMPLIANCE_SUFFIXES)


def compliance_key(robot: RobotModel, joint: str) -> str:
    """The compliance key of a joint: ``<joint>_k_deg_per_Nm`` (revolute) or ``<joint>_k_mm_per_N``.

    Raises:
        UnknownNameError: No such joint.
        InvalidInputError: A joint that is neither revolute nor prismatic.
    """
    shortname = robot.model.joints[robot.joint_id(joint)].shortname()
    if shortname in _PRISMATIC:
        return f"{joint}_{COMPLIANCE_SUFFIXES[1]}"
    if shortname in _REVOLUTE:
        return f"{joint}_{COMPLIANCE_SUFFIXES[0]}"
    raise InvalidInputError(f"joint {joint!r} is a {shortname}: a compliance needs a revolute or prismatic joint")


def compliance_joint(robot: RobotModel, key: str) -> str:
    """The actuated joint a compliance key names.

    Raises:
        UnknownNameError: The key names no joint of the robot (lists the actuated joints).
        InvalidInputError: Not a compliance key, a joint that is not actuated, a unit that does
            not fit the joint, or a robot with loops (its motors' loads are not the tree's).
    """
    if not is_compliance_key(key):
        raise InvalidInputError(f"key {key}: not a compliance key (<joint>_{' or <joint>_'.join(COMPLIANCE_SUFFIXES)})")
    suffix = next(s for s in COMPLIANCE_SUFFIXES if key.endswith("_" + s))
    joint = key[: -len(suffix) - 1]
    if joint not in robot.joint_names:
        raise UnknownNameError("joint", joint, robot.actuated_joints, f"key {key}")
    if joint not in robot.actuated_joints:
        raise InvalidInputError(
            f"key {key}: joint {joint!r} is not actuated (the data hold no reading of it); a compliance key "
            f"needs an actuated joint: {', '.join(robot.actuated_joints)}"
        )
    expected = compliance_key(robot, joint)
    if expected != key:
        raise InvalidInputError(f"key {key}: joint {joint!r} takes {expected}")
    if robot.loops:
        raise InvalidInputError(
            f"key {key}: joint compliance needs an open chain, and {robot.name} has loops "
            f"({', '.join(loop.name for loop in robot.loops)})"
        )
    return joint


def _loaded_model(robot: RobotModel, payload: Payload | None) -> pin.Model:
    """The robot's tree with the payload's mass on its frame and gravity along the world's -z."""
    model = pin.Model(robot.model)
    model.gravity = pin.Motion(np.array([0.0, 0.0, -STANDARD_GRAVITY]), np.zeros(3))
    if payload is not None:
        if not payload.mass > 0.0:
            raise InvalidInputError(f"payload on {payload.frame!r}: the mass must be positive, got {payload.mass:g} kg")
        frame = model.frames[robot.frame_id(payload.frame)]
        lever = frame.placement.act(np.asarray(payload.com, dtype=float).reshape(3))
        joint = frame.parentJoint
        model.inertias[joint] = model.inertias[joint] + pin.Inertia(payload.mass, lever, np.zeros((3, 3)))
    return model


def generalized_gravity(
    robot: RobotModel, readings: np.ndarray | Sequence[Sequence[float]], payload: Payload | None = None,
) -> np.ndarray:
    """The torque (or force) each actuated joint holds against gravity, at each row of readings.

    The tree is set at the readings (the other joints at their neutral value, a free-flyer root
    at the nominal base placement) and ``g = dV/dq`` taken at the actuated joints' velocity
    indices.

    Args:
        robot: An open chain (no loops).
        readings: (N, n_act) actuated readings in the robot's order, in [rad] or [m].
        payload: A point mass carried on a frame, or None.

    Returns:
        (N, n_act) generalized gravity, in [N m] (revolute) or [N] (prismatic).

    Raises:
        InvalidInputError: A robot with loops, readings of the wrong shape or not finite, a
            payload whose mass is not positive.
        UnknownNameError: A payload frame the robot lacks (lists the valid frames).
    """
    if robot.loops:
        raise InvalidInputError(f"{robot.name}: joint compliance needs an open chain; this robot has loops")
    joints = robot.actuated_joints
    rows = np.asarray(readings, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != len(joints):
        raise InvalidInputError(f"readings must be (N, {len(joints)}) for {', '.join(joints)}, got shape {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise InvalidInputError("readings must be finite")
    model = _loaded_model(robot, payload)
    data = model.createData()
    ids = [robot.joint_id(j) for j in joints]
    index_q = [model.joints[j].idx_q for j in ids]
    index_v = np.array([model.joints[j].idx_v for j in ids], dtype=int)
    # a continuous joint is configured by (cos, sin) of its angle
    unbounded = np.array([model.joints[j].nq == 2 for j in ids], dtype=bool)
    q = pin.neutral(model)
    out = np.empty(rows.shape)
    for row, reading in enumerate(rows):
        for index, value, pair in zip(index_q, reading, unbounded):
            if pair:
                q[index:index + 2] = (np.cos(value), np.sin(value))
            else:
                q[index] = value
        out[row] = pin.computeGeneralizedGravity(model, data, q)[index_v]
    return out
