"""The campaign tools on any robot: the Cramer-Rao bound, a D-optimal pose plan, a noise study.

All three read a ``calibration.toml`` project and work on its :class:`CalibrationProblem`:

* the bound of the identified keys is ``sqrt diag (J^T J)^-1`` with ``J`` the Jacobian of the
  residuals divided by their stated noise, at the given parameter values;
* the plan chooses, among reachable candidate readings (the project's own rows moved at random
  within the joint limits and solved through the loops; rows the chain cannot take are left
  out), the ones that maximise ``log det`` of the information, one at a time, by the matrix
  determinant lemma on the rows a candidate adds (a rank-one update per residual row). Keys
  the project's data cannot separate (a base yaw and a first joint about the same axis) are
  left out of the plan and named, as ``calibrate --drop-unobservable`` leaves them out of the fit;
* the noise study simulates each file's readings at the given values with its stated noise,
  refits, and sets the spread of the estimates beside the bound.

Only kinds whose readings are values (``point``, ``pose``, ``distance``) are planned and
simulated: ``contact`` and ``edge`` readings are events, recorded where a search found them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from delta_pin import unit_scale
from delta_pin.closed_chain import RowError
from delta_pin.joint_roles import actuated_readings
from identification.errors import IdentificationError, InvalidValueError, SetupError, SolverError
from identification.fit.least_squares import fit
from identification.fit.observability import Combination
from identification.fit.statistics import least_squares_covariance
from identification.measurements import MEASUREMENT_TYPES
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem
from identification.project.project_file import CalibrationProject

__all__ = ["PosePlan", "bound", "noise_study", "plan_poses"]



def _value_kinds() -> str:
    """The kinds whose readings are values at a commanded pose, for a message."""
    return ", ".join(kind for kind, cls in MEASUREMENT_TYPES.items() if not cls.records_events)


def _x(problem: CalibrationProblem, values_mm_deg: Mapping[str, float] | None) -> np.ndarray:
    values = dict(values_mm_deg or {})
    return np.array([values.get(k, 0.0) * unit_scale(k) for k in problem.keys])


def _require_noise(problem: CalibrationProblem, what: str) -> None:
    if not problem.noise_known:
        raise SetupError(problem.source, f"{what} needs every measurement's noise_mm / noise_deg stated")


def bound(problem: CalibrationProblem, values_mm_deg: Mapping[str, float] | None = None) -> dict[str, float]:
    """Cramer-Rao bound of every identified key (key units) at the given values.

    Raises:
        SetupError: A measurement file states no noise.
        SolverError: The data cannot separate the keys.
    """
    _require_noise(problem, "the Cramer-Rao bound")
    _, jacobian = problem.evaluate(_x(problem, values_mm_deg))
    try:
        covariance = least_squares_covariance(jacobian)
    except (np.linalg.LinAlgError, IdentificationError) as err:
        raise SolverError(f"{problem.source}: the information matrix is singular: {problem.observability().message()}") from err
    return {k: float(math.sqrt(covariance[i, i]) / unit_scale(k)) for i, k in enumerate(problem.keys)}


@dataclass(frozen=True)
class PosePlan:
    """Readings chosen to lower the bound.

    Attributes:
        measurement: The measurement file planned.
        readings: (N, n_act) chosen actuated readings, SI.
        bound_plan: Bound of each key with the plan (key units).
        bound_data: Bound with the same number of the project's own rows (its first N).
        candidates: Reachable candidates the plan chose from.
        log_det_plan: ``log det`` of the information with the plan (what it maximises).
        log_det_data: The same with the project's own first N rows.
        dropped: The keys the project's data cannot separate, left out of the plan (held at
            their values) with what absorbs each.
    """

    measurement: str
    readings: np.ndarray
    bound_plan: dict[str, float]
    bound_data: dict[str, float]
    candidates: int
    log_det_plan: float = math.nan
    log_det_data: float = math.nan
    dropped: tuple[Combination, ...] = ()

    @property
    def worst_ratio(self) -> float:
        """Worst bound of the project's rows over the plan's (above 1: the plan is better)."""
        worst_data = max(self.bound_data.values())
        worst_plan = max(self.bound_plan.values())
        return worst_data / worst_plan


def _candidates(problem: CalibrationProblem, data: MeasurementData, count: int, rng) -> np.ndarray:
    """Reachable readings near the project's own rows, within the joint limits."""
    kinematics = problem.kinematics
    model = kinematics.model
    index_q = [model.joints[model.getJointId(j)].idx_q for j in kinematics.actuated_joints]
    low, high = model.lowerPositionLimit[index_q], model.upperPositionLimit[index_q]
    limited = (high > low) & np.isfinite(low) & np.isfinite(high)
    spread = np.maximum(data.actuated.std(axis=0), 1e-3)
    rows = data.actuated[rng.integers(0, len(data), count)] + rng.normal(0.0, 0.5, (count, spread.size)) * spread
    rows = np.where(limited, np.clip(rows, low, high), rows)
    if kinematics.robot.mimics:
        # a mimic joint is not moved at random: it follows its master's new reading
        rows = actuated_readings(kinematics.robot, rows[:, : len(kinematics.robot.read_joints)])
    reachable = []
    for row in rows:
        try:
            data.measurement.frames_at(kinematics, row[None], ())
        except RowError:
            continue
        reachable.append(row)
    return np.array(reachable).reshape(-1, spread.size)


def plan_poses(
    project: CalibrationProject,
    count: int | None = None,
    candidates: int = 400,
    values_mm_deg: Mapping[str, float] | None = None,
    seed: int = 0,
    measurement: int = 0,
) -> PosePlan:
    """A D-optimal choice of ``count`` readings for one measurement file (default: the first).

    Args:
        project: The project; its other files stay as they are in the information.
        count: Readings to choose, at least 1 (default: as many as the file has).
        candidates: Candidate readings to draw, 0 or more (0: choose among the file's own rows).
        values_mm_deg: Parameter values to plan at (default: nominal).
        seed: Seed of the candidates.
        measurement: Index of the measurement file to plan.

    Raises:
        InvalidValueError: ``count`` below 1 or ``candidates`` below 0.
        SetupError: A kind that cannot be planned, or no stated noise.
    """
    if count is not None and int(count) < 1:
        raise InvalidValueError("count", count, "at least 1 reading to choose")
    if int(candidates) < 0:
        raise InvalidValueError("candidates", candidates, "0 or more candidates to draw")
    problem = project.problem()
    _require_noise(problem, "planning")
    if problem.compliance_keys:
        raise SetupError(project.path, "planning does not take the joints' compliance keys yet ("
                         f"{', '.join(problem.compliance_keys)}): plan without them, then calibrate with them")
    data = problem.data[measurement]
    if data.measurement.records_events:
        raise SetupError(project.path, f"measurement {data.measurement.name!r} is a {data.measurement.kind}: only "
                         f"{_value_kinds()} readings can be planned (events are found by a search)")
    count = len(data) if count is None else int(count)
    problem, dropped = _separable(problem, values_mm_deg)
    rng = np.random.default_rng(seed)
    pool = np.vstack([data.actuated, _candidates(problem, data, candidates, rng)])
    x = _x(problem, values_mm_deg)
    problem.kinematics.set_parameters(problem._robot_values(x))
    frames = data.measurement.frames_at(problem.kinematics, pool, problem.keys)
    # observed = the exact readings: the Jacobian at a residual of zero
    residual = data.measurement.residuals(frames, data.measurement.exact_values(frames))
    sigma = data.measurement.sigma(None, problem.joint_units)
    blocks = residual.d_parameters / sigma[None, :, None]  # (P, rows, n)
    others = [i for i in range(len(problem.data)) if i != measurement]
    base = np.zeros((len(problem.keys),) * 2)
    if others or problem.prior:
        held = CalibrationProblem(problem.kinematics, [problem.data[i] for i in others], problem.keys,
                                  problem.known, problem.prior, problem.bounds, problem.source) if others else None
        if held is not None:
            _, j = held.evaluate(x)
            base += j.T @ j
        else:
            for key, (_, std) in problem.prior.items():
                k = problem.keys.index(key)
                base[k, k] += 1.0 / std**2
    scale = np.array([unit_scale(k) for k in problem.keys])
    regular = np.diag((1e-6 / scale) ** 2)  # a faint start so the first choices have a determinant
    information = base + regular
    chosen: list[int] = []
    available = np.ones(len(pool), dtype=bool)
    for _ in range(min(count, len(pool))):
        inverse = _inverse(information, float(np.diag(regular).min()))
        # log det(A + B^T B) - log det A = log det(I + B A^-1 B^T) for each candidate's rows B
        gain = np.linalg.slogdet(np.eye(blocks.shape[1])[None] + blocks @ inverse @ blocks.transpose(0, 2, 1))[1]
        gain[~available] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        available[best] = False
        information = information + blocks[best].T @ blocks[best]

    def information_of(rows: list[int]) -> np.ndarray:
        return base + sum((blocks[r].T @ blocks[r] for r in rows), np.zeros_like(base))

    def bound_of(rows: list[int]) -> dict[str, float]:
        covariance = np.linalg.pinv(information_of(rows))
        return {k: float(math.sqrt(max(covariance[i, i], 0.0)) / unit_scale(k)) for i, k in enumerate(problem.keys)}

    own = list(range(min(count, len(data))))
    return PosePlan(
        data.measurement.name, pool[chosen].copy(), bound_of(chosen), bound_of(own), len(pool) - len(data),
        float(np.linalg.slogdet(information_of(chosen))[1]), float(np.linalg.slogdet(information_of(own))[1]),
        dropped,
    )


def _inverse(information: np.ndarray, floor: float) -> np.ndarray:
    """The inverse of the information; where rounding took the faint start's directions to zero
    or below (a precise sensor: rows of 1e10 beside a start of 1e-9), those directions put back
    at the start's level."""
    try:
        return np.linalg.inv(information)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(information)
        return (vectors / np.maximum(values, floor)) @ vectors.T


def _separable(
    problem: CalibrationProblem, values_mm_deg: Mapping[str, float] | None,
) -> tuple[CalibrationProblem, tuple[Combination, ...]]:
    """The problem on the keys its data can separate (the others held), and the keys left out.

    The same choice as ``CalibrationProblem.solve(drop_unobservable=True)``: walking the keys in
    the project's order, a key its data cannot tell from the keys before it is left out.
    """
    report = problem.observability(_x(problem, values_mm_deg))
    if report.separable:
        return problem, ()
    values = dict(zip(problem.keys, _x(problem, values_mm_deg)))
    held = {**problem.known, **{c.key: values[c.key] for c in report.dropped}}
    kept = CalibrationProblem(problem.kinematics, problem.data, report.kept, held, problem.prior,
                              problem.bounds, problem.source)
    return kept, report.dropped


def noise_study(
    project: CalibrationProject,
    trials: int = 100,
    values_mm_deg: Mapping[str, float] | None = None,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Monte Carlo of the project's own readings with each file's stated noise, beside the bound.

    Returns:
        ``{key: {"bound", "spread", "ratio", "mean_error"}}`` in key units.

    Raises:
        SetupError: A file whose kind records events, or no stated noise.
    """
    problem = project.problem()
    _require_noise(problem, "the noise study")
    for data in problem.data:
        if data.measurement.records_events:
            raise SetupError(project.path, f"measurement {data.measurement.name!r} is a {data.measurement.kind}: "
                             f"the noise study simulates {_value_kinds()} readings only")
    x = _x(problem, values_mm_deg)
    problem.kinematics.set_parameters(problem._robot_values(x))
    exact = []
    for index, data in enumerate(problem.data):
        sagged = problem._sagged(index, problem.values(x))  # the joints' sag under the load, if any
        frames = data.measurement.frames_at(problem.kinematics, sagged.actuated, ())
        exact.append(data.measurement.exact_values(frames))
    limits = bound(problem, values_mm_deg)
    rng = np.random.default_rng(seed)
    estimates = []
    for _ in range(trials):
        noisy = []
        for data, values in zip(problem.data, exact):
            sigma = data.measurement.sigma(None, problem.joint_units)
            observed = data.measurement.with_noise(values, rng.normal(0.0, 1.0, values.shape), sigma)
            noisy.append(MeasurementData(data.measurement, data.actuated, observed, data.source, data.lines,
                                         payload=data.payload, ignored_columns=data.ignored_columns))
        trial = CalibrationProblem(problem.kinematics, noisy, problem.keys, problem.known, problem.prior, problem.bounds, problem.source)
        result = fit(trial.evaluate, problem.keys, x, noise_known=True)
        estimates.append([result.estimates[k] for k in problem.keys])
    values = np.array(estimates)
    truth = x / np.array([unit_scale(k) for k in problem.keys])
    out = {}
    for i, key in enumerate(problem.keys):
        spread = float(values[:, i].std(ddof=1))
        out[key] = {"bound": limits[key], "spread": spread, "ratio": spread / limits[key],
                    "mean_error": float(values[:, i].mean() - truth[i])}
    return out
