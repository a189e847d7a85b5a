"""The errors of :mod:`delta_pin`: one base class, subclasses that carry the offending data."""

from __future__ import annotations

from collections.abc import Iterable


class DeltaPinError(Exception):
    """Base class of every error raised by :mod:`delta_pin`."""


class UnknownNameError(DeltaPinError, KeyError):
    """A joint, frame or parameter name that the model does not have.

    Attributes:
        kind: What was looked up ("frame", "joint", "parameter").
        name: The name asked for.
        valid: The names that would have been accepted.
    """

    def __init__(self, kind: str, name: str, valid: Iterable[str], where: str = "") -> None:
        self.kind = kind
        self.name = name
        self.valid = tuple(valid)
        place = f" in {where}" if where else ""
        super().__init__(
            f"unknown {kind} {name!r}{place}; valid: {', '.join(self.valid)}"
        )

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class ModelFileError(DeltaPinError):
    """A robot description that cannot be read (malformed URDF, bad loop closure)."""


class InvalidInputError(DeltaPinError, ValueError):
    """A numerical input that is not finite or has the wrong shape."""


class UnreachablePoseError(DeltaPinError):
    """The closed chain cannot be assembled at the requested joint readings or target."""


class ConvergenceError(DeltaPinError):
    """An iterative solve that did not converge; carries the last residual norm in [m]."""

    def __init__(self, message: str, residual_norm: float) -> None:
        self.residual_norm = residual_norm
        super().__init__(message)


class RowError(DeltaPinError):
    """A row of readings the chain cannot be solved at.

    Attributes:
        row: 0-based index of the row.
        cause: The underlying error.
    """

    def __init__(self, row: int, cause: Exception) -> None:
        super().__init__(str(cause))
        self.row = row
        self.cause = cause


class JointRoleError(InvalidInputError):
    """A joint named where it cannot be: in ``actuated`` or ``hold``, unknown, named twice, both
    read and held, a mimic joint, or a joint the loops solve.

    Attributes:
        key: ``"actuated"`` or ``"hold"``: the list or table that names it.
        joint: The joint named.
        reason: What is wrong, in one line (without the key).
    """

    def __init__(self, key: str, joint: str, reason: str) -> None:
        self.key = key
        self.joint = joint
        self.reason = reason
        super().__init__(f"{key}: {reason}")
