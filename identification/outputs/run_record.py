"""The reproducible record a ``result.json`` carries: what was solved, from what, with what.

A :class:`RunRecord` holds the project file and every input file with its SHA-256, the package
versions (delta-pin, pin, numpy, scipy, python) and the command line. :func:`check_record`
hashes the recorded files again and says, file by file, whether they are still the ones the
result was computed from, and which package versions changed since: what ``delta-calib
resolve`` needs before it solves again from the recorded files alone.
"""

from __future__ import annotations

import hashlib
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from os import PathLike
from pathlib import Path
from typing import Any

from identification.errors import InputFileError

__all__ = [
    "PACKAGES",
    "FileCheck",
    "FileRecord",
    "RecordCheck",
    "RunRecord",
    "check_record",
    "package_versions",
    "record_run",
    "sha256_file",
]

#: The distributions whose versions are recorded, beside ``python``.
PACKAGES = ("delta-pin", "pin", "numpy", "scipy")
_CHUNK = 1 << 20
_HEX = frozenset("0123456789abcdef")


def sha256_file(path: str | PathLike[str]) -> str:
    """The SHA-256 of a file's bytes, lower-case hex.

    Raises:
        InputFileError: The file is missing or unreadable.
    """
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as file:
            while chunk := file.read(_CHUNK):
                digest.update(chunk)
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a folder, not a file") from None
    except OSError as err:
        raise InputFileError(path, f"cannot read: {err.strerror}") from err
    return digest.hexdigest()


def package_versions() -> dict[str, str]:
    """The installed versions of :data:`PACKAGES` and python (``not installed`` if absent)."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


@dataclass(frozen=True)
class FileRecord:
    """One file as it was when the result was computed.

    Attributes:
        path: Absolute path.
        sha256: SHA-256 of its bytes, lower-case hex.
        size_bytes: Its size.
    """

    path: str
    sha256: str
    size_bytes: int

    @classmethod
    def of(cls, path: str | PathLike[str]) -> FileRecord:
        """Hash a file now.

        Raises:
            InputFileError: The file is missing or unreadable.
        """
        digest = sha256_file(path)
        return cls(str(Path(path).resolve()), digest, Path(path).stat().st_size)

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "sha256": self.sha256, "size_bytes": self.size_bytes}


@dataclass(frozen=True)
class RunRecord:
    """What a result was computed from (module docstring).

    Attributes:
        project: The project file (``calibration.toml``, or a client's set-up file), or None.
        inputs: The data files read, in the order given, each once.
        versions: Package versions by name, and ``python``.
        command: The command line, ``argv`` as given.
    """

    project: FileRecord | None
    inputs: tuple[FileRecord, ...]
    versions: Mapping[str, str]
    command: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """The ``record`` object of ``result.json``."""
        return {
            "project": None if self.project is None else self.project.to_json(),
            "inputs": [item.to_json() for item in self.inputs],
            "versions": dict(self.versions),
            "command": list(self.command),
        }

    @classmethod
    def from_json(cls, data: Any, source: str | PathLike[str] = "result.json") -> RunRecord:
        """Read the ``record`` object of a result.

        Raises:
            InputFileError: A missing or malformed field, named with its place in ``record``.
        """
        if not isinstance(data, Mapping):
            raise InputFileError(source, "record must be an object", key="record")
        for name in ("project", "inputs", "versions", "command"):
            if name not in data:
                raise InputFileError(source, f"record.{name} is missing", key=f"record.{name}")
        project = None if data["project"] is None else _file_record(data["project"], source, "record.project")
        if not isinstance(data["inputs"], list):
            raise InputFileError(source, "record.inputs must be a list", key="record.inputs")
        inputs = tuple(_file_record(item, source, f"record.inputs[{i}]") for i, item in enumerate(data["inputs"]))
        versions = data["versions"]
        if not isinstance(versions, Mapping) or not all(isinstance(v, str) for v in versions.values()):
            raise InputFileError(source, "record.versions must map names to version strings", key="record.versions")
        command = data["command"]
        if not isinstance(command, list) or not all(isinstance(a, str) for a in command):
            raise InputFileError(source, "record.command must be a list of strings", key="record.command")
        return cls(project, inputs, dict(versions), tuple(command))


def _file_record(data: Any, source: str | PathLike[str], where: str) -> FileRecord:
    if not isinstance(data, Mapping):
        raise InputFileError(source, f"{where} must be an object with path, sha256, size_bytes", key=where)
    path, digest, size = data.get("path"), data.get("sha256"), data.get("size_bytes")
    if not isinstance(path, str) or not path:
        raise InputFileError(source, f"{where}.path must be a file path", key=f"{where}.path")
    if not isinstance(digest, str) or len(digest) != 64 or not set(digest) <= _HEX:
        raise InputFileError(source, f"{where}.sha256 must be 64 lower-case hex digits", key=f"{where}.sha256")
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        raise InputFileError(source, f"{where}.size_bytes must be a whole number >= 0", key=f"{where}.size_bytes")
    return FileRecord(path, digest, size)


def record_run(
    project: str | PathLike[str] | None,
    inputs: Iterable[str | PathLike[str]],
    argv: Sequence[str] | None = None,
) -> RunRecord:
    """Hash the project and input files now and note the versions and the command line.

    Args:
        project: The project file, or None.
        inputs: The data files read (a file named twice is recorded once).
        argv: The command line; ``sys.argv`` when None.

    Raises:
        InputFileError: A file is missing or unreadable.
    """
    seen: dict[str, FileRecord] = {}
    for path in inputs:
        item = FileRecord.of(path)
        seen.setdefault(item.path, item)
    return RunRecord(
        None if project is None else FileRecord.of(project),
        tuple(seen.values()),
        package_versions(),
        tuple(sys.argv if argv is None else argv),
    )


@dataclass(frozen=True)
class FileCheck:
    """A recorded file hashed again.

    Attributes:
        role: ``project`` or ``input``.
        path: Its recorded absolute path.
        recorded_sha256: The hash in the record.
        current_sha256: The hash now, or None when the file cannot be read.
        status: ``same``, ``changed`` or ``missing``.
        reason: Why it is missing (the reader's message), else empty.
    """

    role: str
    path: str
    recorded_sha256: str
    current_sha256: str | None
    status: str
    reason: str = ""


@dataclass(frozen=True)
class RecordCheck:
    """Whether a record's files and versions are still those of the result.

    Attributes:
        files: One check per recorded file, project first.
        version_changes: ``(name, recorded, now)`` for every version that differs.
    """

    files: tuple[FileCheck, ...]
    version_changes: tuple[tuple[str, str, str], ...]

    @property
    def files_unchanged(self) -> bool:
        """True when every recorded file is there with its recorded bytes."""
        return all(item.status == "same" for item in self.files)

    def summary(self) -> list[str]:
        """One line per file that changed or went missing, and per version change."""
        lines = [
            f"{item.role} {item.path}: {item.status}" + (f" ({item.reason})" if item.reason else "")
            for item in self.files if item.status != "same"
        ]
        lines += [f"{name}: {old} then, {new} now" for name, old, new in self.version_changes]
        return lines


def check_record(record: RunRecord | Mapping[str, Any], source: str | PathLike[str] = "result.json") -> RecordCheck:
    """Hash the recorded files again and compare them and the package versions with the record.

    Args:
        record: A :class:`RunRecord`, or the ``record`` object read from a result.
        source: The result file, named in errors about a malformed record.

    Raises:
        InputFileError: A malformed record (a changed or missing file is reported, not raised).
    """
    if not isinstance(record, RunRecord):
        record = RunRecord.from_json(record, source)
    entries = ([("project", record.project)] if record.project is not None else [])
    entries += [("input", item) for item in record.inputs]
    files = []
    for role, item in entries:
        try:
            now = sha256_file(item.path)
        except InputFileError as err:
            files.append(FileCheck(role, item.path, item.sha256, None, "missing", err.reason))
            continue
        files.append(FileCheck(role, item.path, item.sha256, now, "same" if now == item.sha256 else "changed"))
    current = package_versions()
    changes = tuple(
        (name, old, current.get(name, "not installed"))
        for name, old in record.versions.items() if current.get(name, "not installed") != old
    )
    return RecordCheck(tuple(files), changes)
