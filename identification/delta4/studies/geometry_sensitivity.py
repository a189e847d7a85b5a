"""How much stage 1's accuracy depends on the robot's geometry, by the Cramer-Rao bound alone.

The paper gives no dimension of its Delta 4 (it uses Pierrot's model [18]); the project's robot
is assumed. This sweep changes one dimension at a time about the assumed robot and gives, for
section 6's grid and truth, the condition number and the bound at +-0.3 mm per reading (the
paper's Fig. 6 at 0.3 mm) and at M = 9 and M = 256 (section 6b): what a different robot would do
to the figures the paper quotes, without claiming any of them is the paper's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import pinocchio as pin

from delta_pin import to_si
from delta_pin.robots import load_robot
from delta_pin.robots.delta4 import DeltaGeometry
from identification.delta4.cramer_rao import Observability, observability, plane_stage_design, with_grid
from identification.delta4.plane_stage import PLANE_KEYS
from identification.delta4.procedure import calibration_kinematics
from identification.delta4.protocols import DeltaCommandPlanner
from identification.delta4.setup import CampaignSetup
from identification.errors import IdentificationError

__all__ = ["GEOMETRY_VARIANTS", "geometry_plane_bound", "geometry_sweep"]

#: One dimension changed at a time about the assumed robot: (label, field, value [m]).
GEOMETRY_VARIANTS = (
    ("assumed (R 200, arms 300, forearms 700, plate 50 mm)", None, None),
    ("base radius 150 mm", "base_radius", 0.15),
    ("base radius 250 mm", "base_radius", 0.25),
    ("arms 250 mm", "arm_length", 0.25),
    ("arms 350 mm", "arm_length", 0.35),
    ("forearms 600 mm", "forearm_length", 0.6),
    ("forearms 800 mm", "forearm_length", 0.8),
    ("plate radius 30 mm", "plate_radius", 0.03),
    ("plate radius 80 mm", "plate_radius", 0.08),
)


def geometry_plane_bound(setup: CampaignSetup, geometry: DeltaGeometry, truth_mm_deg: Mapping[str, float],
                         noise_std: float) -> Observability:
    """Stage 1's bound for the set-up's plan on a Delta of another ``geometry``.

    Args:
        setup: The campaign (plane, grid, sensor offset); its ``robot`` is not used.
        geometry: The robot's dimensions (its sensor offset is the set-up's).
        truth_mm_deg: Where the bound is evaluated (mm, deg).
        noise_std: Standard deviation of one distance reading, [m].
    """
    geometry = dataclasses.replace(geometry, sensor_offset=tuple(setup.sensor_offset))
    kinematics = calibration_kinematics(load_robot("delta4", geometry=geometry), setup)
    identity = tuple(map(tuple, pin.SE3.Identity().rotation))
    planner = DeltaCommandPlanner(geometry, tuple(setup.base_position), identity, (0.0, 0.0, 0.0))
    jacobian, sigma = plane_stage_design(setup, to_si(truth_mm_deg), noise_std, kinematics=kinematics,
                                         planner=planner)
    return observability(jacobian, PLANE_KEYS, sigma)


def geometry_sweep(setup: CampaignSetup, truth_mm_deg: Mapping[str, float]) -> list[dict]:
    """Each variant's condition number and bounds (mm, deg): at +-0.3 mm and M of the set-up, and at
    +-0.1 mm for M = 9 and 256. A variant the plan cannot reach is reported with ``error``."""
    rows = []
    for label, name, value in GEOMETRY_VARIANTS:
        geometry = DeltaGeometry() if name is None else dataclasses.replace(DeltaGeometry(), **{name: value})
        try:
            at = geometry_plane_bound(setup, geometry, truth_mm_deg, 3e-4 / math.sqrt(3.0))
            small = geometry_plane_bound(with_grid(setup, knots=(3, 3)), geometry, truth_mm_deg, 1e-4 / math.sqrt(3.0))
            large = geometry_plane_bound(with_grid(setup, knots=(16, 16)), geometry, truth_mm_deg,
                                         1e-4 / math.sqrt(3.0))
        except (IdentificationError, ValueError) as err:
            rows.append({"geometry": label, "error": str(err)})
            continue
        rows.append({"geometry": label, "condition_number": at.condition_number, "at_0.3": dict(at.std),
                     "M9": dict(small.std), "M256": dict(large.std), "correlation_dy_t1": float(
                         at.correlation[PLANE_KEYS.index("delta_y_deg"), PLANE_KEYS.index("theta1_off_deg")])})
    return rows
