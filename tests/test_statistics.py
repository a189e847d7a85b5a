"""Every statistic the identification reports, against a computation written out here.

Noise-free recovery cannot see a weight or a variance, so each statistic is checked directly:

- the paper's knot combination ``d_i = s1 s2 / (s1 + s2) (m1 / s1 + m2 / s2)`` (``w ~ 1/s``) and
  inverse variance (``w ~ 1/s^2``) for per-visit samples chosen here, with the sample mean and
  the sample standard deviation (``K - 1``) of each visit;
- ``fit``'s estimates, residual variance ``|r|^2 / (m - n)``, standard deviations, covariance,
  correlations, singular values and alias matrix against a *linear* least-squares problem solved
  in closed form (normal equations), in mixed units (mm and deg), and the alias shift's sign and
  unit checked by refitting data that carry one unit of the left-out parameter;
- the plane stage's alias matrix against the shift a noise-free campaign actually shows;
- the joint solve of both stages against a Gauss-Newton fit of the same data written here;
- the calibrated URDF, with every placement parameter of the Delta set (sensor mounting
  included), reloaded with pinocchio and compared frame by frame;
- the uniform noise's standard deviation ``a / sqrt(3)`` against the closed form and sampling.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import pinocchio as pin
import pytest

from conftest import simulate_campaign, small_setup
from delta_pin import ClosedChainKinematics, to_si, unit_scale
from delta_pin.calibrated_urdf import calibrated_urdf
from delta_pin.robots import load_robot
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.files import PlaneReadings
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibrate, calibration_kinematics
from identification.errors import SolverError
from identification.fit.least_squares import STRONG_CORRELATION, fit

TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
JOINT_KEYS = (*PLANE_KEYS, *EDGE_KEYS)


def _si(keys, values_mm_deg) -> np.ndarray:
    return np.array([values_mm_deg.get(k, 0.0) * unit_scale(k) for k in keys])


# ---- stage 1: the sample statistics of a visit and the combination of a knot's visits --------

# standardised offsets of the K = 4 samples of a visit; their sample std (K - 1) is stdev(Z)
Z = (-1.3, -0.2, 0.4, 1.1)


@pytest.fixture(scope="module")
def knot_campaign(delta_robot):
    """Noise-free 3 x 3 knots at theta4 = 0 and pi, one row per visit, under TRUTH."""
    setup = small_setup(knots=(3, 3), samples=1)
    _, plane, _ = simulate_campaign(setup, delta_robot, TRUTH, edges=False)
    assert len(plane.knot) == 18 and len(set(plane.knot.tolist())) == 9
    return setup, plane


def _visit_samples(plane):
    """Four samples per visit: the true distance, a bias and a spread of its own, in [m].

    Returns the raw readings and, per visit (in row order), the true distance, the sample mean
    and the sample standard deviation computed here with the statistics module.
    """
    rows_knot, rows_joints, rows_distance, per_visit = [], [], [], []
    for v, (knot, joints, true) in enumerate(zip(plane.knot, plane.joints, plane.distance)):
        bias = 1e-4 * math.sin(1.7 * v + 0.3)        # up to 0.1 mm
        spread = 1e-5 * (2.0 + 15.0 * ((v * 7) % 11) / 10.0)  # 0.02 to 0.17 mm
        samples = [true + bias + spread * z for z in Z]
        rows_knot += [knot] * len(Z)
        rows_joints += [joints] * len(Z)
        rows_distance += samples
        per_visit.append((int(knot), float(true), statistics.fmean(samples), statistics.stdev(samples)))
    readings = PlaneReadings(np.array(rows_knot), np.array(rows_joints), np.array(rows_distance), "test")
    return readings, per_visit


def _stage(setup, readings, combine, robot):
    kinematics = calibration_kinematics(robot, setup)
    visits = group_plane_readings(readings.knot, readings.joints, readings.distance)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    return PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor, combine)


def test_visit_mean_and_sample_std(knot_campaign, delta_robot):
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    visits = group_plane_readings(readings.knot, readings.joints, readings.distance)
    assert len(visits) == len(per_visit)
    for visit, (knot, _, mean, std) in zip(visits, per_visit):
        assert visit.knot == knot and visit.count == len(Z)
        assert visit.mean == pytest.approx(mean, rel=1e-14)
        # the sample standard deviation with K - 1, not the population one
        assert visit.std == pytest.approx(std, rel=1e-9)
        assert visit.std != pytest.approx(std * math.sqrt((len(Z) - 1) / len(Z)), rel=1e-3)


def test_visit_of_one_or_two_readings():
    joints = np.array([[0.1, 0.2, 0.3, 0.0]] * 3 + [[0.1, 0.2, 0.3, math.pi]])
    visits = group_plane_readings(np.array([4, 4, 4, 4]), joints, np.array([0.031, 0.0312, 0.0305, 0.04]))
    assert [(v.knot, v.count) for v in visits] == [(4, 3), (4, 1)]
    assert visits[0].std == pytest.approx(statistics.stdev([0.031, 0.0312, 0.0305]), rel=1e-12)
    assert visits[1].std == 0.0 and visits[1].mean == 0.04
    two = group_plane_readings(np.array([1, 1]), joints[:2], np.array([0.031, 0.0312]))
    assert two[0].std == pytest.approx(2e-4 / math.sqrt(2.0), rel=1e-9)


def _by_knot(per_visit):
    knots: dict[int, list] = {}
    for knot, true, mean, std in per_visit:
        knots.setdefault(knot, []).append((true, mean, std))
    return knots


def test_paper_combination_is_the_papers_formula(knot_campaign, delta_robot):
    """d_i = s1 s2 / (s1 + s2) (m1 / s1 + m2 / s2), and the residual the same blend of the
    true distances minus d_i (the model is exact at the truth)."""
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    stage = _stage(setup, readings, "paper", delta_robot)
    expected_observed, expected_residual = [], []
    for (t1, m1, s1), (t2, m2, s2) in _by_knot(per_visit).values():
        d = s1 * s2 / (s1 + s2) * (m1 / s1 + m2 / s2)
        expected_observed.append(d)
        expected_residual.append(s1 * s2 / (s1 + s2) * (t1 / s1 + t2 / s2) - d)
    np.testing.assert_allclose(stage.observed, expected_observed, rtol=0, atol=1e-12)
    residual, _ = stage.evaluate(_si(PLANE_KEYS, TRUTH))
    np.testing.assert_allclose(residual, expected_residual, rtol=0, atol=1e-11)
    # the weights matter here: the plain mean is off by far more than the tolerance
    plain = [(m1 + m2) / 2 for (_, m1, _), (_, m2, _) in _by_knot(per_visit).values()]
    assert np.max(np.abs(np.array(plain) - expected_observed)) > 1e-6


def test_knot_noise_and_spread_chi_square(knot_campaign, delta_robot):
    """A knot's residual std for a stated reading noise a: sqrt(sum_k w_k^2 a^2 / K) with the
    paper's weights; the spreads' statistic sum (K - 1) s^2 / a^2 with sum (K - 1) dof."""
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    stage = _stage(setup, readings, "paper", delta_robot)
    noise = 7e-5
    expected = []
    for (_, _, s1), (_, _, s2) in _by_knot(per_visit).values():
        w1, w2 = s2 / (s1 + s2), s1 / (s1 + s2)  # s1 s2 / (s1 + s2) times 1 / s1 and 1 / s2
        expected.append(noise * math.sqrt((w1**2 + w2**2) / len(Z)))
    np.testing.assert_allclose(stage.noise_std(noise), expected, rtol=1e-12)
    statistic, dof = stage.spread_chi_square(noise)
    assert dof == len(per_visit) * (len(Z) - 1)
    assert statistic == pytest.approx(sum((len(Z) - 1) * std**2 for *_, std in per_visit) / noise**2, rel=1e-9)


def test_inverse_variance_combination(knot_campaign, delta_robot):
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    stage = _stage(setup, readings, "inverse-variance", delta_robot)
    expected = [
        (m1 / s1**2 + m2 / s2**2) / (1 / s1**2 + 1 / s2**2)
        for (_, m1, s1), (_, m2, s2) in _by_knot(per_visit).values()
    ]
    np.testing.assert_allclose(stage.observed, expected, rtol=0, atol=1e-12)
    paper = _stage(setup, readings, "paper", delta_robot)
    assert np.max(np.abs(paper.observed - stage.observed)) > 1e-6


def test_combined_jacobian_is_the_same_blend(knot_campaign, delta_robot):
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    stage = _stage(setup, readings, "paper", delta_robot)
    x = _si(PLANE_KEYS, TRUTH)
    _, per_visit_jacobian = stage.predictions(x)
    _, jacobian = stage.evaluate(x)
    rows = iter(range(len(per_visit)))
    for i, ((_, _, s1), (_, _, s2)) in enumerate(_by_knot(per_visit).values()):
        a, b = next(rows), next(rows)
        blend = (per_visit_jacobian[a] / s1 + per_visit_jacobian[b] / s2) * s1 * s2 / (s1 + s2)
        np.testing.assert_allclose(jacobian[i], blend, rtol=1e-12, atol=1e-15)


def test_separate_keeps_every_visit(knot_campaign, delta_robot):
    setup, plane = knot_campaign
    readings, per_visit = _visit_samples(plane)
    stage = _stage(setup, readings, "separate", delta_robot)
    np.testing.assert_allclose(stage.observed, [mean for _, _, mean, _ in per_visit], rtol=0, atol=1e-15)
    residual, _ = stage.evaluate(_si(PLANE_KEYS, TRUTH))
    np.testing.assert_allclose(residual, [t - m for _, t, m, _ in per_visit], rtol=0, atol=1e-11)


def test_single_samples_are_weighted_equally(knot_campaign, delta_robot):
    """One reading per visit has no spread: the paper's 1/s is undefined, the visits count alike."""
    setup, plane = knot_campaign
    shifted = PlaneReadings(plane.knot, plane.joints, plane.distance + 1e-4 * np.arange(len(plane.knot)), "test")
    stage = _stage(setup, shifted, "paper", delta_robot)
    means = shifted.distance.reshape(-1, 2) if np.all(plane.knot[::2] == plane.knot[1::2]) else None
    assert means is not None
    np.testing.assert_allclose(stage.observed, means.mean(axis=1), rtol=0, atol=1e-15)


# ---- fit: a linear least-squares problem solved in closed form ------------------------------

KEYS = ("a_mm", "b_deg", "c_mm")
SCALES = np.array([1e-3, math.pi / 180.0, 1e-3])
ALIAS_KEYS = ("u_deg", "v_mm")


def _linear_problem(m=9, seed=3, collinear=0.0):
    """``y = A x + e`` with A's columns per SI unit; few rows so that m and m - n differ a lot."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, 3)) * np.array([1.0, 0.05, 0.7])
    a[:, 2] += collinear * a[:, 0] / 1.0 * 0.7
    x_true = np.array([2e-3, math.radians(-1.5), -0.5e-3])
    y = a @ x_true + rng.normal(0.0, 2e-5, m)
    b = rng.normal(size=(m, 2)) * np.array([0.3, 0.9])
    return a, y, b


def _closed_form(a, y):
    normal_inverse = np.linalg.inv(a.T @ a)
    x_hat = normal_inverse @ a.T @ y
    r = a @ x_hat - y
    m, n = a.shape
    s2 = float(r @ r) / (m - n)
    covariance = s2 * normal_inverse
    sd = np.sqrt(np.diag(covariance))
    return x_hat, r, s2, covariance, covariance / np.outer(sd, sd)


def _fit_linear(a, y, b=None, alias_keys=ALIAS_KEYS):
    return fit(lambda x: (a @ x - y, a), KEYS,
               alias_jacobian=None if b is None else (lambda x: b), alias_keys=alias_keys if b is not None else ())


def test_fit_statistics_equal_the_normal_equations():
    a, y, _ = _linear_problem()
    result = _fit_linear(a, y)
    x_hat, r, s2, covariance, correlation = _closed_form(a, y)
    m, n = a.shape
    assert result.n_observations == m
    np.testing.assert_allclose([result.estimates[k] for k in KEYS], x_hat / SCALES, rtol=1e-8)
    np.testing.assert_allclose(result.residuals, r, rtol=1e-6, atol=1e-14)
    assert result.residual_rms == pytest.approx(math.sqrt(r @ r / m), rel=1e-8)
    # s^2 = |r|^2 / (m - n): with 9 rows and 3 parameters, /m would be 33 % too small
    np.testing.assert_allclose(result.covariance, covariance, rtol=1e-6)
    np.testing.assert_allclose([result.std[k] for k in KEYS], np.sqrt(np.diag(covariance)) / SCALES, rtol=1e-6)
    assert result.std["b_deg"] == pytest.approx(math.degrees(math.sqrt(s2 * np.linalg.inv(a.T @ a)[1, 1])), rel=1e-6)
    np.testing.assert_allclose(result.correlation, correlation, rtol=1e-9, atol=1e-12)
    singular = np.linalg.svd(a * SCALES, compute_uv=False)
    np.testing.assert_allclose(result.singular_values, singular, rtol=1e-12)
    assert result.condition_number == pytest.approx(singular[0] / singular[-1], rel=1e-12)
    assert result.success and result.warnings == ()
    summary = result.to_dict()
    assert summary["std"] == result.std and summary["n_observations"] == m


def test_fit_std_matches_the_spread_of_repeated_fits():
    """fit()'s reported std is what its estimates scatter by, and its s^2 is unbiased.

    Monte Carlo on the linear problem (9 rows, 3 parameters): N = 2000 fits. The spread's ratio
    to sigma sqrt(G_kk) has a sampling error 1/sqrt(2N) = 1.6 %, so the 5 % tolerance is three
    of them and a 10 % error in a std fails; the mean of the reported variances has a relative
    sampling error sqrt(2 / (dof N)) = 1.3 % (dof = 6), held to 4 %: dividing by m instead of
    m - n (-33 %) or a std 10 % off (-19 % in variance) fails.
    """
    a, _, _ = _linear_problem(m=9)
    m, n = a.shape
    rng = np.random.default_rng(11)
    clean = a @ np.array([1e-3, 0.01, 0.0])
    sigma = 3e-5
    trials = 2000
    estimates, variances = [], []
    for _ in range(trials):
        result = _fit_linear(a, clean + rng.normal(0.0, sigma, m))
        estimates.append([result.estimates[k] for k in KEYS])
        variances.append([result.std[k] ** 2 for k in KEYS])
    expected_std = sigma * np.sqrt(np.diag(np.linalg.inv(a.T @ a))) / SCALES
    spread = np.std(estimates, axis=0, ddof=1)
    np.testing.assert_allclose(spread / expected_std, 1.0, atol=0.05)
    np.testing.assert_allclose(np.mean(variances, axis=0) / expected_std**2, 1.0, atol=0.04)


def test_fit_needs_more_residuals_than_parameters():
    a, y, _ = _linear_problem(m=3)
    with pytest.raises(SolverError, match="3 residuals cannot identify 3 parameters"):
        _fit_linear(a, y)
    a, y, _ = _linear_problem(m=4)
    assert _fit_linear(a, y).n_observations == 4


def _whitened(m=40, seed=5, noise=1.0, outliers=()):
    """A linear problem whose residuals are in noise units: unit noise times ``noise``."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, 3)) * np.array([300.0, 40.0, 500.0])
    x_true = np.array([2e-3, math.radians(-1.5), -0.5e-3])
    y = a @ x_true + noise * rng.normal(size=m)
    for row, size in outliers:
        y[row] += size
    return a, y


def test_known_noise_covariance_and_chi_square():
    """With the noise stated (residuals in noise units) the covariance is (J^T J)^-1, without
    s^2, and chi^2 = |r|^2 with m - n degrees of freedom, p from the upper regularised gamma."""
    from scipy.special import gammaincc

    a, y = _whitened()
    m, n = a.shape
    result = fit(lambda x: (a @ x - y, a), KEYS, noise_known=True)
    x_hat, r, _, _, _ = _closed_form(a, y)
    np.testing.assert_allclose(result.covariance, np.linalg.inv(a.T @ a), rtol=1e-9)
    np.testing.assert_allclose([result.std[k] for k in KEYS], np.sqrt(np.diag(np.linalg.inv(a.T @ a))) / SCALES,
                               rtol=1e-9)
    assert result.chi_square == pytest.approx(float(r @ r), rel=1e-8)
    assert result.chi_square_dof == m - n
    assert result.chi_square_p == pytest.approx(gammaincc((m - n) / 2, float(r @ r) / 2), rel=1e-8)
    assert 1e-3 < result.chi_square_p < 0.999
    assert not any("misfit" in w or "smaller than the stated noise" in w for w in result.warnings)
    # three times the stated noise: a misfit; a third of it: the std are pessimistic
    loud = fit(lambda x: (a @ x - _whitened(noise=3.0)[1], a), KEYS, noise_known=True)
    assert loud.chi_square_p < 1e-3 and any(w.startswith("misfit: ") for w in loud.warnings)
    quiet = fit(lambda x: (a @ x - _whitened(noise=1 / 3)[1], a), KEYS, noise_known=True)
    assert quiet.chi_square_p > 0.999
    assert any("smaller than the stated noise" in w for w in quiet.warnings)
    # the noise estimated from the residuals instead: s^2 (J^T J)^-1
    free = fit(lambda x: (a @ x - y, a), KEYS)
    np.testing.assert_allclose(free.covariance, float(r @ r) / (m - n) * np.linalg.inv(a.T @ a), rtol=1e-7)


@pytest.mark.parametrize("loss", ["soft_l1", "huber"])
def test_robust_fit_is_stationary_and_its_covariance_reweighted(loss):
    """A robust fit minimises sum rho(r_i^2): its gradient sum rho'(r^2) r J vanishes, with
    rho' = 1 / sqrt(1 + z) (soft L1) or min(1, 1 / sqrt(z)) (Huber), z = r^2; its covariance is
    s^2 (J^T W J)^-1 with W = rho' and s^2 = sum rho' r^2 / (m - n) (reweighted least squares)."""
    a, y = _whitened(outliers=((3, 25.0), (17, -40.0), (30, 12.0)))
    m, n = a.shape
    result = fit(lambda x: (a @ x - y, a), KEYS, loss=loss)
    x = np.array([result.estimates[k] for k in KEYS]) * SCALES
    r = a @ x - y
    z = r**2
    weight = 1.0 / np.sqrt(1.0 + z) if loss == "soft_l1" else np.minimum(1.0, 1.0 / np.sqrt(np.maximum(z, 1e-300)))
    gradient = (weight * r) @ a
    assert np.linalg.norm(gradient) < 1e-6 * np.linalg.norm(np.abs(r) @ np.abs(a))
    assert weight[[3, 17, 30]].max() < 0.15 and np.median(weight) > 0.6
    s2 = float(weight @ z) / (m - n)
    expected = s2 * np.linalg.inv(a.T @ (weight[:, None] * a))
    np.testing.assert_allclose(result.covariance, expected, rtol=1e-5)
    # the outliers moved the plain least-squares estimate far more than the robust one
    plain = _closed_form(a, y)[0]
    truth = np.array([2e-3, math.radians(-1.5), -0.5e-3])
    assert np.linalg.norm((x - truth) / SCALES) < 0.5 * np.linalg.norm((plain - truth) / SCALES)


def test_strong_correlation_is_reported_with_its_value():
    a, y, _ = _linear_problem(m=30, collinear=3.0)
    result = _fit_linear(a, y)
    _, _, _, _, correlation = _closed_form(a, y)
    assert abs(correlation[0, 2]) > STRONG_CORRELATION
    assert [w for w in result.warnings if "strongly correlated" in w] == [
        f"a_mm and c_mm are strongly correlated ({correlation[0, 2]:+.3f}): the data barely separates them"
    ]
    weak = _fit_linear(*_linear_problem(m=30)[:2])
    assert not any("correlated" in w for w in weak.warnings)


@pytest.mark.parametrize("cosine, warned", [(0.96, True), (0.94, False), (-0.96, True)])
def test_the_correlation_limit_on_both_sides(cosine, warned):
    """Two columns at an angle of cosine c: the estimates' correlation is -c (the inverse of a 2 x 2
    Gram matrix), named beyond 0.95 of either sign."""
    rng = np.random.default_rng(7)
    u, v = np.linalg.qr(rng.normal(size=(20, 2)))[0].T
    a = np.column_stack([u, cosine * u + math.sqrt(1.0 - cosine**2) * v])
    y = a @ np.array([1.0, 2.0]) + rng.normal(0.0, 0.01, 20)
    result = fit(lambda x: (a @ x - y, a), ("a", "b"))
    assert result.correlation[0, 1] == pytest.approx(-cosine, rel=1e-9)
    assert result.warnings == ((f"a and b are strongly correlated ({-cosine:+.3f}): the data barely separates them",)
                               if warned else ())


def test_every_strongly_correlated_pair_is_reported():
    a, y, _ = _linear_problem(m=30)
    a[:, 1] = a[:, 0] * 0.05 + 1e-3 * np.random.default_rng(2).normal(size=30)  # b follows a
    result = _fit_linear(a, y)
    correlation = _closed_form(a, y)[4]
    assert abs(correlation[0, 1]) > STRONG_CORRELATION > abs(correlation[1, 2])
    assert [w for w in result.warnings if "strongly correlated" in w] == [
        f"a_mm and b_deg are strongly correlated ({correlation[0, 1]:+.3f}): the data barely separates them"
    ]


def test_a_key_on_its_bound_is_reported():
    a, y, _ = _linear_problem(m=12)
    free = _fit_linear(a, y)
    upper_mm = free.estimates["a_mm"] - 0.5  # below the free estimate: the bound holds it
    lower = [-np.inf, -np.inf, -np.inf]
    upper = [upper_mm * 1e-3, np.inf, np.inf]
    held = fit(lambda x: (a @ x - y, a), KEYS, bounds=(lower, upper))
    assert held.estimates["a_mm"] == pytest.approx(upper_mm, abs=1e-6)  # trf stops within 1e-10 m
    assert held.on_bound == ("a_mm",)
    assert [w for w in held.warnings if "bound" in w] == [
        f"a_mm ends on its upper bound {upper_mm:.6g}: the data pull it further; its std is not meaningful"
    ]
    inside = fit(lambda x: (a @ x - y, a), KEYS, bounds=([-1.0] * 3, [1.0] * 3))
    assert inside.on_bound == () and inside.estimates == pytest.approx(free.estimates, rel=1e-6)


def test_alias_matrix_sign_and_units():
    """A left-out parameter u at one unit (1 deg, 1 mm) moves the estimates by aliases[u]: in the
    estimates' units, and in the direction a refit of data carrying that unit actually moves."""
    a, y, b = _linear_problem(m=12)
    result = _fit_linear(a, y, b)
    leak_si = np.linalg.inv(a.T @ a) @ a.T @ b
    for col, alias_key in enumerate(ALIAS_KEYS):
        expected = {k: leak_si[row, col] * unit_scale(alias_key) / unit_scale(k) for row, k in enumerate(KEYS)}
        assert result.aliases[alias_key] == pytest.approx(expected, rel=1e-8)
        # the data as a robot with u = 1 unit would give them (r = model - observation, dr/du = b)
        carrying = _fit_linear(a, y + b[:, col] * unit_scale(alias_key))
        moved = {k: carrying.estimates[k] - result.estimates[k] for k in KEYS}
        assert result.aliases[alias_key] == pytest.approx(moved, rel=1e-6)
    # mixed units: one degree of u moves a_mm by 17.45 times what one radian-per-metre ratio says
    assert abs(result.aliases["u_deg"]["a_mm"]) == pytest.approx(abs(leak_si[0, 0]) * math.pi / 180 / 1e-3)


def test_inseparable_and_ineffective_left_out_parameters_are_named():
    a, y, _ = _linear_problem(m=12)
    combination = np.array([0.5, -2.0, 1.5])  # SI per SI
    b = np.column_stack([a @ combination, np.zeros(a.shape[0])])
    result = _fit_linear(a, y, b)
    shift = {k: combination[i] * unit_scale("u_deg") / unit_scale(k) for i, k in enumerate(KEYS)}
    moved = ", ".join(f"{k} by {v:+.4g}" for k, v in shift.items())
    assert f"u_deg cannot be separated from the identified parameters: 1 unit of it moves {moved}" in result.warnings
    assert any(w.startswith("v_mm has no first-order effect") for w in result.warnings)


def test_plane_stage_aliases_are_the_shifts_a_campaign_shows(delta_robot):
    """The alias of each sensor mounting key equals the error it actually causes in a
    noise-free campaign (central difference of two campaigns, +-h), with one theta4."""
    setup = small_setup(knots=(4, 4), theta4=(0.0,))
    tilted = {k: TRUTH[k] for k in PLANE_KEYS}
    _, plane, _ = simulate_campaign(setup, delta_robot, tilted, edges=False)
    reference = calibrate(calibration_kinematics(delta_robot, setup), setup, plane).plane
    steps = {"sensor_d_x_mm": 0.5, "sensor_delta_y_deg": 0.2, "sensor_d_z_mm": 0.5}
    for key, h in steps.items():
        shifted = []
        for sign in (1.0, -1.0):
            _, plane_h, _ = simulate_campaign(setup, delta_robot, {**tilted, key: sign * h}, edges=False)
            shifted.append(calibrate(calibration_kinematics(delta_robot, setup), setup, plane_h).parameters)
        observed = {k: (shifted[0][k] - shifted[1][k]) / (2 * h) for k in PLANE_KEYS}
        alias = reference.aliases[key]
        assert max(abs(v) for v in observed.values()) > 0.01, key
        for k in PLANE_KEYS:
            assert alias.get(k, 0.0) == pytest.approx(observed[k], rel=0.02, abs=1e-4), (key, k)
    # the sensor height goes into d_z by cos(dx) cos(dy), per mm
    dx, dy = math.radians(TRUTH["delta_x_deg"]), math.radians(TRUTH["delta_y_deg"])
    assert reference.aliases["sensor_d_z_mm"]["d_z_mm"] == pytest.approx(math.cos(dx) * math.cos(dy), rel=1e-6)


# ---- the joint solve against a Gauss-Newton fit written here --------------------------------

def test_joint_fit_equals_a_fit_written_here(delta_robot):
    setup = small_setup(knots=(4, 4), samples=4, wide=False)
    _, plane, edges = simulate_campaign(setup, delta_robot, TRUTH, seed=3, noise_mm=0.1, edge_noise_deg=0.05)
    result = calibrate(calibration_kinematics(delta_robot, setup), setup, plane, edges, joint=True)
    kinematics = calibration_kinematics(delta_robot, setup)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    plane9 = PlaneStage(kinematics, visits, setup.plane_height, JOINT_KEYS, {}, sensor, "paper")
    stage1 = {k: result.plane.estimates[k] for k in PLANE_KEYS}
    # the rim residuals' scale |dr/dtheta| at the values stage 2 starts from (stage 1's)
    scale = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, to_si(stage1), sensor).scale
    edge9 = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, JOINT_KEYS, {}, sensor)
    edge9.scale = scale
    # each block divided by its own stage's residual RMS at that stage's solution
    sigma_plane = math.sqrt(np.mean(result.plane.residuals**2))
    sigma_edges = math.sqrt(np.mean(result.edges.residuals**2))

    def stacked(x):
        rp, jp = plane9.evaluate(x)
        re, je = edge9.evaluate(x)
        return np.concatenate([rp / sigma_plane, re / sigma_edges]), np.vstack([jp / sigma_plane, je / sigma_edges])

    x = _si(JOINT_KEYS, {**stage1, **{k: result.edges.estimates[k] for k in EDGE_KEYS}})
    for _ in range(20):
        r, j = stacked(x)
        step = np.linalg.lstsq(j, -r, rcond=None)[0]
        x = x + step
        if np.all(np.abs(step) < 1e-13):
            break
    r, j = stacked(x)
    m, n = j.shape
    covariance = float(r @ r) / (m - n) * np.linalg.inv(j.T @ j)
    scales = np.array([unit_scale(k) for k in JOINT_KEYS])
    for k, value, std in zip(JOINT_KEYS, x / scales, np.sqrt(np.diag(covariance)) / scales):
        assert result.joint.estimates[k] == pytest.approx(value, abs=1e-6), k
        assert result.parameters[k] == pytest.approx(value, abs=1e-6), k
        assert result.joint.std[k] == pytest.approx(std, rel=1e-3), k
        assert result.std[k] == pytest.approx(std, rel=1e-3), k
    # the noise moved the joint estimates away from the separate ones (the test can see a shift)
    assert max(abs(result.joint.estimates[k] - result.plane.estimates[k]) for k in PLANE_KEYS) > 1e-4


# ---- the calibrated URDF with every placement parameter set ---------------------------------

def test_calibrated_urdf_has_every_parameter_frame_by_frame(delta_robot, tmp_path):
    setup = small_setup()
    identified = calibration_kinematics(delta_robot, setup)
    rng = np.random.default_rng(8)
    values = {}
    for key in identified.parameters.keys:
        span = 2.0 if key.endswith("_deg") else 3.0
        values[key] = float(rng.uniform(0.3, 1.0) * span * rng.choice([-1.0, 1.0]))
    assert {"sensor_d_x_mm", "sensor_delta_z_deg", "arm2_length_mm", "plate3_radius_mm"} <= set(values)
    identified.set_parameters(to_si(values))
    path = tmp_path / "calibrated.urdf"
    path.write_text(calibrated_urdf(identified), encoding="utf-8")
    calibrated = ClosedChainKinematics(load_robot(path, free_flyer=False))
    nominal = calibration_kinematics(delta_robot, setup)
    # links, joints and operational frames; a fixed joint's own frame ("laser_mount") is not
    # moved by a frame parameter in memory (the link's frame is), only in the written URDF
    kinds = (pin.FrameType.BODY, pin.FrameType.JOINT, pin.FrameType.OP_FRAME)
    names = [frame.name for frame in identified.model.frames if frame.type in kinds]
    shared = [name for name in names if calibrated.model.existFrame(name)]
    assert {"laser", "plate", "rod_end_1", "plate_joint_2", "elbow_a_3", "motor_1"} <= set(shared)
    assert len(shared) >= len(names) - 1  # all but the free flyer's root joint
    for readings_deg in ((10.0, 20.0, 30.0, 0.0), (25.0, 5.0, 15.0, 120.0), (-5.0, 12.0, 28.0, 200.0)):
        q = np.radians(readings_deg)
        for name in shared:
            expected = identified.frame_placement(name, q)
            got = calibrated.frame_placement(name, q)
            np.testing.assert_allclose(got.translation, expected.translation, atol=1e-9, err_msg=name)
            np.testing.assert_allclose(got.rotation, expected.rotation, atol=1e-9, err_msg=name)
        # the parameters did move the sensor: the comparison is not nominal against nominal
        moved = calibrated.frame_placement("laser", q).translation - nominal.frame_placement("laser", q).translation
        assert np.linalg.norm(moved) > 1e-3


# ---- the stated noise of a measurement kind -------------------------------------------------

def test_measurement_sigma_from_the_stated_noise():
    from identification.measurements import EdgeMeasurement, PointMeasurement, PoseMeasurement, Residual, RimTarget

    # values: the stated noise per unit, else 1 mm / 1 deg
    assert PointMeasurement("p", "tool0", (0, 0, 0), noise_mm=0.02).sigma(None, ()) == pytest.approx([2e-5] * 3)
    pose = PoseMeasurement("c", "tool0", noise_mm=0.05, noise_deg=0.2)
    assert pose.noise_stated
    np.testing.assert_allclose(pose.sigma(None, ()), [5e-5] * 3 + [math.radians(0.2)] * 3)
    half = PoseMeasurement("c", "tool0", noise_mm=0.05)
    assert not half.noise_stated
    np.testing.assert_allclose(half.sigma(None, ()), [5e-5] * 3 + [math.radians(1.0)] * 3)
    # joints: sigma^2 = sum_j (dr/dq_j sigma_j)^2, sigma_j by the joint's unit
    edge = EdgeMeasurement("e", "tool0", [RimTarget((0.3, 0.2, -0.3), 0.02)], noise_deg=0.05, noise_mm=0.02)
    assert edge.noise_stated
    assert EdgeMeasurement("e", "tool0", [RimTarget((0.3, 0.2, -0.3), 0.02)], noise_mm=0.02).noise_stated
    assert not EdgeMeasurement("e", "tool0", [RimTarget((0.3, 0.2, -0.3), 0.02)]).noise_stated
    units = ("deg", "deg", "mm", "deg")
    d_actuated = np.array([[0.2, -0.1, 0.7, 0.3]])
    residual = Residual(np.zeros(1), np.zeros((1, 0)), d_actuated, np.zeros((1, 3)), np.zeros((1, 3)))
    per_joint = np.array([math.radians(0.05), math.radians(0.05), 2e-5, math.radians(0.05)])
    expected = math.sqrt(sum((d * s) ** 2 for d, s in zip(d_actuated[0], per_joint)))
    assert edge.sigma(residual, units) == pytest.approx([expected], rel=1e-12)
    # a reading no joint moves gets 1 mm (it weighs nothing wrong into the fit)
    still = Residual(np.zeros(1), np.zeros((1, 0)), np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((1, 3)))
    assert edge.sigma(still, units) == pytest.approx([1e-3])
    unstated = EdgeMeasurement("e", "tool0", [RimTarget((0.3, 0.2, -0.3), 0.02)])
    default = math.sqrt((0.2 * math.radians(1)) ** 2 + (0.1 * math.radians(1)) ** 2 + (0.7e-3) ** 2
                        + (0.3 * math.radians(1)) ** 2)
    assert unstated.sigma(residual, units) == pytest.approx([default], rel=1e-12)


# ---- noise models --------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["uniform", "gaussian"])
def test_noise_std_closed_form_and_sampling(kind):
    amplitude = 2e-4
    noise = NoiseModel(amplitude, kind)
    expected = amplitude / math.sqrt(3.0) if kind == "uniform" else amplitude
    assert noise.std == pytest.approx(expected, rel=1e-15)
    samples = noise.sample(np.random.default_rng(4), 200_000)
    # sampling error of a std from N draws: sqrt((kurtosis - 1) / (4 N)) < 0.2 %
    assert np.std(samples) == pytest.approx(noise.std, rel=0.01)
    assert abs(np.mean(samples)) < 5 * noise.std / math.sqrt(samples.size)
    if kind == "uniform":
        assert np.all(np.abs(samples) <= amplitude)
        # +-a: the variance of the uniform law is (2a)^2 / 12
        assert np.var(samples) == pytest.approx((2 * amplitude) ** 2 / 12, rel=0.02)
    assert not np.any(NoiseModel(0.0, kind).sample(np.random.default_rng(0), 5))
