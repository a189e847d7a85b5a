"""``distance``: a laser displacement sensor reading along a frame's -z axis to a plane.

The ray leaves the frame origin ``o`` along ``u = -R e_z``; the plane passes through ``P0``
with unit normal ``n`` (the keys ``plane_point_mm`` and ``plane_normal``). The distance read is

    t = n.(P0 - o) / n.u,        r = t + b - t_measured        (1 row, m)

(``b``: the sensor's zero error, the key ``<name>_bias_mm``, 0 unless identified)

and, with ``do`` and ``du = dw x u`` the ray's first-order motion,

    dt = -(n.do (n.u) + n.(P0 - o) n.du) / (n.u)^2,    n.du = n.(dw x u) = dw.(u x n)

(the last by the triple product: ``du`` itself is never formed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from identification.measurements.measurement import (
    Measurement,
    Residual,
    TableReader,
    TargetShape,
    cross_rows,
    plane_setup,
)

__all__ = ["DistanceMeasurement", "length_derivatives", "plane_lengths"]


def plane_lengths(o, u, points, normals):
    """Lengths ``t = n.(P0 - o) / n.u`` (P,) along rays ``o + t u`` (P, 3 each) to planes through
    ``points`` with unit ``normals`` ((3,) for one plane or (P, 3), one per ray), and what
    :func:`length_derivatives` needs of them: ``n.u``, ``n.(P0 - o)`` (P,) and ``u x n`` (P, 3)."""
    if np.ndim(normals) == 1:
        along = u @ normals
        gap = (points - o) @ normals
    else:
        along = np.einsum("pi,pi->p", normals, u)
        gap = np.einsum("pi,pi->p", normals, points - o)
    return gap / along, (along, gap, cross_rows(u, normals))


def length_derivatives(normals, geometry, do, dw):
    """``dt`` (P, n) of :func:`plane_lengths` (its ``geometry``) for the rays' motions: origins
    ``do`` (P, 3, n) and world angular displacements ``dw`` (P, 3, n) of the frames, whose -z the
    rays are.

    ``dt = -(n.do (n.u) + n.(P0 - o) n.du) / (n.u)^2`` with ``n.du = n.(dw x u) = dw.(u x n)``."""
    along, gap, across = geometry
    if np.ndim(normals) == 1:
        n_do = np.einsum("i,pik->pk", normals, do)
    else:
        n_do = np.einsum("pi,pik->pk", normals, do)
    n_du = np.einsum("pi,pik->pk", across, dw)
    return (n_do * along[:, None] + gap[:, None] * n_du) * (-1.0 / (along * along))[:, None]


class DistanceMeasurement(Measurement):
    """Laser distances from a frame to a plane.

    Args:
        name: The measurement set's name.
        frame: The sensor frame (the ray is its -z axis).
        plane_point: A point of the plane in the world, in [m].
        plane_normal: The plane's normal in the world (normalised here).
        noise_mm: Known std of one distance, in mm, or None.
    """

    kind = "distance"
    columns = ("distance_mm",)
    units = ("mm",)
    #: ``<name>_bias_mm``: the sensor's zero error, read = true distance + bias
    bias_sign = 1.0
    required_keys = ("plane_point_mm", "plane_normal")

    def __init__(
        self,
        name: str,
        frame: str,
        plane_point: Sequence[float],
        plane_normal: Sequence[float] = (0.0, 0.0, 1.0),
        **noise,
    ) -> None:
        super().__init__(name, frame, **noise)
        self.plane_point = np.asarray(plane_point, dtype=float).reshape(3).copy()
        normal = np.asarray(plane_normal, dtype=float).reshape(3)
        self.plane_normal = normal / np.linalg.norm(normal)

    @classmethod
    def options_from_table(cls, table: Mapping[str, Any], reader: TableReader, where: str) -> dict[str, Any]:
        return {
            "plane_point": reader.vector(table["plane_point_mm"], f"{where}.plane_point_mm", 3) * 1e-3,
            "plane_normal": reader.direction(table["plane_normal"], f"{where}.plane_normal"),
        }

    def options_to_table(self) -> dict[str, Any]:
        return {"plane_point_mm": (self.plane_point * 1e3).tolist(), "plane_normal": self.plane_normal.tolist()}

    def setup_values(self):
        return plane_setup(self)

    def rays(self, frames):
        """``(t, dt_p, dt_a, o, u)`` for a batch of solves."""
        o, u = frames.position.copy(), -frames.rotation[:, :, 2]
        n = self.plane_normal
        t, geometry = plane_lengths(o, u, self.plane_point, n)
        dt_p = length_derivatives(n, geometry, frames.d_position_d_parameters, frames.d_rotation_d_parameters)
        dt_a = length_derivatives(n, geometry, frames.d_position_d_actuated, frames.d_rotation_d_actuated)
        return t, dt_p, dt_a, o, u

    def residuals(self, frames, observed) -> Residual:
        t, dt_p, dt_a, o, u = self.rays(frames)
        return Residual((t - observed[:, 0])[:, None], dt_p[:, None], dt_a[:, None], o, o + t[:, None] * u)

    def error_directions(self, frames, observed, residual) -> np.ndarray:
        """Along the ray: a longer modelled distance is a larger residual."""
        return -frames.rotation[:, :, 2]

    def target_shapes(self) -> tuple[TargetShape, ...]:
        return (TargetShape(self.plane_point.copy(), self.plane_normal.copy()),)
