"""``point``: a point fixed on a frame, measured in the world (laser tracker, CMM).

    r = o + R p_f - p_measured        (3 rows, m)

with ``o, R`` the frame's world pose and ``p_f`` the point in the frame (the key ``point_mm``,
the frame's origin if absent).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from identification.measurements.measurement import Measurement, Residual, TableReader, point_on_frame, point_setup

__all__ = ["PointMeasurement"]


class PointMeasurement(Measurement):
    """A tracker or CMM reading of a point fixed on a frame.

    Args:
        name: The measurement set's name.
        frame: The frame carrying the target (retro-reflector, probed point).
        point: The target in the frame, in [m].
        noise_mm: Known std of each coordinate, in mm, or None.
    """

    kind = "point"
    columns = ("x_mm", "y_mm", "z_mm")
    units = ("mm", "mm", "mm")
    reads_point = True
    optional_keys = ("point_mm",)

    def __init__(self, name: str, frame: str, point: Sequence[float] = (0.0, 0.0, 0.0), **noise) -> None:
        super().__init__(name, frame, **noise)
        self.point = np.asarray(point, dtype=float).reshape(3).copy()

    @classmethod
    def options_from_table(cls, table: Mapping[str, Any], reader: TableReader, where: str) -> dict[str, Any]:
        if "point_mm" not in table:
            return {}
        return {"point": reader.vector(table["point_mm"], f"{where}.point_mm", 3) * 1e-3}

    def options_to_table(self) -> dict[str, Any]:
        return {"point_mm": (self.point * 1e3).tolist()}

    def setup_values(self):
        return point_setup(self)

    def residuals(self, frames, observed) -> Residual:
        p, dp, da = point_on_frame(frames, self.point)
        return Residual(p - observed, dp, da, frames.position.copy(), p)
