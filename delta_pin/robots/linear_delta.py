"""The linear delta printer (built-in ``linear_delta``): geometry record, URDF writer, its keys.

Every length is in [m] and every angle in [rad]. The open tree, with ``u(a) = (cos a, sin a, 0)``:

* ``base`` is the bed frame (the bed is its plane z = 0); tower i at azimuth ``a_i`` carries
  the prismatic joint ``carriage_i`` along +z whose origin is at ``e u(a_i)`` (the effector's
  pivot radius), turned by ``a_i`` about z: its reading is the carriage pivot height;
* on the carriage, the rod's universal joint ``rod_i_a`` (about the tangent y) and ``rod_i_b``
  (about x) sit at ``(D, 0, 0)`` in the carriage frame, ``D = R - e`` the delta radius, so the
  carriage pivot is at ``e u(a_i) + D u(a_i) + q z``; the rod's end ``rod_end_i`` is at
  ``(0, 0, -L)`` in the rod frame. One rod per tower stands for the parallelogram pair;
* the effector hangs from the base through three virtual prismatic joints ``effector_x``,
  ``effector_y``, ``effector_z`` (the parallelograms keep it parallel to the bed), frame
  ``effector`` at its centre in the pivots' plane (the nozzle), pivots ``effector_pivot_i`` at
  ``e u(a_i)``; point loops ``rod_i`` glue ``rod_end_i`` to ``effector_pivot_i``.

So ``|foot_i + q_i z - p| = L`` with ``foot_i = D u(a_i)``, RepRapFirmware's virtual tower.
The error keys act on it exactly: ``tower_{i}_angle_deg`` turns the carriage frame about its own
(vertical) z axis through ``e u(a_i)``, moving the pivot to ``e u(a_i) + D u(a_i + da)``;
``tower_{i}_radius_mm`` shifts ``rod_i_a`` along that turned radial axis; ``rod_{i}_mm`` moves
``rod_end_i`` along the rod. Both are linear in the placement errors, so every derivative is exact.
At zero readings the loops are closed: the carriages at the bed, the effector ``sqrt(L^2 - D^2)``
below it. :func:`linear_delta_closed_form_fk` solves those loops in closed form.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from lxml import etree

from ..calibration_parameters import CalibrationParameter, joint_offset, unit_direction
from ..errors import InvalidInputError, UnreachablePoseError
from ..robot_model import RobotModel
from .urdf_writer import add_joint, add_link, add_visual

__all__ = [
    "LINEAR_DELTA_FACTOR_KEYS",
    "LinearDeltaGeometry",
    "linear_delta_closed_form_fk",
    "linear_delta_geometry",
    "linear_delta_named_parameters",
    "linear_delta_urdf",
]

#: RepRapFirmware's 9 factors, as parameter keys.
LINEAR_DELTA_FACTOR_KEYS = (
    "carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm", "delta_radius_mm",
    "tower_1_angle_deg", "tower_2_angle_deg", "rod_mm", "delta_x_deg", "delta_y_deg",
)


@dataclass(frozen=True)
class LinearDeltaGeometry:
    """Dimensions of a linear delta printer.

    Attributes:
        name: Robot name written in the URDF.
        carriage_radius: Centre to each tower's carriage pivot R, in [m].
        effector_radius: Effector centre to each rod pivot e, in [m].
        rod_length: Diagonal rod length L, in [m].
        tower_azimuths: Azimuth of towers 1, 2, 3 (RepRapFirmware's X, Y, Z), in [rad].
        carriage_range: Lower and upper carriage pivot height, in [m].
    """

    name: str = "linear_delta"
    carriage_radius: float = 0.140
    effector_radius: float = 0.035
    rod_length: float = 0.215
    tower_azimuths: tuple[float, float, float] = (
        math.radians(210.0), math.radians(330.0), math.radians(90.0),
    )
    carriage_range: tuple[float, float] = (-0.5, 1.0)

    def __post_init__(self) -> None:
        for key in ("carriage_radius", "effector_radius", "rod_length"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInputError(f"LinearDeltaGeometry.{key} must be positive, got {value}")
        if self.delta_radius <= 0.0 or self.delta_radius >= self.rod_length:
            raise InvalidInputError(
                "LinearDeltaGeometry: the delta radius carriage_radius - effector_radius must be "
                f"positive and below rod_length, got {self.delta_radius:.4f} m"
            )

    @property
    def delta_radius(self) -> float:
        """``D = R - e``, the virtual tower radius, in [m]."""
        return self.carriage_radius - self.effector_radius

    @property
    def rod_drop(self) -> float:
        """Height of a carriage pivot above the effector with the effector on the axis, in [m]."""
        return math.sqrt(self.rod_length**2 - self.delta_radius**2)


_FRAME = (0.55, 0.55, 0.6, 1.0)
_CARRIAGE = (0.95, 0.55, 0.1, 1.0)
_ROD = (0.85, 0.85, 0.85, 1.0)
_EFFECTOR = (0.15, 0.35, 0.85, 1.0)


def linear_delta_urdf(geometry: LinearDeltaGeometry = LinearDeltaGeometry()) -> str:
    """Write the URDF of a linear delta printer, loop closures included.

    Args:
        geometry: The printer's dimensions.

    Returns:
        The URDF document as a string (lengths in [m], angles in [rad]).
    """
    g = geometry
    d, e, length = g.delta_radius, g.effector_radius, g.rod_length
    pitch = math.atan2(d, g.rod_drop)
    robot = etree.Element("robot", name=g.name)
    robot.append(etree.Comment(
        f" Generated by delta_pin.linear_delta_urdf: R={g.carriage_radius} m, e={e} m, "
        f"L={length} m. An open tree; the loops are closed by the <loop_closure> elements. "
    ))
    base = add_link(robot, "base", mass=5.0)
    add_visual(base, "cylinder", {"radius": g.carriage_radius * 1.1, "length": 0.004},
            xyz=(0, 0, -0.002), rgba=_FRAME)
    for i, a in enumerate(g.tower_azimuths, start=1):
        c, s = math.cos(a), math.sin(a)
        carriage = add_link(robot, f"carriage_{i}_link", mass=0.2)
        add_visual(carriage, "sphere", {"radius": 0.012}, xyz=(d, 0, 0), rgba=_CARRIAGE)
        add_joint(robot, f"carriage_{i}", "prismatic", "base", f"carriage_{i}_link",
               xyz=(e * c, e * s, 0.0), rpy=(0, 0, a), axis=(0, 0, 1), limits=g.carriage_range)
        add_link(robot, f"rod_{i}_cross", mass=0.0)
        add_joint(robot, f"rod_{i}_a", "revolute", f"carriage_{i}_link", f"rod_{i}_cross",
               xyz=(d, 0, 0), rpy=(0, pitch, 0), axis=(0, 1, 0), limits=(-1.5, 1.5))
        rod = add_link(robot, f"rod_{i}", mass=0.02)
        add_visual(rod, "cylinder", {"radius": 0.003, "length": length},
                xyz=(0, 0, -length / 2), material=f"rod_{i}_color", rgba=_ROD)
        add_joint(robot, f"rod_{i}_b", "revolute", f"rod_{i}_cross", f"rod_{i}",
               axis=(1, 0, 0), limits=(-1.5, 1.5))
        add_link(robot, f"rod_end_{i}", mass=0.0)
        add_joint(robot, f"rod_end_{i}_mount", "fixed", f"rod_{i}", f"rod_end_{i}",
               xyz=(0, 0, -length))
    span = 2.0 * (g.carriage_radius + length)
    add_link(robot, "effector_slide_x", mass=0.0)
    add_joint(robot, "effector_x", "prismatic", "base", "effector_slide_x",
           xyz=(0, 0, -g.rod_drop), axis=(1, 0, 0), limits=(-span, span))
    add_link(robot, "effector_slide_y", mass=0.0)
    add_joint(robot, "effector_y", "prismatic", "effector_slide_x", "effector_slide_y",
           axis=(0, 1, 0), limits=(-span, span))
    effector = add_link(robot, "effector", mass=0.1)
    add_visual(effector, "cylinder", {"radius": e * 1.3, "length": 0.006}, rgba=_EFFECTOR)
    add_joint(robot, "effector_z", "prismatic", "effector_slide_y", "effector",
           axis=(0, 0, 1), limits=(-span, span + g.carriage_range[1]))
    for i, a in enumerate(g.tower_azimuths, start=1):
        add_link(robot, f"effector_pivot_{i}", mass=0.0)
        add_joint(robot, f"effector_pivot_{i}_mount", "fixed", "effector", f"effector_pivot_{i}",
               xyz=(e * math.cos(a), e * math.sin(a), 0.0), rpy=(0, 0, a))
    for i in range(1, len(g.tower_azimuths) + 1):
        etree.SubElement(robot, "loop_closure", name=f"rod_{i}", type="point",
                         frame1=f"rod_end_{i}", frame2=f"effector_pivot_{i}")
    for i in range(1, len(g.tower_azimuths) + 1):
        etree.SubElement(robot, "actuated_joint", name=f"carriage_{i}")
    return etree.tostring(robot, pretty_print=True, xml_declaration=True,
                          encoding="utf-8").decode()


#: The nominal dimensions a project may give for a linear delta, in mm and deg.
GEOMETRY_KEYS = ("delta_radius_mm", "rod_mm", "effector_radius_mm", "tower_azimuth_deg")


def linear_delta_geometry_from(values: Mapping[str, Any]) -> LinearDeltaGeometry:
    """A printer's nominal dimensions from mm and deg values; keys absent keep the built-in's.

    Args:
        values: Any of ``delta_radius_mm`` (D), ``rod_mm`` (L), ``effector_radius_mm`` (e), each
            positive, and ``tower_azimuth_deg`` (three azimuths).

    Raises:
        InvalidInputError: An unknown key, a length not positive, not three azimuths, or
            dimensions that do not make a printer (names the dimension).
    """
    unknown = sorted(set(values) - set(GEOMETRY_KEYS))
    if unknown:
        raise InvalidInputError(f"unknown geometry key {unknown[0]!r}; valid: {', '.join(GEOMETRY_KEYS)}")
    nominal = LinearDeltaGeometry()
    lengths = {}
    for key, default in (("delta_radius_mm", nominal.delta_radius), ("rod_mm", nominal.rod_length),
                         ("effector_radius_mm", nominal.effector_radius)):
        value = float(values.get(key, default * 1e3))
        if not (math.isfinite(value) and value > 0.0):
            raise InvalidInputError(f"{key} must be positive, got {value}")
        lengths[key] = value * 1e-3
    azimuths = nominal.tower_azimuths
    if "tower_azimuth_deg" in values:
        given = [float(a) for a in values["tower_azimuth_deg"]]
        if len(given) != 3 or not all(math.isfinite(a) for a in given):
            raise InvalidInputError(f"tower_azimuth_deg must be three finite angles, got {given}")
        azimuths = tuple(math.radians(a) for a in given)
    return LinearDeltaGeometry(
        carriage_radius=lengths["delta_radius_mm"] + lengths["effector_radius_mm"],
        effector_radius=lengths["effector_radius_mm"], rod_length=lengths["rod_mm"], tower_azimuths=azimuths,
    )


def linear_delta_geometry(robot: RobotModel) -> LinearDeltaGeometry:
    """The nominal dimensions a linear delta model was built with, read back from its joints.

    The inverse of :func:`linear_delta_urdf`: ``e`` and the azimuths from each ``carriage_i``
    joint's origin ``e u(a_i)``, ``D`` from ``rod_i_a`` at ``(D, 0, 0)`` on the carriage, ``L``
    from ``rod_end_i`` at ``(0, 0, -L)`` on the rod (tower 1's, the URDF writes them equal).

    Raises:
        InvalidInputError: The robot lacks a linear delta's joints or frames (names the first).
    """
    model = robot.model

    def placement(kind: str, name: str) -> np.ndarray:
        if kind == "joint":
            if not model.existJointName(name):
                raise InvalidInputError(f"robot {model.name!r} is not a linear delta: it has no joint {name!r}")
            return np.asarray(model.jointPlacements[model.getJointId(name)].translation, dtype=float)
        if not model.existFrame(name):
            raise InvalidInputError(f"robot {model.name!r} is not a linear delta: it has no frame {name!r}")
        return np.asarray(model.frames[model.getFrameId(name)].placement.translation, dtype=float)

    # the URDF's decimal text: rounded to a nanometre and a nanodegree, the values written come back
    origins = [placement("joint", f"carriage_{i}") for i in (1, 2, 3)]
    effector_radius = round(float(np.hypot(*origins[0][:2])), 9)
    azimuths = tuple(math.radians(round(math.degrees(math.atan2(o[1], o[0])) % 360.0, 9)) for o in origins)
    delta_radius = round(float(placement("joint", "rod_1_a")[0]), 9)
    rod_length = round(float(-placement("frame", "rod_end_1")[2]), 9)
    return LinearDeltaGeometry(
        name=model.name, carriage_radius=delta_radius + effector_radius, effector_radius=effector_radius,
        rod_length=rod_length, tower_azimuths=azimuths,
    )


def linear_delta_named_parameters(robot: RobotModel) -> tuple[CalibrationParameter, ...]:
    """The printer's own keys: endstops, per-tower radius, angle, rod, and the combined keys."""
    towers = (1, 2, 3)
    params = [joint_offset(robot, f"carriage_{i}_off_mm", f"carriage_{i}") for i in towers]
    for i in towers:
        params += [
            CalibrationParameter(f"tower_{i}_radius_mm", "joint", f"rod_{i}_a", unit_direction(0)),
            # the carriage frame turns about its own z, the vertical through e u(a_i)
            CalibrationParameter(f"tower_{i}_angle_deg", "joint", f"carriage_{i}", unit_direction(5)),
            CalibrationParameter(f"rod_{i}_mm", "frame", f"rod_end_{i}", unit_direction(2, -1.0)),
        ]
    params += [
        CalibrationParameter(
            "delta_radius_mm", "joint", "rod_1_a", unit_direction(0),
            more=tuple(("joint", f"rod_{i}_a", unit_direction(0)) for i in towers[1:]),
        ),
        CalibrationParameter(
            "rod_mm", "frame", "rod_end_1", unit_direction(2, -1.0),
            more=tuple(("frame", f"rod_end_{i}", unit_direction(2, -1.0)) for i in towers[1:]),
        ),
    ]
    return tuple(params)


def linear_delta_closed_form_fk(
    p_towers_xy: np.ndarray, rod_lengths: np.ndarray, carriage_heights: np.ndarray
) -> np.ndarray:
    """Effector centres for carriage heights, the model's three rod loops solved in closed form.

    The virtual tower i is the carriage pivot line moved inwards by the effector's pivot offset
    ``e u(a_i)``: with every error key, ``T_i = (D + delta_radius + tower_i_radius)
    u(a_i + tower_i_angle)`` in the base frame, rod ``L_i = L + rod + rod_i``, and height
    ``h_i = reading_i + carriage_i_off``. The effector centre ``p`` solves
    ``|(T_i, h_i) - p| = L_i`` for i = 1, 2, 3 (trilateration of three spheres); of the two
    solutions it is the one below the carriages. The formula is homogeneous in length: the
    model's lengths are in [m], and lengths in mm give mm.

    Args:
        p_towers_xy: (3, 2) virtual tower positions (x, y) in the base frame, in [m].
        rod_lengths: (3,) rod lengths ``L_i``, in [m].
        carriage_heights: (n, 3) or (3,) true carriage pivot heights ``h_i`` along the towers, in [m].

    Returns:
        (n, 3) effector centres in the base frame (the world placement is the base's applied to
        them), in [m].

    Raises:
        InvalidInputError: A wrong shape, a value that is not finite, or towers on one line.
        UnreachablePoseError: Carriage heights at which the rods do not meet.
    """
    towers = np.asarray(p_towers_xy, dtype=float)
    rods = np.asarray(rod_lengths, dtype=float)
    heights = np.atleast_2d(np.asarray(carriage_heights, dtype=float))
    for name, array, shape in (("p_towers_xy", towers, (3, 2)), ("rod_lengths", rods, (3,))):
        if array.shape != shape:
            raise InvalidInputError(f"{name} must have shape {shape}, got {array.shape}")
    if heights.ndim != 2 or heights.shape[1] != 3:
        raise InvalidInputError(f"carriage_heights must have shape (n, 3), got {np.shape(carriage_heights)}")
    for name, array in (("p_towers_xy", towers), ("rod_lengths", rods), ("carriage_heights", heights)):
        if not np.all(np.isfinite(array)):
            raise InvalidInputError(f"{name} must be finite, got {array.tolist()}")
    (ax, ay), (bx, by), (cx, cy) = towers
    if (bx - ax) * (cy - ay) - (by - ay) * (cx - ax) == 0.0:
        raise InvalidInputError(f"the virtual towers {towers.tolist()} lie on one line")
    out = np.empty_like(heights)
    for k, row in enumerate(heights):
        point = _lower_sphere_intersection(np.column_stack([towers, row]), rods)
        if point is None:
            raise UnreachablePoseError(f"carriage heights {row.tolist()} (row {k}) are out of reach: the rods do not meet")
        out[k] = point
    return out


def _lower_sphere_intersection(centres: np.ndarray, radii: np.ndarray) -> np.ndarray | None:
    """The lower intersection point of three spheres (centres (3, 3), radii (3,)), or None."""
    p1, p2, p3 = centres
    ex = (p2 - p1) / np.linalg.norm(p2 - p1)
    i = ex @ (p3 - p1)
    ey = p3 - p1 - i * ex
    ey /= np.linalg.norm(ey)
    ez = np.cross(ex, ey)
    d = np.linalg.norm(p2 - p1)
    j = ey @ (p3 - p1)
    x = (radii[0] ** 2 - radii[1] ** 2 + d**2) / (2 * d)
    y = (radii[0] ** 2 - radii[2] ** 2 + i**2 + j**2) / (2 * j) - i * x / j
    z2 = radii[0] ** 2 - x**2 - y**2
    if z2 < 0:
        return None
    point = p1 + x * ex + y * ey
    # The effector hangs below the carriages: take the intersection with the lower z.
    return point - math.sqrt(z2) * ez * np.sign(ez[2])
