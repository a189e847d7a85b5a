"""The built-in Gough-Stewart hexapod against its leg-length closed form (docs/parameters.md, the
hexapod), with every key set."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters
from delta_pin.inverse_kinematics import solve_pose_inverse_kinematics
from delta_pin.robots import load_robot

LEGS = range(1, 7)
B_AZIMUTHS = np.radians([15, 105, 135, 225, 255, 345])
P_AZIMUTHS = np.radians([50, 70, 170, 190, 290, 310])
KEYS = (
    "d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg",
    *(f"leg_{i}_off_mm" for i in LEGS),
    *(f"base_joint_{i}_{a}" for i in LEGS for a in ("px_mm", "py_mm", "pz_mm")),
    *(f"platform_joint_{i}_{a}" for i in LEGS for a in ("px_mm", "py_mm", "pz_mm")),
)


def _errors(seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {
        key: rng.uniform(-2.0, 2.0) * (1e-3 if key.endswith("_mm") else math.radians(0.3))
        for key in KEYS
    }


def closed_form_readings(values: dict[str, float], platform_in_world: pin.SE3) -> np.ndarray:
    """The closed form: leg_i = |p + R P_i - B_i| in the base frame; the reading is that less the offset."""
    base = pin.SE3(
        pin.rpy.rpyToMatrix(values["delta_x_deg"], values["delta_y_deg"], values["delta_z_deg"]),
        np.array([values["d_x_mm"], values["d_y_mm"], values["d_z_mm"]]),
    )
    platform = base.inverse() * platform_in_world
    readings = []
    for i, (b, a) in enumerate(zip(B_AZIMUTHS, P_AZIMUTHS), start=1):
        b_i = 0.2 * np.array([math.cos(b), math.sin(b), 0.0]) + np.array(
            [values[f"base_joint_{i}_{k}"] for k in ("px_mm", "py_mm", "pz_mm")])
        p_i = 0.1 * np.array([math.cos(a), math.sin(a), 0.0]) + np.array(
            [values[f"platform_joint_{i}_{k}"] for k in ("px_mm", "py_mm", "pz_mm")])
        length = np.linalg.norm(platform.translation + platform.rotation @ p_i - b_i)
        readings.append(length - values[f"leg_{i}_off_mm"])
    return np.array(readings)


def _pose(x, y, z, roll, pitch, yaw) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(*np.radians([roll, pitch, yaw])), np.array([x, y, z]))


POSES = [
    _pose(0.0, 0.0, 0.4, 0, 0, 0), _pose(0.03, -0.02, 0.42, 5, -3, 8),
    _pose(-0.05, 0.04, 0.36, -6, 4, -10), _pose(0.02, 0.05, 0.45, 3, 7, 15),
]


@pytest.fixture(scope="module")
def kinematics() -> ClosedChainKinematics:
    robot = load_robot("hexapod")
    return ClosedChainKinematics(robot, robot_parameters(robot, KEYS))


def test_keys_are_the_42_of_the_literature(kinematics: ClosedChainKinematics) -> None:
    named = {p.key for p in kinematics.robot.named_parameters}
    assert named == set(KEYS[6:]) and len(named) == 42


def test_home_is_the_spec_pose(kinematics: ClosedChainKinematics) -> None:
    kinematics.set_parameters({})
    readings = closed_form_readings({k: 0.0 for k in KEYS}, POSES[0])
    assert np.allclose(kinematics.home_readings, readings, atol=1e-12)
    platform = kinematics.frame_placement("platform", readings)
    assert np.allclose(platform.translation, [0, 0, 0.4], atol=1e-11)
    assert np.allclose(platform.rotation, np.eye(3), atol=1e-11)


def test_fk_and_pose_ik_with_every_key_set(kinematics: ClosedChainKinematics) -> None:
    values = _errors(2)
    kinematics.set_parameters(values)
    for pose in POSES:
        readings = closed_form_readings(values, pose)
        platform = kinematics.frame_placement("platform", readings)
        assert np.linalg.norm(platform.translation - pose.translation) < 1e-9
        assert np.linalg.norm(pin.log3(pose.rotation.T @ platform.rotation)) < 1e-9
        start = readings + np.linspace(-0.01, 0.01, 6)
        solved = solve_pose_inverse_kinematics(kinematics, "platform", pose, start)
        assert np.allclose(solved, readings, atol=1e-9)
    kinematics.set_parameters({})


def test_derivatives_against_finite_differences(kinematics: ClosedChainKinematics) -> None:
    values = _errors(4)
    readings = closed_form_readings(values, POSES[1])
    kinematics.set_parameters(values)
    kinematics.solve(readings)
    exact = kinematics.frame_derivatives("platform", KEYS)
    reference = pin.SE3(kinematics.frame_placement("platform"))
    h = 1e-6

    def moved(params: dict[str, float], shifted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kinematics.set_parameters(params)
        placement = kinematics.frame_placement("platform", shifted)
        # world angular displacement from the reference orientation
        return placement.translation, pin.log3(placement.rotation @ reference.rotation.T)

    for col, key in enumerate(KEYS):
        plus = moved({**values, key: values[key] + h}, readings)
        minus = moved({**values, key: values[key] - h}, readings)
        assert np.allclose(exact.d_position_d_parameters[:, col], (plus[0] - minus[0]) / (2 * h),
                           atol=1e-7), key
        assert np.allclose(exact.d_rotation_d_parameters[:, col], (plus[1] - minus[1]) / (2 * h),
                           atol=1e-6), key
    for col in range(6):
        step = np.zeros(6)
        step[col] = h
        plus = moved(values, readings + step)
        minus = moved(values, readings - step)
        assert np.allclose(exact.d_position_d_actuated[:, col], (plus[0] - minus[0]) / (2 * h),
                           atol=1e-7)
        assert np.allclose(exact.d_rotation_d_actuated[:, col], (plus[1] - minus[1]) / (2 * h),
                           atol=1e-6)
    kinematics.set_parameters({})


def test_viewer_draws_the_platform_at_the_pose(kinematics: ClosedChainKinematics) -> None:
    from conftest import require

    require("meshcat")
    import viz
    from meshcat_html import parse_scene

    values = _errors(9)
    kinematics.set_parameters(values)
    pose = POSES[2]
    q = kinematics.solve(closed_form_readings(values, pose))
    robot = kinematics.robot
    platform = robot.frame_id("platform")
    name = next(g.name for g in robot.visual_model.geometryObjects if g.parentFrame == platform)
    viewer = viz.SceneViewer(server=False)
    try:
        viewer.add_robot("hexapod", kinematics.model, robot.visual_model)
        viewer.display_robot("hexapod", q)
        scene = parse_scene(viewer.static_html())
    finally:
        viewer.close()
    np.testing.assert_allclose(scene.world_transform(f"/meshcat/hexapod/{name}"), pose.homogeneous,
                               atol=1e-9)
    kinematics.set_parameters({})


# ------------------------------------------------------------------ calibration from poses
def _random_poses(count: int, seed: int) -> list[pin.SE3]:
    rng = np.random.default_rng(seed)
    return [
        _pose(*rng.uniform(-0.04, 0.04, 2), rng.uniform(0.36, 0.44), *rng.uniform(-8.0, 8.0, 3))
        for _ in range(count)
    ]


def _pose_project(folder, truth: dict[str, float], identify: list[str], poses: list[pin.SE3],
                  noise: tuple[float, float] | None = None):
    """Readings from the closed form at known poses; the poses as the camera's data."""
    from identification.measurements import MEASUREMENT_TYPES
    from identification.project.measurement_files import render_measurement_csv
    from identification.project.project_file import load_project

    robot = load_robot("hexapod")
    values = {key: truth.get(key, 0.0) for key in KEYS}
    readings = np.array([closed_form_readings(values, pose) for pose in poses])
    observed = np.array([[*pose.translation, *pin.rpy.matrixToRpy(pose.rotation)] for pose in poses])
    measurement = MEASUREMENT_TYPES["pose"]("camera", "platform")
    (folder / "camera.csv").write_text(render_measurement_csv(robot, measurement, readings, observed))
    stated = f"noise_mm = {noise[0]}\nnoise_deg = {noise[1]}\n" if noise else ""
    (folder / "calibration.toml").write_text(
        '[robot]\nmodel = "hexapod"\n\n[parameters]\n'
        f"identify = {identify!r}\n\n".replace("'", '"')
        + '[[measurements]]\nname = "camera"\ntype = "pose"\nframe = "platform"\n'
        f'data = "camera.csv"\n{stated}'
    )
    return load_project(folder / "calibration.toml")


NAMED = [key for key in KEYS if not key.startswith(("d_", "delta_"))]


def test_every_separable_key_recovered_noise_free(tmp_path) -> None:
    truth = {key: value for key, value in _errors(6).items() if key in NAMED}
    project = _pose_project(tmp_path, truth, NAMED, _random_poses(30, 1))
    solution = project.problem().solve()
    for key in NAMED:
        assert abs(solution.parameters[key] - truth[key] * 1e3) < 1e-8, key


def test_base_and_base_joints_named_unseparable(tmp_path) -> None:
    project = _pose_project(tmp_path, {}, ["base", *NAMED], _random_poses(30, 1))
    report = project.problem().observability()
    # moving or turning the base is moving or turning all six B_i together
    assert len(report.dropped) == 6
    for combination in report.dropped:
        assert combination.key.startswith("base_joint_")
        assert any(key in combination.absorbed_by for key in KEYS[:6])


@pytest.mark.slow
def test_bound_agrees_with_monte_carlo(tmp_path) -> None:
    """Stated pose noise: the fit's std (the Cramer-Rao bound) against the spread of 30 fits."""
    import dataclasses

    noise_mm, noise_deg = 0.01, 0.005
    poses = _random_poses(25, 2)
    truth = {key: value for key, value in _errors(7).items() if key in NAMED}
    project = _pose_project(tmp_path, truth, NAMED, poses, noise=(noise_mm, noise_deg))
    clean = project.measurements[0]
    kinematics = project.kinematics()
    rng = np.random.default_rng(12)
    z_scores, bound = [], None
    for _ in range(30):
        observed = []
        for pose in poses:
            turned = pose.rotation @ pin.exp3(rng.normal(0.0, math.radians(noise_deg), 3))
            moved = pose.translation + rng.normal(0.0, noise_mm * 1e-3, 3)
            observed.append([*moved, *pin.rpy.matrixToRpy(turned)])
        observed = np.array(observed)
        observed.setflags(write=False)
        noisy = dataclasses.replace(project, measurements=(dataclasses.replace(clean, observed=observed),))
        solution = noisy.problem(kinematics=kinematics).solve()
        bound = bound or {key: solution.std[key] for key in NAMED}
        z_scores.append([(solution.parameters[key] - truth[key] * 1e3) / bound[key] for key in NAMED])
    spread = np.std(np.array(z_scores), axis=0, ddof=1)  # Monte Carlo std over the bound, per key
    assert 0.8 < float(np.sqrt(np.mean(spread**2))) < 1.2
    assert np.all((spread > 0.5) & (spread < 1.5))
