"""Measurement kinds: what a sensor reads, as an exact residual and Jacobian through the loops.

One module per kind (``point``, ``pose``, ``distance``, ``contact``, ``edge``) beside the
abstract :class:`Measurement` they share. The fit, the bound, the simulator and the viewer all
read the same residuals.
"""

from identification.measurements.contact import ContactMeasurement
from identification.measurements.distance import DistanceMeasurement
from identification.measurements.edge import EdgeMeasurement, RimTarget
from identification.measurements.measurement import Measurement, Residual
from identification.measurements.point import PointMeasurement
from identification.measurements.pose import PoseMeasurement

#: The kinds by their name in ``calibration.toml``.
MEASUREMENT_TYPES = {
    "contact": ContactMeasurement,
    "distance": DistanceMeasurement,
    "edge": EdgeMeasurement,
    "point": PointMeasurement,
    "pose": PoseMeasurement,
}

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
