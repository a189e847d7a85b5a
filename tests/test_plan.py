"""The measurement plan: a set-up the other commands accept, robust to the prior, on the fit's robot."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from delta_pin import to_si
from delta_pin.robots.delta4 import DeltaGeometry, delta_closed_form_ik
from identification.cli import main
from identification.delta4.cramer_rao import model_kinematics, plane_stage_bound
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.planner import (
    CYLINDER_CLEARANCE,
    DEFAULT_PRIOR_BOX_MM_DEG,
    prior_samples,
    propose_plan,
    write_plan,
)
from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
from identification.delta4.setup import load_setup, paper_setup
from identification.delta4.simulator import SimulationError, simulate_plane


@pytest.fixture(scope="module")
def plan():
    return propose_plan(paper_setup())


def _truths(count: int, seed: int) -> list[dict[str, float]]:
    samples = prior_samples(DEFAULT_PRIOR_BOX_MM_DEG, count, seed)
    return [{k: float(v[i]) for k, v in samples.items()} for i in range(count)]


def _campaign_fails(setup, truth_si, knots=None) -> bool:
    robot = campaign_robot(setup)
    true = calibration_kinematics(robot, setup)
    true.set_parameters(truth_si)
    try:
        simulate_plane(true, setup, campaign_planner(setup, robot), np.random.default_rng(0), knots=knots)
    except SimulationError:
        return True
    return False


def test_written_plan_reads_back_and_the_commands_accept_it(plan, tmp_path):
    path = write_plan(plan, tmp_path / "plan")
    setup = load_setup(path)
    assert setup.grid.targets and np.allclose(np.array(setup.grid.targets), plan.knots, atol=1e-12)
    assert setup.cylinders == plan.cylinders and setup.sweep == plan.sweep
    # simulate -> identify -> view, through the command line, on the written set-up
    truth = tmp_path / "truth.json"
    truth.write_text('{"delta_x_deg": 0.5, "theta2_off_deg": -0.7, "d_x_mm": 1.0}')
    out = tmp_path / "campaign"
    assert main(["simulate", "--setup", str(path), "--truth", str(truth), "--out", str(out), "--noise-mm", "0",
                 "--edge-noise-deg", "0"]) == 0
    result = tmp_path / "result.json"
    assert main(["identify", "--setup", str(out / "setup.toml"), "--plane", str(out / "plane.csv"),
                 "--edges", str(out / "edges.csv"), "--json", str(result), "--quiet"]) == 0
    import json

    identified = json.loads(result.read_text())["parameters"]
    assert identified["delta_x_deg"] == pytest.approx(0.5, abs=1e-6)
    assert identified["theta2_off_deg"] == pytest.approx(-0.7, abs=1e-6)
    assert identified["d_x_mm"] == pytest.approx(1.0, abs=1e-5)
    assert main(["view", "--setup", str(out / "setup.toml"), "--html", str(tmp_path / "v.html")]) == 0
    assert (tmp_path / "v.html").stat().st_size > 1000


def test_cli_plan_out_writes_the_setup(tmp_path, capsys):
    assert main(["plan", "--setup", _paper_file(tmp_path), "--out", str(tmp_path / "p"), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "plane footprint needed" in text and str(tmp_path / "p" / "setup.toml") in text
    assert load_setup(tmp_path / "p" / "setup.toml").grid.targets


def _paper_file(tmp_path) -> str:
    from identification.delta4.setup import write_setup

    path = tmp_path / "paper.toml"
    write_setup(paper_setup(), path)
    return str(path)


def test_every_reading_stays_in_range_for_truths_sampled_in_the_prior_box(plan):
    # Fresh truths (another seed than the planner's), simulated exactly: simulate_plane raises
    # as soon as one reading leaves the sensor's range.
    truths = _truths(40, seed=12345)
    setup = paper_setup()
    failures = sum(_campaign_fails(setup, t, plan.knots) for t in truths)
    assert failures == 0
    # The check can fail: a plan made for the nominal robot only (over the wider lattice the
    # planner used to search) loses readings under the same truths.
    nominal = propose_plan(setup, prior_box={}, half_extent=0.35)
    assert sum(_campaign_fails(setup, t, nominal.knots) for t in truths) > 0


def test_plan_respects_joint_limits_keeps_clear_of_cylinders_and_reports_its_footprint(plan):
    geometry = DeltaGeometry()
    low, high = geometry.motor_limits
    margin = math.radians(DEFAULT_PRIOR_BOX_MM_DEG["theta2_off_deg"])
    for knot in plan.knots:
        q = delta_closed_form_ik(geometry, knot)
        assert np.all(q > low + margin) and np.all(q < high - margin)
        for cylinder in plan.cylinders:
            gap = math.hypot(knot[0] - cylinder.center[0], knot[1] - cylinder.center[1])
            assert gap > cylinder.radius + CYLINDER_CLEARANCE
    x0, x1, y0, y1 = plan.footprint
    assert x0 < plan.knots[:, 0].min() and plan.knots[:, 0].max() < x1
    assert y0 < plan.knots[:, 1].min() and plan.knots[:, 1].max() < y1
    low_r, high_r = paper_setup().sensor_range
    assert low_r < plan.standoff_range[0] < plan.standoff_range[1] < high_r
    assert plan.improvement > 1.0


def _offset_setup():
    # Sensor 80 mm below the plate; the grid at a 35 mm stand-off and the sweep at 35 mm over the
    # cylinder tops. A robot whose laser sat at the default 90 mm would read 25 mm: out of range.
    setup = paper_setup()
    return dataclasses.replace(
        setup, sensor_offset=(0.0, 0.0, -0.08),
        grid=dataclasses.replace(setup.grid, height=-0.535, knots=(5, 5)),
        sweep=dataclasses.replace(setup.sweep, height=-0.495),
    )


def _bound_from_the_fit(setup, truth_si, knots=None) -> dict[str, float]:
    """The stage-1 bound computed from the fit's own problem: C = s^2 (J^T J)^-1."""
    robot = campaign_robot(setup)
    kinematics = calibration_kinematics(robot, setup)
    kinematics.set_parameters(truth_si)
    plane = simulate_plane(kinematics, setup, campaign_planner(setup, robot), np.random.default_rng(0),
                           knots=knots)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, LaserSensor(range=setup.sensor_range))
    _, jacobian = stage.evaluate(np.array([truth_si.get(k, 0.0) for k in PLANE_KEYS]))
    # noise-free visits are weighed equally: a knot's row is the mean of its visits
    row_std = NoiseModel(1e-4).std / math.sqrt(len(setup.grid.theta4) * setup.grid.samples)
    covariance = row_std**2 * np.linalg.inv(jacobian.T @ jacobian)
    std = np.sqrt(np.diag(covariance))
    return {k: float(s / (1e-3 if k.endswith("_mm") else math.radians(1.0))) for k, s in zip(PLANE_KEYS, std)}


def test_bound_and_plan_use_the_fits_robot_for_a_sensor_offset_of_minus_80_mm():
    setup = _offset_setup()
    truth = to_si({"delta_x_deg": 0.5, "delta_y_deg": -0.4, "theta1_off_deg": 0.3})
    laser_fit = campaign_robot(setup).model.frames[campaign_robot(setup).frame_id("laser")].placement
    kinematics = model_kinematics(setup)
    laser_bound = kinematics.robot.model.frames[kinematics.robot.frame_id("laser")].placement
    assert np.allclose(laser_bound.translation, laser_fit.translation, atol=1e-12)
    expected = _bound_from_the_fit(setup, truth)
    bound = plane_stage_bound(setup, truth, NoiseModel(1e-4))
    for key in PLANE_KEYS:
        assert bound.std[key] == pytest.approx(expected[key], rel=1e-6), key
    plan = propose_plan(setup, prior_box={k: v for k, v in DEFAULT_PRIOR_BOX_MM_DEG.items() if k in PLANE_KEYS})
    at_plan = _bound_from_the_fit(setup, {}, plan.knots)
    for key in PLANE_KEYS:
        assert plan.plane_bound.std[key] == pytest.approx(at_plan[key], rel=1e-6), key
