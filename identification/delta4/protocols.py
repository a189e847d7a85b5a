"""Measurement protocols: where the robot goes and which joint commands take it there.

Stage 1 visits the knots of a horizontal grid at the plate altitude ``h_u``, each at every
listed theta4 (the paper's theta4 and theta4 + pi). Stage 2 moves the plate centre along the
circle ``C_k`` above the cylinders at every listed theta4. Commands are computed with the
*nominal* model, as a controller that knows none of the errors would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from delta_pin.robots.delta4 import DeltaGeometry, delta_closed_form_ik, delta_closed_form_ik_many
from identification.delta4.setup import GridPlan, SweepPlan

__all__ = [
    "CommandPlanner",
    "DeltaCommandPlanner",
    "PlaneVisit",
    "grid_knots",
    "plane_visits",
    "sweep_point",
    "sweep_points",
]


class CommandPlanner(Protocol):
    """Maps a plate-centre target in the world [m] and a theta4 [rad] to joint commands.

    A planner may also offer ``commands_many(points (R, 3), theta4) -> (R, n)``, the same for
    many targets at once; the simulator uses it when it is there.
    """

    def commands(self, point_in_world: np.ndarray, theta4: float) -> np.ndarray:
        """Joint commands (actuated readings, rad) that put the plate centre at the point."""


@dataclass(frozen=True)
class DeltaCommandPlanner:
    """The Delta's controller: closed-form inverse kinematics of a known base and offsets.

    The nominal controller knows no error (the defaults). After stage 1, the controller can
    compensate the identified tilt, height and offsets (``base_rotation``, ``base_position``,
    ``offsets``) exactly, so that stage 2's sweep passes over the cylinders.

    Attributes:
        geometry: The robot's nominal dimensions.
        base_position: Base origin in the world, in [m].
        base_rotation: Base orientation in the world (3x3, row-major nested tuples).
        offsets: Joint offsets of the three motors, in [rad] (true = command + offset).
    """

    geometry: DeltaGeometry
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rotation: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def commands(self, point_in_world: np.ndarray, theta4: float) -> np.ndarray:
        """Commands ``[theta1, theta2, theta3, theta4]`` in [rad] for a plate-centre target."""
        rotation = np.asarray(self.base_rotation)
        p_base = rotation.T @ (np.asarray(point_in_world, dtype=float) - np.asarray(self.base_position))
        true_angles = delta_closed_form_ik(self.geometry, p_base)
        return np.append(true_angles - np.asarray(self.offsets), theta4)

    def commands_many(self, points_in_world: np.ndarray, theta4: float) -> np.ndarray:
        """:meth:`commands` for rows of targets (R, 3) at one theta4; (R, 4) in [rad]."""
        rotation = np.asarray(self.base_rotation)
        p_base = (np.asarray(points_in_world, dtype=float).reshape(-1, 3) - np.asarray(self.base_position)) @ rotation
        true_angles = delta_closed_form_ik_many(self.geometry, p_base)
        return np.column_stack([true_angles - np.asarray(self.offsets), np.full(len(p_base), theta4)])


@dataclass(frozen=True)
class PlaneVisit:
    """One stop of stage 1: a knot visited at one theta4.

    Attributes:
        knot: Knot index (row-major over the grid).
        target: Plate-centre target in the world, in [m].
        commands: Joint commands, in [rad].
    """

    knot: int
    target: np.ndarray
    commands: np.ndarray


def grid_knots(grid: GridPlan, center_xy: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Plate-centre targets of the grid knots, (M, 3) in [m], row-major in y then x.

    A grid of explicit targets (``[grid] knots_mm``) gives them as they are, in file order;
    ``center_xy`` is then not used (the targets are world positions).
    """
    if grid.targets:
        return np.array(grid.targets, dtype=float)
    nx, ny = grid.knots
    xs = np.linspace(-grid.size[0] / 2, grid.size[0] / 2, nx) if nx > 1 else np.zeros(1)
    ys = np.linspace(-grid.size[1] / 2, grid.size[1] / 2, ny) if ny > 1 else np.zeros(1)
    return np.array([
        (center_xy[0] + x, center_xy[1] + y, grid.height) for y in ys for x in xs
    ])


def plane_visits(
    grid: GridPlan, planner: CommandPlanner, center_xy: Sequence[float] = (0.0, 0.0),
    knots: np.ndarray | None = None,
) -> list[PlaneVisit]:
    """Every (knot, theta4) stop of stage 1, knots in order, theta4 in the plan's order.

    Args:
        grid: The grid plan.
        planner: The nominal controller.
        center_xy: Grid centre in the world, in [m].
        knots: Explicit targets (M, 3) in [m] instead of the plan's grid.
    """
    targets = grid_knots(grid, center_xy) if knots is None else np.asarray(knots, dtype=float)
    return [
        PlaneVisit(i, target, planner.commands(target, theta4))
        for i, target in enumerate(targets)
        for theta4 in grid.theta4
    ]


def sweep_points(sweep: SweepPlan, azimuths: np.ndarray, center_xy: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Plate-centre targets on the circle ``C_k`` at azimuths (R,) [rad]; (R, 3) in [m]."""
    azimuths = np.asarray(azimuths, dtype=float).reshape(-1)
    return np.column_stack([
        center_xy[0] + sweep.radius * np.cos(azimuths),
        center_xy[1] + sweep.radius * np.sin(azimuths),
        np.full(azimuths.size, sweep.height),
    ])


def sweep_point(sweep: SweepPlan, azimuth: float, center_xy: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Plate-centre target on the circle ``C_k`` at an azimuth [rad], in [m]."""
    return np.array([
        center_xy[0] + sweep.radius * math.cos(azimuth),
        center_xy[1] + sweep.radius * math.sin(azimuth),
        sweep.height,
    ])
