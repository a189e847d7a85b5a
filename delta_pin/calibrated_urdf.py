"""A URDF of the robot with identified parameters written into its joint and link origins."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from lxml import etree

from .closed_chain import ClosedChainKinematics
from .errors import ModelFileError

__all__ = ["calibrated_urdf"]


def _set_origin(joint: etree._Element, placement: pin.SE3) -> None:
    origin = joint.find("origin")
    if origin is None:
        origin = etree.SubElement(joint, "origin")
    rpy = pin.rpy.matrixToRpy(placement.rotation)
    origin.set("xyz", " ".join(f"{v:.17g}" for v in placement.translation))
    origin.set("rpy", " ".join(f"{v:.17g}" for v in rpy))


def _compose_origin(element: etree._Element, placement: pin.SE3) -> None:
    """Pre-multiply an element's ``<origin>`` (joint, visual, collision, inertial) by a placement."""
    origin = element.find("origin")
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0.0] * 3
    rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0.0] * 3
    local = pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))
    _set_origin(element, placement * local)


def _add_declared_frames(root: etree._Element, kinematics: ClosedChainKinematics, world: str) -> None:
    """Each declared frame as a link on a fixed joint ``<name>_mount`` from its parent's link, at its
    current placement (a frame fixed to the world hangs from the link ``world``)."""
    model = kinematics.model
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {link.get("name") for link in root.findall("link")}
    for frame in kinematics.robot.declared_frames:
        placement = model.frames[model.getFrameId(frame.name)].placement
        if frame.parent == "world":
            parent = world
        else:
            parent = frame.parent
            if parent not in links and parent in joints:
                parent = joints[parent].find("child").get("link")  # a joint's frame is its child link's
            declared = {f.name for f in kinematics.robot.declared_frames}
            kind = pin.FrameType.OP_FRAME if parent in declared else pin.FrameType.BODY
            placement = model.frames[model.getFrameId(parent, kind)].placement.inverse() * placement
        root.append(etree.Comment(f" declared frame {frame.name} (placement as calibrated) "))
        etree.SubElement(root, "link", name=frame.name)
        mount = etree.SubElement(root, "joint", name=f"{frame.name}_mount", type="fixed")
        etree.SubElement(mount, "parent", link=parent)
        etree.SubElement(mount, "child", link=frame.name)
        _set_origin(mount, placement)
        links.add(frame.name)


def calibrated_urdf(kinematics: ClosedChainKinematics) -> str:
    """The robot's URDF under the kinematics' current parameters.

    Joint-placement parameters rewrite the joint's ``<origin>``; frame-placement parameters
    rewrite the origin of the fixed joint that carries the frame's link; a declared frame becomes a
    link on a fixed joint from its parent's link, at its calibrated placement. The base placement
    becomes a fixed joint from a new ``world`` link; when the root link is already called
    ``world`` (as in many robot descriptions), the placement is composed into the origins of the
    joints leaving it instead, so the file keeps one ``world`` link. Everything else (loop
    closures, actuated joints, transmissions, meshes and their package paths) is kept as it was.
    Load it with ``free_flyer=False`` to get the calibrated robot in the world.

    Raises:
        ModelFileError: A parameter targets a frame that is not a link on a fixed joint.
    """
    robot = kinematics.robot
    model = kinematics.model
    root = etree.fromstring(robot.urdf.encode())
    # direct children only: <transmission> elements hold <joint> elements of their own
    joints = {j.get("name"): j for j in root.findall("joint")}
    by_child = {j.find("child").get("link"): j for j in root.findall("joint") if j.find("child") is not None}

    def parent_link_placement(joint: etree._Element) -> pin.SE3:
        parent = joint.find("parent").get("link")
        return model.frames[model.getFrameId(parent, pin.FrameType.BODY)].placement

    declared = {frame.name for frame in robot.declared_frames}
    touched = {target for p in kinematics.parameters if p.key in kinematics.values for target in p.targets}
    for kind, name in sorted(touched - {("frame", name) for name in declared}):
        if kind == "joint":
            element = joints[name]
            placement = model.jointPlacements[model.getJointId(name)]
            _set_origin(element, parent_link_placement(element).inverse() * placement)
        elif kind == "frame":
            element = by_child.get(name)
            if element is None or element.get("type") != "fixed":
                raise ModelFileError(
                    f"{robot.source}: frame {name!r} is not a link on a fixed joint; cannot write it"
                )
            placement = model.frames[model.getFrameId(name)].placement
            _set_origin(element, parent_link_placement(element).inverse() * placement)
    children = {j.find("child").get("link") for j in root.findall("joint") if j.find("child") is not None}
    roots = [link.get("name") for link in root.findall("link") if link.get("name") not in children]
    if robot.free_flyer:
        base = kinematics.base_placement()
        comment = etree.Comment(
            " Calibrated by delta-calib: identified base placement, offsets and placement errors "
        )
        if roots[0] == "world":
            world = next(link for link in root.findall("link") if link.get("name") == "world")
            for joint in root.findall("joint"):
                if joint.find("parent").get("link") == "world":
                    _compose_origin(joint, base)
            for element in (*world.findall("visual"), *world.findall("collision"), *world.findall("inertial")):
                _compose_origin(element, base)
            world.addprevious(comment)
        else:
            world = etree.Element("link", name="world")
            mount = etree.Element("joint", name=f"world_to_{roots[0]}", type="fixed")
            etree.SubElement(mount, "parent", link="world")
            etree.SubElement(mount, "child", link=roots[0])
            _set_origin(mount, base)
            first_link = root.find("link")
            first_link.addprevious(world)
            first_link.addprevious(mount)
            world.addprevious(comment)
    _add_declared_frames(root, kinematics, "world" if robot.free_flyer else roots[0])
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8").decode()
