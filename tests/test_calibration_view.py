"""The generic calibration view: the scene of any project checked against plain Pinocchio and the
kinds' closed forms, its page read back, and the page rendered by a real chromium."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import CHROMIUM_FLAGS, chromium_executable, require

require("meshcat")

from identification.cli import main  # noqa: E402
from identification.project.project_file import load_project  # noqa: E402
from identification.view.drawing import robot_visuals, scene_page  # noqa: E402
from identification.view.scene import (  # noqa: E402
    ModelState,
    calibration_scene,
    magnification_for,
    nominal_values,
    solution_models,
)
from meshcat_html import parse_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# meshcat stores vertices as float32: a metre is resolved to 6e-8 m
FLOAT32_M = 2e-7
UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
              "wrist_3_joint")
UR5_VISUALS = 7  # base, shoulder, upper arm, forearm, three wrists: one .dae each


def _example(tmp_path_factory, name: str) -> Path:
    folder = tmp_path_factory.mktemp(name) / name
    shutil.copytree(ROOT / "examples" / name, folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py")], check=True, capture_output=True)
    return folder


@pytest.fixture(scope="module")
def ur5(tmp_path_factory, ur5_urdf) -> Path:
    return _example(tmp_path_factory, "ur5")


@pytest.fixture(scope="module")
def delta(tmp_path_factory) -> Path:
    return _example(tmp_path_factory, "delta4_laser")


def _plain_ur5(folder: Path):
    """The example's URDF in plain Pinocchio, on a free-flyer at the world origin."""
    model = pin.buildModelFromUrdf(str(folder / "ur5_robot.urdf"), pin.JointModelFreeFlyer())
    return model, model.createData()


def _plain_q(model, readings_rad) -> np.ndarray:
    q = pin.neutral(model)
    for joint, value in zip(UR5_JOINTS, readings_rad):
        q[model.joints[model.getJointId(joint)].idx_q] = value
    return q


def _csv(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:]])


# ---------------------------------------------------------------- the scene's content


def test_point_rows_are_plain_pinocchio_predictions_and_the_readings(ur5) -> None:
    project = load_project(ur5 / "tracker.toml")
    problem = project.problem()
    scene = calibration_scene(problem, [ModelState("nominal", "nominal", nominal_values(problem))])
    layer = scene.model("nominal").layers[0]
    header, rows = _csv(ur5 / "tracker.csv")
    model, data = _plain_ur5(ur5)
    tool = model.getFrameId("tool0")
    point = np.array([0.05, 0.0, 0.10])  # point_mm of tracker.toml
    expected = []
    for row in rows:
        pin.framesForwardKinematics(model, data, _plain_q(model, np.radians(row[:6])))
        expected.append(data.oMf[tool].act(point))
    assert len(layer) == len(rows) == 50
    np.testing.assert_allclose(layer.predicted, expected, atol=1e-9)
    np.testing.assert_allclose(layer.measured, rows[:, 6:9] * 1e-3, atol=1e-12)
    # the colour's figure: the residual in units of the stated 0.01 mm, rms over x, y, z
    z = np.sqrt(np.mean(((np.array(expected) - rows[:, 6:9] * 1e-3) / 0.01e-3) ** 2, axis=1))
    np.testing.assert_allclose(layer.noise_units, z, rtol=1e-6)
    # the robot at each pose: the rows' readings, through the same plain model
    np.testing.assert_allclose(scene.model("nominal").q[:, 7:], np.radians(rows[:, :6]), atol=1e-12)


def test_calibrated_rows_carry_the_solutions_residuals_and_outliers(ur5, tmp_path) -> None:
    shutil.copytree(ur5, tmp_path / "ur5")
    header, rows = _csv(tmp_path / "ur5" / "tracker.csv")
    rows[17, 6] += 2.0  # a bad reading: 2 mm against 0.01 mm of noise
    (tmp_path / "ur5" / "tracker.csv").write_text(
        ",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    solution = load_project(tmp_path / "ur5" / "tracker.toml").problem().solve(drop_unobservable=True)
    assert [o["line"] for o in solution.outliers()] == [19]  # row 17 is on line 19 (header is line 1)
    scene = calibration_scene(solution.problem, solution_models(solution))
    calibrated = scene.model("calibrated").layers[0]
    np.testing.assert_allclose(calibrated.predicted - calibrated.measured, solution.after[0], atol=1e-12)
    assert np.flatnonzero(calibrated.outlier).tolist() == [17]
    assert not scene.model("nominal").layers[0].outlier.any()
    np.testing.assert_allclose(scene.model("nominal").layers[0].residual, solution.before[0], atol=1e-12)


def test_pose_rows_draw_both_orientations(ur5) -> None:
    project = load_project(ur5 / "camera.toml")
    problem = project.problem()
    layer = calibration_scene(problem, [ModelState("nominal", "nominal", nominal_values(problem))]).models[0].layers[0]
    _, rows = _csv(ur5 / "camera.csv")
    model, data = _plain_ur5(ur5)
    tool = model.getFrameId("tool0")
    for k in (0, 13, 49):
        pin.framesForwardKinematics(model, data, _plain_q(model, np.radians(rows[k, :6])))
        np.testing.assert_allclose(layer.predicted[k], data.oMf[tool].translation, atol=1e-9)
        np.testing.assert_allclose(layer.predicted_rotation[k], data.oMf[tool].rotation, atol=1e-9)
        roll, pitch, yaw = np.radians(rows[k, 9:12])
        np.testing.assert_allclose(layer.measured_rotation[k], pin.rpy.rpyToMatrix(roll, pitch, yaw), atol=1e-12)
        np.testing.assert_allclose(layer.measured[k], rows[k, 6:9] * 1e-3, atol=1e-12)


def test_contact_readings_lie_on_the_plane_and_the_tip_above_it_by_the_residual(ur5) -> None:
    problem = load_project(ur5 / "probe.toml").problem()
    layer = calibration_scene(problem, [ModelState("nominal", "nominal", nominal_values(problem))]).models[0].layers[0]
    table = -0.200  # plane_point_mm of probe.toml, normal +z
    np.testing.assert_allclose(layer.measured[:, 2], table, atol=1e-12)
    np.testing.assert_allclose(layer.predicted[:, 2] - table, layer.residual[:, 0], atol=1e-12)
    np.testing.assert_allclose(layer.measured[:, :2], layer.predicted[:, :2], atol=1e-12)


def test_distance_and_edge_readings_at_the_measured_length_and_on_the_rims(delta) -> None:
    import tomllib

    problem = load_project(delta / "calibration.toml").problem()
    scene = calibration_scene(problem, [ModelState("nominal", "nominal", nominal_values(problem))])
    plane, edges = scene.models[0].layers
    _, rows = _csv(delta / "distance.csv")
    # the reading's point is the measured distance along the ray, the model's on the plane
    np.testing.assert_allclose(np.linalg.norm(plane.measured - plane.origin, axis=1), rows[:, -1] * 1e-3, atol=1e-12)
    np.testing.assert_allclose(plane.predicted[:, 2], -0.650, atol=1e-12)
    cylinders = tomllib.loads((delta / "calibration.toml").read_text())["measurements"][1]["cylinders"]
    _, edge_rows = _csv(delta / "edges.csv")
    for spot, target in zip(edges.measured, edge_rows[:, -1].astype(int)):
        c = cylinders[target]
        assert np.hypot(*(spot[:2] - np.array(c["center_mm"]) * 1e-3)) == pytest.approx(c["radius_mm"] * 1e-3, abs=1e-12)
        assert spot[2] == pytest.approx(c["top_mm"] * 1e-3, abs=1e-12)
    # one pose per plane visit (its samples share the joints) and one per edge crossing
    assert len(set(plane.pose.tolist())) + len(set(edges.pose.tolist())) == len(scene.poses)
    assert len(set(edges.pose.tolist())) == len(edges) == 32


def test_observed_from_a_declared_tracker_frame(ur5, tmp_path) -> None:
    """Readings in a tracker's own frame are drawn in the world through the tracker's placement."""
    folder = tmp_path / "ur5"
    shutil.copytree(ur5, folder)
    header, rows = _csv(folder / "tracker.csv")
    position, rpy = np.array([1.2, -0.4, 0.3]), np.array([0.1, -0.2, 0.7])
    R = pin.rpy.rpyToMatrix(*rpy)
    local = rows.copy()
    local[:, 6:9] = ((rows[:, 6:9] * 1e-3 - position) @ R) * 1e3
    (folder / "local.csv").write_text(
        ",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in local) + "\n")
    text = (folder / "tracker.toml").read_text().replace('data = "tracker.csv"', 'data = "local.csv"\nobserver = "tracker"')
    text = text.replace("[[measurements]]", "[[frames]]\nname = \"tracker\"\nparent = \"world\"\n"
                        f"position_mm = {(position * 1e3).tolist()}\nrpy_deg = {np.degrees(rpy).tolist()}\n\n"
                        "[[measurements]]", 1)
    (folder / "seen.toml").write_text(text)
    problem = load_project(folder / "seen.toml").problem()
    scene = calibration_scene(problem, [ModelState("nominal", "nominal", nominal_values(problem))])
    layer = scene.models[0].layers[0]
    np.testing.assert_allclose(layer.measured, rows[:, 6:9] * 1e-3, atol=1e-9)
    frame = scene.models[0].frames["tracker"]
    assert frame.shape == (len(scene.poses), 4, 4)
    np.testing.assert_allclose(frame[:, :3, 3], np.tile(position, (len(frame), 1)), atol=1e-12)
    np.testing.assert_allclose(frame[3, :3, :3], R, atol=1e-12)
    page = parse_scene(scene_page(scene, problem.kinematics.robot, animate=False))
    np.testing.assert_allclose(page.world_transform("/meshcat/nominal/frames/tracker")[:3, 3], position, atol=1e-12)


def test_magnification_is_a_round_factor_that_shows_the_errors() -> None:
    assert magnification_for(np.full(10, 1e-3), 1.0) == 50.0  # 5 % of 1 m over 1 mm
    assert magnification_for(np.full(10, 3e-5), 2.0) == 2000.0  # 0.1 m / 0.03 mm = 3333: 2000
    assert magnification_for(np.zeros(4), 1.0) == 1.0
    assert magnification_for(np.full(3, 0.5), 1.0) == 1.0


# ---------------------------------------------------------------- the page and the commands


@pytest.fixture(scope="module")
def camera_page(ur5, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("camera")
    result = out / "result.json"
    assert main(["calibrate", str(ur5 / "camera.toml"), "--json", str(result), "--quiet"]) == 0
    page = out / "camera.html"
    assert main(["view", str(ur5 / "camera.toml"), "--result", str(result), "--html", str(page)]) == 0
    return page, json.loads(result.read_text())


def test_page_has_one_object_per_row_and_the_robots_meshes(ur5, camera_page) -> None:
    page, result = camera_page
    text = page.read_text()
    scene = parse_scene(text)
    rows = 50
    for name in ("calibrated", "nominal"):
        base = f"/meshcat/{name}/measurements/camera"
        assert len(scene.vertices_world(f"{base}/predicted")) == rows
        assert len(scene.vertices_world(f"{base}/measured")) == rows
        assert len(scene.segments(f"{base}/errors")[0]) == rows
        assert len(scene.segments(f"{base}/predicted_axes")[0]) == 3 * rows
        assert len(scene.segments(f"{base}/measured_axes")[0]) == 3 * rows
        robot = [p for p in scene.object_paths(f"/meshcat/{name}/robot")]
        assert len(robot) == UR5_VISUALS
        assert {scene.geometry(p)["format"] for p in robot} == {"dae"}
    # the calibrated robot at the first pose, under the result's parameters: the predicted
    # points are the kinematics' (checked above), the errors magnified as the page states
    factor = float(re.search(r"calibrated \(solid\): errors drawn x([0-9.e+]+)", text).group(1))
    base = "/meshcat/calibrated/measurements/camera"
    starts, ends, _ = scene.segments(f"{base}/errors")
    problem = load_project(ur5 / "camera.toml").problem()
    from identification.view.scene import result_models

    states = result_models(problem, result["parameters"], result["noise"], result["outliers"])
    layer = calibration_scene(problem, states).model("calibrated").layers[0]
    np.testing.assert_allclose(starts, layer.predicted, atol=FLOAT32_M)
    np.testing.assert_allclose(ends, layer.predicted + factor * (layer.measured - layer.predicted), atol=FLOAT32_M)
    # one animation frame per pose, the robot's tool link where plain kinematics puts it
    tracks = scene.animation_tracks()
    assert len(tracks["/meshcat/calibrated/robot/wrist_3_link_0"]["position"]) == rows
    shown = [k for k, value in tracks["/meshcat/calibrated/poses/7"]["visible"] if value]
    assert shown == [7]


def test_view_dispatches_on_the_file(delta, tmp_path, capsys) -> None:
    from identification.delta4.setup import paper_setup, write_setup

    write_setup(paper_setup(), tmp_path / "setup.toml")
    assert main(["view", str(tmp_path / "setup.toml"), "--html", str(tmp_path / "campaign.html")]) == 0
    assert "campaign-legend" in (tmp_path / "campaign.html").read_text()
    assert main(["view", str(delta / "calibration.toml"), "--html", str(tmp_path / "project.html")]) == 0
    project_page = (tmp_path / "project.html").read_text()
    assert "calibration-legend" in project_page and "campaign-legend" not in project_page
    capsys.readouterr()
    assert main(["view", str(delta / "calibration.toml"), "--plane", "plane.csv"]) == 2
    assert "--plane and --edges are a campaign set-up's options" in capsys.readouterr().err
    assert main(["view", str(delta / "calibration.toml"), "--html", str(delta / "distance.csv")]) == 2
    assert "an output never replaces an input" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "setup.toml"), "--magnify", "10"]) == 2
    assert main(["view"]) == 2


def test_report_embeds_the_scene_once(ur5, tmp_path) -> None:
    report = tmp_path / "report.html"
    assert main(["calibrate", str(ur5 / "tracker.toml"), "--drop-unobservable", "--report", str(report), "--quiet"]) == 0
    text = report.read_text()
    assert text.count("<h2 id='scene'>") == 1
    srcdoc = html.unescape(re.search(r"<iframe id='scene-frame'[^>]*srcdoc=\"([^\"]*)\"", text).group(1))
    scene = parse_scene(srcdoc)
    assert len(scene.vertices_world("/meshcat/calibrated/measurements/tracker/predicted")) == 50
    assert len(scene.object_paths("/meshcat/calibrated/robot")) == UR5_VISUALS
    # the report's nominal ghost is a stick figure: the meshes are embedded once
    assert all(scene.geometry(p)["type"] != "_meshfile_geometry" for p in scene.object_paths("/meshcat/nominal/robot"))


def test_live_view_leaves_the_fit_alone_and_ends_on_the_solution(ur5) -> None:
    import viz
    from identification.view.live import LiveCalibrationView

    project = load_project(ur5 / "tracker.toml")
    plain = project.problem().solve(drop_unobservable=True)
    with viz.SceneViewer(server=False) as viewer:
        live = LiveCalibrationView(viewer, project.problem())
        seen = []

        def watch(state):
            seen.append(state)
            live(state)

        solution = project.problem().solve(drop_unobservable=True, callback=watch)
        before = parse_scene(viewer.static_html())
        live.show_solution(solution)
        after = parse_scene(viewer.static_html())
    assert solution.parameters == plain.parameters
    assert live.updates == len(seen) > 1 and live.last is seen[-1]
    assert seen[-1].keys == solution.fit.keys
    # the last redraw is the last evaluation's estimate; the end shows the solution's rows
    values = {**nominal_values(solution.problem), **dict(zip(seen[-1].keys, seen[-1].x))}
    last = calibration_scene(solution.problem, [ModelState("calibrated", "", values)]).models[0].layers[0]
    np.testing.assert_allclose(before.vertices_world("/meshcat/calibrated/measurements/tracker/predicted"),
                               last.predicted, atol=FLOAT32_M)
    final = calibration_scene(solution.problem, solution_models(solution)).model("calibrated").layers[0]
    np.testing.assert_allclose(after.vertices_world("/meshcat/calibrated/measurements/tracker/predicted"),
                               final.predicted, atol=FLOAT32_M)


def test_calibrate_view_serves_and_resolve_does_not_replay_it(ur5, tmp_path, capsys) -> None:
    result = tmp_path / "result.json"
    assert main(["calibrate", str(ur5 / "tracker.toml"), "--drop-unobservable", "--view", "--json", str(result),
                 "--quiet"]) == 0
    assert re.search(r"^viewer: http://127\.0\.0\.1:\d+/static/", capsys.readouterr().out, re.M)
    assert "--view" in json.loads(result.read_text())["record"]["command"]
    assert main(["resolve", str(result), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "--view" not in re.search(r"^solving again: (.*)$", out, re.M).group(1)
    assert "viewer:" not in out


# ---------------------------------------------------------------- robots without meshes


def test_a_robot_without_visuals_is_a_stick_figure(ur5, tmp_path) -> None:
    from viz.robot_geometry import stick_figure

    folder = tmp_path / "bare"
    shutil.copytree(ur5, folder)
    urdf = folder / "ur5_robot.urdf"
    urdf.write_text(re.sub(r"<visual>.*?</visual>", "", urdf.read_text(), flags=re.S))
    robot = load_project(folder / "tracker.toml").robot
    visuals, kind = robot_visuals(robot)
    assert kind == "a stick figure"
    model = robot.model
    data = model.createData()
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    q[3:7] = [0.0, 0.0, 0.0, 1.0]
    pin.forwardKinematics(model, data, q)
    geometry_data = pin.GeometryData(visuals)
    pin.updateGeometryPlacements(model, data, visuals, geometry_data)
    for joint in range(1, model.njoints):
        index = visuals.getGeometryId(f"joint:{model.names[joint]}")
        np.testing.assert_allclose(geometry_data.oMg[index].translation, data.oMi[joint].translation, atol=1e-12)
    # a rod runs from a joint to the next: its ends are the two joints' origins
    upper = model.getJointId("elbow_joint")
    rod = visuals.getGeometryId("rod:shoulder_lift_joint:elbow_joint")
    half = visuals.geometryObjects[rod].geometry.halfLength
    ends = [geometry_data.oMg[rod].act(np.array([0.0, 0.0, s * half])) for s in (-1.0, 1.0)]
    np.testing.assert_allclose(ends[1], data.oMi[upper].translation, atol=1e-12)
    np.testing.assert_allclose(ends[0], data.oMi[model.getJointId("shoulder_lift_joint")].translation, atol=1e-12)
    assert stick_figure(model).ngeoms == visuals.ngeoms


def test_the_urdf_copied_alone_finds_its_meshes_where_example_robot_data_is(ur5, robots_share) -> None:
    robot = load_project(ur5 / "tracker.toml").robot
    assert robot.visual_model.ngeoms == 0  # the calibration's loader looks beside the URDF only
    visuals, kind = robot_visuals(robot)
    assert kind == "its URDF's visuals" and visuals.ngeoms == UR5_VISUALS
    assert all(Path(g.meshPath).is_relative_to(robots_share) for g in visuals.geometryObjects)


# ---------------------------------------------------------------- in a real browser


@pytest.mark.browser
def test_page_renders_offline_with_meshes_and_one_object_per_row(camera_page) -> None:
    sync_playwright = require("playwright.sync_api", "pip install playwright (the browser is Debian's chromium)").sync_playwright
    page_path, _ = camera_page
    census_js = """() => {
        const out = [];
        window.viewer.scene.traverse(o => {
            if (o.isMesh || o.isLineSegments || o.isPoints) {
                const names = [];
                for (let p = o.parent; p; p = p.parent) { names.unshift(p.name); }
                out.push({type: o.type, path: names.join('/'), geometry: o.geometry.type,
                          vertices: o.geometry.attributes.position ? o.geometry.attributes.position.count : 0});
            }
        });
        return out;
    }"""
    requests: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_executable(), args=list(CHROMIUM_FLAGS))
        try:
            context = browser.new_context(offline=True)
            page = context.new_page()
            page.on("request", lambda r: requests.append(r.url))
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(page_path.as_uri())
            page.wait_for_function(
                f"() => window.viewer && ({census_js})().filter(o => o.path.includes('calibrated/robot')).length >= "
                f"{UR5_VISUALS}", timeout=60_000)
            census = page.evaluate(census_js)
            page.click("text=both")
            visible = page.evaluate("() => viewer.scene_tree.find(['meshcat', 'nominal']).object.visible")
        finally:
            browser.close()
    assert errors == []
    assert all(url.startswith(("file://", "data:", "about:")) for url in requests), requests
    robot = [o for o in census if "/calibrated/robot/" in o["path"] and o["type"] == "Mesh"]
    assert len(robot) == UR5_VISUALS and all(o["vertices"] > 1000 for o in robot)  # meshes, not primitives

    for name in ("calibrated", "nominal"):
        objects = {o["path"].split("/measurements/camera/")[1].split("/")[0]: o for o in census
                   if f"meshcat/{name}/measurements/camera/" in o["path"]}
        assert objects["predicted"]["vertices"] == 50 and objects["predicted"]["type"] == "Points"
        assert objects["measured"]["vertices"] == 50
        assert objects["errors"]["vertices"] == 2 * 50 and objects["errors"]["type"] == "LineSegments"
        assert objects["predicted_axes"]["vertices"] == 2 * 3 * 50
    assert visible is True
