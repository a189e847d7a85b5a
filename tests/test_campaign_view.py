"""The campaign scene read back from its static HTML and compared with the campaign itself."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import CHROMIUM_FLAGS, chromium_executable, count_colour, require, simulate_campaign

require("meshcat")

import viz  # noqa: E402
from delta_pin import to_si  # noqa: E402
from delta_pin.robots import load_robot  # noqa: E402
from identification.delta4 import view as cv  # noqa: E402
from identification.delta4.edge_stage import EdgeStage  # noqa: E402
from identification.delta4.files import write_edges_csv, write_plane_csv  # noqa: E402
from identification.delta4.plane_stage import PlaneStage, group_plane_readings  # noqa: E402
from identification.delta4.procedure import calibrate, calibration_kinematics  # noqa: E402
from identification.delta4.setup import paper_setup, write_setup  # noqa: E402
from identification.outputs.text_files import write_json  # noqa: E402
from meshcat_html import parse_scene  # noqa: E402

TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "delta_z_deg": -1.0, "d_x_mm": 2.0, "d_y_mm": -5.0,
    "d_z_mm": -1.0, "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
}
# meshcat stores vertices as float32: 0.65 m is resolved to 6e-8 m.
FLOAT32_M = 1e-7


@pytest.fixture(scope="module")
def campaign():
    setup = paper_setup()
    robot = load_robot(setup.robot)
    _, plane, edges = simulate_campaign(setup, robot, TRUTH)
    return setup, robot, plane, edges


@pytest.fixture(scope="module")
def truth_scene(campaign):
    setup, _, plane, edges = campaign
    with cv.build_campaign_scene(setup, plane, edges, TRUTH) as viewer:
        return parse_scene(viewer.static_html())


def _true_kinematics(robot, setup):
    kin = calibration_kinematics(robot, setup)
    kin.set_parameters(to_si(TRUTH))
    return kin


def test_one_ray_per_visit_and_detection(campaign, truth_scene) -> None:
    setup, robot, plane, edges = campaign
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    assert len(visits) == 100 * 2
    starts, ends, _ = truth_scene.segments("/meshcat/rays/plane")
    assert len(starts) == len(visits)
    assert len(truth_scene.vertices_world("/meshcat/hits/plane")) == len(visits)
    edge_starts, edge_ends, _ = truth_scene.segments("/meshcat/rays/edges")
    assert len(edge_starts) == len(edges) == 32
    # Ray origins are the laser origins of an independent kinematics at the truth.
    kin = _true_kinematics(robot, setup)
    origins = np.array([kin.frame_placement("laser", v.joints).translation for v in visits])
    np.testing.assert_allclose(starts, origins, atol=FLOAT32_M)
    edge_origins = np.array([kin.frame_placement("laser", q).translation for q in edges.joints])
    np.testing.assert_allclose(edge_starts, edge_origins, atol=FLOAT32_M)


def test_plane_hits_on_the_plane(campaign, truth_scene) -> None:
    setup, robot, plane, _ = campaign
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage = PlaneStage(calibration_kinematics(robot, setup), visits, setup.plane_height, (), to_si(TRUTH))
    _, hits, _ = stage.rays(np.zeros(0))
    assert np.max(np.abs(hits[:, 2] - setup.plane_height)) < 1e-9
    _, drawn, _ = truth_scene.segments("/meshcat/rays/plane")
    np.testing.assert_array_equal(drawn, hits.astype(np.float32))
    assert np.max(np.abs(drawn[:, 2] - setup.plane_height)) < FLOAT32_M
    # The plane's top face is at h_P and covers every hit and cylinder.
    corners = truth_scene.box_corners_world("/meshcat/plane")
    assert math.isclose(corners[:, 2].max(), setup.plane_height, abs_tol=1e-12)
    for point in [*hits[:, :2], *(np.array(c.center) for c in setup.cylinders)]:
        assert np.all(corners[:, :2].min(axis=0) < point) and np.all(point < corners[:, :2].max(axis=0))


def test_edge_spots_on_rims_at_the_truth(campaign, truth_scene) -> None:
    setup, _, _, edges = campaign
    _, spots, colors = truth_scene.segments("/meshcat/rays/edges")
    for index, spot in zip(edges.cylinder, spots):
        cylinder = setup.cylinders[index]
        assert math.isclose(spot[2], cylinder.top, abs_tol=FLOAT32_M)
        assert math.isclose(math.dist(spot[:2], cylinder.center), cylinder.radius, abs_tol=1e-6)
    # Zero residual is drawn blue.
    np.testing.assert_allclose(colors, np.tile([0.0, 0.0, 1.0], (len(spots), 1)), atol=1e-6)


def test_nominal_colours_are_the_residuals(campaign) -> None:
    setup, robot, plane, _ = campaign
    with cv.build_campaign_scene(setup, plane, None, None, animate=False) as viewer:
        scene = parse_scene(viewer.static_html())
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    kin = calibration_kinematics(robot, setup)
    residual_mm = []
    for visit in visits:
        p = kin.frame_placement("laser", visit.joints)
        o, u = p.translation, -p.rotation[:, 2]
        residual_mm.append(((setup.plane_height - o[2]) / u[2] - visit.mean) * 1e3)
    assert max(np.abs(residual_mm)) > cv.RESIDUAL_MAX_MM  # the nominal misfit reaches red
    _, _, colors = scene.segments("/meshcat/rays/plane")
    expected = viz.colormap(np.abs(residual_mm), 0.0, cv.RESIDUAL_MAX_MM)
    np.testing.assert_allclose(colors, expected, atol=1e-6)


def test_robot_links_at_closed_chain_fk(campaign, truth_scene) -> None:
    setup, robot, plane, edges = campaign
    kin = _true_kinematics(robot, setup)
    q = kin.solve(group_plane_readings(plane.knot, plane.joints, plane.distance)[0].joints)
    assert np.max(np.abs(kin.loop_residual(q))) < 1e-9
    data = kin.model.createData()
    geometry_data = pin.GeometryData(robot.visual_model)
    pin.forwardKinematics(kin.model, data, q)
    pin.updateGeometryPlacements(kin.model, data, robot.visual_model, geometry_data)
    for i, g in enumerate(robot.visual_model.geometryObjects):
        drawn = truth_scene.world_transform(f"/meshcat/{cv.ROBOT_PATH}/{g.name}")
        np.testing.assert_allclose(drawn, geometry_data.oMg[i].homogeneous, atol=1e-6, err_msg=g.name)
    # The loops are closed in the drawing too: each forearm's end meets the plate joint.
    assert truth_scene.object_type(f"/meshcat/{cv.ROBOT_PATH}/plate_0") == "Mesh"


def test_cylinders_at_their_centres(campaign, truth_scene) -> None:
    setup = campaign[0]
    for i, cylinder in enumerate(setup.cylinders):
        bottom, top = truth_scene.cylinder_axis_world(f"/meshcat/cylinders/{i}")
        np.testing.assert_allclose(top, [*cylinder.center, cylinder.top], atol=1e-12)
        np.testing.assert_allclose(bottom, [*cylinder.center, setup.plane_height], atol=1e-12)
        assert math.isclose(truth_scene.geometry(f"/meshcat/cylinders/{i}")["radiusTop"], cylinder.radius)


def test_animation_shows_each_ray_in_its_frame(campaign, truth_scene) -> None:
    _, _, plane, edges = campaign
    tracks = truth_scene.animation_tracks()
    n_visits = len(group_plane_readings(plane.knot, plane.joints, plane.distance))
    rays = [f"/meshcat/animation/plane/{i}" for i in range(n_visits)]
    rays += [f"/meshcat/animation/edges/{j}" for j in range(len(edges))]
    shown_at = []
    for ray in rays:
        keys = tracks[ray]["visible"]
        shown = [frame for frame, value in keys if value]
        assert len(shown) == 1, ray
        shown_at.append(shown[0])
    assert shown_at == sorted(shown_at) and len(set(shown_at)) == len(rays)
    # The robot moves in every frame of the plane visits.
    robot_track = tracks[f"/meshcat/{cv.ROBOT_PATH}/plate_0"]["position"]
    assert len(robot_track) >= len(rays)


def test_live_callback_redraws_and_leaves_the_fit_alone(campaign) -> None:
    setup, robot, plane, edges = campaign
    plain = calibrate(calibration_kinematics(robot, setup), setup, plane, edges)
    states = []
    with viz.SceneViewer(server=False) as viewer:
        view = cv.CampaignView(viewer, robot, setup)
        callback = cv.live_callback(view)

        def watched(state):
            states.append(state)
            callback(state)

        result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges, callback=watched)
        scene = parse_scene(viewer.static_html())
    # Same fit: the extra solves only change the warm start of the closed-chain solver
    # (differences at the 1e-12 level, the solver's tolerance).
    assert result.parameters == pytest.approx(plain.parameters, abs=1e-9)
    assert callback.updates == len(states) > 4
    assert {s.stage for s in states} == {"plane", "edges"}
    assert callback.last is states[-1]
    # The last drawn rays are those of each stage's final estimate (stage 1 holds the
    # edge parameters at 0, so its plane rays are drawn without them).
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    final = to_si(result.parameters)
    stage1 = to_si(result.plane.estimates)
    _, hits, _ = PlaneStage(calibration_kinematics(robot, setup), visits, setup.plane_height, (), stage1).rays(
        np.zeros(0)
    )
    _, drawn, plane_colors = scene.segments("/meshcat/rays/plane")
    np.testing.assert_allclose(drawn, hits, atol=1e-6)
    stage = EdgeStage(calibration_kinematics(robot, setup), edges.cylinder, edges.joints, setup.cylinders, (), final)
    _, spots = stage.spots(np.zeros(0))
    _, drawn_spots, edge_colors = scene.segments("/meshcat/rays/edges")
    np.testing.assert_allclose(drawn_spots, spots, atol=1e-6)
    blue = np.array([0.0, 0.0, 1.0])
    assert np.allclose(plane_colors, blue, atol=1e-3) and np.allclose(edge_colors, blue, atol=1e-3)


def test_live_callback_in_the_joint_stage(campaign) -> None:
    setup, robot, plane, edges = campaign
    with viz.SceneViewer(server=False) as viewer:
        callback = cv.live_callback(cv.CampaignView(viewer, robot, setup), every=2)
        calibrate(calibration_kinematics(robot, setup), setup, plane, edges, joint=True, callback=callback)
        scene = parse_scene(viewer.static_html())
    assert callback.last is not None and callback.last.stage == "joint"
    assert len(scene.segments("/meshcat/rays/plane")[0]) == 200


def test_view_command_writes_one_page(campaign, tmp_path: Path) -> None:
    setup, _, plane, edges = campaign
    write_setup(setup, tmp_path / "setup.toml")
    write_plane_csv(plane, tmp_path / "plane.csv")
    write_edges_csv(edges, tmp_path / "edges.csv")
    write_json({"parameters": TRUTH, "std": {}}, tmp_path / "result.json")
    location, viewer = cv.view_campaign(
        tmp_path / "setup.toml", tmp_path / "plane.csv", tmp_path / "edges.csv",
        tmp_path / "result.json", tmp_path / "view.html",
    )
    assert viewer is None and Path(location) == (tmp_path / "view.html").resolve()
    html = Path(location).read_text(encoding="utf-8")
    assert f"red {cv.RESIDUAL_MAX_MM:g} mm" in html.split("</title>")[0]
    scene = parse_scene(html)
    assert len(scene.segments("/meshcat/rays/plane")[0]) == 200
    assert len(scene.segments("/meshcat/rays/edges")[0]) == 32
    assert not list(tmp_path.glob(".*.tmp"))


def test_serve_forever_closes_the_viewer_on_ctrl_c() -> None:
    closed = []

    class FakeViewer:
        def close(self) -> None:
            closed.append(True)

    def interrupted(_: float) -> None:
        raise KeyboardInterrupt

    cv.serve_forever(FakeViewer(), sleep=interrupted)
    assert closed == [True]


# ---------------------------------------------------------------- browser

@pytest.mark.browser
def test_campaign_page_renders(campaign, tmp_path: Path) -> None:
    sync_playwright = require("playwright.sync_api").sync_playwright
    image = require("PIL.Image", "pip install pillow")

    setup, _, plane, edges = campaign
    path = cv.write_campaign_html(setup, plane, edges, None, tmp_path / "campaign.html")
    census_js = """() => {
        const out = [];
        window.viewer.scene.traverse(o => {
            if (o.isMesh || o.isLineSegments || o.isPoints) {
                out.push({type: o.type, name: o.parent.name,
                          parent: o.parent.parent ? o.parent.parent.name : null});
            }
        });
        return out;
    }"""
    executable = chromium_executable()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, args=list(CHROMIUM_FLAGS))
        try:
            page = browser.new_page(viewport={"width": 800, "height": 600})
            page.goto(path.as_uri())
            page.wait_for_function(
                f"() => window.viewer && ({census_js})().filter(o => o.parent === 'cylinders').length >= 8",
                timeout=20_000,
            )
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
            census = page.evaluate(census_js)
            png = page.screenshot()
        finally:
            browser.close()
    robot = {o["name"] for o in census if o["parent"] == cv.ROBOT_PATH and o["type"] == "Mesh"}
    assert len(robot) == 19
    assert [o["type"] for o in census if o["name"] == "plane" and o["parent"] == "meshcat"] == ["Mesh"]
    assert sum(o["parent"] == "cylinders" and o["type"] == "Mesh" for o in census) == 8
    rays = {(o["parent"], o["name"]): o["type"] for o in census if o["parent"] == "rays"}
    assert rays == {("rays", "plane"): "LineSegments", ("rays", "edges"): "LineSegments"}
    assert image.open(io.BytesIO(png)).size == (800, 600)
    assert count_colour(png, cv.CYLINDER_RGB) > 300
    assert count_colour(png, (1.0, 0.0, 0.0)) + count_colour(png, (0.0, 1.0, 0.0)) > 50
