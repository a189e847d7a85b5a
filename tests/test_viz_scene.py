"""Scene content checked by decoding meshcat's static HTML, without a browser."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import require, rot_z

require("meshcat")

import viz  # noqa: E402
from meshcat_html import parse_scene  # noqa: E402

COLOR_TOL = 0.5 / 255.0 + 1e-12


@pytest.fixture(scope="module")
def ur5(ur5_urdf: Path, robots_share: Path) -> tuple[pin.Model, pin.GeometryModel]:
    model, _, visual = pin.buildModelsFromUrdf(str(ur5_urdf), package_dirs=[str(robots_share)])
    return model, visual


def _toy_robot() -> tuple[pin.Model, pin.GeometryModel, dict[str, pin.SE3]]:
    """One revolute joint about z at height 0.3 m carrying a box, cylinder, sphere and capsule."""
    import coal

    model = pin.Model()
    joint_in_world = pin.SE3(np.eye(3), np.array([0.1, -0.2, 0.3]))
    jid = model.addJoint(0, pin.JointModelRZ(), joint_in_world, "turn")
    visual = pin.GeometryModel()
    # Cylinder lying along the joint's x axis: geometry z -> joint x.
    r_y = pin.utils.rotate("y", np.pi / 2)
    placements = {
        "box": pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.05])),
        "cylinder": pin.SE3(r_y, np.array([0.2, 0.0, 0.0])),
        "sphere": pin.SE3(np.eye(3), np.array([0.4, 0.0, 0.0])),
        "capsule": pin.SE3(np.eye(3), np.array([0.0, 0.3, 0.0])),
    }
    shapes = {
        "box": (coal.Box(0.1, 0.2, 0.3), [0.9, 0.1, 0.1, 1.0]),
        "cylinder": (coal.Cylinder(0.02, 0.4), [0.1, 0.9, 0.1, 1.0]),
        "sphere": (coal.Sphere(0.05), [0.1, 0.1, 0.9, 0.5]),
        "capsule": (coal.Capsule(0.03, 0.2), [0.5, 0.5, 0.1, 1.0]),
    }
    for name, (shape, color) in shapes.items():
        g = pin.GeometryObject(name, jid, jid, placements[name], shape)
        g.meshColor = np.array(color)
        visual.addGeometryObject(g)
    return model, visual, {"joint": joint_in_world, **placements}


@pytest.fixture()
def headless():
    viewer = viz.SceneViewer(server=False)
    try:
        yield viewer
    finally:
        viewer.close()


def test_headless_viewer_has_no_server(headless: viz.SceneViewer) -> None:
    assert headless.url is None
    with pytest.raises(viz.VizError):
        viz.SceneViewer("tcp://127.0.0.1:1", server=False)


def test_ur5_transforms_equal_pinocchio_placements(headless, ur5) -> None:
    model, visual = ur5
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, model.nq)
    headless.add_robot("ur5", model, visual)
    headless.display_robot("ur5", q)
    scene = parse_scene(headless.static_html())

    # Independent route: joint placements times the geometry's fixed placement.
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    assert scene.object_paths("/meshcat/ur5") == sorted(
        f"/meshcat/ur5/{g.name}" for g in visual.geometryObjects
    )
    for g in visual.geometryObjects:
        path = f"/meshcat/ur5/{g.name}"
        expected = (data.oMi[g.parentJoint] * g.placement).homogeneous
        np.testing.assert_allclose(scene.world_transform(path), expected, atol=1e-9)
        assert scene.object_type(path) == "Mesh"
        geometry = scene.geometry(path)
        assert geometry["type"] == "_meshfile" and geometry["format"] == "dae"
        np.testing.assert_allclose(scene.color(path), g.meshColor[:3], atol=COLOR_TOL)
        np.testing.assert_allclose(scene.object_matrix(path), np.diag([*g.meshScale, 1.0]))


def test_primitive_robot_closed_form(headless) -> None:
    model, visual, placement = _toy_robot()
    theta = 0.7
    headless.add_robot("toy", model, visual)
    headless.display_robot("toy", np.array([theta]))
    scene = parse_scene(headless.static_html())

    # World from geometry, written out by hand: joint origin, rotation about z, placement.
    R_joint = rot_z(theta)
    p_joint = placement["joint"].translation

    def world(name: str) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = R_joint @ placement[name].rotation
        T[:3, 3] = p_joint + R_joint @ placement[name].translation
        return T

    for name in ("box", "cylinder", "sphere", "capsule"):
        np.testing.assert_allclose(scene.world_transform(f"/meshcat/toy/{name}"), world(name), atol=1e-12)

    box = scene.geometry("/meshcat/toy/box")
    assert box["type"] == "BoxGeometry"
    assert (box["width"], box["height"], box["depth"]) == pytest.approx((0.1, 0.2, 0.3))
    np.testing.assert_allclose(scene.color("/meshcat/toy/box"), [0.9, 0.1, 0.1], atol=COLOR_TOL)

    cyl = scene.geometry("/meshcat/toy/cylinder")
    assert cyl["type"] == "CylinderGeometry"
    assert (cyl["height"], cyl["radiusTop"], cyl["radiusBottom"]) == pytest.approx((0.4, 0.02, 0.02))
    # three.js' cylinder axis (y) must land on the geometry's z axis, here the world direction
    # of the joint's x axis rotated by theta about z.
    bottom, top = scene.cylinder_axis_world("/meshcat/toy/cylinder")
    centre = world("cylinder")[:3, 3]
    axis = R_joint @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.abs((top - bottom) / 0.4), np.abs(axis), atol=1e-12)
    np.testing.assert_allclose(0.5 * (top + bottom), centre, atol=1e-12)

    sphere = scene.geometry("/meshcat/toy/sphere")
    assert sphere["type"] == "SphereGeometry" and sphere["radius"] == pytest.approx(0.05)
    material = scene.material("/meshcat/toy/sphere")
    assert material["opacity"] == pytest.approx(0.5) and material["transparent"]

    # Capsule: every vertex lies at the radius from the axis segment (z in [-0.1, 0.1]).
    assert scene.geometry("/meshcat/toy/capsule")["type"] == "BufferGeometry"
    v = scene.vertices("/meshcat/toy/capsule")
    nearest = np.column_stack([np.zeros(len(v)), np.zeros(len(v)), np.clip(v[:, 2], -0.1, 0.1)])
    np.testing.assert_allclose(np.linalg.norm(v - nearest, axis=1), 0.03, atol=1e-6)
    assert v[:, 2].min() == pytest.approx(-0.13, abs=1e-6)
    assert v[:, 2].max() == pytest.approx(0.13, abs=1e-6)


def test_plane_cylinders_segments_points(headless) -> None:
    headless.add_plane("table", height_m=0.25, size_m=(0.8, 0.6), center=(0.1, -0.1), color=(0.2, 0.7, 0.3))
    headless.add_cylinder("posts/a", (0.3, 0.2), 0.04, 0.25, 0.55, color=(0.9, 0.2, 0.8))
    headless.add_cylinder("posts/b", (-0.3, 0.1), 0.02, 0.0, 0.4, color=(0.9, 0.6, 0.1))
    starts = np.array([[0.0, 0.0, 1.0], [0.1, 0.2, 1.0], [0.3, -0.1, 0.9]])
    ends = np.array([[0.0, 0.0, 0.25], [0.15, 0.25, 0.25], [0.35, -0.15, 0.25]])
    colors = viz.colormap(np.array([0.0, 1.0, 2.0]), 0.0, 2.0)
    headless.set_segments("rays", starts, ends, colors)
    hits = ends + np.array([0.0, 0.0, 0.0])
    headless.set_points("hits", hits, (1.0, 1.0, 0.0), radius_m=0.01)
    scene = parse_scene(headless.static_html())

    assert scene.object_paths() == sorted(
        ["/meshcat/table", "/meshcat/posts/a", "/meshcat/posts/b", "/meshcat/rays", "/meshcat/hits"]
    )
    assert scene.geometry("/meshcat/table")["type"] == "BoxGeometry"
    corners = scene.box_corners_world("/meshcat/table")
    assert corners[:, 2].max() == pytest.approx(0.25, abs=1e-12)
    np.testing.assert_allclose([corners[:, 0].min(), corners[:, 0].max()], [-0.3, 0.5], atol=1e-12)
    np.testing.assert_allclose([corners[:, 1].min(), corners[:, 1].max()], [-0.4, 0.2], atol=1e-12)
    np.testing.assert_allclose(scene.color("/meshcat/table"), [0.2, 0.7, 0.3], atol=COLOR_TOL)

    posts = (("posts/a", (0.3, 0.2), 0.04, 0.25, 0.55), ("posts/b", (-0.3, 0.1), 0.02, 0.0, 0.4))
    for path, xy, radius, z0, z1 in posts:
        full = f"/meshcat/{path}"
        g = scene.geometry(full)
        assert g["type"] == "CylinderGeometry" and g["radiusTop"] == pytest.approx(radius)
        bottom, top = scene.cylinder_axis_world(full)
        np.testing.assert_allclose(bottom, [*xy, z0], atol=1e-12)
        np.testing.assert_allclose(top, [*xy, z1], atol=1e-12)
    np.testing.assert_allclose(scene.color("/meshcat/posts/a"), [0.9, 0.2, 0.8], atol=COLOR_TOL)

    assert scene.object_type("/meshcat/rays") == "LineSegments"
    assert scene.material("/meshcat/rays")["vertexColors"]
    s, e, c = scene.segments("/meshcat/rays")
    assert len(scene.vertices("/meshcat/rays")) == 2 * len(starts)
    np.testing.assert_allclose(s, starts, atol=1e-6)
    np.testing.assert_allclose(e, ends, atol=1e-6)
    np.testing.assert_allclose(c, [[0, 0, 1], [0, 1, 0], [1, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(scene.vertex_colors("/meshcat/rays")[1::2], c, atol=0)

    assert scene.object_type("/meshcat/hits") == "Points"
    np.testing.assert_allclose(scene.vertices_world("/meshcat/hits"), hits, atol=1e-6)
    assert scene.material("/meshcat/hits")["size"] == pytest.approx(0.02)
    # The hits were built on the plane: they must lie on its top face.
    np.testing.assert_allclose(scene.vertices_world("/meshcat/hits")[:, 2], corners[:, 2].max(), atol=1e-6)


def test_replacing_deleting_and_hiding(headless) -> None:
    headless.set_segments("rays", np.zeros((4, 3)), np.ones((4, 3)))
    headless.set_segments("rays", np.zeros((2, 3)), np.ones((2, 3)))
    headless.add_plane("gone", 0.0)
    headless.delete("gone")
    headless.set_visible("rays", False)
    scene = parse_scene(headless.static_html())
    assert len(scene.segments("/meshcat/rays")[0]) == 2
    assert not scene.has("/meshcat/gone")
    assert scene.node("/meshcat/rays").properties["visible"] is False
    headless.set_segments("rays", np.zeros((0, 3)), np.zeros((0, 3)))
    assert not parse_scene(headless.static_html()).has("/meshcat/rays")


def test_animation_tracks_follow_configurations(headless) -> None:
    model, visual, _ = _toy_robot()
    headless.add_robot("toy", model, visual)
    for i in range(3):
        headless.set_segments(f"rays/{i}", np.zeros((1, 3)), np.ones((1, 3)))
    anim = viz.Animation(fps=5.0)
    thetas = [0.0, 0.5, 1.0]
    for i, theta in enumerate(thetas):
        anim.add_frame(robot_q={"toy": [theta]}, visible={f"rays/{j}": j == i for j in range(3)})
    assert anim.duration_s == pytest.approx(0.6)
    headless.animate(anim, play=False)
    scene = parse_scene(headless.static_html())
    tracks = scene.animation_tracks()

    drawing = viz.RobotDrawing("toy", model, visual)
    box = tracks["/meshcat/toy/box"]
    for k, theta in enumerate(thetas):
        T = drawing.placements([theta])["box"]
        frame, position = box["position"][k]
        assert frame == k
        np.testing.assert_allclose(position, T[:3, 3], atol=1e-12)
        x, y, z, w = box["quaternion"][k][1]
        np.testing.assert_allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), T[:3, :3], atol=1e-12)
    for j in range(3):
        assert [v for _, v in tracks[f"/meshcat/rays/{j}"]["visible"]] == [j == i for i in range(3)]
    assert scene.animations[0]["clip"]["fps"] == 5.0


def _placement(rotation: np.ndarray, position) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation, position
    return T


def test_oriented_box_cylinder_and_axes_closed_form(headless) -> None:
    R = pin.rpy.rpyToMatrix(0.3, -0.5, 1.1)
    T = _placement(R, [0.2, -0.1, 0.4])
    headless.add_box("slab", (0.4, 0.2, 0.01), T)
    headless.add_oriented_cylinder("post", T, 0.03, 0.5)
    frames = np.array([T, _placement(rot_z(0.7), [1.0, 2.0, 3.0])])
    headless.set_axes("axes", frames, 0.1)
    scene = parse_scene(headless.static_html())
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = (signs * [0.2, 0.1, 0.005]) @ R.T + T[:3, 3]
    np.testing.assert_allclose(scene.box_corners_world("/meshcat/slab"), corners, atol=1e-12)
    bottom, top = scene.cylinder_axis_world("/meshcat/post")
    np.testing.assert_allclose(top, T[:3, 3] + 0.25 * R[:, 2], atol=1e-12)
    np.testing.assert_allclose(bottom, T[:3, 3] - 0.25 * R[:, 2], atol=1e-12)
    starts, ends, colors = scene.segments("/meshcat/axes")
    for k, frame in enumerate(frames):
        for axis in range(3):
            np.testing.assert_allclose(starts[3 * k + axis], frame[:3, 3], atol=2e-7)
            np.testing.assert_allclose(ends[3 * k + axis], frame[:3, 3] + 0.1 * frame[:3, axis], atol=2e-7)
            np.testing.assert_allclose(colors[3 * k + axis], viz.scene_viewer.AXIS_RGB[axis], atol=1e-6)


def test_animation_moves_placed_paths(headless) -> None:
    headless.set_axes("tracker", np.eye(4), 0.1)
    moves = [_placement(rot_z(0.2 * k), [k, 0.0, 0.5]) for k in range(3)]
    anim = viz.Animation(fps=1.0)
    for T in moves:
        anim.add_frame(placements={"tracker": T})
    headless.animate(anim, play=False)
    track = parse_scene(headless.static_html()).animation_tracks()["/meshcat/tracker"]
    for k, T in enumerate(moves):
        np.testing.assert_allclose(track["position"][k][1], T[:3, 3], atol=1e-12)
        x, y, z, w = track["quaternion"][k][1]
        np.testing.assert_allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), T[:3, :3], atol=1e-12)
    with pytest.raises(viz.VizError):
        anim.add_frame(placements={"tracker": np.eye(3)})


def test_annotated_page_keeps_the_scene_and_aims_the_camera(headless) -> None:
    from viz.static_page import annotate_page

    headless.add_plane("table", 0.0)
    page = annotate_page(headless.static_html(), title="a <title>", lines=["x < y", "z"], target=(1.0, 2.0, 3.0),
                         buttons=[("hide", "viewer.set_property(['meshcat', 'table'], 'visible', false);")])
    assert "<title>a &lt;title&gt;</title>" in page and "x &lt; y<br>z" in page
    assert "viewer.controls.target.set(1.0, 3.0, -2.0);" in page  # three.js' y-up axes
    assert "onclick=\"viewer.set_property([&#x27;meshcat&#x27;, &#x27;table&#x27;], &#x27;visible&#x27;, false);\"" in page
    assert parse_scene(page).object_paths() == parse_scene(headless.static_html()).object_paths()


def test_save_html_is_standalone_and_atomic(headless, tmp_path: Path) -> None:
    headless.add_plane("table", 0.0)
    target = headless.save_html(tmp_path / "scene.html")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.html"]
    text = target.read_text(encoding="utf-8")
    assert text == headless.static_html()
    assert "MeshCat.Viewer" in text and "<script src=" not in text
    assert parse_scene(text).object_paths() == ["/meshcat/table"]


def test_colormap_closed_form() -> None:
    rgb = viz.colormap([-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0, np.nan], 0.0, 2.0)
    expected = [[0, 0, 1], [0, 0, 1], [0, 0.5, 0.5], [0, 1, 0], [0.5, 0.5, 0], [1, 0, 0], [1, 0, 0], [0.5, 0.5, 0.5]]
    np.testing.assert_allclose(rgb, expected, atol=1e-15)
    with pytest.raises(viz.VizError):
        viz.colormap([1.0], 1.0, 1.0)


def test_invalid_inputs_raise_viz_errors(headless) -> None:
    import coal

    model, visual, _ = _toy_robot()
    headless.add_robot("toy", model, visual)
    with pytest.raises(viz.ArrayShapeError, match=r"\(1,\)"):
        headless.display_robot("toy", np.zeros(2))
    with pytest.raises(viz.UnknownRobotError, match="toy"):
        headless.display_robot("delta", np.zeros(1))
    with pytest.raises(viz.ArrayShapeError):
        headless.set_segments("rays", np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(viz.ArrayShapeError):
        headless.set_points("pts", np.zeros((2, 2)))
    with pytest.raises(viz.VizError):
        headless.add_cylinder("c", (0, 0), 0.1, 1.0, 0.5)
    bad = pin.GeometryModel()
    bad.addGeometryObject(pin.GeometryObject("floor", 0, 0, pin.SE3.Identity(), coal.Halfspace(0, 0, 1, 0)))
    with pytest.raises(viz.UnsupportedGeometryError, match="floor"):
        headless.add_robot("bad", model, bad)


def test_live_server_page_matches_recorded_scene(ur5) -> None:
    model, visual = ur5
    viewer = viz.SceneViewer()
    proc = viewer._window.server_proc
    try:
        assert viewer.url is not None and viewer.url.startswith("http://127.0.0.1:")
        viewer.add_robot("ur5", model, visual)
        viewer.display_robot("ur5", np.full(model.nq, 0.3))
        viewer.add_plane("table", -0.1)
        viewer.set_segments("rays", np.zeros((5, 3)), np.ones((5, 3)))
        served = parse_scene(viewer._window._request(b"get_scene").decode("utf-8"))
        local = parse_scene(viewer.static_html())
        assert served.object_paths() == local.object_paths()
        for path in local.object_paths():
            np.testing.assert_array_equal(served.world_transform(path), local.world_transform(path))
    finally:
        viewer.close()
    assert proc is not None and proc.poll() is not None
    viewer.close()  # a second close is harmless


def test_viz_does_not_import_identification() -> None:
    code = "import sys, viz; sys.exit('identification' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": str(Path(viz.__file__).parents[1])}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0
    for source in Path(viz.__file__).parent.glob("*.py"):
        assert "identification" not in source.read_text(encoding="utf-8"), source.name
