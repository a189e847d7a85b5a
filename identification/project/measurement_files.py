"""Measurement data files of any robot: one CSV row per measurement.

The header holds one column per read joint, ``<joint>_deg`` (revolute or continuous) or
``<joint>_mm`` (prismatic, along its axis), the measurement kind's own columns
(:attr:`~identification.measurements.Measurement.columns`), which the kind checks and formats,
and optionally a column ``pose`` (any text): rows of any file with the same text are one pose of
the robot (:mod:`identification.project.poses`), all in any order. Any other column (a time
stamp) is ignored and named in :attr:`MeasurementData.ignored_columns`. A joint that follows a
read one (URDF ``<mimic>``) has no column: its reading is computed from its master's.
Values are in mm and degrees; the arrays returned are SI. Every error names the file, the row and
the column.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from delta_pin import RobotModel, offset_key
from delta_pin.joint_compliance import Payload
from delta_pin.joint_roles import actuated_readings
from identification.measurements import Measurement
from identification.outputs.text_files import csv_header, csv_rows

__all__ = [
    "POSE_COLUMN",
    "MeasurementData",
    "joint_columns",
    "joint_units",
    "read_measurement_csv",
    "render_measurement_csv",
]

#: The optional column naming the pose a row was read at.
POSE_COLUMN = "pose"
#: SI per file unit of a joint column.
_UNIT_SCALE = {"mm": 1e-3, "deg": math.pi / 180.0}


def _unit(robot: RobotModel, joint: str) -> str:
    return "mm" if offset_key(robot, joint).endswith("_mm") else "deg"


def joint_units(robot: RobotModel) -> tuple[str, ...]:
    """``"deg"`` or ``"mm"`` per actuated joint (the mimic ones included), in the robot's order."""
    return tuple(_unit(robot, joint) for joint in robot.actuated_joints)


def joint_columns(robot: RobotModel) -> tuple[str, ...]:
    """The joint columns of a data file: ``<joint>_deg`` or ``<joint>_mm`` per read joint."""
    return tuple(f"{joint}_{_unit(robot, joint)}" for joint in robot.read_joints)


@dataclass(frozen=True)
class MeasurementData:
    """The rows of one measurement file.

    Attributes:
        measurement: The measurement kind, as configured in the project.
        actuated: (N, n_act) recorded joint readings, SI (rad, m), read-only.
        observed: (N, k) the kind's own values, SI, read-only (k may be 0).
        source: The file, as named in messages.
        lines: The 1-based line of each row in the file (the header is line 1).
        poses: The ``pose`` column's text of each row, or None when the file has no such column.
        payload: The point mass the robot carried while the file was recorded (its joints' sag
            under it, :mod:`delta_pin.joint_compliance`), or None.
        ignored_columns: The header's columns that are neither a read joint's, the kind's own
            nor ``pose``, in file order: read past.
    """

    measurement: Measurement
    actuated: np.ndarray
    observed: np.ndarray
    source: str
    lines: tuple[int, ...]
    poses: tuple[str, ...] | None = None
    payload: Payload | None = None
    ignored_columns: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.actuated.shape[0])

    def where(self, row: int) -> str:
        """``file row R (line L)`` of a 0-based row index."""
        return f"{self.source} row {row + 1} (line {self.lines[row]})"

    def subset(self, rows: Sequence[int]) -> MeasurementData:
        """The same data restricted to some rows."""
        rows = np.asarray(rows, dtype=int)
        actuated, observed = self.actuated[rows], self.observed[rows]
        actuated.setflags(write=False)
        observed.setflags(write=False)
        return MeasurementData(
            self.measurement, actuated, observed, self.source, tuple(self.lines[r] for r in rows),
            None if self.poses is None else tuple(self.poses[r] for r in rows), self.payload, self.ignored_columns,
        )


def read_measurement_csv(path: str | PathLike[str], robot: RobotModel, measurement: Measurement) -> MeasurementData:
    """Read a measurement file for a robot and a measurement kind.

    The readings of the joints that follow a read one (URDF ``<mimic>``) are computed from
    their masters', so that ``actuated`` holds every actuated joint's.

    Raises:
        InputFileError: Missing file, a header without a required column (naming an ignored
            column that looks like it), malformed or non-finite value, a value the kind refuses
            (:meth:`~identification.measurements.Measurement.check_observed`); the message
            names the file, row and column.
    """
    path = Path(path)
    name = str(path)
    joints = joint_columns(robot)
    own = measurement.columns
    expected = (*joints, *own)
    header = csv_header(path)
    labelled = POSE_COLUMN in header
    ignored = tuple(dict.fromkeys(c for c in header if c not in expected and c != POSE_COLUMN))
    actuated: list[list[float]] = []
    observed: list[list[float]] = []
    lines: list[int] = []
    poses: list[str] = []
    for row in csv_rows(path, (*expected, POSE_COLUMN) if labelled else expected, ignored=ignored):
        values = [row.number(column) for column in expected]
        actuated.append(values[: len(joints)])
        observed.append(values[len(joints):])
        lines.append(row.line)
        if labelled:
            poses.append(row.fields[POSE_COLUMN].strip())
    scales = np.array([_UNIT_SCALE[c.rsplit("_", 1)[1]] for c in joints])
    read_si = np.array(actuated, dtype=float).reshape(len(lines), len(joints)) * scales
    actuated_si = actuated_readings(robot, read_si) if robot.mimics else read_si
    observed_si = np.array([measurement.from_file_units(v) for v in observed], dtype=float).reshape(len(lines), len(own))
    measurement.check_observed(observed_si, name, tuple(lines))
    actuated_si.setflags(write=False)
    observed_si.setflags(write=False)
    return MeasurementData(measurement, actuated_si, observed_si, name, tuple(lines), tuple(poses) if labelled else None,
                           ignored_columns=ignored)


def render_measurement_csv(robot: RobotModel, measurement: Measurement, actuated: np.ndarray, observed: np.ndarray) -> str:
    """The CSV text of measurements (SI arrays in, mm/deg written, full precision).

    ``actuated`` holds the readings of the read joints first (every actuated joint's, as
    :func:`read_measurement_csv` returns them, or only the read ones'); only the read joints'
    are written: a mimic joint has no column.
    """
    joints = joint_columns(robot)
    scales = np.array([_UNIT_SCALE[c.rsplit("_", 1)[1]] for c in joints])
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*joints, *measurement.columns])
    observed = np.asarray(observed, dtype=float).reshape(len(actuated), len(measurement.columns))
    read = np.asarray(actuated, dtype=float).reshape(len(actuated), -1)[:, : len(joints)]
    for q, values in zip(read, observed):
        writer.writerow([*(repr(float(v)) for v in q / scales), *measurement.format_observed(values)])
    return out.getvalue()
