"""Errors on the plane and the cylinders, noise-free: simulated with the targets moved, identified
with the nominal targets, against the equivalent base errors written out here."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import compensating_planner, model_kinematics, nominal_planner
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.setup import Cylinder, paper_setup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.delta4.target_frame import TargetFrame
from identification.errors import InvalidValueError

SETUP = dataclasses.replace(
    paper_setup(), sensor_range=(0.0, 0.2),
    grid=dataclasses.replace(paper_setup().grid, knots=(4, 4), samples=1),
    sweep=dataclasses.replace(paper_setup().sweep, theta4=(0.0,)),
)
PIVOT = (0.0, 0.0, SETUP.plane_height)  # the turntable's centre: on the plane, below the base
BASE = ("d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg")
NINE = (*PLANE_KEYS, *EDGE_KEYS)


def _campaign(robot_mm_deg, plane_targets, cylinder_targets, simulated=SETUP):
    """Simulate with the targets where they are, identify both stages with the nominal ones."""
    true = calibration_kinematics(campaign_robot(SETUP), SETUP)
    true.set_parameters(to_si(robot_mm_deg))
    fitted = model_kinematics(SETUP)
    sensor = LaserSensor(range=tuple(SETUP.sensor_range))
    rng = np.random.default_rng(0)
    plane = simulate_plane(true, simulated, nominal_planner(SETUP), rng, NoiseModel(), sensor,
                           targets=plane_targets)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage1 = PlaneStage(fitted, visits, SETUP.plane_height, PLANE_KEYS, {}, sensor).solve()
    # the controller compensates what stage 1 found, as on the shop floor
    edges = simulate_edges(true, simulated, compensating_planner(SETUP, to_si(stage1.estimates)), rng,
                           NoiseModel(), sensor, targets=cylinder_targets)
    problem = EdgeStage(fitted, edges.cylinder, edges.joints, SETUP.cylinders, EDGE_KEYS,
                        to_si(stage1.estimates), sensor)
    stage2 = problem.solve()
    _campaign.last_edge_stage = problem
    return {**stage1.estimates, **stage2.estimates}, stage2.residual_rms


def _seen_base(targets_mm_deg, robot_mm_deg):
    """The base relative to the moved targets, T_P^-1 T_b, in the base keys (mm, deg)."""
    t = 1e-3 * np.array([targets_mm_deg.get(k, 0.0) for k in ("plane_d_x_mm", "plane_d_y_mm", "plane_d_z_mm")])
    r = pin.rpy.rpyToMatrix(*np.radians([targets_mm_deg.get(k, 0.0) for k in
                                         ("plane_delta_x_deg", "plane_delta_y_deg", "plane_delta_z_deg")]))
    c = np.array(PIVOT)
    targets = pin.SE3(np.eye(3), c + t) * pin.SE3(r, np.zeros(3)) * pin.SE3(np.eye(3), -c)
    base_r = pin.rpy.rpyToMatrix(*np.radians([robot_mm_deg.get(k, 0.0) for k in BASE[3:]]))
    base_p = np.array(SETUP.base_position) + 1e-3 * np.array([robot_mm_deg.get(k, 0.0) for k in BASE[:3]])
    seen = targets.inverse() * pin.SE3(base_r, base_p)
    d = (seen.translation - np.array(SETUP.base_position)) * 1e3
    angles = np.degrees(pin.rpy.matrixToRpy(seen.rotation))
    return dict(zip(BASE, [*d, *angles]))


@pytest.mark.parametrize("targets_mm_deg, robot_mm_deg", [
    ({"plane_delta_x_deg": 1.0}, {}),
    ({"plane_delta_y_deg": -1.0}, {}),  # 2 deg: 22 mm, the sweep misses the 15 mm cylinders
    ({"plane_d_z_mm": 1.5}, {}),
    ({"plane_d_x_mm": 2.0, "plane_d_y_mm": -5.0}, {}),
    ({"plane_delta_z_deg": -1.0}, {}),
    ({"plane_delta_x_deg": -0.5, "plane_delta_y_deg": 0.5, "plane_d_x_mm": 2.0, "plane_d_y_mm": 3.0,
      "plane_delta_z_deg": 3.0},
     {"delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0, "theta1_off_deg": -1.0,
      "theta2_off_deg": 1.5, "theta3_off_deg": -1.0, "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0}),
], ids=["tilt_x", "tilt_y", "height", "shift", "yaw", "all_with_robot_errors"])
def test_targets_moved_together_are_the_inverse_base_motion(targets_mm_deg, robot_mm_deg):
    frame = TargetFrame.from_mm_deg(targets_mm_deg, PIVOT)
    estimates, rms = _campaign(robot_mm_deg, frame, frame)
    expected = {**{k: robot_mm_deg.get(k, 0.0) for k in NINE}, **_seen_base(targets_mm_deg, robot_mm_deg)}
    for key in NINE:
        assert estimates[key] == pytest.approx(expected[key], abs=1e-6), key
    assert rms < 1e-9
    assert frame.equivalent_base(SETUP.base_position, robot_mm_deg) == pytest.approx(
        {k: expected[k] for k in BASE}, abs=1e-9)


def test_a_plane_tilt_is_a_base_tilt_and_a_shift_by_the_pivots_depth():
    # first order: delta_x = -delta_xP and d_y = (Z0 - z_pivot) delta_xP, 11.3 mm per degree
    frame = TargetFrame.from_mm_deg({"plane_delta_x_deg": 1.0}, PIVOT)
    estimates, _ = _campaign({}, frame, frame)
    depth_mm = (SETUP.base_position[2] - PIVOT[2]) * 1e3
    assert estimates["delta_x_deg"] == pytest.approx(-1.0, abs=1e-6)
    assert estimates["d_y_mm"] == pytest.approx(depth_mm * math.radians(1.0), abs=0.01)
    assert estimates["d_y_mm"] > 11.0


def test_a_plane_tilted_under_fixed_cylinders_is_no_base_error():
    # stage 1 sees the plane's tilt; stage 2 then shifts the base to put the spots on the
    # cylinders, by the lever at their tops: neither the robot's placement (0) relative to the
    # cylinders nor the plane's equivalent (11.3 mm)
    frame = TargetFrame.from_mm_deg({"plane_delta_x_deg": 1.0}, PIVOT)
    estimates, rms = _campaign({}, frame, None)
    lever_mm = (SETUP.base_position[2] - SETUP.cylinders[0].top) * 1e3
    assert estimates["delta_x_deg"] == pytest.approx(-1.0, abs=1e-6)
    assert estimates["d_y_mm"] == pytest.approx(lever_mm * math.radians(1.0), abs=0.05)
    assert abs(estimates["d_y_mm"] - _seen_base({"plane_delta_x_deg": 1.0}, {})["d_y_mm"]) > 0.5
    assert rms > 1e-6  # the tilted sweep no longer fits exactly


def test_one_displaced_cylinder_is_no_base_error():
    # a tangential shift D of cylinder 0 moves both its rim crossings by D along the sweep;
    # the base that best explains it, to first order, is the weighted least squares of
    # t_k . d + R delta_z = D [k = 0] over the detections (t_k: cylinder k's tangent, weights
    # 1 / sigma_j of the stage), with the sign that moves the model's spots back
    shift = 1e-3
    ring = SETUP.sweep.radius
    moved = list(SETUP.cylinders)
    moved[0] = Cylinder((ring, shift), 0.015, SETUP.cylinders[0].top)
    estimates, rms = _campaign({}, None, None, dataclasses.replace(SETUP, cylinders=tuple(moved)))
    stage = _campaign.last_edge_stage
    azimuths = np.array([math.atan2(c.center[1], c.center[0]) for c in SETUP.cylinders])[stage.cylinder_index]
    tangents = np.column_stack([-np.sin(azimuths), np.cos(azimuths)])
    design = np.column_stack([tangents, np.full(len(azimuths), ring)]) / stage.scale[:, None]
    observed = np.where(stage.cylinder_index == 0, shift, 0.0) / stage.scale
    d_x, d_y, yaw = -np.linalg.lstsq(design, observed, rcond=None)[0]
    assert estimates["d_y_mm"] == pytest.approx(d_y * 1e3, rel=0.02)
    assert estimates["delta_z_deg"] == pytest.approx(math.degrees(yaw), rel=0.02)
    assert estimates["d_x_mm"] == pytest.approx(d_x * 1e3, abs=0.01)
    assert abs(estimates["d_y_mm"]) > 0.15 and rms > 1e-4  # biased, and the data no longer fit
    moved[0] = Cylinder((ring + shift, 0.0), 0.015, SETUP.cylinders[0].top)
    radial, _ = _campaign({}, None, None, dataclasses.replace(SETUP, cylinders=tuple(moved)))
    assert max(abs(radial[k]) for k in ("d_x_mm", "d_y_mm")) < 0.01  # the sweep over the centre misses it


def test_unknown_target_key_is_refused_naming_the_valid_ones():
    with pytest.raises(InvalidValueError, match="plane_delta_x_deg"):
        TargetFrame.from_mm_deg({"plane_tilt_deg": 1.0}, PIVOT)


def test_the_targets_placement_undoes_to_targets():
    frame = TargetFrame.from_mm_deg({"plane_d_x_mm": 2.0, "plane_delta_y_deg": 1.5, "plane_delta_z_deg": -3.0}, PIVOT)
    for point in ([0.2, 0.0, -0.61], [-0.1, 0.3, -0.65]):
        assert np.allclose(frame.placement.act(frame.to_targets(point)), point, atol=1e-15)
    assert np.allclose(frame.placement.act(np.array(PIVOT)), np.array(PIVOT) + [0.002, 0.0, 0.0], atol=1e-15)
