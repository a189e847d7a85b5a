"""A campaign's data files: ``plane.csv``, ``edges.csv``, ``truth.json`` and ``result.json``.

Files hold mm and deg, with the unit in each column name (docs/file_formats.md); the readings returned are SI
(m, rad). Parameter values keep their keys' units (``d_x_mm`` in mm), as
:func:`delta_pin.to_si` expects. Every writer renders the whole file in memory, then replaces the
target through a temporary file in the same folder, so a failure never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from .errors import IdentificationError, InputFileError
from .measurement_files import read_text

__all__ = [
    "EDGE_COLUMNS",
    "JOINT_COLUMNS",
    "PLANE_COLUMNS",
    "EdgeReadings",
    "PlaneReadings",
    "read_edges_csv",
    "read_parameters_json",
    "read_plane_csv",
    "read_text",
    "render_edges_csv",
    "render_json",
    "render_plane_csv",
    "write_edges_csv",
    "write_json",
    "write_plane_csv",
    "write_bytes_atomic",
    "write_text_atomic",
]

JOINT_COLUMNS = ("theta1_deg", "theta2_deg", "theta3_deg", "theta4_deg")
PLANE_COLUMNS = ("knot", *JOINT_COLUMNS, "distance_mm")
EDGE_COLUMNS = ("cylinder", *JOINT_COLUMNS)

_INTEGER = re.compile(r"[+-]?[0-9]+")
#: Largest knot or cylinder index accepted in a CSV file (far beyond any campaign).
MAX_INDEX = 10**9
#: Largest recorded joint angle accepted, either way, in [deg] (ten turns).
MAX_JOINT_DEG = 3600.0
#: Deepest nesting of arrays and objects accepted in a JSON file (a result file needs 4).
MAX_JSON_DEPTH = 32
#: Most digits of an integer accepted in a JSON file.
MAX_JSON_DIGITS = 30

# Read once: temporary files are created 0600, the replaced file should get the usual mode.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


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


def write_text_atomic(path: str | PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in its folder and ``os.replace``.

    Raises:
        IdentificationError: The file cannot be written; the target is left as it was.
    """
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in its folder and ``os.replace``.

    Raises:
        IdentificationError: The file cannot be written; the target is left as it was.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode & 0o777
    except OSError:
        mode = 0o666 & ~_UMASK
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise IdentificationError(f"cannot write {path}: {err.strerror}") from err
    try:
        with os.fdopen(fd, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError):
            raise IdentificationError(f"cannot write {path}: {err.strerror}") from err
        raise


# ---- CSV ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Row:
    path: str
    row: int
    line: int
    fields: dict[str, str]

    def error(self, reason: str, key: str | None = None) -> InputFileError:
        return InputFileError(self.path, reason, row=self.row, key=key, line=self.line)

    def number(self, column: str) -> float:
        text = self.fields[column].strip()
        try:
            value = float(text)
        except ValueError:
            raise self.error(f"{column} {text!r} is not a number", column) from None
        if not math.isfinite(value):
            raise self.error(f"{column} {text} is not finite", column)
        return value

    def index(self, column: str) -> int:
        text = self.fields[column].strip()
        if not _INTEGER.fullmatch(text):
            raise self.error(f"{column} {text!r} is not an integer", column)
        if len(text.lstrip("+-").lstrip("0")) > len(str(MAX_INDEX)):
            raise self.error(f"{column} {text} is too large (at most {MAX_INDEX})", column)
        value = int(text)
        if value < 0:
            raise self.error(f"{column} {text} is negative", column)
        if value > MAX_INDEX:
            raise self.error(f"{column} {text} is too large (at most {MAX_INDEX})", column)
        return value

    def joints_deg(self) -> list[float]:
        values = [self.number(column) for column in JOINT_COLUMNS]
        for column, value in zip(JOINT_COLUMNS, values):
            if abs(value) > MAX_JOINT_DEG:
                raise self.error(
                    f"{column} {self.fields[column].strip()} is out of range (at most "
                    f"{MAX_JOINT_DEG:g} deg either way)", column
                )
        return values


def _csv_rows(path: str | PathLike[str], columns: Sequence[str]) -> Iterator[_Row]:
    """The data rows of a CSV file whose header holds exactly ``columns``, in any order."""
    name = str(path)
    expected = ",".join(columns)
    reader = csv.reader(io.StringIO(read_text(path)), strict=True)
    header: list[str] | None = None
    row = 0
    try:
        for record in reader:
            if not record:
                continue
            if header is None:
                header = [field.strip() for field in record]
                _check_header(name, header, columns, reader.line_num)
                continue
            row += 1
            if len(record) != len(header):
                raise InputFileError(
                    name, f"{len(record)} fields, the header has {len(header)} ({expected})",
                    row=row, line=reader.line_num,
                )
            yield _Row(name, row, reader.line_num, dict(zip(header, record)))
    except csv.Error as err:
        raise InputFileError(name, f"malformed CSV: {err}", line=reader.line_num) from err
    if header is None:
        raise InputFileError(name, f"empty file; expected the header {expected}")
    if row == 0:
        raise InputFileError(name, "no data rows after the header")


def _check_header(name: str, header: list[str], columns: Sequence[str], line: int) -> None:
    valid = ", ".join(columns)
    seen: set[str] = set()
    for column in header:
        if column in seen:
            raise InputFileError(name, f"column {column!r} appears twice", key=column, line=line)
        seen.add(column)
        if column not in columns:
            raise InputFileError(
                name, f"unknown column {column!r}; valid: {valid}", key=column, line=line
            )
    for column in columns:
        if column not in seen:
            raise InputFileError(
                name, f"missing column {column!r}; the header needs {valid}", key=column, line=line
            )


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
    for row in _csv_rows(path, PLANE_COLUMNS):
        knot = row.index("knot")
        joints = row.joints_deg()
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
    for row in _csv_rows(path, EDGE_COLUMNS):
        cylinder = row.index("cylinder")
        if n_cylinders is not None and cylinder >= n_cylinders:
            has = f"{n_cylinders}: 0..{n_cylinders - 1}" if n_cylinders > 0 else "none"
            raise row.error(
                f"unknown cylinder index {cylinder} (the setup has {has})", "cylinder"
            )
        cylinders.append(cylinder)
        joints_deg.append(row.joints_deg())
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


# ---- JSON -----------------------------------------------------------------------------------


class _DuplicateKeyError(Exception):
    pass


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(key)
        out[key] = value
    return out


def _describe_json(value: Any) -> str:
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return json.dumps(value)


def _check_json_depth(path: str | PathLike[str], text: str) -> None:
    """Refuse JSON nested deeper than :data:`MAX_JSON_DEPTH` before the parser recurses."""
    depth = 0
    in_string = escaped = False
    line = 1
    for char in text:
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                raise InputFileError(
                    path, f"nested deeper than {MAX_JSON_DEPTH} arrays or objects", line=line
                )
        elif char in "]}":
            depth -= 1
        if char == "\n":
            line += 1


def _json_integer(path: str | PathLike[str], digits: str) -> int:
    if len(digits.lstrip("-")) > MAX_JSON_DIGITS:
        raise InputFileError(
            path, f"an integer of {len(digits.lstrip('-'))} digits (at most {MAX_JSON_DIGITS})"
        )
    return int(digits)


def read_parameters_json(path: str | PathLike[str], valid_keys: Sequence[str]) -> dict[str, float]:
    """Read parameter values from ``truth.json`` or from the ``parameters`` of a ``result.json``.

    Args:
        path: The file: an object of ``key: value``, or one with a ``parameters`` such object.
        valid_keys: The keys accepted (``delta_pin.BASE_KEYS + delta_pin.OFFSET_KEYS``, ...).

    Returns:
        The values found, in the units their keys name (mm, deg), not converted. Keys absent
        from the file are absent here; a missing key reads as 0 (docs/file_formats.md).

    Raises:
        InputFileError: Not JSON, an unknown or repeated key, or a value that is not a finite
            number.
    """
    text = read_text(path)
    _check_json_depth(path, text)
    try:
        data = json.loads(text, object_pairs_hook=_unique_pairs, parse_constant=float,
                          parse_int=lambda digits: _json_integer(path, digits))
    except json.JSONDecodeError as err:
        raise InputFileError(path, f"not valid JSON: {err.msg} (column {err.colno})",
                             line=err.lineno) from None
    except _DuplicateKeyError as err:
        raise InputFileError(path, f"key {err.args[0]!r} appears twice", key=err.args[0]) from None
    prefix = ""
    if isinstance(data, dict) and "parameters" in data:
        data, prefix = data["parameters"], "parameters."
    if not isinstance(data, dict):
        where = f"{prefix[:-1]} " if prefix else ""
        raise InputFileError(
            path, f"{where}must be a JSON object of parameter values, got {_describe_json(data)}",
            key=prefix[:-1] or None,
        )
    valid = tuple(valid_keys)
    values: dict[str, float] = {}
    for key, value in data.items():
        name = prefix + key
        if key not in valid:
            raise InputFileError(
                path, f"unknown key {name!r}; valid: {', '.join(valid)}", key=name
            )
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputFileError(
                path, f"{name} must be a number, got {_describe_json(value)}", key=name
            )
        value = float(value)
        if not math.isfinite(value):
            raise InputFileError(path, f"{name} is {value}; numbers must be finite", key=name)
        values[key] = value
    return values


def _jsonable(obj: Any, where: str, path: str) -> Any:
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    elif isinstance(obj, np.generic):
        obj = obj.item()
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise IdentificationError(
                f"cannot write {path}: {where or 'the value'} is {obj}; JSON has no NaN or infinity"
            )
        return obj
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise IdentificationError(
                    f"cannot write {path}: key {key!r} in {where or 'the object'} is not a string"
                )
            out[key] = _jsonable(value, f"{where}.{key}" if where else key, path)
        return out
    if isinstance(obj, (list, tuple)):
        return [_jsonable(value, f"{where}[{i}]", path) for i, value in enumerate(obj)]
    raise IdentificationError(
        f"cannot write {path}: {where or 'the value'} is a {type(obj).__name__}, not JSON data"
    )


def render_json(obj: Any, path: str | PathLike[str] = "the JSON file") -> str:
    """JSON text (numpy arrays and scalars accepted) with indent 2.

    Raises:
        IdentificationError: NaN or infinity (JSON has neither) or a value JSON cannot hold;
            the message names ``path`` and the offending value (``parameters.d_x_mm``).
    """
    data = _jsonable(obj, "", str(path))
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def write_json(obj: Any, path: str | PathLike[str]) -> None:
    """Write JSON data (numpy arrays and scalars accepted) with indent 2, atomically.

    Raises:
        IdentificationError: NaN or infinity (JSON has neither), a value JSON cannot hold, or
            the file cannot be written; the path names the offending value
            (``parameters.d_x_mm``).
    """
    write_text_atomic(path, render_json(obj, path))
