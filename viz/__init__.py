"""Drawing of Pinocchio robots and plain geometry in meshcat.

Requires the optional dependency meshcat: ``pip install "delta-pin[viz]"``.
"""

from viz.animation import Animation, AnimationFrame
from viz.colormap import colormap
from viz.errors import (
    ArrayShapeError,
    MissingDependencyError,
    UnknownRobotError,
    UnsupportedGeometryError,
    ViewerServerError,
    VizError,
)
from viz.robot_drawing import RobotDrawing
from viz.scene_viewer import SceneViewer, serve_forever

__all__ = [
    "Animation",
    "AnimationFrame",
    "ArrayShapeError",
    "MissingDependencyError",
    "RobotDrawing",
    "SceneViewer",
    "UnknownRobotError",
    "UnsupportedGeometryError",
    "ViewerServerError",
    "VizError",
    "colormap",
    "serve_forever",
]
