"""Which joints the data read, and how: ``[robot] actuated`` and ``hold``, mimic joints, continuous
joints, prismatic joints along any axis, extra and misspelt columns.

Every reference is plain Pinocchio on the robot's full URDF, built here without delta-pin: the
joints held set by hand to their held value, a mimic joint set by hand from its master, a
continuous joint as Pinocchio builds it (cos, sin). Offsets are recovered noise-free from data
computed so, and the derivatives of the new offset keys are checked against finite differences.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import missing, robots_share_path
from delta_pin import ClosedChainKinematics, InvalidInputError, load_robot, robot_parameters, to_si
from delta_pin.calibration_parameters import group_keys, offset_key
from delta_pin.joint_roles import actuated_readings, select_joints
from delta_pin.tree_batch import TreeBatch
from identification.cli import main
from identification.measurements import PointMeasurement
from identification.project.measurement_files import joint_columns, read_measurement_csv, render_measurement_csv
from identification.project.project_file import load_project

PANDA_RELATIVE = Path("example-robot-data/robots/panda_description/urdf/panda.urdf")
TIAGO_RELATIVE = Path("example-robot-data/robots/tiago_description/robots/tiago.urdf")
PANDA_ARM = tuple(f"panda_joint{i}" for i in range(1, 8))
TIAGO_ARM = tuple(f"arm_{i}_joint" for i in range(1, 8))
MARKER = np.array([0.03, -0.02, 0.05])  # [m] in the measured frame, off every axis


def _share_file(relative: Path) -> Path:
    share = robots_share_path()
    if share is None or not (share / relative).is_file():
        missing(f"{relative} not found under cmeel.prefix/share (pip install example-robot-data)")
    return share / relative


@pytest.fixture(scope="module")
def panda_urdf() -> Path:
    return _share_file(PANDA_RELATIVE)


@pytest.fixture(scope="module")
def tiago_urdf() -> Path:
    return _share_file(TIAGO_RELATIVE)


# ------------------------------------------------------------------ plain Pinocchio references
def _plain_points(urdf: Path | str, frame: str, values: dict[str, float], rows: list[dict[str, float]]) -> np.ndarray:
    """World points of MARKER on ``frame`` of the full URDF (no free-flyer), each row's joints
    (SI) over ``values`` (SI); a continuous joint takes its angle as (cos, sin)."""
    model = pin.buildModelFromUrdf(str(urdf)) if isinstance(urdf, Path) else pin.buildModelFromXML(urdf)
    data = model.createData()
    fid = model.getFrameId(frame)
    out = []
    for row in rows:
        q = pin.neutral(model)
        for name, value in {**values, **row}.items():
            joint = model.joints[model.getJointId(name)]
            if joint.nq == 2:
                q[joint.idx_q:joint.idx_q + 2] = (math.cos(value), math.sin(value))
            else:
                q[joint.idx_q] = value
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[fid].act(MARKER))
    return np.array(out)


def _write_csv(path: Path, columns: list[str], rows: list[list[float]]) -> None:
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([repr(float(v)) for v in row])


def _point_project(folder: Path, model: str, frame: str, robot_lines: str, identify: str,
                   columns: list[str], rows: list[list[float]]) -> Path:
    """A project of one point file: ``columns`` then x_mm, y_mm, z_mm (``rows`` hold them all)."""
    _write_csv(folder / "marker.csv", columns, rows)
    project = folder / "calibration.toml"
    project.write_text(
        f'[robot]\nmodel = "{model}"\n{robot_lines}\n\n[parameters]\nidentify = {identify}\n\n'
        f'[[measurements]]\nname = "marker"\ntype = "point"\nframe = "{frame}"\n'
        f"point_mm = [{', '.join(repr(float(v) * 1e3) for v in MARKER)}]\ndata = \"marker.csv\"\nnoise_mm = 0.01\n"
    )
    return project


def _calibrate(project: Path, tmp_path: Path, *flags: str) -> dict:
    out = tmp_path / "result.json"
    assert main(["calibrate", str(project), "--quiet", "--json", str(out), *flags]) == 0
    return json.loads(out.read_text())


def _assert_recovered(result: dict, truth: dict[str, float], tolerance: float = 1e-6) -> None:
    for key, value in truth.items():
        assert result["parameters"][key] == pytest.approx(value, abs=tolerance), key


def _finite_differences(kinematics: ClosedChainKinematics, frame: str, readings: np.ndarray, keys: tuple[str, ...],
                        values: dict[str, float], step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the frame's origin by each key (SI) and each reading (SI)."""

    def position(vals: dict[str, float], q: np.ndarray) -> np.ndarray:
        kinematics.set_parameters(vals)
        kinematics.solve(q)
        return kinematics.frame_placement(frame).translation.copy()

    by_keys = np.column_stack([
        (position({**values, k: values[k] + step}, readings) - position({**values, k: values[k] - step}, readings))
        / (2 * step) for k in keys
    ])
    eye = np.eye(len(readings))
    by_readings = np.column_stack([
        (position(values, readings + step * eye[j]) - position(values, readings - step * eye[j])) / (2 * step)
        for j in range(len(readings))
    ])
    kinematics.set_parameters(values)
    return by_keys, by_readings


# ------------------------------------------------------------------ the Panda and its fingers
def test_panda_reads_seven_arm_joints_with_the_fingers_held(panda_urdf, tmp_path):
    """``actuated`` = the arm; the fingers (finger 2 a mimic of finger 1) held at 20 mm: the data
    hold 7 columns, the offsets group names the arm only, and the arm's offsets come back
    noise-free from points on the right finger (the mimic's), computed by plain Pinocchio."""
    truth = {f"{j}_off_deg": 0.05 * (i + 1) * (-1) ** i for i, j in enumerate(PANDA_ARM)}
    rng = np.random.default_rng(1)
    readings = rng.uniform(-1.5, 1.5, (30, 7))
    held = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}
    rows = [{j: q + math.radians(truth[f"{j}_off_deg"]) for j, q in zip(PANDA_ARM, r)} for r in readings]
    points = _plain_points(panda_urdf, "panda_rightfinger", held, rows)
    columns = [f"{j}_deg" for j in PANDA_ARM] + ["t", "x_mm", "y_mm", "z_mm"]
    data = [[*np.degrees(r), 0.1 * n, *(1e3 * p)] for n, (r, p) in enumerate(zip(readings, points))]
    actuated = "[" + ", ".join(f'"{j}"' for j in PANDA_ARM) + "]"
    project = _point_project(tmp_path, str(panda_urdf), "panda_rightfinger",
                             f"actuated = {actuated}\nhold = {{ panda_finger_joint1 = 20.0 }}", '["offsets"]',
                             columns, data)
    loaded = load_project(project)
    assert loaded.robot.read_joints == PANDA_ARM
    assert dict(loaded.robot.held) == pytest.approx(held)
    assert group_keys(loaded.robot, "offsets") == tuple(truth)
    assert joint_columns(loaded.robot) == tuple(f"{j}_deg" for j in PANDA_ARM)
    assert loaded.robot.model.nq == 7 + 7  # the free-flyer root and the arm: the fingers are locked out
    result = _calibrate(project, tmp_path)
    assert set(result["identified"]) == set(truth)
    _assert_recovered(result, truth)
    assert result["ignored_columns"] == {str(tmp_path / "marker.csv"): ["t"]}


def test_calibrated_urdf_of_a_project_with_held_joints_is_the_full_robot(panda_urdf, tmp_path, capsys):
    """``--urdf`` writes the whole Panda, the fingers still prismatic (the mimic kept) and the arm's
    offsets in its joints' origins: plain Pinocchio on it, fingers at their held value and the
    arm at its recorded readings, gives the measured points."""
    truth = {f"{j}_off_deg": 0.1 * (-1) ** i for i, j in enumerate(PANDA_ARM)}
    rng = np.random.default_rng(2)
    readings = rng.uniform(-1.5, 1.5, (25, 7))
    held = {"panda_finger_joint1": 0.01, "panda_finger_joint2": 0.01}
    rows = [{j: q + math.radians(truth[f"{j}_off_deg"]) for j, q in zip(PANDA_ARM, r)} for r in readings]
    points = _plain_points(panda_urdf, "panda_leftfinger", held, rows)
    actuated = "[" + ", ".join(f'"{j}"' for j in PANDA_ARM) + "]"
    project = _point_project(
        tmp_path, str(panda_urdf), "panda_leftfinger", f"actuated = {actuated}\nhold = {{ panda_finger_joint1 = 10.0 }}",
        '["offsets"]', [f"{j}_deg" for j in PANDA_ARM] + ["x_mm", "y_mm", "z_mm"],
        [[*np.degrees(r), *(1e3 * p)] for r, p in zip(readings, points)],
    )
    urdf = tmp_path / "calibrated.urdf"
    result = _calibrate(project, tmp_path, "--urdf", str(urdf))
    _assert_recovered(result, truth)
    assert "7 read joints, 0 following them, 2 held" in capsys.readouterr().out
    text = urdf.read_text()
    assert text.count('type="prismatic"') == 2 and '<mimic joint="panda_finger_joint1"' in text
    recorded = [dict(zip(PANDA_ARM, r)) for r in readings]
    model = pin.buildModelFromUrdf(str(urdf))
    assert model.nq == 9
    again = _plain_points(urdf, "panda_leftfinger", held, recorded)
    assert np.abs(again - points).max() < 1e-9


def test_panda_without_actuated_follows_its_mimic_finger(panda_urdf):
    """The old rule (every movable joint read) stands, but finger 2 follows finger 1: 8 columns."""
    robot = load_robot(panda_urdf)
    assert robot.read_joints == (*PANDA_ARM, "panda_finger_joint1")
    assert robot.actuated_joints == (*robot.read_joints, "panda_finger_joint2")
    assert offset_key(robot, "panda_finger_joint2") == "panda_finger_joint2_off_mm"  # axis 0 -1 0: mm
    held = select_joints(robot, hold={"panda_finger_joint1": 0.015})
    assert held.read_joints == PANDA_ARM and dict(held.held) == pytest.approx(
        {"panda_finger_joint1": 0.015, "panda_finger_joint2": 0.015})


def test_the_visual_geometry_is_read_when_first_drawn_and_held_like_the_model(panda_urdf):
    """The meshes are read on first use of ``visual_model`` only (calibration draws nothing); read
    then, with the fingers held, they equal plain Pinocchio's reduced geometry: the same objects on
    the same joints at the same placements."""
    from delta_pin.robot_model import UrdfVisuals

    robot = load_robot(panda_urdf)
    held = select_joints(robot, actuated=list(PANDA_ARM), hold={"panda_finger_joint1": 0.02})
    assert isinstance(held.visuals, UrdfVisuals) and "_visual_model" not in held.__dict__
    model = pin.buildModelFromUrdf(str(panda_urdf))
    geometry = pin.buildGeomFromUrdf(model, str(panda_urdf), pin.GeometryType.VISUAL,
                                     package_dirs=[str(robots_share_path())])
    fingers = [model.getJointId(f"panda_finger_joint{i}") for i in (1, 2)]
    q = pin.neutral(model)
    for joint in fingers:
        q[model.joints[joint].idx_q] = 0.02
    reduced, plain = pin.buildReducedModel(model, geometry, fingers, q)
    ours = held.visual_model
    assert ours is held.visual_model  # read once
    assert ours.ngeoms == plain.ngeoms > 0
    for mine, theirs in zip(ours.geometryObjects, plain.geometryObjects):
        # ours hangs the tree on a free-flyer (the base placement) where plain Pinocchio has the universe
        parent = held.model.names[mine.parentJoint]
        assert (mine.name, "universe" if parent == "root_joint" else parent) == (
            theirs.name, reduced.names[theirs.parentJoint])
        assert np.allclose(mine.placement.homogeneous, theirs.placement.homogeneous, atol=1e-12)
    assert robot.visual_model.ngeoms == geometry.ngeoms


# ------------------------------------------------------------------ small robots written here
SMALL = """<robot name="small">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tool"/>
  <joint name="turn" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 -1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0.05" rpy="0.3 -0.2 0.5"/><axis xyz="0 -1 0"/><limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="wrist" type="continuous"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.1 0.02 0" rpy="0 0.4 0"/><axis xyz="1 0 0"/></joint>
  <joint name="flange" type="fixed"><parent link="l3"/><child link="tool"/><origin xyz="0.05 0 0.03"/></joint>
</robot>
"""
SMALL_TRUTH = {"turn_off_deg": 0.4, "slide_off_mm": -1.5, "wrist_off_deg": 0.7}
SMALL_SCALES = np.array([math.pi / 180.0, 1e-3, math.pi / 180.0])


def _small_readings(count: int, seed: int) -> np.ndarray:
    """Readings in file units: turn deg, slide mm, wrist deg well beyond a turn."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-150, 150, count), rng.uniform(-300, 300, count), rng.uniform(-500, 500, count)])


def _small_true_rows(readings: np.ndarray) -> list[dict[str, float]]:
    offsets = [SMALL_TRUTH["turn_off_deg"], SMALL_TRUTH["slide_off_mm"], SMALL_TRUTH["wrist_off_deg"]]
    return [dict(zip(("turn", "slide", "wrist"), (r + offsets) * SMALL_SCALES)) for r in readings]


def test_continuous_negative_axis_and_prismatic_axis_keys(tmp_path):
    """A continuous joint is one coordinate read in degrees; a prismatic joint on 0 -1 0 is read in
    mm; a revolute joint on 0 0 -1 takes an offset."""
    (tmp_path / "small.urdf").write_text(SMALL)
    robot = load_robot(tmp_path / "small.urdf")
    assert robot.model.nq == 7 + 3
    assert [offset_key(robot, j) for j in ("turn", "slide", "wrist")] == ["turn_off_deg", "slide_off_mm",
                                                                           "wrist_off_deg"]
    assert joint_columns(robot) == ("turn_deg", "slide_mm", "wrist_deg")
    assert robot.urdf == SMALL  # the file's text: continuous stays continuous in a calibrated URDF
    assert TreeBatch.build(robot.model) is not None  # one coordinate each: the batch evaluator takes it


def test_small_robot_offsets_recovered_with_readings_beyond_half_a_turn(tmp_path):
    """Plain Pinocchio (the wrist as cos, sin) makes the points; the three offsets come back."""
    (tmp_path / "small.urdf").write_text(SMALL)
    readings = _small_readings(30, 3)
    assert np.abs(readings[:, 2]).max() > 400.0
    points = _plain_points(SMALL, "tool", {}, _small_true_rows(readings))
    project = _point_project(tmp_path, "small.urdf", "tool", "", '["offsets"]',
                             ["turn_deg", "slide_mm", "wrist_deg", "x_mm", "y_mm", "z_mm"],
                             [[*r, *(1e3 * p)] for r, p in zip(readings, points)])
    result = _calibrate(project, tmp_path)
    _assert_recovered(result, SMALL_TRUTH)


def test_small_robot_offset_derivatives_match_finite_differences(tmp_path):
    """The exact derivatives of the three offset keys and of the readings, against central
    differences, through the tree evaluator and through Pinocchio alike."""
    (tmp_path / "small.urdf").write_text(SMALL)
    robot = load_robot(tmp_path / "small.urdf")
    keys = tuple(SMALL_TRUTH)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    values = to_si(SMALL_TRUTH)
    kinematics.set_parameters(values)
    for reading in _small_readings(4, 4) * SMALL_SCALES:
        by_keys, by_readings = _finite_differences(kinematics, "tool", reading, keys, values)
        kinematics.solve(reading)
        one = kinematics.frame_derivatives("tool", keys)
        many = kinematics.frame_derivatives_many("tool", reading[None], keys)
        for exact in (one.d_position_d_parameters, many.d_position_d_parameters[0]):
            assert np.abs(exact - by_keys).max() < 1e-8
        for exact in (one.d_position_d_actuated, many.d_position_d_actuated[0]):
            assert np.abs(exact - by_readings).max() < 1e-8
    # the slide's offset moves the tool along the slide's own axis, in the world: R_l1 R0 (0, -1, 0)
    kinematics.solve(np.zeros(3))
    axis = pin.rpy.rpyToMatrix(0.3, -0.2, 0.5) @ np.array([0.0, -1.0, 0.0])
    turned = pin.rpy.rpyToMatrix(0.0, 0.0, -values["turn_off_deg"]) @ axis
    assert np.allclose(kinematics.frame_derivatives("tool", ("slide_off_mm",)).d_position_d_parameters[:, 0], turned)


def test_an_oblique_revolute_axis_refuses_an_offset(tmp_path):
    (tmp_path / "oblique.urdf").write_text(SMALL.replace('<axis xyz="0 0 -1"/>', '<axis xyz="1 1 0"/>'))
    robot = load_robot(tmp_path / "oblique.urdf")
    with pytest.raises(InvalidInputError, match=r"oblique axis \(0.707107, 0.707107, 0\).*\+-x, \+-y or \+-z"):
        robot_parameters(robot, ["turn_off_deg"])


MIMIC = """<robot name="folding">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="fold" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="follow" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.25 0.01 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="fold" multiplier="-0.5" offset="0.1"/></joint>
</robot>
"""


def test_a_mimic_joint_follows_its_read_master(tmp_path):
    """The file holds yaw and fold; follow = -0.5 fold + 0.1 rad, set by hand in plain Pinocchio
    from the master's true angle (reading + offset): the offsets come back, and the mimic has no
    column in a file written back."""
    (tmp_path / "folding.urdf").write_text(MIMIC)
    truth = {"yaw_off_deg": -0.3, "fold_off_deg": 0.6}
    rng = np.random.default_rng(5)
    readings = rng.uniform(-80, 80, (25, 2))
    rows = []
    for yaw, fold in readings:
        true_fold = math.radians(fold + truth["fold_off_deg"])
        rows.append({"yaw": math.radians(yaw + truth["yaw_off_deg"]), "fold": true_fold, "follow": -0.5 * true_fold + 0.1})
    points = _plain_points(MIMIC, "l3", {}, rows)
    project = _point_project(tmp_path, "folding.urdf", "l3", "", '["offsets"]', ["yaw_deg", "fold_deg", "x_mm", "y_mm",
                             "z_mm"], [[*r, *(1e3 * p)] for r, p in zip(readings, points)])
    loaded = load_project(project)
    robot = loaded.robot
    assert robot.read_joints == ("yaw", "fold") and robot.actuated_joints == ("yaw", "fold", "follow")
    data = loaded.measurements[0]
    assert np.allclose(data.actuated[:, 2], -0.5 * np.radians(readings[:, 1]) + 0.1, atol=1e-15)
    assert group_keys(robot, "offsets") == ("yaw_off_deg", "fold_off_deg")
    header = render_measurement_csv(robot, data.measurement, data.actuated, data.observed).splitlines()[0]
    assert header == "yaw_deg,fold_deg,x_mm,y_mm,z_mm"
    urdf = tmp_path / "calibrated.urdf"
    result = _calibrate(project, tmp_path, "--urdf", str(urdf))
    _assert_recovered(result, truth)
    # the calibrated file, its mimic set by hand from the recorded master, gives the points
    recorded = [{"yaw": math.radians(yaw), "fold": math.radians(fold), "follow": -0.5 * math.radians(fold) + 0.1}
                for yaw, fold in readings]
    assert np.abs(_plain_points(urdf, "l3", {}, recorded) - points).max() < 1e-9


def test_the_master_offset_carries_to_the_mimic_exactly(tmp_path):
    """The fold offset turns the mimic by -0.5 times itself: derivatives against finite differences."""
    (tmp_path / "folding.urdf").write_text(MIMIC)
    robot = load_robot(tmp_path / "folding.urdf")
    keys = ("yaw_off_deg", "fold_off_deg")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    values = to_si({"yaw_off_deg": 0.2, "fold_off_deg": -0.4})
    kinematics.set_parameters(values)
    read = np.radians([[30.0, -20.0], [-60.0, 45.0]])
    for reading in actuated_readings(robot, read):
        by_keys, _ = _finite_differences(kinematics, "l3", reading, keys, values)
        kinematics.solve(reading)
        assert np.abs(kinematics.frame_derivatives("l3", keys).d_position_d_parameters - by_keys).max() < 1e-8


# ------------------------------------------------------------------ TIAGo: the arm only
def test_tiago_data_with_only_the_arm_calibrate_its_offsets(tiago_urdf, tmp_path):
    """TIAGo (wheels, torso lift, head, a hand of 38 joints): the files hold the 7 arm columns; the
    torso is held at 150 mm, everything else at 0; the arm's offsets come back noise-free."""
    truth = {f"{j}_off_deg": 0.08 * (i + 1) * (-1) ** i for i, j in enumerate(TIAGO_ARM)}
    rng = np.random.default_rng(6)
    readings = rng.uniform(-1.2, 1.2, (30, 7)) + np.array([1.3, -0.2, -1.0, 1.0, 0.0, 0.0, 0.0])
    rows = [{j: q + math.radians(truth[f"{j}_off_deg"]) for j, q in zip(TIAGO_ARM, r)} for r in readings]
    points = _plain_points(tiago_urdf, "arm_tool_link", {"torso_lift_joint": 0.15}, rows)
    actuated = "[" + ", ".join(f'"{j}"' for j in TIAGO_ARM) + "]"
    project = _point_project(
        tmp_path, str(tiago_urdf), "arm_tool_link", f"actuated = {actuated}\nhold = {{ torso_lift_joint = 150.0 }}",
        '["offsets"]', [f"{j}_deg" for j in TIAGO_ARM] + ["x_mm", "y_mm", "z_mm"],
        [[*np.degrees(r), *(1e3 * p)] for r, p in zip(readings, points)],
    )
    loaded = load_project(project)
    assert loaded.robot.read_joints == TIAGO_ARM and loaded.robot.model.nq == 7 + 7
    assert len(load_robot(tiago_urdf).read_joints) == 48  # without actuated: every movable joint
    assert dict(loaded.robot.held)["torso_lift_joint"] == pytest.approx(0.15)
    _assert_recovered(_calibrate(project, tmp_path), truth)


# ------------------------------------------------------------------ columns and keys at fault
def _small_project(tmp_path: Path, columns: list[str], robot_lines: str = "") -> Path:
    (tmp_path / "small.urdf").write_text(SMALL)
    readings = _small_readings(12, 7)
    points = _plain_points(SMALL, "tool", {}, _small_true_rows(readings))
    return _point_project(tmp_path, "small.urdf", "tool", robot_lines, '["offsets"]', columns,
                          [[*r, 0.5, *(1e3 * p)] for r, p in zip(readings, points)])


def test_extra_columns_are_ignored_and_named_once(tmp_path, capsys):
    project = _small_project(tmp_path, ["turn_deg", "slide_mm", "wrist_deg", "t", "x_mm", "y_mm", "z_mm"])
    result = _calibrate(project, tmp_path)
    _assert_recovered(result, SMALL_TRUTH)
    printed = capsys.readouterr().out
    assert printed.count("ignored column(s) 't'") == 1
    assert result["ignored_columns"] == {str(tmp_path / "marker.csv"): ["t"]}
    data = read_measurement_csv(tmp_path / "marker.csv", load_robot(tmp_path / "small.urdf"),
                                PointMeasurement("marker", "tool", MARKER))
    assert data.ignored_columns == ("t",) and data.subset([0, 1]).ignored_columns == ("t",)


def test_a_misspelt_joint_column_names_the_ignored_one_like_it(tmp_path, capsys):
    project = _small_project(tmp_path, ["turn_deg", "slide_mm", "wrist_dg", "t", "x_mm", "y_mm", "z_mm"])
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "missing column 'wrist_deg' (the file has 'wrist_dg', ignored" in err


@pytest.mark.parametrize("lines,expected", [
    ('actuated = ["turn", "slid"]', "robot.actuated: 'slid' is no joint of small; valid (closest first): slide, "),
    ('actuated = ["turn", "turn"]', "robot.actuated: 'turn' is named twice"),
    ('actuated = ["turn"]\nhold = { turn = 1.0 }', "robot.hold.turn: 'turn' is also in actuated"),
    ('actuated = ["turn"]\nhold = { wrsit = 1.0 }', "robot.hold.wrsit: 'wrsit' is no joint of small; valid (closest "
                                                    "first): wrist, "),
    ('actuated = ["turn"]\nhold = { wrist = "ten" }', "robot.hold.wrist: must be a number"),
    ('actuated = "turn"', "robot.actuated: must be a non-empty list of joint names"),
    ("hold = 5.0", "robot.hold: must be a table"),
])
def test_bad_actuated_and_hold_keys_are_one_line_errors(tmp_path, capsys, lines, expected):
    project = _small_project(tmp_path, ["turn_deg", "slide_mm", "wrist_deg", "t", "x_mm", "y_mm", "z_mm"], lines)
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err


def test_a_mimic_joint_cannot_be_read_nor_held_and_a_held_joint_takes_no_key(tmp_path, capsys):
    (tmp_path / "folding.urdf").write_text(MIMIC)
    robot = load_robot(tmp_path / "folding.urdf")
    for actuated, hold in ((["yaw", "follow"], {}), (["yaw"], {"follow": 0.1})):
        with pytest.raises(InvalidInputError, match="'follow' follows 'fold' .* name 'fold' instead"):
            select_joints(robot, actuated, hold)
    held = select_joints(robot, ["yaw"], {"fold": 0.2})
    assert dict(held.held) == pytest.approx({"fold": 0.2, "follow": -0.5 * 0.2 + 0.1})
    for key in ("fold_off_deg", "fold_px_mm"):
        with pytest.raises(InvalidInputError, match="'fold' is held"):
            robot_parameters(held, [key])


def test_the_command_line_exits_2_with_one_line_for_an_unknown_actuated_joint(tmp_path):
    project = _small_project(tmp_path, ["turn_deg", "slide_mm", "wrist_deg", "t", "x_mm", "y_mm", "z_mm"],
                             'actuated = ["turn", "slide", "wirst"]')
    run = subprocess.run([sys.executable, "-m", "identification.cli", "calibrate", str(project), "--quiet"],
                         capture_output=True, text=True)
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1
    assert "robot.actuated: 'wirst' is no joint of small; valid (closest first): wrist" in run.stderr


# ------------------------------------------------------------------ a closed chain: loop joints stay passive
FOUR_BAR = """<robot name="fourbar">
  <link name="base"/><link name="link1"/><link name="coupler"/><link name="link3"/>
  <link name="coupler_end"/><link name="link3_end"/><link name="hand"/><link name="flap_link"/>
  <joint name="A" type="revolute"><parent link="base"/><child link="link1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="B" type="revolute"><parent link="link1"/><child link="coupler"/><origin xyz="0 0.2 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="coupler_tip" type="fixed"><parent link="coupler"/><child link="coupler_end"/><origin xyz="0.3 0 0"/></joint>
  <joint name="C" type="revolute"><parent link="base"/><child link="link3"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="link3_tip" type="fixed"><parent link="link3"/><child link="link3_end"/><origin xyz="0 0.2 0"/></joint>
  <joint name="tool" type="revolute"><parent link="coupler"/><child link="hand"/><origin xyz="0.15 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="flap" type="prismatic"><parent link="base"/><child link="flap_link"/><origin xyz="0 -0.1 0"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <loop_closure name="parallelogram" type="point" frame1="coupler_end" frame2="link3_end"/>
  <actuated_joint name="A"/><actuated_joint name="tool"/><actuated_joint name="flap"/>
</robot>
"""


def test_joints_inside_a_loop_stay_passive_and_the_others_are_held(tmp_path):
    """A parallelogram driven by A, with a tool on its coupler and a flap beside it: with the flap
    held, B and C (inside the loop) stay passive and the coupler moves as the closed form says,
    ``(0.3 - 0.2 sin a, 0.2 cos a)``, its tool ``0.15`` behind the end."""
    (tmp_path / "fourbar.urdf").write_text(FOUR_BAR)
    robot = load_robot(tmp_path / "fourbar.urdf")
    for actuated in (["A", "tool"], None):
        held = select_joints(robot, actuated, {"flap": 0.005})
        assert held.actuated_joints == ("A", "tool") and dict(held.held) == {"flap": 0.005}
        assert {"B", "C"} <= set(held.model.names) and "flap" not in held.model.names
        kinematics = ClosedChainKinematics(held)
        for angle in (-0.6, 0.0, 0.4, 1.1):
            kinematics.solve([angle, 0.3])
            end = kinematics.frame_placement("coupler_end").translation
            assert np.allclose(end, [0.3 - 0.2 * math.sin(angle), 0.2 * math.cos(angle), 0.0], atol=1e-10)
            assert np.allclose(kinematics.frame_placement("hand").translation, end - [0.15, 0.0, 0.0], atol=1e-10)
        assert np.allclose(kinematics.frame_placement("flap_link").translation, [0.005, -0.1, 0.0])
        with pytest.raises(InvalidInputError, match="hold: 'B' is inside loop 'parallelogram': the loops solve it"):
            select_joints(robot, actuated, {"B": 0.1})
