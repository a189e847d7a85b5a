"""Section 5's averaging of the edge readings at theta4 and theta4 + pi, beside the per-detection fit.

The paper detects every rim crossing twice, with the sensor turned by theta4 and theta4 + pi, and
feeds the fit the *mean* of the two recorded joint vectors. A sensor mounted ``d`` off the plate
axis puts the spot at ``+d`` and ``-d`` about the plate centre in the two sweeps, so the plate is
at ``rim - d`` and ``rim + d`` at the detections; the mean is where an on-axis sensor would have
detected the rim, to first order, and the mounting error drops out before the fit.

The per-detection fit (:class:`EdgeStage` on every row) gets the same cancellation from least
squares when the two rows' Jacobians are equal, which they are to first order in ``d``; so is the
information: two readings of noise ``sigma`` or their mean of noise ``sigma / sqrt(2)``.
:func:`averaged_edge_bound` gives the averaged design's Cramer-Rao bound beside
:func:`identification.delta4.cramer_rao.edge_stage_bound`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from delta_pin.closed_chain import ClosedChainKinematics
from identification.delta4.cramer_rao import Observability, edge_stage_design, observability
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.setup import CampaignSetup, Cylinder
from identification.errors import InvalidValueError

__all__ = ["average_edge_detections", "averaged_edge_bound", "averaged_edge_stage", "pair_edge_detections"]


def _same_angle(a: float, b: float, tolerance: float = 1e-9) -> bool:
    return abs(math.remainder(a - b, 2.0 * math.pi)) < tolerance


def pair_edge_detections(
    cylinder_index: Sequence[int], joints: np.ndarray, theta4_column: int = 3
) -> list[tuple[int, int]]:
    """Pairs of rows ``(i, j)``: the same rim crossing at theta4 (row i) and theta4 + pi (row j).

    Each cylinder's detections must come at exactly two values of theta4, half a turn apart, as
    many at each; they are paired in the order recorded (a sweep crosses the rims in order).

    Raises:
        InvalidValueError: A cylinder seen at one theta4, at more than two, at two not half a
            turn apart, or with unequal counts.
    """
    cylinder_index = np.asarray(cylinder_index, dtype=int)
    joints = np.asarray(joints, dtype=float)
    pairs = []
    for cylinder in np.unique(cylinder_index):
        rows = np.flatnonzero(cylinder_index == cylinder)
        groups: list[tuple[float, list[int]]] = []
        for row in rows:
            angle = joints[row, theta4_column]
            for value, members in groups:
                if _same_angle(value, angle):
                    members.append(int(row))
                    break
            else:
                groups.append((angle, [int(row)]))
        angles = ", ".join(f"{math.degrees(a):g}" for a, _ in groups)
        if len(groups) != 2 or not _same_angle(groups[0][0] + math.pi, groups[1][0]):
            raise InvalidValueError(
                f"cylinder {cylinder}", f"theta4 {angles} deg",
                "averaging needs its detections at two theta4 half a turn apart",
            )
        (_, first), (_, second) = groups
        if len(first) != len(second):
            raise InvalidValueError(
                f"cylinder {cylinder}", f"{len(first)} and {len(second)} detections",
                "averaging needs as many detections at theta4 as at theta4 + 180 deg",
            )
        pairs += list(zip(first, second))
    return pairs


def average_edge_detections(
    cylinder_index: Sequence[int], joints: np.ndarray, noisy_joints: int = 3, theta4_column: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's averaged detections: each pair's mean of the motor readings.

    Returns:
        ``(cylinder_index, joints)`` with one row per pair: the first ``noisy_joints`` columns
        averaged, the others (theta4) those of the pair's first row.
    """
    joints = np.asarray(joints, dtype=float)
    pairs = pair_edge_detections(cylinder_index, joints, theta4_column)
    averaged = np.array([joints[i] for i, _ in pairs])
    averaged[:, :noisy_joints] = np.array([(joints[i, :noisy_joints] + joints[j, :noisy_joints]) / 2 for i, j in pairs])
    return np.asarray(cylinder_index, dtype=int)[[i for i, _ in pairs]], averaged


def averaged_edge_stage(
    kinematics: ClosedChainKinematics,
    cylinder_index: Sequence[int],
    joints: np.ndarray,
    cylinders: Sequence[Cylinder],
    keys: Sequence[str] = EDGE_KEYS,
    fixed: Mapping[str, float] | None = None,
    sensor: LaserSensor = LaserSensor(),
) -> EdgeStage:
    """Stage 2 on the averaged detections (the same problem class, half the rows)."""
    index, averaged = average_edge_detections(cylinder_index, joints)
    return EdgeStage(kinematics, index, averaged, cylinders, keys, fixed, sensor)


def averaged_edge_bound(
    setup: CampaignSetup, truth_si: Mapping[str, float], joint_noise: NoiseModel
) -> Observability:
    """Cramer-Rao bound of stage 2 fed the averaged detections, stage 1 known exactly.

    Each mean of two detections carries joint noise of std ``sigma / sqrt(2)``; its residual's
    std is ``|dr/dtheta_{1..3}|`` at the mean readings times that.

    Raises:
        InvalidValueError: A sweep plan without theta4 and theta4 + pi.
    """
    rows, sensitivity = edge_stage_design(setup, truth_si, EDGE_KEYS, average_edge_detections)
    return observability(rows, EDGE_KEYS, sensitivity * joint_noise.std / math.sqrt(2.0))
