"""The laser measurement models: gradients against central finite differences, and the plane
distance against a closed form written here (three-sphere plate position, base transform
``Rz Ry Rx``, ``Rz(theta4)``, sensor mounting errors, ray-plane intersection).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from conftest import rot_x, rot_y, rot_z
from delta_pin import to_si
from delta_pin.robots import DELTA_CALIBRATION_KEYS, SENSOR_KEYS
from identification.delta4.laser import LaserSensor, edge_residual, plane_distance
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.setup import paper_setup

# the nominal Delta 4 of docs/parameters.md, in [m]
R_BASE, L_ARM, L_FOREARM, R_PLATE = 0.200, 0.300, 0.700, 0.050
AZIMUTHS = np.radians([0.0, 120.0, 240.0])

PLANE_HEIGHT = -0.65
SENSOR = LaserSensor(range=(0.0, 1.0))
GEOMETRY_KEYS = tuple(
    f"{name}{i}_{'length' if name in ('arm', 'forearm') else 'radius'}_mm"
    for i in (1, 2, 3) for name in ("base", "arm", "forearm", "plate")
)

TRUTH = {
    "delta_x_deg": 1.2, "delta_y_deg": -0.8, "delta_z_deg": 2.5,
    "d_x_mm": 3.0, "d_y_mm": -2.0, "d_z_mm": 1.5,
    "theta1_off_deg": 0.7, "theta2_off_deg": -1.1, "theta3_off_deg": 0.4,
    "sensor_d_x_mm": 2.0, "sensor_d_y_mm": -1.5, "sensor_d_z_mm": 0.8,
    "sensor_delta_x_deg": 0.9, "sensor_delta_y_deg": -0.6, "sensor_delta_z_deg": 1.3,
}
READINGS_DEG = [
    (10.0, 20.0, 30.0, 0.0),
    (25.0, 5.0, 15.0, 75.0),
    (-5.0, 12.0, 28.0, 180.0),
    (18.0, 18.0, 18.0, -130.0),
]


def _plate_centre_in_base(true_angles) -> np.ndarray:
    """Plate centre by the intersection of three spheres (the lower solution).

    Leg i: the elbow is at ``(R + LA cos theta) e_i - LA sin theta z`` (positive theta turns the
    arm down); the plate joint ``P + r e_i`` is ``LB`` away from it, so ``P`` is ``LB`` from
    ``c_i = (R - r + LA cos theta) e_i - LA sin theta z``.
    """
    centres = []
    for azimuth, theta in zip(AZIMUTHS, true_angles):
        radial = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        centres.append((R_BASE - R_PLATE + L_ARM * math.cos(theta)) * radial
                       - np.array([0.0, 0.0, L_ARM * math.sin(theta)]))
    c1, c2, c3 = centres
    # |P - c_i|^2 = LB^2: subtracting pairs gives two planes; P = line point + s * line direction
    a = 2.0 * np.array([c2 - c1, c3 - c1])
    b = np.array([c2 @ c2 - c1 @ c1, c3 @ c3 - c1 @ c1])
    direction = np.cross(a[0], a[1])
    direction /= np.linalg.norm(direction)
    point = np.linalg.lstsq(a, b, rcond=None)[0]
    w = point - c1
    half_b = w @ direction
    roots = -half_b + np.array([1.0, -1.0]) * math.sqrt(half_b**2 - (w @ w - L_FOREARM**2))
    candidates = [point + s * direction for s in roots]
    return min(candidates, key=lambda p: p[2])


def _closed_form_distance(setup, values_mm_deg, readings_rad) -> float:
    v = {k: values_mm_deg.get(k, 0.0) for k in (*DELTA_CALIBRATION_KEYS, *SENSOR_KEYS)}
    rad, mm = math.radians, 1e-3
    true_angles = [readings_rad[i] + rad(v[f"theta{i + 1}_off_deg"]) for i in range(3)]
    plate = _plate_centre_in_base(true_angles)
    r_wb = rot_z(rad(v["delta_z_deg"])) @ rot_y(rad(v["delta_y_deg"])) @ rot_x(rad(v["delta_x_deg"]))
    p_wb = np.asarray(setup.base_position) + mm * np.array([v["d_x_mm"], v["d_y_mm"], v["d_z_mm"]])
    r_be = rot_z(readings_rad[3])
    r_es = (rot_z(rad(v["sensor_delta_z_deg"])) @ rot_y(rad(v["sensor_delta_y_deg"]))
            @ rot_x(rad(v["sensor_delta_x_deg"])))
    o_e = np.asarray(setup.sensor_offset) + mm * np.array(
        [v["sensor_d_x_mm"], v["sensor_d_y_mm"], v["sensor_d_z_mm"]]
    )
    origin = p_wb + r_wb @ (plate + r_be @ o_e)
    ray = r_wb @ r_be @ r_es @ np.array([0.0, 0.0, -1.0])
    # origin + t ray lies on z = h
    return (PLANE_HEIGHT - origin[2]) / ray[2]


@pytest.fixture(scope="module")
def setup():
    return dataclasses.replace(
        paper_setup(), base_position=(0.01, -0.02, 0.03), sensor_offset=(0.02, -0.01, -0.09)
    )


@pytest.fixture(scope="module")
def kinematics(setup):
    return calibration_kinematics(campaign_robot(setup), setup)


@pytest.mark.parametrize("readings_deg", READINGS_DEG)
def test_plane_distance_matches_closed_form(setup, kinematics, readings_deg):
    readings = np.radians(readings_deg)
    for truth in ({}, TRUTH):
        kinematics.set_parameters(to_si(truth))
        modelled = plane_distance(kinematics, SENSOR, PLANE_HEIGHT, readings, ()).value
        expected = _closed_form_distance(setup, truth, readings)
        assert modelled == pytest.approx(expected, abs=1e-10)


def test_closed_form_sees_every_error(setup):
    """The closed form is not blind: each error moves its reading (so the comparison bites)."""
    readings = np.radians(READINGS_DEG[1])
    base = _closed_form_distance(setup, {}, readings)
    for key in ("delta_x_deg", "delta_y_deg", "d_z_mm", "theta1_off_deg", "sensor_d_z_mm",
                "sensor_delta_x_deg"):
        assert abs(_closed_form_distance(setup, {key: 1.0}, readings) - base) > 1e-6, key


def _central(fun, x, step):
    grad = np.empty(x.size)
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = step
        grad[k] = (fun(x + e) - fun(x - e)) / (2.0 * step)
    return grad


ALL_KEYS = (*DELTA_CALIBRATION_KEYS, *SENSOR_KEYS, *GEOMETRY_KEYS)


def _measure(kind, kinematics, readings, keys):
    if kind == "plane":
        return plane_distance(kinematics, SENSOR, PLANE_HEIGHT, readings, keys)
    # a cylinder near, but not under, the spot: the rim distance is smooth there
    return edge_residual(kinematics, SENSOR, (0.03, -0.02), 0.015, -0.61, readings, keys)


@pytest.mark.parametrize("kind", ["plane", "edge"])
@pytest.mark.parametrize("readings_deg", READINGS_DEG[:3])
def test_gradients_match_finite_differences(kinematics, kind, readings_deg):
    readings = np.radians(readings_deg)
    truth_si = to_si(TRUTH)
    x0 = np.array([truth_si.get(k, 0.0) for k in ALL_KEYS])

    def value_at_parameters(x):
        kinematics.set_parameters(dict(zip(ALL_KEYS, x)))
        return _measure(kind, kinematics, readings, ()).value

    def value_at_readings(q):
        kinematics.set_parameters(dict(zip(ALL_KEYS, x0)))
        return _measure(kind, kinematics, q, ()).value

    kinematics.set_parameters(dict(zip(ALL_KEYS, x0)))
    m = _measure(kind, kinematics, readings, ALL_KEYS)
    # 1e-5 (m, rad): the loop closure converges to ~1e-12 m, which a smaller step would amplify
    by_parameters = _central(value_at_parameters, x0, 1e-5)
    by_readings = _central(value_at_readings, readings, 1e-5)
    assert np.max(np.abs(by_parameters)) > 0.1  # something to compare
    np.testing.assert_allclose(m.d_parameters, by_parameters, atol=1e-8, rtol=1e-7)
    np.testing.assert_allclose(m.d_actuated, by_readings, atol=1e-8, rtol=1e-7)


def test_a_rotation_moves_a_point_by_the_cross_product_of_each_column():
    """``turned``: each derivative column ``dw`` of a rotation moves the point ``v`` by ``dw x v``,
    row by row (numpy's own cross product as the reference)."""
    from identification.measurements.measurement import turned

    rng = np.random.default_rng(12)
    rotations, vectors = rng.normal(size=(40, 3, 7)), rng.normal(size=(40, 3))
    expected = np.cross(rotations.transpose(0, 2, 1), vectors[:, None, :]).transpose(0, 2, 1)
    assert np.allclose(turned(rotations, vectors), expected, rtol=0, atol=1e-14)
    assert turned(rotations[:, :, :0], vectors).shape == (40, 3, 0)
