"""A robot as Pinocchio sees it: the open tree, its visual geometry, its loops and motors.

The core loads a URDF file, or a :class:`BuiltinRobot` record (a robot whose URDF is written by
code, with keys of its own); the built-in robots themselves live in :mod:`delta_pin.robots`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pinocchio as pin

from .errors import ModelFileError, UnknownNameError
from .joint_roles import MimicJoint, follow_mimics, one_coordinate_urdf, parse_mimics
from .loop_closure import LoopClosure, parse_robot_extensions
from .sidecar_loops import apply_sidecar, read_sidecar

__all__ = ["BuiltinRobot", "RobotModel", "UrdfVisuals", "load_robot", "load_robot_file"]


@dataclass(frozen=True)
class UrdfVisuals:
    """A URDF's visual geometry, read when first drawn: its meshes cost more than the model
    (half a second for a UR10), and calibration needs none of them.

    Attributes:
        model: The model the geometry hangs on (the URDF's, before any joint is held).
        xml: The URDF text Pinocchio reads.
        package_dirs: Folders ``package://`` mesh paths resolve under.
        held: Joint ids locked out of ``model`` and the configuration they are held at, or None.
    """

    model: pin.Model
    xml: str
    package_dirs: tuple[str, ...] = ()
    held: tuple[tuple[int, ...], Any] | None = None

    def build(self) -> pin.GeometryModel:
        """The geometry model; an empty one when the meshes cannot be found (a URDF copied
        without its package: the viewer then draws the frames only)."""
        try:
            visual = (
                pin.buildGeomFromUrdfString(
                    self.model, self.xml, pin.GeometryType.VISUAL, package_dirs=list(self.package_dirs)
                )
                if self.package_dirs
                else pin.buildGeomFromUrdfString(self.model, self.xml, pin.GeometryType.VISUAL)
            )
        except (RuntimeError, ValueError):
            visual = pin.GeometryModel()
        if self.held is not None:
            ids, q = self.held
            visual = pin.buildReducedModel(self.model, visual, list(ids), q)[1]
        return visual

    def held_at(self, model: pin.Model, ids: Sequence[int], q: Any) -> UrdfVisuals | pin.GeometryModel:
        """This geometry with the joints ``ids`` of ``model`` locked at ``q``
        (``pin.buildReducedModel``), still unread when it can be."""
        if self.held is None:
            return replace(self, held=(tuple(ids), q))
        return pin.buildReducedModel(model, self.build(), list(ids), q)[1]


@dataclass(frozen=True)
class RobotModel:
    """A Pinocchio model whose root is a free-flyer (the base placement) plus its loops.

    Attributes:
        name: Robot name.
        model: The open tree; joint 1 is the free-flyer ``root_joint`` when ``free_flyer``.
        visuals: Its visual geometry: a ``pin.GeometryModel``, or a :class:`UrdfVisuals` read on
            first use of :attr:`visual_model`.
        loops: The loop closures that make the tree a closed chain.
        actuated_joints: Joints the kinematics takes readings of: the read ones, then those
            that follow a read one (``mimics``); the others (root aside) are passive.
        free_flyer: Whether the root joint is a free-flyer carrying the base placement.
        source: Where the model came from (file path or built-in name).
        urdf: The URDF text, loop closures included.
        named_parameters: The robot's own parameter keys (built-in models), as
            :class:`~delta_pin.calibration_parameters.CalibrationParameter`.
        groups: ``(group, keys)`` pairs that replace or add parameter groups.
        home: ``(joint, value)`` pairs, SI, near which the loops close (built-in robots whose
            zero configuration is not assembled); the kinematics' assembly starts there.
        declared_frames: Frames added to the URDF's, each after its parent
            (:func:`~delta_pin.declared_frames.with_declared_frames`).
        mimics: The actuated joints that follow a read one (URDF ``<mimic>``), last in
            ``actuated_joints``: their readings are computed, never given
            (:func:`~delta_pin.joint_roles.actuated_readings`).
        held: ``(joint, value)`` pairs, SI: the joints locked out of ``model`` at a value
            (:func:`~delta_pin.joint_roles.select_joints`); ``urdf`` still has them.
    """

    name: str
    model: pin.Model
    visuals: Any = field(repr=False, compare=False)
    loops: tuple[LoopClosure, ...]
    actuated_joints: tuple[str, ...]
    free_flyer: bool
    source: str
    urdf: str
    named_parameters: tuple[Any, ...] = ()
    groups: tuple[tuple[str, tuple[str, ...]], ...] = ()
    home: tuple[tuple[str, float], ...] = ()
    declared_frames: tuple[Any, ...] = ()
    mimics: tuple[MimicJoint, ...] = ()
    held: tuple[tuple[str, float], ...] = ()

    @property
    def visual_model(self) -> pin.GeometryModel:
        """Visual geometry of the tree (read from the URDF's meshes the first time it is asked for)."""
        built = self.__dict__.get("_visual_model")
        if built is None:
            built = self.visuals.build() if isinstance(self.visuals, UrdfVisuals) else self.visuals
            object.__setattr__(self, "_visual_model", built)
        return built

    def frame_id(self, name: str) -> int:
        """Index of a frame by name; raises :class:`UnknownNameError` listing the valid ones."""
        if not self.model.existFrame(name):
            raise UnknownNameError("frame", name, self.frame_names, self.source)
        return self.model.getFrameId(name)

    def joint_id(self, name: str) -> int:
        """Index of a joint by name; raises :class:`UnknownNameError` listing the valid ones."""
        if not self.model.existJointName(name):
            raise UnknownNameError("joint", name, self.joint_names, self.source)
        return self.model.getJointId(name)

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of all frames, in model order, without duplicates."""
        return tuple(dict.fromkeys(frame.name for frame in self.model.frames))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the joints, the universe excluded."""
        return tuple(self.model.names[1:])

    @property
    def read_joints(self) -> tuple[str, ...]:
        """The actuated joints whose readings are given: ``actuated_joints`` but the mimic ones."""
        following = {m.joint for m in self.mimics}
        return tuple(j for j in self.actuated_joints if j not in following)


@dataclass(frozen=True)
class BuiltinRobot:
    """A robot the loader knows by name.

    Attributes:
        name: The robot's name (``source`` of the models loaded from it).
        description: One line for listings.
        urdf: ``geometry record or None -> URDF text`` (loops and actuated joints declared).
        parameters: ``RobotModel -> CalibrationParameter tuple``: the robot's own keys.
        groups: ``(group, keys)`` pairs that replace or add parameter groups.
        home: ``geometry record or None -> (joint, value) pairs`` (SI) near which the loops
            close, for a robot whose zero configuration is not assembled.
        geometry_keys: The keys a project file may give for the robot's own nominal dimensions,
            units in their names (``rod_mm``, ``tower_azimuth_deg``); empty: none.
        geometry_from: ``{key: number or list of numbers, boundary units} -> geometry record``,
            keys absent taking the nominal values; raises
            :class:`~delta_pin.errors.InvalidInputError` for dimensions that do not make a robot.
    """

    name: str
    description: str
    urdf: Callable[[Any], str]
    parameters: Callable[[Any], tuple]
    groups: tuple[tuple[str, tuple[str, ...]], ...] = ()
    home: Callable[[Any], tuple] | None = None
    geometry_keys: tuple[str, ...] = ()
    geometry_from: Callable[[Mapping[str, Any]], Any] | None = None


def _build(xml: str, source: str, free_flyer: bool, package_dirs: list[str]) -> RobotModel:
    loops, actuated = parse_robot_extensions(xml, source)
    mimics = parse_mimics(xml, source)
    # Pinocchio's own text: continuous joints with one coordinate; ``urdf`` keeps the file's
    pin_xml = one_coordinate_urdf(xml)
    try:
        if free_flyer:
            model = pin.buildModelFromXML(pin_xml, pin.JointModelFreeFlyer())
        else:
            model = pin.buildModelFromXML(pin_xml)
    except (RuntimeError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ModelFileError(f"{source}: cannot build the model: {first}") from err
    robot = RobotModel(
        name=model.name,
        model=model,
        visuals=UrdfVisuals(model.copy(), pin_xml, tuple(package_dirs or ())),
        loops=loops,
        actuated_joints=actuated,
        free_flyer=free_flyer,
        source=source,
        urdf=xml,
    )
    for loop in loops:
        for frame in (loop.frame1, loop.frame2):
            if not model.existFrame(frame):
                raise ModelFileError(
                    f"{source}: loop_closure {loop.name!r} names frame {frame!r}, which the "
                    f"model lacks; valid: {', '.join(robot.frame_names)}"
                )
    for joint in actuated:
        if not model.existJointName(joint):
            raise ModelFileError(
                f"{source}: actuated_joint {joint!r} is not a joint; valid: "
                f"{', '.join(robot.joint_names)}"
            )
    if not actuated:
        first = 2 if free_flyer else 1
        robot = replace(robot, actuated_joints=tuple(model.names[first:]))
    return follow_mimics(robot, mimics) if mimics else robot


def load_robot_file(
    source: str | Path | BuiltinRobot,
    *,
    free_flyer: bool = True,
    geometry: Any = None,
    package_dirs: list[str] | None = None,
    loops: str | Path | None = None,
    known_names: Sequence[str] = (),
) -> RobotModel:
    """Load a URDF file with loop closures, or a built-in robot's record.

    Args:
        source: The path of a URDF file, or a :class:`BuiltinRobot`.
        free_flyer: Give the model a free-flyer root that carries the base placement.
        geometry: Dimensions for a built-in robot (its geometry record; default: nominal).
        package_dirs: Where ``package://`` mesh paths are resolved.
        loops: A ``robot.yaml`` sidecar (Gepetto's example-parallel-robots format) declaring
            the loops, the actuated joints and joint replacements of a URDF file without
            ``<loop_closure>`` elements; see :mod:`delta_pin.sidecar_loops`.
        known_names: Robot names the caller also takes, listed when the file does not exist.

    Returns:
        The robot. Without ``<actuated_joint>`` elements, every joint but the root is actuated;
        a ``<mimic>`` joint of an actuated one follows it (it is actuated, last, without a
        reading of its own); a ``continuous`` joint is a revolute one without limits.

    Raises:
        ModelFileError: Unreadable file, or a loop naming a frame the model lacks.
    """
    if isinstance(source, BuiltinRobot):
        if loops is not None:
            raise ModelFileError(f"{source.name}: a built-in robot declares its own loops; no sidecar")
        robot = _build(source.urdf(geometry), source.name, free_flyer, package_dirs or [])
        return replace(
            robot, named_parameters=tuple(source.parameters(robot)), groups=tuple(source.groups),
            home=tuple(source.home(geometry)) if source.home is not None else (),
        )
    path = Path(source)
    if not path.is_file():
        names = f" (built-in robots: {', '.join(known_names)})" if known_names else ""
        raise ModelFileError(f"{path}: no such file{names}")
    try:
        xml = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ModelFileError(f"{path}: cannot read: {err}") from err
    if loops is not None:
        xml = apply_sidecar(xml, read_sidecar(loops), str(path))
    # package://NAME/... resolves against a folder holding NAME: the file's and its ancestors'
    default_dirs = [str(folder) for folder in (path.parent, *path.parent.parents)]
    return _build(xml, str(path), free_flyer, package_dirs or default_dirs)


def load_robot(
    source: str | Path | BuiltinRobot,
    *,
    free_flyer: bool = True,
    geometry: Any = None,
    package_dirs: list[str] | None = None,
    loops: str | Path | None = None,
) -> RobotModel:
    """Load a URDF file with loop closures, or a built-in robot's record.

    The same as :func:`load_robot_file`. A name the core once knew (a built-in robot's) still loads,
    with a :class:`DeprecationWarning`: names are :func:`delta_pin.robots.load_robot`'s.
    """
    if isinstance(source, str) and not Path(source).is_file():
        from ._moved import former_builtin

        source = former_builtin(source) or source
    return load_robot_file(
        source, free_flyer=free_flyer, geometry=geometry, package_dirs=package_dirs, loops=loops,
    )
