"""The two-stage identification against what it must achieve.

Noise-free simulated campaigns must give the truth back (random draws within the paper's
ranges and every row of its Tables 1 and 2); with the paper's noise every error must stay within
three standard deviations of the Cramer-Rao bound of the same design, computed here from the
exact Jacobian and the noise model; the sensor's mounting errors must leak as the geometry says;
bad input must be refused with the file or the inseparable combination named.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import simulate_campaign, small_setup
from delta_pin import ClosedChainKinematics, to_si
from delta_pin.calibrated_urdf import calibrated_urdf
from delta_pin.robots import DELTA_CALIBRATION_KEYS, load_robot
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.files import PlaneReadings
from identification.delta4.laser import LaserSensor
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import (
    calibrate,
    calibration_kinematics,
    campaign_planner,
    campaign_robot,
    positioning_error,
)
from identification.delta4.setup import paper_setup
from identification.errors import InputFileError, SolverError


@pytest.fixture(scope="module")
def robot():
    return campaign_robot(paper_setup())


def _assert_recovered(result, truth, keys, tol=1e-6):
    for key in keys:
        assert result.parameters[key] == pytest.approx(truth.get(key, 0.0), abs=tol), key


# ---- noise-free recovery --------------------------------------------------------------------

def _random_truth(rng):
    truth = {k: rng.uniform(-3.0, 3.0) for k in ("delta_x_deg", "delta_y_deg", "delta_z_deg")}
    truth.update({k: rng.uniform(-3.0, 3.0) for k in ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")})
    truth.update({k: rng.uniform(-5.0, 5.0) for k in ("d_x_mm", "d_y_mm", "d_z_mm")})
    return truth


@pytest.mark.parametrize("draw", range(3))
def test_noise_free_random_truth_is_recovered(robot, draw):
    truth = _random_truth(np.random.default_rng([20240, draw]))
    setup = small_setup()
    _, plane, edges = simulate_campaign(setup, robot, truth)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges)
    _assert_recovered(result, truth, DELTA_CALIBRATION_KEYS)


# M, delta_x, delta_y, theta1_off, theta2_off, theta3_off (nominal columns of Table 1)
TABLE_1 = [
    (49, 0, -1, 0, 0, 0), (121, -1, 0, 0, 0, 0), (49, 1, 0, 0, 0, 0), (121, 0, 2, 0, 0, 0),
    (121, -2, 0, 0, 0, 0), (121, -0.5, 1, 0, 0, 0), (121, 0, 0, 2, -1.5, -2), (121, 0, 0, 2, 2, 0),
]
# d_x, d_y, delta_z (nominal columns of Table 2)
TABLE_2 = [
    (0, -1, 0), (0, 2, 0), (2, 3, 0), (2, -5, -1), (-2, -3, 0),
    (-3, 4, 1), (5, 3, 3), (2, -1, 0), (-5, -3, 0), (1, -1, 1),
]


@pytest.mark.parametrize("row", TABLE_1, ids=[f"row{i + 1}" for i in range(len(TABLE_1))])
def test_table_1_rows_are_recovered(robot, row):
    m, *values = row
    side = round(math.sqrt(m))
    assert side * side == m
    keys = ("delta_x_deg", "delta_y_deg", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg")
    truth = dict(zip(keys, map(float, values)))
    setup = small_setup(knots=(side, side))
    _, plane, _ = simulate_campaign(setup, robot, truth, edges=False)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane)
    assert result.plane.n_observations == m
    _assert_recovered(result, truth, PLANE_KEYS)


@pytest.mark.parametrize("row", TABLE_2, ids=[f"row{i + 1}" for i in range(len(TABLE_2))])
def test_table_2_rows_are_recovered(robot, row):
    truth = dict(zip(("d_x_mm", "d_y_mm", "delta_z_deg"), map(float, row)))
    setup = small_setup(knots=(6, 6))
    _, plane, edges = simulate_campaign(setup, robot, truth)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges)
    assert result.edges.n_observations == 2 * 2 * len(setup.cylinders)
    _assert_recovered(result, truth, DELTA_CALIBRATION_KEYS)


def test_stage_2_cross_check_recovers_the_offsets(robot):
    truth = {"delta_x_deg": 0.8, "delta_y_deg": -1.2, "d_z_mm": 2.0, "theta1_off_deg": 1.5,
             "theta2_off_deg": -0.7, "theta3_off_deg": 1.1, "d_x_mm": -3.0, "d_y_mm": 2.5,
             "delta_z_deg": 0.6}
    setup = small_setup()
    _, plane, edges = simulate_campaign(setup, robot, truth)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges, offsets_in_edges=True)
    for key, row in result.extra["cross_check"].items():
        assert row["edges"] == pytest.approx(truth[key], abs=1e-6), key
    _assert_recovered(result, truth, DELTA_CALIBRATION_KEYS)
    # stage 2 alone, offsets and all, from the edges only
    alone = calibrate(calibration_kinematics(robot, setup), setup, None, edges, offsets_in_edges=True,
                      known={k: truth[k] for k in ("delta_x_deg", "delta_y_deg", "d_z_mm")})
    _assert_recovered(alone, truth, (*EDGE_KEYS, "theta1_off_deg", "theta2_off_deg", "theta3_off_deg"))


# ---- the Cramer-Rao bound -------------------------------------------------------------------

NOISE_MM, EDGE_NOISE_DEG = 0.1, 0.05
NOISY_TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}


@pytest.fixture(scope="module")
def noisy_campaign(robot):
    setup = small_setup(knots=(10, 10), samples=30, wide=False)
    true, plane, edges = simulate_campaign(setup, robot, NOISY_TRUTH, seed=7, noise_mm=NOISE_MM,
                                   edge_noise_deg=EDGE_NOISE_DEG)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges)
    return setup, plane, edges, result


def _in_si(keys, values):
    return np.array([to_si({k: values.get(k, 0.0)})[k] for k in keys])


def test_noisy_estimates_are_within_the_cramer_rao_bound(robot, noisy_campaign):
    setup, plane, edges, result = noisy_campaign
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    kinematics = calibration_kinematics(robot, setup)

    # stage 1: the combined knot observation sum_k w_k m_k has variance sum_k w_k^2 sigma_m^2,
    # sigma_m^2 = (a^2 / 3) / samples for the uniform law +-a
    stage1 = PlaneStage(kinematics, group_plane_readings(plane.knot, plane.joints, plane.distance),
                        setup.plane_height, PLANE_KEYS, {}, sensor, "paper")
    x1 = _in_si(PLANE_KEYS, NOISY_TRUTH)
    _, j1 = stage1.evaluate(x1)
    sigma_sample = NOISE_MM * 1e-3 / math.sqrt(3.0)
    knot_sigma = np.array([
        sigma_sample / math.sqrt(setup.grid.samples) * math.sqrt(np.sum(w**2)) for _, w in stage1.groups
    ])
    g1 = np.linalg.inv(j1.T @ j1)
    crb1 = g1 @ (j1.T * knot_sigma**2) @ j1 @ g1

    # stage 2 with the residuals scaled by |dr/dtheta|: each has the joint noise's variance;
    # stage 1's errors propagate through the values it holds
    fixed = dict(zip(PLANE_KEYS, x1))
    stage2 = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, fixed, sensor)
    x2 = _in_si(EDGE_KEYS, NOISY_TRUTH)
    _, j2 = stage2.evaluate(x2)
    _, j2_held = stage2.evaluate(x2, PLANE_KEYS)
    sigma_joint = math.radians(EDGE_NOISE_DEG) / math.sqrt(3.0)
    g2 = np.linalg.inv(j2.T @ j2)
    crb2 = sigma_joint**2 * g2
    leak = -g2 @ j2.T @ j2_held
    cov2 = crb2 + leak @ crb1 @ leak.T

    for keys, cov in ((PLANE_KEYS, crb1), (EDGE_KEYS, cov2)):
        std = np.sqrt(np.diag(cov))
        error = np.array([result.parameters[k] for k in keys]) - np.array([NOISY_TRUTH[k] for k in keys])
        error_si = _in_si(keys, dict(zip(keys, error)))
        assert np.all(np.abs(error_si) < 3.0 * std), dict(zip(keys, error_si / std))
        # the errors are not zero: the noise did reach the estimates
        assert np.max(np.abs(error_si / std)) > 0.05

    # the reported std (from the residuals) agrees with the bound of the stage alone
    for fit, cov in ((result.plane, crb1), (result.edges, crb2)):
        reported = _in_si(fit.keys, fit.std)
        np.testing.assert_allclose(reported, np.sqrt(np.diag(cov)), rtol=0.3)


# ---- sensor mounting errors -----------------------------------------------------------------

TILTED = {"delta_x_deg": 2.0, "delta_y_deg": -3.0, "d_z_mm": 1.0, "theta1_off_deg": 0.5,
          "theta2_off_deg": -0.8, "theta3_off_deg": 0.3}
MOUNTING = {"sensor_d_x_mm": 3.0, "sensor_d_y_mm": -2.0, "sensor_delta_x_deg": 1.0,
            "sensor_delta_y_deg": -1.0}


def _stage_1_errors(robot, setup, truth, combine="paper"):
    _, plane, _ = simulate_campaign(setup, robot, truth, edges=False)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, combine=combine)
    return {k: result.parameters[k] - truth.get(k, 0.0) for k in PLANE_KEYS}, plane


def _largest(errors):
    return max(abs(v) for v in errors.values())


@pytest.mark.parametrize("combine", ["paper", "separate"])
def test_lateral_mounting_errors_cancel_with_two_theta4(robot, combine):
    setup = small_setup()
    full, plane = _stage_1_errors(robot, setup, {**TILTED, **MOUNTING}, combine)
    half, _ = _stage_1_errors(robot, setup, {**TILTED, **{k: v / 2 for k, v in MOUNTING.items()}}, combine)
    # second order only: far below the first-order leak of ~0.15 mm seen with one theta4
    assert _largest(full) < 0.03
    assert 3.6 < _largest(full) / _largest(half) < 4.4
    # what is left is the sensor tilt's cosine: u_z = -(1 - (s_dx^2 + s_dy^2) / 2), read as a
    # height t0 (s_dx^2 + s_dy^2) / 2 by d_z
    t0_mm = float(np.mean(plane.distance)) * 1e3
    tilt2 = math.radians(MOUNTING["sensor_delta_x_deg"]) ** 2 + math.radians(MOUNTING["sensor_delta_y_deg"]) ** 2
    assert full["d_z_mm"] == pytest.approx(t0_mm * tilt2 / 2.0, rel=0.05)


def test_lateral_mounting_errors_move_d_z_with_one_theta4(robot):
    """With theta4 = 0 only, the plate being parallel to the base, the mounting error shifts
    every reading by the same amount, which d_z absorbs.

    The origin's height changes by the third row of ``R_b = Rz Ry Rx`` applied to the lateral
    offset: ``-sin(dy) s_x + cos(dy) sin(dx) s_y``; the ray's vertical component by
    ``R_b (-s_dy, s_dx, -1)``'s first-order change ``sin(dy) s_dy + cos(dy) sin(dx) s_dx``, which
    the stand-off ``t0`` turns into an apparent height. ``t = (h - o_z) / u_z`` so the shift of
    the readings is ``-(do_z + t0 du_z) / u_z``, and d_z (which moves ``o_z`` one for one) takes
    ``do_z + t0 du_z``. To second order, the sensor tilt's cosine adds ``t0 (s_dx^2 + s_dy^2) / 2``
    (the residue seen with both theta4).
    """
    setup = small_setup(theta4=(0.0,))
    truth = {**TILTED, **MOUNTING}
    errors, plane = _stage_1_errors(robot, setup, truth)
    dx, dy = math.radians(TILTED["delta_x_deg"]), math.radians(TILTED["delta_y_deg"])
    sx, sy = MOUNTING["sensor_d_x_mm"], MOUNTING["sensor_d_y_mm"]
    rx, ry = math.radians(MOUNTING["sensor_delta_x_deg"]), math.radians(MOUNTING["sensor_delta_y_deg"])
    t0_mm = float(np.mean(plane.distance)) * 1e3
    predicted = (-math.sin(dy) * sx + math.cos(dy) * math.sin(dx) * sy
                 + t0_mm * (math.sin(dy) * ry + math.cos(dy) * math.sin(dx) * rx))
    assert abs(predicted) > 0.1
    assert errors["d_z_mm"] == pytest.approx(predicted, rel=0.1)
    second_order = t0_mm * (rx**2 + ry**2) / 2.0
    assert errors["d_z_mm"] == pytest.approx(predicted + second_order, rel=0.05)
    # and the other five hardly move
    assert max(abs(v) for k, v in errors.items() if k != "d_z_mm") < 0.1 * abs(predicted)


@pytest.mark.parametrize("theta4", [(0.0, math.pi), (0.0,)], ids=["two-theta4", "one-theta4"])
def test_sensor_height_error_goes_into_d_z(robot, theta4):
    setup = small_setup(theta4=theta4)
    errors, _ = _stage_1_errors(robot, setup, {**TILTED, "sensor_d_z_mm": 2.0})
    dx, dy = math.radians(TILTED["delta_x_deg"]), math.radians(TILTED["delta_y_deg"])
    # the sensor's z in R_e rotated by the tilted base: cos(dx) cos(dy) of it is vertical
    assert errors["d_z_mm"] == pytest.approx(2.0 * math.cos(dx) * math.cos(dy), abs=1e-6)
    assert max(abs(v) for k, v in errors.items() if k != "d_z_mm") < 1e-6


# ---- bad input through the API --------------------------------------------------------------

def test_too_few_knots_names_the_file(robot):
    setup = small_setup(knots=(2, 2))
    _, plane, _ = simulate_campaign(setup, robot, TILTED, edges=False)
    plane = PlaneReadings(plane.knot, plane.joints, plane.distance, source="campaign/plane.csv")
    with pytest.raises(InputFileError) as info:
        calibrate(calibration_kinematics(robot, setup), setup, plane)
    assert info.value.path == "campaign/plane.csv"
    assert "campaign/plane.csv" in str(info.value) and "4 knots" in str(info.value)


@pytest.mark.parametrize(("edge_deg", "fails"), [(2.5, True), (5.05, False)])
def test_a_trial_step_the_robot_cannot_take_is_rejected_and_a_stall_names_the_set_up(robot, monkeypatch,
                                                                                      edge_deg, fails):
    """Readings the robot could not take under the parameters of a trial step (here: wherever
    theta1_off_deg passes ``edge_deg``) are a step the solver rejects, not bad input. With the
    truth (5 deg) beyond that edge the stage stops short of it: a failure naming the set-up values
    it relies on. With the edge just beyond the truth (the first step overshoots it, to 5.09 deg)
    the fit ends on the truth."""
    setup = small_setup()
    truth = {"theta1_off_deg": 5.0, "theta2_off_deg": -2.0, "delta_x_deg": 1.0, "d_z_mm": 2.0}
    _, plane, _ = simulate_campaign(setup, robot, truth, edges=False)
    evaluate = PlaneStage.evaluate
    stopped = []

    def walled(self, x, keys=None):
        angle = math.degrees(x[self.keys.index("theta1_off_deg")])
        if angle > edge_deg:
            stopped.append(angle)
            raise InputFileError("plane.csv", "knot 3: the robot cannot take the recorded joint angles", row=4)
        return evaluate(self, x, keys)

    monkeypatch.setattr(PlaneStage, "evaluate", walled)
    kinematics = calibration_kinematics(robot, setup)
    if fails:
        with pytest.raises(SolverError, match=r"plane stage diverged: .*stopped where the model cannot be evaluated"
                                              r".*plane.csv row 4.*theta1_off_deg by \+.*plane.height_mm"):
            calibrate(kinematics, setup, plane)
    else:
        result = calibrate(kinematics, setup, plane)
        for key, value in truth.items():
            assert result.parameters[key] == pytest.approx(value, abs=1e-6), key
    assert stopped  # the case is what it says: some steps went past the edge


def test_rank_deficiency_names_the_combination(robot):
    setup = small_setup()
    _, plane, _ = simulate_campaign(setup, robot, TILTED, edges=False)
    kinematics = calibration_kinematics(robot, setup)
    stage = PlaneStage(kinematics, group_plane_readings(plane.knot, plane.joints, plane.distance),
                       setup.plane_height, (*PLANE_KEYS, "sensor_d_z_mm"))
    with pytest.raises(SolverError) as info:
        stage.solve()
    message = str(info.value)
    assert "rank-deficient" in message
    assert "d_z_mm" in message.replace("sensor_d_z_mm", "") and "sensor_d_z_mm" in message


# ---- compensation and the calibrated model --------------------------------------------------

def test_compensation_and_calibrated_urdf(robot, tmp_path):
    truth = {**NOISY_TRUTH, "theta2_off_deg": 2.0}
    setup = small_setup()
    true, plane, edges = simulate_campaign(setup, robot, truth)
    identified = calibration_kinematics(robot, setup)
    result = calibrate(identified, setup, plane, edges)
    identified.set_parameters(to_si(result.parameters))
    targets = np.array([(x, y, z) for z in (-0.55, -0.5) for x in (-0.1, 0.05) for y in (-0.08, 0.1)])
    error = positioning_error(true, identified, campaign_planner(setup, robot), targets)
    assert error.targets == len(targets)
    assert error.before_max > 1e-3
    assert error.after_max < 1e-6

    path = tmp_path / "calibrated.urdf"
    path.write_text(calibrated_urdf(identified), encoding="utf-8")
    calibrated = ClosedChainKinematics(load_robot(path, free_flyer=False))
    for readings_deg in ((10.0, 20.0, 30.0, 0.0), (25.0, 5.0, 15.0, 120.0), (-5.0, 12.0, 28.0, 200.0)):
        q = np.radians(readings_deg)
        expected = identified.frame_placement("laser", q)
        got = calibrated.frame_placement("laser", q)
        np.testing.assert_allclose(got.translation, expected.translation, atol=1e-9)
        np.testing.assert_allclose(got.rotation, expected.rotation, atol=1e-9)
        # and it is the true robot's pose, not the nominal one
        np.testing.assert_allclose(got.translation, true.frame_placement("laser", q).translation, atol=1e-8)
