"""The Delta campaign's laser sensor and its two readings, on the generic measurement kinds.

The sensor sits at the origin ``o`` of a frame of the robot and looks along that frame's -z
axis ``u`` (world). The paper's targets are a horizontal plane and vertical cylinders:

* range mode on the plane ``z = h``: the ``distance`` kind, ``t = (h - o_z) / u_z``;
* detection mode on a vertical cylinder (centre ``c``, radius ``rho``, top ``z_top``): the
  ``edge`` kind, zero when the spot ``s`` on the top plane is on the rim, ``|s_xy - c| = rho``.

Both are thin adapters: the residuals and their exact derivatives live in
:mod:`identification.measurements`, once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from delta_pin import ClosedChainKinematics
from identification.measurements.distance import DistanceMeasurement
from identification.measurements.edge import EdgeMeasurement, RimTarget
from identification.measurements.measurement import Residual, one

__all__ = [
    "LaserSensor", "Measurement", "edge_residual", "edge_residuals", "plane_distance", "plane_distances",
    "rim_targets",
]


@dataclass(frozen=True)
class LaserSensor:
    """A laser displacement sensor on a robot frame.

    Attributes:
        frame: Name of the sensor frame; the ray leaves its origin along its -z axis.
        range: Measuring range (nearest, farthest), in [m].
    """

    frame: str = "laser"
    range: tuple[float, float] = (0.030, 0.050)

    def in_range(self, distance: float) -> bool:
        """Whether a distance in [m] is inside the measuring range."""
        return self.range[0] <= distance <= self.range[1]


@dataclass(frozen=True)
class Measurement:
    """A modelled reading and its gradients.

    Attributes:
        value: The reading, in [m].
        d_parameters: Gradient by the parameters (SI), shape (n,).
        d_actuated: Gradient by the actuated readings, shape (n_act,).
        origin: Ray origin in the world, in [m].
        hit: Ray's point on the target, in [m].
    """

    value: float
    d_parameters: np.ndarray
    d_actuated: np.ndarray
    origin: np.ndarray
    hit: np.ndarray


def plane_distance(
    kinematics: ClosedChainKinematics,
    sensor: LaserSensor,
    plane_height: float,
    actuated: Sequence[float],
    keys: Sequence[str],
) -> Measurement:
    """Distance read on the plane ``z = plane_height`` [m] at the given actuated readings.

    The generic ``distance`` kind on a horizontal plane, with gradients by the parameters
    ``keys`` and the readings.
    """
    kinematics.solve(actuated)
    model = DistanceMeasurement("plane", sensor.frame, (0.0, 0.0, plane_height), (0.0, 0.0, 1.0))
    t, dt_p, dt_a, o, u = model.rays(one(kinematics.frame_derivatives(sensor.frame, keys)))
    return Measurement(float(t[0]), dt_p[0], dt_a[0], o[0], o[0] + t[0] * u[0])


def rim_targets(cylinders: Sequence) -> list[RimTarget]:
    """The ``edge`` kind's targets of the campaign's vertical cylinders (``Cylinder``: centre
    ``(x, y)``, radius and top height, [m])."""
    return [RimTarget((float(c.center[0]), float(c.center[1]), float(c.top)), float(c.radius)) for c in cylinders]


def edge_residual(
    kinematics: ClosedChainKinematics,
    sensor: LaserSensor,
    center: Sequence[float],
    radius: float,
    top: float,
    actuated: Sequence[float],
    keys: Sequence[str],
) -> Measurement:
    """Distance of the spot on a cylinder's top plane from its rim, ``|s_xy - c| - rho`` [m].

    The generic ``edge`` kind on a vertical cylinder. Zero when the readings are those of a
    detected edge under the true parameters.
    """
    kinematics.solve(actuated)
    target = RimTarget((float(center[0]), float(center[1]), float(top)), float(radius))
    residual = EdgeMeasurement("edges", sensor.frame, (target,)).residual(kinematics, np.zeros(1), keys)
    return Measurement(float(residual.value[0]), residual.d_parameters[0], residual.d_actuated[0], residual.origin, residual.hit)


def plane_distances(
    kinematics: ClosedChainKinematics,
    sensor: LaserSensor,
    plane_height: float,
    actuated: np.ndarray,
    keys: Sequence[str],
) -> tuple[np.ndarray, ...]:
    """:func:`plane_distance` for every row of ``actuated`` (V, n_act), in one batched pass.

    Returns:
        Distances (V,) [m], their gradients by the parameters (V, n) and by the readings
        (V, n_act), the ray origins and hits (V, 3) [m].

    Raises:
        RowError: A row the loops cannot be closed at (carries the row index).
    """
    model = DistanceMeasurement("plane", sensor.frame, (0.0, 0.0, plane_height), (0.0, 0.0, 1.0))
    t, dt_p, dt_a, o, u = model.rays(kinematics.frame_derivatives_many(sensor.frame, actuated, keys))
    return t, dt_p, dt_a, o, o + t[:, None] * u


def edge_residuals(
    kinematics: ClosedChainKinematics,
    sensor: LaserSensor,
    targets: Sequence[RimTarget],
    target_index: np.ndarray,
    actuated: np.ndarray,
    keys: Sequence[str],
) -> Residual:
    """:func:`edge_residual` for every row (cylinder ``target_index[k]``, readings ``actuated[k]``).

    Raises:
        RowError: A row the loops cannot be closed at (carries the row index).
    """
    model = EdgeMeasurement("edges", sensor.frame, targets)
    frames = kinematics.frame_derivatives_many(sensor.frame, actuated, keys)
    return model.residuals(frames, np.asarray(target_index, dtype=float).reshape(-1, 1))
