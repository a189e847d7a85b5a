"""Calibration parameters: unit conversion and derivatives through the loops vs finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, ParameterSet, UnknownNameError, from_si, to_si
from delta_pin.robots import DELTA_CALIBRATION_KEYS, OFFSET_KEYS, delta_parameters, load_robot

READINGS = [
    np.radians([0.0, 0.0, 0.0, 0.0]),
    np.radians([25.0, 40.0, -10.0, 60.0]),
    np.radians([70.0, 5.0, 45.0, -150.0]),
]
STEP = 1e-5  # [m] or [rad]: central differences, error ~ STEP^2 against Newton's 1e-14


@pytest.fixture(scope="module")
def delta():
    robot = load_robot("delta4")
    kinematics = ClosedChainKinematics(robot, delta_parameters(robot), tolerance=1e-14)
    return kinematics


def test_unit_conversion_round_trips():
    values = {"d_x_mm": 1.5, "delta_y_deg": -0.25, "scale": 2.0}
    si = to_si(values)
    assert si["d_x_mm"] == pytest.approx(1.5e-3)
    assert si["delta_y_deg"] == pytest.approx(np.radians(-0.25))
    assert si["scale"] == 2.0
    assert from_si(si) == pytest.approx(values)


def test_unknown_parameter_lists_valid_keys(delta):
    with pytest.raises(UnknownNameError) as info:
        delta.set_parameters({"theta4_off_deg": 0.1})
    message = str(info.value)
    assert "theta4_off_deg" in message and "theta1_off_deg" in message and "\n" not in message
    with pytest.raises(UnknownNameError):
        delta.frame_derivatives("plate", ["nope"])
    with pytest.raises(UnknownNameError):
        ParameterSet(delta.parameters)["nope"]


def _pose(kinematics, frame, readings, values):
    kinematics.set_parameters(values)
    kinematics.solve(readings)
    return kinematics.frame_placement(frame)


@pytest.mark.parametrize("frame", ["plate", "laser"])
@pytest.mark.parametrize("at_errors", [False, True], ids=["nominal", "perturbed"])
def test_parameter_derivatives_match_central_differences(delta, frame, at_errors):
    keys = delta.parameters.keys
    rng = np.random.default_rng(1 if at_errors else 0)
    center = {key: rng.normal(0.0, 2e-3) for key in keys} if at_errors else {}
    for readings in READINGS:
        placement = _pose(delta, frame, readings, center)
        derivatives = delta.frame_derivatives(frame)
        assert derivatives.keys == keys
        np.testing.assert_allclose(derivatives.position, placement.translation, atol=0)
        for col, key in enumerate(keys):
            plus = _pose(delta, frame, readings, {**center, key: center.get(key, 0.0) + STEP})
            minus = _pose(delta, frame, readings, {**center, key: center.get(key, 0.0) - STEP})
            dp = (plus.translation - minus.translation) / (2 * STEP)
            dw = pin.log3(plus.rotation @ minus.rotation.T) / (2 * STEP)
            scale = max(1.0, float(np.max(np.abs(dp))))
            np.testing.assert_allclose(derivatives.d_position_d_parameters[:, col], dp,
                                       atol=1e-6 * scale, err_msg=f"{frame} {key}")
            np.testing.assert_allclose(derivatives.d_rotation_d_parameters[:, col], dw,
                                       atol=1e-6, err_msg=f"{frame} {key}")
    delta.set_parameters({})


@pytest.mark.parametrize("frame", ["plate", "laser"])
def test_actuated_derivatives_match_central_differences(delta, frame):
    delta.set_parameters({})
    for readings in READINGS:
        delta.solve(readings)
        derivatives = delta.frame_derivatives(frame, keys=())
        assert derivatives.d_position_d_parameters.shape == (3, 0)
        for col in range(len(readings)):
            step = np.zeros(len(readings))
            step[col] = STEP
            plus = _pose(delta, frame, readings + step, {})
            minus = _pose(delta, frame, readings - step, {})
            np.testing.assert_allclose(derivatives.d_position_d_actuated[:, col],
                                       (plus.translation - minus.translation) / (2 * STEP),
                                       atol=1e-6)
            np.testing.assert_allclose(derivatives.d_rotation_d_actuated[:, col],
                                       pin.log3(plus.rotation @ minus.rotation.T) / (2 * STEP),
                                       atol=1e-6)


def test_joint_offset_derivative_equals_reading_derivative(delta):
    delta.set_parameters({"theta2_off_deg": 0.01, "d_x_mm": 1e-3})
    for readings in READINGS:
        delta.solve(readings)
        for frame in ("plate", "laser"):
            derivatives = delta.frame_derivatives(frame, DELTA_CALIBRATION_KEYS)
            for i, key in enumerate(OFFSET_KEYS):
                col = DELTA_CALIBRATION_KEYS.index(key)
                np.testing.assert_allclose(derivatives.d_position_d_parameters[:, col],
                                           derivatives.d_position_d_actuated[:, i], atol=1e-12)
                np.testing.assert_allclose(derivatives.d_rotation_d_parameters[:, col],
                                           derivatives.d_rotation_d_actuated[:, i], atol=1e-12)
    delta.set_parameters({})


def test_plate_stays_parallel_to_the_base(delta):
    delta.set_parameters({"delta_x_deg": 0.02, "arm2_length_mm": 0.003})
    base = delta.base_placement().rotation
    for readings in READINGS:
        delta.solve(readings)
        np.testing.assert_allclose(delta.frame_placement("plate").rotation, base, atol=1e-12)
        assert np.max(np.abs(delta.frame_derivatives("plate", ["arm2_length_mm"])
                             .d_rotation_d_parameters)) < 1e-12
    delta.set_parameters({})
