"""The built-in robots by name, and the loader that knows them.

A built-in robot is a client of the generic core: its URDF is written from a geometry record,
and its named keys are ordinary placement parameters on that URDF's joints and frames. The core
loads it as a :class:`~delta_pin.robot_model.BuiltinRobot` record; this registry only names them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import UnknownNameError
from ..robot_model import BuiltinRobot, RobotModel, load_robot_file

__all__ = ["BUILTIN_ROBOTS", "builtin_robot", "load_robot"]


def _delta4() -> BuiltinRobot:
    from .delta4 import OFFSET_KEYS, DeltaGeometry, delta_named_parameters, delta_urdf

    return BuiltinRobot(
        name="delta4",
        description="the Delta 4 of Maurine and Dombre: three rotary motors, a fourth axis, a laser",
        urdf=lambda geometry: delta_urdf(geometry or DeltaGeometry()),
        parameters=delta_named_parameters,
        groups=(("offsets", OFFSET_KEYS),),
    )


def _linear_delta() -> BuiltinRobot:
    from .linear_delta import (
        GEOMETRY_KEYS,
        LinearDeltaGeometry,
        linear_delta_geometry_from,
        linear_delta_named_parameters,
        linear_delta_urdf,
    )

    return BuiltinRobot(
        name="linear_delta",
        description="a linear delta printer: three carriages on vertical towers, parallelogram rods",
        urdf=lambda geometry: linear_delta_urdf(geometry or LinearDeltaGeometry()),
        parameters=linear_delta_named_parameters,
        geometry_keys=GEOMETRY_KEYS,
        geometry_from=linear_delta_geometry_from,
    )


def _hexapod() -> BuiltinRobot:
    from .hexapod import HexapodGeometry, hexapod_home, hexapod_named_parameters, hexapod_urdf

    return BuiltinRobot(
        name="hexapod",
        description="a Gough-Stewart platform: six prismatic legs, universal and spherical joints",
        urdf=lambda geometry: hexapod_urdf(geometry or HexapodGeometry()),
        parameters=hexapod_named_parameters,
        home=lambda geometry: hexapod_home(geometry or HexapodGeometry()),
    )


_FACTORIES: dict[str, Callable[[], BuiltinRobot]] = {
    "delta4": _delta4, "linear_delta": _linear_delta, "hexapod": _hexapod,
}
BUILTIN_ROBOTS = tuple(_FACTORIES)


def builtin_robot(name: str) -> BuiltinRobot:
    """The built-in robot of a name; raises :class:`UnknownNameError` listing the valid ones."""
    if name not in _FACTORIES:
        raise UnknownNameError("built-in robot", name, BUILTIN_ROBOTS)
    return _FACTORIES[name]()


def load_robot(
    source: str | Path | BuiltinRobot,
    *,
    free_flyer: bool = True,
    geometry: Any = None,
    package_dirs: list[str] | None = None,
    loops: str | Path | None = None,
) -> RobotModel:
    """Load a built-in robot by name (``BUILTIN_ROBOTS``), or anything the core loader takes.

    Args:
        source: A built-in name, a :class:`~delta_pin.robot_model.BuiltinRobot` record or the
            path of a URDF file.
        free_flyer: Give the model a free-flyer root that carries the base placement.
        geometry: Dimensions for a built-in robot (its geometry record; default: nominal).
        package_dirs: Where ``package://`` mesh paths are resolved.
        loops: A ``robot.yaml`` sidecar for a URDF file (:mod:`delta_pin.sidecar_loops`).

    Raises:
        ModelFileError: Unreadable file, or a loop naming a frame the model lacks; the message
            lists the built-in names when the source is neither.
    """
    if isinstance(source, str) and source in _FACTORIES:
        source = builtin_robot(source)
    return load_robot_file(
        source, free_flyer=free_flyer, geometry=geometry, package_dirs=package_dirs, loops=loops,
        known_names=BUILTIN_ROBOTS,
    )
