"""The paper's first-order model against the exact one: second-order agreement, the stand-off
term of stage 2 in closed form, its Jacobians by finite differences, and the d_z it costs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import compensating_planner, model_kinematics, nominal_planner
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.first_order_model import FirstOrderEdgeStage, FirstOrderPlaneStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.simulator import simulate_edges, simulate_plane

TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
NINE = (*PLANE_KEYS, *EDGE_KEYS)


@pytest.fixture(scope="module")
def campaign():
    from identification.delta4.setup import paper_setup

    setup = paper_setup()
    setup = dataclasses.replace(
        setup, sensor_range=(0.0, 0.2),
        grid=dataclasses.replace(setup.grid, knots=(4, 4), samples=1),
        sweep=dataclasses.replace(setup.sweep, theta4=(0.0,)),
    )
    truth = to_si(TRUTH)
    kinematics = model_kinematics(setup)
    kinematics.set_parameters(truth)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    rng = np.random.default_rng(0)
    plane = simulate_plane(kinematics, setup, nominal_planner(setup), rng, NoiseModel(), sensor)
    edges = simulate_edges(kinematics, setup, compensating_planner(setup, truth), rng, NoiseModel(), sensor)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    plane_stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor, "separate")
    edge_stage = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, NINE, {}, sensor)
    return setup, plane_stage, edge_stage


def _x(stage, scale: float, zero: tuple[str, ...] = ()) -> np.ndarray:
    truth = to_si(TRUTH)
    return np.array([0.0 if k in zero else scale * truth[k] for k in stage.keys])


def test_stage_1_agrees_with_the_exact_model_to_second_order(campaign):
    _, exact, _ = campaign
    first = FirstOrderPlaneStage(exact)
    gaps = []
    for scale in (1.0, 0.5, 0.25):
        x = _x(exact, scale)
        gaps.append(np.max(np.abs(exact.predictions(x)[0] - first.predictions(x)[0])))
    assert gaps[0] > 1e-5  # 0.3 mm at the paper's tilts: not a vanishing difference
    assert gaps[0] / gaps[1] == pytest.approx(4.0, rel=0.03)
    assert gaps[1] / gaps[2] == pytest.approx(4.0, rel=0.03)


def test_stage_2_differs_by_the_stand_off_times_the_tilt_then_at_second_order(campaign):
    setup, _, exact = campaign
    first = FirstOrderEdgeStage(exact)
    tops = np.array([setup.cylinders[i].top for i in exact.cylinder_index])
    remainders, origin_gaps = [], []
    for scale in (1.0, 0.5, 0.25):
        x = _x(exact, scale)
        values = exact.values(x)
        ax, ay = values["delta_x_deg"], values["delta_y_deg"]
        points, _ = first.sensor_points(x)
        origins, spots = exact.spots(x)
        # the spot lies tau (-delta_y, delta_x) from below O_c, tau = O_c's height above the top
        stand_off = (origins[:, 2] - tops)[:, None] * np.array([-ay, ax])
        remainder = np.max(np.linalg.norm(spots[:, :2] - points - stand_off, axis=1))
        # at the paper's tilts the 0.6 m lever's second-order term is already a quarter of it
        assert np.min(np.linalg.norm(stand_off, axis=1)) > 2 / scale * remainder
        remainders.append(remainder)
        origin_gaps.append(np.max(np.linalg.norm(origins[:, :2] - points, axis=1)))
    for gaps in (remainders, origin_gaps):
        assert gaps[0] / gaps[1] == pytest.approx(4.0, rel=0.05)
        assert gaps[1] / gaps[2] == pytest.approx(4.0, rel=0.05)


def test_without_tilt_stage_2_agrees_to_second_order(campaign):
    _, _, exact = campaign
    first = FirstOrderEdgeStage(exact)
    gaps = []
    for scale in (1.0, 0.5, 0.25):
        x = _x(exact, scale, zero=("delta_x_deg", "delta_y_deg"))
        _, spots = exact.spots(x)
        gaps.append(np.max(np.linalg.norm(spots[:, :2] - first.sensor_points(x)[0], axis=1)))
    assert gaps[0] > 1e-6
    assert gaps[0] / gaps[1] == pytest.approx(4.0, rel=0.05)
    assert gaps[1] / gaps[2] == pytest.approx(4.0, rel=0.05)


@pytest.mark.parametrize("which", ["plane", "edges"])
def test_first_order_jacobians_match_finite_differences(campaign, which):
    _, plane, edges = campaign
    stage = FirstOrderPlaneStage(plane) if which == "plane" else FirstOrderEdgeStage(edges)
    x = _x(stage, 1.0)
    _, jacobian = stage.evaluate(x)
    step = 1e-7
    columns = [(stage.evaluate(x + step * e)[0] - stage.evaluate(x - step * e)[0]) / (2 * step)
               for e in np.eye(len(x))]
    assert np.allclose(np.column_stack(columns), jacobian, rtol=1e-6, atol=1e-7 * np.abs(jacobian).max())


def test_first_order_stage_1_puts_the_dropped_cosine_into_d_z(campaign):
    # the exact reading is longer by (Z0 - h_P) (dx^2 + dy^2) / 2 at every knot, a constant
    setup, exact, _ = campaign
    fit = FirstOrderPlaneStage(exact).solve()
    ax, ay = math.radians(TRUTH["delta_x_deg"]), math.radians(TRUTH["delta_y_deg"])
    predicted = (setup.base_position[2] - setup.plane_height) * (ax * ax + ay * ay) / 2 * 1e3
    assert fit.estimates["d_z_mm"] - TRUTH["d_z_mm"] == pytest.approx(predicted, rel=0.03)
    for key in ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg"):
        assert abs(fit.estimates[key] - TRUTH[key]) < 0.01
    assert exact.solve().estimates["d_z_mm"] == pytest.approx(TRUTH["d_z_mm"], abs=1e-8)


def test_first_order_chain_costs_d_x_d_y_the_stand_off_and_yaw_tilt_terms():
    # d_x, d_y of the first-order chain: -tau delta_y + L delta_x delta_z and
    # tau delta_x + L delta_y delta_z, with tau the 40 mm stand-off on the cylinder tops and
    # L = z_sweep + Z_c - Z0 the lever from the base to O_c; the exact chain recovers the truth
    from identification.delta4.setup import paper_setup
    from identification.delta4.studies.first_order_study import first_order_trial, study_setup

    setup = paper_setup()
    setup = study_setup(dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(4, 4)),
                                            sweep=dataclasses.replace(setup.sweep, theta4=(0.0,))))
    errors = first_order_trial(setup, TRUTH)
    assert max(abs(v) for v in errors["exact"].values()) < 1e-8
    ax, ay, az = (math.radians(TRUTH[k]) for k in ("delta_x_deg", "delta_y_deg", "delta_z_deg"))
    tau = (setup.sweep.height + setup.sensor_offset[2] - setup.cylinders[0].top) * 1e3
    lever = (setup.sweep.height + setup.sensor_offset[2] - setup.base_position[2]) * 1e3
    assert errors["first_order"]["d_x_mm"] == pytest.approx(-tau * ay + lever * ax * az, abs=0.03)
    assert errors["first_order"]["d_y_mm"] == pytest.approx(tau * ax + lever * ay * az, abs=0.03)
    assert errors["first_order"]["d_x_mm"] > 1.0  # the paper's tilts cost a millimetre
