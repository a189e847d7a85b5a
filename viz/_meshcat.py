"""Lazy import of the optional meshcat dependency."""

from __future__ import annotations

from types import ModuleType

from viz.errors import MissingDependencyError


def require_meshcat() -> ModuleType:
    """Import meshcat and its submodules, or fail with the install command."""
    try:
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        import meshcat.visualizer
    except ImportError as err:
        raise MissingDependencyError("meshcat") from err
    return meshcat


def require_umsgpack() -> ModuleType:
    """Import umsgpack, which meshcat uses to encode its commands."""
    try:
        import umsgpack
    except ImportError as err:
        raise MissingDependencyError("umsgpack") from err
    return umsgpack
