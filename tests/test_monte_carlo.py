"""Monte Carlo of both Delta stages, sized so that a 10 % error in a reported std or bound fails.

Each stage is fitted N times on one noise-free campaign with fresh reading noise from
:class:`NoiseModel` (uniform +-a), every trial a real nonlinear fit of the stage
(:class:`PlaneStage`, :class:`EdgeStage`) started at the truth. The reference is written here:
for each trial the linearised estimate ``c = K nu`` of the same noise (``K = (J^T J)^-1 J^T``
from the measurement Jacobians at the truth, the knot weights 1/2 of two single-reading visits
written here, and for stage 2 the rim residual's joint sensitivity), whose covariance
``V = K Cov(nu) K^T`` is known exactly with the uniform law's variance ``a^2 / 3`` written here.

A plain spread over N trials has a ratio sampling error ``1/sqrt(2N)`` (N = 300: 4.1 %): too
coarse to see 10 %. ``c`` is a control variate: ``S_fit - S_c + V`` estimates the covariance of
the real estimates with a sampling error set by ``e_fit - c`` only (the nonlinear part), which
the test measures and requires below 2 % of the variance (1 % of the std); the bound and the
estimated spread must then agree within 4 % of the std, and the mean reported variance (its own
control variate ``s_lin^2 G_kk``) within 4 % of the variance: a bound or std 10 % off (19-21 %
in variance) fails by far. The plain ratio is also checked
at 3.5 of its sampling errors.

The trials run on two processes; seeds are fixed, so the outcome is reproducible.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from conftest import simulate_campaign, small_setup
from delta_pin import to_si, unit_scale
from identification.delta4.cramer_rao import edge_stage_bound, plane_stage_bound
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor, edge_residual
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.setup import paper_setup

pytestmark = pytest.mark.slow

TRIALS = 300
CHUNKS = 6
TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
PLANE_A = 1e-4                # the paper's uniform +-0.1 mm per distance, [m]
JOINT_A = math.radians(0.05)  # uniform +-0.05 deg on theta1..3 at a detection, [rad]


def _setup():
    # stage 1: 3 x 3 knots at theta4 = 0 and pi, one reading per visit: 9 combined knots;
    # stage 2: every other cylinder (4 at 90 deg), both theta4: 16 detections
    setup = small_setup(knots=(3, 3), samples=1, wide=False)
    return dataclasses.replace(setup, cylinders=setup.cylinders[::2])


def _si(keys):
    return np.array([TRUTH[k] * unit_scale(k) for k in keys])


def _scales(keys):
    return np.array([unit_scale(k) for k in keys])


_CACHE: dict = {}


def _campaign():
    """This process's noise-free campaign, kinematics and linear estimators (K, residual maps)."""
    if "campaign" in _CACHE:
        return _CACHE["campaign"]
    setup = _setup()
    robot = campaign_robot(paper_setup())
    _, plane, edges = simulate_campaign(setup, robot, TRUTH)
    kinematics = calibration_kinematics(robot, setup)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    # stage 1: each knot's two visits averaged (weights 1/2: one reading each, no spread)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    fixed1 = {k: v for k, v in to_si(TRUTH).items() if k not in PLANE_KEYS}
    stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, fixed1, sensor, "paper")
    _, per_visit = stage.predictions(_si(PLANE_KEYS))
    knots = sorted({v.knot for v in visits})
    w = np.zeros((len(knots), len(visits)))
    for i, visit in enumerate(visits):
        w[knots.index(visit.knot), i] = 0.5
    assert np.allclose(w.sum(axis=1), 1.0) and np.all((w > 0).sum(axis=1) == 2)
    j1 = w @ per_visit
    # stage 2: r_j = (g(theta_j + e_j) - 0) / |dg/dtheta_1..3| ~ D_j e_j, unit-variance rows
    j2, d2 = [], []
    kinematics.set_parameters(to_si(TRUTH))
    for index, joints in zip(edges.cylinder, edges.joints):
        cylinder = setup.cylinders[index]
        m = edge_residual(kinematics, sensor, cylinder.center, cylinder.radius, cylinder.top, joints, EDGE_KEYS)
        assert abs(m.value) < 1e-9
        sensitivity = np.linalg.norm(m.d_actuated[:3])
        j2.append(m.d_parameters / sensitivity)
        d2.append(m.d_actuated[:3] / sensitivity)
    j2, d2 = np.array(j2), np.array(d2)
    _CACHE["campaign"] = {
        "setup": setup, "kinematics": kinematics, "sensor": sensor, "plane": plane, "edges": edges,
        "w": w, "j1": j1, "j2": j2, "d2": d2,
    }
    return _CACHE["campaign"]


def _linear(j, nu):
    """The Gauss-Newton step from the truth for the residual -nu, and its s^2 G_kk (SI)."""
    g = np.linalg.inv(j.T @ j)
    dx = g @ j.T @ nu
    r = j @ dx - nu
    s2 = float(r @ r) / (j.shape[0] - j.shape[1])
    return dx, s2 * np.diag(g)


def plane_chunk(entropy: tuple[int, ...], trials: int) -> dict[str, list]:
    """Stage-1 fits of ``trials`` noisy campaigns and their linearised twins (key units)."""
    c = _campaign()
    rng = np.random.default_rng(list(entropy))
    noise = NoiseModel(PLANE_A, "uniform")
    plane, scales = c["plane"], _scales(PLANE_KEYS)
    fixed = {k: v for k, v in to_si(TRUTH).items() if k not in PLANE_KEYS}
    out = {"fit": [], "std": [], "lin": [], "lin_var": []}
    for _ in range(trials):
        e = noise.sample(rng, plane.distance.shape)
        visits = group_plane_readings(plane.knot, plane.joints, plane.distance + e)
        # the rows of plane are the visits in order (one reading per visit)
        assert np.allclose([v.mean for v in visits], plane.distance + e, rtol=0, atol=1e-15)
        stage = PlaneStage(c["kinematics"], visits, c["setup"].plane_height, PLANE_KEYS, fixed, c["sensor"], "paper")
        result = stage.solve(_si(PLANE_KEYS))
        dx, var = _linear(c["j1"], c["w"] @ e)
        out["fit"].append([result.estimates[k] for k in PLANE_KEYS])
        out["std"].append([result.std[k] for k in PLANE_KEYS])
        out["lin"].append((_si(PLANE_KEYS) + dx) / scales)
        out["lin_var"].append(var / scales**2)
    return out


def edge_chunk(entropy: tuple[int, ...], trials: int) -> dict[str, list]:
    """Stage-2 fits (stage 1 held at the truth) and their linearised twins (key units)."""
    c = _campaign()
    rng = np.random.default_rng(list(entropy))
    noise = NoiseModel(JOINT_A, "uniform")
    edges, scales = c["edges"], _scales(EDGE_KEYS)
    fixed = {k: v for k, v in to_si(TRUTH).items() if k not in EDGE_KEYS}
    out = {"fit": [], "std": [], "lin": [], "lin_var": []}
    for _ in range(trials):
        e = noise.sample(rng, (edges.joints.shape[0], 3))
        joints = edges.joints.copy()
        joints[:, :3] += e
        stage = EdgeStage(c["kinematics"], edges.cylinder, joints, c["setup"].cylinders, EDGE_KEYS, fixed, c["sensor"])
        result = stage.solve(_si(EDGE_KEYS))
        # r(truth) = D e to first order; the fit removes J dx = r(truth)
        dx, var = _linear(c["j2"], -np.einsum("ij,ij->i", c["d2"], e))
        out["fit"].append([result.estimates[k] for k in EDGE_KEYS])
        out["std"].append([result.std[k] for k in EDGE_KEYS])
        out["lin"].append((_si(EDGE_KEYS) + dx) / scales)
        out["lin_var"].append(var / scales**2)
    return out


@pytest.fixture(scope="module")
def pool():
    _campaign()  # built once before the fork, shared by both workers
    with ProcessPoolExecutor(2) as executor:
        yield executor


def _run(pool, chunk, seed):
    sizes = [TRIALS // CHUNKS + (i < TRIALS % CHUNKS) for i in range(CHUNKS)]
    out: dict[str, list] = {}
    for part in pool.map(chunk, [(seed, i) for i in range(CHUNKS)], sizes):
        for key, rows in part.items():
            out.setdefault(key, []).extend(rows)
    return {key: np.array(rows) for key, rows in out.items()}


def _check(keys, runs, exact_cov, bound):
    """The real estimates' spread and reported std against ``exact_cov`` and the code's bound."""
    truth = np.array([TRUTH[k] for k in keys])
    fit, lin = runs["fit"], runs["lin"]
    assert len(fit) == TRIALS
    exact_std = np.sqrt(np.diag(exact_cov))
    bound_std = np.array([bound.std[k] for k in keys])
    # the code's bound is the exact covariance of the linear estimator
    np.testing.assert_allclose(bound_std, exact_std, rtol=0.01, err_msg=f"bound / exact for {keys}")
    # every fit is close to its linear twin: they differ by second-order terms and, in stage 2,
    # by the residual scale taken at the noisy readings (a few % of a std, measured)
    twin = (fit - lin) / exact_std
    assert np.all(np.sqrt(np.mean(twin**2, axis=0)) < 0.2), np.sqrt(np.mean(twin**2, axis=0))
    # unbiased to first order: the mean error within 4 standard errors
    errors = fit - truth
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * exact_std / math.sqrt(TRIALS))
    # the plain spread at 3.5 sampling errors 1/sqrt(2N)
    plain = errors.std(axis=0, ddof=1) / bound_std
    np.testing.assert_allclose(plain, 1.0, atol=3.5 / math.sqrt(2 * TRIALS), err_msg=f"plain spread for {keys}")
    # the control-variate spread: S_fit - S_c + V, with its sampling error measured
    centred_fit, centred_lin = fit - fit.mean(axis=0), lin - lin.mean(axis=0)
    d = centred_fit**2 - centred_lin**2
    variance = d.sum(axis=0) / (TRIALS - 1) + exact_std**2
    standard_error = d.std(axis=0, ddof=1) / math.sqrt(TRIALS) / exact_std**2
    assert np.all(standard_error < 0.02), standard_error
    np.testing.assert_allclose(np.sqrt(variance) / bound_std, 1.0, atol=0.04, err_msg=f"spread / bound for {keys}")
    # the reported std: mean reported variance, its control variate s_lin^2 G_kk (E = V_kk)
    reported = runs["std"] ** 2
    d = reported - runs["lin_var"]
    variance = d.mean(axis=0) + exact_std**2
    assert np.all(d.std(axis=0, ddof=1) / math.sqrt(TRIALS) / exact_std**2 < 0.02)
    np.testing.assert_allclose(variance / bound_std**2, 1.0, atol=0.04, err_msg=f"reported variance for {keys}")


def test_stage_1_spread_and_reported_std_agree_with_the_bound(pool):
    runs = _run(pool, plane_chunk, 101)
    c = _campaign()
    scales = _scales(PLANE_KEYS)
    # a reading's variance: the uniform law on +-a has variance a^2 / 3
    k = np.linalg.inv(c["j1"].T @ c["j1"]) @ c["j1"].T @ c["w"]
    exact = PLANE_A**2 / 3.0 * (k @ k.T) / np.outer(scales, scales)
    bound = plane_stage_bound(_setup(), to_si(TRUTH), NoiseModel(PLANE_A, "uniform"))
    _check(PLANE_KEYS, runs, exact, bound)


def test_stage_2_spread_and_reported_std_agree_with_the_bound(pool):
    runs = _run(pool, edge_chunk, 202)
    c = _campaign()
    scales = _scales(EDGE_KEYS)
    k = np.linalg.inv(c["j2"].T @ c["j2"]) @ c["j2"].T
    # residual j's noise is D_j . e_j with |D_j| = 1 and three independent a^2 / 3
    noise_cov = JOINT_A**2 / 3.0 * (c["d2"] @ c["d2"].T * np.eye(len(c["d2"])))
    exact = (k @ noise_cov @ k.T) / np.outer(scales, scales)
    bound = edge_stage_bound(_setup(), to_si(TRUTH), NoiseModel(JOINT_A, "uniform"))
    _check(EDGE_KEYS, runs, exact, bound)
