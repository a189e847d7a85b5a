"""The ``type=`` of every numeric command-line option: a value out of its domain fails where it is parsed.

argparse calls these on the text given and, on :class:`argparse.ArgumentTypeError`, ends the
command with exit status 2 and ``argument --seed: ...``: the option named, before any file is
read. Each function states the domain in its message::

    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--restarts", type=count(0), default=0)
    p.add_argument("--validate", type=fraction)
    p.add_argument("--homed-height-mm", type=finite(above=0.0))
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["count", "finite", "fraction", "seed"]

#: The most digits an integer option may have (a seed of more is a typo, and int() of
#: thousands of digits is slow).
_MAX_DIGITS = 30


def _integer(text: str, domain: str) -> int:
    stripped = text.strip()
    digits = stripped.lstrip("+-")
    if not digits.isdigit() or len(digits) > _MAX_DIGITS:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer; {domain}")
    return int(stripped)


def seed(text: str) -> int:
    """A random seed: an integer >= 0 (numpy's generators take no negative seed)."""
    value = _integer(text, "a seed is an integer >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative; a seed is an integer >= 0")
    return value


def count(minimum: int = 0, maximum: int | None = None) -> Callable[[str], int]:
    """A count: an integer of at least ``minimum`` (and at most ``maximum``)."""
    domain = f"an integer >= {minimum}" + (f" and <= {maximum}" if maximum is not None else "")

    def parse(text: str) -> int:
        value = _integer(text, f"a count is {domain}")
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"{value} is out of range; a count here is {domain}")
        return value

    parse.__name__ = "count"
    return parse


def _number(text: str, domain: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; {domain}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not finite; {domain}")
    return value


def finite(
    *, above: float | None = None, at_least: float | None = None, at_most: float | None = None,
) -> Callable[[str], float]:
    """A finite number, optionally ``> above``, ``>= at_least`` and ``<= at_most``."""
    parts = ["a finite number"]
    if above is not None:
        parts.append(f"> {above:g}")
    if at_least is not None:
        parts.append(f">= {at_least:g}")
    if at_most is not None:
        parts.append(f"<= {at_most:g}")
    domain = parts[0] + (" " + " and ".join(parts[1:]) if parts[1:] else "")

    def parse(text: str) -> float:
        value = _number(text, f"the value is {domain}")
        if ((above is not None and not value > above) or (at_least is not None and value < at_least)
                or (at_most is not None and value > at_most)):
            raise argparse.ArgumentTypeError(f"{value:g} is out of range; the value is {domain}")
        return value

    parse.__name__ = "number"
    return parse


def fraction(text: str) -> float:
    """A fraction strictly between 0 and 1."""
    value = _number(text, "a fraction is a number in (0, 1)")
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is out of range; a fraction is a number in (0, 1)")
    return value
