"""Held-out validation of the Delta campaign: fit on part of the knots and edges, predict the rest.

``identify --validate FRACTION`` keeps a random fraction of the plane's knots (all readings of a
knot go together, so no knot is half fitted) and of the edge detections out of both stages,
identifies on the rest, and reports how well the nominal and the identified models predict the
held-out readings: the rms of (modelled - measured) distance in mm and of the spot's distance to
the rim in mm. The same verdict as ``calibrate --validate``: a calibration that predicts its own
robot's unseen data worse than the nominal model must not be applied.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from delta_pin import ClosedChainKinematics, RowError, to_si
from identification.delta4.files import EdgeReadings, PlaneReadings
from identification.delta4.laser import LaserSensor, edge_residuals, plane_distances, rim_targets
from identification.delta4.setup import CampaignSetup
from identification.errors import InputFileError

__all__ = ["CampaignValidation", "held_out_prediction", "split_campaign"]


@dataclass(frozen=True)
class CampaignValidation:
    """Prediction of held-out plane readings and edge detections.

    Attributes:
        knots: Held-out knots; readings: their readings; edges: held-out detections.
        nominal: ``{"plane_rms_mm", "edges_rms_mm"}`` under the nominal model.
        calibrated: The same under the identified model.
    """

    knots: int
    readings: int
    edges: int
    nominal: dict[str, float]
    calibrated: dict[str, float]

    @property
    def improved(self) -> bool:
        """Whether the identified model predicts every held-out data set better."""
        return all(self.calibrated[k] < self.nominal[k] for k in self.nominal)

    def verdict(self) -> str:
        parts = [
            f"{name.split('_')[0]} rms {self.nominal[name]:.4g} -> {self.calibrated[name]:.4g} mm"
            for name in self.nominal
        ]
        word = "better" if self.improved else "WORSE"
        return (
            f"held-out check ({self.knots} knots, {self.readings} readings, {self.edges} edges): the "
            f"identified model predicts them {word} than the nominal one ({'; '.join(parts)})"
        )

    def to_dict(self) -> dict:
        return {
            "held_out": {"knots": self.knots, "readings": self.readings, "edges": self.edges},
            "nominal": self.nominal, "calibrated": self.calibrated,
            "improved": self.improved, "verdict": self.verdict(),
        }


def split_campaign(
    plane: PlaneReadings | None, edges: EdgeReadings | None, fraction: float, seed: int = 0
) -> tuple[PlaneReadings | None, PlaneReadings | None, EdgeReadings | None, EdgeReadings | None]:
    """Split readings into fitted and held-out: whole knots of the plane, single edge detections.

    Raises:
        InputFileError: A fraction outside (0, 1), or too few knots or edges to split.
    """
    if not 0.0 < fraction < 1.0:
        raise InputFileError("--validate", f"the held-out fraction must be in (0, 1), got {fraction:g}")
    rng = np.random.default_rng(seed)
    plane_fit = plane_held = edges_fit = edges_held = None
    if plane is not None:
        knots = np.unique(plane.knot)
        held = min(max(int(round(fraction * knots.size)), 1), knots.size - 1)
        if knots.size < 2:
            raise InputFileError(plane.source, "one knot cannot be split into fitted and held-out knots")
        chosen = set(rng.permutation(knots)[:held].tolist())
        mask = np.array([k in chosen for k in plane.knot])
        plane_fit = PlaneReadings(plane.knot[~mask], plane.joints[~mask], plane.distance[~mask], plane.source)
        plane_held = PlaneReadings(plane.knot[mask], plane.joints[mask], plane.distance[mask], plane.source)
    if edges is not None:
        if len(edges) < 2:
            raise InputFileError(edges.source, "one detection cannot be split into fitted and held-out ones")
        held = min(max(int(round(fraction * len(edges))), 1), len(edges) - 1)
        mask = np.zeros(len(edges), dtype=bool)
        mask[rng.permutation(len(edges))[:held]] = True
        edges_fit = EdgeReadings(edges.cylinder[~mask], edges.joints[~mask], edges.source)
        edges_held = EdgeReadings(edges.cylinder[mask], edges.joints[mask], edges.source)
    return plane_fit, plane_held, edges_fit, edges_held


def _rms(values: list[float]) -> float:
    return float(math.sqrt(np.mean(np.square(values)))) * 1e3 if values else math.nan


def held_out_prediction(
    kinematics: ClosedChainKinematics,
    setup: CampaignSetup,
    plane: PlaneReadings | None,
    edges: EdgeReadings | None,
    identified_mm_deg: Mapping[str, float],
) -> CampaignValidation:
    """Rms prediction errors of held-out readings, nominal and identified (mm)."""
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    figures = {}
    for label, values in (("nominal", {}), ("calibrated", dict(identified_mm_deg))):
        kinematics.set_parameters(to_si(values))
        out = {}
        try:
            if plane is not None:
                readings = plane
                predicted = plane_distances(kinematics, sensor, setup.plane_height,
                                            np.asarray(plane.joints, dtype=float), ())[0]
                out["plane_rms_mm"] = _rms(list(predicted - np.asarray(plane.distance, dtype=float)))
            if edges is not None:
                readings = edges
                targets = rim_targets(setup.cylinders)
                residual = edge_residuals(kinematics, sensor, targets, edges.cylinder,
                                          np.asarray(edges.joints, dtype=float), ())
                out["edges_rms_mm"] = _rms(list(residual.value.reshape(-1)))
        except RowError as err:
            raise InputFileError(
                readings.source, f"held-out reading {err.row + 1}: the {label} robot cannot take its "
                f"joint angles: {err.cause}") from err
        figures[label] = out
    kinematics.set_parameters(to_si(dict(identified_mm_deg)))
    return CampaignValidation(
        knots=0 if plane is None else int(np.unique(plane.knot).size),
        readings=0 if plane is None else len(plane), edges=0 if edges is None else len(edges),
        nominal=figures["nominal"], calibrated=figures["calibrated"],
    )
