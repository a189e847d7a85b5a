"""The laser displacement sensor and what it reads on the targets, with exact derivatives.

The sensor sits at the origin ``o`` of a frame of the robot and looks along that frame's -z
axis ``u`` (world). Both targets are horizontal or vertical in the world:

* range mode on the plane ``z = h``: the distance along the ray is ``t = (h - o_z) / u_z``;
* detection mode on a vertical cylinder (centre ``c``, radius ``rho``, top ``z_top``): the spot
  on the top plane is ``s = o + tau u`` with ``tau = (z_top - o_z) / u_z``; it is on the rim when
  ``g = |s_xy - c| - rho`` vanishes.

Derivatives use a frame's world displacement ``do`` and rotation ``dw`` (so ``du = dw x u``):
``dt = -(do_z u_z + (h - o_z) du_z) / u_z^2``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from delta_pin import ClosedChainKinematics

__all__ = ["LaserSensor", "Measurement", "edge_residual", "plane_distance"]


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


def _ray(kinematics: ClosedChainKinematics, sensor: LaserSensor, keys: Sequence[str]):
    frame = kinematics.frame_derivatives(sensor.frame, keys)
    u = -frame.rotation[:, 2]
    # du = dw x u = -[u]x dw for every column at once
    minus_skew_u = np.array([[0.0, u[2], -u[1]], [-u[2], 0.0, u[0]], [u[1], -u[0], 0.0]])
    du_p = minus_skew_u @ frame.d_rotation_d_parameters
    du_a = minus_skew_u @ frame.d_rotation_d_actuated
    return frame, u, du_p, du_a


def _ray_length(o_z, u_z, height, do_z, du_z):
    t = (height - o_z) / u_z
    dt = -(do_z * u_z + (height - o_z) * du_z) / (u_z * u_z)
    return t, dt


def plane_distance(
    kinematics: ClosedChainKinematics,
    sensor: LaserSensor,
    plane_height: float,
    actuated: Sequence[float],
    keys: Sequence[str],
) -> Measurement:
    """Distance read on the plane ``z = plane_height`` [m] at the given actuated readings.

    ``t = (h - o_z) / u_z``, with gradients by the parameters ``keys`` and the readings.
    """
    kinematics.solve(actuated)
    frame, u, du_p, du_a = _ray(kinematics, sensor, keys)
    o = frame.position
    t, dt_p = _ray_length(o[2], u[2], plane_height, frame.d_position_d_parameters[2], du_p[2])
    _, dt_a = _ray_length(o[2], u[2], plane_height, frame.d_position_d_actuated[2], du_a[2])
    return Measurement(float(t), dt_p, dt_a, o.copy(), o + t * u)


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

    Zero when the readings are those of a detected edge under the true parameters.
    """
    kinematics.solve(actuated)
    frame, u, du_p, du_a = _ray(kinematics, sensor, keys)
    o = frame.position
    c = np.asarray(center, dtype=float)
    tau, dtau_p = _ray_length(o[2], u[2], top, frame.d_position_d_parameters[2], du_p[2])
    _, dtau_a = _ray_length(o[2], u[2], top, frame.d_position_d_actuated[2], du_a[2])
    s = o + tau * u
    offset = s[:2] - c
    rim = float(np.hypot(offset[0], offset[1]))
    normal = offset / rim if rim > 0.0 else np.zeros(2)
    ds_p = frame.d_position_d_parameters[:2] + np.outer(u[:2], dtau_p) + tau * du_p[:2]
    ds_a = frame.d_position_d_actuated[:2] + np.outer(u[:2], dtau_a) + tau * du_a[:2]
    return Measurement(rim - radius, normal @ ds_p, normal @ ds_a, o.copy(), s)
