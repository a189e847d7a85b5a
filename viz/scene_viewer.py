"""A meshcat scene showing robots and plain geometry: planes, cylinders, segments, points."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from viz._meshcat import require_meshcat
from viz._window import RecordingWindow, make_visualizer
from viz.animation import Animation
from viz.errors import ArrayShapeError, UnknownRobotError, VizError
from viz.robot_drawing import RobotDrawing
from viz.shapes import (
    Y_TO_Z,
    geometry_object_shape,
    hex_color,
    phong_material,
    with_intrinsic_transform,
)
from viz.static_page import write_text_atomically

__all__ = ["AXIS_RGB", "SceneViewer", "serve_forever"]

#: Colours of a frame's x, y and z axes.
AXIS_RGB = ((0.9, 0.1, 0.1), (0.1, 0.8, 0.1), (0.1, 0.3, 0.95))


def _points(argument: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ArrayShapeError(argument, "(N, 3)", arr.shape)
    if not np.all(np.isfinite(arr)):
        raise VizError(f"{argument} holds NaN or infinite coordinates")
    return arr


def _vertex_colors(colors: ArrayLike, n: int) -> NDArray[np.float64]:
    c = np.asarray(colors, dtype=float)
    if c.shape == (3,):
        c = np.tile(c, (n, 1))
    if c.shape != (n, 3) or not np.all((c >= 0.0) & (c <= 1.0)):
        raise ArrayShapeError("colors", f"(3,) or ({n}, 3) with values in [0, 1]", c.shape)
    return c


def _placement(value: ArrayLike) -> NDArray[np.float64]:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ArrayShapeError("placement", "(4, 4) of finite numbers", T.shape)
    return T


def _translation(x: float, y: float, z: float) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


class SceneViewer:
    """A meshcat scene, live in a browser through meshcat's server or saved as a static page.

    Scene paths are relative to meshcat's root ``/meshcat``: ``add_plane("table", ...)``
    draws at ``/meshcat/table`` and a robot ``name`` at ``/meshcat/<name>/<geometry>``.
    All lengths are in [m], positions are in the world frame, colours are RGB or RGBA
    floats in [0, 1].

    Example:
        >>> with SceneViewer(server=False) as viewer:  # doctest: +SKIP
        ...     viewer.add_plane("table", height_m=0.0)
        ...     viewer.save_html("scene.html")
    """

    def __init__(
        self, zmq_url: str | None = None, *, server: bool = True, host: str = "127.0.0.1"
    ) -> None:
        """Open a scene.

        Args:
            zmq_url: ZeroMQ address of a meshcat server already running; when None and
                ``server`` is True, meshcat's own server is started (and stopped by ``close``).
            server: False for a headless scene without any server, used only to produce
                static HTML.
            host: Address the started server listens on, for both its web page and its
                ZeroMQ socket (default: this machine only). The server dies with this process.
        """
        if zmq_url is not None and not server:
            raise VizError("zmq_url names a server to use, which contradicts server=False")
        require_meshcat()
        self._window = RecordingWindow(zmq_url, start_server=server, host=host)
        self._vis = make_visualizer(self._window)
        self._robots: dict[str, RobotDrawing] = {}

    @property
    def url(self) -> str | None:
        """Web address of the live viewer page, or None for a headless scene."""
        return self._window.web_url

    @property
    def visualizer(self) -> Any:
        """The underlying ``meshcat.Visualizer``, for drawing what this class does not cover."""
        return self._vis

    def close(self) -> None:
        """Disconnect from the server and stop it if this viewer started it."""
        self._window.close()

    def __enter__(self) -> SceneViewer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _node(self, path: str) -> Any:
        parts = [p for p in str(path).split("/") if p]
        if not parts:
            raise VizError(f"scene path {path!r} is empty; give a name such as 'table'")
        return self._vis["/".join(parts)]

    # Robots

    def add_robot(
        self, name: str, model: pin.Model, visual_model: pin.GeometryModel, *, color: ArrayLike | None = None
    ) -> None:
        """Draw a robot's visual geometries under ``/<name>``, at the neutral configuration.

        Each GeometryObject is drawn at ``/<name>/<geometry name>`` with its ``meshColor``.

        Args:
            name: Scene path of the robot (``"a/b"`` nests it under ``/a``).
            model: Kinematic model. The drawing keeps it: parameters written into it later move
                the geometries at the next :meth:`display_robot`.
            visual_model: Visual geometries (boxes, cylinders, spheres, capsules, cones,
                ellipsoids, or .dae/.obj/.stl meshes).
            color: One RGB(A) colour for every geometry instead of their own (a translucent
                ghost of a second robot: alpha < 1).
        """
        drawing = RobotDrawing(name, model, visual_model)
        root = self._node(name)
        root.delete()
        for g in visual_model.geometryObjects:
            own = np.clip(np.asarray(g.meshColor, dtype=float), 0.0, 1.0) if color is None else color
            root[g.name].set_object(geometry_object_shape(g), phong_material(own))
        self._robots[name] = drawing
        self.display_robot(name, pin.neutral(model))

    def display_robot(self, name: str, q: ArrayLike) -> None:
        """Place a robot's geometries at configuration ``q``.

        Args:
            name: Name given to ``add_robot``.
            q: Configuration of shape (nq,), angles in [rad], lengths in [m].
        """
        drawing = self._robot(name)
        root = self._node(name)
        for geometry_name, T in drawing.placements(q).items():
            root[geometry_name].set_transform(T)

    def _robot(self, name: str) -> RobotDrawing:
        try:
            return self._robots[name]
        except KeyError:
            raise UnknownRobotError(name, self._robots) from None

    # Plain geometry

    def add_plane(
        self,
        path: str,
        height_m: float,
        size_m: tuple[float, float] = (1.0, 1.0),
        center: tuple[float, float] = (0.0, 0.0),
        color: ArrayLike = (0.7, 0.7, 0.7),
        thickness_m: float = 0.002,
    ) -> None:
        """Draw a horizontal plane as a thin box whose top face is at ``z = height_m``.

        Args:
            path: Scene path.
            height_m: Height of the plane's top face in [m].
            size_m: Extent along world x and y in [m].
            center: World x, y of the plane's centre in [m].
            color: RGB(A) colour.
            thickness_m: Thickness of the box below the plane in [m].
        """
        sx, sy = (float(s) for s in size_m)
        if not (sx > 0.0 and sy > 0.0 and thickness_m > 0.0):
            raise VizError(
                f"plane {path!r} needs positive size_m and thickness_m, got {size_m}, {thickness_m}"
            )
        mg = require_meshcat().geometry
        node = self._node(path)
        node.set_object(mg.Box([sx, sy, float(thickness_m)]), phong_material(color))
        node.set_transform(_translation(center[0], center[1], height_m - 0.5 * thickness_m))

    def add_cylinder(
        self,
        path: str,
        center_xy: tuple[float, float],
        radius_m: float,
        bottom_z: float,
        top_z: float,
        color: ArrayLike = (0.8, 0.5, 0.2),
    ) -> None:
        """Draw a vertical cylinder.

        Args:
            path: Scene path.
            center_xy: World x, y of the axis in [m].
            radius_m: Radius in [m].
            bottom_z: Height of the bottom face in [m].
            top_z: Height of the top face in [m], above ``bottom_z``.
            color: RGB(A) colour.
        """
        if not (radius_m > 0.0 and top_z > bottom_z):
            raise VizError(
                f"cylinder {path!r} needs radius_m > 0 and top_z > bottom_z, "
                f"got radius_m={radius_m}, bottom_z={bottom_z}, top_z={top_z}"
            )
        mg = require_meshcat().geometry
        shape = with_intrinsic_transform(mg.Cylinder(top_z - bottom_z, radius_m), Y_TO_Z)
        node = self._node(path)
        node.set_object(shape, phong_material(color))
        node.set_transform(_translation(center_xy[0], center_xy[1], 0.5 * (bottom_z + top_z)))

    def set_segments(
        self, path: str, starts: ArrayLike, ends: ArrayLike, colors: ArrayLike = (1.0, 0.0, 0.0)
    ) -> None:
        """Draw line segments, one per row, as a single LineSegments object.

        Replaces what ``path`` held; with no rows, ``path`` is deleted.

        Args:
            path: Scene path.
            starts: World start points of shape (N, 3) in [m].
            ends: World end points of shape (N, 3) in [m].
            colors: RGB colours of shape (N, 3), or one colour (3,), floats in [0, 1].
        """
        p0, p1 = _points("starts", starts), _points("ends", ends)
        if p0.shape != p1.shape:
            raise ArrayShapeError("ends", f"{p0.shape} like starts", p1.shape)
        n = p0.shape[0]
        c = _vertex_colors(colors, n)
        node = self._node(path)
        if n == 0:
            node.delete()
            return
        mg = require_meshcat().geometry
        vertices = np.empty((2 * n, 3))
        vertices[0::2], vertices[1::2] = p0, p1
        geometry = mg.PointsGeometry(
            vertices.T.astype(np.float32), color=np.repeat(c, 2, axis=0).T.astype(np.float32)
        )
        node.set_object(mg.LineSegments(geometry, mg.LineBasicMaterial(vertexColors=True)))
        node.set_transform(np.eye(4))

    def set_points(
        self,
        path: str,
        points: ArrayLike,
        colors: ArrayLike = (1.0, 1.0, 0.0),
        radius_m: float = 0.005,
    ) -> None:
        """Draw points as one meshcat Points object (screen-facing squares).

        Replaces what ``path`` held; with no rows, ``path`` is deleted.

        Args:
            path: Scene path.
            points: World positions of shape (N, 3) in [m].
            colors: RGB colours of shape (N, 3), or one colour (3,), floats in [0, 1].
            radius_m: Half the drawn size in [m] (three.js sizes points in world units,
                so this is approximate under perspective).
        """
        p = _points("points", points)
        c = _vertex_colors(colors, p.shape[0])
        if not radius_m > 0.0:
            raise VizError(f"points {path!r} need radius_m > 0, got {radius_m}")
        node = self._node(path)
        if p.shape[0] == 0:
            node.delete()
            return
        mg = require_meshcat().geometry
        geometry = mg.PointsGeometry(p.T.astype(np.float32), color=c.T.astype(np.float32))
        # White material: three.js multiplies it with the per-vertex colours.
        material = mg.PointsMaterial(size=2.0 * radius_m, color=hex_color((1.0, 1.0, 1.0)))
        node.set_object(mg.Points(geometry, material))
        node.set_transform(np.eye(4))

    def add_box(
        self, path: str, size_m: ArrayLike, placement: ArrayLike, color: ArrayLike = (0.7, 0.7, 0.7)
    ) -> None:
        """Draw a box centred on a placement, its edges along the placement's axes.

        Args:
            path: Scene path.
            size_m: Edge lengths along the placement's x, y, z in [m], each positive.
            placement: 4x4 world transform of the box's centre.
            color: RGB(A) colour.
        """
        size = np.asarray(size_m, dtype=float).reshape(-1)
        if size.shape != (3,) or not np.all(size > 0.0):
            raise VizError(f"box {path!r} needs three positive edge lengths, got {size_m}")
        mg = require_meshcat().geometry
        node = self._node(path)
        node.set_object(mg.Box(size.tolist()), phong_material(color))
        node.set_transform(_placement(placement))

    def add_oriented_cylinder(
        self, path: str, placement: ArrayLike, radius_m: float, length_m: float, color: ArrayLike = (0.8, 0.5, 0.2)
    ) -> None:
        """Draw a cylinder centred on a placement, its axis along the placement's z.

        Args:
            path: Scene path.
            placement: 4x4 world transform of the cylinder's centre.
            radius_m: Radius in [m].
            length_m: Length along the axis in [m].
            color: RGB(A) colour.
        """
        if not (radius_m > 0.0 and length_m > 0.0):
            raise VizError(f"cylinder {path!r} needs radius_m > 0 and length_m > 0, got {radius_m}, {length_m}")
        mg = require_meshcat().geometry
        node = self._node(path)
        node.set_object(with_intrinsic_transform(mg.Cylinder(length_m, radius_m), Y_TO_Z), phong_material(color))
        node.set_transform(_placement(placement))

    def set_axes(
        self, path: str, placements: ArrayLike, length_m: float, colors: ArrayLike = AXIS_RGB
    ) -> None:
        """Draw frames as x, y, z axes (one LineSegments object, three segments per frame).

        Replaces what ``path`` held; with no frames, ``path`` is deleted.

        Args:
            path: Scene path.
            placements: (N, 4, 4) world transforms of the frames (one frame: (4, 4)).
            length_m: Length of each axis in [m].
            colors: RGB colours of the x, y and z axes, (3, 3), floats in [0, 1].
        """
        T = np.asarray(placements, dtype=float)
        if T.shape == (4, 4):
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ArrayShapeError("placements", "(N, 4, 4) or (4, 4)", T.shape)
        rgb = np.asarray(colors, dtype=float)
        if rgb.shape != (3, 3):
            raise ArrayShapeError("colors", "(3, 3)", rgb.shape)
        if not length_m > 0.0:
            raise VizError(f"axes {path!r} need length_m > 0, got {length_m}")
        origins = np.repeat(T[:, :3, 3], 3, axis=0)
        tips = origins + length_m * T[:, :3, :3].transpose(0, 2, 1).reshape(-1, 3)
        self.set_segments(path, origins, tips, np.tile(rgb, (len(T), 1)))

    def set_placement(self, path: str, placement: ArrayLike) -> None:
        """Set the 4x4 transform of the node at ``path`` (relative to its parent)."""
        self._node(path).set_transform(_placement(placement))

    def set_visible(self, path: str, visible: bool) -> None:
        """Show or hide the object at ``path`` and its children."""
        self._node(path).set_property("visible", bool(visible))

    def delete(self, path: str) -> None:
        """Remove the object at ``path`` and its children."""
        self._node(path).delete()

    # Animation and export

    def animate(self, animation: Animation, *, play: bool = True, repetitions: int = 1) -> None:
        """Load an animation into the scene (and into static pages saved afterwards).

        Args:
            animation: Frames of robot configurations and path visibilities.
            play: Start playing at once.
            repetitions: Number of times to play it.
        """
        manim = require_meshcat().animation
        clip = manim.Animation(default_framerate=animation.fps)
        for i, frame in enumerate(animation.frames):
            with clip.at_frame(self._vis, i) as at:
                for name, q in frame.robot_q.items():
                    for geometry_name, T in self._robot(name).placements(q).items():
                        at[name][geometry_name].set_transform(T)
                for path, visible in frame.visible.items():
                    parts = [p for p in path.split("/") if p]
                    at["/".join(parts)].set_property("visible", "boolean", visible)
                for path, T in frame.placements.items():
                    parts = [p for p in path.split("/") if p]
                    at["/".join(parts)].set_transform(T)
        self._vis.set_animation(clip, play=play, repetitions=repetitions)

    def static_html(self) -> str:
        """A standalone HTML page of the scene drawn through this viewer; opens without a server."""
        return self._window.get_scene()

    def save_html(self, path: str | os.PathLike[str]) -> Path:
        """Write ``static_html()`` to ``path`` atomically (temporary file, then rename).

        Returns:
            The absolute path written.
        """
        return write_text_atomically(path, self.static_html())


def serve_forever(viewer: SceneViewer, sleep: Callable[[float], None] = time.sleep) -> None:
    """Keep a live viewer's server up until Ctrl-C (or any exception, such as a signal turned into
    one), then close it."""
    try:
        while True:
            sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
