"""Closed-chain kinematics and IK against an independent closed form, Pinocchio and bad input."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pinocchio as pin
import pytest

from conftest import rot_x, rot_y, rot_z
from delta_pin import (
    ClosedChainKinematics,
    InvalidInputError,
    UnknownNameError,
    UnreachablePoseError,
    base_parameters,
    joint_offset,
    solve_inverse_kinematics,
)
from delta_pin.robots import DeltaGeometry, delta_closed_form_ik, delta_parameters, load_robot

AZIMUTHS = np.radians([0.0, 120.0, 240.0])
GRID = list(itertools.product(np.radians(np.linspace(-30.0, 80.0, 5)), repeat=3))
MOTORS = ("motor_1", "motor_2", "motor_3")


def three_sphere_plate(theta, base_r, arm, forearm, plate_r) -> np.ndarray:
    """Plate centre in the base frame: the lower intersection of three spheres.

    Sphere i is centred at elbow i shifted inwards by the plate radius, radius the forearm;
    every dimension per leg, in [m].
    """
    centres = []
    for t, phi, big_r, la, r in zip(theta, AZIMUTHS, base_r, arm, plate_r):
        radial = np.array([math.cos(phi), math.sin(phi), 0.0])
        elbow = (big_r + la * math.cos(t)) * radial + np.array([0.0, 0.0, -la * math.sin(t)])
        centres.append(elbow - r * radial)
    c1, c2, c3 = centres
    r1, r2, r3 = forearm
    ex = (c2 - c1) / np.linalg.norm(c2 - c1)
    i = ex @ (c3 - c1)
    ey = c3 - c1 - i * ex
    ey /= np.linalg.norm(ey)
    ez = np.cross(ex, ey)
    d = np.linalg.norm(c2 - c1)
    j = ey @ (c3 - c1)
    x = (r1**2 - r2**2 + d**2) / (2 * d)
    y = (r1**2 - r3**2 + i**2 + j**2) / (2 * j) - i * x / j
    z = math.sqrt(r1**2 - x**2 - y**2)
    both = [c1 + x * ex + y * ey + sign * z * ez for sign in (1.0, -1.0)]
    return min(both, key=lambda p: p[2])


NOMINAL_LEGS = dict(base_r=[0.2] * 3, arm=[0.3] * 3, forearm=[0.7] * 3, plate_r=[0.05] * 3)


@pytest.fixture(scope="module")
def delta():
    robot = load_robot("delta4")
    return ClosedChainKinematics(robot, delta_parameters(robot))


def test_plate_matches_three_spheres_nominal(delta):
    delta.set_parameters({})
    for theta in GRID:
        delta.solve([*theta, 0.0])
        expected = three_sphere_plate(theta, **NOMINAL_LEGS)
        np.testing.assert_allclose(delta.frame_placement("plate").translation, expected, atol=1e-9)


def test_plate_matches_three_spheres_with_joint_offsets(delta):
    offsets = np.radians([0.7, -1.1, 0.4])
    delta.set_parameters({f"theta{i + 1}_off_deg": offsets[i] for i in range(3)})
    for theta in GRID:
        delta.solve([*theta, 0.0])
        expected = three_sphere_plate(np.add(theta, offsets), **NOMINAL_LEGS)
        np.testing.assert_allclose(delta.frame_placement("plate").translation, expected, atol=1e-9)


def test_plate_and_laser_under_base_and_sensor_errors():
    robot = load_robot("delta4")
    base_position = np.array([0.1, -0.2, 1.5])
    kinematics = ClosedChainKinematics(robot, delta_parameters(robot), base_position=base_position)
    base = dict(d_x_mm=1.2, d_y_mm=-0.8, d_z_mm=2.0, delta_x_deg=0.3, delta_y_deg=-0.5,
                delta_z_deg=1.1)
    sensor = dict(sensor_d_x_mm=0.5, sensor_d_y_mm=-1.5, sensor_d_z_mm=0.9,
                  sensor_delta_x_deg=0.8, sensor_delta_y_deg=-0.6, sensor_delta_z_deg=2.0)
    values = {**base, **sensor}
    kinematics.set_parameters({k: v * (1e-3 if k.endswith("_mm") else math.pi / 180)
                               for k, v in values.items()})
    si = {k: v * (1e-3 if k.endswith("_mm") else math.pi / 180) for k, v in values.items()}
    r_world_base = rot_z(si["delta_z_deg"]) @ rot_y(si["delta_y_deg"]) @ rot_x(si["delta_x_deg"])
    t_world_base = base_position + [si["d_x_mm"], si["d_y_mm"], si["d_z_mm"]]
    d_sensor = np.array([si["sensor_d_x_mm"], si["sensor_d_y_mm"], si["sensor_d_z_mm"]])
    r_sensor = (rot_z(si["sensor_delta_z_deg"]) @ rot_y(si["sensor_delta_y_deg"])
                @ rot_x(si["sensor_delta_x_deg"]))
    for theta4, theta in itertools.product((0.0, 1.3), GRID[::3]):
        kinematics.solve([*theta, theta4])
        p_plate_in_base = three_sphere_plate(theta, **NOMINAL_LEGS)
        p_laser_in_base = p_plate_in_base + rot_z(theta4) @ (np.array([0, 0, -0.090]) + d_sensor)
        np.testing.assert_allclose(kinematics.frame_placement("plate").translation,
                                   r_world_base @ p_plate_in_base + t_world_base, atol=1e-9)
        laser = kinematics.frame_placement("laser")
        np.testing.assert_allclose(laser.translation,
                                   r_world_base @ p_laser_in_base + t_world_base, atol=1e-9)
        np.testing.assert_allclose(laser.rotation, r_world_base @ rot_z(theta4) @ r_sensor,
                                   atol=1e-12)


def test_plate_matches_three_spheres_with_per_leg_dimensions(delta):
    d_base = [1.5, -0.7, 0.3]
    d_arm = [-0.9, 1.2, 0.4]
    d_forearm = [2.0, -1.0, 0.6]
    d_plate = [0.5, 0.8, -1.3]
    values = {}
    for i in range(3):
        values[f"base{i + 1}_radius_mm"] = d_base[i] * 1e-3
        values[f"arm{i + 1}_length_mm"] = d_arm[i] * 1e-3
        values[f"forearm{i + 1}_length_mm"] = d_forearm[i] * 1e-3
        values[f"plate{i + 1}_radius_mm"] = d_plate[i] * 1e-3
    delta.set_parameters(values)
    legs = dict(
        base_r=0.2 + np.array(d_base) * 1e-3, arm=0.3 + np.array(d_arm) * 1e-3,
        forearm=0.7 + np.array(d_forearm) * 1e-3, plate_r=0.05 + np.array(d_plate) * 1e-3,
    )
    for theta in GRID:
        delta.solve([*theta, 0.0])
        np.testing.assert_allclose(delta.frame_placement("plate").translation,
                                   three_sphere_plate(theta, **legs), atol=1e-9)
    delta.set_parameters({})


def test_cold_and_warm_starts_agree(delta):
    delta.set_parameters({})
    for theta in GRID[::7]:
        warm = delta.solve([*theta, 0.2])
        cold = delta.solve([*theta, 0.2], warm_start=False)
        np.testing.assert_allclose(warm, cold, atol=1e-9)


def test_loop_residual_is_zero_after_solving(delta):
    delta.set_parameters({"theta2_off_deg": 0.01, "forearm1_length_mm": 0.002})
    for theta in GRID[::5]:
        q = delta.solve([*theta, 0.5])
        residual = delta.loop_residual(q)
        assert residual.shape == (9,)
        assert np.max(np.abs(residual)) < 1e-11
    delta.set_parameters({})


def test_fk_of_ik_is_the_target_numerical_and_closed_form(delta):
    delta.set_parameters({})
    rng = np.random.default_rng(3)
    for _ in range(10):
        target = np.array([*rng.uniform(-0.25, 0.25, 2), rng.uniform(-0.85, -0.55)])
        closed_form = delta_closed_form_ik(DeltaGeometry(), target)
        delta.solve([*closed_form, 0.0])
        np.testing.assert_allclose(delta.frame_placement("plate").translation, target, atol=1e-9)
        np.testing.assert_allclose(three_sphere_plate(closed_form, **NOMINAL_LEGS), target,
                                   atol=1e-12)
        readings = solve_inverse_kinematics(delta, "plate", target, [0.0, 0.0, 0.0, 0.4],
                                            joints=MOTORS)
        assert readings[3] == 0.4
        np.testing.assert_allclose(readings[:3], closed_form, atol=1e-9)
        delta.solve(readings)
        assert np.linalg.norm(delta.frame_placement("plate").translation - target) < 1e-11


def test_ik_of_the_laser_under_parameters():
    robot = load_robot("delta4")
    kinematics = ClosedChainKinematics(robot, delta_parameters(robot))
    kinematics.set_parameters({"delta_x_deg": 0.01, "d_z_mm": 0.003, "theta1_off_deg": -0.02,
                               "sensor_d_y_mm": 0.002})
    truth = np.radians([20.0, 35.0, 10.0, 70.0])
    kinematics.solve(truth)
    target = kinematics.frame_placement("laser").translation.copy()
    readings = solve_inverse_kinematics(kinematics, "laser", target, [0, 0, 0, truth[3]],
                                        joints=MOTORS)
    np.testing.assert_allclose(readings, truth, atol=1e-9)


def one_line(err: BaseException) -> str:
    message = str(err)
    assert message and "\n" not in message
    return message


def test_unknown_frame_lists_valid_names(delta):
    with pytest.raises(UnknownNameError) as info:
        delta.frame_placement("plat")
    assert "'plat'" in one_line(info.value) and "plate" in info.value.valid
    with pytest.raises(UnknownNameError):
        delta.frame_derivatives("no_such_frame")
    with pytest.raises(UnknownNameError):
        solve_inverse_kinematics(delta, "tcp", np.zeros(3), np.zeros(4))


def test_unknown_joint_lists_valid_names(delta):
    with pytest.raises(UnknownNameError) as info:
        solve_inverse_kinematics(delta, "plate", [0, 0, -0.6], np.zeros(4), joints=["motor_4"])
    assert "motor_4" in one_line(info.value) and "motor_1" in str(info.value)
    with pytest.raises(UnknownNameError) as info:
        delta.robot.joint_id("elbow_9")
    assert "elbow_a_1" in one_line(info.value)


def test_unreachable_readings_and_targets(delta):
    # Any readings assemble the nominal Delta (three 700 mm spheres about elbows less than
    # 800 mm apart always meet); a 1.7 m forearm holds the others' spheres inside its own.
    delta.set_parameters({"forearm1_length_mm": 1.0})
    with pytest.raises(UnreachablePoseError) as info:
        delta.solve(np.radians([100.0, 100.0, 100.0, 0.0]))
    assert "motor_1" in one_line(info.value)
    delta.set_parameters({})
    with pytest.raises(UnreachablePoseError) as info:
        solve_inverse_kinematics(delta, "plate", [2.0, 0.0, -0.6], np.zeros(4), joints=MOTORS)
    assert "plate" in one_line(info.value)
    with pytest.raises(UnreachablePoseError):
        delta_closed_form_ik(DeltaGeometry(), np.array([2.0, 0.0, -0.6]))
    # a failure leaves the solver usable
    delta.solve([0.1, 0.2, 0.3, 0.0])
    np.testing.assert_allclose(delta.frame_placement("plate").translation,
                               three_sphere_plate([0.1, 0.2, 0.3], **NOMINAL_LEGS), atol=1e-9)


def test_nan_is_invalid_input(delta):
    with pytest.raises(InvalidInputError) as info:
        delta.solve([math.nan, 0.0, 0.0, 0.0])
    assert "motor_1" in one_line(info.value)
    with pytest.raises(InvalidInputError):
        solve_inverse_kinematics(delta, "plate", [0.0, math.nan, -0.6], np.zeros(4))
    with pytest.raises(InvalidInputError):
        solve_inverse_kinematics(delta, "plate", [0.0, 0.0, -0.6], [0.0, math.inf, 0.0, 0.0])
    with pytest.raises(InvalidInputError):
        delta.set_parameters({"d_x_mm": math.nan})


# ----------------------------------------------------------------- a serial robot: the UR5
@pytest.fixture(scope="module")
def ur5(ur5_urdf):
    robot = load_robot(ur5_urdf, free_flyer=True)
    offsets = [joint_offset(robot, f"{name}_off_deg", name) for name in robot.actuated_joints]
    return ClosedChainKinematics(robot, [*base_parameters(), *offsets])


def test_ur5_fk_equals_plain_pinocchio(ur5, ur5_urdf):
    model = pin.buildModelFromUrdf(str(ur5_urdf))
    data = model.createData()
    tool = model.getFrameId("tool0")
    rng = np.random.default_rng(11)
    values = {"d_x_mm": 2e-3, "d_z_mm": -1e-3, "delta_y_deg": 0.02, "delta_z_deg": -0.03}
    r_world_base = rot_z(-0.03) @ rot_y(0.02)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, model.nq)
        pin.framesForwardKinematics(model, data, q)
        ur5.set_parameters({})
        placement = ur5.frame_placement("tool0", q)
        np.testing.assert_allclose(placement.homogeneous, data.oMf[tool].homogeneous, atol=1e-12)
        ur5.set_parameters(values)
        placement = ur5.frame_placement("tool0", q)
        np.testing.assert_allclose(placement.rotation, r_world_base @ data.oMf[tool].rotation,
                                   atol=1e-12)
        np.testing.assert_allclose(
            placement.translation,
            r_world_base @ data.oMf[tool].translation + [2e-3, 0.0, -1e-3], atol=1e-12,
        )
    ur5.set_parameters({})


def test_ur5_derivatives_by_offsets_and_base_match_finite_differences(ur5):
    rng = np.random.default_rng(5)
    keys = ur5.parameters.keys
    h = 1e-6
    for _ in range(3):
        q = rng.uniform(-2.0, 2.0, 6)
        center = {key: rng.normal(0.0, 0.01) for key in keys}
        ur5.set_parameters(center)
        ur5.solve(q)
        derivatives = ur5.frame_derivatives("tool0")
        for col, key in enumerate(keys):
            moved = []
            for sign in (1.0, -1.0):
                ur5.set_parameters({**center, key: center[key] + sign * h})
                moved.append(ur5.frame_placement("tool0", q))
            dp = (moved[0].translation - moved[1].translation) / (2 * h)
            dw = pin.log3(moved[0].rotation @ moved[1].rotation.T) / (2 * h)
            np.testing.assert_allclose(derivatives.d_position_d_parameters[:, col], dp, atol=1e-8,
                                       err_msg=key)
            np.testing.assert_allclose(derivatives.d_rotation_d_parameters[:, col], dw, atol=1e-8,
                                       err_msg=key)
        # an offset moves the tool exactly as its reading does
        for col, name in enumerate(ur5.actuated_joints):
            np.testing.assert_allclose(
                derivatives.d_position_d_parameters[:, keys.index(f"{name}_off_deg")],
                derivatives.d_position_d_actuated[:, col], atol=1e-12,
            )
    ur5.set_parameters({})


def test_ur5_ik(ur5):
    rng = np.random.default_rng(2)
    for _ in range(5):
        truth = rng.uniform(-2.0, 2.0, 6)
        target = ur5.frame_placement("tool0", truth).translation.copy()
        readings = solve_inverse_kinematics(ur5, "tool0", target, truth + rng.normal(0, 0.2, 6))
        assert np.linalg.norm(ur5.frame_placement("tool0", readings).translation - target) < 1e-11
    with pytest.raises(UnreachablePoseError) as info:
        solve_inverse_kinematics(ur5, "tool0", [2.0, 0.0, 0.0], np.zeros(6))
    one_line(info.value)
