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
