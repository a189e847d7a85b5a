"""The preliminary reference campaign of section 7c: register the targets, then calibrate against them.

Where the plane and the cylinders really are in the world is not known: the two stages identify
the robot *relative to the targets*, ``B = T_P^-1 T_b`` (:mod:`.target_frame`). The paper's way
out is a first series of measurements, the same two stages run once with the robot in a known
reference state (the controller's offsets at zero, the base where it was installed), which
registers the targets: ``T_P = T_b,ref B_ref^-1``. Every later campaign (after maintenance, after
the robot was moved on the line) is identified as usual, ``B``, and turned into the robot's own
errors in the world, ``T_b = T_P B``, with the offsets counted from the reference's.

Protocol: the reference campaign is the set-up's grid and sweep, run before any error is given
to the robot (or the turntable); :func:`register_targets` takes its nine identified values, and
:meth:`TargetRegistration.robot_errors` converts any later campaign's nine.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from identification.delta4.target_frame import TargetFrame

__all__ = ["TargetRegistration", "register_targets"]

_BASE = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg")
_OFFSETS = ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")


def _placement(base_position: Sequence[float], values: Mapping[str, float]) -> pin.SE3:
    rotation = pin.rpy.rpyToMatrix(*(math.radians(values.get(k, 0.0)) for k in _BASE[3:]))
    position = np.asarray(base_position, dtype=float) + 1e-3 * np.array([values.get(k, 0.0) for k in _BASE[:3]])
    return pin.SE3(rotation, position)


def _errors(base_position: Sequence[float], placement: pin.SE3) -> dict[str, float]:
    shift = (placement.translation - np.asarray(base_position, dtype=float)) * 1e3
    angles = np.degrees(pin.rpy.matrixToRpy(placement.rotation))
    return dict(zip(_BASE, map(float, [*shift, *angles])))


@dataclass(frozen=True)
class TargetRegistration:
    """The targets' placement in the world, registered by a reference campaign.

    Attributes:
        targets: Where the plane and cylinders are, as a rigid motion about ``pivot``.
        base_position: Nominal base position ``[X0, Y0, Z0]`` in the world, in [m].
        reference_offsets: The reference robot's joint offsets as identified (deg): later
            offsets are counted from them.
        reference_base: The base errors (mm, deg) the reference robot was taken to have.
    """

    targets: TargetFrame
    base_position: tuple[float, float, float]
    reference_offsets: dict[str, float]
    reference_base: dict[str, float]

    def robot_errors(self, identified_mm_deg: Mapping[str, float]) -> dict[str, float]:
        """The robot's own nine errors (mm, deg) from a campaign's identified values.

        Base: ``T_b = T_P B``; offsets: identified minus the reference's.
        """
        seen = _placement(self.base_position, identified_mm_deg)
        base = _errors(self.base_position, self.targets.placement * seen)
        offsets = {k: identified_mm_deg.get(k, 0.0) - self.reference_offsets.get(k, 0.0) for k in _OFFSETS}
        return {**base, **offsets}


def register_targets(
    reference_mm_deg: Mapping[str, float],
    base_position: Sequence[float],
    pivot: Sequence[float],
    reference_base_mm_deg: Mapping[str, float] | None = None,
) -> TargetRegistration:
    """Register the targets from the reference campaign's identified nine (mm, deg).

    Args:
        reference_mm_deg: What the two stages identified in the reference campaign.
        base_position: Nominal base position in the world, in [m].
        pivot: The pivot to express the targets' placement about (the turntable's centre), [m].
        reference_base_mm_deg: The base errors the reference robot is known to have (default:
            none, the installed position is the reference).

    Returns:
        ``T_P = T_b,ref B_ref^-1`` as a :class:`TargetFrame`, and the reference offsets.
    """
    reference_base = dict(reference_base_mm_deg or {})
    t_p = _placement(base_position, reference_base) * _placement(base_position, reference_mm_deg).inverse()
    c = np.asarray(pivot, dtype=float)
    rotation = t_p.rotation
    translation = t_p.translation - c + rotation @ c  # x_world = c + t + R (x - c)
    targets = TargetFrame(tuple(translation), tuple(pin.rpy.matrixToRpy(rotation)), tuple(c))
    return TargetRegistration(
        targets=targets,
        base_position=tuple(float(v) for v in base_position),
        reference_offsets={k: float(reference_mm_deg.get(k, 0.0)) for k in _OFFSETS},
        reference_base=reference_base,
    )
