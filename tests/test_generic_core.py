"""The generic core on a robot that is not the Delta: the UR5 of example-robot-data.

Data are generated here with plain Pinocchio: the true robot is the URDF with its free-flyer
base placed at ``Rz Ry Rx`` of the base angles, its joint readings offset and joint placements
moved, written directly on Pinocchio's model (not through delta-pin's parameter mapping). Each
measurement kind is checked against a closed form written here and against finite differences;
the fit is checked by noise-free recovery, against the Cramer-Rao bound computed here from a
finite-difference Jacobian of the plain-Pinocchio model, and against a Monte Carlo spread.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters, to_si, unit_scale
from delta_pin.robots import load_robot
from identification.errors import UnobservableError
from identification.measurements import (
    ContactMeasurement,
    DistanceMeasurement,
    EdgeMeasurement,
    PointMeasurement,
    PoseMeasurement,
    RimTarget,
)
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
OBSERVABLE_BY_POINTS = (
    "d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg",
    "shoulder_lift_joint_off_deg", "elbow_joint_off_deg", "wrist_1_joint_off_deg",
    "wrist_2_joint_off_deg", "wrist_3_joint_off_deg", "elbow_joint_pz_mm",
)
TRUTH = {
    "d_x_mm": 1.2, "d_y_mm": -0.8, "d_z_mm": 0.5, "delta_x_deg": 0.15, "delta_y_deg": -0.1,
    "delta_z_deg": 0.3, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3,
    "wrist_1_joint_off_deg": 0.25, "wrist_2_joint_off_deg": -0.15, "wrist_3_joint_off_deg": 0.4,
    "elbow_joint_pz_mm": 0.6,
}
TARGET = np.array([0.05, 0.0, 0.10])  # [m] in tool0, off the wrist-3 axis


class PlainUR5:
    """The true UR5 in plain Pinocchio: base, offsets and placement errors written by hand."""

    def __init__(self, urdf: Path, truth: dict[str, float]) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        for key, value in truth.items():
            for suffix, axis in (("_px_mm", 0), ("_py_mm", 1), ("_pz_mm", 2)):
                if key.endswith(suffix):
                    joint = self.model.getJointId(key[: -len(suffix)])
                    self.model.jointPlacements[joint].translation[axis] += value * 1e-3
        angles = [math.radians(truth.get(f"delta_{a}_deg", 0.0)) for a in "xyz"]
        rotation = pin.rpy.rpyToMatrix(*angles)
        position = 1e-3 * np.array([truth.get(f"d_{a}_mm", 0.0) for a in "xyz"])
        self.base = pin.SE3ToXYZQUAT(pin.SE3(rotation, position))
        self.offsets = np.radians([truth.get(f"{j}_off_deg", 0.0) for j in JOINTS])
        self.tool_frame = self.model.getFrameId("tool0")

    def tool(self, recorded: np.ndarray) -> pin.SE3:
        q = np.concatenate([self.base, np.asarray(recorded) + self.offsets])
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.SE3(self.data.oMf[self.tool_frame])


@pytest.fixture(scope="module")
def ur5(ur5_urdf):
    return load_robot(ur5_urdf)


def _kinematics(robot, keys):
    return ClosedChainKinematics(robot, robot_parameters(robot, keys))


def _data(measurement, q, observed):
    q = np.asarray(q, dtype=float)
    observed = np.asarray(observed, dtype=float).reshape(len(q), -1)
    return MeasurementData(measurement, q, observed, f"{measurement.name}.csv", tuple(range(2, 2 + len(q))))


# ------------------------------------------------------------------ each kind: closed form, FD
def _kinds():
    return [
        PointMeasurement("tracker", "tool0", TARGET),
        PoseMeasurement("camera", "tool0"),
        DistanceMeasurement("laser", "tool0", (0.1, -0.2, -0.3), (0.2, 0.1, 1.0)),
        ContactMeasurement("probe", "tool0", (0.03, 0.0, 0.05), (0.0, 0.0, -0.2), (0.1, 0.0, 1.0)),
        EdgeMeasurement("edges", "tool0", [RimTarget((0.3, 0.2, -0.3), 0.02, (0.1, -0.2, 1.0))]),
    ]


@pytest.mark.parametrize("index", range(5), ids=["point", "pose", "distance", "contact", "edge"])
def test_each_kind_matches_a_closed_form_at_the_truth(ur5, ur5_urdf, index):
    """At the true parameters, the model's reading equals what plain Pinocchio's pose gives."""
    kinematics = _kinematics(ur5, TRUTH)
    kinematics.set_parameters(to_si(TRUTH))
    plain = PlainUR5(ur5_urdf, TRUTH)
    measurement = _kinds()[index]
    rng = np.random.default_rng(index)
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        pose = plain.tool(q)
        o, R = pose.translation, pose.rotation
        kinematics.solve(q)
        if measurement.kind == "point":
            expected = o + R @ TARGET
            assert np.allclose(measurement.reading(kinematics), expected, atol=1e-12)
        elif measurement.kind == "pose":
            got = measurement.reading(kinematics)
            assert np.allclose(got[:3], o, atol=1e-12)
            assert np.allclose(pin.rpy.rpyToMatrix(*got[3:]), R, atol=1e-12)
        elif measurement.kind == "distance":
            u, n = -R[:, 2], np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
            t = np.dot(n, np.array([0.1, -0.2, -0.3]) - o) / np.dot(n, u)
            assert abs(measurement.reading(kinematics)[0] - t) < 1e-12
        elif measurement.kind == "contact":
            n = np.array([0.1, 0.0, 1.0]) / math.hypot(0.1, 1.0)
            tip = o + R @ np.array([0.03, 0.0, 0.05])
            assert abs(measurement.reading(kinematics)[0] - n @ (tip - np.array([0.0, 0.0, -0.2]))) < 1e-12
        else:
            axis = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
            c, u = np.array([0.3, 0.2, -0.3]), -R[:, 2]
            # the spot: solve o + tau u on the plane through c normal to the axis, by hand
            tau = np.dot(axis, c - o) / np.dot(axis, u)
            spot = o + tau * u
            radial = spot - c - axis * np.dot(axis, spot - c)
            assert abs(measurement.reading(kinematics, np.array([0.0]))[0] - (np.linalg.norm(radial) - 0.02)) < 1e-12


@pytest.mark.parametrize("index", range(5), ids=["point", "pose", "distance", "contact", "edge"])
def test_each_kind_jacobians_match_finite_differences(ur5, index):
    keys = (*TRUTH, "wrist_2_joint_rx_deg", "tool0_py_mm", "tool0_rz_deg", "elbow_joint_ry_deg")
    kinematics = _kinematics(ur5, keys)
    values = {**to_si(TRUTH), "wrist_2_joint_rx_deg": 0.01, "tool0_py_mm": 0.002, "tool0_rz_deg": -0.02, "elbow_joint_ry_deg": 0.015}
    measurement = _kinds()[index]
    rng = np.random.default_rng(10 + index)
    q = rng.uniform(-math.pi, math.pi, 6)
    kinematics.set_parameters(values)
    kinematics.solve(q)
    observed = np.zeros(len(measurement.columns)) if measurement.kind != "pose" else measurement.reading(kinematics) + 0.01
    exact = measurement.residual(kinematics, observed, keys)
    h = 1e-6
    for col, key in enumerate(keys):
        plus, minus = dict(values), dict(values)
        plus[key] += h
        minus[key] -= h
        kinematics.set_parameters(plus)
        kinematics.solve(q)
        r_plus = measurement.residual(kinematics, observed, ()).value
        kinematics.set_parameters(minus)
        kinematics.solve(q)
        r_minus = measurement.residual(kinematics, observed, ()).value
        assert np.allclose((r_plus - r_minus) / (2 * h), exact.d_parameters[:, col], atol=1e-7), key
    kinematics.set_parameters(values)
    for joint in range(6):
        dq = np.zeros(6)
        dq[joint] = h
        kinematics.solve(q + dq)
        r_plus = measurement.residual(kinematics, observed, ()).value
        kinematics.solve(q - dq)
        r_minus = measurement.residual(kinematics, observed, ()).value
        assert np.allclose((r_plus - r_minus) / (2 * h), exact.d_actuated[:, joint], atol=1e-7), JOINTS[joint]


# ------------------------------------------------------------------ the fit
def _tracker_data(urdf, truth, n=50, noise=0.0, seed=0, target=TARGET):
    plain = PlainUR5(urdf, truth)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 6))
    points = np.array([plain.tool(row).act(target) for row in q]) + rng.normal(0.0, noise, (n, 3))
    return q, points


def _camera_data(urdf, truth, n=40, seed=0):
    plain = PlainUR5(urdf, truth)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 6))
    poses = [plain.tool(row) for row in q]
    return q, np.array([[*p.translation, *pin.rpy.matrixToRpy(p.rotation)] for p in poses])


def _probe_data(urdf, truth, tip, height, n=40, seed=0):
    from scipy.optimize import brentq

    plain = PlainUR5(urdf, truth)
    rng = np.random.default_rng(seed)
    rows = []
    while len(rows) < n:
        q = rng.uniform(-math.pi, math.pi, 6)

        def gap(lift, q=q):
            r = q.copy()
            r[1] = lift
            return plain.tool(r).act(tip)[2] - height

        grid = np.linspace(-math.pi, 0.0, 48)
        values = [gap(a) for a in grid]
        roots = [k for k in range(47) if values[k] * values[k + 1] < 0.0]
        if roots:
            q[1] = brentq(gap, grid[roots[0]], grid[roots[0] + 1], xtol=1e-15, rtol=1e-15)
            rows.append(q)
    return np.array(rows)


def _solve(robot, keys, data, known=None):
    kinematics = _kinematics(robot, (*keys, *(known or {})))
    problem = CalibrationProblem(kinematics, data, keys, to_si(known or {}), {}, {})
    return problem, problem.solve()


def test_noise_free_point_pose_contact_recover_the_truth(ur5, ur5_urdf):
    q, points = _tracker_data(ur5_urdf, TRUTH)
    _, solution = _solve(ur5, OBSERVABLE_BY_POINTS, [_data(PointMeasurement("tracker", "tool0", TARGET, noise_mm=0.01), q, points)])
    for key in OBSERVABLE_BY_POINTS:
        assert solution.parameters[key] == pytest.approx(TRUTH[key], abs=1e-8), key

    q, poses = _camera_data(ur5_urdf, TRUTH)
    _, solution = _solve(ur5, OBSERVABLE_BY_POINTS, [_data(PoseMeasurement("camera", "tool0", noise_mm=0.05, noise_deg=0.02), q, poses)])
    for key in OBSERVABLE_BY_POINTS:
        assert solution.parameters[key] == pytest.approx(TRUTH[key], abs=1e-8), key

    tip = np.array([0.03, 0.0, 0.05])
    q = _probe_data(ur5_urdf, TRUTH, tip, -0.2)
    keys = ("d_z_mm", "delta_x_deg", "delta_y_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg",
            "wrist_1_joint_off_deg", "wrist_2_joint_off_deg", "wrist_3_joint_off_deg")
    known = {k: v for k, v in TRUTH.items() if k not in keys}
    probe = ContactMeasurement("probe", "tool0", tip, (0.0, 0.0, -0.2), (0.0, 0.0, 1.0), noise_mm=0.005)
    _, solution = _solve(ur5, keys, [_data(probe, q, np.zeros((len(q), 0)))], known)
    for key in keys:
        assert solution.parameters[key] == pytest.approx(TRUTH[key], abs=1e-8), key


PROBE_TIP = np.array([0.03, 0.0, 0.05])
PROBE_KEYS = ("d_z_mm", "delta_x_deg", "delta_y_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg",
              "wrist_1_joint_off_deg", "wrist_2_joint_off_deg", "wrist_3_joint_off_deg")


def _plain_values(urdf, truth, kind, q):
    """What plain Pinocchio says each kind measures at the recorded readings q (no noise); a
    pose's orientation as its rotation vector from the true robot's, in the tool frame (where
    the camera's noise is drawn)."""
    plain, reference = PlainUR5(urdf, truth), PlainUR5(urdf, TRUTH)
    out = []
    for row in q:
        pose = plain.tool(row)
        if kind == "point":
            out.append(pose.act(TARGET))
        elif kind == "pose":
            out.append(np.concatenate([pose.translation, pin.log3(reference.tool(row).rotation.T @ pose.rotation)]))
        else:
            out.append([pose.act(PROBE_TIP)[2] + 0.2])
    return np.array(out)


def _crb(urdf, keys, q, sigmas, kind="point"):
    """sqrt diag (J^T J)^-1, J by central differences of the plain-Pinocchio model (key units)."""
    columns = []
    for key in keys:
        h = 1e-4
        plus = _plain_values(urdf, {**TRUTH, key: TRUTH.get(key, 0.0) + h}, kind, q)
        minus = _plain_values(urdf, {**TRUTH, key: TRUTH.get(key, 0.0) - h}, kind, q)
        columns.append(((plus - minus) / (2 * h) / sigmas).reshape(-1))
    jacobian = np.array(columns).T
    return np.sqrt(np.diag(np.linalg.inv(jacobian.T @ jacobian)))


def _noisy(urdf, kind, rng, q=None):
    """One noisy data set: (measurement, q, observed, sigmas per component, keys, known)."""
    plain = PlainUR5(urdf, TRUTH)
    if kind == "point":
        q = rng.uniform(-math.pi, math.pi, (50, 6)) if q is None else q
        exact = _plain_values(urdf, TRUTH, kind, q)
        return (PointMeasurement("tracker", "tool0", TARGET, noise_mm=0.01), q,
                exact + rng.normal(0.0, 1e-5, exact.shape), np.full(3, 1e-5), OBSERVABLE_BY_POINTS, {})
    if kind == "pose":
        q = rng.uniform(-math.pi, math.pi, (40, 6)) if q is None else q
        observed = []
        for row in q:
            pose = plain.tool(row)
            rotation = pose.rotation @ pin.exp3(rng.normal(0.0, math.radians(0.02), 3))
            observed.append([*(pose.translation + rng.normal(0.0, 5e-5, 3)), *pin.rpy.matrixToRpy(rotation)])
        sigmas = np.array([5e-5] * 3 + [math.radians(0.02)] * 3)
        return (PoseMeasurement("camera", "tool0", noise_mm=0.05, noise_deg=0.02), q, np.array(observed), sigmas,
                OBSERVABLE_BY_POINTS, {})
    q = _probe_data(urdf, TRUTH, PROBE_TIP, -0.2, seed=int(rng.integers(1 << 30))) if q is None else q
    # a trigger error e along the normal: the probe fires with the tip e off the plane, i.e. the
    # recorded lift reading moves by e over the tip's vertical speed (to first order)
    noisy = []
    for row in q:
        up, down = row.copy(), row.copy()
        up[1] += 1e-7
        down[1] -= 1e-7
        speed = (plain.tool(up).act(PROBE_TIP)[2] - plain.tool(down).act(PROBE_TIP)[2]) / 2e-7
        shifted = row.copy()
        shifted[1] += rng.normal(0.0, 5e-6) / speed
        noisy.append(shifted)
    known = {k: v for k, v in TRUTH.items() if k not in PROBE_KEYS}
    probe = ContactMeasurement("probe", "tool0", PROBE_TIP, (0.0, 0.0, -0.2), (0.0, 0.0, 1.0), noise_mm=0.005)
    return probe, np.array(noisy), np.zeros((len(q), 0)), np.array([5e-6]), PROBE_KEYS, known


@pytest.mark.parametrize("kind", ["point", "pose", "contact"])
def test_noisy_fit_is_within_three_sigma_of_the_bound(ur5, ur5_urdf, kind):
    rng = np.random.default_rng({"point": 3, "pose": 4, "contact": 5}[kind])
    measurement, q, observed, sigmas, keys, known = _noisy(ur5_urdf, kind, rng)
    _, solution = _solve(ur5, keys, [_data(measurement, q, observed)], known)
    bound = _crb(ur5_urdf, keys, q, sigmas, kind)
    for key, b in zip(keys, bound):
        assert solution.std[key] == pytest.approx(b, rel=0.05), key  # the stated noise: std = bound
        assert abs(solution.parameters[key] - TRUTH[key]) < 3.5 * b, key
    assert 1e-3 < solution.fit.chi_square_p < 0.999
    assert not solution.fit.misfit


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["point", "pose", "contact"])
def test_reported_std_matches_the_monte_carlo_spread(ur5, ur5_urdf, kind):
    """With known noise, 100 seeded trials on fixed poses: spread / reported std within 20 %
    (the ratio's sampling error is 1/sqrt(2 x 100) = 7 %: 3 sigma)."""
    rng = np.random.default_rng(17)
    q0 = _probe_data(ur5_urdf, TRUTH, PROBE_TIP, -0.2, seed=9) if kind == "contact" else rng.uniform(-math.pi, math.pi, (50, 6))
    measurement, _, _, _, keys, known = _noisy(ur5_urdf, kind, rng, q=q0)
    kinematics = _kinematics(ur5, (*keys, *known))
    estimates, reported = [], None
    for _ in range(100):
        _, q, observed, _, _, _ = _noisy(ur5_urdf, kind, rng, q=q0)
        problem = CalibrationProblem(kinematics, [_data(measurement, q, observed)], keys, to_si(known), {}, {})
        solution = problem.solve()
        estimates.append([solution.parameters[k] for k in keys])
        reported = np.array([solution.std[k] for k in keys])
    spread = np.std(np.array(estimates), axis=0, ddof=1)
    assert np.all(np.abs(spread / reported - 1.0) < 0.2), dict(zip(keys, spread / reported))


def test_unobservable_offsets_are_named_together(ur5, ur5_urdf):
    on_axis = np.array([0.0, 0.0, 0.10])  # on the wrist-3 axis: its offset moves nothing
    truth = {k: v for k, v in TRUTH.items() if not k.endswith("_pz_mm")}
    q, points = _tracker_data(ur5_urdf, truth, target=on_axis)
    keys = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg", *(f"{j}_off_deg" for j in JOINTS))
    kinematics = _kinematics(ur5, keys)
    problem = CalibrationProblem(kinematics, [_data(PointMeasurement("t", "tool0", on_axis, noise_mm=0.01), q, points)], keys, {}, {}, {})
    with pytest.raises(UnobservableError) as caught:
        problem.solve()
    message = str(caught.value)
    assert "\n" not in message
    assert "shoulder_pan_joint_off_deg cannot be separated from +1 delta_z_deg" in message
    assert "wrist_3_joint_off_deg has no effect" in message
    assert "drop shoulder_pan_joint_off_deg, wrist_3_joint_off_deg" in message
    dropped = {c.key: c.absorbed_by for c in caught.value.report.dropped}
    assert dropped["shoulder_pan_joint_off_deg"] == pytest.approx({"delta_z_deg": 1.0}, abs=1e-6)
    # the null directions really are null: J n = 0
    _, jacobian = problem.evaluate(np.zeros(len(keys)))
    scaled = jacobian * np.array([unit_scale(k) for k in keys])
    assert np.abs(scaled @ caught.value.report.null_space).max() < 1e-9 * np.abs(scaled).max()

    solution = problem.solve(drop_unobservable=True)
    assert {c.key for c in solution.dropped} == {"shoulder_pan_joint_off_deg", "wrist_3_joint_off_deg"}
    # the base yaw took the shoulder pan's offset: their sum is what the data see
    assert solution.parameters["delta_z_deg"] == pytest.approx(TRUTH["delta_z_deg"], abs=1e-8)
    assert solution.parameters["elbow_joint_off_deg"] == pytest.approx(TRUTH["elbow_joint_off_deg"], abs=1e-8)


def test_a_wrong_target_position_is_a_misfit(ur5, ur5_urdf):
    q, points = _tracker_data(ur5_urdf, TRUTH, noise=1e-5, seed=5)
    wrong = TARGET + np.array([0.0, 0.0, 0.001])  # point_mm off by 1 mm along the tool axis
    keys = OBSERVABLE_BY_POINTS
    kinematics = _kinematics(ur5, keys)
    data = [_data(PointMeasurement("tracker", "tool0", wrong, noise_mm=0.01), q, points)]
    solution = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve()
    assert solution.misfit  # the stated 0.01 mm is rejected, the estimate used
    assert any(w.startswith("misfit") for w in solution.warnings)


def test_a_prior_holds_a_weak_key_and_shows_as_such(ur5, ur5_urdf):
    """A prior is one residual (x - value) / std: against a fit without it, by hand."""
    sigma = 1e-5
    q, points = _tracker_data(ur5_urdf, TRUTH, n=12, noise=sigma, seed=11)
    keys = OBSERVABLE_BY_POINTS
    kinematics = _kinematics(ur5, keys)
    data = [_data(PointMeasurement("tracker", "tool0", TARGET, noise_mm=0.01), q, points)]
    free = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve()
    prior = {"elbow_joint_pz_mm": (0.6e-3, 0.001e-3)}
    held = CalibrationProblem(kinematics, data, keys, {}, prior, {}).solve()
    assert held.parameters["elbow_joint_pz_mm"] == pytest.approx(0.6, abs=3e-3)
    assert held.std["elbow_joint_pz_mm"] < 0.0011
    assert free.std["elbow_joint_pz_mm"] > 3 * held.std["elbow_joint_pz_mm"]
    assert held.to_json()["priors"]["elbow_joint_pz_mm"]["std"] == pytest.approx(0.001)


def test_batched_derivatives_equal_one_solve_at_a_time_through_the_loops():
    """The Delta 4 (three point loops): the batched pass against solve + frame_derivatives per row."""
    from delta_pin.robots import DELTA_CALIBRATION_KEYS, SENSOR_KEYS

    robot = load_robot("delta4")
    keys = (*DELTA_CALIBRATION_KEYS, *SENSOR_KEYS, "arm1_length_mm", "forearm2_length_mm")
    kinematics = _kinematics(robot, keys)
    kinematics.set_parameters(to_si({"d_z_mm": 1.0, "theta2_off_deg": 0.5, "sensor_delta_x_deg": 0.2, "arm1_length_mm": 0.3}))
    rng = np.random.default_rng(3)
    readings = np.column_stack([rng.uniform(-0.2, 0.5, (12, 3)), rng.uniform(-3.0, 3.0, 12)])
    batch = kinematics.frame_derivatives_many("laser", readings, keys)
    batch_again = kinematics.frame_derivatives_many("laser", readings, keys)  # warm-started rows
    for row, reading in enumerate(readings):
        kinematics.solve(reading, warm_start=False)
        single = kinematics.frame_derivatives("laser", keys)
        for got in (batch[row], batch_again[row]):
            assert np.allclose(got.position, single.position, atol=1e-12)
            assert np.allclose(got.d_position_d_parameters, single.d_position_d_parameters, atol=1e-9)
            assert np.allclose(got.d_rotation_d_parameters, single.d_rotation_d_parameters, atol=1e-9)
            assert np.allclose(got.d_position_d_actuated, single.d_position_d_actuated, atol=1e-9)
