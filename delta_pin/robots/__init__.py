"""The built-in robots, clients of the :mod:`delta_pin` core: each writes its URDF from a
geometry record and names its own keys as ordinary placement parameters.

* ``delta4`` (:mod:`delta_pin.robots.delta4`): the Delta 4 of Maurine and Dombre, three rotary
  motors, a fourth axis and a laser sensor frame;
* ``linear_delta`` (:mod:`delta_pin.robots.linear_delta`): a linear delta printer;
* ``hexapod`` (:mod:`delta_pin.robots.hexapod`): a Gough-Stewart platform.

:func:`load_robot` takes their names beside everything the core loader takes.
"""

from .delta4 import (
    DELTA_CALIBRATION_KEYS,
    OFFSET_KEYS,
    SENSOR_KEYS,
    DeltaGeometry,
    delta_closed_form_ik,
    delta_parameters,
    delta_urdf,
)
from .hexapod import HexapodGeometry, hexapod_urdf
from .linear_delta import LinearDeltaGeometry, linear_delta_urdf
from .registry import BUILTIN_ROBOTS, builtin_robot, load_robot

__all__ = [
    "BUILTIN_ROBOTS",
    "DELTA_CALIBRATION_KEYS",
    "DeltaGeometry",
    "HexapodGeometry",
    "LinearDeltaGeometry",
    "OFFSET_KEYS",
    "SENSOR_KEYS",
    "builtin_robot",
    "delta_closed_form_ik",
    "delta_parameters",
    "delta_urdf",
    "hexapod_urdf",
    "linear_delta_urdf",
    "load_robot",
]
