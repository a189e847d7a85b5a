"""A calibration scene drawn into the viewer: the robot at every pose, each row read and modelled.

Paths in the scene (relative to meshcat's ``/meshcat``), ``<model>`` being ``calibrated``,
``nominal`` or a fit's current estimate:

* ``<model>/robot/<geometry>``: the robot, its own meshes (found through
  :func:`viz.robot_geometry.urdf_visual_model`), else a stick figure; the first model solid,
  the others a translucent ghost;
* ``<model>/frames/<frame>``: every declared frame and instrument (a measurement's ``observer``)
  as x (red), y (green) and z (blue) axes;
* ``<model>/measurements/<name>/predicted``: one point per row, where the model puts it,
  coloured by the row's residual in units of the noise in use (blue 0, green
  :data:`~identification.view.scene.NOISE_RED` / 2, red :data:`~identification.view.scene.NOISE_RED`
  and above); ``errors``: one segment per row from there, the error magnified the model's factor,
  in the same colour; ``measured``: its end, white (where the reading puts the point, the error
  magnified); ``rays``: grey, from the measuring frame's origin to the modelled point (a laser's
  ray, a target's offset on its frame); ``predicted_axes`` / ``measured_axes``: a ``pose``'s two
  orientations (the measured one pale, its rotation error magnified too); ``outliers``:
  magenta, larger, at the measured end of each outlier;
* ``<model>/poses/<k>``: pose ``k``'s modelled points, yellow, shown only while the animation is
  at that pose (one frame per pose, one frame per second: the animation's time is the pose's
  index);
* ``targets/<name>/<i>``: the planes and cylinders the measurements are taken against.

Toggle a model with its checkbox in meshcat's scene tree, or with the buttons of a static page.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

import viz
from delta_pin import RobotModel
from identification.view.scene import NOISE_RED, CalibrationScene, ModelScene
from viz.scene_viewer import AXIS_RGB
from viz.shapes import SUPPORTED_SHAPES

if TYPE_CHECKING:
    from identification.project.problem import CalibrationSolution

__all__ = ["CalibrationDrawing", "robot_visuals", "scene_page", "solution_scene_html"]

MEASURED_RGB = (1.0, 1.0, 1.0)
RAY_RGB = (0.6, 0.6, 0.6)
OUTLIER_RGB = (1.0, 0.0, 1.0)
POSE_RGB = (1.0, 0.9, 0.0)
GHOST_RGBA = (0.75, 0.78, 0.85, 0.3)
#: What :func:`robot_visuals` found.
VISUALS, STICK_FIGURE = "its URDF's visuals", "a stick figure"
TARGET_RGBA = (0.55, 0.6, 0.65, 0.6)
#: Sizes as fractions of the scene's extent.
_POINT = 0.004
_AXES = 0.025
_FRAME_AXES = 0.08
_PLANE_MARGIN = 0.1


def robot_visuals(robot: RobotModel) -> tuple[pin.GeometryModel, str]:
    """The robot's visual geometry and what it is: ``"its URDF's visuals"`` (meshes found beside it
    or where its package is installed, or primitives), or ``"a stick figure"`` when it has none the
    viewer can draw."""
    from viz.robot_geometry import stick_figure, urdf_visual_model
    from viz.shapes import can_draw

    own = robot.visual_model
    if own.ngeoms and all(can_draw(g) for g in own.geometryObjects):
        return own, VISUALS
    path = robot.source if robot.source.lower().endswith(".urdf") else None
    found = urdf_visual_model(robot.urdf, robot.model, path)
    if found.ngeoms:
        return found, VISUALS
    return stick_figure(robot.model), STICK_FIGURE


def _rgb(values: np.ndarray) -> np.ndarray:
    return viz.colormap(np.asarray(values, dtype=float), 0.0, NOISE_RED)


def _magnified_rotations(predicted: np.ndarray, measured: np.ndarray, factor: float) -> np.ndarray:
    """``R_p exp3(factor log3(R_p^T R_m))``: the measured orientation, its error magnified."""
    return np.array([p @ pin.exp3(factor * pin.log3(p.T @ m)) for p, m in zip(predicted, measured)]).reshape(-1, 3, 3)


def _axes(rotations: np.ndarray, origins: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(origins), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rotations, origins
    return T


class CalibrationDrawing:
    """Draws a :class:`~identification.view.scene.CalibrationScene` into a viewer, and redraws one
    model of it (a fit's current estimate) without sending the robot's geometry again.

    Args:
        viewer: Where to draw (live or headless).
        robot: The robot (its geometry is looked up once, :func:`robot_visuals`).
        ghost_meshes: Draw the ghost models with the robot's meshes too; False: as a stick
            figure (a page that must stay small, such as a report's).
    """

    def __init__(self, viewer: viz.SceneViewer, robot: RobotModel, *, ghost_meshes: bool = True) -> None:
        self.viewer = viewer
        self.robot = robot
        self.visuals, self.visual_kind = robot_visuals(robot)
        #: whether the ghosts are drawn as the robot is (its meshes are sent once per model)
        self.ghost_meshes = ghost_meshes or not any(
            type(g.geometry).__name__ not in SUPPORTED_SHAPES for g in self.visuals.geometryObjects)
        self._extent = 1.0
        self._poses = 0

    def draw(
        self, scene: CalibrationScene, *, animate: bool = True, models: Mapping[str, pin.Model] | None = None
    ) -> None:
        """Draw the whole scene: targets, then every model (robot at the first pose, frames, rows).

        Args:
            scene: What to draw.
            animate: Load the animation over the poses (paused).
            models: A Pinocchio model per model name to draw its robot with instead of the
                scene's copy (a live view passes its kinematics' model, whose parameters change).
        """
        self._extent = scene.extent_m
        self._poses = len(scene.poses)
        v = self.viewer
        self._draw_targets(scene)
        for i, model in enumerate(scene.models):
            name = model.state.name
            v.delete(name)
            pinocchio_model = (models or {}).get(name, model.model)
            if i == 0 or self.ghost_meshes:
                color = None if i == 0 else GHOST_RGBA
                v.add_robot(f"{name}/robot", pinocchio_model, self.visuals, color=color)
            else:
                from viz.robot_geometry import stick_figure

                v.add_robot(f"{name}/robot", pinocchio_model, stick_figure(self.robot.model), color=GHOST_RGBA)
            for frame in model.frames:
                v.set_axes(f"{name}/frames/{frame}", np.eye(4), _FRAME_AXES * self._extent)
            self.update(model)
            self._draw_poses(model)
            if i > 0:
                v.set_visible(name, False)  # shown with its checkbox or the page's buttons
        if animate and scene.poses:
            v.animate(self._animation(scene), play=False)

    def update(self, model: ModelScene) -> None:
        """Redraw one model's rows, its robot and its frames at the first pose."""
        name = model.state.name
        v = self.viewer
        if len(model.q):
            v.display_robot(f"{name}/robot", model.q[0])
        for frame, placements in model.frames.items():
            if len(placements):
                v.set_placement(f"{name}/frames/{frame}", placements[0])
        factor = model.magnification
        size = _POINT * self._extent
        for layer in model.layers:
            path = f"{name}/measurements/{layer.name}"
            colors = _rgb(layer.noise_units)
            ends = layer.predicted + factor * (layer.measured - layer.predicted)
            v.set_points(f"{path}/predicted", layer.predicted, colors, radius_m=size)
            v.set_segments(f"{path}/errors", layer.predicted, ends, colors)
            v.set_points(f"{path}/measured", ends, MEASURED_RGB, radius_m=size)
            reach = np.linalg.norm(layer.predicted - layer.origin, axis=1) > 1e-9
            v.set_segments(f"{path}/rays", layer.origin[reach], layer.predicted[reach], RAY_RGB)
            v.set_points(f"{path}/outliers", ends[layer.outlier], OUTLIER_RGB, radius_m=2.5 * size)
            if layer.predicted_rotation is not None:
                length = _AXES * self._extent
                v.set_axes(f"{path}/predicted_axes", _axes(layer.predicted_rotation, layer.predicted), length)
                turned = _magnified_rotations(layer.predicted_rotation, layer.measured_rotation, factor)
                pale = 0.5 * (np.asarray(AXIS_RGB) + 1.0)
                v.set_axes(f"{path}/measured_axes", _axes(turned, ends), length, pale)

    def _draw_poses(self, model: ModelScene) -> None:
        size = 2.0 * _POINT * self._extent
        for k in range(self._poses):
            points = [layer.predicted[layer.pose == k] for layer in model.layers]
            path = f"{model.state.name}/poses/{k}"
            self.viewer.set_points(path, np.concatenate(points) if points else np.zeros((0, 3)), POSE_RGB, radius_m=size)
            self.viewer.set_visible(path, False)

    def _draw_targets(self, scene: CalibrationScene) -> None:
        v = self.viewer
        v.delete("targets")
        points = np.concatenate([layer.predicted for m in scene.models for layer in m.layers] or [np.zeros((0, 3))])
        if not len(points):
            points = scene.centre[None]
        counts: dict[str, int] = {}
        for name, shape in scene.targets:
            k = counts[name] = counts.get(name, -1) + 1
            n = shape.normal / np.linalg.norm(shape.normal)
            rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), n).matrix()
            if shape.radius is None:
                # a square patch of the plane under every modelled point, its top face on the plane
                local = (points - shape.point) @ rotation
                half = np.abs(local[:, :2]).max(axis=0) + _PLANE_MARGIN * self._extent
                thickness = 0.002 * self._extent
                centre = shape.point + rotation @ np.array([*(0.5 * (local[:, :2].max(0) + local[:, :2].min(0))), 0.0])
                T = _axes(rotation[None], (centre - 0.5 * thickness * n)[None])[0]
                v.add_box(f"targets/{name}/{k}", (*(2.0 * half), thickness), T, TARGET_RGBA)
            else:
                height = 0.05 * self._extent
                T = _axes(rotation[None], (shape.point - 0.5 * height * n)[None])[0]
                v.add_oriented_cylinder(f"targets/{name}/{k}", T, shape.radius, height, TARGET_RGBA)
        if scene.targets:
            # meshcat's grid lies at z = 0, across the targets' planes: it hides more than it shows
            v.visualizer["/Grid"].set_property("visible", False)

    def _animation(self, scene: CalibrationScene) -> viz.Animation:
        animation = viz.Animation(fps=1.0)
        for k in range(len(scene.poses)):
            robots = {f"{m.state.name}/robot": m.q[k] for m in scene.models}
            frames = {f"{m.state.name}/frames/{f}": T[k] for m in scene.models for f, T in m.frames.items()}
            shown = {}
            for m in scene.models:
                if k == 0:
                    shown.update({f"{m.state.name}/poses/{j}": j == 0 for j in range(len(scene.poses))})
                else:
                    shown.update({f"{m.state.name}/poses/{k - 1}": False, f"{m.state.name}/poses/{k}": True})
            animation.add_frame(robot_q=robots, visible=shown, placements=frames)
        return animation

    def aim_live_camera(self, scene: CalibrationScene) -> None:
        """Put a live viewer's camera where it sees the whole scene (its orbit stays on the origin)."""
        x, y, z = (float(c) for c in _eye(scene))
        self.viewer.visualizer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])


def _eye(scene: CalibrationScene) -> np.ndarray:
    return scene.centre + scene.extent_m * np.array([0.45, -0.6, 0.35])


def _legend(scene: CalibrationScene, visual_kind: str, ghost_meshes: bool) -> list[str]:
    """The page's legend: the title, each model's magnification and figures, the colours, the controls."""
    lines = [scene.title]
    for i, m in enumerate(scene.models):
        z = np.concatenate([layer.noise_units for layer in m.layers]) if m.layers else np.zeros(0)
        rms = float(np.sqrt(np.mean(z**2))) if z.size else float("nan")
        outliers = int(sum(int(layer.outlier.sum()) for layer in m.layers))
        drawn = "solid" if i == 0 else ("ghost" if ghost_meshes else "ghost stick figure")
        drawn += "" if i == 0 else ", hidden: its button or its checkbox in Open Controls > Scene"
        lines.append(
            f"{m.state.label} ({drawn}): errors drawn x{m.magnification:g}; {m.rows} rows, residual rms "
            f"{rms:.3g} x the noise in use; {outliers} outlier(s) (magenta)"
        )
    lines.append(
        f"colour: a row's residual in units of the noise in use, blue 0, green {0.5 * NOISE_RED:g}, "
        f"red {NOISE_RED:g} and above; white: the reading, at the end of its error segment"
    )
    lines.append("grey: from the measuring frame to the modelled point; axes: declared frames and instruments")
    lines.append(
        f"robot: {visual_kind}; Open Controls > Animations > play or drag time: pose time + 1 of "
        f"{len(scene.poses)}, its rows yellow"
    )
    files = {}
    for layer in scene.models[0].layers:
        files[layer.name] = f"{layer.name} ({layer.kind}, {len(layer)} rows)"
    lines.append("measurements: " + ", ".join(files.values()))
    return lines


def _buttons(scene: CalibrationScene) -> list[tuple[str, str]]:
    names = [m.state.name for m in scene.models]
    if len(names) < 2:
        return []

    def show(shown: Sequence[str]) -> str:
        return " ".join(f"viewer.set_property(['meshcat', '{n}'], 'visible', {str(n in shown).lower()});" for n in names)

    out = [(m.state.label, show([m.state.name])) for m in scene.models]
    out.append(("both", show(names)))
    return out


def scene_page(scene: CalibrationScene, robot: RobotModel, *, ghost_meshes: bool = True, animate: bool = True) -> str:
    """The scene as one standalone HTML page: it opens offline, everything embedded.

    The page's corner box states each model's magnification, the colour scale and the counts, and
    holds a button per model (and one for both).
    """
    from viz.static_page import annotate_page

    with viz.SceneViewer(server=False) as viewer:
        drawing = CalibrationDrawing(viewer, robot, ghost_meshes=ghost_meshes)
        drawing.draw(scene, animate=animate)
        page = viewer.static_html()
    lines = _legend(scene, drawing.visual_kind, drawing.ghost_meshes)
    return annotate_page(page, title=scene.title, lines=lines, box_id="calibration-legend",
                         target=scene.centre, eye=_eye(scene), buttons=_buttons(scene))


def solution_scene_html(solution: CalibrationSolution, *, ghost_meshes: bool = False, title: str | None = None) -> str:
    """The standalone scene page of a solved project: its calibrated model (outliers marked, the
    noise in use) solid, the nominal one a ghost (a stick figure unless ``ghost_meshes``: a
    report's page stays small), and the animation over the poses. Embed it as an iframe's
    ``srcdoc`` (the report does) or save it.

    Args:
        solution: A :class:`~identification.project.problem.CalibrationSolution`.
        ghost_meshes: Draw the nominal robot with the meshes too.
        title: The page's title (default: the project and the robot).
    """
    from identification.view.scene import calibration_scene, solution_models

    scene = calibration_scene(solution.problem, solution_models(solution), title=title or "")
    return scene_page(scene, solution.problem.kinematics.robot, ghost_meshes=ghost_meshes)
