"""Write the nominal Delta 4's URDF (docs/parameters.md) from its geometry record.

Usage: ``python urdf/generate_delta4.py [OUTPUT]`` (default: ``delta4.urdf`` beside this script).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from delta_pin.robots import DeltaGeometry, delta_urdf

DEFAULT_OUTPUT = Path(__file__).with_name("delta4.urdf")


def main(argv: list[str] | None = None) -> int:
    """Write the URDF; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", nargs="?", type=Path, default=DEFAULT_OUTPUT,
                        help=f"URDF file to write (default: {DEFAULT_OUTPUT.name} beside this script)")
    args = parser.parse_args(argv)
    try:
        args.output.write_text(delta_urdf(DeltaGeometry()), encoding="utf-8")
    except OSError as err:
        print(f"{args.output}: cannot write: {err.strerror}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
