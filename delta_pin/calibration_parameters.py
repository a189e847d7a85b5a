"""Named calibration parameters mapped onto a Pinocchio model's placements.

Every parameter perturbs one *placement* of the model: the free-flyer root (the base placement
in the world), a joint placement (joint offsets, arm lengths, motor positions) or a frame
placement (the sensor mounting, the rod ends). A placement holds six error components
``e = [d_x, d_y, d_z, delta_x, delta_y, delta_z]`` and becomes, exactly,

    M(e) = SE3(R0 @ Rz(delta_z) Ry(delta_y) Rx(delta_x), t0 + [d_x, d_y, d_z])

with ``(R0, t0)`` its nominal value; ``d`` is in the parent frame and the rotation acts in the
placement's own frame (URDF's roll-pitch-yaw). Each named parameter adds ``value * coefficients``
to the ``e`` of its placement, so a joint offset is ``e[4] += q_off`` on a joint about y
(``M0 Ry(q_off) Ry(q) = M0 Ry(q + q_off)``), a link length ``e[0] += dl`` on the next joint.

Values are SI inside (m, rad); keys end in ``_mm`` or ``_deg`` and :func:`to_si` /
:func:`from_si` convert at the boundary.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError, UnknownNameError
from .joint_compliance import COMPLIANCE_GROUP, COMPLIANCE_SUFFIXES, compliance_key
from .robot_model import RobotModel

__all__ = [
    "BASE_KEYS",
    "GROUPS",
    "PLACEMENT_SUFFIXES",
    "CalibrationParameter",
    "ParameterSet",
    "base_parameters",
    "expand_keys",
    "from_si",
    "group_keys",
    "joint_offset",
    "offset_key",
    "placement_parameters",
    "robot_parameter",
    "robot_parameters",
    "to_si",
    "unit_direction",
    "unit_scale",
]

BASE_KEYS = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg")
#: Suffixes of the six placement-error keys of a joint or frame ``<name>_px_mm`` ...
PLACEMENT_SUFFIXES = ("px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg")
#: Parameter groups usable wherever keys are listed.
GROUPS = ("base", "offsets", "geometry", "frames", COMPLIANCE_GROUP)

TARGET_KINDS = ("base", "frame", "joint")


def unit_scale(key: str) -> float:
    """SI value of one unit of a key: 1e-3 for ``*_mm``, pi/180 for ``*_deg``, 1 otherwise.

    A joint compliance's key is per unit of load: ``*_deg_per_Nm`` is pi/180 rad per N m,
    ``*_mm_per_N`` 1e-3 m per N.
    """
    if key.endswith("_deg_per_Nm"):
        return math.pi / 180.0
    if key.endswith("_mm_per_N"):
        return 1e-3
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
    """One named parameter and the placement errors it adds.

    Attributes:
        key: Name, ending in its unit (``elbow_joint_off_deg``, ``tool0_px_mm``).
        target_kind: "base" (free-flyer root), "joint" (joint placement) or "frame".
        target_name: Joint or frame name ("" for the base).
        coefficients: Six or nine numbers: ``e += value_si * coefficients`` on the target's
            error ``[d_x, d_y, d_z, delta_x, delta_y, delta_z, rx, ry, rz]``: a translation in
            the parent's nominal frame, a roll-pitch-yaw in the placement's own frame (joint
            offsets, the base) and a roll-pitch-yaw about the parent's nominal axes (generic
            placement keys). Six numbers leave the last three at 0.
        more: Further ``(target_kind, target_name, coefficients)`` the same value acts on, for
            a key that moves several placements at once (all three rods of a linear delta).
    """

    key: str
    target_kind: str
    target_name: str
    coefficients: tuple[float, ...]
    more: tuple[tuple[str, str, tuple[float, ...]], ...] = ()

    def __post_init__(self) -> None:
        for kind, _, coefficients in self.effects_raw:
            if kind not in TARGET_KINDS:
                raise InvalidInputError(
                    f"parameter {self.key!r}: target_kind {kind!r}; valid: {', '.join(TARGET_KINDS)}"
                )
            if len(coefficients) not in (6, 9):
                raise InvalidInputError(f"parameter {self.key!r}: 6 or 9 coefficients needed")

    @property
    def effects_raw(self) -> tuple[tuple[str, str, tuple[float, ...]], ...]:
        return ((self.target_kind, self.target_name, tuple(self.coefficients)), *self.more)

    @functools.cached_property
    def effects(self) -> tuple[tuple[str, str, np.ndarray], ...]:
        """Every ``(target_kind, target_name, coefficients)`` with nine coefficients (read-only).

        Computed once: a fit applies every parameter at every evaluation.
        """
        out = []
        for kind, name, c in self.effects_raw:
            coefficients = np.zeros(9)
            coefficients[:len(c)] = c
            coefficients.flags.writeable = False
            out.append((kind, name, coefficients))
        return tuple(out)

    @property
    def targets(self) -> tuple[tuple[str, str], ...]:
        """The placements the parameter moves."""
        return tuple((kind, name) for kind, name, _ in self.effects_raw)

    @property
    def scale(self) -> float:
        """SI value of one unit of the key."""
        return unit_scale(self.key)


def unit_direction(k: int, sign: float = 1.0) -> tuple[float, ...]:
    """The motion ``(v, w)`` of a placement along one of its six components.

    Args:
        k: Component: 0-2 the translation x, y, z; 3-5 the rotation about x, y, z.
        sign: +1 or -1 (a key that grows along the negative axis).
    """
    c = [0.0] * 6
    c[k] = sign
    return tuple(c)


def base_parameters(keys: Sequence[str] = BASE_KEYS) -> tuple[CalibrationParameter, ...]:
    """The six base-placement parameters on the free-flyer root, the base keys by default.

    Args:
        keys: Names for ``d_x, d_y, d_z`` (mm) and ``delta_x, delta_y, delta_z`` (deg).
    """
    return tuple(CalibrationParameter(key, "base", "", unit_direction(k)) for k, key in enumerate(keys))


def placement_parameters(
    target_kind: str, target_name: str, keys: Sequence[str]
) -> tuple[CalibrationParameter, ...]:
    """Six parameters ``[d_x, d_y, d_z, delta_x, delta_y, delta_z]`` on one placement."""
    return tuple(
        CalibrationParameter(key, target_kind, target_name, unit_direction(k)) for k, key in enumerate(keys)
    )


_AXIS_OF_JOINT = {"RX": 3, "RY": 4, "RZ": 5, "PX": 0, "PY": 1, "PZ": 2}


def _offset_coefficients(robot: RobotModel, joint: str) -> tuple[float, ...]:
    """The placement error of one unit of a joint's reading: along its axis, exactly.

    A prismatic joint moves along ``R0 @ axis`` in its parent's frame, whatever the axis; a
    revolute joint turns about a signed axis of its frame (``+-x``, ``+-y``, ``+-z``), which the
    roll-pitch-yaw error holds exactly (``M0 R(a, q_off) R(a, q) = M0 R(a, q + q_off)``).
    """
    jid = robot.joint_id(joint)
    shortname = robot.model.joints[jid].shortname()
    kind = shortname.replace("JointModel", "")
    axis = _AXIS_OF_JOINT.get(kind)
    if axis is not None:
        if axis < 3:
            rotation = robot.model.jointPlacements[jid].rotation
            return (*rotation[:, axis], 0.0, 0.0, 0.0)
        return unit_direction(axis)
    if kind in ("PrismaticUnaligned", "RevoluteUnaligned"):
        direction = np.asarray(robot.model.joints[jid].extract().axis, dtype=float)
        direction = direction / np.linalg.norm(direction)
        if kind == "PrismaticUnaligned":
            return (*(robot.model.jointPlacements[jid].rotation @ direction), 0.0, 0.0, 0.0)
        along = np.flatnonzero(np.abs(direction) > 1.0 - 1e-12)
        if along.size == 1:
            return unit_direction(3 + int(along[0]), float(np.sign(direction[along[0]])))
        raise InvalidInputError(
            f"joint {joint!r} turns about the oblique axis ({', '.join(f'{v:.6g}' for v in direction)}); an offset "
            "needs an axis along +-x, +-y or +-z of the joint's frame: turn its <origin> so that <axis> is one"
        )
    raise InvalidInputError(
        f"joint {joint!r} is a {shortname}; an offset needs a revolute or prismatic joint with one coordinate"
    )


def joint_offset(robot: RobotModel, key: str, joint: str) -> CalibrationParameter:
    """A joint offset (true reading = recorded + offset) as a placement error of the joint.

    A joint that follows this one (URDF ``<mimic>``, multiplier ``m``) follows its true value:
    the same key moves it by ``m`` times the offset.

    Args:
        robot: The model holding the joint.
        key: Parameter name (``elbow_joint_off_deg``).
        joint: Joint name: prismatic along any axis, or revolute about a signed axis of its frame.

    Raises:
        UnknownNameError: No such joint.
        InvalidInputError: A revolute joint about an oblique axis, or a joint of another kind.
    """
    more = tuple(
        ("joint", mimic.joint, tuple(mimic.multiplier * c for c in _offset_coefficients(robot, mimic.joint)))
        for mimic in robot.mimics if mimic.master == joint
    )
    return CalibrationParameter(key, "joint", joint, _offset_coefficients(robot, joint), more)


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
        # a fit checks its values at every evaluation: known keys and finite floats in one pass of
        # numpy each, the loop below only to name what is wrong (or for values numpy cannot read)
        if values.keys() <= self._index.keys():
            try:
                array = np.fromiter(values.values(), dtype=float, count=len(values))
            except (TypeError, ValueError):
                array = None
            if array is not None and np.isfinite(array).all():
                return dict(zip(values, array.tolist()))
        out = {}
        for key, value in values.items():
            if key not in self._index:
                raise UnknownNameError("parameter", key, self.keys, where)
            value = float(value)
            if not math.isfinite(value):
                raise InvalidInputError(f"{where + ': ' if where else ''}parameter {key} is {value}")
            out[key] = value
        return out


# ------------------------------------------------------------------ keys on any robot
_REVOLUTE = ("RX", "RY", "RZ", "RUBX", "RUBY", "RUBZ", "RevoluteUnaligned", "RevoluteUnboundedUnaligned")
_PRISMATIC = ("PX", "PY", "PZ", "PrismaticUnaligned")


def _joint_kind(robot: RobotModel, joint: str) -> str:
    shortname = robot.model.joints[robot.joint_id(joint)].shortname().replace("JointModel", "")
    if shortname in _REVOLUTE:
        return "revolute"
    if shortname in _PRISMATIC:
        return "prismatic"
    return shortname


def offset_key(robot: RobotModel, joint: str) -> str:
    """The offset key of a joint: ``<joint>_off_deg`` (revolute) or ``<joint>_off_mm``."""
    return f"{joint}_off_mm" if _joint_kind(robot, joint) == "prismatic" else f"{joint}_off_deg"


def _movable_joints(robot: RobotModel) -> tuple[str, ...]:
    first = 2 if robot.free_flyer else 1
    return tuple(robot.model.names[first:])


def group_keys(robot: RobotModel, group: str) -> tuple[str, ...]:
    """The keys of a group: ``base``, ``offsets`` (read joints), ``geometry`` (every movable
    joint's placement), ``frames`` (every declared frame's placement) or ``compliance`` (read
    joints).

    A built-in robot may name its own members of a group (the Delta 4's offsets keep their
    first-part names).
    """
    overrides = dict(robot.groups)
    if group in overrides:
        return tuple(overrides[group])
    if group == "base":
        return BASE_KEYS
    if group == "offsets":
        return tuple(offset_key(robot, joint) for joint in robot.read_joints)
    if group == "geometry":
        return tuple(
            f"{joint}_{suffix}" for joint in _movable_joints(robot) for suffix in PLACEMENT_SUFFIXES
        )
    if group == "frames":
        return tuple(f"{frame.name}_{suffix}" for frame in robot.declared_frames for suffix in PLACEMENT_SUFFIXES)
    if group == COMPLIANCE_GROUP:
        return tuple(compliance_key(robot, joint) for joint in robot.read_joints)
    raise UnknownNameError("parameter group", group, (*GROUPS, *overrides), robot.source)


def expand_keys(robot: RobotModel, items: Iterable[str]) -> tuple[str, ...]:
    """Keys and groups expanded in order, each key once."""
    keys: list[str] = []
    for item in items:
        keys += group_keys(robot, item) if item in GROUPS or item in dict(robot.groups) else [item]
    return tuple(dict.fromkeys(keys))


def _placement_target(robot: RobotModel, name: str, key: str) -> tuple[str, str]:
    if name in dict(robot.held):
        # locked out of the model: its frame is fixed, and moving it would not move what hangs below
        raise InvalidInputError(f"key {key}: joint {name!r} is held, not in the model; read it (actuated) "
                                "to calibrate its placement")
    if name in _movable_joints(robot):
        return "joint", name
    if robot.model.existFrame(name):
        return "frame", name
    raise UnknownNameError(
        "joint or frame", name, (*_movable_joints(robot), *robot.frame_names), f"key {key}"
    )


def robot_parameter(robot: RobotModel, key: str) -> CalibrationParameter:
    """The parameter a key names on a robot.

    Recognised, in order: the robot's own named keys (built-in models), the base keys, joint
    offsets ``<joint>_off_deg`` / ``<joint>_off_mm`` (true value = recorded + offset), and the
    placement errors ``<name>_px_mm <name>_py_mm <name>_pz_mm <name>_rx_deg <name>_ry_deg
    <name>_rz_deg`` of a joint (moves everything below it) or a frame (moves that frame only):
    a translation, then a rotation ``Rz(rz) Ry(ry) Rx(rx)``, both in the parent's nominal frame.

    Raises:
        UnknownNameError: The key names no parameter of this robot (lists the valid forms).
        InvalidInputError: An offset key whose unit does not fit the joint.
    """
    for parameter in robot.named_parameters:
        if parameter.key == key:
            return parameter
    if key in BASE_KEYS:
        if not robot.free_flyer:
            raise InvalidInputError(f"key {key}: the base keys need a free-flyer root")
        return base_parameters()[BASE_KEYS.index(key)]
    for unit in ("deg", "mm"):
        suffix = f"_off_{unit}"
        if key.endswith(suffix):
            joint = key[: -len(suffix)]
            if joint in dict(robot.held):
                raise InvalidInputError(f"key {key}: joint {joint!r} is held, not read; only a read joint "
                                        "(actuated) takes an offset")
            if joint not in robot.joint_names:
                break
            expected = offset_key(robot, joint)
            if expected != key:
                raise InvalidInputError(f"key {key}: joint {joint!r} takes {expected}")
            return joint_offset(robot, key, joint)
    for component, suffix in enumerate(PLACEMENT_SUFFIXES):
        if key.endswith("_" + suffix):
            kind, name = _placement_target(robot, key[: -len(suffix) - 1], key)
            coefficients = [0.0] * 9
            coefficients[component if component < 3 else component + 3] = 1.0
            return CalibrationParameter(key, kind, name, tuple(coefficients))
    valid = (
        *(p.key for p in robot.named_parameters), *BASE_KEYS, "<joint>_off_deg", "<joint>_off_mm",
        *(f"<joint or frame>_{s}" for s in PLACEMENT_SUFFIXES),
        *(f"<joint>_{s}" for s in COMPLIANCE_SUFFIXES), *GROUPS,
    )
    raise UnknownNameError("parameter key", key, valid, robot.source)


def robot_parameters(robot: RobotModel, keys: Iterable[str]) -> ParameterSet:
    """The parameter set of keys and groups on a robot (groups expanded, each key once)."""
    return ParameterSet(robot_parameter(robot, key) for key in expand_keys(robot, keys))
