"""Named calibration parameters mapped onto a Pinocchio model's placements.

Every parameter perturbs one *placement* of the model: the free-flyer root (the base placement
in the world), a joint placement (joint offsets, arm lengths, motor positions) or a frame
placement (the sensor mounting, the rod ends). A placement holds six error components
``e = [d_x, d_y, d_z, delta_x, delta_y, delta_z]`` and becomes, exactly,

    M(e) = SE3(R0 @ Rz(delta_z) Ry(delta_y) Rx(delta_x), t0 + [d_x, d_y, d_z])

with ``(R0, t0)`` its nominal value; ``d`` is in the parent frame and the rotation acts in the
placement's own frame (URDF's roll-pitch-yaw). Each named parameter adds ``value * coefficients``
to the ``e`` of its placement, so a joint offset is ``e[4] += theta_off`` on a joint about y
(``M0 Ry(theta_off) Ry(q) = M0 Ry(q + theta_off)``), an arm length ``e[0] += dl`` on the elbow.

Values are SI inside (m, rad); keys end in ``_mm`` or ``_deg`` and :func:`to_si` /
:func:`from_si` convert at the boundary.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError, UnknownNameError
from .robot_model import RobotModel

__all__ = [
    "BASE_KEYS",
    "DELTA_CALIBRATION_KEYS",
    "OFFSET_KEYS",
    "SENSOR_KEYS",
    "CalibrationParameter",
    "ParameterSet",
    "base_parameters",
    "delta_parameters",
    "from_si",
    "joint_offset",
    "placement_parameters",
    "to_si",
    "unit_scale",
]

BASE_KEYS = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg")
OFFSET_KEYS = ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")
SENSOR_KEYS = (
    "sensor_d_x_mm", "sensor_d_y_mm", "sensor_d_z_mm",
    "sensor_delta_x_deg", "sensor_delta_y_deg", "sensor_delta_z_deg",
)
DELTA_CALIBRATION_KEYS = (
    "delta_x_deg", "delta_y_deg", "delta_z_deg", "d_x_mm", "d_y_mm", "d_z_mm", *OFFSET_KEYS,
)

TARGET_KINDS = ("base", "frame", "joint")


def unit_scale(key: str) -> float:
    """SI value of one unit of a key: 1e-3 for ``*_mm``, pi/180 for ``*_deg``, 1 otherwise."""
    if key.endswith("_mm"):
        return 1e-3
    if key.endswith("_deg"):
        return math.pi / 180.0
    return 1.0


def to_si(values: Mapping[str, float]) -> dict[str, float]:
    """Convert a mapping of mm/deg keyed values into SI (m, rad), keeping the keys."""
    return {key: float(value) * unit_scale(key) for key, value in values.items()}


def from_si(values: Mapping[str, float]) -> dict[str, float]:
    """Convert SI values into the units their keys name (mm, deg)."""
    return {key: float(value) / unit_scale(key) for key, value in values.items()}


@dataclass(frozen=True)
class CalibrationParameter:
    """One named parameter and the placement error it adds.

    Attributes:
        key: Name, ending in its unit (``theta1_off_deg``).
        target_kind: "base" (free-flyer root), "joint" (joint placement) or "frame".
        target_name: Joint or frame name ("" for the base).
        coefficients: Six numbers: ``e += value_si * coefficients`` on the target's
            ``[d_x, d_y, d_z, delta_x, delta_y, delta_z]``.
    """

    key: str
    target_kind: str
    target_name: str
    coefficients: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        if self.target_kind not in TARGET_KINDS:
            raise InvalidInputError(
                f"parameter {self.key!r}: target_kind {self.target_kind!r}; valid: "
                f"{', '.join(TARGET_KINDS)}"
            )
        if len(self.coefficients) != 6:
            raise InvalidInputError(f"parameter {self.key!r}: 6 coefficients needed")

    @property
    def scale(self) -> float:
        """SI value of one unit of the key."""
        return unit_scale(self.key)


def _unit(k: int, sign: float = 1.0) -> tuple[float, ...]:
    c = [0.0] * 6
    c[k] = sign
    return tuple(c)


def base_parameters(keys: Sequence[str] = BASE_KEYS) -> tuple[CalibrationParameter, ...]:
    """The six base-placement parameters on the free-flyer root, SPEC.md's keys by default.

    Args:
        keys: Names for ``d_x, d_y, d_z`` (mm) and ``delta_x, delta_y, delta_z`` (deg).
    """
    return tuple(CalibrationParameter(key, "base", "", _unit(k)) for k, key in enumerate(keys))


def placement_parameters(
    target_kind: str, target_name: str, keys: Sequence[str]
) -> tuple[CalibrationParameter, ...]:
    """Six parameters ``[d_x, d_y, d_z, delta_x, delta_y, delta_z]`` on one placement."""
    return tuple(
        CalibrationParameter(key, target_kind, target_name, _unit(k)) for k, key in enumerate(keys)
    )


_AXIS_OF_JOINT = {"RX": 3, "RY": 4, "RZ": 5, "PX": 0, "PY": 1, "PZ": 2}


def joint_offset(robot: RobotModel, key: str, joint: str) -> CalibrationParameter:
    """A joint offset (true reading = recorded + offset) as a placement error of the joint.

    Args:
        robot: The model holding the joint.
        key: Parameter name (``theta1_off_deg``).
        joint: Joint name; its axis must be a frame axis (revolute or prismatic x, y, z).

    Raises:
        UnknownNameError: No such joint.
        InvalidInputError: The joint's axis is not one of its frame's axes.
    """
    jid = robot.joint_id(joint)
    shortname = robot.model.joints[jid].shortname()
    kind = shortname.replace("JointModel", "")
    axis = _AXIS_OF_JOINT.get(kind)
    if axis is None:
        raise InvalidInputError(
            f"joint {joint!r} is a {shortname}; an offset needs a revolute or prismatic joint "
            "about an axis of its frame (RX, RY, RZ, PX, PY, PZ)"
        )
    if axis < 3:
        rotation = robot.model.jointPlacements[jid].rotation
        return CalibrationParameter(key, "joint", joint, (*rotation[:, axis], 0.0, 0.0, 0.0))
    return CalibrationParameter(key, "joint", joint, _unit(axis))


def delta_parameters(robot: RobotModel, legs: int = 3) -> tuple[CalibrationParameter, ...]:
    """Every parameter the Delta model offers, SPEC.md's keys first.

    The SPEC.md keys (base, offsets, sensor) are followed by the geometric parameters of each
    leg ``i``: ``base{i}_radius_mm``, ``arm{i}_length_mm``, ``forearm{i}_length_mm`` and
    ``plate{i}_radius_mm``.
    """
    params = list(base_parameters())
    params += [joint_offset(robot, OFFSET_KEYS[i], f"motor_{i + 1}") for i in range(legs)]
    params += placement_parameters("frame", "laser", SENSOR_KEYS)
    for i in range(1, legs + 1):
        motor = robot.model.jointPlacements[robot.joint_id(f"motor_{i}")]
        radial = motor.translation / max(np.linalg.norm(motor.translation), 1e-12)
        plate_joint = robot.model.frames[robot.frame_id(f"plate_joint_{i}")].placement
        plate_radial = plate_joint.translation / max(np.linalg.norm(plate_joint.translation), 1e-12)
        params += [
            CalibrationParameter(f"base{i}_radius_mm", "joint", f"motor_{i}", (*radial, 0, 0, 0)),
            CalibrationParameter(f"arm{i}_length_mm", "joint", f"elbow_a_{i}", _unit(0)),
            CalibrationParameter(f"forearm{i}_length_mm", "frame", f"rod_end_{i}", _unit(2, -1.0)),
            CalibrationParameter(
                f"plate{i}_radius_mm", "frame", f"plate_joint_{i}", (*plate_radial, 0, 0, 0)
            ),
        ]
    return tuple(params)


class ParameterSet:
    """An ordered set of calibration parameters with lookup by key.

    Args:
        parameters: The parameters; keys must be unique.
    """

    def __init__(self, parameters: Iterable[CalibrationParameter]) -> None:
        self._parameters = tuple(parameters)
        self._index = {p.key: i for i, p in enumerate(self._parameters)}
        if len(self._index) != len(self._parameters):
            raise InvalidInputError("calibration parameter keys repeat")

    def __len__(self) -> int:
        return len(self._parameters)

    def __iter__(self):
        return iter(self._parameters)

    def __contains__(self, key: object) -> bool:
        return key in self._index

    @property
    def keys(self) -> tuple[str, ...]:
        """Parameter keys in order."""
        return tuple(self._index)

    def __getitem__(self, key: str) -> CalibrationParameter:
        try:
            return self._parameters[self._index[key]]
        except KeyError:
            raise UnknownNameError("parameter", key, self.keys) from None

    def check(self, values: Mapping[str, float], where: str = "") -> dict[str, float]:
        """Validate a mapping of values: known keys, finite numbers. Returns a float copy."""
        out = {}
        for key, value in values.items():
            if key not in self._index:
                raise UnknownNameError("parameter", key, self.keys, where)
            value = float(value)
            if not math.isfinite(value):
                raise InvalidInputError(f"{where + ': ' if where else ''}parameter {key} is {value}")
            out[key] = value
        return out
