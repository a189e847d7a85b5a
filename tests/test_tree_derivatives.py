"""A tree's frame in one walk down its chain against plain Pinocchio, finite differences and the general path.

On a robot without loops, ``frame_derivatives_many`` and ``frame_placements_many`` run
:class:`~delta_pin.tree_derivatives.TreeFrameDerivatives`: the frame's chain walked for all rows at
once and every derivative column from the joints' motion matrices. Checked here on robots whose
placements the parameters moved at random (every geometry key at a random value): the UR5 of
example-robot-data with and without a free-flyer base (its tool, and a frame half-way along whose
derivatives by the keys after it are nil), and a small arm with an oblique revolute
axis, an aligned and an oblique prismatic joint. Closed chains keep the general path.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import (
    CalibrationParameter,
    ClosedChainKinematics,
    ParameterSet,
    RowError,
    expand_keys,
    robot_parameter,
    robot_parameters,
)
from delta_pin.robots import load_robot

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

_SLIDER = """<?xml version="1.0"?>
<robot name="slider">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/><link name="tool"/>
  <joint name="turn" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 0 0.2" rpy="0.1 -0.2 0.3"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.3 0" rpy="0 0.4 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="slant" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.05 0 0.1" rpy="0.2 0 0"/><axis xyz="0 -0.6 0.8"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="wrist" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0 0 0.15" rpy="0 0 0.5"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="l4"/><child link="tool"/>
    <origin xyz="0.02 -0.01 0.08" rpy="0.3 0.1 -0.2"/></joint>
</robot>
"""
_SLIDER_KEYS = ("slide_off_mm", "slant_off_mm", "wrist_off_deg", "tool_px_mm", "tool_ry_deg", "tool_rz_deg")


def _slider(folder, free_flyer: bool):
    path = folder / "slider.urdf"
    path.write_text(_SLIDER)
    return load_robot(path, free_flyer=free_flyer)


def _cases(ur5_urdf, folder):
    """(label, robot, frame, keys) with every geometry key; the UR5 with a key that moves two placements."""
    for free_flyer in (True, False):
        robot = load_robot(ur5_urdf, free_flyer=free_flyer)
        keys = expand_keys(robot, ("base", "offsets", "geometry") if free_flyer else ("offsets", "geometry"))
        parameters = [robot_parameter(robot, key) for key in keys]
        # a key of two placements (both ends' lengths at once): their effects add in one column
        parameters.append(CalibrationParameter("both_pz_mm", "joint", "elbow_joint", (0.0, 0.0, 1e-3, 0.0, 0.0, 0.0),
                                               more=(("joint", "wrist_2_joint", (0.0, 1e-3, 0.0, 0.0, 0.0, 0.0)),)))
        yield f"ur5 free flyer {free_flyer}", robot, "tool0", ParameterSet(parameters)
        if free_flyer:  # a frame half-way: the keys and readings after it move nothing, the base's do
            yield "ur5 free flyer, forearm", robot, "forearm_link", ParameterSet(parameters)
        robot = _slider(folder, free_flyer)
        keys = expand_keys(robot, (("base",) if free_flyer else ()) + ("geometry",) + _SLIDER_KEYS)
        yield f"slider free flyer {free_flyer}", robot, "tool", robot_parameters(robot, keys)


def _moved(kinematics: ClosedChainKinematics, rng) -> dict[str, float]:
    """Every key at a random value of a few mm or tenths of a degree (SI), applied."""
    values = {key: float(rng.normal(0.0, 3e-3)) for key in kinematics.parameters.keys}
    kinematics.set_parameters(values)
    return values


def _readings(kinematics: ClosedChainKinematics, rng, rows: int) -> np.ndarray:
    return rng.uniform(-1.5, 1.5, (rows, len(kinematics.actuated_joints))) * 0.5


def test_tree_path_equals_pinocchio(ur5_urdf, tmp_path):
    rng = np.random.default_rng(3)
    for label, robot, frame, parameters in _cases(ur5_urdf, tmp_path):
        kinematics = ClosedChainKinematics(robot, parameters)
        _moved(kinematics, rng)
        readings = _readings(kinematics, rng, 7)
        batch = kinematics.frame_derivatives_many(frame, readings)
        positions, rotations = kinematics.frame_placements_many(frame, readings)
        model, data = kinematics.model, kinematics.model.createData()
        fid = model.getFrameId(frame)
        act_v = [model.joints[j].idx_v for j in kinematics.actuated_joint_ids]
        for row, reading in enumerate(readings):
            q = kinematics.home.copy()
            if robot.free_flyer:
                q[:7] = pin.SE3ToXYZQUAT(kinematics.base_placement())
            q[[model.joints[j].idx_q for j in kinematics.actuated_joint_ids]] = reading
            pin.computeJointJacobians(model, data, q)
            placement = pin.updateFramePlacement(model, data, fid)
            jacobian = pin.getFrameJacobian(model, data, fid, _LWA)[:, act_v]
            assert np.allclose(batch.position[row], placement.translation, rtol=0, atol=1e-14), label
            assert np.allclose(batch.rotation[row], placement.rotation, rtol=0, atol=1e-14), label
            assert np.array_equal(positions[row], batch.position[row]), label
            assert np.array_equal(rotations[row], batch.rotation[row]), label
            assert np.allclose(batch.d_position_d_actuated[row], jacobian[:3], rtol=0, atol=1e-14), label
            assert np.allclose(batch.d_rotation_d_actuated[row], jacobian[3:], rtol=0, atol=1e-14), label


def test_tree_path_equals_finite_differences(ur5_urdf, tmp_path):
    rng = np.random.default_rng(4)
    step = 1e-6  # [m] or [rad]
    for label, robot, frame, parameters in _cases(ur5_urdf, tmp_path):
        kinematics = ClosedChainKinematics(robot, parameters)
        values = _moved(kinematics, rng)
        readings = _readings(kinematics, rng, 5)
        batch = kinematics.frame_derivatives_many(frame, readings)
        for k, key in enumerate(batch.keys):
            ends = []
            for sign in (1.0, -1.0):
                kinematics.set_parameters({**values, key: values[key] + sign * step})
                ends.append(kinematics.frame_placements_many(frame, readings))
            (p_plus, r_plus), (p_minus, r_minus) = ends
            dp = (p_plus - p_minus) / (2 * step)
            dw = np.array([pin.log3(a @ b.T) for a, b in zip(r_plus, r_minus)]) / (2 * step)
            assert np.allclose(batch.d_position_d_parameters[..., k], dp, rtol=0, atol=1e-8), (label, key)
            assert np.allclose(batch.d_rotation_d_parameters[..., k], dw, rtol=0, atol=1e-8), (label, key)
        kinematics.set_parameters(values)
        for k in range(len(kinematics.actuated_joints)):
            ends = []
            for sign in (1.0, -1.0):
                moved = readings.copy()
                moved[:, k] += sign * step
                ends.append(kinematics.frame_placements_many(frame, moved))
            dp = (ends[0][0] - ends[1][0]) / (2 * step)
            assert np.allclose(batch.d_position_d_actuated[..., k], dp, rtol=0, atol=1e-8), (label, k)


def test_tree_path_equals_general_path(ur5_urdf, tmp_path):
    rng = np.random.default_rng(5)
    for label, robot, frame, parameters in _cases(ur5_urdf, tmp_path):
        kinematics = ClosedChainKinematics(robot, parameters)
        _moved(kinematics, rng)
        readings = _readings(kinematics, rng, 9)
        keys = kinematics.parameters.keys[::2]  # a subset, in another order than the placements'
        keys = keys[len(keys) // 2:] + keys[:len(keys) // 2]
        batch = kinematics.frame_derivatives_many(frame, readings, keys)
        # the general path of the batch evaluator, as closed chains take it
        fids, keys = kinematics._checked(frame, keys)
        affected = kinematics._affected(fids, keys)
        blocks = kinematics._batch.solve_together(kinematics, fids, affected[0], readings, derivatives=True)
        general = kinematics._stacked_derivatives(blocks[0], fids, keys, affected)
        for name in ("position", "rotation", "d_position_d_parameters", "d_rotation_d_parameters",
                     "d_position_d_actuated", "d_rotation_d_actuated"):
            assert np.allclose(getattr(batch, name), getattr(general, name), rtol=0, atol=1e-14), (label, name)


def test_closed_chains_and_bad_readings_keep_the_general_path(ur5_urdf):
    robot = load_robot("delta4")
    delta = ClosedChainKinematics(robot, robot_parameters(robot, ("base", "offsets")))
    frame = robot.model.frames[delta._anchor_list[0]].name
    fids, keys = delta._checked(frame, None)
    readings = np.tile(delta.home_readings, (3, 1))
    assert delta._on_tree(fids, keys, delta._affected(fids, keys), readings) is None
    robot = load_robot(ur5_urdf)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, ("offsets",)))
    readings = np.zeros((4, 6))
    readings[2, 1] = np.nan
    with pytest.raises(RowError) as caught:
        kinematics.frame_derivatives_many("tool0", readings)
    assert caught.value.row == 2
    empty = kinematics.frame_derivatives_many("tool0", np.zeros((0, 6)))
    assert empty.position.shape == (0, 3) and empty.d_position_d_parameters.shape == (0, 3, 6)
