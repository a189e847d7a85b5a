"""TOML files read and checked: the project file, a client's set-up file, each key named by its path.

One reader for every TOML file the commands take. Its messages name the file and the dotted key
at fault first (``calibration.toml: robot.model: must be a non-empty string, got 3``) and list
the valid keys of a table in the order the caller gives them.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Collection
from decimal import Decimal
from os import PathLike
from typing import Any

import numpy as np

from identification.errors import InputFileError, SetupError
from identification.outputs.text_files import read_text

__all__ = ["TomlReader", "describe_toml"]


def describe_toml(value: Any) -> str:
    """A TOML value for a message: the number or string itself, or what kind of value it is."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, Decimal)):
        return str(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


class TomlReader:
    """Reads one TOML file and checks its values.

    Args:
        path: The file.
        exact: Numbers as :class:`~decimal.Decimal` (a set-up that must round-trip exactly);
            else floats.
        largest: Largest magnitude a number may have.
        smallest: Smallest non-zero magnitude a number may have (a smaller one would read as 0
            once converted), or 0.
    """

    def __init__(self, path: str | PathLike[str], *, exact: bool = False, largest: float = 1e9,
                 smallest: float = 0.0) -> None:
        self.path = path
        self.exact = exact
        self.largest = largest
        self.smallest = smallest

    def load(self) -> dict[str, Any]:
        """The parsed document.

        Raises:
            SetupError: A missing or unreadable file, or text that is not valid TOML.
        """
        try:
            text = read_text(self.path)
        except InputFileError as err:
            raise SetupError(self.path, err.reason) from err
        try:
            return tomllib.loads(text, parse_float=Decimal if self.exact else float)
        except tomllib.TOMLDecodeError as err:
            raise SetupError(self.path, f"not valid TOML: {err}") from None

    def error(self, reason: str, key: str | None = None) -> SetupError:
        """An error of the file at ``key`` (``key: reason``), or of the whole file."""
        return SetupError(self.path, f"{key}: {reason}" if key else reason, key=key)

    def table(self, value: Any, key: str, allowed: Collection[str], required: Collection[str] = ()) -> dict:
        """A table whose keys are among ``allowed`` and include every ``required`` one.

        ``allowed`` lists the valid keys in the order messages give them (a set: sorted).
        """
        if not isinstance(value, dict):
            raise self.error(f"must be a table, got {describe_toml(value)}", key)
        valid = sorted(allowed) if isinstance(allowed, (set, frozenset)) else list(allowed)
        for name in value:
            if name not in valid:
                raise self.error(f"unknown key {name!r}; valid: {', '.join(valid)}", f"{key}.{name}" if key else name)
        for name in required:
            if name not in value:
                raise self.error("missing key", f"{key}.{name}" if key else name)
        return value

    def number(self, value: Any, key: str, positive: bool = False) -> Any:
        """A finite number within the reader's magnitudes (a float, or a Decimal when exact)."""
        if isinstance(value, bool) or not isinstance(value, (int, float, Decimal)):
            raise self.error(f"must be a number, got {describe_toml(value)}", key)
        number = Decimal(value) if self.exact else float(value)
        if not (number.is_finite() if self.exact else math.isfinite(number)):
            raise self.error(f"{value} is not finite; numbers must be finite", key)
        # checked after conversion too: 1e-999 would read as 0, 1e999 as infinity
        if abs(number) > self.largest:
            raise self.error(f"{value} is too large (at most {self.largest:g} in size)", key)
        if number != 0 and abs(number) < self.smallest:
            raise self.error(f"{value} is too small to represent (it would read as 0)", key)
        if positive and number <= 0:
            raise self.error(f"must be positive, got {value}", key)
        return number

    def numbers(self, value: Any, key: str, length: int | None = None) -> list[Any]:
        """A non-empty list of numbers, of ``length`` when given."""
        count = f"{length} numbers" if length is not None else "numbers"
        if not isinstance(value, list):
            raise self.error(f"must be a list of {count}, got {describe_toml(value)}", key)
        if length is not None and len(value) != length:
            raise self.error(f"must be a list of {count}, got {len(value)}", key)
        if not value:
            raise self.error("must not be empty", key)
        return [self.number(v, f"{key}[{i}]") for i, v in enumerate(value)]

    def vector(self, value: Any, key: str, length: int) -> np.ndarray:
        """A list of ``length`` numbers as a float array."""
        return np.array([float(v) for v in self.numbers(value, key, length)])

    def direction(self, value: Any, key: str) -> np.ndarray:
        """Three numbers not all zero, normalised."""
        vector = self.vector(value, key, 3)
        norm = float(np.linalg.norm(vector))
        if norm < 1e-9:
            raise self.error(f"{list(value)} is not a direction", key)
        return vector / norm

    def integer(self, value: Any, key: str, minimum: int, maximum: int | None = None) -> int:
        """An integer in ``[minimum, maximum]``."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(f"must be an integer, got {describe_toml(value)}", key)
        if value < minimum:
            raise self.error(f"{value} must be at least {minimum}", key)
        if maximum is not None and value > maximum:
            raise self.error(f"{value} is too large (at most {maximum})", key)
        return value

    def string(self, value: Any, key: str) -> str:
        """A non-empty string."""
        if not isinstance(value, str) or not value.strip():
            raise self.error(f"must be a non-empty string, got {describe_toml(value)}", key)
        return value
