"""Two identification results side by side: per key, the difference in standard-deviation units.

``delta-calib compare A.json B.json`` (docs/comparing_results.md). Each key found in either
result's ``parameters`` gets both values, the difference ``B - A`` in the key's unit, and that
difference over ``sqrt(std_A^2 + std_B^2)``; beyond :data:`THRESHOLD_STD` the two runs disagree
by more than their stated uncertainties allow. A key missing from ``parameters`` reads
as 0 (held at nominal), with no uncertainty of its own.

Only results of one robot compare. A result does not store its robot's name; its keys name it:
beside the six base keys every robot has, each key names a joint or a frame of its robot
(``shoulder_pan_joint_off_deg``, ``carriage_1_off_mm``). Two results that share no key, or
whose robots' own keys are disjoint (a parallel robot against a UR5), are refused.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from typing import Any

from delta_pin.calibration_parameters import BASE_KEYS
from identification.errors import InputFileError
from identification.outputs.text_files import read_json

__all__ = [
    "THRESHOLD_STD",
    "IdentifiedValues",
    "KeyComparison",
    "ResultComparison",
    "check_same_robot",
    "compare_files",
    "compare_results",
    "format_comparison",
    "read_result",
]

#: A difference beyond this many combined standard deviations is flagged.
THRESHOLD_STD = 3.0


@dataclass(frozen=True)
class IdentifiedValues:
    """The ``parameters`` and ``std`` of one result file (key units: mm, deg)."""

    path: str
    parameters: Mapping[str, float]
    std: Mapping[str, float | None]


@dataclass(frozen=True)
class KeyComparison:
    """One key of two results.

    Attributes:
        key: The parameter key (its unit is in its name).
        value_a, value_b: The values, or None when the key is absent (read as 0).
        std_a, std_b: Their standard deviations, or None when not given.
        difference: ``value_b - value_a`` with absent values read as 0 [key unit].
        combined_std: ``sqrt(std_a^2 + std_b^2)`` over the stds given, or None if none is.
        std_units: ``difference / combined_std``, or None when that is undefined.
        flagged: ``|std_units| > threshold``; a non-zero difference with a zero combined std is
            flagged as well.
    """

    key: str
    value_a: float | None
    value_b: float | None
    std_a: float | None
    std_b: float | None
    difference: float
    combined_std: float | None
    std_units: float | None
    flagged: bool


@dataclass(frozen=True)
class ResultComparison:
    """Every key of two results, in the order first seen (A's keys, then B's new ones)."""

    path_a: str
    path_b: str
    rows: tuple[KeyComparison, ...]
    threshold: float = THRESHOLD_STD

    @property
    def flagged(self) -> tuple[KeyComparison, ...]:
        """The keys whose difference exceeds the threshold."""
        return tuple(row for row in self.rows if row.flagged)


def _number(path: str, where: str, value: Any, *, allow_null: bool = False) -> float | None:
    if value is None and allow_null:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputFileError(path, f"{where} must be a number, got {json.dumps(value)[:40]}", key=where)
    value = float(value)
    if not math.isfinite(value):
        raise InputFileError(path, f"{where} is {value}; numbers must be finite", key=where)
    return value


def read_result(path: str | PathLike[str]) -> IdentifiedValues:
    """Read the ``parameters`` and ``std`` objects of a ``result.json``.

    Raises:
        InputFileError: Not JSON, no ``parameters`` object, a repeated key, a value that is not a
            finite number, a negative std, or a std for a key without a value.
    """
    name = str(path)
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("parameters"), dict):
        raise InputFileError(path, "not a result: needs a \"parameters\" object of key: value", key="parameters")
    parameters = {
        key: _number(name, f"parameters.{key}", value) for key, value in data["parameters"].items()
    }
    raw_std = data.get("std", {})
    if not isinstance(raw_std, dict):
        raise InputFileError(path, "std must be an object of key: standard deviation", key="std")
    std: dict[str, float | None] = {}
    for key, value in raw_std.items():
        number = _number(name, f"std.{key}", value, allow_null=True)
        if number is not None and number < 0:
            raise InputFileError(path, f"std.{key} is {number}; a standard deviation is >= 0", key=f"std.{key}")
        if key not in parameters:
            raise InputFileError(path, f"std.{key} has no value in parameters", key=f"std.{key}")
        std[key] = number
    return IdentifiedValues(name, parameters, std)


def _row(key: str, a: IdentifiedValues, b: IdentifiedValues, threshold: float) -> KeyComparison:
    value_a, value_b = a.parameters.get(key), b.parameters.get(key)
    std_a, std_b = a.std.get(key), b.std.get(key)
    difference = (value_b or 0.0) - (value_a or 0.0)
    given = [s for s in (std_a, std_b) if s is not None]
    combined = math.sqrt(sum(s * s for s in given)) if given else None
    if combined is None:
        units, flagged = None, False
    elif combined > 0.0:
        units = difference / combined
        flagged = abs(units) > threshold
    else:
        units, flagged = None, difference != 0.0
    return KeyComparison(key, value_a, value_b, std_a, std_b, difference, combined, units, flagged)


def _few(keys: list[str], most: int = 3) -> str:
    return ", ".join(keys[:most]) + (f" and {len(keys) - most} more" if len(keys) > most else "")


def check_same_robot(a: IdentifiedValues, b: IdentifiedValues) -> None:
    """Refuse two results that cannot be of one robot (module docstring).

    Raises:
        InputFileError: Naming B: no key in common, or robot keys of A and B that are disjoint.
    """
    if not set(a.parameters) & set(b.parameters):
        raise InputFileError(b.path, f"shares no parameter key with {a.path} (A: {_few(list(a.parameters))}; "
                             f"B: {_few(list(b.parameters))}): nothing to compare", key="parameters")
    own_a = [k for k in a.parameters if k not in BASE_KEYS]
    own_b = [k for k in b.parameters if k not in BASE_KEYS]
    if own_a and own_b and not set(own_a) & set(own_b):
        raise InputFileError(
            b.path, f"is a result of another robot than {a.path}: beside the base's keys they share none "
            f"(A: {_few(own_a)}; B: {_few(own_b)}); compare results of one robot", key="parameters",
        )


def compare_results(
    a: IdentifiedValues, b: IdentifiedValues, threshold: float = THRESHOLD_STD
) -> ResultComparison:
    """Compare two results of one robot key by key (module docstring).

    Raises:
        InputFileError: Results of different robots, or with no key in common (:func:`check_same_robot`).
    """
    check_same_robot(a, b)
    keys = list(a.parameters) + [k for k in b.parameters if k not in a.parameters]
    return ResultComparison(a.path, b.path, tuple(_row(k, a, b, threshold) for k in keys), threshold)


def compare_files(
    path_a: str | PathLike[str], path_b: str | PathLike[str], threshold: float = THRESHOLD_STD
) -> ResultComparison:
    """Read two ``result.json`` files and compare them.

    Raises:
        InputFileError: Either file is unreadable or not a result (see :func:`read_result`), or
            the two are results of different robots.
    """
    return compare_results(read_result(path_a), read_result(path_b), threshold)


def _cell(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_comparison(comparison: ResultComparison) -> str:
    """A table: key, A, std A, B, std B, B - A, and the difference in std units (``!`` flags)."""
    width = max([len("parameter"), *(len(row.key) for row in comparison.rows)]) + 2
    lines = [
        f"A: {comparison.path_a}",
        f"B: {comparison.path_b}",
        f"{'parameter':<{width}}{'A':>12}{'std A':>10}{'B':>12}{'std B':>10}{'B - A':>12}{'in std':>9}",
    ]
    for row in comparison.rows:
        units = _cell(row.std_units, "+.2f") if row.std_units is not None else ("inf" if row.flagged else "-")
        lines.append(
            f"{row.key:<{width}}{_cell(row.value_a, '.4f'):>12}{_cell(row.std_a, '.4f'):>10}"
            f"{_cell(row.value_b, '.4f'):>12}{_cell(row.std_b, '.4f'):>10}{row.difference:>+12.4f}"
            f"{units:>9}{' !' if row.flagged else ''}"
        )
    flagged = comparison.flagged
    absent = [row.key for row in comparison.rows if row.value_a is None or row.value_b is None]
    lines.append("")
    if absent:
        lines.append(f"absent from one result (read as 0, held at nominal): {', '.join(absent)}")
    if flagged:
        lines.append(
            f"{len(flagged)} of {len(comparison.rows)} keys differ by more than "
            f"{comparison.threshold:g} std: {', '.join(row.key for row in flagged)}"
        )
    else:
        lines.append(
            f"all {len(comparison.rows)} keys agree within {comparison.threshold:g} std"
        )
    return "\n".join(lines)
