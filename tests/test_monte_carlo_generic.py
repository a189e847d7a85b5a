"""Monte Carlo of the generic core's measurement kinds on the UR5, sized to see a 10 % error.

For ``point``, ``distance`` and ``contact`` data with a stated noise, a :class:`CalibrationProblem`
is solved N times on one noise-free data set with fresh Gaussian noise of the stated std (on the
observed values; for a contact, on the trigger height, put into the readings along the
shoulder-lift joint, which moves it to first order by exactly that). With the noise stated, the
reported std is the bound ``sqrt(diag (J^T J)^-1)`` of the whitened Jacobian; the reference is
written here: each trial's linearised twin ``c = K nu`` (``K = (J^T J)^-1 J^T``, J from the
unweighted measurement Jacobian at the truth divided by the stated std) and its exact covariance
``(J^T J)^-1``. As in ``test_monte_carlo.py``, ``S_fit - S_c + (J^T J)^-1`` estimates the spread
of the real fits with a sampling error set only by ``fit - c`` (required below 1 % of the
variance), and must agree with the reported std within 4 %; a plain spread (sampling error
``1/sqrt(2N)``) is held to 3.5 of its sampling errors.

``pose`` is not here: its observed columns are roll-pitch-yaw angles, whose noise is not the
residual's own; ``edge`` is the Delta's stage 2, run through the same kind in
``test_monte_carlo.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters, to_si, unit_scale
from delta_pin.robots import load_robot
from identification.measurements import ContactMeasurement, DistanceMeasurement, PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

pytestmark = pytest.mark.slow

TRIALS = 200
KEYS = ("d_z_mm", "delta_x_deg", "delta_y_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg",
        "wrist_1_joint_off_deg")
TRUTH = {"d_z_mm": 0.5, "delta_x_deg": 0.15, "delta_y_deg": -0.1, "shoulder_lift_joint_off_deg": 0.2,
         "elbow_joint_off_deg": -0.3, "wrist_1_joint_off_deg": 0.25}
NOISE_MM = 0.01
LIFT = 1  # the shoulder-lift joint's column in the readings


@pytest.fixture(scope="module")
def kinematics(ur5_urdf):
    robot = load_robot(ur5_urdf)
    return ClosedChainKinematics(robot, robot_parameters(robot, KEYS))


def _kind(name):
    if name == "point":
        return PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.10), noise_mm=NOISE_MM)
    if name == "distance":
        return DistanceMeasurement("laser", "tool0", (0.0, 0.0, -0.3), (0.0, 0.0, 1.0), noise_mm=NOISE_MM)
    return ContactMeasurement("probe", "tool0", (0.03, 0.0, 0.05), (0.0, 0.0, -0.2), (0.0, 0.0, 1.0),
                              noise_mm=NOISE_MM)


def _rows(kinematics, measurement, n, rng):
    """Readings (n, 6) and noise-free observations (n, k) of the truth, SI, plus for a contact
    each row's d(height)/d(shoulder lift)."""
    kinematics.set_parameters(to_si(TRUTH))
    rows, observed, slope = [], [], []
    while len(rows) < n:
        q = rng.uniform(-math.pi, math.pi, 6)
        if measurement.kind == "distance":
            kinematics.solve(q)
            u = -kinematics.frame_placement("tool0").rotation[:, 2]
            if u[2] > -0.6:
                continue
        if measurement.kind == "contact":
            for _ in range(30):  # Newton on the shoulder lift until the tip touches the plane
                kinematics.solve(q)
                r = measurement.residual(kinematics, np.zeros(0), ())
                if abs(r.d_actuated[0, LIFT]) < 0.05:
                    break
                q[LIFT] -= float(r.value[0]) / r.d_actuated[0, LIFT]
            kinematics.solve(q)
            r = measurement.residual(kinematics, np.zeros(0), ())
            if abs(r.value[0]) > 1e-12 or abs(r.d_actuated[0, LIFT]) < 0.05:
                continue
            slope.append(float(r.d_actuated[0, LIFT]))
        kinematics.solve(q)
        reading = measurement.reading(kinematics, None if measurement.kind == "contact" else np.zeros(len(measurement.columns)))
        if measurement.kind == "distance" and not 0.05 < reading[0] < 2.0:
            continue
        rows.append(q)
        observed.append(reading if len(measurement.columns) else np.zeros(0))
    return np.array(rows), np.array(observed).reshape(n, -1), np.array(slope)


def _data(measurement, q, observed):
    return MeasurementData(measurement, q, observed, f"{measurement.name}.csv", tuple(range(2, 2 + len(q))))


@pytest.mark.parametrize("name", ["point", "distance", "contact"])
def test_kind_spread_and_reported_std_agree_with_the_bound(kinematics, name):
    measurement = _kind(name)
    rng = np.random.default_rng([13, len(name)])
    n = 15 if name == "point" else 40
    q, clean, slope = _rows(kinematics, measurement, n, rng)
    scales = np.array([unit_scale(k) for k in KEYS])
    truth = np.array([TRUTH[k] for k in KEYS])
    # the whitened Jacobian at the truth, from the measurement's own derivative, and K
    kinematics.set_parameters(to_si(TRUTH))
    sigma = NOISE_MM * 1e-3
    jacobian = []
    for row, obs in zip(q, clean):
        kinematics.solve(row)
        jacobian.append(measurement.residual(kinematics, obs, KEYS).d_parameters / sigma)
    jacobian = np.vstack(jacobian)
    g = np.linalg.inv(jacobian.T @ jacobian)
    k = g @ jacobian.T
    exact_std = np.sqrt(np.diag(g)) / scales
    fit, twin, reported, rejected = [], [], [], []
    for _ in range(TRIALS):
        e = rng.normal(0.0, sigma, (n, measurement.rows))
        if name == "contact":
            # the tip triggers e above the plane: the recorded lift is off by e / slope
            noisy_q, observed = q.copy(), clean
            noisy_q[:, LIFT] += e[:, 0] / slope
        else:
            noisy_q, observed = q, clean + e
        problem = CalibrationProblem(kinematics, [_data(measurement, noisy_q, observed)], KEYS, {}, {}, {})
        solution = problem.solve()
        fit.append([solution.parameters[key] for key in KEYS])
        reported.append([solution.std[key] for key in KEYS])
        rejected.append(any(e.rejected for e in solution.noise))
        # residual model - observed = -e for values; +e for a trigger height above the plane
        nu = (e if name == "contact" else -e).reshape(-1) / sigma
        twin.append(truth - (k @ nu) / scales)
    fit, twin, reported = np.array(fit), np.array(twin), np.array(reported)
    # the reported std with the noise stated is the bound, in every trial whose residuals accept the
    # stated noise; the test rejects the right noise in 1 % of trials (then the estimate is used)
    accepted = ~np.array(rejected)
    assert accepted.sum() >= TRIALS - 8
    np.testing.assert_allclose(reported[accepted], np.broadcast_to(exact_std, reported[accepted].shape), rtol=0.02)
    twin_rms = np.sqrt(np.mean(((fit - twin) / exact_std) ** 2, axis=0))
    assert np.all(twin_rms < 0.2), twin_rms
    errors = fit - truth
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * exact_std / math.sqrt(TRIALS))
    plain = errors.std(axis=0, ddof=1) / exact_std
    np.testing.assert_allclose(plain, 1.0, atol=3.5 / math.sqrt(2 * TRIALS))
    centred_fit, centred_twin = fit - fit.mean(axis=0), twin - twin.mean(axis=0)
    d = centred_fit**2 - centred_twin**2
    assert np.all(d.std(axis=0, ddof=1) / math.sqrt(TRIALS) / exact_std**2 < 0.01)
    spread = np.sqrt(d.sum(axis=0) / (TRIALS - 1) + exact_std**2)
    np.testing.assert_allclose(spread / reported.mean(axis=0), 1.0, atol=0.04)
