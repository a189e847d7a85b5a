"""How long a campaign takes on the shop floor: moves, dwell, readings and edge searches.

Every move is a trapezoidal velocity profile (rest to rest): a distance ``D`` at speed limit
``v`` and acceleration ``a`` takes

    T = D / v + v / a            if D >= v^2 / a   (cruise reached)
    T = 2 sqrt(D / a)            otherwise         (triangular profile)

The plate's translation and the fourth axis move together, so a stop-to-stop move takes the
longer of the two. Stage 1 then waits ``dwell`` for the structure to settle and takes the
visit's readings at the sensor's sampling rate. Stage 2 goes around the circle ``C_k``: before
each rim it stops ``search_margin`` short of where the nominal model puts it, creeps forward at
``search_speed`` until the laser switches (on average after ``search_margin``: the edge is
where the model expects it, give or take the errors), stops and records the joints.

The paper gives no speed; the defaults of :class:`CampaignTiming` are assumptions chosen from
its figures (see each field). With them the paper's campaigns take 7.7 min (stage 1, 121 knots)
and 9.1 min (stage 2, 8 cylinders at theta4 and theta4 + pi), within its "less than 8 minutes"
and "less than 15 minutes".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from identification.delta4.protocols import grid_knots
from identification.delta4.setup import CampaignSetup, Cylinder, GridPlan, SweepPlan
from identification.errors import InvalidValueError

__all__ = [
    "CampaignDuration",
    "CampaignTiming",
    "StageDuration",
    "campaign_duration",
    "largest_grid_within",
    "plane_stage_duration",
    "stops_duration",
    "sweep_duration",
    "sweep_edge_positions",
    "trapezoidal_move_time",
]

#: Table 2's largest error seen at a rim on the 200 mm circle: |(5, 3)| mm plus 3 deg of yaw.
TABLE_2_WORST_EDGE_SHIFT = (math.hypot(5.0, 3.0) + 200.0 * math.radians(3.0)) * 1e-3


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise InvalidValueError(name, value, "must be a finite number > 0")
    return value


def _non_negative(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise InvalidValueError(name, value, "must be a finite number >= 0")
    return value


def trapezoidal_move_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move with a trapezoidal (or triangular) velocity profile.

    Args:
        distance: Length of the move, in [m] or [rad] (its sign is ignored).
        speed: Speed limit, in [m/s] or [rad/s].
        acceleration: Acceleration and deceleration limit, in [m/s^2] or [rad/s^2].

    Returns:
        The duration in [s]; 0 for a zero distance.

    Raises:
        InvalidValueError: A speed or acceleration not positive, a distance not finite.
    """
    distance = abs(float(distance))
    if not math.isfinite(distance):
        raise InvalidValueError("distance", distance, "must be finite")
    speed = _positive("speed", speed)
    acceleration = _positive("acceleration", acceleration)
    if distance >= speed * speed / acceleration:
        return distance / speed + speed / acceleration
    return 2.0 * math.sqrt(distance / acceleration)


@dataclass(frozen=True)
class CampaignTiming:
    """The robot's and the sensor's pace during a campaign.

    Attributes:
        speed: Plate speed limit, in [m/s]. 0.2 m/s: a tenth of what a Delta 4 does in
            production, so the plate arrives without overshoot.
        acceleration: Plate acceleration limit, in [m/s^2] (1 m/s^2).
        theta4_speed: Fourth-axis speed limit, in [rad/s] (one turn per second).
        theta4_acceleration: Fourth-axis acceleration limit, in [rad/s^2] (two turns per
            s^2: the half turn between theta4 and theta4 + pi takes 1 s).
        dwell: Settling time before a visit's readings, in [s] (0.3 s).
        sampling_rate: Readings per second of the sensor and acquisition board, in [Hz]
            (50 Hz: the 30 readings of a visit take 0.6 s).
        search_speed: Creeping speed of an edge search, in [m/s] (1 mm/s: at 50 Hz the spot
            moves 0.02 mm between two readings, far below the edge's noise).
        search_margin: Distance before the nominal rim where a search starts, in [m]: Table 2's
            largest displacement of a rim, ``|(5, 3)| mm + 200 mm x 3 deg`` = 16.3 mm.
        edge_dwell: Time to stop and record the joints after a detection, in [s] (0.3 s).
    """

    speed: float = 0.2
    acceleration: float = 1.0
    theta4_speed: float = 2.0 * math.pi
    theta4_acceleration: float = 4.0 * math.pi
    dwell: float = 0.3
    sampling_rate: float = 50.0
    search_speed: float = 1e-3
    search_margin: float = TABLE_2_WORST_EDGE_SHIFT
    edge_dwell: float = 0.3

    def __post_init__(self) -> None:
        for name in ("speed", "acceleration", "theta4_speed", "theta4_acceleration",
                     "sampling_rate", "search_speed"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in ("dwell", "search_margin", "edge_dwell"):
            object.__setattr__(self, name, _non_negative(name, getattr(self, name)))

    def move_time(self, distance: float, theta4_change: float = 0.0) -> float:
        """Stop-to-stop move of the plate by ``distance`` [m] and of theta4 by ``theta4_change``
        [rad], both axes together, in [s]."""
        return max(
            trapezoidal_move_time(distance, self.speed, self.acceleration),
            trapezoidal_move_time(theta4_change, self.theta4_speed, self.theta4_acceleration),
        )


@dataclass(frozen=True)
class StageDuration:
    """Where one stage's time goes, in [s].

    Attributes:
        moves: Moves between stops (plate and fourth axis together).
        dwell: Settling before readings, and stopping to record the joints at an edge.
        readings: Taking the readings at the sampling rate.
        search: Creeping towards the rims.
        stops: Number of stops (visits, or edges).
    """

    moves: float
    dwell: float
    readings: float
    search: float
    stops: int

    @property
    def total(self) -> float:
        """The stage's duration, in [s]."""
        return self.moves + self.dwell + self.readings + self.search

    @property
    def minutes(self) -> float:
        """The stage's duration, in [min]."""
        return self.total / 60.0


@dataclass(frozen=True)
class CampaignDuration:
    """The duration of both stages of a campaign.

    Attributes:
        plane: Stage 1, or None without a grid plan.
        edges: Stage 2, or None without a sweep plan or cylinders.
    """

    plane: StageDuration | None
    edges: StageDuration | None

    @property
    def total(self) -> float:
        """Both stages, in [s]."""
        return sum(s.total for s in (self.plane, self.edges) if s is not None)

    def summary(self) -> str:
        """One line in minutes: ``campaign time: stage 1 7.7 min, stage 2 9.1 min``."""
        parts = [f"stage {n} {s.minutes:.1f} min" for n, s in ((1, self.plane), (2, self.edges)) if s is not None]
        return "campaign time: " + (", ".join(parts) if parts else "no stage planned")

    def to_dict(self) -> dict:
        """Minutes per stage, JSON-ready (None for a stage not planned)."""
        return {
            "stage1_min": None if self.plane is None else self.plane.minutes,
            "stage2_min": None if self.edges is None else self.edges.minutes,
        }


def stops_duration(
    targets: np.ndarray,
    theta4: Sequence[float],
    samples: int,
    timing: CampaignTiming = CampaignTiming(),
) -> StageDuration:
    """Duration of stage-1 stops visited in the given order.

    Args:
        targets: (N, 3) plate-centre targets of the stops, in visiting order, in [m].
        theta4: (N,) fourth-axis angle of each stop, in [rad].
        samples: Readings per stop.
        timing: The robot's and sensor's pace.

    Returns:
        Moves from the first stop on (the approach to it is not counted), a dwell and the
        readings at every stop.

    Raises:
        InvalidValueError: Targets and theta4 of different lengths, fewer than 1 sample.
    """
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    angles = np.asarray(theta4, dtype=float).reshape(-1)
    if angles.size != len(targets):
        raise InvalidValueError("theta4", angles.size, f"needs one angle per target ({len(targets)})")
    if int(samples) < 1:
        raise InvalidValueError("samples", samples, "must be at least 1")
    steps = np.linalg.norm(np.diff(targets, axis=0), axis=1)
    turns = np.abs(np.diff(angles))
    moves = sum(timing.move_time(d, t) for d, t in zip(steps, turns))
    stops = len(targets)
    return StageDuration(
        moves=float(moves),
        dwell=stops * timing.dwell,
        readings=stops * int(samples) / timing.sampling_rate,
        search=0.0,
        stops=stops,
    )


def plane_stage_duration(
    grid: GridPlan,
    timing: CampaignTiming = CampaignTiming(),
    center_xy: Sequence[float] = (0.0, 0.0),
    knots: np.ndarray | None = None,
) -> StageDuration:
    """Duration of stage 1 in the protocol's order: each knot in turn, at every theta4.

    Args:
        grid: The grid plan (samples per visit, theta4 values, knots).
        timing: The robot's and sensor's pace.
        center_xy: Grid centre in the world, in [m].
        knots: Explicit knot targets (M, 3) in [m] instead of the plan's.
    """
    targets = grid_knots(grid, center_xy) if knots is None else np.asarray(knots, dtype=float)
    per_knot = len(grid.theta4)
    return stops_duration(
        np.repeat(targets, per_knot, axis=0), np.tile(grid.theta4, len(targets)), grid.samples, timing
    )


def largest_grid_within(
    budget: float,
    grid: GridPlan,
    timing: CampaignTiming = CampaignTiming(),
    center_xy: Sequence[float] = (0.0, 0.0),
    max_side: int = 64,
) -> int | None:
    """The most knots per side ``n`` of an ``n x n`` grid (the plan's size, samples and theta4)
    whose stage 1 fits in ``budget`` [s]; None when not even one knot does.

    Stage 1's duration grows with ``n`` (more stops, each at least a dwell and its readings), so
    the largest ``n`` is found by bisection over ``1 ... max_side``.
    """
    def seconds(n: int) -> float:
        plan = dataclasses.replace(grid, knots=(n, n), targets=())
        return plane_stage_duration(plan, timing, center_xy).total

    budget = _non_negative("budget", budget)
    if seconds(1) > budget:
        return None
    low, high = 1, max_side
    if seconds(high) <= budget:
        return high
    while high - low > 1:
        middle = (low + high) // 2
        low, high = (middle, high) if seconds(middle) <= budget else (low, middle)
    return low


def sweep_edge_positions(
    sweep: SweepPlan, cylinders: Sequence[Cylinder], center_xy: Sequence[float] = (0.0, 0.0)
) -> np.ndarray:
    """Nominal rim crossings along the circle ``C_k``, as arc positions from azimuth 0, in [m].

    The spot (below the plate centre, nominally) crosses the rim of a cylinder at distance
    ``D`` from the circle's centre where ``cos(a - a_c) = (R^2 + D^2 - rho^2) / (2 R D)``.

    Returns:
        (2 I,) arc positions ``R a`` of the entry and exit of each cylinder, increasing.

    Raises:
        InvalidValueError: A cylinder the circle does not cross.
    """
    radius = sweep.radius
    edges = []
    for index, cylinder in enumerate(cylinders):
        rel = np.asarray(cylinder.center, dtype=float) - np.asarray(center_xy, dtype=float)
        distance = float(np.hypot(*rel))
        cosine = (radius**2 + distance**2 - cylinder.radius**2) / (2.0 * radius * distance) if distance > 0 else 2.0
        if abs(cosine) > 1.0:
            raise InvalidValueError(
                f"cylinders[{index}]", cylinder.center,
                f"the sweep circle of radius {radius * 1e3:g} mm does not cross its rim",
            )
        azimuth = math.atan2(rel[1], rel[0]) % (2.0 * math.pi)
        half = math.acos(cosine)
        edges += [radius * (azimuth - half), radius * (azimuth + half)]
    return np.sort(np.array(edges))


def sweep_duration(
    sweep: SweepPlan,
    cylinders: Sequence[Cylinder],
    timing: CampaignTiming = CampaignTiming(),
    center_xy: Sequence[float] = (0.0, 0.0),
) -> StageDuration:
    """Duration of stage 2: the circle ``C_k`` at every theta4 of the plan, in [s].

    At each rim, a move to ``search_margin`` before it, a search over ``search_margin`` at
    ``search_speed`` and a stop to record; between two sweeps the fourth axis turns while the
    plate goes back to the first search start.
    """
    positions = sweep_edge_positions(sweep, cylinders, center_xy)
    circumference = 2.0 * math.pi * sweep.radius
    moves = search = 0.0
    here = None
    theta4_here = None
    for theta4 in sweep.theta4:
        for edge in positions:
            start = edge - timing.search_margin
            if here is not None:
                turn = 0.0 if theta4_here is None else abs(theta4 - theta4_here)
                arc = abs(start - here) % circumference
                moves += timing.move_time(min(arc, circumference - arc), turn)
            theta4_here = theta4
            search += trapezoidal_move_time(timing.search_margin, timing.search_speed, timing.acceleration)
            here = edge
    stops = len(positions) * len(sweep.theta4)
    return StageDuration(moves=moves, dwell=stops * timing.edge_dwell, readings=0.0, search=search, stops=stops)


def campaign_duration(setup: CampaignSetup, timing: CampaignTiming = CampaignTiming()) -> CampaignDuration:
    """Duration of the set-up's planned campaign (grid and sweep), stage by stage."""
    center = setup.base_position[:2]
    plane = plane_stage_duration(setup.grid, timing, center) if setup.grid is not None else None
    edges = (
        sweep_duration(setup.sweep, setup.cylinders, timing, center)
        if setup.sweep is not None and setup.cylinders else None
    )
    return CampaignDuration(plane, edges)
