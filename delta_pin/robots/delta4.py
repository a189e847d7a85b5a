"""The Delta 4: its geometry record, its URDF, its closed-form inverse kinematics and the paper's keys.

Every length is in [m] and every angle in [rad]. The URDF describes the robot as an open
kinematic tree:

* ``base`` carries three motors ``motor_i`` (revolute about the local y axis, tangent to the
  base circle, at azimuth ``phi_i``; zero = arm horizontal pointing outward, positive = down);
* each arm ``arm_i`` carries a universal joint ``elbow_a_i`` (about y, parallel to the motor
  axis) then ``elbow_b_i`` (about x) holding the forearm ``forearm_i``; its lower end is the frame
  ``rod_end_i``. The universal joint is the parallelogram's equivalent for the plate position;
* the traveling plate hangs from the base through three virtual prismatic joints
  ``plate_x``, ``plate_y``, ``plate_z``: the parallelograms keep the plate parallel to the base,
  so its motion is a pure translation;
* three loop closures ``leg_i`` (``<loop_closure type="point">``) glue ``rod_end_i`` to the
  plate's ``plate_joint_i``;
* the fourth axis ``axis4`` turns ``end_effector`` about the plate z axis, and ``laser`` is
  the sensor frame at the nominal offset (ray along its -z axis).

The calibration keys of the paper's procedure keep their names: ``theta{i}_off_deg`` (offset of
``motor_i``), the sensor mounting ``sensor_*`` (the ``laser`` frame's placement in the end
effector) and, per leg ``i``, ``base{i}_radius_mm``, ``arm{i}_length_mm``,
``forearm{i}_length_mm`` and ``plate{i}_radius_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from lxml import etree

from ..calibration_parameters import (
    CalibrationParameter,
    base_parameters,
    joint_offset,
    placement_parameters,
    unit_direction,
)
from ..errors import InvalidInputError, UnreachablePoseError
from ..robot_model import RobotModel
from .urdf_writer import add_joint, add_link, add_material, add_visual, fmt

__all__ = [
    "DELTA_CALIBRATION_KEYS",
    "DeltaGeometry",
    "OFFSET_KEYS",
    "SENSOR_KEYS",
    "delta_closed_form_ik",
    "delta_named_parameters",
    "delta_parameters",
    "delta_urdf",
]


@dataclass(frozen=True)
class DeltaGeometry:
    """Dimensions of a Delta robot with a fourth axis and an end-effector sensor.

    Attributes:
        name: Robot name written in the URDF.
        base_radius: Base centre to each motor axis, in [m].
        arm_length: Motor axis to elbow, in [m].
        forearm_length: Parallelogram rod length, elbow to plate joint, in [m].
        plate_radius: Plate centre to each forearm's lower joint, in [m].
        parallelogram_width: Distance between the two rods of a parallelogram, in [m]
            (drawn only).
        motor_azimuths: Azimuth of each motor about base z, in [rad].
        sensor_offset: Nominal sensor origin in the end-effector frame, in [m].
        motor_limits: Lower and upper motor angle, in [rad].
        elbow_limit: Bound on each elbow angle about its assembled home, in [rad].
    """

    name: str = "delta4"
    base_radius: float = 0.200
    arm_length: float = 0.300
    forearm_length: float = 0.700
    plate_radius: float = 0.050
    parallelogram_width: float = 0.100
    motor_azimuths: tuple[float, ...] = field(
        default=(0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
    )
    sensor_offset: tuple[float, float, float] = (0.0, 0.0, -0.090)
    motor_limits: tuple[float, float] = (math.radians(-60.0), math.radians(100.0))
    elbow_limit: float = math.radians(90.0)

    def __post_init__(self) -> None:
        for key in ("base_radius", "arm_length", "forearm_length", "plate_radius"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInputError(f"DeltaGeometry.{key} must be positive, got {value}")
        reach = self.base_radius + self.arm_length - self.plate_radius
        if reach >= self.forearm_length:
            raise InvalidInputError(
                "DeltaGeometry: forearm_length must exceed base_radius + arm_length - "
                f"plate_radius ({reach:.4f} m) so the plate hangs below the base at zero"
            )

    @property
    def home_height(self) -> float:
        """Plate centre z in the base frame with all motors at zero, in [m]."""
        reach = self.base_radius + self.arm_length - self.plate_radius
        return -math.sqrt(self.forearm_length**2 - reach**2)

    @property
    def home_elbow_pitch(self) -> float:
        """Angle of the forearm from the vertical, towards the base axis, at zero, in [rad]."""
        reach = self.base_radius + self.arm_length - self.plate_radius
        return math.atan2(reach, -self.home_height)


_GREY = (0.6, 0.6, 0.65, 1.0)
_ORANGE = (0.95, 0.55, 0.1, 1.0)
_ROD = (0.85, 0.85, 0.85, 1.0)
_BLUE = (0.15, 0.35, 0.85, 1.0)
_DARK = (0.2, 0.2, 0.2, 1.0)
_RED = (0.9, 0.1, 0.1, 1.0)


def delta_urdf(geometry: DeltaGeometry = DeltaGeometry()) -> str:
    """Write the URDF of a Delta robot, loop closures included.

    Args:
        geometry: The robot's dimensions.

    Returns:
        The URDF document as a string (lengths in [m], angles in [rad]).
    """
    g = geometry
    robot = etree.Element("robot", name=g.name)
    robot.append(etree.Comment(
        f" Generated by delta_pin.delta_urdf from DeltaGeometry: R={g.base_radius} m, "
        f"LA={g.arm_length} m, LB={g.forearm_length} m, r={g.plate_radius} m. "
        "An open tree; the loops are closed by the <loop_closure> elements at the end. "
    ))
    base = add_link(robot, "base", mass=5.0)
    add_visual(base, "cylinder", {"radius": g.base_radius * 1.15, "length": 0.02},
            xyz=(0, 0, 0.01), rgba=_GREY)

    pitch = g.home_elbow_pitch
    rod_offset = 0.5 * g.parallelogram_width
    for i, phi in enumerate(g.motor_azimuths, start=1):
        c, s = math.cos(phi), math.sin(phi)
        arm = add_link(robot, f"arm_{i}", mass=0.5)
        add_visual(arm, "cylinder", {"radius": 0.04, "length": 0.06},
                rpy=(math.pi / 2, 0, 0), material=f"motor_{i}_color", rgba=_DARK)
        add_visual(arm, "cylinder", {"radius": 0.015, "length": g.arm_length},
                xyz=(g.arm_length / 2, 0, 0), rpy=(0, math.pi / 2, 0), rgba=_ORANGE)
        add_joint(robot, f"motor_{i}", "revolute", "base", f"arm_{i}",
               xyz=(g.base_radius * c, g.base_radius * s, 0.0), rpy=(0, 0, phi),
               axis=(0, 1, 0), limits=g.motor_limits)
        add_link(robot, f"elbow_cross_{i}", mass=0.01)
        add_joint(robot, f"elbow_a_{i}", "revolute", f"arm_{i}", f"elbow_cross_{i}",
               xyz=(g.arm_length, 0, 0), rpy=(0, pitch, 0), axis=(0, 1, 0),
               limits=(-g.elbow_limit, g.elbow_limit))
        forearm = add_link(robot, f"forearm_{i}", mass=0.2)
        for side in (-1.0, 1.0):
            add_visual(forearm, "cylinder", {"radius": 0.006, "length": g.forearm_length},
                    xyz=(0, side * rod_offset, -g.forearm_length / 2),
                    material=f"forearm_{i}_color", rgba=_ROD)
        add_joint(robot, f"elbow_b_{i}", "revolute", f"elbow_cross_{i}", f"forearm_{i}",
               axis=(1, 0, 0), limits=(-g.elbow_limit, g.elbow_limit))
        add_link(robot, f"rod_end_{i}", mass=0.01)
        add_joint(robot, f"rod_end_{i}_mount", "fixed", f"forearm_{i}", f"rod_end_{i}",
               xyz=(0, 0, -g.forearm_length))

    slide_range = 2.0 * g.forearm_length
    add_link(robot, "plate_slide_x", mass=0.0)
    add_joint(robot, "plate_x", "prismatic", "base", "plate_slide_x",
           xyz=(0, 0, g.home_height), axis=(1, 0, 0), limits=(-slide_range, slide_range))
    add_link(robot, "plate_slide_y", mass=0.0)
    add_joint(robot, "plate_y", "prismatic", "plate_slide_x", "plate_slide_y",
           axis=(0, 1, 0), limits=(-slide_range, slide_range))
    plate = add_link(robot, "plate", mass=0.5)
    add_visual(plate, "cylinder", {"radius": g.plate_radius * 1.2, "length": 0.015}, rgba=_BLUE)
    add_joint(robot, "plate_z", "prismatic", "plate_slide_y", "plate",
           axis=(0, 0, 1), limits=(-slide_range, slide_range))
    for i, phi in enumerate(g.motor_azimuths, start=1):
        c, s = math.cos(phi), math.sin(phi)
        attach = add_link(robot, f"plate_joint_{i}", mass=0.0)
        add_visual(attach, "sphere", {"radius": 0.012}, rgba=_DARK)
        add_joint(robot, f"plate_joint_{i}_mount", "fixed", "plate", f"plate_joint_{i}",
               xyz=(g.plate_radius * c, g.plate_radius * s, 0.0), rpy=(0, 0, phi))

    effector = add_link(robot, "end_effector", mass=0.2)
    add_visual(effector, "cylinder", {"radius": 0.012, "length": -g.sensor_offset[2] * 0.6},
            xyz=(0, 0, g.sensor_offset[2] * 0.3), rgba=_DARK)
    add_joint(robot, "axis4", "revolute", "plate", "end_effector", axis=(0, 0, 1),
           limits=(-2.0 * math.pi, 2.0 * math.pi))
    laser = add_link(robot, "laser", mass=0.05)
    visual = etree.SubElement(laser, "visual")
    etree.SubElement(visual, "origin", xyz=fmt((0, 0, 0.015)), rpy="0 0 0")
    geom = etree.SubElement(visual, "geometry")
    etree.SubElement(geom, "box", size=fmt((0.03, 0.02, 0.03)))
    add_material(visual, "laser_color", _RED)
    add_joint(robot, "laser_mount", "fixed", "end_effector", "laser", xyz=g.sensor_offset)

    robot.append(etree.Comment(
        " Loop closures: the two frames of each element coincide (type point: their origins). "
    ))
    for i in range(1, len(g.motor_azimuths) + 1):
        etree.SubElement(robot, "loop_closure", name=f"leg_{i}", type="point",
                         frame1=f"rod_end_{i}", frame2=f"plate_joint_{i}")
    robot.append(etree.Comment(" Joints driven by the controller; every other joint is passive. "))
    for i in range(1, len(g.motor_azimuths) + 1):
        etree.SubElement(robot, "actuated_joint", name=f"motor_{i}")
    etree.SubElement(robot, "actuated_joint", name="axis4")
    return etree.tostring(robot, pretty_print=True, xml_declaration=True,
                          encoding="utf-8").decode()


def delta_closed_form_ik(
    geometry: DeltaGeometry, p_plate_in_base: np.ndarray
) -> np.ndarray:
    """Motor angles that put the plate centre at a point, by the Delta's closed form.

    For leg i, with ``(x, y, z)`` the plate joint relative to the motor axis in the motor frame,
    ``|(x - LA cos t, y, z + LA sin t)| = LB`` gives ``A cos t + B sin t = C`` with
    ``A = -2 LA x``, ``B = 2 LA z`` and ``C = LB^2 - LA^2 - x^2 - y^2 - z^2``; the elbow-out
    branch is ``t = atan2(B, A) + acos(C / hypot(A, B))``.

    Args:
        geometry: The robot's dimensions.
        p_plate_in_base: Plate centre in the base frame, in [m].

    Returns:
        The motor angles, in [rad].

    Raises:
        UnreachablePoseError: No real solution for some leg.
    """
    p = np.asarray(p_plate_in_base, dtype=float).reshape(3)
    if not np.all(np.isfinite(p)):
        raise InvalidInputError(f"plate position must be finite, got {p.tolist()}")
    la, lb = geometry.arm_length, geometry.forearm_length
    angles = []
    for i, phi in enumerate(geometry.motor_azimuths, start=1):
        c, s = math.cos(phi), math.sin(phi)
        d = p + (geometry.plate_radius - geometry.base_radius) * np.array([c, s, 0.0])
        x, y, z = c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]
        a, b = -2.0 * la * x, 2.0 * la * z
        rhs = lb**2 - la**2 - x * x - y * y - z * z
        norm = math.hypot(a, b)
        if norm == 0.0 or abs(rhs) > norm:
            raise UnreachablePoseError(
                f"plate point {np.round(p * 1e3, 3).tolist()} mm is out of reach of leg {i}"
            )
        angles.append(math.atan2(b, a) + math.acos(rhs / norm))
    return np.array(angles)


def delta_closed_form_ik_many(geometry: DeltaGeometry, p_plate_in_base: np.ndarray) -> np.ndarray:
    """:func:`delta_closed_form_ik` for rows of points (R, 3) at once; (R, 3) motor angles.

    Raises:
        UnreachablePoseError: No real solution for some leg (names the first such point).
    """
    p = np.asarray(p_plate_in_base, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(p)):
        bad = p[np.argmax(~np.all(np.isfinite(p), axis=1))]
        raise InvalidInputError(f"plate position must be finite, got {bad.tolist()}")
    la, lb = geometry.arm_length, geometry.forearm_length
    angles = np.empty((len(p), len(geometry.motor_azimuths)))
    for i, phi in enumerate(geometry.motor_azimuths):
        c, s = math.cos(phi), math.sin(phi)
        d = p + (geometry.plate_radius - geometry.base_radius) * np.array([c, s, 0.0])
        x, y, z = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]
        a, b = -2.0 * la * x, 2.0 * la * z
        rhs = lb**2 - la**2 - x * x - y * y - z * z
        norm = np.hypot(a, b)
        out = (norm == 0.0) | (np.abs(rhs) > norm)
        if np.any(out):
            k = int(np.argmax(out))
            raise UnreachablePoseError(
                f"plate point {np.round(p[k] * 1e3, 3).tolist()} mm is out of reach of leg {i + 1}"
            )
        angles[:, i] = np.arctan2(b, a) + np.arccos(rhs / norm)
    return angles


# The paper's calibration keys on the built-in model.

OFFSET_KEYS = ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")
SENSOR_KEYS = (
    "sensor_d_x_mm", "sensor_d_y_mm", "sensor_d_z_mm",
    "sensor_delta_x_deg", "sensor_delta_y_deg", "sensor_delta_z_deg",
)
DELTA_CALIBRATION_KEYS = (
    "delta_x_deg", "delta_y_deg", "delta_z_deg", "d_x_mm", "d_y_mm", "d_z_mm", *OFFSET_KEYS,
)


def delta_named_parameters(robot: RobotModel, legs: int = 3) -> tuple[CalibrationParameter, ...]:
    """The Delta's own keys (offsets, sensor, per-leg geometry), the base keys excluded."""
    params = [joint_offset(robot, OFFSET_KEYS[i], f"motor_{i + 1}") for i in range(legs)]
    params += placement_parameters("frame", "laser", SENSOR_KEYS)
    for i in range(1, legs + 1):
        motor = robot.model.jointPlacements[robot.joint_id(f"motor_{i}")]
        radial = motor.translation / max(np.linalg.norm(motor.translation), 1e-12)
        plate_joint = robot.model.frames[robot.frame_id(f"plate_joint_{i}")].placement
        plate_radial = plate_joint.translation / max(np.linalg.norm(plate_joint.translation), 1e-12)
        params += [
            CalibrationParameter(f"base{i}_radius_mm", "joint", f"motor_{i}", (*radial, 0, 0, 0)),
            CalibrationParameter(f"arm{i}_length_mm", "joint", f"elbow_a_{i}", unit_direction(0)),
            CalibrationParameter(f"forearm{i}_length_mm", "frame", f"rod_end_{i}", unit_direction(2, -1.0)),
            CalibrationParameter(
                f"plate{i}_radius_mm", "frame", f"plate_joint_{i}", (*plate_radial, 0, 0, 0)
            ),
        ]
    return tuple(params)


def delta_parameters(robot: RobotModel, legs: int = 3) -> tuple[CalibrationParameter, ...]:
    """Every parameter the Delta model offers: the base keys, then the Delta's own keys."""
    return (*base_parameters(), *delta_named_parameters(robot, legs))
