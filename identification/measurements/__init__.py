"""Measurement kinds: what a sensor reads, as an exact residual and Jacobian through the loops.

One module per kind (``point``, ``pose``, ``distance``, ``contact``, ``edge``) beside the
abstract :class:`Measurement` they share. The fit, the bound, the simulator and the viewer all
read the same residuals; the project reader and the data files ask the kind for its keys and
columns. A new kind is one new module here (and its case in ``tests/test_measurement_kinds.py``):
every concrete :class:`Measurement` subclass defined in a module of this package is found and
listed in :data:`MEASUREMENT_TYPES` under its ``kind`` (see ``docs/adding_a_measurement_kind.md``).
"""

import importlib
import inspect
import pkgutil

from identification.measurements.contact import ContactMeasurement
from identification.measurements.distance import DistanceMeasurement
from identification.measurements.edge import EdgeMeasurement, RimTarget
from identification.measurements.measurement import Measurement, Residual
from identification.measurements.point import PointMeasurement
from identification.measurements.pose import PoseMeasurement


def _find_kinds() -> dict[str, type[Measurement]]:
    """Every concrete :class:`Measurement` subclass defined in a module of this package, by kind.

    Raises:
        TypeError: A kind that lacks ``kind``, ``columns`` or ``units``, or a ``kind`` twice.
    """
    found: dict[str, type[Measurement]] = {}
    for module_info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{module_info.name}")
        for cls in vars(module).values():
            if not (isinstance(cls, type) and issubclass(cls, Measurement)) or inspect.isabstract(cls):
                continue
            if cls.__module__ != module.__name__:
                continue  # imported there, defined elsewhere
            for attribute in ("kind", "columns", "units"):
                if not hasattr(cls, attribute):
                    raise TypeError(f"measurement kind {cls.__module__}.{cls.__qualname__} does not set {attribute!r}")
            if cls.kind in found:
                raise TypeError(f"measurement kind {cls.kind!r} is defined twice: {found[cls.kind].__qualname__} "
                                f"and {cls.__module__}.{cls.__qualname__}")
            found[cls.kind] = cls
    return dict(sorted(found.items()))


#: The kinds by their name in ``calibration.toml`` (their ``kind``), sorted.
MEASUREMENT_TYPES: dict[str, type[Measurement]] = _find_kinds()

__all__ = [
    "MEASUREMENT_TYPES",
    "ContactMeasurement",
    "DistanceMeasurement",
    "EdgeMeasurement",
    "Measurement",
    "PointMeasurement",
    "PoseMeasurement",
    "Residual",
    "RimTarget",
]
