"""A project's figures one by one: the noise of each entry, the outlier test, priors, the rms.

The references are written here: the noise components each kind must have, a single noise's
estimate as the residuals' rms over ``m - n`` (its variance component, when one noise weighs
every row), scipy's chi-square distribution for the stated-noise test and the outlier quantile,
central differences of the weighted residuals for the Jacobian (priors, a probe's trigger height
and a joint compliance included), and the rms and maximum of residuals chosen here.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from delta_pin import ClosedChainKinematics, robot_parameters, to_si, unit_scale
from identification.fit.least_squares import robust_rows
from identification.measurements import ContactMeasurement, EdgeMeasurement, PointMeasurement, PoseMeasurement
from identification.measurements.distance import DistanceMeasurement
from identification.measurements.edge import RimTarget
from identification.project.measurement_files import MeasurementData
from identification.project.noise import NoiseComponent, NoiseEstimate, noise_components
from identification.project.problem import (
    OUTLIER_PROBABILITY,
    CalibrationProblem,
    CalibrationSolution,
    Validation,
    unit_rms,
)

KEYS = ("d_z_mm", "delta_x_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
TRUTH = {"d_z_mm": 0.4, "delta_x_deg": 0.1, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3}
POSES = 16


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


@pytest.fixture(scope="module")
def poses():
    return np.random.default_rng(5).uniform(-math.pi, math.pi, (POSES, 6))


def _kinematics(robot, keys=KEYS):
    return ClosedChainKinematics(robot, robot_parameters(robot, keys))


def _data(measurement, q, observed, name=None):
    return MeasurementData(measurement, q, observed, f"{name or measurement.name}.csv", tuple(range(2, 2 + len(q))))


def _readings(kinematics, measurement, q, truth=TRUTH):
    """Noise-free readings (SI) of a measurement at every pose under ``truth``."""
    kinematics.set_parameters(to_si(truth))
    out = []
    for row in q:
        kinematics.solve(row)
        out.append(measurement.reading(kinematics, np.zeros(3)))
    kinematics.set_parameters({k: 0.0 for k in kinematics.parameters.keys})
    return np.array(out)


def _marker(noise_mm=None, name="tracker"):
    return PointMeasurement(name, "tool0", (0.05, 0.0, 0.1), noise_mm=noise_mm)


def _noisy_marker(ur5, q, sigma_mm, stated=None, seed=1):
    kinematics = _kinematics(ur5)
    marker = _marker(stated)
    clean = _readings(kinematics, marker, q)
    observed = clean + np.random.default_rng(seed).normal(0.0, sigma_mm * 1e-3, clean.shape)
    return kinematics, [_data(marker, q, observed)]


# ---- the noise components of each kind --------------------------------------------------------------


def _entry(measurement):
    return SimpleNamespace(measurement=measurement)


def test_each_kind_has_one_noise_per_unit_of_its_residual():
    pose = PoseMeasurement("camera", "tool0", noise_mm=0.1)
    point = PointMeasurement("tracker", "tool0", noise_mm=0.02)
    distance = DistanceMeasurement("laser", "tool0", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    components = noise_components([_entry(pose), _entry(point), _entry(distance)], ("deg",) * 6)
    assert components == (
        NoiseComponent(0, "camera", "mm", (0, 1, 2), 0.1),
        NoiseComponent(0, "camera", "deg", (3, 4, 5), None),
        NoiseComponent(1, "tracker", "mm", (0, 1, 2), 0.02),
        NoiseComponent(2, "laser", "mm", (0,), None),
    )
    assert [c.key for c in components] == [("camera", "mm"), ("camera", "deg"), ("tracker", "mm"), ("laser", "mm")]
    assert [c.per for c in components] == ["per coordinate", "per angle", "per coordinate", "per reading"]
    assert not any(c.on_joints for c in components)


@pytest.mark.parametrize("units, noise, unit, stated", [
    (("deg", "deg", "mm"), {"noise_deg": 0.01, "noise_mm": 0.2}, "deg", 0.01),
    (("deg", "deg", "mm"), {"noise_mm": 0.2}, "mm", 0.2),
    (("mm", "deg"), {"noise_deg": 0.03}, "deg", 0.03),
    (("mm", "mm", "mm"), {}, "mm", None),
    (("deg", "mm"), {}, "deg", None),
    ((), {"noise_mm": 0.2}, "deg", None),
])
def test_an_edge_has_one_noise_on_its_joint_readings(units, noise, unit, stated):
    """The joint noise of the first unit (deg before mm) the robot's joints use and the table
    states; with none stated, the first the joints use."""
    edge = EdgeMeasurement("rims", "laser", [RimTarget((0.0, 0.0, 0.0), 0.01)], **noise)
    entries = [_entry(PointMeasurement("p", "tool0")), _entry(edge), _entry(PointMeasurement("q", "tool0"))]
    first, component, last = noise_components(entries, units)
    assert component == NoiseComponent(1, "rims", unit, (0,), stated, on_joints=True)
    assert component.per == "per joint reading"
    assert (first.entry, last.entry, last.name) == (0, 2, "q")


def test_a_noise_estimate_says_where_the_noise_in_use_came_from():
    stated = NoiseComponent(0, "tracker", "mm", (0, 1, 2), 0.05)
    unstated = NoiseComponent(1, "camera", "deg", (3, 4, 5), None)
    kept = NoiseEstimate(stated, 0.051, 0.05, 40.5, 45)
    replaced = NoiseEstimate(stated, 0.2, 0.2, 40.5, 45, rejected=True, p_above=1e-9, p_below=1.0)
    estimated = NoiseEstimate(unstated, 0.3, 0.3, 12.0, 15)
    assert [e.source for e in (kept, replaced, estimated)] == ["stated", "estimate (stated rejected)", "estimated"]
    assert replaced.message() == "tracker: the residuals say 0.200 mm per coordinate, stated 0.0500 mm"
    assert kept.to_json() == {"stated_mm": 0.05, "estimated_mm": 0.051, "used_mm": 0.05, "dof_mm": 40.5}
    assert estimated.to_json() == {"stated_deg": None, "estimated_deg": 0.3, "used_deg": 0.3, "dof_deg": 12.0}
    assert math.isnan(kept.p_above) and math.isnan(kept.p_below)


# ---- the noise a fit uses -------------------------------------------------------------------------------


def test_one_unstated_noise_is_the_residual_rms_over_its_degrees_of_freedom(ur5, poses):
    """One noise weighs every row: its variance component is |r|^2 / (m - n) in raw units, and
    weighing by it does not move the fit, so the estimate settles at once."""
    kinematics, data = _noisy_marker(ur5, poses, 0.05)
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    (noise,) = solution.noise
    raw = solution.after[0] / 1e-3
    m, n = raw.size, len(KEYS)
    rms = math.sqrt(float(np.sum(raw**2)) / (m - n))
    assert noise.estimated == pytest.approx(rms, rel=1e-9) and noise.used == pytest.approx(rms, rel=1e-9)
    assert noise.dof == pytest.approx(m - n, rel=1e-9) and noise.rows == m
    assert noise.source == "estimated" and not noise.rejected and math.isnan(noise.p_above)
    assert solution.problem.noise_scale == {("tracker", "mm"): pytest.approx(rms, rel=1e-9)}
    assert not any("settle" in w for w in solution.warnings)
    # the std are those of a fit weighed by that rms: (J^T J)^-1 of the rows over it
    weighted = CalibrationProblem(kinematics, [_data(_marker(rms), d.actuated, d.observed) for d in data],
                                  KEYS, {}, {}, {}).solve()
    assert solution.std == pytest.approx(weighted.std, rel=1e-6)


@pytest.mark.parametrize("stated, rejected", [(0.05, False), (0.025, True), (0.1, True)])
def test_a_stated_noise_is_tested_by_the_chi_square_of_its_residuals(ur5, poses, stated, rejected):
    kinematics, data = _noisy_marker(ur5, poses, 0.05, stated=stated)
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    (noise,) = solution.noise
    raw = solution.after[0] / 1e-3
    m, n = raw.size, len(KEYS)
    statistic = float(np.sum((raw / stated) ** 2))
    assert noise.p_above == pytest.approx(chi2.sf(statistic, m - n), rel=1e-6)
    assert noise.p_below == pytest.approx(chi2.cdf(statistic, m - n), rel=1e-6)
    assert noise.rejected is rejected == (min(noise.p_above, noise.p_below) < 0.005)
    rms = math.sqrt(float(np.sum(raw**2)) / (m - n))
    assert noise.estimated == pytest.approx(rms, rel=1e-6)
    assert noise.used == (pytest.approx(rms, rel=1e-9) if rejected else stated)
    notes = [w for w in solution.warnings if "the residuals say" in w]
    if not rejected:
        assert notes == [] and noise.source == "stated" and solution.fit.noise_known and not solution.misfit
        return
    assert noise.source == "estimate (stated rejected)" and solution.misfit and not solution.fit.noise_known
    said = f"tracker: the residuals say {noise.estimated:#.3g} mm per coordinate, stated {stated:#.3g} mm"
    if stated < 0.05:
        assert notes == [f"misfit: {said}: the residuals are larger than the stated noise (chi-square at 1 %), so every "
                         "std, bound and outlier test uses the estimate; likelier causes, in order: a model too poor for "
                         "the data (see the held-out figures), a wrong set-up value (frame, point, plane, target), data "
                         "that do not belong together, a local minimum (calibrate --restarts N fits from other "
                         "starts)"]
    else:
        assert notes == [f"{said}: the residuals are smaller than the stated noise (chi-square at 1 %), so every std, "
                         "bound and outlier test uses the estimate; the readings may be averaged, or the noise "
                         "overstated"]


def test_two_instruments_each_get_their_own_noise(ur5, poses):
    """A stated noise that passes is kept; the unstated one is estimated from its own rows."""
    kinematics = _kinematics(ur5)
    fine, coarse = _marker(0.02, "fine"), PointMeasurement("coarse", "tool0", (-0.04, 0.03, 0.12))
    rng = np.random.default_rng(3)
    data = []
    for marker, sigma in ((fine, 0.02), (coarse, 0.5)):
        clean = _readings(kinematics, marker, poses)
        data.append(_data(marker, poses, clean + rng.normal(0.0, sigma * 1e-3, clean.shape)))
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    by_name = {e.component.name: e for e in solution.noise}
    assert by_name["fine"].used == 0.02 and by_name["fine"].source == "stated"
    assert by_name["coarse"].used == pytest.approx(0.5, rel=0.3) and by_name["coarse"].source == "estimated"
    assert sum(e.dof for e in solution.noise) == pytest.approx(6 * POSES - len(KEYS), rel=1e-9)
    json_noise = solution.noise_json()
    assert json_noise["coarse"]["used_mm"] == by_name["coarse"].used and json_noise["fine"]["dof"] == by_name["fine"].dof
    # each row weighed by its own noise in use
    problem = solution.problem
    rows = problem.component_rows()
    r, _ = problem.evaluate(np.array([solution.fit.estimates[k] * unit_scale(k) for k in KEYS]))
    for c, index, after in zip(problem.components, rows, solution.after):
        np.testing.assert_allclose(r[index], after.reshape(-1) / (problem.used_noise(c) * 1e-3), rtol=1e-9)


# ---- the outlier test ----------------------------------------------------------------------------------


def _solution_with(problem, after):
    fit = SimpleNamespace()
    return CalibrationSolution(problem, fit, (), tuple(after), tuple(after), (), 0.0)


@pytest.mark.parametrize("probability", [OUTLIER_PROBABILITY, 0.01])
def test_an_outlier_is_a_row_beyond_the_chi_square_quantile_of_its_dimension(ur5, poses, probability):
    """Rows chosen at 1.01 and 0.99 times the quantile, of a 3-coordinate file and a 6-component one."""
    kinematics = _kinematics(ur5)
    point, pose = _marker(0.1), PoseMeasurement("camera", "tool0", noise_mm=0.2, noise_deg=0.05)
    data = [_data(point, poses, np.zeros((POSES, 3))), _data(pose, poses, np.zeros((POSES, 6)))]
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {})
    sigma_point = np.array([0.1e-3] * 3)
    sigma_pose = np.array([0.2e-3] * 3 + [math.radians(0.05)] * 3)
    rng = np.random.default_rng(2)
    after = [0.01 * rng.normal(size=(POSES, 3)) * sigma_point, 0.01 * rng.normal(size=(POSES, 6)) * sigma_pose]
    chosen = {(0, 3): 1.01, (0, 7): 0.99, (1, 5): 1.01, (1, 9): 0.99, (1, 12): 3.0}
    for (entry, row), factor in chosen.items():
        dimension = 3 if entry == 0 else 6
        direction = rng.normal(size=dimension)
        direction /= np.linalg.norm(direction)
        size = math.sqrt(factor * chi2.isf(probability, dimension))
        after[entry][row] = direction * size * (sigma_point if entry == 0 else sigma_pose)
    flagged = _solution_with(problem, after).outliers(probability)
    assert [(o["file"], o["line"]) for o in flagged] == [("camera.csv", 14), ("camera.csv", 7), ("tracker.csv", 5)]
    for o, (entry, row) in zip(flagged, ((1, 12), (1, 5), (0, 3))):
        dimension = 3 if entry == 0 else 6
        assert o["measurement"] == ("tracker" if entry == 0 else "camera")
        assert o["chi_square"] == pytest.approx(chosen[entry, row] * chi2.isf(probability, dimension), rel=1e-9)
        assert o["threshold"] == pytest.approx(chi2.isf(probability, dimension), rel=1e-9)
        assert o["p_value"] == pytest.approx(chi2.sf(o["chi_square"], dimension), rel=1e-6)
    assert _solution_with(problem, after).outliers() == _solution_with(problem, after).outliers(OUTLIER_PROBABILITY)


def test_the_outlier_test_uses_the_noise_in_use(ur5, poses):
    kinematics = _kinematics(ur5)
    data = [_data(_marker(0.1), poses, np.zeros((POSES, 3)))]
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}, noise_scale={("tracker", "mm"): 2.0})
    after = np.zeros((POSES, 3))
    after[4] = [math.sqrt(chi2.isf(OUTLIER_PROBABILITY, 3)) * 0.1e-3 * 1.5, 0.0, 0.0]  # 1.5 stated std: 0.75 in use
    assert _solution_with(problem, [after]).outliers() == []
    problem.set_noise_scale({("tracker", "mm"): 1.0})
    assert [o["line"] for o in _solution_with(problem, [after]).outliers()] == [6]


# ---- the weighted residuals: measurements, priors, a trigger height, a compliance ---------------------------------


def test_the_weighted_residuals_are_the_raw_over_sigma_then_the_priors(ur5, poses):
    kinematics = _kinematics(ur5)
    data = [_data(_marker(0.05), poses, _readings(kinematics, _marker(0.05), poses))]
    prior = {"delta_x_deg": (math.radians(0.3), math.radians(0.02)), "d_z_mm": (0.5e-3, 0.1e-3),
             "not_identified_mm": (1.0, 1.0)}
    problem = CalibrationProblem(kinematics, data, KEYS, {}, prior, {})
    assert set(problem.prior) == {"delta_x_deg", "d_z_mm"}
    x = np.array([0.2e-3, math.radians(0.1), math.radians(-0.2), math.radians(0.1)])
    r, j = problem.evaluate(x)
    raw = problem.raw_residuals(x)[0]
    assert r.size == 3 * POSES + 2
    np.testing.assert_allclose(r[:-2], raw.reshape(-1) / 0.05e-3, rtol=1e-12)
    # a prior [value, std] on an angle is one more residual (x - value) / std, in radians
    assert r[-2] == pytest.approx((math.radians(0.1) - math.radians(0.3)) / math.radians(0.02), rel=1e-12)
    assert r[-1] == pytest.approx((0.2e-3 - 0.5e-3) / 0.1e-3, rel=1e-12)
    np.testing.assert_allclose(j[-2], [0.0, 1.0 / math.radians(0.02), 0.0, 0.0])
    np.testing.assert_allclose(j[-1], [1.0 / 0.1e-3, 0.0, 0.0, 0.0])
    # by other keys (the alias analysis): the prior's row is zero outside its key
    _, by_others = problem.evaluate(x, ("elbow_joint_off_deg", "delta_x_deg"))
    np.testing.assert_allclose(by_others[-2], [0.0, 1.0 / math.radians(0.02)])
    np.testing.assert_allclose(by_others[-1], [0.0, 0.0])
    np.testing.assert_allclose(by_others[:-2], j[:-2][:, [3, 1]], rtol=1e-12)


def _central(problem, x, h=1e-7):
    columns = []
    for k in range(x.size):
        step = np.zeros(x.size)
        step[k] = h
        columns.append((problem.evaluate(x + step)[0] - problem.evaluate(x - step)[0]) / (2 * h))
    return np.column_stack(columns)


def test_the_jacobian_is_the_central_difference_of_the_weighted_residuals(ur5, poses):
    """A point, a probe with its trigger height, a joint's compliance under gravity, and priors."""
    keys = (*KEYS, "probe_bias_mm", "elbow_joint_k_deg_per_Nm")
    kinematics = _kinematics(ur5, KEYS)
    probe = ContactMeasurement("probe", "tool0", (0.0, 0.0, 0.05), (0.0, 0.0, 0.1), (0.0, 0.0, 1.0), noise_mm=0.02)
    data = [_data(_marker(0.05), poses, _readings(kinematics, _marker(0.05), poses) + 1e-4),
            _data(probe, poses, np.zeros((POSES, 0)))]
    prior = {"probe_bias_mm": (0.1e-3, 0.05e-3), "delta_x_deg": (0.0, math.radians(0.5))}
    problem = CalibrationProblem(kinematics, data, keys, {}, prior, {})
    assert problem.compliance_keys == {"elbow_joint_k_deg_per_Nm": 2}
    x = np.array([0.2e-3, math.radians(0.1), math.radians(-0.2), math.radians(0.1), 0.3e-3, math.radians(0.01)])
    _, jacobian = problem.evaluate(x)
    numeric = _central(problem, x)
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())
    # the trigger height moves each probe row by -1 (tip above the plane when it fires), over its noise
    np.testing.assert_allclose(jacobian[3 * POSES:3 * POSES + POSES, 4], -1.0 / 0.02e-3 * 1e-3 / 1e-3)
    assert np.abs(jacobian[:, 5]).max() > 0.0


# ---- which rows each noise weighs, and how --------------------------------------------------------------


def test_component_rows_and_noise_scales(ur5, poses):
    kinematics = _kinematics(ur5)
    pose = PoseMeasurement("camera", "tool0", noise_mm=0.2, noise_deg=0.05)
    data = [_data(_marker(0.1), poses[:5], np.zeros((5, 3))), _data(pose, poses[:4], np.zeros((4, 6)))]
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {})
    rows = problem.component_rows()
    np.testing.assert_array_equal(rows[0], np.arange(15))
    np.testing.assert_array_equal(rows[1], [15 + 6 * i + c for i in range(4) for c in (0, 1, 2)])
    np.testing.assert_array_equal(rows[2], [15 + 6 * i + c for i in range(4) for c in (3, 4, 5)])
    assert [problem.used_noise(c) for c in problem.components] == [0.1, 0.2, 0.05]
    problem.set_noise_scale({("camera", "deg"): 3.0, ("nobody", "mm"): 5.0})
    assert problem.noise_scale == {("tracker", "mm"): 1.0, ("camera", "mm"): 1.0, ("camera", "deg"): 3.0}
    assert [problem.used_noise(c) for c in problem.components] == [0.1, 0.2, pytest.approx(0.15)]
    np.testing.assert_allclose(problem._sigma[1][0], [0.2e-3] * 3 + [math.radians(0.15)] * 3, rtol=1e-12)
    np.testing.assert_allclose(problem._sigma[0], 0.1e-3)
    unstated = CalibrationProblem(kinematics, [_data(_marker(), poses[:5], np.zeros((5, 3)))], KEYS, {}, {}, {},
                                  noise_scale={("tracker", "mm"): 0.3})
    assert unstated.used_noise(unstated.components[0]) == 0.3
    np.testing.assert_allclose(unstated._sigma[0], 0.3e-3)


@pytest.mark.parametrize("loss", ["soft_l1", "huber"])
def test_a_robust_loss_weighs_rows_by_the_square_root_of_its_derivative(loss):
    residuals = np.array([0.5, -2.0, 4.0, 1.0, 1.25])
    jacobian = np.arange(10.0).reshape(5, 2)
    z = residuals**2
    rho = 1.0 / np.sqrt(1.0 + z) if loss == "soft_l1" else np.array([1.0, 0.5, 0.25, 1.0, 0.8])
    weighted_r, weighted_j = robust_rows(residuals, jacobian, loss)
    np.testing.assert_allclose(weighted_r, residuals * np.sqrt(rho), rtol=1e-12)
    np.testing.assert_allclose(weighted_j, jacobian * np.sqrt(rho)[:, None], rtol=1e-12)
    same_r, same_j = robust_rows(residuals, jacobian, "linear")
    assert same_r is residuals and same_j is jacobian


# ---- the rms of a file, and the held-out verdict ------------------------------------------------------------


def test_the_rms_and_maximum_of_a_file_per_unit():
    pose = PoseMeasurement("camera", "tool0")
    data = _data(pose, np.zeros((2, 6)), np.zeros((2, 6)))
    residuals = np.array([[1e-3, -2e-3, 2e-3, math.radians(0.1), 0.0, 0.0],
                          [0.0, 0.0, 0.0, 0.0, math.radians(-0.3), 0.0]])
    stats = unit_rms(data, residuals)
    assert stats == pytest.approx({"rms_mm": math.sqrt(9.0 / 6.0), "max_mm": 2.0,
                                   "rms_deg": math.sqrt(0.1 / 6.0), "max_deg": 0.3}, rel=1e-12)
    point = _data(PointMeasurement("tracker", "tool0"), np.zeros((1, 6)), np.zeros((1, 3)))
    assert unit_rms(point, np.array([[3e-3, 0.0, -4e-3]])) == pytest.approx(
        {"rms_mm": math.sqrt(25.0 / 3.0), "max_mm": 4.0}, rel=1e-12)


def test_the_held_out_verdict_says_better_or_worse_by_the_weighted_rms_ratio():
    better = Validation({"tracker": 5, "camera": 4}, {}, {}, nominal_cost=400.0, calibrated_cost=25.0, poses=5)
    assert better.improved
    assert better.verdict() == ("held-out check: the calibrated model predicts 9 held-out rows at 5 held-out poses "
                                "better than the nominal one (weighted rms ratio 0.25)")
    worse = Validation({"tracker": 3}, {}, {}, nominal_cost=10.0, calibrated_cost=40.0, poses=3)
    assert not worse.improved and worse.verdict().endswith("WORSE than the nominal one (weighted rms ratio 2)")
    exact = Validation({"tracker": 3}, {}, {}, nominal_cost=0.0, calibrated_cost=0.0, poses=3)
    assert exact.verdict().endswith("(weighted rms ratio nan)")


def test_a_small_nominal_cost_still_gives_a_ratio():
    small = Validation({"tracker": 3}, {}, {}, nominal_cost=0.5, calibrated_cost=0.125, poses=3)
    assert small.verdict().endswith("better than the nominal one (weighted rms ratio 0.5)")


# ---- the progress the solve reports, and the refits of the noise ------------------------------------------------


def test_every_evaluation_of_the_fits_is_reported_once_with_its_cost(ur5, poses):
    """Unstated noise: the first fit, then the refits weighed by the estimate, each started where the
    last ended; the callback sees every evaluation of the identified keys, numbered from 1, with
    the weighted cost at that point (the alias analysis's evaluations are not counted)."""
    kinematics, data = _noisy_marker(ur5, poses, 0.05)
    states = []
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {})
    solution = problem.solve(callback=states.append)
    assert [s.evaluation for s in states] == list(range(1, len(states) + 1))
    assert solution.fit.evaluations < len(states)  # more than one fit
    assert {s.keys for s in states} == {tuple(KEYS)}  # the keys of x, in its order
    np.testing.assert_array_equal(states[0].x, np.zeros(len(KEYS)))
    assert sum(not s.x.any() for s in states) == 1  # the refits start from the last estimate, not from zero
    # the first fit weighs by 1 mm, the last by the estimate
    for state, scale in ((states[1], None), (states[-1], solution.problem.noise_scale)):
        r, _ = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}, noise_scale=scale).evaluate(state.x)
        assert state.cost == pytest.approx(float(r @ r), rel=1e-9)


def test_noise_that_has_not_settled_is_said(ur5, poses, monkeypatch):
    from identification.project import problem as module

    monkeypatch.setattr(module, "_NOISE_ITERATIONS", 1)
    kinematics, data = _noisy_marker(ur5, poses, 0.05)
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    assert "the noise estimates did not settle to 1% in 1 refits" in solution.warnings
    settled = CalibrationProblem(kinematics, _noisy_marker(ur5, poses, 0.05, stated=0.05)[1], KEYS, {}, {}, {}).solve()
    assert not any("settle" in w for w in settled.warnings)


def test_data_the_nominal_model_fits_exactly_leave_the_noise_in_use_unscaled(ur5, poses):
    """Residuals exactly zero: the residuals say 0 mm, and the noise in use stays 1 mm (a zero factor
    would weigh every row by 1 / 0)."""
    kinematics = _kinematics(ur5)
    marker = _marker()
    model = CalibrationProblem(kinematics, [_data(marker, poses, np.zeros((POSES, 3)))], KEYS, {}, {}, {})
    data = [_data(marker, poses, model.raw_residuals(np.zeros(len(KEYS)))[0])]  # the model's own readings
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    (noise,) = solution.noise
    assert noise.estimated == 0.0 and noise.used == 1.0
    assert solution.fit.estimates == {k: 0.0 for k in KEYS}


def _probe_file(kinematics, q, noise_mm=0.02):
    probe = ContactMeasurement("probe", "tool0", (0.0, 0.0, 0.05), (0.0, 0.0, 0.1), (0.0, 0.0, 1.0), noise_mm=noise_mm)
    model = CalibrationProblem(kinematics, [_data(probe, q, np.zeros((len(q), 0)))], KEYS, {}, {}, {})
    gap = model.raw_residuals(np.zeros(len(KEYS)))[0]
    return _data(probe, q, np.zeros((len(q), 0))), gap


@pytest.mark.parametrize("rows", [1, 2])
def test_a_stated_noise_without_degrees_of_freedom_is_not_tested(ur5, poses, rows):
    """A probe's trigger height is its own key: with one probe row it takes that row's leverage (dof
    0: no test), with two it leaves them one degree of freedom less the others' leverage (in (0, 1):
    tested)."""
    kinematics, data = _noisy_marker(ur5, poses, 0.05, stated=0.05)
    probe, _ = _probe_file(kinematics, poses[:rows])
    keys = (*KEYS, "probe_bias_mm")
    solution = CalibrationProblem(kinematics, [*data, probe], keys, {}, {}, {}).solve()
    noise = {e.component.name: e for e in solution.noise}["probe"]
    if rows == 1:
        assert noise.dof == pytest.approx(0.0, abs=1e-9)
        assert math.isnan(noise.p_above) and math.isnan(noise.p_below)
    else:
        assert 0.0 < noise.dof < 1.0
        statistic = float(np.sum((solution.after[1] / 0.02e-3) ** 2))
        assert noise.p_above == pytest.approx(chi2.sf(statistic, noise.dof), rel=1e-6)
        assert noise.p_below == pytest.approx(chi2.cdf(statistic, noise.dof), rel=1e-6)


def test_every_rejected_noise_is_said_the_last_first_before_the_other_notes(ur5, poses):
    kinematics = _kinematics(ur5)
    rng = np.random.default_rng(9)
    data = []
    for name, stated, sigma in (("first", 0.01, 0.05), ("second", 0.01, 0.1)):
        marker = _marker(stated, name)
        clean = _readings(kinematics, marker, poses)
        data.append(_data(marker, poses, clean + rng.normal(0.0, sigma * 1e-3, clean.shape)))
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    said = [w for w in solution.warnings if "the residuals say" in w]
    assert [w.split(":")[1].strip() for w in said] == ["second", "first"]
    assert solution.warnings[:2] == tuple(said)


def test_the_residuals_at_a_point_are_computed_once(ur5, poses):
    """The solver asks for the residuals and the Jacobian apart, the report for the raw residuals:
    one computation per point; an evaluation by other keys (the alias analysis) is not kept for the
    identified keys' Jacobian."""
    kinematics, data = _noisy_marker(ur5, poses, 0.05, stated=0.05)
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {})
    measurement = data[0].measurement
    calls = []
    original = measurement.residuals

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    measurement.residuals = counted
    try:
        x = np.array([1e-4, 0.001, -0.002, 0.003])
        r, j = problem.evaluate(x)
        again_r, again_j = problem.evaluate(x)
        raw = problem.raw_residuals(x)
        assert len(calls) == 1
        np.testing.assert_array_equal(again_r, r)
        np.testing.assert_array_equal(raw[0].reshape(-1) / 0.05e-3, r)
        _, by_others = problem.evaluate(x, ("elbow_joint_off_deg",))
        assert by_others.shape == (r.size, 1)
        np.testing.assert_array_equal(problem.evaluate(x)[1], j)
        problem.evaluate(x + 1e-6)
        assert len(calls) == 3
    finally:
        del measurement.residuals
