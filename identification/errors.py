"""The errors of :mod:`identification`: one base class, subclasses that carry the offending data."""

from __future__ import annotations

from os import PathLike

__all__ = [
    "IdentificationError",
    "InputFileError",
    "InvalidValueError",
    "SetupError",
    "SolverError",
    "UnobservableError",
]


class IdentificationError(Exception):
    """Base class of every error raised by :mod:`identification`."""


class InputFileError(IdentificationError):
    """A campaign file that cannot be used: missing, malformed, or holding a bad value.

    The message is one line that starts with the file and, when known, the data row:
    ``plane.csv row 12 (line 13): distance_mm 55.2 is outside the sensor range [30, 50] mm``.

    Attributes:
        path: The file, as given by the caller.
        row: 1-based data row (the header is not counted), or None.
        line: 1-based line of the file, or None.
        key: The column or key at fault (``distance_mm``, ``plane.height_mm``), or None.
        reason: The message without the file and row prefix.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        reason: str,
        *,
        row: int | None = None,
        key: str | None = None,
        line: int | None = None,
    ) -> None:
        self.path = str(path)
        self.row = row
        self.line = line
        self.key = key
        self.reason = " ".join(reason.splitlines())
        where = self.path
        if row is not None:
            where += f" row {row}" + (f" (line {line})" if line is not None else "")
        elif line is not None:
            where += f" line {line}"
        super().__init__(f"{where}: {self.reason}")


class SetupError(InputFileError):
    """A ``setup.toml`` that is malformed, has unknown or missing keys, or bad values."""


class InvalidValueError(IdentificationError, ValueError):
    """A value given in code that is out of its valid domain (a negative noise, a zero speed).

    Attributes:
        name: The argument or field at fault (``amplitude``, ``speed``).
        value: The value received.
        valid: What would be valid, in words.
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name = name
        self.value = value
        self.valid = valid
        super().__init__(f"{name} = {value!r}: {valid}")


class SolverError(IdentificationError):
    """A numerical failure of the identification: no convergence, rank deficiency."""


class UnobservableError(SolverError):
    """The data cannot separate some parameters.

    Attributes:
        report: The :class:`~identification.fit.observability.ObservabilityReport`: every
            unobservable combination and the keys to drop.
    """

    def __init__(self, message: str, report) -> None:
        super().__init__(message)
        self.report = report
