"""The reference campaign of section 7c, noise-free: targets misplaced by an unknown amount are
registered by a first campaign, and a later campaign then recovers the robot's own errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import compensating_planner, model_kinematics, nominal_planner
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.reference_campaign import register_targets
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.delta4.target_frame import TargetFrame

SETUP = dataclasses.replace(
    paper_setup(), sensor_range=(0.0, 0.2),
    grid=dataclasses.replace(paper_setup().grid, knots=(4, 4), samples=1),
    sweep=dataclasses.replace(paper_setup().sweep, theta4=(0.0,)),
)
PIVOT = (0.0, 0.0, SETUP.plane_height)
NINE = (*PLANE_KEYS, *EDGE_KEYS)
#: Where the targets really are, unknown to the procedure.
TARGETS = TargetFrame.from_mm_deg(
    {"plane_d_x_mm": 1.0, "plane_d_y_mm": -2.0, "plane_d_z_mm": 0.5, "plane_delta_x_deg": 0.3,
     "plane_delta_y_deg": -0.4, "plane_delta_z_deg": 0.5}, PIVOT)


def _two_stages(robot_mm_deg):
    true = calibration_kinematics(campaign_robot(SETUP), SETUP)
    true.set_parameters(to_si(robot_mm_deg))
    fitted = model_kinematics(SETUP)
    sensor = LaserSensor(range=tuple(SETUP.sensor_range))
    rng = np.random.default_rng(0)
    plane = simulate_plane(true, SETUP, nominal_planner(SETUP), rng, NoiseModel(), sensor, targets=TARGETS)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage1 = PlaneStage(fitted, visits, SETUP.plane_height, PLANE_KEYS, {}, sensor).solve()
    edges = simulate_edges(true, SETUP, compensating_planner(SETUP, to_si(stage1.estimates)), rng, NoiseModel(),
                           sensor, targets=TARGETS)
    stage2 = EdgeStage(fitted, edges.cylinder, edges.joints, SETUP.cylinders, EDGE_KEYS,
                       to_si(stage1.estimates), sensor).solve()
    return {**stage1.estimates, **stage2.estimates}


def test_the_reference_campaign_registers_the_targets_and_the_next_one_finds_the_robot():
    # reference: the robot as installed (base nominal), its true offsets unknown
    reference_offsets = {"theta1_off_deg": 0.3, "theta2_off_deg": -0.2, "theta3_off_deg": 0.1}
    registration = register_targets(_two_stages(reference_offsets), SETUP.base_position, PIVOT)
    for point in ([0.2, 0.0, -0.61], [-0.1, 0.15, -0.65], [0.0, 0.0, 0.0]):
        assert np.allclose(registration.targets.to_targets(point), TARGETS.to_targets(point), atol=1e-9)
    assert registration.reference_offsets == pytest.approx(reference_offsets, abs=1e-7)
    # after maintenance and a move on the line: new base errors, offsets changed by a known amount
    change = {"delta_x_deg": 1.0, "delta_y_deg": -0.5, "d_z_mm": -1.0, "d_x_mm": 2.0, "d_y_mm": -5.0,
              "delta_z_deg": -1.0, "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0}
    robot = {k: change[k] + reference_offsets.get(k, 0.0) for k in NINE}
    identified = _two_stages(robot)
    recovered = registration.robot_errors(identified)
    for key in NINE:
        assert recovered[key] == pytest.approx(change[key], abs=1e-6), key
    # without the registration, the targets' misplacement sits in the base errors
    assert abs(identified["d_y_mm"] - change["d_y_mm"]) > 1.0
