"""What a robot looks like: its URDF's meshes found where they are installed, or a stick figure.

A URDF names its meshes ``package://NAME/...``: :func:`mesh_folders` lists where ``NAME`` is looked
for (beside the URDF and above it, ``ROS_PACKAGE_PATH``, and the ``share`` folders of installed
packages, where example-robot-data puts its robots), :func:`urdf_visual_model` builds the visual
geometry from them, and :func:`stick_figure` draws a robot that has none: a sphere at every joint
and a rod from each joint to the next.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from viz.shapes import can_draw, rgba

__all__ = ["mesh_folders", "stick_figure", "urdf_visual_model"]

#: Colour of a stick figure (RGBA).
STICK_RGBA = (0.55, 0.6, 0.7, 1.0)


def mesh_folders(urdf_path: str | os.PathLike[str] | None = None) -> tuple[str, ...]:
    """Folders ``package://`` mesh paths are resolved against, in the order they are tried.

    The URDF's folder and its ancestors (a package copied beside it), the folders of
    ``ROS_PACKAGE_PATH``, then ``share`` below every ``sys.path`` entry's ``cmeel.prefix`` and below
    ``sys.prefix`` (where pip installs example-robot-data's robots).

    Args:
        urdf_path: The URDF file, or None (no folder of its own).
    """
    folders: list[Path] = []
    if urdf_path is not None:
        here = Path(urdf_path).resolve().parent
        folders += [here, *here.parents]
    folders += [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    folders += [Path(p) / "cmeel.prefix" / "share" for p in sys.path if p]
    folders.append(Path(sys.prefix) / "share")
    return tuple(dict.fromkeys(str(f) for f in folders if f.is_dir()))


def urdf_visual_model(
    urdf: str, model: pin.Model, urdf_path: str | os.PathLike[str] | None = None,
    folders: Sequence[str] | None = None,
) -> pin.GeometryModel:
    """The URDF's visual geometries attached to ``model``, the ones the viewer can draw.

    Args:
        urdf: The URDF text.
        model: The kinematic model built from it (joint names as in the URDF).
        urdf_path: The URDF file, whose folder ``package://`` paths are looked for in first.
        folders: Where ``package://`` paths are resolved (default :func:`mesh_folders`).

    Returns:
        The drawable geometries; empty when the URDF has none or a mesh cannot be found.
    """
    dirs = list(mesh_folders(urdf_path) if folders is None else folders)
    try:
        built = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.VISUAL, package_dirs=dirs)
    except (RuntimeError, ValueError):
        return pin.GeometryModel()
    drawable = pin.GeometryModel()
    for geometry in built.geometryObjects:
        if can_draw(geometry):
            drawable.addGeometryObject(geometry)
    return drawable


def stick_figure(model: pin.Model, radius_m: float | None = None, color: ArrayLike = STICK_RGBA) -> pin.GeometryModel:
    """Primitives for a robot without visual geometry: a sphere at each joint, a rod to each child.

    The rods run from a joint's origin to its children's and to the frames fixed on it (a tool
    flange), so the figure follows the kinematic tree; the world's own joint draws nothing.

    Args:
        model: The kinematic model.
        radius_m: Radius of the rods [m] (default: 1.5 % of the robot's size at its neutral
            configuration, between 2 and 30 mm); the spheres are 1.6 times larger.
        color: RGB(A) colour in [0, 1].
    """
    import coal

    c = rgba(color)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    origins = np.array([data.oMi[j].translation for j in range(1, model.njoints)]).reshape(-1, 3)
    if radius_m is None:
        size = float(np.ptp(origins, axis=0).max()) if len(origins) else 0.0
        radius_m = min(max(0.015 * size, 0.002), 0.03)
    figure = pin.GeometryModel()

    def add(name: str, joint: int, placement: pin.SE3, shape) -> None:
        if figure.existGeometryName(name):
            return
        g = pin.GeometryObject(name, joint, placement, shape)
        g.meshColor = c
        figure.addGeometryObject(g)

    def rod(name: str, joint: int, end: np.ndarray) -> None:
        length = float(np.linalg.norm(end))
        if length < 1e-9:
            return
        axis = end / length
        # a rotation taking z onto the rod's direction
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis).matrix()
        add(name, joint, pin.SE3(rotation, 0.5 * end), coal.Cylinder(radius_m, length))

    for joint in range(1, model.njoints):
        add(f"joint:{model.names[joint]}", joint, pin.SE3.Identity(), coal.Sphere(1.6 * radius_m))
        parent = model.parents[joint]
        if parent > 0:
            rod(f"rod:{model.names[parent]}:{model.names[joint]}", parent, model.jointPlacements[joint].translation)
    for frame in model.frames:
        if frame.type == pin.FrameType.FIXED_JOINT and frame.parentJoint > 0:
            rod(f"rod:{model.names[frame.parentJoint]}:{frame.name}", frame.parentJoint, frame.placement.translation)
    return figure
