"""The built-in linear delta printer against its closed form (the geometry of docs/parameters.md and
docs/firmware_export.md, written out here), with every error key set."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters, solve_inverse_kinematics
from delta_pin.errors import InvalidInputError, UnreachablePoseError
from delta_pin.robots import load_robot
from delta_pin.robots.linear_delta import linear_delta_closed_form_fk

R, E, L = 0.140, 0.035, 0.215
D = R - E
AZIMUTHS = np.radians([210.0, 330.0, 90.0])
KEYS = (
    "d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg",
    *(f"carriage_{i}_off_mm" for i in (1, 2, 3)),
    *(f"tower_{i}_{kind}" for i in (1, 2, 3) for kind in ("radius_mm", "angle_deg")),
    *(f"rod_{i}_mm" for i in (1, 2, 3)), "delta_radius_mm", "rod_mm",
)


def _errors(seed: int = 3) -> dict[str, float]:
    """Every key at a random value of a few mm or tenths of a degree, in SI."""
    rng = np.random.default_rng(seed)
    return {
        key: rng.uniform(-2.0, 2.0) * (1e-3 if key.endswith("_mm") else math.radians(0.3))
        for key in KEYS
    }


def _u(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a), 0.0])


def closed_form_readings(values: dict[str, float], p_world: np.ndarray) -> np.ndarray:
    """The closed form: carriage_i = z + sqrt(L_i^2 - |p_xy - foot_i|^2) in the base frame, less the offset."""
    base = pin.SE3(
        pin.rpy.rpyToMatrix(values["delta_x_deg"], values["delta_y_deg"], values["delta_z_deg"]),
        np.array([values["d_x_mm"], values["d_y_mm"], values["d_z_mm"]]),
    )
    p = base.actInv(p_world)
    readings = []
    for i, a in enumerate(AZIMUTHS, start=1):
        radius = D + values["delta_radius_mm"] + values[f"tower_{i}_radius_mm"]
        foot = radius * _u(a + values[f"tower_{i}_angle_deg"])
        rod = L + values["rod_mm"] + values[f"rod_{i}_mm"]
        height = p[2] + math.sqrt(rod**2 - (p[0] - foot[0]) ** 2 - (p[1] - foot[1]) ** 2)
        readings.append(height - values[f"carriage_{i}_off_mm"])
    return np.array(readings)


@pytest.fixture(scope="module")
def kinematics() -> ClosedChainKinematics:
    robot = load_robot("linear_delta")
    return ClosedChainKinematics(robot, robot_parameters(robot, KEYS))


POINTS = np.array([
    [0.0, 0.0, 0.0], [0.06, -0.03, 0.01], [-0.07, 0.05, 0.12], [0.02, 0.08, 0.3],
    [-0.08, -0.06, 0.05],
])


def test_nominal_home_and_closed_form(kinematics: ClosedChainKinematics) -> None:
    kinematics.set_parameters({})
    # the closed form: with every error zero, carriage_i = z + sqrt(L^2 - (x - D cos a_i)^2 - (y - D sin a_i)^2)
    x, y, z = 0.03, -0.02, 0.04
    readings = [z + math.sqrt(L**2 - (x - D * math.cos(a)) ** 2 - (y - D * math.sin(a)) ** 2)
                for a in AZIMUTHS]
    effector = kinematics.frame_placement("effector", readings)
    assert np.allclose(effector.translation, [x, y, z], atol=1e-12)
    assert np.allclose(effector.rotation, np.eye(3), atol=1e-12)


def test_fk_and_ik_with_every_key_set(kinematics: ClosedChainKinematics) -> None:
    values = _errors()
    kinematics.set_parameters(values)
    for p in POINTS:
        readings = closed_form_readings(values, p)
        effector = kinematics.frame_placement("effector", readings)
        assert np.linalg.norm(effector.translation - p) < 1e-9
        world_rotation = kinematics.base_placement().rotation
        assert np.allclose(effector.rotation, world_rotation, atol=1e-12)  # stays parallel
        start = readings + np.array([0.01, -0.02, 0.015])
        solved = solve_inverse_kinematics(kinematics, "effector", p, start)
        assert np.allclose(solved, readings, atol=1e-9)
    kinematics.set_parameters({})


def _virtual_towers(values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """The virtual towers (x, y) and rods with every key set, SI (docs/firmware_export.md)."""
    towers = np.array([
        (D + values["delta_radius_mm"] + values[f"tower_{i}_radius_mm"])
        * _u(a + values[f"tower_{i}_angle_deg"])[:2]
        for i, a in enumerate(AZIMUTHS, start=1)
    ])
    rods = np.array([L + values["rod_mm"] + values[f"rod_{i}_mm"] for i in (1, 2, 3)])
    return towers, rods


def test_closed_form_fk_is_the_models_forward_kinematics(kinematics: ClosedChainKinematics) -> None:
    """The closed form beside the model puts the effector where Pinocchio's loops do, every key set."""
    values = _errors(11)
    kinematics.set_parameters(values)
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-0.08, 0.08, (20, 2)), rng.uniform(-0.05, 0.3, 20)])
    readings = np.array([closed_form_readings(values, p) for p in points])
    world, _ = kinematics.frame_placements_many("effector", readings)
    towers, rods = _virtual_towers(values)
    offsets = np.array([values[f"carriage_{i}_off_mm"] for i in (1, 2, 3)])
    in_base = linear_delta_closed_form_fk(towers, rods, readings + offsets)
    base = kinematics.base_placement()
    np.testing.assert_allclose(in_base @ base.rotation.T + base.translation, world, atol=1e-12)
    np.testing.assert_allclose(world, points, atol=1e-9)
    kinematics.set_parameters({})


def test_closed_form_fk_is_homogeneous_in_length_and_says_when_the_rods_do_not_meet() -> None:
    towers, rods = _virtual_towers({k: 0.0 for k in KEYS})
    heights = np.array([[0.20, 0.21, 0.22], [0.3, 0.25, 0.28]])
    metres = linear_delta_closed_form_fk(towers, rods, heights)
    np.testing.assert_allclose(linear_delta_closed_form_fk(towers * 1e3, rods * 1e3, heights * 1e3), metres * 1e3,
                               rtol=1e-14, atol=1e-12)
    assert np.all(metres[:, 2] < heights.min(axis=1))       # the effector hangs below the carriages
    with pytest.raises(UnreachablePoseError, match="row 1.*the rods do not meet"):
        linear_delta_closed_form_fk(towers, rods, [[0.2, 0.2, 0.2], [0.0, 0.0, 0.5]])
    with pytest.raises(InvalidInputError, match=r"shape \(3, 2\), got \(2, 2\)"):
        linear_delta_closed_form_fk(towers[:2], rods, heights)
    with pytest.raises(InvalidInputError, match="on one line"):
        linear_delta_closed_form_fk(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]), rods, heights)


def test_derivatives_against_finite_differences(kinematics: ClosedChainKinematics) -> None:
    values = _errors(5)
    readings = closed_form_readings(values, np.array([0.04, -0.05, 0.08]))
    kinematics.set_parameters(values)
    kinematics.solve(readings)
    exact = kinematics.frame_derivatives("effector", KEYS)
    h = 1e-6
    for col, key in enumerate(KEYS):
        moved = []
        for sign in (1.0, -1.0):
            kinematics.set_parameters({**values, key: values[key] + sign * h})
            moved.append(kinematics.frame_placement("effector", readings).translation)
        numeric = (moved[0] - moved[1]) / (2 * h)
        assert np.allclose(exact.d_position_d_parameters[:, col], numeric, atol=1e-7), key
    kinematics.set_parameters(values)
    for col in range(3):
        moved = []
        for sign in (1.0, -1.0):
            shifted = readings.copy()
            shifted[col] += sign * h
            moved.append(kinematics.frame_placement("effector", shifted).translation)
        assert np.allclose(exact.d_position_d_actuated[:, col], (moved[0] - moved[1]) / (2 * h),
                           atol=1e-7)
    kinematics.set_parameters({})


def test_combined_keys_equal_their_parts(kinematics: ClosedChainKinematics) -> None:
    kinematics.set_parameters({"delta_radius_mm": 1e-3, "rod_mm": -2e-3})
    combined = kinematics.frame_placement("effector", [0.2, 0.21, 0.22]).translation
    kinematics.set_parameters({
        **{f"tower_{i}_radius_mm": 1e-3 for i in (1, 2, 3)},
        **{f"rod_{i}_mm": -2e-3 for i in (1, 2, 3)},
    })
    parts = kinematics.frame_placement("effector", [0.2, 0.21, 0.22]).translation
    assert np.allclose(combined, parts, atol=1e-13)
    kinematics.set_parameters({})


def test_viewer_draws_the_effector_at_the_closed_form_point(kinematics: ClosedChainKinematics) -> None:
    from conftest import require

    require("meshcat")
    import viz
    from meshcat_html import parse_scene

    values = _errors(8)
    kinematics.set_parameters(values)
    p = np.array([0.05, -0.04, 0.1])
    q = kinematics.solve(closed_form_readings(values, p))
    robot = kinematics.robot
    effector = robot.frame_id("effector")
    name = next(g.name for g in robot.visual_model.geometryObjects if g.parentFrame == effector)
    viewer = viz.SceneViewer(server=False)
    try:
        viewer.add_robot("printer", kinematics.model, robot.visual_model)
        viewer.display_robot("printer", q)
        scene = parse_scene(viewer.static_html())
    finally:
        viewer.close()
    expected = np.eye(4)
    expected[:3, :3] = kinematics.base_placement().rotation  # the effector stays parallel
    expected[:3, 3] = p
    np.testing.assert_allclose(scene.world_transform(f"/meshcat/printer/{name}"), expected, atol=1e-9)
    kinematics.set_parameters({})


# ------------------------------------------------------------------ calibration from bed probes
FACTORS = (
    "carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm", "delta_radius_mm",
    "tower_1_angle_deg", "tower_2_angle_deg", "rod_mm", "delta_x_deg", "delta_y_deg",
)
TRUTH_MM_DEG = {
    "carriage_1_off_mm": 1.2, "carriage_2_off_mm": -0.7, "carriage_3_off_mm": 0.4,
    "delta_radius_mm": 0.8, "tower_1_angle_deg": 0.25, "tower_2_angle_deg": -0.15,
    "rod_mm": -0.6, "delta_x_deg": 0.12, "delta_y_deg": -0.08,
}


def _probe_points() -> np.ndarray:
    """RepRapFirmware-like rings: the centre, 6 points at 45 mm, 12 at 85 mm (bed, m)."""
    points = [(0.0, 0.0)]
    for radius, count in ((0.045, 6), (0.085, 12)):
        points += [(radius * math.cos(a), radius * math.sin(a))
                   for a in np.arange(count) * 2 * math.pi / count + 0.1]
    return np.array(points)


def _bed_probe_project(folder, truth_si: dict[str, float], identify: list[str], noise_mm: float = 0.0,
                       seed: int = 0):
    """Simulate the trigger readings (nozzle on the bed, plus trigger noise) and write a project."""
    from identification.measurements import MEASUREMENT_TYPES
    from identification.project.measurement_files import render_measurement_csv

    robot = load_robot("linear_delta")
    truth = ClosedChainKinematics(robot, robot_parameters(robot, list(truth_si)))
    truth.set_parameters(truth_si)
    rng = np.random.default_rng(seed)
    readings = []
    for x, y in _probe_points():
        height = rng.normal(0.0, noise_mm * 1e-3) if noise_mm else 0.0
        start = closed_form_readings({k: 0.0 for k in KEYS}, np.array([x, y, 0.0]))
        readings.append(solve_inverse_kinematics(truth, "effector", [x, y, height], start))
    measurement = MEASUREMENT_TYPES["contact"]("bed", "effector")
    text = render_measurement_csv(robot, measurement, np.array(readings), np.zeros((len(readings), 0)))
    (folder / "bed.csv").write_text(text)
    noise = f"noise_mm = {noise_mm}\n" if noise_mm else ""
    (folder / "calibration.toml").write_text(
        '[robot]\nmodel = "linear_delta"\n\n[parameters]\n'
        f"identify = {identify!r}\n\n".replace("'", '"')
        + '[[measurements]]\nname = "bed"\ntype = "contact"\nframe = "effector"\n'
        'point_mm = [0.0, 0.0, 0.0]\nplane_point_mm = [0.0, 0.0, 0.0]\nplane_normal = [0.0, 0.0, 1.0]\n'
        f'data = "bed.csv"\n{noise}'
    )
    from identification.project.project_file import load_project

    return load_project(folder / "calibration.toml")


def _si(values_mm_deg: dict[str, float]) -> dict[str, float]:
    return {k: v * (1e-3 if k.endswith("_mm") else math.pi / 180.0) for k, v in values_mm_deg.items()}


def test_nine_factors_recovered_noise_free(tmp_path) -> None:
    project = _bed_probe_project(tmp_path, _si(TRUTH_MM_DEG), list(FACTORS))
    solution = project.problem().solve()
    for key in FACTORS:
        assert abs(solution.parameters[key] - TRUTH_MM_DEG[key]) < 1e-8, key


def test_bed_height_and_endstops_named_unobservable(tmp_path) -> None:
    from identification.errors import UnobservableError

    project = _bed_probe_project(tmp_path, _si(TRUTH_MM_DEG), ["d_z_mm", *FACTORS])
    with pytest.raises(UnobservableError) as err:
        project.problem().solve()
    dropped = err.value.report.dropped
    assert len(dropped) == 1
    combination = dropped[0]
    # the keys listed first are kept: the last endstop goes, absorbed by the bed height and
    # the other two endstops (all three endstops and the bed height move the nozzle alike)
    assert combination.key == "carriage_3_off_mm"
    assert set(combination.absorbed_by) >= {"d_z_mm"}
    assert "d_z_mm" in str(err.value)


def test_per_tower_keys_that_probes_separate(tmp_path) -> None:
    towers = [f"tower_{i}_{k}" for i in (1, 2, 3) for k in ("radius_mm", "angle_deg")]
    rods = [f"rod_{i}_mm" for i in (1, 2, 3)]
    # probes on one flat bed cannot see the foot triangle's rigid motion in the bed plane
    # (2 translations, 1 turn): of its six foot coordinates three remain, the delta radius and
    # two tower angles, so the per-tower radii and the third angle go; the rods all separate
    # (the third only once their sum rod_mm is listed)
    truth = {**TRUTH_MM_DEG, "rod_1_mm": 0.3, "rod_2_mm": -0.2}
    project = _bed_probe_project(tmp_path, _si(truth), [*FACTORS, *towers, *rods])
    problem = project.problem()
    report = problem.observability()
    assert report.kept == (*FACTORS, "rod_1_mm", "rod_2_mm")
    turn = next(c for c in report.dropped if c.key == "tower_3_angle_deg")
    assert turn.absorbed_by == pytest.approx({"tower_1_angle_deg": -1.0, "tower_2_angle_deg": -1.0},
                                             abs=1e-6)
    solution = problem.solve(drop_unobservable=True)
    for key in report.kept:  # mm, deg; the rods' conditioning costs a digit
        assert abs(solution.parameters[key] - truth[key]) < 1e-7, key


def test_probe_noise_within_three_sigma_of_the_bound(tmp_path) -> None:
    project = _bed_probe_project(tmp_path, _si(TRUTH_MM_DEG), list(FACTORS), noise_mm=0.01, seed=4)
    solution = project.problem().solve()
    for key in FACTORS:
        assert abs(solution.parameters[key] - TRUTH_MM_DEG[key]) < 3.0 * solution.std[key], key


def _readings_of(values_si: dict[str, float], p_world: np.ndarray, delta_m: float, rod_m: float) -> np.ndarray:
    """The closed form for a printer of delta radius ``delta_m`` and rods ``rod_m`` (SI)."""
    full = {k: 0.0 for k in KEYS} | values_si
    base = pin.SE3(pin.rpy.rpyToMatrix(full["delta_x_deg"], full["delta_y_deg"], full["delta_z_deg"]),
                   np.array([full["d_x_mm"], full["d_y_mm"], full["d_z_mm"]]))
    p = base.actInv(p_world)
    out = []
    for i, a in enumerate(AZIMUTHS, start=1):
        foot = (delta_m + full["delta_radius_mm"] + full[f"tower_{i}_radius_mm"]) * _u(a + full[f"tower_{i}_angle_deg"])
        rod = rod_m + full["rod_mm"] + full[f"rod_{i}_mm"]
        out.append(p[2] + math.sqrt(rod**2 - (p[0] - foot[0]) ** 2 - (p[1] - foot[1]) ** 2) - full[f"carriage_{i}_off_mm"])
    return np.array(out)


def _printer_project(folder, geometry: str, delta_m: float, rod_m: float, noise_mm: float, scale: float):
    from identification.project.project_file import load_project

    rng = np.random.default_rng(7)
    rows = []
    for x, y in _probe_points() * scale:
        reading = _readings_of(_si(TRUTH_MM_DEG), np.array([x, y, 0.0]), delta_m, rod_m)
        rows.append((reading + rng.normal(0.0, noise_mm * 1e-3)) * 1e3)
    (folder / "bed.csv").write_text("carriage_1_mm,carriage_2_mm,carriage_3_mm\n"
                                    + "".join(",".join(f"{v:.12f}" for v in row) + "\n" for row in rows))
    (folder / "calibration.toml").write_text(
        f'[robot]\nmodel = "linear_delta"\n{geometry}\n[parameters]\nidentify = {list(FACTORS)!r}\n\n'.replace("'", '"')
        + '[[measurements]]\nname = "bed"\ntype = "contact"\nframe = "effector"\npoint_mm = [0.0, 0.0, 0.0]\n'
        f'plane_point_mm = [0.0, 0.0, 0.0]\nplane_normal = [0.0, 0.0, 1.0]\ndata = "bed.csv"\nnoise_mm = {noise_mm}\n'
    )
    return load_project(folder / "calibration.toml")


@pytest.mark.parametrize("noise_mm", [1e-9, 0.01])
def test_a_printer_of_its_own_geometry_calibrates_as_well_as_the_builtin(tmp_path, noise_mm) -> None:
    from identification.linear_delta.calibrate_output import _render

    big, small = tmp_path / "big", tmp_path / "small"
    big.mkdir(), small.mkdir()
    geometry = "geometry = { delta_radius_mm = 124.0, rod_mm = 250.0 }\n"
    solution = _printer_project(big, geometry, 0.124, 0.250, noise_mm, 124.0 / 105.0).problem().solve()
    builtin = _printer_project(small, "", D, L, noise_mm, 1.0).problem().solve()
    for key in FACTORS:
        assert abs(solution.parameters[key] - TRUTH_MM_DEG[key]) < max(1e-6, 3.0 * solution.std[key]), key
        # the same probes, scaled with the printer: the bound is as tight within a factor 1.5
        assert solution.std[key] < 1.5 * builtin.std[key], key
    # the export takes the project's printer as its nominal one
    import argparse

    args = argparse.Namespace(export="rrf", export_out="x.g", homed_height_mm=300.0)
    m665 = next(line for line in next(iter(_render(args, solution).files.values())).splitlines()
                if line.startswith("M665"))
    words = {w[0]: float(w[1:]) for w in m665.split()[1:]}
    assert words["R"] == pytest.approx(124.0 + solution.parameters["delta_radius_mm"], abs=1e-6)
    assert words["L"] == pytest.approx(250.0 + solution.parameters["rod_mm"], abs=1e-6)


def test_geometry_table_errors_name_the_key(tmp_path) -> None:
    from identification.errors import SetupError

    with pytest.raises(SetupError, match="robot.geometry.rod_length.*valid: delta_radius_mm, rod_mm"):
        _printer_project(tmp_path, "geometry = { rod_length = 250.0 }\n", D, L, 0.01, 1.0)
    with pytest.raises(SetupError, match="robot.geometry.rod_mm.*positive"):
        _printer_project(tmp_path, "geometry = { rod_mm = -250.0 }\n", D, L, 0.01, 1.0)
    with pytest.raises(SetupError, match="robot.geometry.*below rod_length"):
        _printer_project(tmp_path, "geometry = { rod_mm = 100.0, delta_radius_mm = 124.0 }\n", D, L, 0.01, 1.0)
