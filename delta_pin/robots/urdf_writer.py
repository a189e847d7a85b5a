"""Small writers of URDF elements for the built-in robots: links, joints, visuals, materials.

Lengths are in [m] and angles in [rad], written with 12 significant digits.
"""

from __future__ import annotations

from lxml import etree

__all__ = ["add_joint", "add_link", "add_material", "add_visual", "fmt"]


def fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def add_material(parent: etree._Element, name: str, rgba: tuple[float, ...]) -> None:
    material = etree.SubElement(parent, "material", name=name)
    etree.SubElement(material, "color", rgba=fmt(rgba))


def add_visual(
    link: etree._Element,
    shape: str,
    size: dict[str, float],
    xyz=(0.0, 0.0, 0.0),
    rpy=(0.0, 0.0, 0.0),
    material: str = "",
    rgba: tuple[float, ...] = (0.7, 0.7, 0.7, 1.0),
) -> None:
    visual = etree.SubElement(link, "visual")
    etree.SubElement(visual, "origin", xyz=fmt(xyz), rpy=fmt(rpy))
    geometry = etree.SubElement(visual, "geometry")
    etree.SubElement(geometry, shape, {k: f"{v:.12g}" for k, v in size.items()})
    add_material(visual, material or f"{link.get('name')}_color", rgba)


def add_link(robot: etree._Element, name: str, mass: float = 0.1) -> etree._Element:
    link = etree.SubElement(robot, "link", name=name)
    inertial = etree.SubElement(link, "inertial")
    etree.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    etree.SubElement(inertial, "mass", value=f"{mass:.6g}")
    inertia = 1e-4 * mass
    etree.SubElement(
        inertial, "inertia",
        ixx=f"{inertia:.6g}", ixy="0", ixz="0", iyy=f"{inertia:.6g}", iyz="0", izz=f"{inertia:.6g}",
    )
    return link


def add_joint(
    robot: etree._Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz=(0.0, 0.0, 0.0),
    rpy=(0.0, 0.0, 0.0),
    axis=None,
    limits: tuple[float, float] | None = None,
) -> None:
    joint = etree.SubElement(robot, "joint", name=name, type=kind)
    etree.SubElement(joint, "origin", xyz=fmt(xyz), rpy=fmt(rpy))
    etree.SubElement(joint, "parent", link=parent)
    etree.SubElement(joint, "child", link=child)
    if axis is not None:
        etree.SubElement(joint, "axis", xyz=fmt(axis))
    if limits is not None:
        etree.SubElement(
            joint, "limit",
            lower=f"{limits[0]:.12g}", upper=f"{limits[1]:.12g}", effort="100", velocity="10",
        )
