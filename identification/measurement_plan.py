"""Measurement plans that lower the Cramer-Rao bound of the two stages.

Stage 1: the knots are chosen among a candidate set of reachable plate-centre positions (a
square lattice wider than the paper's grid, at several heights ``h_u``) by a greedy D- or
A-optimal selection followed by a Fedorov exchange, for the same number of knots (so the same
number of readings) as the setup's grid. A candidate is kept only if the closed-form inverse
kinematics reaches it inside the motor limits and its stand-off stays inside the sensor's range
at every theta4 for the errors the plan must tolerate: the nominal stand-off
``plate z + sensor offset z - h_P``, widened by ``sqrt(sum_k (dt/dp_k tol_k)^2)`` (the
readings' sensitivity to errors of the size ``tolerance``) and by the explicit ``prior`` errors,
plus a margin.

Stage 2: the cylinder ring (8 cylinders, the sweep on the ring's circle) is chosen among a few
radii by the same criterion on stage 2's bound.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from delta_pin import DeltaGeometry, delta_closed_form_ik, from_si, to_si, unit_scale
from delta_pin.errors import DeltaPinError

from .campaign_files import write_text_atomic
from .campaign_setup import CampaignSetup, Cylinder, SweepPlan, write_setup
from .cramer_rao import Observability, edge_stage_bound, observability, plane_stage_design
from .edge_stage import EDGE_KEYS
from .errors import IdentificationError
from .noise_models import NoiseModel
from .plane_stage import PLANE_KEYS
from .protocols import grid_knots
from .simulator import SimulationError

__all__ = [
    "DEFAULT_PRIOR_MM_DEG",
    "DEFAULT_TOLERANCE_MM_DEG",
    "MeasurementPlan",
    "format_plan_comparison",
    "propose_plan",
    "write_plan",
]

#: Size of the errors every reading must tolerate (RSS), mm and deg.
DEFAULT_TOLERANCE_MM_DEG = {
    "delta_x_deg": 1.5, "delta_y_deg": 1.5, "d_z_mm": 2.0,
    "theta1_off_deg": 1.5, "theta2_off_deg": 1.5, "theta3_off_deg": 1.5,
}
#: The paper's simulated errors (section 6), tolerated as they are and with opposite signs.
DEFAULT_PRIOR_MM_DEG = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
}


@dataclass(frozen=True)
class MeasurementPlan:
    """A proposed campaign beside the setup's own.

    Attributes:
        setup: The setup the plan was made for (its grid is the reference).
        knots: Proposed plate-centre targets (M, 3), world frame, in [m] (read-only).
        cylinders: Proposed cylinders.
        sweep: Proposed sweep plan (the plate circle over the cylinders).
        criterion: "D" or "A".
        plane_bound: Stage-1 bound of the proposed knots.
        reference_plane_bound: Stage-1 bound of the setup's grid.
        edge_bound: Stage-2 bound of the proposed cylinders (None if not planned).
        reference_edge_bound: Stage-2 bound of the setup's cylinders.
        noise: Plane reading noise the bounds assume ([m]).
        joint_noise: Joint noise at the edge detections the bounds assume ([rad]).
        candidates: Number of admissible candidate knots.
    """

    setup: CampaignSetup
    knots: np.ndarray
    cylinders: tuple[Cylinder, ...]
    sweep: SweepPlan | None
    criterion: str
    plane_bound: Observability
    reference_plane_bound: Observability
    edge_bound: Observability | None
    reference_edge_bound: Observability | None
    noise: NoiseModel
    joint_noise: NoiseModel
    candidates: int

    @property
    def improvement(self) -> float:
        """Worst stage-1 bound of the reference grid over that of the proposed knots."""
        return self.reference_plane_bound.worst[1] / self.plane_bound.worst[1]

    @property
    def bounds(self) -> dict[str, float]:
        """Every planned parameter's bound (mm, deg)."""
        out = dict(self.plane_bound.std)
        if self.edge_bound is not None:
            out.update(self.edge_bound.std)
        return out

    def to_setup(self) -> CampaignSetup:
        """The setup with the proposed cylinders and sweep (the grid stays; knots are not
        a regular grid, see :func:`write_plan`)."""
        return dataclasses.replace(
            self.setup, cylinders=self.cylinders, sweep=self.sweep or self.setup.sweep,
            source="propose_plan()",
        )


def _candidates(setup: CampaignSetup, half_extent: float, step: float, heights: Sequence[float],
                geometry: DeltaGeometry, joint_margin: float) -> np.ndarray:
    cx, cy = setup.base_position[:2]
    axis = np.arange(-half_extent, half_extent + 1e-9, step)
    low, high = geometry.motor_limits
    points = []
    for h in heights:
        for x in axis:
            for y in axis:
                p_world = np.array([cx + x, cy + y, h])
                try:
                    q = delta_closed_form_ik(geometry, p_world - np.asarray(setup.base_position))
                except DeltaPinError:
                    continue
                if np.all(q > low + joint_margin) and np.all(q < high - joint_margin):
                    points.append(p_world)
    return np.array(points)


def _select(rows: np.ndarray, count: int, criterion: str, start: Sequence[int]) -> list[int]:
    """Greedy selection of ``count`` distinct rows, then exchange passes (Fedorov)."""
    n = rows.shape[1]
    ridge = 1e-12 * np.trace(rows.T @ rows) / max(rows.shape[0], 1) * np.eye(n)

    def gains(chosen: list[int]) -> np.ndarray:
        inverse = np.linalg.inv(rows[chosen].T @ rows[chosen] + ridge)
        if criterion == "D":
            value = np.einsum("ij,jk,ik->i", rows, inverse, rows)
        else:
            # A-optimal: trace reduction of the covariance by a rank-one update.
            projected = rows @ inverse
            value = np.sum(projected**2, axis=1) / (1.0 + np.sum(projected * rows, axis=1))
        value[chosen] = -np.inf
        return value

    chosen = list(start)
    while len(chosen) < count:
        chosen.append(int(np.argmax(gains(chosen))))
    for _ in range(10):
        changed = False
        for position in range(count):
            rest = chosen[:position] + chosen[position + 1:]
            value = gains(rest)
            best = int(np.argmax(value))
            if best != chosen[position] and value[best] > value[chosen[position]] * (1 + 1e-6):
                chosen[position] = best
                changed = True
        if not changed:
            break
    return chosen


def propose_plan(
    setup: CampaignSetup,
    readings_budget: int | None = None,
    criterion: str = "D",
    *,
    noise: NoiseModel = NoiseModel(1e-4),
    joint_noise: NoiseModel = NoiseModel(math.radians(0.1)),
    half_extent: float = 0.35,
    step: float = 0.025,
    heights: Sequence[float] | None = None,
    tolerance: Mapping[str, float] | None = None,
    prior: Mapping[str, float] | None = None,
    margin: float = 0.002,
    joint_margin: float = math.radians(3.0),
    ring_radii: Sequence[float] = (0.15, 0.2, 0.25, 0.3),
) -> MeasurementPlan:
    """Knots and cylinders that lower the Cramer-Rao bound against the setup's own plan.

    Args:
        setup: The campaign; its grid gives the reference plan, the samples and theta4.
        readings_budget: Total plane readings (knots x theta4 x samples); default: the grid's.
        criterion: "D" (log det of the covariance) or "A" (its trace, mm^2 and deg^2).
        noise: Noise of one distance sample ([m]); the default is the paper's +-0.1 mm.
        joint_noise: Noise on theta1..3 at an edge detection ([rad]).
        half_extent: Half-side of the candidate lattice around the base axis, [m].
        step: Lattice step, [m].
        heights: Candidate plate heights h_u [m] (default: the grid's height and +-5 mm).
        tolerance: Errors (mm, deg) the stand-off must tolerate, combined as RSS.
        prior: Errors (mm, deg) tolerated as given and with opposite signs.
        margin: Extra clearance kept from both ends of the sensor's range, [m].
        joint_margin: Clearance from the motor limits, [rad].
        ring_radii: Cylinder ring radii tried for stage 2, [m].

    Raises:
        IdentificationError: No grid, an unknown criterion, or too few admissible candidates.
    """
    if criterion not in ("A", "D"):
        raise IdentificationError(f"design criterion {criterion!r}; valid: A, D")
    grid = setup.grid
    if grid is None:
        raise IdentificationError(f"{setup.source}: no [grid] section: nothing to compare with")
    per_knot = len(grid.theta4) * grid.samples
    count = grid.knots[0] * grid.knots[1] if readings_budget is None else readings_budget // per_knot
    if count <= len(PLANE_KEYS):
        raise IdentificationError(
            f"a budget of {readings_budget} readings gives {count} knots of {per_knot} readings; "
            f"at least {len(PLANE_KEYS) + 1} knots are needed"
        )
    geometry = DeltaGeometry()
    heights = tuple(heights) if heights is not None else (grid.height - 0.005, grid.height, grid.height + 0.005)
    points = _candidates(setup, half_extent, step, heights, geometry, joint_margin)
    jacobian, sigma = plane_stage_design(setup, {}, noise.std or 1.0, "paper", points)
    standoff = points[:, 2] + setup.sensor_offset[2] - setup.plane_height
    tol = to_si({**DEFAULT_TOLERANCE_MM_DEG, **(tolerance or {})})
    spread = np.sqrt(np.sum((jacobian * np.array([tol.get(k, 0.0) for k in PLANE_KEYS]))**2, axis=1))
    pri = to_si({**DEFAULT_PRIOR_MM_DEG, **(prior or {})})
    spread = np.maximum(spread, np.abs(jacobian @ np.array([pri.get(k, 0.0) for k in PLANE_KEYS])))
    low, high = setup.sensor_range
    admissible = (standoff - spread - margin >= low) & (standoff + spread + margin <= high)
    if admissible.sum() < count:
        raise IdentificationError(
            f"only {int(admissible.sum())} candidate knots keep the stand-off in the sensor range "
            f"[{low * 1e3:g}, {high * 1e3:g}] mm; {count} needed (widen half_extent or heights)"
        )
    points, jacobian, sigma = points[admissible], jacobian[admissible], sigma[admissible]
    rows = jacobian / sigma[:, None]
    radius = np.hypot(points[:, 0] - setup.base_position[0], points[:, 1] - setup.base_position[1])
    start = list(np.argsort(-radius)[: len(PLANE_KEYS)])
    chosen = _select(rows, count, criterion, start)
    plane_bound = observability(jacobian[chosen], PLANE_KEYS, sigma[chosen] * (noise.std / (noise.std or 1.0)))
    reference_jacobian, reference_sigma = plane_stage_design(setup, {}, noise.std)
    reference = observability(reference_jacobian, PLANE_KEYS, reference_sigma)
    cylinders, sweep, edge_bound, reference_edge = _plan_ring(setup, joint_noise, ring_radii, criterion)
    knots = points[chosen].copy()
    knots.setflags(write=False)
    return MeasurementPlan(
        setup, knots, cylinders, sweep, criterion, plane_bound, reference, edge_bound,
        reference_edge, noise, joint_noise, int(admissible.sum()),
    )


def _rescale(bound: Observability, factor: float) -> Observability:
    """The bound for noise ``factor`` times larger (std linear, covariance quadratic)."""
    return dataclasses.replace(
        bound, std={k: v * factor for k, v in bound.std.items()}, covariance=bound.covariance * factor**2
    )


def _ring(setup: CampaignSetup, radius: float, count: int, top: float, cyl_radius: float) -> tuple[Cylinder, ...]:
    cx, cy = setup.base_position[:2]
    return tuple(
        Cylinder(center=(cx + radius * math.cos(2 * math.pi * k / count),
                         cy + radius * math.sin(2 * math.pi * k / count)),
                 radius=cyl_radius, top=top)
        for k in range(count)
    )


def _plan_ring(setup: CampaignSetup, joint_noise: NoiseModel, radii: Sequence[float], criterion: str):
    if setup.sweep is None or not setup.cylinders:
        return setup.cylinders, setup.sweep, None, None
    noise = joint_noise if joint_noise.std > 0 else NoiseModel(math.radians(0.1))
    reference = edge_stage_bound(setup, {}, noise)
    best = (reference.criterion(criterion), setup.cylinders, setup.sweep, reference)
    template = setup.cylinders[0]
    for radius in radii:
        cylinders = _ring(setup, radius, len(setup.cylinders), template.top, template.radius)
        sweep = dataclasses.replace(setup.sweep, radius=radius)
        candidate = dataclasses.replace(setup, cylinders=cylinders, sweep=sweep)
        try:
            bound = edge_stage_bound(candidate, {}, noise)
        except (SimulationError, DeltaPinError):
            continue
        value = bound.criterion(criterion)
        if value < best[0]:
            best = (value, cylinders, sweep, bound)
    _, cylinders, sweep, bound = best
    factor = joint_noise.std / noise.std
    return cylinders, sweep, _rescale(bound, factor), _rescale(reference, factor)


def format_plan_comparison(plan: MeasurementPlan) -> str:
    """A print-ready table of every parameter's bound, the setup's plan beside the proposed."""
    grid = plan.setup.grid
    lines = [
        f"Cramer-Rao bound (1 sigma), {plan.criterion}-optimal plan, plane noise std "
        f"{plan.noise.std * 1e3:.4g} mm per reading, joint noise std {math.degrees(plan.joint_noise.std):.4g} deg",
        f"stage 1: setup grid {grid.knots[0]}x{grid.knots[1]} over {grid.size[0] * 1e3:g}x"
        f"{grid.size[1] * 1e3:g} mm at h_u {grid.height * 1e3:g} mm vs {len(plan.knots)} chosen knots "
        f"(of {plan.candidates} admissible), heights {sorted({round(float(z) * 1e3, 3) for z in plan.knots[:, 2]})} mm, "
        f"{len(grid.theta4)} x {grid.samples} readings per knot in both",
        f"{'parameter':<16}{'setup plan':>14}{'proposed':>14}{'ratio':>10}",
    ]
    pairs = [(plan.reference_plane_bound, plan.plane_bound)]
    if plan.edge_bound is not None:
        pairs.append((plan.reference_edge_bound, plan.edge_bound))
    for reference, proposed in pairs:
        for key in reference.keys:
            a, b = reference.std[key], proposed.std[key]
            ratio = a / b if b > 0 else math.inf
            lines.append(f"{key:<16}{a:>14.5f}{b:>14.5f}{ratio:>10.2f}")
    ref_key, ref_worst = plan.reference_plane_bound.worst
    new_key, new_worst = plan.plane_bound.worst
    lines.append(
        f"worst stage-1 bound: {ref_worst:.5f} ({ref_key}) -> {new_worst:.5f} ({new_key}), "
        f"{plan.improvement:.2f}x lower"
    )
    lines.append(
        f"condition number (unit-scaled): {plan.reference_plane_bound.condition_number:.4g} -> "
        f"{plan.plane_bound.condition_number:.4g}"
    )
    if plan.edge_bound is not None:
        ring = math.hypot(*np.subtract(plan.cylinders[0].center, plan.setup.base_position[:2]))
        lines.append(f"stage 2: {len(plan.cylinders)} cylinders on a {ring * 1e3:g} mm ring, sweep radius "
                     f"{plan.sweep.radius * 1e3:g} mm")
    return "\n".join(lines)


def write_plan(plan: MeasurementPlan, folder: str | PathLike[str]) -> tuple[Path, Path]:
    """Write ``setup.toml`` (proposed cylinders and sweep) and ``knots.csv`` into a folder.

    SPEC.md's ``[grid]`` is a regular grid and cannot hold the proposed knots, so they go to
    ``knots.csv`` (``knot,x_mm,y_mm,z_mm``, plate-centre targets in the world) beside it; the
    setup keeps its grid for the samples and theta4.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    setup_path, knots_path = folder / "setup.toml", folder / "knots.csv"
    write_setup(setup_path, plan.to_setup())
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["knot", "x_mm", "y_mm", "z_mm"])
    for i, p in enumerate(plan.knots):
        writer.writerow([i, *(f"{v * 1e3:.6f}" for v in p)])
    write_text_atomic(knots_path, out.getvalue())
    return setup_path, knots_path
