"""Placement errors of the targets: the plane and the cylinders moved as one rigid body.

In the paper's experiments (section 7) the errors are given to the plane, not to the robot:
the plate carrying the cylinders sits on a precision turntable with fine translations
``d_xP, d_yP`` and rotations ``delta_xP, delta_yP, delta_zP`` (and, here, a height ``d_zP``).
A point of the targets whose nominal world coordinates are ``x`` then sits at

    x_world = c + t + R (x - c),    R = Rz(delta_zP) Ry(delta_yP) Rx(delta_xP),  t = (d_xP, d_yP, d_zP)

with ``c`` the turntable's centre of rotation (default: on the plane, below the base). The
readings depend only on where the robot is relative to the targets, so the targets' error is
the same as moving the robot base by the inverse motion: in the targets' nominal frame the base
is at ``R^T R_b`` and ``c + R^T (p_b - c - t)``. That base placement, written in the base keys,
is :meth:`TargetFrame.equivalent_base`. To first order a plane tilt ``delta_xP`` is a base tilt
``-delta_xP`` *and* a base shift ``d_y = -delta_xP (z_b - z_c)``: the pivot is below the base.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from identification.errors import InvalidValueError

__all__ = ["TARGET_KEYS", "TargetFrame"]

#: Keys of the targets' placement errors (mm, deg), the paper's ``d_xP ... delta_zP``.
TARGET_KEYS = ("plane_d_x_mm", "plane_d_y_mm", "plane_d_z_mm", "plane_delta_x_deg", "plane_delta_y_deg",
               "plane_delta_z_deg")
_BASE_KEYS = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg")


@dataclass(frozen=True)
class TargetFrame:
    """Where the targets really are: their error as a rigid motion about a pivot.

    Attributes:
        translation: ``(d_xP, d_yP, d_zP)``, in [m].
        rpy: ``(delta_xP, delta_yP, delta_zP)``, in [rad], applied as ``Rz Ry Rx``.
        pivot: Centre of rotation ``c`` in the world, in [m].
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("translation", "rpy", "pivot"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise InvalidValueError(name, getattr(self, name), "needs 3 finite numbers")
            object.__setattr__(self, name, values)

    @classmethod
    def from_mm_deg(cls, values: Mapping[str, float], pivot: Sequence[float]) -> TargetFrame:
        """From ``TARGET_KEYS`` values in mm and deg (missing keys are 0), pivot in [m].

        Raises:
            InvalidValueError: An unknown key, naming the valid ones.
        """
        for key in values:
            if key not in TARGET_KEYS:
                raise InvalidValueError(key, values[key], f"unknown target key; valid: {', '.join(TARGET_KEYS)}")
        return cls(
            translation=tuple(1e-3 * values.get(k, 0.0) for k in TARGET_KEYS[:3]),
            rpy=tuple(math.radians(values.get(k, 0.0)) for k in TARGET_KEYS[3:]),
            pivot=tuple(pivot),
        )

    @property
    def rotation(self) -> np.ndarray:
        """``R = Rz Ry Rx`` of the targets' error (3x3)."""
        return pin.rpy.rpyToMatrix(*self.rpy)

    @property
    def placement(self) -> pin.SE3:
        """The targets' motion as one placement: ``x -> c + t + R (x - c)``."""
        c = np.asarray(self.pivot)
        return pin.SE3(self.rotation, c + np.asarray(self.translation) - self.rotation @ c)

    def to_targets(self, point_in_world: Sequence[float]) -> np.ndarray:
        """A world point [m] in the targets' nominal coordinates, ``c + R^T (x - c - t)`` [m]."""
        c = np.asarray(self.pivot)
        return c + self.rotation.T @ (np.asarray(point_in_world, dtype=float) - c - np.asarray(self.translation))

    def ray_to_targets(self, origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A laser ray (origin [m], unit direction) in the targets' nominal coordinates."""
        return self.to_targets(origin), self.rotation.T @ np.asarray(direction, dtype=float)

    def equivalent_base(
        self, base_position: Sequence[float], base_mm_deg: Mapping[str, float] | None = None
    ) -> dict[str, float]:
        """The base errors (mm, deg) that place the robot relative to nominal targets as the
        true base is placed relative to these targets.

        Args:
            base_position: Nominal base position ``[X0, Y0, Z0]`` in the world, in [m].
            base_mm_deg: The robot's own base errors (mm, deg), default none.

        Returns:
            The six base keys, mm and deg.
        """
        values = dict(base_mm_deg or {})
        rotation = pin.rpy.rpyToMatrix(*(math.radians(values.get(k, 0.0)) for k in _BASE_KEYS[3:]))
        shift_m = 1e-3 * np.array([values.get(k, 0.0) for k in _BASE_KEYS[:3]])
        position = np.asarray(base_position, dtype=float) + shift_m
        seen_rotation = self.rotation.T @ rotation
        seen_position = self.to_targets(position)
        rpy = pin.rpy.matrixToRpy(seen_rotation)
        shift = (seen_position - np.asarray(base_position, dtype=float)) * 1e3
        return {
            "d_x_mm": float(shift[0]), "d_y_mm": float(shift[1]), "d_z_mm": float(shift[2]),
            "delta_x_deg": math.degrees(rpy[0]), "delta_y_deg": math.degrees(rpy[1]),
            "delta_z_deg": math.degrees(rpy[2]),
        }
