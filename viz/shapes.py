"""Conversion of colours and coal/hppfcl shapes to meshcat geometries and materials."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from viz._meshcat import require_meshcat
from viz.errors import ArrayShapeError, UnsupportedGeometryError

# three.js draws cylinders and cones along their local y axis, coal along z:
# this rotation about x by +pi/2 takes three.js' y axis onto coal's z axis.
Y_TO_Z: NDArray[np.float64] = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

SUPPORTED_SHAPES = ("Box", "Capsule", "Cone", "Cylinder", "Ellipsoid", "Sphere")
_MESH_FORMATS = {".dae": "dae", ".obj": "obj", ".stl": "stl"}


def rgba(color: ArrayLike, argument: str = "color") -> NDArray[np.float64]:
    """Validate an RGB or RGBA colour of floats in [0, 1] and return it as RGBA."""
    c = np.asarray(color, dtype=float).reshape(-1)
    if c.shape not in ((3,), (4,)) or not np.all((c >= 0.0) & (c <= 1.0)):
        raise ArrayShapeError(argument, "(3,) or (4,) with values in [0, 1]", c.shape)
    return np.append(c, 1.0) if c.size == 3 else c


def hex_color(rgb: ArrayLike) -> int:
    """Pack an RGB colour of floats in [0, 1] into the 0xRRGGBB integer three.js uses."""
    r, g, b = (int(round(255.0 * float(x))) for x in np.asarray(rgb, dtype=float)[:3])
    return (r << 16) | (g << 8) | b


def phong_material(color: ArrayLike) -> Any:
    """Return a meshcat MeshPhongMaterial with an RGB(A) colour; alpha < 1 is transparent."""
    mg = require_meshcat().geometry
    c = rgba(color)
    return mg.MeshPhongMaterial(color=hex_color(c), opacity=float(c[3]))


def with_intrinsic_transform(geometry: Any, matrix: NDArray[np.float64]) -> Any:
    """Wrap a meshcat geometry so its object carries a fixed local transform.

    Args:
        geometry: A meshcat Geometry.
        matrix: 4x4 homogeneous transform from the drawn shape to the node frame.

    Returns:
        A meshcat Geometry whose object matrix is ``matrix`` in three.js' column-major order.
    """
    mg = require_meshcat().geometry

    class _Transformed(mg.Geometry):  # type: ignore[misc, name-defined]
        def __init__(self) -> None:
            self.uuid = geometry.uuid

        def lower(self, object_data: dict[str, Any]) -> dict[str, Any]:
            return geometry.lower(object_data)

        def intrinsic_transform(self) -> NDArray[np.float64]:
            # meshcat flattens this row-major while three.js reads column-major.
            return np.asarray(matrix, dtype=float).T

    return _Transformed()


def capsule_mesh(radius_m: float, length_m: float, segments: int = 32, rings: int = 8) -> Any:
    """Triangulate a capsule along z as a surface of revolution.

    Args:
        radius_m: Radius of the cylinder and of the two half-spheres in [m].
        length_m: Length of the cylindrical part (distance between the sphere centres) in [m].
        segments: Number of vertices around the axis.
        rings: Number of rings on each half-sphere.

    Returns:
        A meshcat TriangularMeshGeometry centred at the origin.
    """
    mg = require_meshcat().geometry
    half = 0.5 * length_m
    angles = np.linspace(-0.5 * np.pi, 0.0, rings + 1)
    bottom = [(radius_m * np.cos(a), -half + radius_m * np.sin(a)) for a in angles]
    top = [(r, -z) for r, z in reversed(bottom)]
    profile = np.array(bottom + top)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    vertices = np.array(
        [[r * np.cos(p), r * np.sin(p), z] for r, z in profile for p in phi], dtype=float
    )
    faces = []
    for i in range(len(profile) - 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            faces.extend(([a, b, d], [a, d, c]))
    return mg.TriangularMeshGeometry(vertices, np.array(faces))


def _mesh_geometry(geometry_object: pin.GeometryObject) -> Any | None:
    mg = require_meshcat().geometry
    path = geometry_object.meshPath
    fmt = _MESH_FORMATS.get(os.path.splitext(path)[1].lower()) if path else None
    if fmt is None or not os.path.isfile(path):
        return None
    if fmt == "stl":
        return mg.StlMeshGeometry.from_file(path)
    if fmt == "dae":
        return mg.DaeMeshGeometry.from_file(path)
    return mg.ObjMeshGeometry.from_file(path)


def can_draw(geometry_object: pin.GeometryObject) -> bool:
    """Whether :func:`geometry_object_shape` can draw it: a supported primitive, or a mesh whose
    .dae, .obj or .stl file exists."""
    if type(geometry_object.geometry).__name__ in SUPPORTED_SHAPES:
        return True
    path = geometry_object.meshPath
    return bool(path) and os.path.splitext(path)[1].lower() in _MESH_FORMATS and os.path.isfile(path)


def geometry_object_shape(geometry_object: pin.GeometryObject) -> Any:
    """Build the meshcat geometry of a pinocchio GeometryObject, in its own frame.

    Primitives keep coal's conventions (cylinder, cone and capsule along z, centred);
    meshes are loaded from ``meshPath`` and scaled by ``meshScale``.

    Raises:
        UnsupportedGeometryError: The shape is neither a supported primitive nor a mesh
            with an existing .dae, .obj or .stl file.
    """
    mg = require_meshcat().geometry
    shape = geometry_object.geometry
    kind = type(shape).__name__
    if kind == "Box":
        return mg.Box(list(2.0 * np.asarray(shape.halfSide, dtype=float)))
    if kind == "Sphere":
        return mg.Sphere(float(shape.radius))
    if kind == "Ellipsoid":
        return mg.Ellipsoid(np.asarray(shape.radii, dtype=float))
    if kind == "Cylinder":
        cylinder = mg.Cylinder(2.0 * float(shape.halfLength), float(shape.radius))
        return with_intrinsic_transform(cylinder, Y_TO_Z)
    if kind == "Cone":
        cone = mg.Cylinder(
            2.0 * float(shape.halfLength), radiusTop=0.0, radiusBottom=float(shape.radius)
        )
        return with_intrinsic_transform(cone, Y_TO_Z)
    if kind == "Capsule":
        return capsule_mesh(float(shape.radius), 2.0 * float(shape.halfLength))
    mesh = _mesh_geometry(geometry_object)
    if mesh is None:
        raise UnsupportedGeometryError(geometry_object.name, kind, SUPPORTED_SHAPES)
    scale = np.diag(np.append(np.asarray(geometry_object.meshScale, dtype=float), 1.0))
    return with_intrinsic_transform(mesh, scale)
