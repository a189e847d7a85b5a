"""Measurement plans that lower the Cramer-Rao bound of the two stages.

Stage 1: the knots are chosen among a candidate set of reachable plate-centre positions (a
square lattice around the base axis, at several heights ``h_u``) by a greedy D- or A-optimal
selection followed by a Fedorov exchange, for the same number of knots (so the same number of
readings) as the setup's grid. A candidate is kept only if the nominal inverse kinematics reaches
it inside the motor limits, its spot stays clear of the cylinders, and each of its readings stays
inside the sensor's range for every truth sampled from the prior error box (see
:func:`propose_plan`).

Stage 2: the cylinder ring (the sweep on the ring's circle) is chosen among a few radii by the
same criterion on stage 2's bound.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from delta_pin import unit_scale
from delta_pin.errors import DeltaPinError
from delta_pin.robots import DeltaGeometry, delta_closed_form_ik
from identification.delta4.cramer_rao import Observability, edge_stage_bound, observability, plane_stage_design
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS
from identification.delta4.setup import CampaignSetup, Cylinder, SweepPlan, write_setup
from identification.delta4.simulator import SimulationError
from identification.errors import IdentificationError

__all__ = [
    "DEFAULT_PRIOR_BOX_MM_DEG",
    "MeasurementPlan",
    "format_plan_comparison",
    "prior_samples",
    "propose_plan",
    "write_plan",
]

#: The prior error box every reading must tolerate, mm and deg: stage-1 errors of the size of
#: the paper's section-6 values with either sign, the sensor mounted to +-5 mm and +-3 deg
#: laterally (the range of the paper's Fig. 5) and to +-1 mm along its ray. Keys absent here (the
#: stage-2 keys d_x, d_y, delta_z) do not change a plane reading at all.
DEFAULT_PRIOR_BOX_MM_DEG = {
    "delta_x_deg": 1.0, "delta_y_deg": 1.5, "d_z_mm": 1.0,
    "theta1_off_deg": 1.0, "theta2_off_deg": 1.5, "theta3_off_deg": 1.0,
    "sensor_d_x_mm": 5.0, "sensor_d_y_mm": 5.0, "sensor_d_z_mm": 1.0,
    "sensor_delta_x_deg": 3.0, "sensor_delta_y_deg": 3.0, "sensor_delta_z_deg": 3.0,
}
#: Clearance kept between a plane spot and a cylinder's rim, [m] (the spot must hit the plane).
CYLINDER_CLEARANCE = 0.010

#: Progress callback: (phase, done, total).
PlanProgress = Callable[[str, int, int], None]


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
        prior_box: The error box (mm, deg) the readings were planned to tolerate.
        standoff_range: Smallest and largest stand-off of the chosen knots over the sampled
            prior, linearised, in [m] (the sensor's range must hold it).
        footprint: ``(x_min, x_max, y_min, y_max)`` of the plane area the laser spots need,
            world frame, in [m], widened by the lateral error the prior allows.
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
    prior_box: dict[str, float] = dataclasses.field(default_factory=dict)
    standoff_range: tuple[float, float] = (math.nan, math.nan)
    footprint: tuple[float, float, float, float] = (math.nan,) * 4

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
        """The setup with the proposed knots (``[grid] knots_mm``), cylinders and sweep."""
        grid = self.setup.grid
        targets = tuple(tuple(float(v) for v in p) for p in self.knots)
        xs, ys = self.knots[:, 0], self.knots[:, 1]
        planned = dataclasses.replace(
            grid, size=(float(xs.max() - xs.min()), float(ys.max() - ys.min())),
            knots=(len(targets), 1), targets=targets,
        )
        return dataclasses.replace(
            self.setup, cylinders=self.cylinders, sweep=self.sweep or self.setup.sweep, grid=planned,
            source="propose_plan()",
        )


def _candidates(setup: CampaignSetup, half_extent: float, step: float, heights: Sequence[float],
                geometry: DeltaGeometry, joint_margin: float) -> np.ndarray:
    """Lattice points the nominal closed-form IK reaches with ``joint_margin`` to the limits."""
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
    return np.array(points).reshape(-1, 3)


def _clear_of_cylinders(points: np.ndarray, cylinders: Sequence[Cylinder], clearance: float) -> np.ndarray:
    """Mask of knots whose spot (below the plate centre) stays ``clearance`` off every rim."""
    keep = np.ones(len(points), dtype=bool)
    for cylinder in cylinders:
        gap = np.hypot(points[:, 0] - cylinder.center[0], points[:, 1] - cylinder.center[1])
        keep &= gap > cylinder.radius + clearance
    return keep


def _select(rows: np.ndarray, count: int, criterion: str, start: Sequence[int],
            progress: PlanProgress | None = None) -> list[int]:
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
    passes = 10
    for sweep in range(passes):
        if progress is not None:
            progress("exchange", sweep, passes)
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
    if progress is not None:
        progress("exchange", passes, passes)
    return chosen


def prior_samples(box_mm_deg: Mapping[str, float], count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Truths drawn uniformly in a symmetric error box, plus its corners along each axis.

    Args:
        box_mm_deg: Half-width of each key's error (mm, deg).
        count: Number of uniform draws.
        seed: Seed of the draws.

    Returns:
        Each key's sampled values in SI, ``count + 2 * len(box)`` of them.
    """
    keys = list(box_mm_deg)
    rng = np.random.default_rng(seed)
    half = np.array([box_mm_deg[k] * unit_scale(k) for k in keys])
    draws = rng.uniform(-1.0, 1.0, (count, len(keys))) * half
    axes = np.vstack([np.diag(half), -np.diag(half)])
    values = np.vstack([draws, axes])
    return {k: values[:, i] for i, k in enumerate(keys)}


def propose_plan(
    setup: CampaignSetup,
    readings_budget: int | None = None,
    criterion: str = "D",
    *,
    noise: NoiseModel = NoiseModel(1e-4),
    joint_noise: NoiseModel = NoiseModel(math.radians(0.05)),
    half_extent: float = 0.2,
    step: float = 0.025,
    heights: Sequence[float] | None = None,
    prior_box: Mapping[str, float] | None = None,
    prior_draws: int = 1024,
    margin: float = 0.0015,
    joint_margin: float = math.radians(3.0),
    ring_radii: Sequence[float] = (0.15, 0.2, 0.25, 0.3),
    progress: PlanProgress | None = None,
) -> MeasurementPlan:
    """Knots and cylinders that lower the Cramer-Rao bound against the setup's own plan.

    A candidate knot is admissible when the nominal closed-form IK reaches it with
    ``joint_margin`` to the motor limits, its laser spot keeps :data:`CYLINDER_CLEARANCE` off
    every (planned) cylinder rim, and every one of its readings (each theta4) stays ``margin``
    inside the sensor's range for every truth of a sample of the prior box (``prior_draws``
    uniform draws plus the box's axis ends), the reading's change being linearised:
    ``t(p) = t_0 + dt/dp . p`` (second-order terms are below 0.1 mm for this box).

    Args:
        setup: The campaign; its grid gives the reference plan, the samples and theta4.
        readings_budget: Total plane readings (knots x theta4 x samples); default: the grid's.
        criterion: "D" (log det of the covariance) or "A" (its trace, mm^2 and deg^2).
        noise: Noise of one distance sample ([m]); the default is the paper's +-0.1 mm.
        joint_noise: Noise on theta1..3 at an edge detection ([rad]); default +-0.05 deg.
        half_extent: Half-side of the candidate lattice around the base axis, [m]; the plane
            must cover this square (plus the spot's lateral error).
        step: Lattice step, [m].
        heights: Candidate plate heights h_u [m] (default: the grid's height and +-5 mm).
        prior_box: Half-widths (mm, deg) of the errors to tolerate, by key (default
            :data:`DEFAULT_PRIOR_BOX_MM_DEG`); keys not given are 0.
        prior_draws: Uniform draws from the box used to bound the stand-off.
        margin: Clearance kept from both ends of the sensor's range, [m].
        joint_margin: Clearance from the motor limits, [rad].
        ring_radii: Cylinder ring radii tried for stage 2, [m].
        progress: Called as ``progress(phase, done, total)`` while planning.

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
    box = dict(DEFAULT_PRIOR_BOX_MM_DEG if prior_box is None else prior_box)
    if progress is not None:
        progress("stage 2 ring", 0, 1)
    cylinders, sweep, edge_bound, reference_edge = _plan_ring(setup, joint_noise, ring_radii, criterion)
    if progress is not None:
        progress("stage 2 ring", 1, 1)
    geometry = DeltaGeometry(sensor_offset=tuple(setup.sensor_offset))
    heights = tuple(heights) if heights is not None else (grid.height - 0.005, grid.height, grid.height + 0.005)
    points = _candidates(setup, half_extent, step, heights, geometry, joint_margin)
    points = points[_clear_of_cylinders(points, cylinders, CYLINDER_CLEARANCE)]
    if len(points) < count:
        raise IdentificationError(
            f"only {len(points)} reachable candidate knots clear of the cylinders; {count} needed "
            "(widen half_extent or heights)"
        )
    n_theta4 = len(grid.theta4)
    box_keys = tuple(dict.fromkeys((*PLANE_KEYS, *box)))
    # One row per visit (knot, theta4), in plane_visits' order: each reading must stay in range.
    jacobians, chunk = [], 200
    for first in range(0, len(points), chunk):
        if progress is not None:
            progress("design", first, len(points))
        block, _ = plane_stage_design(setup, {}, 1.0, "separate", points[first:first + chunk], box_keys)
        jacobians.append(block)
    if progress is not None:
        progress("design", len(points), len(points))
    visit_rows = np.vstack(jacobians).reshape(len(points), n_theta4, len(box_keys))
    samples = prior_samples(box, prior_draws)
    draws = np.array([samples.get(k, np.zeros(prior_draws + 2 * len(box))) for k in box_keys])
    change = np.einsum("vtk,kd->vtd", visit_rows, draws)
    standoff = points[:, 2] + setup.sensor_offset[2] - setup.plane_height
    lowest = standoff + change.min(axis=(1, 2))
    highest = standoff + change.max(axis=(1, 2))
    low, high = setup.sensor_range
    admissible = (lowest - margin >= low) & (highest + margin <= high)
    if admissible.sum() < count:
        raise IdentificationError(
            f"only {int(admissible.sum())} candidate knots keep every reading in the sensor range "
            f"[{low * 1e3:g}, {high * 1e3:g}] mm over the prior box; {count} needed (a smaller "
            "prior box, wider heights or a longer-range sensor)"
        )
    keep = np.flatnonzero(admissible)
    plane_index = [box_keys.index(k) for k in PLANE_KEYS]
    # The stage's rows: equal-weight mean of a knot's visits (all visits have the same std).
    rows_si = visit_rows[keep][:, :, plane_index].mean(axis=1)
    sigma = np.full(len(keep), noise.std / math.sqrt(n_theta4 * grid.samples))
    scaled = rows_si / (sigma[:, None] if noise.std > 0 else 1.0)
    radius = np.hypot(points[keep, 0] - setup.base_position[0], points[keep, 1] - setup.base_position[1])
    start = list(np.argsort(-radius)[: len(PLANE_KEYS)])
    chosen = _select(scaled, count, criterion, start, progress)
    plane_bound = observability(rows_si[chosen], PLANE_KEYS, sigma[chosen])
    reference_jacobian, reference_sigma = plane_stage_design(setup, {}, noise.std)
    reference = observability(reference_jacobian, PLANE_KEYS, reference_sigma)
    picked = keep[chosen]
    knots = points[picked].copy()
    knots.setflags(write=False)
    lateral = math.hypot(box.get("sensor_d_x_mm", 0.0), box.get("sensor_d_y_mm", 0.0)) * 1e-3 + float(
        np.max(standoff[picked] + change[picked].max(axis=(1, 2)))
    ) * math.tan(math.radians(max(box.get("sensor_delta_x_deg", 0.0), box.get("sensor_delta_y_deg", 0.0))
                                + max(box.get("delta_x_deg", 0.0), box.get("delta_y_deg", 0.0))))
    footprint = (
        float(knots[:, 0].min() - lateral), float(knots[:, 0].max() + lateral),
        float(knots[:, 1].min() - lateral), float(knots[:, 1].max() + lateral),
    )
    return MeasurementPlan(
        setup, knots, cylinders, sweep, criterion, plane_bound, reference, edge_bound,
        reference_edge, noise, joint_noise, int(admissible.sum()), box,
        (float(lowest[picked].min()), float(highest[picked].max())), footprint,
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
    reference_grid = (f"{len(grid.targets)} explicit knots" if grid.targets else
                      f"setup grid {grid.knots[0]}x{grid.knots[1]} over {grid.size[0] * 1e3:g}x"
                      f"{grid.size[1] * 1e3:g} mm at h_u {grid.height * 1e3:g} mm")
    heights = sorted({round(float(z) * 1e3, 3) for z in plan.knots[:, 2]})
    lines = [
        f"Cramer-Rao bound (1 sigma, mm and deg), {plan.criterion}-optimal plan, plane noise std "
        f"{plan.noise.std * 1e3:.4g} mm per reading, joint noise std {math.degrees(plan.joint_noise.std):.4g} deg",
        f"stage 1: {reference_grid} vs {len(plan.knots)} chosen knots "
        f"(of {plan.candidates} admissible), heights {heights} mm, "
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
    x0, x1, y0, y1 = (v * 1e3 for v in plan.footprint)
    lines.append(
        f"plane footprint needed: x {x0:.0f} to {x1:.0f} mm, y {y0:.0f} to {y1:.0f} mm "
        f"({x1 - x0:.0f} x {y1 - y0:.0f} mm); stand-off over the prior box "
        f"{plan.standoff_range[0] * 1e3:.1f} to {plan.standoff_range[1] * 1e3:.1f} mm "
        f"(sensor range {plan.setup.sensor_range[0] * 1e3:g} to {plan.setup.sensor_range[1] * 1e3:g} mm); "
        f"every spot {CYLINDER_CLEARANCE * 1e3:g} mm or more off the cylinder rims"
    )
    box = ", ".join(f"{k} +-{v:g}" for k, v in plan.prior_box.items())
    lines.append(f"prior box tolerated: {box}")
    if plan.edge_bound is not None:
        ring = math.hypot(*np.subtract(plan.cylinders[0].center, plan.setup.base_position[:2]))
        lines.append(f"stage 2: {len(plan.cylinders)} cylinders on a {ring * 1e3:g} mm ring, sweep radius "
                     f"{plan.sweep.radius * 1e3:g} mm")
    return "\n".join(lines)


def write_plan(plan: MeasurementPlan, folder: str | PathLike[str]) -> Path:
    """Write the planned campaign's ``setup.toml`` into a folder.

    The chosen knots go into ``[grid] knots_mm`` (plate-centre targets ``[x, y, z]`` in the
    world, mm), the proposed cylinders and sweep into ``[[cylinders]]`` and ``[sweep]``;
    ``simulate``, ``view`` and ``identify`` read it as any other set-up.

    Returns:
        The path of the setup file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "setup.toml"
    write_setup(plan.to_setup(), path)
    return path
