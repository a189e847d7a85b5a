"""Nothing in the plane stage is Delta-specific: it calibrates a UR5 (example-robot-data) too.

A laser is mounted on the UR5's tool, looking along the tool's axis; the robot looks down at a
horizontal plane from random configurations. From the distances alone, the base tilt and height
and the offsets of the joints that move the ray's height or direction are identified exactly
(noise-free). The offset of the base joint (about the vertical) and of the last joint (about the
ray itself) change no reading: including either must be refused as rank-deficient.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import (
    ClosedChainKinematics,
    ParameterSet,
    base_parameters,
    joint_offset,
    placement_parameters,
    to_si,
)
from delta_pin.robots import SENSOR_KEYS, load_robot
from identification.delta4.laser import LaserSensor, plane_distance
from identification.delta4.plane_stage import PlaneStage, PlaneVisitData
from identification.errors import SolverError

PLANE_HEIGHT = -0.3  # [m], below the UR5's base
SENSOR = LaserSensor(range=(0.0, 2.0))
OBSERVABLE = ("delta_x_deg", "delta_y_deg", "d_z_mm", "q2_off_deg", "q3_off_deg", "q4_off_deg", "q5_off_deg")
TRUTH = {
    "delta_x_deg": 0.7, "delta_y_deg": -1.1, "d_z_mm": 2.0,
    "q1_off_deg": 0.9, "q2_off_deg": 0.5, "q3_off_deg": -0.8, "q4_off_deg": 1.2,
    "q5_off_deg": -0.6, "q6_off_deg": -1.5,
    # the rest of the base placement: invisible to a horizontal plane, held at their true values
    "d_x_mm": 3.0, "d_y_mm": -2.0, "delta_z_deg": 2.0,
}


@pytest.fixture(scope="module")
def ur5(ur5_urdf):
    robot = load_robot(ur5_urdf, free_flyer=True)
    model = robot.model
    tool = robot.frame_id("tool0")
    # the ray (the laser frame's -z) along the tool's +z, 50 mm out
    placement = model.frames[tool].placement * pin.SE3(pin.utils.rotate("x", np.pi), np.array([0.0, 0.0, 0.05]))
    model.addFrame(pin.Frame("laser", model.frames[tool].parentJoint, tool, placement, pin.FrameType.OP_FRAME))
    offsets = tuple(joint_offset(robot, f"q{i + 1}_off_deg", joint) for i, joint in enumerate(robot.actuated_joints))
    params = ParameterSet(base_parameters() + offsets + placement_parameters("frame", "laser", SENSOR_KEYS))
    return robot, ClosedChainKinematics(robot, params)


@pytest.fixture(scope="module")
def visits(ur5):
    """Readings of the true robot from 40 random configurations that look down (within ~37 deg)."""
    robot, kinematics = ur5
    assert len(robot.actuated_joints) == 6
    looking_down = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
    rng = np.random.default_rng(5)
    kinematics.set_parameters({})
    configurations = []
    while len(configurations) < 40:
        q = looking_down + rng.uniform(-0.5, 0.5, 6)
        q[0] = rng.uniform(-np.pi, np.pi)
        if -kinematics.frame_placement("laser", q).rotation[2, 2] < -0.8:
            configurations.append(q)
    kinematics.set_parameters(to_si(TRUTH))
    readings = []
    for i, q in enumerate(configurations):
        reading = plane_distance(kinematics, SENSOR, PLANE_HEIGHT, q, ())
        # the closed form of a ray hitting z = h, from the true frame
        pose = kinematics.frame_placement("laser", q)
        u = -pose.rotation[:, 2]
        assert reading.value == pytest.approx((PLANE_HEIGHT - pose.translation[2]) / u[2], abs=1e-12)
        readings.append(PlaneVisitData(i, q, reading.value, 0.0, 1))
    heights = [kinematics.frame_placement("laser", q).translation[2] for q in configurations]
    assert np.ptp(heights) > 0.2  # the poses span a range of heights above the plane
    return readings


def _stage(kinematics, visits, keys):
    fixed = {k: v for k, v in to_si(TRUTH).items() if k not in keys}
    return PlaneStage(kinematics, visits, PLANE_HEIGHT, keys, fixed, SENSOR, combine="separate")


def test_ur5_base_tilt_height_and_offsets_recovered(ur5, visits):
    _, kinematics = ur5
    result = _stage(kinematics, visits, OBSERVABLE).solve()
    for key in OBSERVABLE:
        assert result.estimates[key] == pytest.approx(TRUTH[key], abs=1e-6), key
    assert result.residual_rms < 1e-9


@pytest.mark.parametrize("key", ["q1_off_deg", "q6_off_deg"])
def test_ur5_unobservable_offset_is_refused(ur5, visits, key):
    _, kinematics = ur5
    with pytest.raises(SolverError, match=f"rank-deficient.*{key}"):
        _stage(kinematics, visits, (*OBSERVABLE, key)).solve()


# ---- what docs/parameters.md and docs/file_formats.md say of a serial robot ---------------------


def _rotation_written_out(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    x = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    z = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return z @ y @ x


def test_the_base_keys_turn_the_robot_about_the_base_origin_not_the_worlds(ur5_urdf):
    """docs/parameters.md: ``p_w = b0 + d + R p_b`` with ``R = Rz Ry Rx`` about world-parallel axes."""
    robot = load_robot(ur5_urdf, free_flyer=True)
    b0 = np.array([0.4, -0.3, 0.2])  # a base away from the world origin: the two pivots differ
    kinematics = ClosedChainKinematics(robot, ParameterSet(base_parameters()), base_position=b0)
    readings = np.radians([[10.0, -80.0, 90.0, -30.0, 80.0, 10.0], [-40.0, -60.0, 70.0, 20.0, -30.0, 90.0]])
    nominal = np.array([kinematics.frame_placement("tool0", q).translation for q in readings])
    errors = {"d_x_mm": 4.0, "d_y_mm": -3.0, "d_z_mm": 2.0, "delta_x_deg": 3.0, "delta_y_deg": -5.0, "delta_z_deg": 30.0}
    kinematics.set_parameters(to_si(errors))
    rotation = _rotation_written_out(*np.radians([errors["delta_x_deg"], errors["delta_y_deg"], errors["delta_z_deg"]]))
    d = np.array([errors["d_x_mm"], errors["d_y_mm"], errors["d_z_mm"]]) * 1e-3
    expected = b0 + d + (nominal - b0) @ rotation.T
    moved = np.array([kinematics.frame_placement("tool0", q).translation for q in readings])
    np.testing.assert_allclose(moved, expected, atol=1e-12)
    batch, _ = kinematics.frame_placements_many("tool0", readings)  # the batched evaluation too
    np.testing.assert_allclose(batch, expected, atol=1e-12)
    # about the world origin instead, the tool would be centimetres away
    assert np.abs(d + nominal @ rotation.T - expected).max() > 0.1


def test_a_serial_urdf_declares_the_joints_the_controller_logs_and_the_others_stay_at_zero(ur5_urdf, tmp_path):
    """docs/file_formats.md: ``<actuated_joint>`` on a robot without loops; the other joints are passive."""
    text = ur5_urdf.read_text()
    logged = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint")
    declared = "".join(f'<actuated_joint name="{name}"/>' for name in logged)
    (tmp_path / "ur5.urdf").write_text(text.replace("</robot>", declared + "</robot>"))
    robot = load_robot(tmp_path / "ur5.urdf", free_flyer=True)
    assert robot.actuated_joints == logged
    kinematics = ClosedChainKinematics(robot)
    plain = pin.buildModelFromUrdf(str(ur5_urdf))
    data = plain.createData()
    readings = np.radians([25.0, -70.0, 80.0, -40.0, 60.0])
    q = np.zeros(plain.nq)
    for name, value in zip(logged, readings):
        q[plain.joints[plain.getJointId(name)].idx_q] = value
    pin.framesForwardKinematics(plain, data, q)  # wrist_3_joint at 0
    np.testing.assert_allclose(kinematics.frame_placement("tool0", readings).translation,
                               data.oMf[plain.getFrameId("tool0")].translation, atol=1e-10)
