"""Read back the scene embedded in a meshcat static HTML page, for tests.

A static page replays meshcat commands, each a msgpack map embedded in base64 in a
``fetch("data:application/octet-binary;base64,...")`` call. This module decodes them
(arrays become numpy arrays) and replays them into a tree of nodes with the semantics of
meshcat's viewer: ``set_object`` puts an object at a path, ``set_transform`` sets the
transform of the path's node, a node's world transform is the product of its ancestors'
transforms, and an object's own ``matrix`` (column-major, as three.js reads it) applies
on top of its node's world transform.

Typical use::

    scene = parse_scene(viewer.static_html())
    starts, ends, colors = scene.segments("/meshcat/rays")
    z = scene.vertices_world("/meshcat/hits")[:, 2]
"""

from __future__ import annotations

import base64
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import umsgpack

__all__ = ["MeshcatScene", "SceneNode", "decode_commands", "parse_scene", "rgb_from_hex"]

_COMMAND_RE = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)')

# Extension codes meshcat uses for typed arrays (meshcat.geometry.threejs_type).
_EXT_DTYPES = {0x12: np.uint8, 0x15: np.int32, 0x16: np.uint32, 0x17: np.float32}


def _ext_handler(code: int) -> Any:
    return lambda ext: np.frombuffer(ext.data, dtype=_EXT_DTYPES[code]).copy()


def decode_commands(html: str) -> list[dict[str, Any]]:
    """Decode the meshcat commands embedded in a static page, in replay order."""
    handlers = {code: _ext_handler(code) for code in _EXT_DTYPES}
    return [
        umsgpack.unpackb(base64.b64decode(b64), ext_handlers=handlers)
        for b64 in _COMMAND_RE.findall(html)
    ]


def rgb_from_hex(color: int) -> np.ndarray:
    """0xRRGGBB to RGB floats in [0, 1]."""
    return np.array([(color >> 16) & 0xFF, (color >> 8) & 0xFF, color & 0xFF]) / 255.0


def _column_major(values: Any) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(4, 4).T


@dataclass
class SceneNode:
    """One path of the scene.

    Attributes:
        path: Full path, e.g. ``/meshcat/table``.
        object: The lowered three.js object (``object``, ``geometries``, ``materials``), or None.
        transform: 4x4 transform of the node relative to its parent.
        properties: Last value of each property set at this path (e.g. ``visible``).
        children: Child nodes by name.
    """

    path: str
    object: dict[str, Any] | None = None
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    properties: dict[str, Any] = field(default_factory=dict)
    children: dict[str, SceneNode] = field(default_factory=dict)


class MeshcatScene:
    """The scene obtained by replaying a static page's commands."""

    def __init__(self, commands: list[dict[str, Any]]) -> None:
        self.commands = commands
        self.root = SceneNode("")
        self.animations: list[dict[str, Any]] = []
        for cmd in commands:
            self._apply(cmd)

    @staticmethod
    def _parts(path: str) -> list[str]:
        return [p for p in path.split("/") if p]

    def _find(self, parts: list[str], create: bool) -> SceneNode | None:
        node = self.root
        for part in parts:
            if part not in node.children:
                if not create:
                    return None
                node.children[part] = SceneNode(node.path + "/" + part)
            node = node.children[part]
        return node

    def _apply(self, cmd: dict[str, Any]) -> None:
        kind, parts = cmd["type"], self._parts(cmd.get("path", ""))
        if kind == "delete":
            parent = self._find(parts[:-1], create=False)
            if parent is not None:
                parent.children.pop(parts[-1], None)
            return
        if kind == "set_animation":
            self.animations = cmd["animations"]
            return
        node = self._find(parts, create=True)
        assert node is not None
        if kind == "set_object":
            node.object = cmd["object"]
            node.properties = {}
        elif kind == "set_transform":
            node.transform = _column_major(cmd["matrix"])
        elif kind == "set_property":
            node.properties[cmd["property"]] = cmd["value"]

    def node(self, path: str) -> SceneNode:
        """The node at ``path``; KeyError lists the paths holding objects if it is missing."""
        node = self._find(self._parts(path), create=False)
        if node is None:
            raise KeyError(f"no node {path!r}; paths with objects: {self.object_paths()}")
        return node

    def has(self, path: str) -> bool:
        """Whether ``path`` exists in the scene."""
        return self._find(self._parts(path), create=False) is not None

    def object_paths(self, under: str = "") -> list[str]:
        """Sorted paths that hold an object, below ``under`` (all when empty)."""
        out: list[str] = []
        stack = [self.root if not under else self.node(under)]
        while stack:
            node = stack.pop()
            if node.object is not None:
                out.append(node.path)
            stack.extend(node.children.values())
        return sorted(out)

    def _object(self, path: str) -> dict[str, Any]:
        obj = self.node(path).object
        if obj is None:
            raise KeyError(f"node {path!r} holds no object")
        return obj

    def object_type(self, path: str) -> str:
        """three.js type of the object: ``Mesh``, ``LineSegments``, ``Points``..."""
        return self._object(path)["object"]["type"]

    def geometry(self, path: str) -> dict[str, Any]:
        """Lowered geometry of the object (``type`` e.g. ``BoxGeometry``, ``CylinderGeometry``)."""
        obj = self._object(path)
        uuid = obj["object"]["geometry"]
        return next(g for g in obj["geometries"] if g["uuid"] == uuid)

    def material(self, path: str) -> dict[str, Any]:
        """Lowered material of the object."""
        obj = self._object(path)
        uuid = obj["object"]["material"]
        return next(m for m in obj["materials"] if m["uuid"] == uuid)

    def color(self, path: str) -> np.ndarray:
        """Material colour as RGB floats in [0, 1] (resolution 1/255)."""
        return rgb_from_hex(int(self.material(path)["color"]))

    def world_transform(self, path: str) -> np.ndarray:
        """4x4 transform of the node at ``path`` in the world (product of ancestors')."""
        T = np.eye(4)
        node = self.root
        for part in self._parts(path):
            node = node.children[part]
            T = T @ node.transform
        return T

    def object_matrix(self, path: str) -> np.ndarray:
        """The object's own 4x4 matrix, applied after the node's transform."""
        return _column_major(self._object(path)["object"].get("matrix", np.eye(4).ravel()))

    def object_to_world(self, path: str) -> np.ndarray:
        """4x4 transform from the drawn geometry's coordinates to the world."""
        return self.world_transform(path) @ self.object_matrix(path)

    def _attribute(self, path: str, name: str) -> np.ndarray:
        attribute = self.geometry(path)["data"]["attributes"][name]
        return np.asarray(attribute["array"], dtype=float).reshape(-1, attribute["itemSize"])

    def vertices(self, path: str) -> np.ndarray:
        """(N, 3) vertex positions of a BufferGeometry, in the geometry's coordinates."""
        return self._attribute(path, "position")

    def vertices_world(self, path: str) -> np.ndarray:
        """(N, 3) vertex positions of a BufferGeometry in the world."""
        v = self.vertices(path)
        T = self.object_to_world(path)
        return v @ T[:3, :3].T + T[:3, 3]

    def vertex_colors(self, path: str) -> np.ndarray:
        """(N, 3) per-vertex RGB colours of a BufferGeometry."""
        return self._attribute(path, "color")

    def segments(self, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World starts (M, 3), ends (M, 3) and start-vertex colours (M, 3) of LineSegments."""
        v = self.vertices_world(path)
        c = self.vertex_colors(path)
        return v[0::2], v[1::2], c[0::2]

    def box_corners_world(self, path: str) -> np.ndarray:
        """(8, 3) world corners of a BoxGeometry."""
        g = self.geometry(path)
        half = 0.5 * np.array([g["width"], g["height"], g["depth"]])
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        T = self.object_to_world(path)
        return (signs * half) @ T[:3, :3].T + T[:3, 3]

    def cylinder_axis_world(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        """World centres of the bottom (-y in three.js) and top (+y) faces of a CylinderGeometry."""
        g = self.geometry(path)
        T = self.object_to_world(path)
        half = 0.5 * float(g["height"])
        bottom = T @ np.array([0.0, -half, 0.0, 1.0])
        top = T @ np.array([0.0, half, 0.0, 1.0])
        return bottom[:3], top[:3]

    def animation_tracks(self) -> dict[str, dict[str, list[tuple[float, Any]]]]:
        """Animation tracks by path then property (``position``, ``quaternion``, ``visible``).

        Each track is a list of (frame, value).
        """
        out: dict[str, dict[str, list[tuple[float, Any]]]] = {}
        for animation in self.animations:
            tracks = out.setdefault(animation["path"], {})
            for track in animation["clip"]["tracks"]:
                keys = [(k["time"], k["value"]) for k in track["keys"]]
                tracks[track["name"].lstrip(".")] = keys
        return out


def parse_scene(html: str) -> MeshcatScene:
    """Replay the commands of a meshcat static page into a :class:`MeshcatScene`."""
    return MeshcatScene(decode_commands(html))
