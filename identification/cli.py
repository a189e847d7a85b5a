"""The ``delta-calib`` command line (docs/command_line.md): parses, dispatches, maps errors to exit codes.

The commands live beside the code they drive: the core's in :mod:`identification.commands`
(``calibrate``, ``select``, ``compare``), the Delta 4 campaign's in :mod:`identification.delta4.commands`; the
printer's firmware export is an output ``calibrate`` offers, registered here by its client.
Bad input ends with one line on stderr naming the file, row or key, and exit status 2; numerical
failure with exit status 3; nothing half-written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from identification.commands import calibrate, compare, select
from identification.delta4 import commands as delta4_commands
from identification.delta4.commands import DEMO_NOISE, DEMO_TRUTH
from identification.linear_delta.calibrate_output import register_firmware_export

__all__ = ["DEMO_NOISE", "DEMO_TRUTH", "main"]

#: Each command module's ``register(sub)``, in the order ``--help`` lists them.
_COMMANDS = (calibrate.register, select.register, delta4_commands.register, compare.register)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="delta-calib",
        description="Calibrate any robot on Pinocchio from a calibration.toml project (calibrate), or a Delta 4 "
        "with a laser displacement sensor by Maurine & Dombre's two-stage procedure (demo, simulate, identify...).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    register_firmware_export()  # the printer's --export: an output calibrate offers, not a part of it
    for register in _COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    from identification.errors import exit_status
    from identification.outputs.atomic_output import Terminated, signals_raise

    args = _parser().parse_args(argv)
    args.argv = ["delta-calib", *(sys.argv[1:] if argv is None else argv)]
    try:
        with signals_raise():
            return args.run(args)
    except Terminated as err:
        print(f"delta-calib: {err}", file=sys.stderr)
        return 128 + err.signum
    except KeyboardInterrupt:
        print("delta-calib: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        status = exit_status(err)
        if status is None:
            raise
        print(f"delta-calib: error: {err}", file=sys.stderr)
        return status


if __name__ == "__main__":
    sys.exit(main())
