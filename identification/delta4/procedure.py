"""The two-stage calibration of Maurine and Dombre, and the compensation it enables.

Stage 1 (the plane) identifies ``p1 = [delta_x, delta_y, d_z, theta1_off, theta2_off,
theta3_off]``; stage 2 (the cylinder edges) identifies ``p2 = [d_x, d_y, delta_z]`` with stage 1's
values held, and optionally the offsets again as a cross-check. A joint solve of all nine on both
data sets, each block weighted by its stage's residual RMS, may follow. The sensor's mounting
errors are not identified; the result reports how each would leak into the estimates.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from delta_pin.calibration_parameters import ParameterSet, from_si, to_si, unit_scale
from delta_pin.closed_chain import ClosedChainKinematics
from delta_pin.inverse_kinematics import solve_inverse_kinematics
from delta_pin.robot_model import RobotModel
from delta_pin.robots.delta4 import DELTA_CALIBRATION_KEYS, SENSOR_KEYS, delta_parameters
from identification.delta4.edge_stage import EDGE_KEYS, EDGE_KEYS_WITH_OFFSETS, EdgeStage
from identification.delta4.files import EdgeReadings, PlaneReadings
from identification.delta4.laser import LaserSensor
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, check_plane_visits, group_plane_readings
from identification.delta4.protocols import CommandPlanner
from identification.delta4.setup import CampaignSetup
from identification.errors import InputFileError, ModelDomainError, SetupError, SolverError
from identification.fit.least_squares import FitResult, fit, fit_problem
from identification.fit.statistics import MISFIT_SIGNIFICANCE, chi_square_test, least_squares_covariance

__all__ = [
    "CalibrationResult",
    "IterationState",
    "PositioningError",
    "calibrate",
    "calibration_kinematics",
    "campaign_planner",
    "campaign_robot",
    "compensated_commands",
    "positioning_error",
]


@dataclass(frozen=True)
class IterationState:
    """What a progress callback receives at every residual evaluation of a stage.

    Attributes:
        stage: "plane", "edges" or "joint".
        evaluation: Evaluation count within the stage, from 1.
        problem: The stage problem (:class:`PlaneStage` or :class:`EdgeStage`).
        x: Current estimate of the stage's parameters, SI.
        residual_rms: RMS of the current residuals (the stage's unit).
    """

    stage: str
    evaluation: int
    problem: object
    x: np.ndarray
    residual_rms: float


Callback = Callable[[IterationState], None]


@dataclass(frozen=True)
class CalibrationResult:
    """The identified parameters of a campaign.

    Attributes:
        parameters: The nine base and offset parameters (mm, deg); stage 2's offsets when
            it re-identified them are reported under ``cross_check``.
        std: Their standard deviations (mm, deg); NaN where not identified or where the data
            cannot tell (identical readings and no stated noise). Stage 2's include the
            uncertainty of stage 1's values it holds.
        plane: Stage 1's fit, if run.
        edges: Stage 2's fit, if run.
        joint: The joint solve of all nine, if run.
        warnings: Everything the fits could not separate or that looks wrong (``checks``
            included).
        checks: The warnings that the data or the estimate look wrong: a misfit against the
            stated noise, degenerate data, an implausible estimate (``--strict`` fails on
            them).
        misfit: Per stage, the chi-square tests against the set-up's stated noise.
        extra: More sections of ``result.json`` (cross-check, nuisance estimates).
    """

    parameters: dict[str, float]
    std: dict[str, float]
    plane: FitResult | None = None
    edges: FitResult | None = None
    joint: FitResult | None = None
    warnings: tuple[str, ...] = ()
    checks: tuple[str, ...] = ()
    misfit: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """``result.json`` content (docs/file_formats.md): ``parameters`` and ``std`` plus the stages.

        Each stage also gives its residual RMS in a named unit: ``residual_rms_mm`` (plane),
        ``residual_rms_deg`` (edges: the rim miss as the joint angle that explains it) and
        ``residual_rms_weighted`` (joint: 1 = each block's own RMS); ``residual_rms`` is SI.
        """
        stages = {}
        units = {"plane": ("residual_rms_mm", 1e3), "edges": ("residual_rms_deg", 180.0 / math.pi),
                 "joint": ("residual_rms_weighted", 1.0)}
        for name, result in (("plane", self.plane), ("edges", self.edges), ("joint", self.joint)):
            if result is not None:
                key, factor = units[name]
                stages[name] = {**result.to_dict(), key: result.residual_rms * factor}
        return {
            "parameters": dict(self.parameters),
            "std": {k: (None if math.isnan(v) else v) for k, v in self.std.items()},
            "stages": stages,
            "misfit": self.misfit,
            "warnings": list(self.warnings),
            "checks": list(self.checks),
            **self.extra,
        }


#: Sensor mounting errors stage 2 may identify beside ``p2`` when the sweeps turn theta4: the
#: lateral offset turns with theta4 while the base does not, so the data separate them; left
#: out, it inflates the residuals, and so the std from them, about 3x, without biasing ``p2``.
EDGE_NUISANCE_KEYS = ("sensor_d_x_mm", "sensor_d_y_mm")

#: Largest plausible size of each error (key units) on a Delta built and set up with care;
#: an estimate beyond is reported (a wrong set-up value absorbed whole, say).
DEFAULT_TOLERANCES = {
    "delta_x_deg": 5.0, "delta_y_deg": 5.0, "delta_z_deg": 5.0,
    "d_x_mm": 20.0, "d_y_mm": 20.0, "d_z_mm": 20.0,
    "theta1_off_deg": 5.0, "theta2_off_deg": 5.0, "theta3_off_deg": 5.0,
    "sensor_d_x_mm": 5.0, "sensor_d_y_mm": 5.0,
}


def calibration_kinematics(robot: RobotModel, setup: CampaignSetup) -> ClosedChainKinematics:
    """Kinematics with every Delta parameter available, base at the set-up's nominal place."""
    return ClosedChainKinematics(
        robot, ParameterSet(delta_parameters(robot)), base_position=setup.base_position
    )


def _watched(stage: str, problem, callback: Callback | None):
    if callback is None:
        return problem.evaluate
    count = [0]

    def evaluate(x, keys=None):
        r, j = problem.evaluate(x, keys)
        if keys is None:
            count[0] += 1
            callback(IterationState(stage, count[0], problem, np.array(x), float(np.sqrt(np.mean(r**2)))))
        return r, j

    return evaluate


def _solve(stage: str, problem, callback: Callback | None, alias_keys: Sequence[str],
           setup: CampaignSetup | None = None) -> FitResult:
    """Fit a stage. A row the robot cannot take at the start (nominal) values is bad input
    (:class:`InputFileError`, naming the row). One it cannot take only at a trial step is a step
    the solver rejects (:class:`ModelDomainError`); when the fit then stops there, short of a
    minimum, the set-up's values led it astray: :class:`SolverError` naming them."""
    watched = _watched(stage, problem, callback)
    count = [0]
    rejected = [0]

    def evaluate(x, keys=None):
        if keys is None:
            count[0] += 1
        try:
            return watched(x, keys)
        except InputFileError as err:
            if count[0] <= 1 or keys is not None:
                raise
            rejected[0] += 1
            raise ModelDomainError(str(err)) from err

    try:
        return fit_problem(problem, None, alias_keys, evaluate)
    except ModelDomainError as err:
        if not rejected[0] or setup is None:
            raise
        raise SolverError(
            f"{stage} stage diverged: {err}; the set-up values it relies on may be wrong: {_setup_keys(setup)}"
        ) from err


def _setup_keys(setup: CampaignSetup) -> str:
    base = ", ".join(f"{v * 1e3:g}" for v in setup.base_position)
    offset = ", ".join(f"{v * 1e3:g}" for v in setup.sensor_offset)
    return (f"{setup.source or 'setup'}: plane.height_mm = {setup.plane_height * 1e3:g}, "
            f"robot.base_position_mm = [{base}], sensor.offset_mm = [{offset}]")


def _chi_square_test(name: str, statistic: float, dof: int, noise: str) -> tuple[dict, str | None]:
    """The misfit test of one statistic (``result.json``'s summary of it) and a warning or None."""
    test = chi_square_test(statistic, dof)
    summary = {"chi_square": statistic, "dof": dof, "p_value": test.p_value, "noise": noise}
    ratio = math.sqrt(statistic / dof) if dof > 0 else math.nan
    if test.too_large:
        return summary, (
            f"misfit: {name} are {ratio:.3g} times the stated noise ({noise}; chi-square "
            f"{statistic:.4g} for {dof} degrees of freedom, p = {test.p_value:.2g}): a wrong set-up value "
            "or data that do not belong together"
        )
    if test.too_small:
        return summary, (
            f"{name} are {ratio:.3g} times the stated noise ({noise}; chi-square {statistic:.4g} "
            f"for {dof} degrees of freedom, p(below) = {test.p_below:.2g}): the stated noise is wrong "
            "or the readings are not raw"
        )
    return summary, None


def _std_from(covariance: np.ndarray, keys: Sequence[str]) -> dict[str, float]:
    return {k: float(math.sqrt(max(covariance[i, i], 0.0)) / unit_scale(k)) for i, k in enumerate(keys)}


#: Above this many residuals the misfit test takes the rows as independent (no m x m algebra).
_FULL_TEST_ROWS = 3000


@dataclass
class _StageStatistics:
    """What the misfit tests leave for one stage: covariance (SI), std, tests, warnings."""

    covariance: np.ndarray
    std: dict[str, float]
    tests: dict
    checks: list[str]
    alone: np.ndarray | None = None


def _stage_statistics(
    label: str,
    fit_result: FitResult,
    row_std: np.ndarray | None,
    noise_text: str,
    extra_tests: Sequence[tuple[str, float, int]] = (),
    carried: tuple[np.ndarray, np.ndarray] | None = None,
) -> _StageStatistics:
    """Misfit tests and honest std of one stage.

    The residuals' covariance is ``S = diag(row_std^2) + J_h C_h J_h^T``: the stated noise of
    each row, plus what the held values' covariance ``C_h`` (stage 1's, for stage 2) puts
    into them through their Jacobian ``J_h``. The estimate ``x = A y`` with
    ``A = (J^T J)^-1 J^T`` then has covariance ``A S A^T``, and the residuals ``r = P y``
    (``P = I - J A``) give ``chi^2 = r^T (P S P)^+ r`` on ``m - n`` degrees of freedom. When
    that test fails, the covariance is inflated by ``chi^2 / (m - n)``. Without a stated noise
    the covariance is the fit's (from the residuals) plus ``G C_h G^T`` (``G = -A J_h``), and
    NaN when the residuals vanish (identical readings tell nothing of the noise).

    Args:
        label: "stage 1" or "stage 2", for messages.
        fit_result: The stage's fit.
        row_std: Stated std of each residual (the fit's units), or None.
        noise_text: The stated noise in words (``sensor.noise_mm = 0.1``).
        extra_tests: More ``(name, chi-square, dof)`` to test (the plane's spreads).
        carried: ``(J_h, C_h)`` of held values, or None.
    """
    checks: list[str] = []
    tests: dict = {}
    keys = fit_result.keys
    jacobian = fit_result.jacobian
    m, n = jacobian.shape
    dof = m - n
    a = np.linalg.solve(jacobian.T @ jacobian, jacobian.T)
    gain_cov = None
    if carried is not None:
        gain = a @ carried[0]
        gain_cov = gain @ carried[1] @ gain.T
    degenerate = fit_result.residual_rms <= 1e-12 * max(1.0, float(np.max(np.abs(jacobian))))
    if row_std is None:
        if degenerate:
            checks.append(
                f"{label}: the residuals are zero (identical or noise-free readings) and the set-up "
                "states no noise: the std cannot be estimated"
            )
            nan = np.full((n, n), np.nan)
            return _StageStatistics(nan, {k: math.nan for k in keys}, tests, checks, nan)
        covariance = fit_result.covariance + (0.0 if gain_cov is None else gain_cov)
        return _StageStatistics(covariance, _std_from(covariance, keys), tests, checks,
                                fit_result.covariance)
    r = fit_result.residuals
    alone = least_squares_covariance(jacobian, row_std=row_std)
    covariance = alone + (0.0 if gain_cov is None else gain_cov)
    if carried is None or m > _FULL_TEST_ROWS:
        statistic = float(np.sum((r / row_std) ** 2))
    else:
        s = np.diag(row_std**2) + carried[0] @ carried[1] @ carried[0].T
        p = np.eye(m) - jacobian @ a
        statistic = float(r @ np.linalg.pinv(p @ s @ p, rcond=1e-10, hermitian=True) @ r)
    summary, warning = _chi_square_test(f"{label} residuals", statistic, dof, noise_text)
    tests["residuals"] = summary
    if warning:
        checks.append(f"{label}: {warning}")
        if statistic > dof:
            covariance = covariance * (statistic / dof)
            alone = alone * (statistic / dof)
    for name, value, k in extra_tests:
        summary, warning = _chi_square_test(f"{label} {name}", value, k, noise_text)
        tests[name] = summary
        if warning:
            checks.append(f"{label}: {warning}")
    if degenerate:
        checks.append(f"{label}: the residuals are zero (identical or noise-free readings): the "
                      "std shown are those of the stated noise, not measured")
    return _StageStatistics(covariance, _std_from(covariance, keys), tests, checks, alone)


def _edge_fit(kinematics, setup, edges, keys, fixed, sensor, callback, sensor_aliases, nuisance):
    problem = EdgeStage(
        kinematics, edges.cylinder, edges.joints, setup.cylinders, (*keys, *nuisance),
        {k: v for k, v in fixed.items() if k not in keys and k not in nuisance}, sensor,
        source=edges.source,
    )
    try:
        return problem, _solve("edges", problem, callback, sensor_aliases, setup)
    except SolverError as err:
        raise SolverError(
            f"stage 2 (edges, {edges.source}; {setup.source or 'the set-up'}: cylinders, "
            f"robot.base_position_mm): {err}"
        ) from err


def _improves(narrow: FitResult, wide: FitResult) -> bool:
    """Whether the extra parameters of ``wide`` explain the data better than chance (F-test)."""
    from scipy.stats import f as fisher

    extra = len(wide.keys) - len(narrow.keys)
    dof = wide.n_observations - len(wide.keys)
    rss_narrow = float(narrow.residuals @ narrow.residuals)
    rss_wide = float(wide.residuals @ wide.residuals)
    if extra <= 0 or dof <= 0:
        return False
    if rss_wide <= 1e-300:
        return rss_narrow > 1e-300
    statistic = (rss_narrow - rss_wide) / extra / (rss_wide / dof)
    return float(fisher.sf(statistic, extra, dof)) < MISFIT_SIGNIFICANCE


def _plausibility(estimates: Mapping[str, float], tolerances: Mapping[str, float]) -> list[str]:
    out = []
    for key, value in estimates.items():
        limit = tolerances.get(key)
        if limit is not None and abs(value) > limit:
            unit = key.rsplit("_", 1)[-1]
            out.append(
                f"{key} = {value:+.4g} {unit} is far outside the error range the set-up allows "
                f"(+-{limit:g} {unit}): a wrong set-up value absorbed into it?"
            )
    return out


def _edge_stand_offs(edge_problem: EdgeStage, x: np.ndarray, sensor: LaserSensor,
                     estimates: Mapping[str, float]) -> list[str]:
    """Rows whose stand-off to the cylinder's top, under the identified model, leaves the range."""
    origins, hits = edge_problem.spots(x)
    stand_off = np.linalg.norm(hits - origins, axis=1)
    low, high = sensor.range
    bad = np.flatnonzero((stand_off < low) | (stand_off > high))
    if bad.size == 0:
        return []
    j = int(bad[np.argmax(np.abs(stand_off[bad] - 0.5 * (low + high)))])
    cylinder = int(edge_problem.cylinder_index[j])
    held = ", ".join(f"{k} = {estimates[k]:+.4g}" for k in ("d_z_mm", "delta_x_deg", "delta_y_deg") if k in estimates)
    return [
        f"{edge_problem.source or 'edges'} row {j + 1} (and {bad.size - 1} more): under the "
        f"identified model ({held}) the sensor would sit {stand_off[j] * 1e3:.1f} mm above "
        f"cylinder {cylinder}'s top, outside its range [{low * 1e3:g}, {high * 1e3:g}] mm: the "
        f"readings are impossible there; check plane.height_mm and cylinders[{cylinder}].top_mm"
    ]


def calibrate(
    kinematics: ClosedChainKinematics,
    setup: CampaignSetup,
    plane: PlaneReadings | None = None,
    edges: EdgeReadings | None = None,
    *,
    combine: str = "paper",
    offsets_in_edges: bool = False,
    joint: bool = False,
    known: Mapping[str, float] | None = None,
    callback: Callback | None = None,
    tolerances: Mapping[str, float] | None = None,
) -> CalibrationResult:
    """Run stage 1 on the plane readings, then stage 2 on the edges, then optionally both.

    Each stage is tested against the noise the set-up states (``setup.sensor_noise`` for the
    distances, ``setup.edge_noise`` for the joints at an edge): a chi-square of the residuals
    (and, in stage 1, of the visits' spreads), reported in ``misfit``. Its std are then those
    of the stated noise; stage 2's include stage 1's uncertainty, propagated through the values
    it holds: ``C2 + G C1 G^T`` with ``G = -(J2^T J2)^-1 J2^T dr2/dp1``. Stage 2 also identifies
    the sensor's lateral mounting offset (:data:`EDGE_NUISANCE_KEYS`) when the sweeps turn
    theta4 and an F-test (p < :data:`MISFIT_SIGNIFICANCE`) says it explains the residuals.
    Estimates beyond ``tolerances`` and edge readings the identified model makes impossible (a
    stand-off outside the sensor's range) are reported in ``checks``.

    Args:
        kinematics: The robot with every calibration parameter (see
            :func:`calibration_kinematics`).
        setup: The campaign's fixed facts.
        plane: Stage-1 readings, or None to skip stage 1.
        edges: Stage-2 readings, or None to skip stage 2.
        combine: Combination of a knot's theta4 visits: "paper", "inverse-variance",
            "separate".
        offsets_in_edges: Identify the offsets again in stage 2 (the paper's cross-check).
        joint: Also identify all nine on both data sets together.
        known: Values (mm, deg) held for parameters not identified (default: all 0).
        callback: Called at every residual evaluation, for progress and live views.
        tolerances: Largest plausible size of each estimate, key units (default:
            :data:`DEFAULT_TOLERANCES`).

    Raises:
        SolverError: Rank deficiency or no convergence, with the stage, its file and the
            set-up keys it depends on named.
        InputFileError: Too few knots; a row the robot cannot take (file and row named).
        IdentificationError: An unknown combine mode.
    """
    if plane is None and edges is None:
        raise SolverError("nothing to identify: give plane readings, edge readings or both")
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    held = to_si(dict(known or {}))
    tolerances = DEFAULT_TOLERANCES if tolerances is None else dict(tolerances)
    estimates: dict[str, float] = {}
    std = {k: math.nan for k in DELTA_CALIBRATION_KEYS}
    warnings: list[str] = []
    checks: list[str] = []
    misfit: dict = {}
    extra: dict = {}
    plane_fit = edge_fit = joint_fit = None
    plane_problem = edge_problem = None
    plane_stats = None
    sensor_aliases = tuple(k for k in SENSOR_KEYS if k in kinematics.parameters)
    where = f"{setup.source or 'the set-up'}: plane.height_mm, robot.base_position_mm, sensor.offset_mm"
    if plane is not None:
        visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
        check_plane_visits(visits, len(PLANE_KEYS), plane.source)
        plane_problem = PlaneStage(
            kinematics, visits, setup.plane_height, PLANE_KEYS,
            {k: v for k, v in held.items() if k not in PLANE_KEYS}, sensor, combine, plane.source,
        )
        try:
            plane_fit = _solve("plane", plane_problem, callback, sensor_aliases, setup)
        except SolverError as err:
            raise SolverError(f"stage 1 (plane, {plane.source}; {where}): {err}") from err
        warnings += [f"stage 1: {w}" for w in plane_fit.warnings]
        noise = setup.sensor_noise
        spreads = [v.std for v in visits if v.count > 1]
        if spreads and max(spreads) < 1e-9:
            checks.append(
                f"stage 1: every visit's readings in {plane.source or 'the plane readings'} are "
                "identical (zero spread): they show no noise, so they are not raw readings or "
                "the sensor is stuck"
            )
        extra_tests = []
        if noise is not None and spreads:
            extra_tests.append(("spreads",) + plane_problem.spread_chi_square(noise))
        plane_stats = _stage_statistics(
            "stage 1", plane_fit, None if noise is None else plane_problem.noise_std(noise),
            f"sensor.noise_mm = {noise * 1e3:.4g}" if noise is not None else "", extra_tests,
        )
        misfit["plane"] = plane_stats.tests
        checks += plane_stats.checks
        estimates.update(plane_fit.estimates)
        std.update(plane_stats.std)
    if edges is not None:
        keys = EDGE_KEYS_WITH_OFFSETS if offsets_in_edges else EDGE_KEYS
        fixed = {**held, **to_si(estimates)}
        turns = len({round(float(t) % (2.0 * math.pi), 6) for t in edges.joints[:, 3]}) > 1
        nuisance = tuple(
            k for k in EDGE_NUISANCE_KEYS
            if turns and k in kinematics.parameters and k not in held and k not in keys
        )
        edge_problem, edge_fit = _edge_fit(
            kinematics, setup, edges, keys, fixed, sensor, callback, sensor_aliases, ()
        )
        extra_keys: tuple[str, ...] = ()
        if nuisance:
            try:
                wider = _edge_fit(kinematics, setup, edges, keys, fixed, sensor, callback,
                                  sensor_aliases, nuisance)
            except SolverError:
                wider = None
            if wider is not None and _improves(edge_fit, wider[1]):
                edge_problem, edge_fit = wider
                extra_keys = nuisance
        warnings += [f"stage 2: {w}" for w in edge_fit.warnings]
        noise = setup.edge_noise
        x2 = np.array([to_si(edge_fit.estimates)[k] for k in edge_problem.keys])
        carried = None
        if plane_stats is not None and np.all(np.isfinite(plane_stats.covariance)):
            held_by_2 = [i for i, k in enumerate(plane_fit.keys) if k not in edge_problem.keys]
            carried = (
                edge_problem.evaluate(x2, [plane_fit.keys[i] for i in held_by_2])[1],
                plane_stats.covariance[np.ix_(held_by_2, held_by_2)],
            )
        edge_stats = _stage_statistics(
            "stage 2", edge_fit,
            None if noise is None else np.full(edge_fit.n_observations, noise),
            f"sensor.edge_noise_deg = {math.degrees(noise):.4g}" if noise is not None else "",
            carried=carried,
        )
        misfit["edges"] = edge_stats.tests
        checks += edge_stats.checks
        edge_std = edge_stats.std
        if carried is not None:
            extra["stage2_std_alone"] = _std_from(edge_stats.alone, edge_problem.keys)
        if extra_keys:
            extra["stage2_nuisance"] = {
                k: {"estimate": edge_fit.estimates[k], "std": edge_std[k]} for k in extra_keys
            }
        for key in EDGE_KEYS:
            estimates[key] = edge_fit.estimates[key]
            std[key] = edge_std[key]
        if offsets_in_edges and plane_fit is None:
            for key in EDGE_KEYS_WITH_OFFSETS[3:]:
                estimates[key] = edge_fit.estimates[key]
                std[key] = edge_std[key]
        checks += [f"stage 2: {w}" for w in _edge_stand_offs(edge_problem, x2, sensor, estimates)]
        checks += [f"stage 2: {w}" for w in _plausibility(
            {k: edge_fit.estimates[k] for k in extra_keys}, tolerances)]
    if joint and plane_problem is not None and edge_problem is not None:
        joint_fit = _joint_fit(kinematics, plane_problem, edge_problem, plane_fit, edge_fit, held, callback)
        estimates.update({k: v for k, v in joint_fit.estimates.items() if k in DELTA_CALIBRATION_KEYS})
        std.update({k: v for k, v in joint_fit.std.items() if k in DELTA_CALIBRATION_KEYS})
        warnings += [f"joint: {w}" for w in joint_fit.warnings]
    parameters = {k: estimates.get(k, from_si(held).get(k, 0.0)) for k in DELTA_CALIBRATION_KEYS}
    checks += _plausibility({k: v for k, v in parameters.items() if k in estimates}, tolerances)
    # leave the model at the identified values, whatever the solver evaluated last
    kinematics.set_parameters({**held, **to_si(parameters)})
    if offsets_in_edges and edge_fit is not None and plane_fit is not None:
        extra["cross_check"] = {
            k: {"plane": plane_fit.estimates[k], "edges": edge_fit.estimates[k],
                "difference": edge_fit.estimates[k] - plane_fit.estimates[k]}
            for k in EDGE_KEYS_WITH_OFFSETS[3:]
        }
    return CalibrationResult(
        parameters, std, plane_fit, edge_fit, joint_fit, tuple(warnings + checks), tuple(checks),
        misfit, extra,
    )


def _joint_fit(kinematics, plane_problem, edge_problem, plane_fit, edge_fit, held, callback) -> FitResult:
    keys = tuple(dict.fromkeys((*PLANE_KEYS, *edge_problem.keys)))
    plane_sigma = max(plane_fit.residual_rms, 1e-15)
    edge_sigma = max(edge_fit.residual_rms, 1e-15)
    start = np.array([to_si(plane_fit.estimates).get(k, to_si(edge_fit.estimates).get(k, 0.0)) for k in keys])
    base = {k: v for k, v in held.items() if k not in keys}

    class _Joint:
        pass

    problem = _Joint()
    problem.keys = keys

    def evaluate(x, subset=None):
        subset = keys if subset is None else tuple(subset)
        values = dict(zip(keys, x))
        plane_problem.fixed = {**base, **{k: v for k, v in values.items() if k not in plane_problem.keys}}
        edge_problem.fixed = {**base, **{k: v for k, v in values.items() if k not in edge_problem.keys}}
        rp, jp = plane_problem.evaluate(np.array([values[k] for k in plane_problem.keys]), subset)
        re, je = edge_problem.evaluate(np.array([values[k] for k in edge_problem.keys]), subset)
        return np.concatenate([rp / plane_sigma, re / edge_sigma]), np.vstack([jp / plane_sigma, je / edge_sigma])

    problem.evaluate = evaluate
    try:
        return fit(_watched("joint", problem, callback), keys, start)
    except SolverError as err:
        raise SolverError(f"joint solve: {err}") from err


@dataclass(frozen=True)
class PositioningError:
    """Plate positioning error over a set of targets, in [m].

    Attributes:
        before_max: Largest error with the nominal commands.
        before_rms: RMS error with the nominal commands.
        after_max: Largest error with the compensated commands.
        after_rms: RMS error with the compensated commands.
        targets: Number of targets.
    """

    before_max: float
    before_rms: float
    after_max: float
    after_rms: float
    targets: int

    def to_dict(self) -> dict:
        """Figures in mm."""
        return {
            "targets": self.targets,
            "before_max_mm": self.before_max * 1e3,
            "before_rms_mm": self.before_rms * 1e3,
            "after_max_mm": self.after_max * 1e3,
            "after_rms_mm": self.after_rms * 1e3,
        }


def compensated_commands(
    identified: ClosedChainKinematics,
    target_in_world: np.ndarray,
    theta4: float,
    initial: np.ndarray,
    frame: str = "plate",
    motors: Sequence[str] = ("motor_1", "motor_2", "motor_3"),
) -> np.ndarray:
    """Joint commands that put ``frame`` at a world point under the identified parameters.

    The identified offsets are part of the model, so the result is directly the recorded
    (controller) angles: true angle = command + offset.
    """
    start = np.asarray(initial, dtype=float).copy()
    names = identified.actuated_joints
    if "axis4" in names:
        start[names.index("axis4")] = theta4
    return solve_inverse_kinematics(identified, frame, target_in_world, start, joints=motors)


def positioning_error(
    true: ClosedChainKinematics,
    identified: ClosedChainKinematics,
    planner: CommandPlanner,
    targets: np.ndarray,
    frame: str = "plate",
) -> PositioningError:
    """Positioning error of the true robot before and after compensation, over ``targets``."""
    before, after = [], []
    for target in np.asarray(targets, dtype=float):
        nominal = planner.commands(target, 0.0)
        before.append(np.linalg.norm(true.frame_placement(frame, nominal).translation - target))
        corrected = compensated_commands(identified, target, 0.0, nominal, frame)
        after.append(np.linalg.norm(true.frame_placement(frame, corrected).translation - target))
    before, after = np.array(before), np.array(after)
    return PositioningError(
        float(before.max()), float(np.sqrt(np.mean(before**2))),
        float(after.max()), float(np.sqrt(np.mean(after**2))), len(targets),
    )


def campaign_robot(setup: CampaignSetup) -> RobotModel:
    """The robot of a set-up, its laser frame at the set-up's nominal sensor offset.

    The built-in ``delta4`` is generated with that offset; a URDF file keeps its own laser
    frame, moved to the offset when it differs.
    """
    from delta_pin.robots import BUILTIN_ROBOTS, load_robot
    from delta_pin.robots.delta4 import DeltaGeometry

    if setup.robot in BUILTIN_ROBOTS:
        return load_robot(setup.robot, geometry=DeltaGeometry(sensor_offset=tuple(setup.sensor_offset)))
    robot = load_robot(setup.robot)
    laser = robot.frame_id("laser")
    frame = robot.model.frames[laser]
    frame.placement = pin.SE3(frame.placement.rotation, np.asarray(setup.sensor_offset, dtype=float))
    robot.model.frames[laser] = frame
    return robot


def campaign_planner(setup: CampaignSetup, robot: RobotModel, known: Mapping[str, float] | None = None):
    """The controller of a campaign: the Delta's closed form, compensating ``known`` (mm, deg).

    ``known`` may hold stage-1 values (tilt, height, offsets): stage 2's sweep is then
    commanded so the spot passes over the cylinders.
    """
    from delta_pin.robots import BUILTIN_ROBOTS
    from delta_pin.robots.delta4 import DeltaGeometry
    from identification.delta4.protocols import DeltaCommandPlanner

    if setup.robot not in BUILTIN_ROBOTS:
        raise SetupError(
            setup.source or "setup",
            f"robot.model {setup.robot!r}: planning commands needs the built-in delta4",
            key="robot.model",
        )
    values = dict(known or {})
    rotation = pin.rpy.rpyToMatrix(
        math.radians(values.get("delta_x_deg", 0.0)), math.radians(values.get("delta_y_deg", 0.0)),
        math.radians(values.get("delta_z_deg", 0.0)),
    )
    position = np.asarray(setup.base_position, dtype=float) + 1e-3 * np.array(
        [values.get("d_x_mm", 0.0), values.get("d_y_mm", 0.0), values.get("d_z_mm", 0.0)]
    )
    offsets = tuple(math.radians(values.get(f"theta{i}_off_deg", 0.0)) for i in (1, 2, 3))
    return DeltaCommandPlanner(
        DeltaGeometry(sensor_offset=tuple(setup.sensor_offset)), tuple(position),
        tuple(map(tuple, rotation)), offsets,
    )
