"""What a calibration campaign looks like in the viewer: robot, targets, laser rays, misfits.

The :mod:`viz` package draws robots and plain geometry and knows nothing of calibration; this
module decides what to draw. Paths in the scene (relative to meshcat's ``/meshcat``):

* ``delta/<geometry>``: the robot, loops closed (the configuration solved by
  :class:`~delta_pin.ClosedChainKinematics` under the displayed parameters);
* ``plane``: the reference plane, its top face at ``setup.plane_height``;
* ``cylinders/<i>``: the targets, standing on the plane, top at ``cylinder.top``;
* ``knots``: the grid knots (plate-centre targets of stage 1), white points;
* ``sweep``: the circle ``C_k`` described by the plate centre in stage 2, white line;
* ``rays/plane``, ``hits/plane``: one laser ray per plane visit (knot and theta4), from the
  sensor origin to the modelled hit on the plane, and its hit point;
* ``rays/edges``, ``hits/edges``: one ray per edge detection, to the modelled spot on the
  cylinder's top plane;
* ``animation/plane/<i>``, ``animation/edges/<j>``: the rays of :func:`campaign_animation`.

Colour legend of rays and hits (:data:`RESIDUAL_MAX_MM` unless told otherwise): the absolute
residual ``|r|`` on :func:`viz.colormap`'s ramp, blue at 0 mm, green at half the maximum, red at
the maximum and above. For the plane ``r`` is the modelled minus the measured mean distance of
the visit; for an edge ``r = |s_xy - c| - rho``, the spot's distance from the rim.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from os import PathLike
from pathlib import Path

import numpy as np

import viz
from delta_pin import ClosedChainKinematics, RobotModel, to_si
from delta_pin.robots import SENSOR_KEYS, load_robot
from delta_pin.robots.delta4 import DELTA_CALIBRATION_KEYS
from identification.delta4.edge_stage import EdgeStage
from identification.delta4.files import EdgeReadings, PlaneReadings, read_edges_csv, read_plane_csv
from identification.delta4.laser import LaserSensor
from identification.delta4.plane_stage import PlaneStage, group_plane_readings
from identification.delta4.procedure import IterationState, calibration_kinematics
from identification.delta4.protocols import grid_knots, sweep_point
from identification.delta4.setup import CampaignSetup, load_setup
from identification.outputs.text_files import read_parameters_json

__all__ = [
    "RESIDUAL_MAX_MM",
    "CampaignView",
    "LiveCallback",
    "build_campaign_scene",
    "campaign_animation",
    "campaign_html",
    "live_callback",
    "serve_forever",
    "view_campaign",
    "write_campaign_html",
]

RESIDUAL_MAX_MM = 2.0
ROBOT_PATH = "delta"
PLANE_RGB = (0.55, 0.6, 0.65)
CYLINDER_RGB = (0.9, 0.1, 0.9)
MARKER_RGB = (1.0, 1.0, 1.0)
ANIMATION_RAY_RGB = (1.0, 1.0, 0.0)
_PLANE_MARGIN_M = 0.05
DEFAULT_EYE = (0.5, -0.65, -0.25)
# Where the static page's orbit controls aim (world z, [m]): between the plate and the plane.
PAGE_TARGET_Z = -0.47
_SWEEP_SEGMENTS = 180


def _legend(residual_max_mm: float) -> str:
    return (
        f"|residual| colour scale: blue 0 mm, green {0.5 * residual_max_mm:g} mm, "
        f"red {residual_max_mm:g} mm and above"
    )


def _rim_distance(spots: np.ndarray, cylinder_index: np.ndarray, setup: CampaignSetup) -> np.ndarray:
    centres = np.array([setup.cylinders[i].center for i in cylinder_index]).reshape(-1, 2)
    radii = np.array([setup.cylinders[i].radius for i in cylinder_index])
    return np.hypot(*(spots[:, :2] - centres).T) - radii


class CampaignView:
    """The scene of one campaign: robot, plane, cylinders, knots, sweep, rays.

    Args:
        viewer: Where to draw (live or headless).
        robot: The robot; drawn through ``kinematics``' model, so its link poses follow the
            displayed parameters.
        setup: The campaign.
        kinematics: Kinematics of the displayed robot (default: a new
            :func:`~identification.delta4.procedure.calibration_kinematics` at nominal
            parameters). Keep it apart from a solver's kinematics.
        residual_max_mm: Residual drawn red, in [mm] (see the module's colour legend).
    """

    def __init__(
        self,
        viewer: viz.SceneViewer,
        robot: RobotModel,
        setup: CampaignSetup,
        kinematics: ClosedChainKinematics | None = None,
        *,
        residual_max_mm: float = RESIDUAL_MAX_MM,
    ) -> None:
        if not (math.isfinite(residual_max_mm) and residual_max_mm > 0.0):
            raise viz.VizError(f"residual_max_mm must be positive, got {residual_max_mm}")
        self.viewer = viewer
        self.robot = robot
        self.setup = setup
        self.kinematics = kinematics or calibration_kinematics(robot, setup)
        self.residual_max_mm = float(residual_max_mm)
        self.sensor = LaserSensor(range=tuple(setup.sensor_range))
        viewer.add_robot(ROBOT_PATH, self.kinematics.model, robot.visual_model)
        self._actuated = np.zeros(len(self.kinematics.actuated_joints))
        self.show_robot(self._actuated)
        self._draw_targets()
        # meshcat's grid lies at z = 0, across the base: it hides more than it shows here.
        viewer.visualizer["/Grid"].set_property("visible", False)

    @property
    def legend(self) -> str:
        """The colour legend of rays and hits, one line."""
        return _legend(self.residual_max_mm)

    def _draw_targets(self) -> None:
        setup = self.setup
        centre = np.asarray(setup.base_position[:2], dtype=float)
        extent = [np.zeros(2)]
        if setup.grid is not None:
            knots = grid_knots(setup.grid, centre)
            extent.append(np.abs(knots[:, :2] - centre).max(axis=0))
            self.viewer.set_points("knots", knots, MARKER_RGB, radius_m=0.003)
        if setup.sweep is not None:
            azimuths = np.linspace(0.0, 2.0 * math.pi, _SWEEP_SEGMENTS + 1)
            circle = np.array([sweep_point(setup.sweep, a, centre) for a in azimuths])
            self.viewer.set_segments("sweep", circle[:-1], circle[1:], MARKER_RGB)
        for i, cylinder in enumerate(setup.cylinders):
            top = cylinder.top
            bottom = min(setup.plane_height, top - 0.01)
            self.viewer.add_cylinder(
                f"cylinders/{i}", cylinder.center, cylinder.radius, bottom, top, CYLINDER_RGB
            )
            extent.append(np.abs(np.asarray(cylinder.center) - centre) + cylinder.radius)
        half = np.max(extent, axis=0) + _PLANE_MARGIN_M
        self.viewer.add_plane(
            "plane", setup.plane_height, size_m=tuple(2.0 * half), center=tuple(centre), color=PLANE_RGB
        )

    def set_camera(self, eye: Sequence[float]) -> None:
        """Put meshcat's default camera at ``eye`` (world, [m]).

        meshcat's orbit controls aim at the world origin (the base centre; the page of
        :func:`write_campaign_html` aims lower, see ``PAGE_TARGET_Z``), and
        read the camera position in three.js' y-up axes: world ``(x, y, z)`` is ``(x, z, -y)``.
        """
        x, y, z = (float(v) for v in eye)
        self.viewer.visualizer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])

    def show_robot(self, actuated: Sequence[float]) -> np.ndarray:
        """Place the robot at joint readings [rad], loops closed; returns the solved ``q``."""
        q = self.kinematics.solve(actuated)
        self._actuated = np.asarray(actuated, dtype=float).copy()
        self.viewer.display_robot(ROBOT_PATH, q)
        return q

    def set_parameters(self, values_si: Mapping[str, float]) -> None:
        """Display the robot under other parameter values (SI), at the same joint readings."""
        self.kinematics.set_parameters(values_si)
        self.show_robot(self._actuated)

    def _colors(self, residuals_m: np.ndarray) -> np.ndarray:
        return viz.colormap(np.abs(np.asarray(residuals_m, dtype=float)) * 1e3, 0.0, self.residual_max_mm)

    def _show_rays(self, kind: str, origins, hits, residuals_m) -> None:
        colors = self._colors(np.asarray(residuals_m, dtype=float).reshape(-1))
        self.viewer.set_segments(f"rays/{kind}", origins, hits, colors)
        self.viewer.set_points(f"hits/{kind}", hits, colors, radius_m=0.004)

    def show_plane_rays(self, origins: np.ndarray, hits: np.ndarray, residuals_m: np.ndarray) -> None:
        """Draw plane rays and hit points coloured by ``|residual|``.

        Args:
            origins: (N, 3) sensor origins in the world, in [m].
            hits: (N, 3) hit points on the plane, in [m].
            residuals_m: (N,) modelled minus measured distance, in [m].
        """
        self._show_rays("plane", origins, hits, residuals_m)

    def show_edge_spots(self, origins: np.ndarray, spots: np.ndarray, residuals_m: np.ndarray) -> None:
        """Draw edge rays and spots coloured by ``|residual|``.

        Args:
            origins: (N, 3) sensor origins in the world, in [m].
            spots: (N, 3) spots on the cylinders' top planes, in [m].
            residuals_m: (N,) spot's distance from the rim ``|s_xy - c| - rho``, in [m].
        """
        self._show_rays("edges", origins, spots, residuals_m)

    def show_plane_stage(self, problem: PlaneStage, x: np.ndarray) -> None:
        """Draw the rays of a plane stage under its estimate ``x`` (SI)."""
        origins, hits, distances = problem.rays(np.asarray(x, dtype=float))
        measured = np.array([visit.mean for visit in problem.visits])
        self.show_plane_rays(origins, hits, distances - measured)

    def show_edge_stage(self, problem: EdgeStage, x: np.ndarray) -> None:
        """Draw the rays of an edge stage under its estimate ``x`` (SI)."""
        origins, spots = problem.spots(np.asarray(x, dtype=float))
        self.show_edge_spots(origins, spots, _rim_distance(spots, problem.cylinder_index, self.setup))


class LiveCallback:
    """A ``calibrate(..., callback=)`` that redraws the rays at the current estimate.

    Each call recomputes the stage's rays with ``problem.rays(x)`` (plane) or
    ``problem.spots(x)`` (edges). Those set the stage's parameters on the solver's kinematics
    and solve the same visits in the same order as the evaluation that just ran, so the
    solver sees the state it left: every evaluation sets its parameters itself. In the joint
    stage, the last plane and edge problems seen are redrawn (the joint evaluation has just
    put the other stage's values in their ``fixed``).

    Attributes:
        updates: Number of redraws so far.
        last: The last state drawn, or None.
    """

    def __init__(self, view: CampaignView, every: int = 1) -> None:
        if every < 1:
            raise viz.VizError(f"every must be at least 1 evaluation, got {every}")
        self.view = view
        self.every = int(every)
        self.updates = 0
        self.last: IterationState | None = None
        self._plane: PlaneStage | None = None
        self._edges: EdgeStage | None = None

    def __call__(self, state: IterationState) -> None:
        """Redraw at ``state`` (every ``every``-th evaluation of the stage)."""
        if isinstance(state.problem, PlaneStage):
            self._plane = state.problem
        elif isinstance(state.problem, EdgeStage):
            self._edges = state.problem
        if (state.evaluation - 1) % self.every:
            return
        values = dict(zip(getattr(state.problem, "keys", ()), np.asarray(state.x, dtype=float)))
        if state.stage == "joint":
            for problem in (self._plane, self._edges):
                if problem is not None:
                    # a stage problem the joint solve does not use (stage 2 tried with the
                    # sensor offset too, and kept without) holds its other keys at 0
                    self._draw(problem, np.array([values.get(k, 0.0) for k in problem.keys]))
        else:
            self._draw(state.problem, state.x)
        self.updates += 1
        self.last = state

    def _draw(self, problem: object, x: np.ndarray) -> None:
        if isinstance(problem, PlaneStage):
            self.view.show_plane_stage(problem, x)
            self.view.set_parameters(problem.values(x))
        elif isinstance(problem, EdgeStage):
            self.view.show_edge_stage(problem, x)
            self.view.set_parameters(problem.values(x))


def live_callback(view: CampaignView, every: int = 1) -> LiveCallback:
    """A callback for ``calibrate(..., callback=)`` redrawing ``view`` every ``every`` evaluations."""
    return LiveCallback(view, every)


def campaign_animation(
    view: CampaignView,
    kinematics: ClosedChainKinematics,
    plane_readings: PlaneReadings | None,
    edge_readings: EdgeReadings | None,
    *,
    fps: float = 10.0,
    sweep_steps: int = 4,
) -> viz.Animation:
    """The robot through the grid visits and along the sweep, each reading's ray in its frame.

    One ray per plane visit (knot and theta4: the samples share one pose), from the sensor
    origin along the laser to the measured mean distance, and one per edge detection, to the
    cylinder's top plane. Each ray is its own path under ``animation/``, visible in its frame
    only. Between detections of the same theta4 the joints are interpolated linearly
    (``sweep_steps`` frames), so the robot moves along the sweep.

    Args:
        view: The scene (the rays are drawn into its viewer; the robot is ``view``'s).
        kinematics: Kinematics for the poses and rays (its current parameters are used).
        plane_readings: Stage-1 readings, or None.
        edge_readings: Stage-2 readings, or None.
        fps: Frame rate in [1/s].
        sweep_steps: Frames between consecutive edge detections.

    Returns:
        The animation; load it with ``view.viewer.animate``.
    """
    sensor = view.sensor
    frames: list[tuple[np.ndarray, str | None]] = []
    if plane_readings is not None and len(plane_readings):
        visits = group_plane_readings(plane_readings.knot, plane_readings.joints, plane_readings.distance)
        origins, ends = [], []
        for visit in visits:
            placement = kinematics.frame_placement(sensor.frame, visit.joints)
            origin, u = placement.translation.copy(), -placement.rotation[:, 2]
            origins.append(origin)
            ends.append(origin + visit.mean * u)
            frames.append((kinematics.solve(visit.joints), f"animation/plane/{len(origins) - 1}"))
        _draw_each("animation/plane", view, origins, ends)
    if edge_readings is not None and len(edge_readings):
        origins, ends = [], []
        previous: np.ndarray | None = None
        for index, joints in zip(edge_readings.cylinder, edge_readings.joints):
            if previous is not None and np.isclose(previous[-1], joints[-1]):
                for s in range(1, sweep_steps):
                    frames.append((kinematics.solve(previous + s / sweep_steps * (joints - previous)), None))
            placement = kinematics.frame_placement(sensor.frame, joints)
            origin, u = placement.translation.copy(), -placement.rotation[:, 2]
            top = view.setup.cylinders[int(index)].top
            origins.append(origin)
            ends.append(origin + (top - origin[2]) / u[2] * u)
            frames.append((kinematics.solve(joints), f"animation/edges/{len(origins) - 1}"))
            previous = np.asarray(joints, dtype=float)
        _draw_each("animation/edges", view, origins, ends)
    animation = viz.Animation(fps=fps)
    rays = [path for _, path in frames if path is not None]
    shown: str | None = None
    for i, (q, path) in enumerate(frames):
        if i == 0:
            visible = {ray: ray == path for ray in rays}
        else:
            visible = {p: p == path for p in (shown, path) if p is not None}
        animation.add_frame(robot_q={ROBOT_PATH: q}, visible=visible)
        shown = path
    return animation


def _draw_each(prefix: str, view: CampaignView, origins: list, ends: list) -> None:
    # Hidden until the animation plays: the static scene shows the rays of ``rays/``.
    for i, (o, e) in enumerate(zip(origins, ends)):
        view.viewer.set_segments(f"{prefix}/{i}", o[None, :], e[None, :], ANIMATION_RAY_RGB)
        view.viewer.set_visible(f"{prefix}/{i}", False)


def _parameters_si(result: Mapping[str, float] | object | None) -> dict[str, float]:
    if result is None:
        return {}
    values = getattr(result, "parameters", result)
    return to_si(dict(values))


def build_campaign_scene(
    setup: CampaignSetup,
    plane: PlaneReadings | None,
    edges: EdgeReadings | None,
    result: Mapping[str, float] | object | None = None,
    *,
    residual_max_mm: float = RESIDUAL_MAX_MM,
    animate: bool = True,
    viewer: viz.SceneViewer | None = None,
) -> viz.SceneViewer:
    """Draw a campaign: its targets, the robot, and the rays under the given parameters.

    Args:
        setup: The campaign.
        plane: Stage-1 readings, or None.
        edges: Stage-2 readings, or None.
        result: Parameter values in mm and deg (a ``result.json``'s ``parameters``, a
            ``CalibrationResult`` or a truth); None for the nominal robot. Rays, residual
            colours and robot poses are computed under them.
        residual_max_mm: Residual drawn red, in [mm].
        animate: Add :func:`campaign_animation` of the readings.
        viewer: Where to draw (default: a headless ``SceneViewer(server=False)``).

    Returns:
        The viewer drawn into (paths as listed in this module's docstring).
    """
    robot = load_robot(setup.robot)
    viewer = viewer or viz.SceneViewer(server=False)
    kinematics = calibration_kinematics(robot, setup)
    kinematics.set_parameters(_parameters_si(result))
    view = CampaignView(viewer, robot, setup, kinematics, residual_max_mm=residual_max_mm)
    values = kinematics.values
    rays_kinematics = calibration_kinematics(robot, setup)
    first: np.ndarray | None = None
    if plane is not None and len(plane):
        visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
        stage = PlaneStage(rays_kinematics, visits, setup.plane_height, (), values, view.sensor)
        view.show_plane_stage(stage, np.zeros(0))
        first = visits[0].joints
    if edges is not None and len(edges):
        stage = EdgeStage(rays_kinematics, edges.cylinder, edges.joints, setup.cylinders, (), values, view.sensor)
        view.show_edge_stage(stage, np.zeros(0))
        first = edges.joints[0] if first is None else first
    if animate and first is not None:
        viewer.animate(campaign_animation(view, rays_kinematics, plane, edges), play=False)
    if first is not None:
        view.show_robot(first)
    view.set_camera(DEFAULT_EYE)
    return viewer


def _page(viewer: viz.SceneViewer, title: str, legend: str) -> str:
    from viz.static_page import annotate_page

    return annotate_page(viewer.static_html(), title=f"{title} | {legend}", lines=(title, legend),
                         box_id="campaign-legend", target=(0.0, 0.0, PAGE_TARGET_Z))


def write_campaign_html(
    setup: CampaignSetup,
    plane: PlaneReadings | None,
    edges: EdgeReadings | None,
    result: Mapping[str, float] | object | None,
    path: str | PathLike[str],
    *,
    residual_max_mm: float = RESIDUAL_MAX_MM,
) -> Path:
    """Write the campaign's scene as one standalone HTML page (atomically).

    The page title and a corner box carry the colour legend.

    Returns:
        The absolute path written.

    Raises:
        OutputError: The page cannot be written; the file is left as it was.
    """
    from identification.outputs.atomic_output import OutputSet

    text = campaign_html(setup, plane, edges, result, residual_max_mm=residual_max_mm)
    with OutputSet() as out:
        out.add_text(path, text)
    return Path(path).resolve()


def campaign_html(
    setup: CampaignSetup,
    plane: PlaneReadings | None,
    edges: EdgeReadings | None,
    result: Mapping[str, float] | object | None,
    *,
    residual_max_mm: float = RESIDUAL_MAX_MM,
) -> str:
    """The campaign's scene as one standalone HTML page (what :func:`write_campaign_html` writes)."""
    viewer = build_campaign_scene(setup, plane, edges, result, residual_max_mm=residual_max_mm)
    with viewer:
        title = "Delta calibration campaign" + (" (identified)" if result is not None else " (nominal)")
        return _page(viewer, title, _legend(residual_max_mm))


def view_campaign(
    setup_path: str | PathLike[str],
    plane_path: str | PathLike[str] | None = None,
    edges_path: str | PathLike[str] | None = None,
    result_path: str | PathLike[str] | None = None,
    html_path: str | PathLike[str] | None = None,
    *,
    host: str = "127.0.0.1",
) -> tuple[str, viz.SceneViewer | None]:
    """``delta-calib view``: load the campaign files and show them.

    With ``html_path``, writes one standalone page and returns ``(its path, None)``. Otherwise
    starts meshcat's server, draws the scene and returns ``(its URL, the viewer)``: the
    caller prints the URL, then calls :func:`serve_forever` (which closes the viewer). The
    server listens on ``host`` only (default: this machine) and dies with this process::

        location, viewer = view_campaign(setup, plane, edges, result, html)
        print(location)
        if viewer is not None:
            serve_forever(viewer)

    Raises:
        InputFileError, SetupError: A file that cannot be read (names file, row or key).
        viz.ViewerServerError: The meshcat server could not start.
    """
    setup = load_setup(setup_path)
    plane = read_plane_csv(plane_path, tuple(setup.sensor_range)) if plane_path is not None else None
    edges = read_edges_csv(edges_path, len(setup.cylinders)) if edges_path is not None else None
    result = (
        read_parameters_json(result_path, (*DELTA_CALIBRATION_KEYS, *SENSOR_KEYS))
        if result_path is not None else None
    )
    if html_path is not None:
        return str(write_campaign_html(setup, plane, edges, result, html_path)), None
    viewer = viz.SceneViewer(server=True, host=host)
    try:
        build_campaign_scene(setup, plane, edges, result, viewer=viewer)
    except BaseException:
        viewer.close()
        raise
    return str(viewer.url), viewer


def serve_forever(viewer: viz.SceneViewer, sleep: Callable[[float], None] = time.sleep) -> None:
    """Keep a live viewer's server up until Ctrl-C (or any exception, such as the
    :class:`~identification.outputs.atomic_output.Terminated` of SIGTERM or SIGHUP), then close it
    (:func:`viz.serve_forever`, which every view shares)."""
    viz.serve_forever(viewer, sleep)
