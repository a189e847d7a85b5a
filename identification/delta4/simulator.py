"""Simulated campaigns: the readings a real robot with known errors would log.

The controller drives the robot with the *nominal* model's commands; the robot responds with
its true parameters. Stage 1 logs ``samples`` distances per knot and theta4 (true distance plus
noise). Stage 2 moves the plate centre along ``C_k``; an edge is the azimuth where the true
laser spot crosses a cylinder's rim, the root of ``g = |s_xy - c| - rho`` bracketed on a scan
and refined by regula falsi (all cylinders of a sweep solved together); the logged joint
angles are the commands at that instant plus noise.
"""

from __future__ import annotations

import math

import numpy as np

from delta_pin.closed_chain import ClosedChainKinematics, RowError
from identification.delta4.files import EdgeReadings, PlaneReadings
from identification.delta4.laser import LaserSensor, rim_targets
from identification.delta4.noise_models import NoiseModel
from identification.delta4.protocols import CommandPlanner, plane_visits, sweep_point, sweep_points
from identification.delta4.setup import CampaignSetup
from identification.delta4.target_frame import TargetFrame
from identification.errors import IdentificationError
from identification.measurements import EdgeMeasurement

__all__ = ["MAX_SIMULATED_READINGS", "SimulationError", "simulate_edges", "simulate_plane"]

#: Most plane readings one simulation may produce (about 0.5 GB in memory and as plane.csv).
MAX_SIMULATED_READINGS = 2_000_000
_BYTES_PER_READING = 250
_RIM_TOLERANCE = 1e-15  # [m]: a crossing's spot at most this far from the rim


class SimulationError(IdentificationError):
    """The simulated campaign cannot be run (reading out of range, missing edge)."""


def _laser_rays(kinematics: ClosedChainKinematics, sensor: LaserSensor, commands: np.ndarray,
                targets: TargetFrame | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The true laser rays ``(o, u)``, (R, 3) each, at rows of commands (solved together)."""
    origins, rotations = kinematics.frame_placements_many(sensor.frame, np.asarray(commands, dtype=float))
    directions = -rotations[:, :, 2]
    if targets is not None:
        for k in range(len(origins)):
            origins[k], directions[k] = targets.ray_to_targets(origins[k], directions[k])
    return origins, directions


def simulate_plane(
    kinematics: ClosedChainKinematics,
    setup: CampaignSetup,
    planner: CommandPlanner,
    rng: np.random.Generator,
    noise: NoiseModel = NoiseModel(),
    sensor: LaserSensor | None = None,
    knots: np.ndarray | None = None,
    targets: TargetFrame | None = None,
) -> PlaneReadings:
    """Stage-1 readings of the plane under the kinematics' (true) parameters.

    Args:
        kinematics: The robot with its true parameters set.
        setup: The campaign (plane height, grid plan).
        planner: The nominal controller giving the commands.
        rng: Random generator for the noise.
        noise: Noise on each distance sample (SI, [m]), and the sensor's gain error, resolution
            and the plane's surface state, drawn once for the campaign.
        sensor: The sensor (default: frame "laser" and the setup's range).
        knots: Explicit knot targets (M, 3) in [m] instead of the setup's grid.
        targets: Where the plane really is (its placement error), or None for the setup's.

    Raises:
        SimulationError: No grid plan, or a reading falls outside the sensor's range.
    """
    if setup.grid is None:
        raise SimulationError(f"{setup.source}: no [grid] section to plan stage 1")
    _check_size(setup, None if knots is None else len(knots))
    sensor = sensor or LaserSensor(range=tuple(setup.sensor_range))
    state = noise.realise(rng)
    visits = plane_visits(setup.grid, planner, setup.base_position[:2], knots)
    # each visit's exact distance and spot once; then the noise of all readings in one draw
    # (the same numbers, in the same order, as one draw per visit)
    commands = np.array([visit.commands for visit in visits], dtype=float).reshape(len(visits), -1)
    try:
        o, u = _laser_rays(kinematics, sensor, commands, targets)
    except RowError as err:
        raise SimulationError(f"knot {visits[err.row].knot}: {err.cause}") from err
    if np.any(u[:, 2] >= 0.0):
        raise SimulationError(f"knot {visits[int(np.argmax(u[:, 2] >= 0.0))].knot}: the laser does not point down")
    true_distance = (setup.plane_height - o[:, 2]) / u[:, 2]
    spots = (o + true_distance[:, None] * u)[:, :2]
    count = setup.grid.samples
    if state.surface is None:
        samples = state.read(rng, true_distance[:, None], (len(visits), count)).reshape(len(visits), count)
    else:
        samples = np.array([state.read(rng, d, count, spot) for d, spot in zip(true_distance, spots)])
        samples = samples.reshape(len(visits), count)
    low, high = sensor.range
    outside = ~((low <= samples.min(axis=1, initial=np.inf)) & (samples.max(axis=1, initial=-np.inf) <= high))
    if np.any(outside):
        i = int(np.argmax(outside))
        raise SimulationError(
            f"knot {visits[i].knot}: distance {true_distance[i] * 1e3:.3f} mm is outside the "
            f"sensor range [{sensor.range[0] * 1e3:g}, {sensor.range[1] * 1e3:g}] mm"
        )
    return PlaneReadings(
        knot=np.repeat(np.array([visit.knot for visit in visits], dtype=int), count),
        joints=np.repeat(commands, count, axis=0),
        distance=samples.reshape(-1).astype(float),
        source="simulated plane.csv",
    )


def _check_size(setup: CampaignSetup, n_knots: int | None) -> None:
    """Refuse, before allocating anything, a grid whose readings would not fit in memory."""
    grid = setup.grid
    n_knots = grid.knots[0] * grid.knots[1] if n_knots is None else n_knots
    readings = n_knots * len(grid.theta4) * grid.samples
    if readings > MAX_SIMULATED_READINGS:
        raise SimulationError(
            f"{setup.source}: grid.knots {list(grid.knots)}, {len(grid.theta4)} grid.theta4_deg "
            f"and grid.samples {grid.samples} make {readings:.3g} readings (about "
            f"{readings * _BYTES_PER_READING / 1e9:.3g} GB); a simulation holds at most "
            f"{MAX_SIMULATED_READINGS}"
        )


class _Sweep:
    """The sweep at one theta4: commands and true rays at azimuths, many at a time."""

    def __init__(self, kinematics, sensor, planner, setup, theta4, targets) -> None:
        self.kinematics, self.sensor, self.planner = kinematics, sensor, planner
        self.setup, self.theta4, self.targets = setup, theta4, targets
        # the rim model of the edge measurements: a crossing is where its residual vanishes
        self.rims = EdgeMeasurement("edges", sensor.frame, rim_targets(setup.cylinders))

    def commands(self, azimuths: np.ndarray) -> np.ndarray:
        centre = self.setup.base_position[:2]
        many = getattr(self.planner, "commands_many", None)
        if many is not None:  # a planner that computes many commands at once
            return np.asarray(many(sweep_points(self.setup.sweep, azimuths, centre), self.theta4), dtype=float)
        return np.array([self.planner.commands(sweep_point(self.setup.sweep, float(a), centre), self.theta4)
                         for a in azimuths], dtype=float)

    def rays(self, azimuths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        commands = self.commands(azimuths)
        o, u = _laser_rays(self.kinematics, self.sensor, commands, self.targets)
        return commands, o, u

    def gaps(self, azimuths: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
        """Rim gaps [m] of the true spots at azimuths, each on its cylinder (indices)."""
        _, o, u = self.rays(azimuths)
        return self.rims.rim_gaps(o, u, cylinders)


def _crossings(sweep: _Sweep, lower: np.ndarray, upper: np.ndarray, g_lower: np.ndarray,
               g_upper: np.ndarray, cylinders: np.ndarray) -> np.ndarray:
    """The azimuths where each bracket's rim gap changes sign, all brackets at once.

    Regula falsi with the Anderson-Bjorck correction (an end kept twice has its value scaled
    down), and a bisection where four steps did not halve the bracket, until each bracket is
    within ``4e-15 (1 + |a|)`` rad or the gap within ``_RIM_TOLERANCE`` (the spot a femtometre
    from the rim: the azimuth within about 1e-14 rad, far below any joint noise).
    """
    a, b, fa, fb = lower.copy(), upper.copy(), g_lower.copy(), g_upper.copy()
    root = np.where(fa == 0.0, a, np.where(fb == 0.0, b, np.nan))
    reference = b - a  # the width four steps ago: a bracket that has not halved since is bisected
    kept = np.zeros(len(a), dtype=int)  # the end the last step kept: 1 b, 2 a
    for step in range(1, 400):
        open_ = np.isnan(root) & (b - a > 4e-15 * (1.0 + np.abs(a)))
        if not open_.any():
            break
        with np.errstate(invalid="ignore", divide="ignore"):
            x = b - fb * (b - a) / (fb - fa)
        slow = (step % 4 == 0) & ((b - a) > 0.5 * reference)
        halve = ~np.isfinite(x) | (x <= a) | (x >= b) | slow
        x = np.where(halve, 0.5 * (a + b), x)
        if step % 4 == 0:
            reference = b - a
        # every bracket evaluated each time (closed ones at their middle): the batch keeps its
        # rows, so each starts from its own last solution
        fx = sweep.gaps(x, cylinders)
        hit = open_ & (np.abs(fx) <= _RIM_TOLERANCE)
        root[hit] = x[hit]
        left = open_ & ~hit & (np.sign(fx) == np.sign(fa))  # the root is in (x, b): b is kept
        right = open_ & ~hit & ~left
        with np.errstate(invalid="ignore", divide="ignore"):
            scale_b, scale_a = 1.0 - fx / fa, 1.0 - fx / fb
        fb = np.where(left & (kept == 1), fb * np.where(scale_b > 0.0, scale_b, 0.5), fb)
        fa = np.where(right & (kept == 2), fa * np.where(scale_a > 0.0, scale_a, 0.5), fa)
        kept = np.where(left, 1, np.where(right, 2, 0))
        a[left], fa[left] = x[left], fx[left]
        b[right], fb[right] = x[right], fx[right]
    return np.where(np.isnan(root), 0.5 * (a + b), root)


def simulate_edges(
    kinematics: ClosedChainKinematics,
    setup: CampaignSetup,
    planner: CommandPlanner,
    rng: np.random.Generator,
    noise: NoiseModel = NoiseModel(),
    sensor: LaserSensor | None = None,
    half_width: float = 0.35,
    scan_points: int = 71,
    targets: TargetFrame | None = None,
) -> EdgeReadings:
    """Stage-2 edge detections along the circle ``C_k`` under the (true) parameters.

    Args:
        kinematics: The robot with its true parameters set.
        setup: The campaign (cylinders, sweep plan).
        planner: The nominal controller.
        rng: Random generator for the noise.
        noise: Noise on theta1..theta3 at each detection (SI, [rad]).
        sensor: The sensor (default: frame "laser" and the setup's range).
        half_width: Half-width of the azimuth window scanned around each cylinder, [rad].
        scan_points: Samples of the coarse scan that brackets the crossings.
        targets: Where the plane and its cylinders really are, or None for the setup's.

    Raises:
        SimulationError: No sweep plan, no cylinders, or a cylinder whose rim is not crossed
            twice (the sweep misses it or the stand-off leaves the sensor's range).
    """
    if setup.sweep is None:
        raise SimulationError(f"{setup.source}: no [sweep] section to plan stage 2")
    if not setup.cylinders:
        raise SimulationError(f"{setup.source}: no cylinders for stage 2")
    sensor = sensor or LaserSensor(range=tuple(setup.sensor_range))
    centre = np.asarray(setup.base_position[:2], dtype=float)
    rows_cylinder, rows_joints = [], []
    for theta4 in setup.sweep.theta4:
        sweep = _Sweep(kinematics, sensor, planner, setup, theta4, targets)
        # every cylinder's scan in one batch: scan_points azimuths around each
        grids = []
        for cylinder in setup.cylinders:
            rel = np.asarray(cylinder.center) - centre
            azimuth0 = math.atan2(rel[1], rel[0])
            grids.append(np.linspace(azimuth0 - half_width, azimuth0 + half_width, scan_points))
        scanned = np.concatenate(grids)
        try:
            gaps = sweep.gaps(scanned, np.repeat(np.arange(len(setup.cylinders)), scan_points))
        except RowError as err:
            raise SimulationError(
                f"cylinder {err.row // scan_points}: the sweep at theta4 = {math.degrees(theta4):g} deg "
                f"leaves the workspace: {err.cause}") from err
        gaps = gaps.reshape(len(setup.cylinders), scan_points)
        brackets, exact = [], []
        for index, (grid, g) in enumerate(zip(grids, gaps)):
            found = 0
            for k in range(scan_points - 1):
                if g[k] == 0.0:
                    exact.append((index, grid[k]))
                    found += 1
                elif g[k] * g[k + 1] < 0.0:
                    brackets.append((index, grid[k], grid[k + 1], g[k], g[k + 1]))
                    found += 1
            if found != 2:
                raise SimulationError(
                    f"cylinder {index}: the laser spot crosses its rim {found} times "
                    f"along the sweep at theta4 = {math.degrees(theta4):g} deg (2 expected)"
                )
        found_at = list(exact)
        if brackets:
            index, a0, a1, g0, g1 = (np.array(column) for column in zip(*brackets))
            roots = _crossings(sweep, a0.astype(float), a1.astype(float), g0.astype(float), g1.astype(float),
                               index.astype(int))
            found_at += list(zip(index.tolist(), roots.tolist()))
        found_at.sort()
        joints, o, u = sweep.rays(np.array([a for _, a in found_at]))
        for (index, _), joint, origin, direction in zip(found_at, joints, o, u):
            cylinder = setup.cylinders[index]
            stand_off = (cylinder.top - origin[2]) / direction[2]
            if not sensor.in_range(stand_off):
                raise SimulationError(
                    f"cylinder {index}: stand-off {stand_off * 1e3:.3f} mm is outside the "
                    f"sensor range [{sensor.range[0] * 1e3:g}, {sensor.range[1] * 1e3:g}] mm"
                )
            joint[:3] = joint[:3] + noise.sample(rng, 3)
            rows_cylinder.append(index)
            rows_joints.append(joint)
    return EdgeReadings(
        cylinder=np.array(rows_cylinder, dtype=int),
        joints=np.array(rows_joints, dtype=float),
        source="simulated edges.csv",
    )
