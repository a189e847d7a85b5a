"""The paper's first-order model of both stages, as an option beside the exact one.

Maurine and Dombre linearise the base rotation, ``R ~ I + [delta]x`` (section 4), and keep the
exact direct kinematics ``[X_t Y_t Z_t] = DKE(theta + theta_off)`` of the plate centre in the
base frame. With the sensor on the plate axis, ``Z_c`` below the plate centre:

* stage 1 reads ``d_i ~ Z - h_P`` (the ray taken vertical, its length the height of ``O_c``):

      d_i(p) = Z0 + d_z + Z_t + Z_c + delta_x Y_t - delta_y X_t - h_P

* stage 2 puts the detected edge at the sensor origin's horizontal coordinates (the spot taken
  right below ``O_c``):

      X = X0 + X_t + delta_y (Z_t + Z_c) - delta_z Y_t + d_x
      Y = Y0 + Y_t - delta_x (Z_t + Z_c) + delta_z X_t + d_y
      r_j(p) = (sqrt((X - x_c)^2 + (Y - y_c)^2) - rho) / sigma_j

The exact model (:class:`PlaneStage`, :class:`EdgeStage`) differs from stage 1's by second-order
terms of the tilt (``(delta_x^2 + delta_y^2) / 2`` times the ~0.63 m from the base to ``O_c``,
plus the ray's ``1 / cos``), which a constant of d_z mostly takes up. Stage 2's differs already at
first order: the spot on a cylinder top lies ``tau (delta_y, -delta_x)`` from below ``O_c``
(``tau`` the stand-off), so the first-order d_x, d_y carry the tilt times the stand-off.

The first-order stages wrap the exact ones (same visits, weights, scales and held values) and
replace their predictions; they fit with :func:`identification.fit.least_squares.fit`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from identification.delta4.edge_stage import EdgeStage
from identification.delta4.plane_stage import PlaneStage
from identification.fit.least_squares import FitResult, fit

__all__ = ["FirstOrderEdgeStage", "FirstOrderPlaneStage", "plate_kinematics"]

_OFFSETS = ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")


def plate_kinematics(kinematics, values: dict[str, float], joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``DKE(theta + theta_off)``: plate centre in the base frame [m] and its derivative by the
    three offsets, (3, 3) [m/rad], with every other parameter at zero."""
    kinematics.set_parameters({k: values.get(k, 0.0) for k in _OFFSETS})
    kinematics.solve(joints)
    frame = kinematics.frame_derivatives("plate", _OFFSETS)
    return frame.position - np.asarray(kinematics.base_position, dtype=float), frame.d_position_d_parameters


class _FirstOrder:
    """Shared parts: the wrapped exact stage, its keys and held values."""

    def __init__(self, exact) -> None:
        self.exact = exact
        self.kinematics = exact.kinematics
        self.keys = exact.keys
        self.sensor_z = float(self._sensor_offset()[2])

    def _sensor_offset(self) -> np.ndarray:
        robot = self.kinematics.robot
        frame = robot.model.frames[robot.frame_id(self.exact.sensor.frame)]
        return np.asarray(frame.placement.translation, dtype=float)

    def values(self, x: np.ndarray) -> dict[str, float]:
        """All parameter values (SI) for the identified values ``x`` (SI)."""
        return self.exact.values(x)

    def solve(self, x0: Sequence[float] | None = None) -> FitResult:
        """Identify the keys with the first-order model."""
        return fit(self.evaluate, self.keys, x0)


class FirstOrderPlaneStage(_FirstOrder):
    """Stage 1 on the paper's ``d_i ~ Z - h_P``, with the visits and weights of ``exact``.

    Args:
        exact: The exact stage-1 problem, whose readings, combination and held values are used.
    """

    def __init__(self, exact: PlaneStage) -> None:
        super().__init__(exact)

    def predictions(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """First-order distance of every visit [m] and its Jacobian by ``keys`` (SI)."""
        keys = self.keys if keys is None else tuple(keys)
        v = self.values(x)
        dx, dy = v.get("delta_x_deg", 0.0), v.get("delta_y_deg", 0.0)
        base_z = float(self.kinematics.base_position[2]) + v.get("d_z_mm", 0.0)
        values = np.empty(len(self.exact.visits))
        jacobian = np.zeros((len(values), len(keys)))
        for i, visit in enumerate(self.exact.visits):
            (xt, yt, zt), dp = plate_kinematics(self.kinematics, v, visit.joints)
            values[i] = base_z + zt + self.sensor_z + dx * yt - dy * xt - self.exact.plane_height
            grads = {"delta_x_deg": yt, "delta_y_deg": -xt, "d_z_mm": 1.0}
            for k, key in enumerate(_OFFSETS):
                grads[key] = dp[2, k] + dx * dp[1, k] - dy * dp[0, k]
            jacobian[i] = [grads.get(key, 0.0) for key in keys]
        return values, jacobian

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Combined-knot residuals [m] and their Jacobian, as :meth:`PlaneStage.evaluate`."""
        values, jacobian = self.predictions(x, keys)
        groups = self.exact.groups
        r = np.array([w @ values[rows] for rows, w in groups]) - self.exact.observed
        j = np.array([w @ jacobian[rows] for rows, w in groups])
        return r, j


class FirstOrderEdgeStage(_FirstOrder):
    """Stage 2 on the sensor origin's first-order coordinates, as the paper writes it.

    Args:
        exact: The exact stage-2 problem, whose detections, residual scales and held values
            (stage 1's estimates) are used.
    """

    def __init__(self, exact: EdgeStage) -> None:
        super().__init__(exact)

    def sensor_points(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """First-order ``(X, Y)`` of ``O_c`` at each detection (N, 2) [m] and their derivatives
        by ``keys`` (N, 2, n)."""
        keys = self.keys if keys is None else tuple(keys)
        v = self.values(x)
        ax, ay, az = (v.get(k, 0.0) for k in ("delta_x_deg", "delta_y_deg", "delta_z_deg"))
        x0, y0, _ = (float(c) for c in self.kinematics.base_position)
        points = np.empty((len(self.exact.joints), 2))
        derivatives = np.zeros((len(points), 2, len(keys)))
        for j, joints in enumerate(self.exact.joints):
            (xt, yt, zt), dp = plate_kinematics(self.kinematics, v, joints)
            lever = zt + self.sensor_z
            points[j] = (x0 + xt + ay * lever - az * yt + v.get("d_x_mm", 0.0),
                         y0 + yt - ax * lever + az * xt + v.get("d_y_mm", 0.0))
            grads = {
                "d_x_mm": (1.0, 0.0), "d_y_mm": (0.0, 1.0), "delta_z_deg": (-yt, xt),
                "delta_x_deg": (0.0, -lever), "delta_y_deg": (lever, 0.0),
            }
            for k, key in enumerate(_OFFSETS):
                grads[key] = (dp[0, k] + ay * dp[2, k] - az * dp[1, k], dp[1, k] - ax * dp[2, k] + az * dp[0, k])
            derivatives[j] = np.array([grads.get(key, (0.0, 0.0)) for key in keys]).T
        return points, derivatives

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scaled rim residuals of ``O_c``'s coordinates and their Jacobian by ``keys``."""
        points, derivatives = self.sensor_points(x, keys)
        centres = np.array([self.exact.cylinders[i].center for i in self.exact.cylinder_index])
        radii = np.array([self.exact.cylinders[i].radius for i in self.exact.cylinder_index])
        offset = points - centres
        distance = np.hypot(offset[:, 0], offset[:, 1])
        normal = offset / distance[:, None]
        r = (distance - radii) / self.exact.scale
        j = np.einsum("nc,nck->nk", normal, derivatives) / self.exact.scale[:, None]
        return r, j
