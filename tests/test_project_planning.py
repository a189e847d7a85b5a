"""The campaign tools on any robot: bound, D-optimal pose plan and noise study of a project."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters
from delta_pin.robots import load_robot
from identification.errors import SetupError
from identification.measurements import PoseMeasurement
from identification.project.measurement_files import MeasurementData, render_measurement_csv
from identification.project.planning import bound, noise_study, plan_poses
from identification.project.problem import CalibrationProblem
from identification.project.project_file import load_project

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ur5_project(tmp_path_factory, ur5_urdf):
    folder = tmp_path_factory.mktemp("ur5")
    shutil.copytree(ROOT / "examples/ur5", folder, dirs_exist_ok=True)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True, capture_output=True)
    return folder


def test_the_bound_matches_a_monte_carlo_of_the_project(ur5_project):
    """150 simulated campaigns on the camera's own poses: spread / bound within 20 % for every key."""
    project = load_project(ur5_project / "camera.toml")
    study = noise_study(project, trials=150, seed=3)
    for key, row in study.items():
        assert 0.8 < row["ratio"] < 1.2, (key, row)
        assert abs(row["mean_error"]) < 4 * row["bound"] / np.sqrt(150), key
    # the bound is what the fit reports with the stated noise
    solution = project.problem().solve()
    limits = bound(project.problem(), solution.parameters)
    for key in solution.fit.keys:
        assert limits[key] == pytest.approx(solution.std[key], rel=1e-6)


def test_a_plan_lowers_the_bound_and_its_bound_is_what_a_campaign_there_gives(ur5_project):
    project = load_project(ur5_project / "camera.toml")
    plan = plan_poses(project, count=15, candidates=300, seed=2)
    assert plan.readings.shape == (15, 6)
    assert max(plan.bound_plan.values()) < max(plan.bound_data.values())
    # an independent check: a problem built on the planned readings, with exact observations
    problem = project.problem()
    kinematics = problem.kinematics
    measurement = problem.data[0].measurement
    observed = []
    for q in plan.readings:
        kinematics.solve(q)
        frame = kinematics.frame_placement("tool0")
        observed.append([*frame.translation, *pin.rpy.matrixToRpy(frame.rotation)])
    planned = CalibrationProblem(kinematics, [MeasurementData(measurement, plan.readings, np.array(observed), "plan", tuple(range(15)))],
                                 problem.keys, problem.known, {}, {})
    again = bound(planned)
    for key in problem.keys:
        assert again[key] == pytest.approx(plan.bound_plan[key], rel=1e-4), key


def test_a_hexapod_plan_chooses_reachable_readings_within_the_limits(tmp_path):
    robot = load_robot("hexapod")
    keys = [k for k in ("leg_1_off_mm", "leg_2_off_mm", "leg_3_off_mm", "leg_4_off_mm", "leg_5_off_mm", "leg_6_off_mm")]
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    home = kinematics.home_readings
    rng = np.random.default_rng(1)
    readings, observed = [], []
    for _ in range(12):
        q = home + rng.uniform(-0.01, 0.01, 6)
        kinematics.solve(q)
        frame = kinematics.frame_placement("platform")
        readings.append(q)
        observed.append([*frame.translation * 1e3, *np.degrees(pin.rpy.matrixToRpy(frame.rotation))])
    measurement = PoseMeasurement("camera", "platform")
    observed_si = measurement.from_file_units(np.array(observed))
    (tmp_path / "camera.csv").write_text(render_measurement_csv(robot, measurement, np.array(readings), observed_si))
    (tmp_path / "calibration.toml").write_text(
        '[robot]\nmodel = "hexapod"\n\n[parameters]\nidentify = ["leg_1_off_mm", "leg_2_off_mm", "leg_3_off_mm", '
        '"leg_4_off_mm", "leg_5_off_mm", "leg_6_off_mm"]\n\n[[measurements]]\nname = "camera"\ntype = "pose"\n'
        'frame = "platform"\ndata = "camera.csv"\nnoise_mm = 0.01\nnoise_deg = 0.005\n'
    )
    project = load_project(tmp_path / "calibration.toml")
    plan = plan_poses(project, count=8, candidates=60, seed=4)
    model = robot.model
    index = [model.joints[model.getJointId(j)].idx_q for j in robot.actuated_joints]
    low, high = model.lowerPositionLimit[index], model.upperPositionLimit[index]
    for q in plan.readings:
        assert np.all(q >= low - 1e-12) and np.all(q <= high + 1e-12)
        kinematics.solve(q)  # reachable: the loops close
        assert np.abs(kinematics.loop_residual(kinematics.solve(q))).max() < 1e-9
    assert plan.log_det_plan > plan.log_det_data  # the D criterion the plan maximises


def test_events_cannot_be_planned_and_noise_must_be_stated(ur5_project):
    with pytest.raises(SetupError, match="contact"):
        plan_poses(load_project(ur5_project / "probe.toml"))
    text = (ur5_project / "camera.toml").read_text().replace("noise_mm = 0.05\nnoise_deg = 0.02\n", "")
    (ur5_project / "silent.toml").write_text(text)
    with pytest.raises(SetupError, match="noise"):
        bound(load_project(ur5_project / "silent.toml").problem())


def test_plan_and_study_from_the_command_line(ur5_project, tmp_path, capsys):
    from identification.cli import main

    out = tmp_path / "plan.csv"
    assert main(["plan", "--project", str(ur5_project / "camera.toml"), "--poses", "10", "--candidates", "80",
                 "--out", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0].startswith("shoulder_pan_joint_deg,") and len(rows) == 11
    assert "worst bound" in capsys.readouterr().out
    assert main(["study", "noise", "--project", str(ur5_project / "camera.toml"), "--trials", "5",
                 "--out", str(tmp_path / "study")]) == 0
    assert (tmp_path / "study" / "noise_study.csv").read_text().startswith("key,bound,spread")
    assert main(["plan", "--quiet"]) == 2
