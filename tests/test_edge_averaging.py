"""Section 5's averaging of the theta4 / theta4 + pi edge readings: the pairing and the mean, the
bound against the per-detection one, and noise-free fits with a roughly mounted sensor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import compensating_planner, edge_stage_bound, model_kinematics
from identification.delta4.edge_averaging import (
    average_edge_detections,
    averaged_edge_bound,
    averaged_edge_stage,
    pair_edge_detections,
)
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_edges
from identification.errors import InvalidValueError

TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
MOUNTING = {"sensor_d_x_mm": 0.5, "sensor_d_y_mm": -0.3, "sensor_delta_x_deg": 0.1}


def test_pairs_are_the_same_crossing_half_a_turn_apart_and_their_mean():
    cylinder = np.array([0, 0, 1, 0, 0, 1])
    joints = np.array([
        [0.1, 0.2, 0.3, 0.0], [0.4, 0.5, 0.6, 0.0], [0.7, 0.8, 0.9, 0.0],
        [0.3, 0.2, 0.1, math.pi], [0.6, 0.5, 0.2, math.pi], [0.9, 0.6, 0.9, -math.pi],
    ])
    assert pair_edge_detections(cylinder, joints) == [(0, 3), (1, 4), (2, 5)]
    index, averaged = average_edge_detections(cylinder, joints)
    assert index.tolist() == [0, 0, 1]
    assert np.allclose(averaged[:, :3], [[0.2, 0.2, 0.2], [0.5, 0.5, 0.4], [0.8, 0.7, 0.9]])
    assert np.allclose(averaged[:, 3], 0.0)
    with pytest.raises(InvalidValueError, match="cylinder 1"):
        pair_edge_detections(cylinder[:5], joints[:5])
    with pytest.raises(InvalidValueError, match="half a turn"):
        pair_edge_detections(cylinder, np.column_stack([joints[:, :3], [0, 0, 0, 1, 1, 1]]))


def test_averaging_leaves_the_bound_as_it_is():
    # with the sensor on the axis both detections of a pair are the same readings: two rows of
    # noise sigma carry exactly the information of their mean, of noise sigma / sqrt(2)
    setup = paper_setup()
    noise = NoiseModel(math.radians(0.1))
    per_detection = edge_stage_bound(setup, to_si(TRUTH), noise)
    averaged = averaged_edge_bound(setup, to_si(TRUTH), noise)
    assert averaged.n_observations * 2 == per_detection.n_observations
    for key in EDGE_KEYS:
        assert averaged.std[key] == pytest.approx(per_detection.std[key], rel=1e-9)


@pytest.fixture(scope="module")
def mounted_sensor_edges():
    setup = paper_setup()
    true = calibration_kinematics(campaign_robot(setup), setup)
    true.set_parameters(to_si({**TRUTH, **MOUNTING}))
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    edges = simulate_edges(true, setup, compensating_planner(setup, to_si(TRUTH)), np.random.default_rng(0),
                           NoiseModel(), sensor)
    return setup, edges, sensor


def test_averaging_cancels_a_lateral_mounting_error_before_the_fit(mounted_sensor_edges):
    setup, edges, sensor = mounted_sensor_edges
    kinematics = model_kinematics(setup)
    held = {k: v for k, v in to_si(TRUTH).items() if k in PLANE_KEYS}
    averaged = averaged_edge_stage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS,
                                   held, sensor).solve()
    per_detection = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS,
                              held, sensor).solve()
    first = edges.joints[:, 3] == 0.0
    alone = EdgeStage(kinematics, edges.cylinder[first], edges.joints[first], setup.cylinders, EDGE_KEYS,
                      held, sensor).solve()
    # theta4 alone: the lateral error goes into d_x, d_y (first order); averaging: second order
    assert alone.estimates["d_x_mm"] - TRUTH["d_x_mm"] == pytest.approx(MOUNTING["sensor_d_x_mm"], abs=0.05)
    for key in ("d_x_mm", "d_y_mm"):
        assert abs(averaged.estimates[key] - TRUTH[key]) < 0.01
        assert abs(averaged.estimates[key] - TRUTH[key]) <= abs(per_detection.estimates[key] - TRUTH[key])
    # the per-detection fit cancels it too, but keeps the +-d mismatch in its residuals
    assert averaged.residual_rms < per_detection.residual_rms / 10
