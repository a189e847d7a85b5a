"""``contact``: readings at which a point of a frame touches a plane (touch or bed probe).

The recorded readings are those at the trigger, so the modelled point lies on the plane, or at
the probe's trigger height ``b`` above it (the key ``<name>_bias_mm``, 0 unless identified):

    r = n.(o + R p_f - P0) - b        (1 row, m)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from identification.measurements.measurement import (
    Measurement,
    Residual,
    RowDrawing,
    TableReader,
    TargetShape,
    plane_setup,
    point_on_frame,
    point_setup,
)

__all__ = ["ContactMeasurement"]


class ContactMeasurement(Measurement):
    """Probe triggers of a frame's point on a plane.

    Args:
        name: The measurement set's name.
        frame: The frame carrying the probe tip (a printer's nozzle frame).
        point: The probe tip in the frame, in [m].
        plane_point: A point of the plane in the world, in [m].
        plane_normal: The plane's normal in the world (normalised here).
        noise_mm: Known std of the trigger height, in mm, or None.
    """

    kind = "contact"
    records_events = True
    columns = ()
    units = ("mm",)
    reads_point = True
    #: ``<name>_bias_mm``: the trigger height, the tip's height above the plane when it fires
    bias_sign = -1.0
    required_keys = ("plane_point_mm", "plane_normal")
    optional_keys = ("point_mm",)

    def __init__(
        self,
        name: str,
        frame: str,
        point: Sequence[float] = (0.0, 0.0, 0.0),
        plane_point: Sequence[float] = (0.0, 0.0, 0.0),
        plane_normal: Sequence[float] = (0.0, 0.0, 1.0),
        **noise,
    ) -> None:
        super().__init__(name, frame, **noise)
        self.point = np.asarray(point, dtype=float).reshape(3).copy()
        self.plane_point = np.asarray(plane_point, dtype=float).reshape(3).copy()
        normal = np.asarray(plane_normal, dtype=float).reshape(3)
        self.plane_normal = normal / np.linalg.norm(normal)

    @classmethod
    def options_from_table(cls, table: Mapping[str, Any], reader: TableReader, where: str) -> dict[str, Any]:
        options = {}
        if "point_mm" in table:
            options["point"] = reader.vector(table["point_mm"], f"{where}.point_mm", 3) * 1e-3
        options["plane_point"] = reader.vector(table["plane_point_mm"], f"{where}.plane_point_mm", 3) * 1e-3
        options["plane_normal"] = reader.direction(table["plane_normal"], f"{where}.plane_normal")
        return options

    def options_to_table(self) -> dict[str, Any]:
        return {
            "point_mm": (self.point * 1e3).tolist(),
            "plane_point_mm": (self.plane_point * 1e3).tolist(),
            "plane_normal": self.plane_normal.tolist(),
        }

    def setup_values(self):
        return (*point_setup(self), *plane_setup(self))

    def residuals(self, frames, observed) -> Residual:
        p, dp, da = point_on_frame(frames, self.point)
        n = self.plane_normal
        gap = (p - self.plane_point) @ n
        return Residual(
            gap[:, None], np.einsum("i,pik->pk", n, dp)[:, None], np.einsum("i,pik->pk", n, da)[:, None],
            p, p - gap[:, None] * n,
        )

    def drawing(self, frames, observed, offset: float = 0.0) -> RowDrawing:
        """The modelled point is the tip; the reading puts it on the plane (at the trigger height
        above it): ``tip - r n``."""
        residual = self.residuals(frames, observed)
        value = residual.value + offset
        tip = residual.origin
        return RowDrawing(value, frames.position.copy(), tip, tip - value[:, :1] * self.plane_normal)

    def target_shapes(self) -> tuple[TargetShape, ...]:
        return (TargetShape(self.plane_point.copy(), self.plane_normal.copy()),)
