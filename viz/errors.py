"""Errors raised by the viewer package."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "ArrayShapeError",
    "MissingDependencyError",
    "UnknownRobotError",
    "UnsupportedGeometryError",
    "ViewerServerError",
    "VizError",
]


class VizError(Exception):
    """Base class of every error raised by :mod:`viz`."""


class MissingDependencyError(VizError, ImportError):
    """An optional dependency of the viewer is not installed.

    Attributes:
        package: Name of the missing import.
    """

    def __init__(self, package: str) -> None:
        self.package = package
        super().__init__(
            f"viz needs the optional package {package!r}; "
            'install it with: pip install "delta-pin[viz]"'
        )


class ArrayShapeError(VizError, ValueError):
    """An array argument has the wrong shape or values.

    Attributes:
        argument: Name of the offending argument.
        expected: Description of the valid shape.
        got: Shape that was received.
    """

    def __init__(self, argument: str, expected: str, got: tuple[int, ...]) -> None:
        self.argument = argument
        self.expected = expected
        self.got = got
        super().__init__(f"{argument} must have shape {expected}, got shape {got}")


class UnknownRobotError(VizError, KeyError):
    """A robot name was not added to the scene.

    Attributes:
        name: Requested name.
        valid: Names of the robots in the scene.
    """

    def __init__(self, name: str, valid: Iterable[str]) -> None:
        self.name = name
        self.valid = tuple(sorted(valid))
        super().__init__(f"no robot named {name!r} in the scene; valid names: {list(self.valid)}")

    def __str__(self) -> str:
        return str(self.args[0])


class UnsupportedGeometryError(VizError, TypeError):
    """A geometry object has a shape the viewer cannot draw.

    Attributes:
        geometry_name: Name of the pinocchio GeometryObject.
        shape_type: Type name of its collision geometry.
        supported: Type names the viewer can draw.
    """

    def __init__(self, geometry_name: str, shape_type: str, supported: Iterable[str]) -> None:
        self.geometry_name = geometry_name
        self.shape_type = shape_type
        self.supported = tuple(supported)
        super().__init__(
            f"geometry {geometry_name!r} has shape {shape_type}, which viz cannot draw; "
            f"supported: {', '.join(self.supported)} and meshes with an existing meshPath"
        )


class ViewerServerError(VizError, RuntimeError):
    """The meshcat server could not be started or reached."""
