"""A campaign's data files: ``plane.csv``, ``edges.csv``, ``truth.json`` and ``result.json``.

Files hold mm and deg, with the unit in each column name (docs/file_formats.md); the readings returned are SI
(m, rad). Parameter values keep their keys' units (``d_x_mm`` in mm), as
:func:`delta_pin.to_si` expects. Every writer renders the whole file in memory, then replaces the
target through a temporary file in the same folder, so a failure never leaves a half-written file.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np

from identification.errors import IdentificationError
from identification.outputs.text_files import (
    CsvRow,
    csv_rows,
    write_text_atomic,
)

__all__ = [
    "EDGE_COLUMNS",
    "JOINT_COLUMNS",
    "PLANE_COLUMNS",
    "EdgeReadings",
    "PlaneReadings",
    "read_edges_csv",
    "read_plane_csv",
    "render_edges_csv",
    "render_plane_csv",
    "write_edges_csv",
    "write_plane_csv",
]

JOINT_COLUMNS = ("theta1_deg", "theta2_deg", "theta3_deg", "theta4_deg")
PLANE_COLUMNS = ("knot", *JOINT_COLUMNS, "distance_mm")
EDGE_COLUMNS = ("cylinder", *JOINT_COLUMNS)

_INTEGER = re.compile(r"[+-]?[0-9]+")
#: Largest knot or cylinder index accepted in a CSV file (far beyond any campaign).
MAX_INDEX = 10**9
#: Largest recorded joint angle accepted, either way, in [deg] (ten turns).
MAX_JOINT_DEG = 3600.0

def _frozen_array(values: Any, dtype: type, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    array = np.array(values, dtype=dtype)
    if array.size == 0 and len(shape) == 2:
        array = array.reshape(0, shape[1])
    fits = array.ndim == len(shape) and all(n in (None, m) for n, m in zip(shape, array.shape))
    if not fits:
        wanted = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
        raise IdentificationError(f"{name} must have shape {wanted}, got {array.shape}")
    array.setflags(write=False)
    return array


def _integer_array(values: Any, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.size and not np.issubdtype(array.dtype, np.integer):
        raise IdentificationError(f"{name} must hold integers, got dtype {array.dtype}")
    return _frozen_array(array, np.int64, (None,), name)


@dataclass(frozen=True, eq=False)
class PlaneReadings:
    """Laser distances to the plane, one per reading (arrays are read-only copies).

    Attributes:
        knot: (N,) index of the grid knot of each reading.
        joints: (N, 4) recorded joint angles ``[theta1, theta2, theta3, theta4]`` in [rad].
        distance: (N,) laser distance in [m].
        source: Where the readings came from (a file path), for messages.
    """

    knot: np.ndarray
    joints: np.ndarray
    distance: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        knot = _integer_array(self.knot, "knot")
        n = knot.shape[0]
        object.__setattr__(self, "knot", knot)
        object.__setattr__(self, "joints", _frozen_array(self.joints, float, (n, 4), "joints"))
        object.__setattr__(self, "distance", _frozen_array(self.distance, float, (n,), "distance"))

    def __len__(self) -> int:
        return int(self.knot.shape[0])


@dataclass(frozen=True, eq=False)
class EdgeReadings:
    """Rim crossings of the laser spot, one per detection (arrays are read-only copies).

    Attributes:
        cylinder: (N,) index of the cylinder crossed, in the setup's order from 0.
        joints: (N, 4) recorded joint angles ``[theta1, theta2, theta3, theta4]`` in [rad].
        source: Where the readings came from (a file path), for messages.
    """

    cylinder: np.ndarray
    joints: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        cylinder = _integer_array(self.cylinder, "cylinder")
        n = cylinder.shape[0]
        object.__setattr__(self, "cylinder", cylinder)
        object.__setattr__(self, "joints", _frozen_array(self.joints, float, (n, 4), "joints"))

    def __len__(self) -> int:
        return int(self.cylinder.shape[0])


# ---- CSV ------------------------------------------------------------------------------------


def _index(row: CsvRow, column: str) -> int:
    """A knot or cylinder index: a non-negative integer at most :data:`MAX_INDEX`."""
    text = row.fields[column].strip()
    if not _INTEGER.fullmatch(text):
        raise row.error(f"{column} {text!r} is not an integer", column)
    if len(text.lstrip("+-").lstrip("0")) > len(str(MAX_INDEX)):
        raise row.error(f"{column} {text} is too large (at most {MAX_INDEX})", column)
    value = int(text)
    if value < 0:
        raise row.error(f"{column} {text} is negative", column)
    if value > MAX_INDEX:
        raise row.error(f"{column} {text} is too large (at most {MAX_INDEX})", column)
    return value


def _joints_deg(row: CsvRow) -> list[float]:
    values = [row.number(column) for column in JOINT_COLUMNS]
    for column, value in zip(JOINT_COLUMNS, values):
        if abs(value) > MAX_JOINT_DEG:
            raise row.error(
                f"{column} {row.fields[column].strip()} is out of range (at most "
                f"{MAX_JOINT_DEG:g} deg either way)", column
            )
    return values


def read_plane_csv(
    path: str | PathLike[str], sensor_range: tuple[float, float] | None = None
) -> PlaneReadings:
    """Read ``plane.csv``: ``knot,theta1_deg,theta2_deg,theta3_deg,theta4_deg,distance_mm``.

    Columns may come in any order; blank lines are skipped.

    Args:
        path: The file.
        sensor_range: ``(min, max)`` laser range in [m]; a distance outside it is an error.

    Returns:
        The readings in SI (joints in [rad], distances in [m]).

    Raises:
        InputFileError: Missing file, bad header, or a bad row (named by row, line and column).
    """
    knots: list[int] = []
    joints_deg: list[list[float]] = []
    distances_mm: list[float] = []
    for row in csv_rows(path, PLANE_COLUMNS):
        knot = _index(row, "knot")
        joints = _joints_deg(row)
        distance_mm = row.number("distance_mm")
        text = row.fields["distance_mm"].strip()
        if distance_mm < 0.0:
            raise row.error(f"distance_mm {text} is negative", "distance_mm")
        if sensor_range is not None:
            low, high = sensor_range
            if not low <= distance_mm / 1000.0 <= high:
                raise row.error(
                    f"distance_mm {text} is outside the sensor range "
                    f"[{low * 1e3:g}, {high * 1e3:g}] mm",
                    "distance_mm",
                )
        knots.append(knot)
        joints_deg.append(joints)
        distances_mm.append(distance_mm)
    return PlaneReadings(
        knot=np.array(knots, dtype=np.int64),
        joints=np.deg2rad(np.array(joints_deg, dtype=float)),
        distance=np.array(distances_mm, dtype=float) / 1000.0,
        source=str(path),
    )


def read_edges_csv(path: str | PathLike[str], n_cylinders: int | None = None) -> EdgeReadings:
    """Read ``edges.csv``: ``cylinder,theta1_deg,theta2_deg,theta3_deg,theta4_deg``.

    Columns may come in any order; blank lines are skipped.

    Args:
        path: The file.
        n_cylinders: How many cylinders the setup has; an index outside ``0..n-1`` is an error.

    Returns:
        The readings in SI (joints in [rad]).

    Raises:
        InputFileError: Missing file, bad header, or a bad row (named by row, line and column).
    """
    cylinders: list[int] = []
    joints_deg: list[list[float]] = []
    for row in csv_rows(path, EDGE_COLUMNS):
        cylinder = _index(row, "cylinder")
        if n_cylinders is not None and cylinder >= n_cylinders:
            has = f"{n_cylinders}: 0..{n_cylinders - 1}" if n_cylinders > 0 else "none"
            raise row.error(
                f"unknown cylinder index {cylinder} (the setup has {has})", "cylinder"
            )
        cylinders.append(cylinder)
        joints_deg.append(_joints_deg(row))
    return EdgeReadings(
        cylinder=np.array(cylinders, dtype=np.int64),
        joints=np.deg2rad(np.array(joints_deg, dtype=float)),
        source=str(path),
    )


def _render_csv(
    path: str | PathLike[str], header: Sequence[str], columns: Sequence[np.ndarray]
) -> str:
    values = np.column_stack(columns)
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    if bad.size:
        raise IdentificationError(f"cannot write {path}: row {bad[0] + 1} holds NaN or infinity")
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for record in values:
        writer.writerow([str(int(record[0])), *(repr(float(v)) for v in record[1:])])
    return buffer.getvalue()


def render_plane_csv(readings: PlaneReadings, path: str | PathLike[str] = "plane.csv") -> str:
    """The text of ``plane.csv`` (joints in deg, distances in mm, every digit kept).

    Raises:
        IdentificationError: A value is not finite (``path`` names the file in the message).
    """
    return _render_csv(
        path,
        PLANE_COLUMNS,
        [readings.knot, np.rad2deg(readings.joints), readings.distance * 1000.0],
    )


def render_edges_csv(readings: EdgeReadings, path: str | PathLike[str] = "edges.csv") -> str:
    """The text of ``edges.csv`` (joints in deg, every digit kept).

    Raises:
        IdentificationError: A value is not finite (``path`` names the file in the message).
    """
    return _render_csv(path, EDGE_COLUMNS, [readings.cylinder, np.rad2deg(readings.joints)])


def write_plane_csv(readings: PlaneReadings, path: str | PathLike[str]) -> None:
    """Write ``plane.csv`` (joints in deg, distances in mm, every digit kept), atomically.

    Raises:
        IdentificationError: A value is not finite, or the file cannot be written.
    """
    write_text_atomic(path, render_plane_csv(readings, path))


def write_edges_csv(readings: EdgeReadings, path: str | PathLike[str]) -> None:
    """Write ``edges.csv`` (joints in deg, every digit kept), atomically.

    Raises:
        IdentificationError: A value is not finite, or the file cannot be written.
    """
    write_text_atomic(path, render_edges_csv(readings, path))


