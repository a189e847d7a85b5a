"""The errors of :mod:`identification`: one base class, subclasses that carry the offending data."""

from __future__ import annotations

from os import PathLike

__all__ = [
    "EXIT_INPUT",
    "EXIT_NUMERICAL",
    "IdentificationError",
    "InputFileError",
    "InvalidValueError",
    "ModelDomainError",
    "SetupError",
    "SolverError",
    "StrictError",
    "UnobservableError",
    "UsageError",
    "exit_status",
]

#: Exit status of a command stopped by bad input: a file, a key, an option.
EXIT_INPUT = 2
#: Exit status of a command stopped by a numerical failure, or by a warning under ``--strict``.
EXIT_NUMERICAL = 3


class IdentificationError(Exception):
    """Base class of every error raised by :mod:`identification`."""


class InputFileError(IdentificationError):
    """An input file that cannot be used: missing, malformed, or holding a bad value.

    The message is one line that starts with the file and, when known, the data row:
    ``tracker.csv row 12 (line 13): x_mm 'n/a' is not a number``.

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
    """A project or set-up file (TOML) that is malformed, has unknown or missing keys, or bad values."""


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


class ModelDomainError(SolverError):
    """The model cannot be evaluated at these parameter values: a pose out of reach, loops that
    do not close. At a fit's start it stops the fit; at a trial step the solver rejects the step,
    and a fit that stops at the edge of where the model can be evaluated, short of a minimum,
    raises it (:func:`~identification.fit.least_squares.fit`)."""


class StrictError(SolverError):
    """A warning that the data or the estimate look wrong, raised under ``--strict``."""


class UsageError(IdentificationError):
    """Command-line options out of range, or options that contradict each other."""


class UnobservableError(SolverError):
    """The data cannot separate some parameters.

    Attributes:
        report: The :class:`~identification.fit.observability.ObservabilityReport`: every
            unobservable combination and the keys to drop.
    """

    def __init__(self, message: str, report) -> None:
        super().__init__(message)
        self.report = report


def exit_status(err: BaseException) -> int | None:
    """The exit status an error ends a command with, by what it is; None for a programming error.

    Numerical failures (:class:`SolverError` and its kinds, the model's unreachable poses and
    unconverged solves) give :data:`EXIT_NUMERICAL`; bad input (every other error of the
    packages, an unreadable or unwritable file) gives :data:`EXIT_INPUT`.
    """
    from delta_pin.errors import ConvergenceError, DeltaPinError, UnreachablePoseError

    if isinstance(err, (SolverError, UnreachablePoseError, ConvergenceError)):
        return EXIT_NUMERICAL
    if isinstance(err, (IdentificationError, DeltaPinError, OSError)):
        return EXIT_INPUT
    if type(err).__module__.split(".")[0] == "viz":
        return EXIT_INPUT
    return None
