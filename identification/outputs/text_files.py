"""Every text file the commands read or write: UTF-8 text, CSV rows, JSON, atomic writes.

Reading checks what a hostile or damaged file could do before it is parsed (size of rows and
numbers, nesting, repeated keys) and names the file, row, line and key of what is wrong;
writing goes through a temporary file in the target's folder and ``os.replace``, so a reader
sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import io
import json
import math
import os
import stat
import tempfile
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from identification.errors import IdentificationError, InputFileError

__all__ = [
    "MAX_FILE_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_JSON_DIGITS",
    "MAX_ROWS",
    "CsvRow",
    "check_input_file",
    "csv_header",
    "csv_rows",
    "describe_json",
    "read_json",
    "read_parameters_json",
    "read_text",
    "render_json",
    "write_bytes_atomic",
    "write_json",
    "write_text_atomic",
]

#: Largest file read, in bytes (256 MiB; a CSV of :data:`MAX_ROWS` rows takes about 150 MiB).
MAX_FILE_BYTES = 256 * 2**20
#: Most data rows accepted in a CSV file.
MAX_ROWS = 2_000_000
#: Deepest nesting of arrays and objects accepted in a JSON file (a result file needs 4).
MAX_JSON_DEPTH = 32
#: Most digits of an integer accepted in a JSON file.
MAX_JSON_DIGITS = 30

# Read once: temporary files are created 0600, the replaced file should get the usual mode.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def read_text(path: str | PathLike[str]) -> str:
    """The UTF-8 text of a regular file of at most :data:`MAX_FILE_BYTES` (a leading byte-order mark dropped).

    A FIFO, a device or a folder is refused before a byte is read (a FIFO is opened without
    waiting for a writer), and so is a larger file: reading never blocks nor fills the memory.

    Raises:
        InputFileError: The file is missing, unreadable, not a regular file, too large or not
            UTF-8; the message names the file, never its content.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except OSError as err:
        raise InputFileError(path, f"cannot read: {err.strerror}") from err
    try:
        _check_regular(path, os.fstat(fd))
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as file:
        try:
            data = file.read(MAX_FILE_BYTES + 1)
        except OSError as err:
            raise InputFileError(path, f"cannot read: {err.strerror}") from err
    if len(data) > MAX_FILE_BYTES:       # grown since it was opened
        raise InputFileError(path, f"larger than {MAX_FILE_BYTES / 2**20:g} MiB, the most an input may hold")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputFileError(path, f"not UTF-8 text (byte {err.start})") from err


def check_input_file(path: str | PathLike[str]) -> None:
    """Check, without reading it, that a file :func:`read_text` would accept is there: for the
    files another reader reads (a URDF, a sidecar, a TOML project).

    Raises:
        InputFileError: Missing, not a regular file, or larger than :data:`MAX_FILE_BYTES`.
    """
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except OSError as err:
        raise InputFileError(path, f"cannot read: {err.strerror}") from err
    _check_regular(path, info)


def _check_regular(path: str | PathLike[str], info: os.stat_result) -> None:
    if stat.S_ISDIR(info.st_mode):
        raise InputFileError(path, "is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode)
                else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "a special file")
        raise InputFileError(path, f"is {kind}, not a regular file; inputs are read from regular files only")
    if info.st_size > MAX_FILE_BYTES:
        raise InputFileError(path, f"is {info.st_size} bytes, larger than {MAX_FILE_BYTES / 2**20:g} MiB, the most "
                             "an input may hold")


def write_text_atomic(path: str | PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in its folder and ``os.replace``.

    A symbolic link is followed: its target is replaced and the link stays.

    Raises:
        IdentificationError: The file cannot be written, or ``path`` is a folder, a device, a FIFO
            or a socket; the target is left as it was.
    """
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in its folder and ``os.replace``.

    A symbolic link is followed: its target is replaced and the link stays.

    Raises:
        IdentificationError: The file cannot be written, or ``path`` is a folder, a device, a FIFO
            or a socket; the target is left as it was.
    """
    named = Path(path)
    # replacing the link itself would cut it from the file the user keeps elsewhere
    path = Path(os.path.realpath(named)) if named.is_symlink() else named
    try:
        info = os.stat(path)
    except FileNotFoundError:
        info = None
    except OSError as err:
        raise IdentificationError(f"cannot write {named}: {err.strerror}") from err
    if info is not None and not stat.S_ISREG(info.st_mode):
        kind = ("a folder" if stat.S_ISDIR(info.st_mode) else "a FIFO" if stat.S_ISFIFO(info.st_mode)
                else "a socket" if stat.S_ISSOCK(info.st_mode) else "a device"
                if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "a special file")
        raise IdentificationError(f"cannot write {named}: it is {kind}; outputs are written to regular files only")
    mode = info.st_mode & 0o777 if info is not None else 0o666 & ~_UMASK
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise IdentificationError(f"cannot write {named}: {err.strerror}") from err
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
            raise IdentificationError(f"cannot write {named}: {err.strerror}") from err
        raise


@dataclass(frozen=True)
class CsvRow:
    """One data row of a CSV file, with what a message about it needs.

    Attributes:
        path: The file.
        row: The data row's number, 1 for the first after the header.
        line: The line of the file it ends on.
        fields: Column -> the field's text, for the columns of the header.
    """

    path: str
    row: int
    line: int
    fields: dict[str, str]

    def error(self, reason: str, key: str | None = None) -> InputFileError:
        """An input error naming this row's file, row, line and the column ``key``."""
        return InputFileError(self.path, reason, row=self.row, key=key, line=self.line)

    def number(self, column: str) -> float:
        """The finite number of a column; raises :class:`InputFileError` naming it otherwise."""
        text = self.fields[column].strip()
        if len(text) > 64:
            raise self.error(f"{column} {text[:20]}... is not a number", column)
        try:
            value = float(text)
        except ValueError:
            raise self.error(f"{column} {text!r} is not a number", column) from None
        if not math.isfinite(value):
            raise self.error(f"{column} {text} is not finite", column)
        return value


def csv_header(path: str | PathLike[str]) -> tuple[str, ...]:
    """The column names of a CSV file's header (its first line with a field), stripped; empty
    for a file without one.

    Raises:
        InputFileError: The file cannot be read (:func:`read_text`).
    """
    for record in csv.reader(io.StringIO(read_text(path))):
        if record and any(field.strip() for field in record):
            return tuple(field.strip() for field in record)
    return ()


def csv_rows(
    path: str | PathLike[str], columns: Sequence[str], *, ignored: Collection[str] = (),
) -> Iterator[CsvRow]:
    """The data rows of a CSV file whose header holds exactly ``columns``, in any order.

    Blank lines and rows of empty fields are skipped. Columns of ``ignored`` may be in the header
    too (their fields are in the rows, unchecked); a column of ``columns`` that is missing is named
    with the ignored one that looks like it, if any (``arm_1_joint_dg`` for ``arm_1_joint_deg``).

    Raises:
        InputFileError: Unreadable file, a header with a column repeated, unknown or missing,
            a row of another length than the header, malformed CSV, no data rows, or more than
            :data:`MAX_ROWS` rows; the message names the file, row, line and column.
    """
    name = str(path)
    expected = ",".join(columns)
    reader = csv.reader(io.StringIO(read_text(path)), strict=True)
    header: list[str] | None = None
    row = 0
    try:
        for record in reader:
            if not record or all(not field.strip() for field in record):
                continue
            if header is None:
                header = [field.strip() for field in record]
                _check_header(name, header, columns, reader.line_num, ignored)
                continue
            row += 1
            if row > MAX_ROWS:
                raise InputFileError(name, f"more than {MAX_ROWS} rows", row=row, line=reader.line_num)
            if len(record) != len(header):
                raise InputFileError(
                    name, f"{len(record)} fields, the header has {len(header)} ({expected})",
                    row=row, line=reader.line_num,
                )
            yield CsvRow(name, row, reader.line_num, dict(zip(header, record)))
    except csv.Error as err:
        raise InputFileError(name, f"malformed CSV: {err}", line=reader.line_num) from err
    if header is None:
        raise InputFileError(name, f"empty file; expected the header {expected}")
    if row == 0:
        raise InputFileError(name, "no data rows after the header")


def _check_header(name: str, header: list[str], columns: Sequence[str], line: int, ignored: Collection[str] = ()) -> None:
    valid = ", ".join(columns)
    if not set(header) & set(columns):
        # not this kind of file at all (a secret given by mistake): its first line is not echoed
        raise InputFileError(name, f"the first line is not a header of these columns: {valid}", line=line)
    seen: set[str] = set()
    for column in header:
        if column in seen:
            raise InputFileError(name, f"column {column!r} appears twice", key=column, line=line)
        seen.add(column)
        if column not in columns and column not in ignored:
            raise InputFileError(name, f"unknown column {column!r}; valid: {valid}", key=column, line=line)
    for column in columns:
        if column not in seen:
            alike = difflib.get_close_matches(column, [c for c in header if c in ignored], n=1, cutoff=0.75)
            hint = f" (the file has {alike[0]!r}, ignored: is it that one misspelt?)" if alike else ""
            raise InputFileError(name, f"missing column {column!r}{hint}; the header needs {valid}", key=column,
                                 line=line)


class _DuplicateKeyError(Exception):  # a key seen twice, raised from the parser's hook
    pass


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(key)
        out[key] = value
    return out


def describe_json(value: Any) -> str:
    """A short description of a JSON value for a message: ``an object``, ``a list`` or the value."""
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


def read_json(path: str | PathLike[str]) -> Any:
    """The data of a JSON file, checked before and while it is parsed.

    Raises:
        InputFileError: Not UTF-8 or not JSON, a key repeated in an object, nesting deeper than
            :data:`MAX_JSON_DEPTH`, or an integer longer than :data:`MAX_JSON_DIGITS` digits.
    """
    text = read_text(path)
    _check_json_depth(path, text)
    try:
        return json.loads(text, object_pairs_hook=_unique_pairs, parse_constant=float,
                          parse_int=lambda digits: _json_integer(path, digits))
    except json.JSONDecodeError as err:
        raise InputFileError(path, f"not valid JSON: {err.msg} (column {err.colno})",
                             line=err.lineno) from None
    except _DuplicateKeyError as err:
        raise InputFileError(path, f"key {err.args[0]!r} appears twice", key=err.args[0]) from None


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
    data = read_json(path)
    prefix = ""
    if isinstance(data, dict) and "parameters" in data:
        data, prefix = data["parameters"], "parameters."
    if not isinstance(data, dict):
        where = f"{prefix[:-1]} " if prefix else ""
        raise InputFileError(
            path, f"{where}must be a JSON object of parameter values, got {describe_json(data)}",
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
                path, f"{name} must be a number, got {describe_json(value)}", key=name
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
