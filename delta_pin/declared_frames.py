"""Frames the URDF lacks: a marker glued on a link, a tracker or a camera of unknown placement.

A declared frame hangs from a parent, a frame of the model (a link, a joint, another declared
frame) or the world, at a nominal placement in the parent's frame: a position, then a rotation
``Rz Ry Rx`` (the URDF's roll-pitch-yaw). :func:`with_declared_frames` adds them to a robot as
Pinocchio frames, so every kinematic query (points, Jacobians, the tree evaluator) sees them.

Their six placement errors (``<name>_px_mm`` ... ``<name>_rz_deg``) are in the parent's nominal
frame, and a declared frame follows its parent: the kinematics composes its placement with the
parent frame's current one, so a marker on ``tool0`` moves with ``tool0``'s own identified error
(:class:`~delta_pin.closed_chain.ClosedChainKinematics`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from .errors import InvalidInputError, UnknownNameError
from .robot_model import RobotModel

__all__ = ["WORLD", "DeclaredFrame", "with_declared_frames"]

#: The parent (or observer) name of the world, the frame the robot's base is placed in.
WORLD = "world"


@dataclass(frozen=True)
class DeclaredFrame:
    """A frame added to the robot.

    Attributes:
        name: Its name (must not be a frame of the model already).
        parent: A frame of the model, another declared frame, or :data:`WORLD`.
        position: Nominal origin in the parent's frame, in [m].
        rpy: Nominal roll, pitch, yaw in the parent's frame, in [rad] (``Rz Ry Rx``).
    """

    name: str
    parent: str
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def placement(self) -> pin.SE3:
        """Nominal placement in the parent's frame."""
        return pin.SE3(pin.rpy.rpyToMatrix(*map(float, self.rpy)), np.array(self.position, dtype=float))


def _in_order(frames: Sequence[DeclaredFrame], known: set[str]) -> list[DeclaredFrame]:
    """The frames, each after its parent; refuses a parent nobody has and a cycle."""
    by_name: dict[str, DeclaredFrame] = {}
    for frame in frames:
        if frame.name in known or frame.name == WORLD:
            raise InvalidInputError(f"declared frame {frame.name!r} is already a frame of the robot; choose another name")
        if frame.name in by_name:
            raise InvalidInputError(f"declared frame {frame.name!r} is declared twice")
        by_name[frame.name] = frame
    ordered: list[DeclaredFrame] = []
    placed = set(known) | {WORLD}
    pending = list(frames)
    while pending:
        ready = [f for f in pending if f.parent in placed]
        if not ready:
            stuck = pending[0]
            if stuck.parent not in by_name:
                raise UnknownNameError(
                    "parent frame", stuck.parent, (WORLD, *sorted(known), *by_name), f"declared frame {stuck.name!r}"
                )
            cycle = [stuck.name]
            while by_name[cycle[-1]].parent not in cycle:
                cycle.append(by_name[cycle[-1]].parent)
            cycle.append(by_name[cycle[-1]].parent)
            raise InvalidInputError(f"declared frames form a cycle: {' -> '.join(cycle)}")
        for frame in ready:
            ordered.append(frame)
            placed.add(frame.name)
            pending.remove(frame)
    return ordered


def with_declared_frames(robot: RobotModel, frames: Sequence[DeclaredFrame]) -> RobotModel:
    """The robot with frames added (none: the robot itself).

    Each becomes an operational frame of the Pinocchio model on its parent's joint (the universe
    for :data:`WORLD`), at the parent's placement times its own.

    Raises:
        UnknownNameError: A parent that is neither a frame, a declared frame nor the world.
        InvalidInputError: A name already taken, declared twice, or a cycle of declared frames.
    """
    if not frames:
        return robot
    model = pin.Model(robot.model)
    ordered = _in_order(frames, set(robot.frame_names))
    for frame in ordered:
        if frame.parent == WORLD:
            joint, above, parent_id = 0, pin.SE3.Identity(), 0
        else:
            parent_id = model.getFrameId(frame.parent)
            joint, above = model.frames[parent_id].parentJoint, model.frames[parent_id].placement
        model.addFrame(pin.Frame(frame.name, joint, parent_id, above * frame.placement, pin.FrameType.OP_FRAME))
    return replace(robot, model=model, declared_frames=(*robot.declared_frames, *ordered))
