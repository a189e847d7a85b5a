"""The joints of a URDF robot as its data see them: read, following another, held or passive.

Pinocchio builds every movable joint of a URDF as a coordinate; a real robot's files read only
some of them (a mobile manipulator's hold its arm's readings, not its wheels' nor its fingers').
:func:`select_joints` sorts the movable joints of a :class:`~delta_pin.robot_model.RobotModel`:

- *read*: the joints named as actuated; the files hold their readings;
- *following*: a joint with a URDF ``<mimic joint= multiplier= offset=>`` whose master is read:
  ``q = multiplier * q_master + offset``, computed from the master's reading
  (:func:`actuated_readings`); it is actuated for the kinematics but has no reading of its own;
- *passive*: a joint inside a loop (exactly one of a loop's two frames below it): the loops solve it;
- *held*: every other, locked at a value out of the model by ``pin.buildReducedModel`` (a mimic
  of a held master at ``multiplier * hold + offset``), so the model the fit sees has only the
  joints that move.

:func:`one_coordinate_urdf` also gives a ``continuous`` joint (which Pinocchio builds as a
cos/sin pair, two coordinates) one coordinate: it is built as a revolute joint without limits.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from lxml import etree

from .errors import JointRoleError, ModelFileError

if TYPE_CHECKING:
    from .robot_model import RobotModel

__all__ = [
    "MimicJoint", "actuated_readings", "follow_mimics", "movable_joints", "one_coordinate_urdf", "parse_mimics",
    "select_joints",
]

#: The widest limit a double holds: a continuous joint turns without one.
_UNLIMITED = f"{np.finfo(float).max:.17g}"


@dataclass(frozen=True)
class MimicJoint:
    """A joint that follows another: ``q = multiplier * q_master + offset``.

    Attributes:
        joint: The following joint.
        master: The joint it follows (a joint that follows no other).
        multiplier: Its motion per unit of the master's.
        offset: Its value when the master is at 0, SI (rad or m).
    """

    joint: str
    master: str
    multiplier: float = 1.0
    offset: float = 0.0


def parse_mimics(xml: str | bytes, source: str) -> tuple[MimicJoint, ...]:
    """The ``<mimic>`` elements of a URDF, each following the joint at the end of its chain.

    A mimic of a mimic is composed (``q_a = m1 q_b + o1``, ``q_b = m2 q_c + o2`` gives
    ``q_a = m1 m2 q_c + m1 o2 + o1``).

    Raises:
        ModelFileError: A ``<mimic>`` without ``joint``, a multiplier or offset that is not a
            finite number, a master that is no joint of the URDF, or mimics that follow each
            other in a cycle.
    """
    root = etree.fromstring(xml.encode() if isinstance(xml, str) else xml)
    joints = {j.get("name") for j in root.findall("joint")}
    declared: dict[str, tuple[str, float, float]] = {}
    for joint in root.findall("joint"):
        mimic = joint.find("mimic")
        if mimic is None:
            continue
        name, master = joint.get("name"), mimic.get("joint")
        where = f"{source}:{mimic.sourceline}: joint {name!r}: <mimic>"
        if not master:
            raise ModelFileError(f"{where} lacks 'joint'")
        if master not in joints:
            raise ModelFileError(f"{where} follows {master!r}, which is no joint of the file")
        numbers = []
        for attribute, default in (("multiplier", 1.0), ("offset", 0.0)):
            text = mimic.get(attribute)
            try:
                value = default if text is None else float(text)
            except ValueError:
                raise ModelFileError(f"{where} {attribute} {text!r} is not a number") from None
            if not math.isfinite(value):
                raise ModelFileError(f"{where} {attribute} {text!r} is not finite")
            numbers.append(value)
        declared[name] = (master, numbers[0], numbers[1])
    out = []
    for name in declared:
        master, multiplier, offset = declared[name]
        seen = [name]
        while master in declared:
            if master in seen:
                raise ModelFileError(f"{source}: mimic joints follow each other in a cycle: {' -> '.join(seen)}")
            seen.append(master)
            master, m, o = declared[master]
            multiplier, offset = multiplier * m, multiplier * o + offset
        out.append(MimicJoint(name, master, multiplier, offset))
    return tuple(out)


def one_coordinate_urdf(xml: str) -> str:
    """The URDF text with every ``continuous`` joint made a revolute joint without limits.

    Pinocchio builds a continuous joint with two coordinates (cos, sin); as a revolute joint it
    has one, the angle, read in degrees like any other revolute joint's, any number of turns.
    Text without a continuous joint is returned as it is.
    """
    if "continuous" not in xml:
        return xml
    root = etree.fromstring(xml.encode())
    changed = False
    for joint in root.findall("joint"):
        if joint.get("type") != "continuous":
            continue
        changed = True
        joint.set("type", "revolute")
        limit = joint.find("limit")
        if limit is None:
            limit = etree.SubElement(joint, "limit")
        limit.set("lower", f"-{_UNLIMITED}")
        limit.set("upper", _UNLIMITED)
        for attribute in ("effort", "velocity"):
            if limit.get(attribute) is None:
                limit.set(attribute, _UNLIMITED)
    if not changed:
        return xml
    return etree.tostring(root, encoding="unicode")


def movable_joints(robot: RobotModel) -> tuple[str, ...]:
    """The joints with a coordinate, in model order: every joint but the free-flyer root."""
    first = 2 if robot.free_flyer else 1
    return tuple(robot.model.names[first:])


def follow_mimics(robot: RobotModel, mimics: Sequence[MimicJoint]) -> RobotModel:
    """The robot whose mimic joints of a read master follow it (actuated, after the read joints)."""
    movable = set(movable_joints(robot))
    read = [j for j in robot.actuated_joints if j not in {m.joint for m in robot.mimics}]
    followers = tuple(m for m in mimics if m.joint in movable and m.master in read and m.joint != m.master)
    names = {m.joint for m in followers}
    read = [j for j in read if j not in names]
    return replace(robot, actuated_joints=(*read, *(m.joint for m in followers)), mimics=followers)


def _closest_first(name: str, valid: Sequence[str]) -> str:
    return ", ".join(difflib.get_close_matches(name, valid, n=len(valid), cutoff=0.0))


def _loop_joints(robot: RobotModel) -> dict[str, str]:
    """``{joint: loop name}`` of the joints inside a loop: exactly one of its frames below them."""
    model = robot.model
    inside: dict[str, str] = {}
    for loop in robot.loops:
        anchors = [model.frames[model.getFrameId(f)].parentJoint for f in (loop.frame1, loop.frame2)]
        for name in movable_joints(robot):
            below = set(model.subtrees[model.getJointId(name)])
            if (anchors[0] in below) != (anchors[1] in below):
                inside.setdefault(name, loop.name)
    return inside


def select_joints(
    robot: RobotModel, actuated: Sequence[str] | None = None, hold: Mapping[str, float] | None = None,
) -> RobotModel:
    """The robot with the joints its data read, the others held out of the model or passive.

    Args:
        robot: The robot as loaded (every movable joint in its model).
        actuated: The joints the data read, in the order the readings are given; None: the
            robot's own (every movable joint, or the URDF's ``<actuated_joint>`` elements)
            but those named in ``hold``.
        hold: ``{joint: value}`` the joints held, SI (rad for revolute and continuous joints, m
            for prismatic ones). With ``actuated`` given, every movable joint neither read, nor
            following a read one, nor inside a loop is held, at 0 unless named here.

    Returns:
        The robot on the reduced model (its ``held`` the joints locked and their values),
        ``actuated_joints`` the read joints then the mimic joints following them.

    Raises:
        JointRoleError: A joint of ``actuated`` or ``hold`` unknown (the valid ones listed,
            closest first), named twice, both read and held, a mimic joint (it follows its
            master), or inside a loop (``hold``); a held value that is not a finite number.
    """
    hold = dict(hold or {})
    movable = movable_joints(robot)
    mimics = {m.joint: m for m in parse_mimics(robot.urdf, robot.source) if m.joint in movable and m.master in movable}
    inside = _loop_joints(robot)
    for key, names in (("actuated", list(actuated or ())), ("hold", list(hold))):
        for index, name in enumerate(names):
            if name not in movable:
                kind = "no joint" if name not in robot.joint_names else "not a movable joint"
                valid = [j for j in movable if j not in mimics]
                raise JointRoleError(key, name, f"{name!r} is {kind} of {robot.name}; valid (closest first): "
                                     f"{_closest_first(name, valid)}")
            if name in names[:index]:
                raise JointRoleError(key, name, f"{name!r} is named twice")
            if name in mimics:
                master = mimics[name].master
                raise JointRoleError(key, name, f"{name!r} follows {master!r} (its URDF <mimic>) and has no value "
                                     f"of its own; name {master!r} instead")
    for name, value in hold.items():
        if actuated is not None and name in actuated:
            raise JointRoleError("hold", name, f"{name!r} is also in actuated: a joint is either read or held")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise JointRoleError("hold", name, f"{name!r} = {value!r}: must be a finite number")
    current_followers = {m.joint for m in robot.mimics}
    own = [j for j in robot.actuated_joints if j not in current_followers]
    read = list(actuated) if actuated is not None else [j for j in own if j not in hold]
    held: dict[str, float] = {}
    for name in movable:
        if name in read or name in mimics:
            continue
        if name in inside and (actuated is not None or name not in own):
            if name in hold:
                raise JointRoleError("hold", name, f"{name!r} is inside loop {inside[name]!r}: the loops solve it, "
                                     "it cannot be held")
            continue
        if name in hold or actuated is not None:
            held[name] = float(hold.get(name, 0.0))
    for name, mimic in mimics.items():
        if mimic.master in held:
            held[name] = mimic.multiplier * held[mimic.master] + mimic.offset
    selected = replace(robot, actuated_joints=tuple(read), mimics=())
    selected = follow_mimics(selected, [m for m in mimics.values() if m.master in read])
    if not held:
        return selected
    model = robot.model
    ids = [model.getJointId(name) for name in movable if name in held]
    q = pin.neutral(model)
    for jid in ids:
        q[model.joints[jid].idx_q] = held[model.names[jid]]
    reduced = pin.buildReducedModel(model, ids, q)
    visuals = robot.visuals
    # a geometry still unread (a URDF's meshes) is read reduced when first drawn
    visuals = (visuals.held_at(model, ids, q) if hasattr(visuals, "held_at")
               else pin.buildReducedModel(model, visuals, ids, q)[1])
    return replace(
        selected, model=reduced, visuals=visuals,
        held=(*robot.held, *((model.names[j], held[model.names[j]]) for j in ids)),
        home=tuple((joint, value) for joint, value in robot.home if joint not in held),
    )


def actuated_readings(robot: RobotModel, read: np.ndarray) -> np.ndarray:
    """The readings of every actuated joint from those of the read joints: the mimic joints'
    computed from their masters'.

    Args:
        robot: The robot (its ``read_joints`` then its mimic joints make ``actuated_joints``).
        read: (N, n_read) or (n_read,) readings of ``robot.read_joints``, SI.

    Returns:
        (N, n_act) or (n_act,) readings of ``robot.actuated_joints``, SI (a new array).
    """
    read = np.asarray(read, dtype=float)
    if not robot.mimics:
        return read.copy()
    names = robot.read_joints
    flat = read.reshape(-1, len(names))
    following = np.column_stack([m.multiplier * flat[:, names.index(m.master)] + m.offset for m in robot.mimics])
    out = np.hstack([flat, following])
    return out.reshape(-1) if read.ndim == 1 else out
