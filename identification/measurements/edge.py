"""``edge``: readings at which a frame's laser spot crosses a cylinder's rim.

Cylinder ``k`` has its top face through ``c = (x_c, y_c, z_top)`` with unit axis ``n`` (vertical
by default) and radius ``rho``. The ray ``o + tau u`` (``u`` the frame's -z) meets the top plane
at ``s`` with ``tau = n.(c - o) / n.u``; at a detected edge the spot is on the rim:

    r = |s - c| - rho        (1 row, m)

    ds = do + u dtau + tau du,   d|s - c| = (s - c)/|s - c| . ds,

with ``e.du = e.(dw x u) = dw.(u x e)`` for any vector ``e`` (``du`` itself is never formed).

The noise is on the joint readings at the instant of detection, so a row's std is the joint
noise carried through ``dr/dq``.

In ``calibration.toml`` the cylinders are the list ``cylinders`` of inline tables
``{ center_mm = [x, y], radius_mm = r, top_mm = z, axis = [ax, ay, az] }`` (``axis`` optional);
a data row's ``target`` column is a cylinder's index in that list, written as an integer.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from identification.errors import InputFileError
from identification.measurements.distance import length_derivatives, plane_lengths
from identification.measurements.measurement import (
    Measurement,
    Residual,
    SetupValue,
    TableReader,
    TargetShape,
    cross_rows,
)

__all__ = ["EdgeMeasurement", "RimTarget"]

#: The keys of one of the ``cylinders`` tables.
_CYLINDER_KEYS = {"center_mm", "radius_mm", "top_mm", "axis"}


@dataclass(frozen=True)
class RimTarget:
    """A cylinder whose top rim the laser spot crosses.

    Attributes:
        center: Centre of the top face in the world, in [m] (3,).
        radius: Rim radius, in [m].
        axis: Unit axis of the cylinder in the world (the top face's normal).
    """

    center: tuple[float, float, float]
    radius: float
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


class EdgeMeasurement(Measurement):
    """Rim crossings of a laser spot on cylinders.

    Args:
        name: The measurement set's name.
        frame: The sensor frame (the ray is its -z axis).
        targets: The cylinders; a row's ``target`` column indexes them from 0.
        noise_deg: Known std of a revolute joint reading at a detection, in deg, or None.
        noise_mm: Known std of a prismatic joint reading at a detection, in mm, or None.
    """

    kind = "edge"
    records_events = True
    columns = ("target",)
    units = ("mm",)
    noise_on_joints = True
    required_keys = ("cylinders",)

    def __init__(self, name: str, frame: str, targets: Sequence[RimTarget], **noise) -> None:
        super().__init__(name, frame, **noise)
        self.targets = tuple(targets)
        self._centers = np.array([t.center for t in self.targets], dtype=float).reshape(-1, 3)
        axes = np.array([t.axis for t in self.targets], dtype=float).reshape(-1, 3)
        self._axes = axes / np.linalg.norm(axes, axis=1)[:, None] if len(axes) else axes
        self._radii = np.array([t.radius for t in self.targets], dtype=float)

    @classmethod
    def options_from_table(cls, table: Mapping[str, Any], reader: TableReader, where: str) -> dict[str, Any]:
        cylinders = table["cylinders"]
        if not isinstance(cylinders, list) or not cylinders:
            raise reader.error("must be a non-empty list of tables", f"{where}.cylinders")
        targets = []
        for k, cylinder in enumerate(cylinders):
            at = f"{where}.cylinders[{k}]"
            reader.table(cylinder, at, _CYLINDER_KEYS)
            for key in ("center_mm", "radius_mm", "top_mm"):
                if key not in cylinder:
                    raise reader.error("missing key", f"{at}.{key}")
            center = reader.vector(cylinder["center_mm"], f"{at}.center_mm", 2) * 1e-3
            top = reader.number(cylinder["top_mm"], f"{at}.top_mm") * 1e-3
            radius = reader.number(cylinder["radius_mm"], f"{at}.radius_mm", positive=True) * 1e-3
            axis = reader.direction(cylinder.get("axis", [0.0, 0.0, 1.0]), f"{at}.axis")
            targets.append(RimTarget((float(center[0]), float(center[1]), top), radius, tuple(map(float, axis))))
        return {"targets": targets}

    def options_to_table(self) -> dict[str, Any]:
        return {"cylinders": [
            {"center_mm": [c[0] * 1e3, c[1] * 1e3], "radius_mm": r * 1e3, "top_mm": c[2] * 1e3, "axis": a.tolist()}
            for c, r, a in zip(self._centers.tolist(), self._radii.tolist(), self._axes)
        ]}

    def setup_values(self) -> tuple[SetupValue, ...]:
        """Each cylinder's centre (x, y), top height and radius."""
        out = []
        for k in range(len(self.targets)):
            for label, column in (("center_mm x", 0), ("center_mm y", 1), ("top_mm", 2)):
                def moved(amount: float, k=k, column=column) -> EdgeMeasurement:
                    centers = self._centers.copy()
                    centers[k, column] += amount
                    return self.copy_with(_centers=centers)
                out.append(SetupValue(f"cylinders[{k}].{label}", "mm", moved))

            def grown(amount: float, k=k) -> EdgeMeasurement:
                radii = self._radii.copy()
                radii[k] += amount
                return self.copy_with(_radii=radii)
            out.append(SetupValue(f"cylinders[{k}].radius_mm", "mm", grown))
        return tuple(out)

    def check_observed(self, observed: np.ndarray, source: str, lines: Sequence[int]) -> None:
        for row, value in enumerate(observed[:, 0]):
            if value != int(value) or not 0 <= value < len(self.targets):
                raise InputFileError(
                    source, f"target {value:g} is not a cylinder index of the set-up (0 to "
                    f"{len(self.targets) - 1})", row=row + 1, line=lines[row], key="target",
                )

    def format_observed(self, values: np.ndarray) -> list[str]:
        # an index, not a length: written as one
        return [str(int(v)) for v in values]

    def from_file_units(self, values: Sequence[float]) -> np.ndarray:
        return np.asarray(values, dtype=float)

    def to_file_units(self, values: Sequence[float]) -> np.ndarray:
        return np.asarray(values, dtype=float)

    def residuals(self, frames, observed) -> Residual:
        index = np.asarray(observed[:, 0], dtype=int)
        c, n = self._centers[index], self._axes[index]
        o, u = frames.position.copy(), -frames.rotation[:, :, 2]
        tau, geometry = plane_lengths(o, u, c, n)
        s, offset, rim = _spots(o, u, tau, c)
        direction = np.divide(offset, rim[:, None], out=np.zeros_like(offset), where=rim[:, None] > 0.0)
        # e.ds = e.do + (e.u) dtau + tau dw.(u x e), e the direction
        along_direction = np.einsum("pi,pi->p", direction, u)[:, None]
        across = tau[:, None] * cross_rows(u, direction)

        def moved(do: np.ndarray, dw: np.ndarray) -> np.ndarray:
            dtau = length_derivatives(n, geometry, do, dw)
            return (np.einsum("pi,pik->pk", direction, do) + along_direction * dtau
                    + np.einsum("pi,pik->pk", across, dw))[:, None]

        return Residual(
            (rim - self._radii[index])[:, None],
            moved(frames.d_position_d_parameters, frames.d_rotation_d_parameters),
            moved(frames.d_position_d_actuated, frames.d_rotation_d_actuated),
            o, s,
        )

    def rim_gaps(self, origins: np.ndarray, directions: np.ndarray, index: np.ndarray) -> np.ndarray:
        """The residual's value for rays given as they are, without derivatives: how far [m]
        the spot of ray ``k`` (origin, unit direction, (P, 3) each) on cylinder ``index[k]``'s
        top plane lies outside its rim (a simulator's search for the crossings)."""
        index = np.asarray(index, dtype=int)
        c, n = self._centers[index], self._axes[index]
        tau, _ = plane_lengths(origins, directions, c, n)
        return _spots(origins, directions, tau, c)[2] - self._radii[index]

    def _reading_offset(self, observed: np.ndarray) -> np.ndarray:
        return np.zeros(1)

    def error_directions(self, frames, observed, residual) -> np.ndarray:
        """Away from the cylinder's axis, in its top face: a spot modelled farther out is a larger residual."""
        offset = residual.hit - self._centers[np.asarray(observed[:, 0], dtype=int)]
        norm = np.linalg.norm(offset, axis=1)[:, None]
        return np.divide(offset, norm, out=np.zeros_like(offset), where=norm > 0.0)

    def target_shapes(self) -> tuple[TargetShape, ...]:
        return tuple(TargetShape(c.copy(), a.copy(), float(r)) for c, a, r in zip(self._centers, self._axes, self._radii))


def _spots(o: np.ndarray, u: np.ndarray, tau: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, ...]:
    """The spots ``s = o + tau u``, their offsets from the top-face centres and their distances."""
    s = o + tau[:, None] * u
    offset = s - centers
    return s, offset, np.linalg.norm(offset, axis=1)
