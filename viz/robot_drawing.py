"""Placements of a pinocchio robot's visual geometries."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from viz.errors import ArrayShapeError

__all__ = ["RobotDrawing"]


@dataclass(frozen=True)
class RobotDrawing:
    """A robot model and its visual geometries, as drawn under ``/<name>``.

    Attributes:
        name: Scene path of the robot.
        model: Kinematic model.
        visual_model: Visual geometries attached to the model's joints.
    """

    name: str
    model: pin.Model
    visual_model: pin.GeometryModel
    _data: pin.Data = field(init=False, repr=False, compare=False)
    _visual_data: pin.GeometryData = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_data", self.model.createData())
        object.__setattr__(self, "_visual_data", pin.GeometryData(self.visual_model))

    @property
    def geometry_names(self) -> tuple[str, ...]:
        """Names of the visual geometries, in the visual model's order."""
        return tuple(g.name for g in self.visual_model.geometryObjects)

    def placements(self, q: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """World placements of the visual geometries at configuration ``q``.

        Args:
            q: Configuration of shape (model.nq,), joint angles in [rad], lengths in [m].

        Returns:
            For each geometry name, the 4x4 homogeneous transform oMg (world from geometry).
        """
        q_arr = np.asarray(q, dtype=float)
        if q_arr.shape != (self.model.nq,):
            raise ArrayShapeError(f"q of robot {self.name!r}", f"({self.model.nq},)", q_arr.shape)
        pin.forwardKinematics(self.model, self._data, q_arr)
        pin.updateGeometryPlacements(self.model, self._data, self.visual_model, self._visual_data)
        return {
            g.name: np.array(self._visual_data.oMg[i].homogeneous)
            for i, g in enumerate(self.visual_model.geometryObjects)
        }
