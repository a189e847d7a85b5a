"""The ``delta-calib`` command line (docs/command_line.md): parses, dispatches, maps errors to exit codes.

The commands live beside the code they drive: the core's in :mod:`identification.commands`
(``calibrate``, ``select``, ``compare``), the Delta 4 campaign's in :mod:`identification.delta4.commands`; the
printer's firmware export is an output ``calibrate`` offers, registered here by its client, and its
``import`` (a Klipper printer.cfg as a project) lives in :mod:`identification.linear_delta.commands`.
Bad input ends with one line on stderr naming the file, row or key, and exit status 2; numerical
failure with exit status 3; nothing half-written.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from identification.delta4.commands import DEMO_NOISE, DEMO_TRUTH

__all__ = ["DEMO_NOISE", "DEMO_TRUTH", "main"]

#: Each command module and its ``register(sub)`` function, in the order ``--help`` lists them.
#: The modules are imported to build the parser: their tops stay light (argparse, no SciPy, no
#: Pinocchio), and each command's ``run`` imports the code it drives.
_COMMANDS = (
    ("identification.commands.calibrate", "register"),
    ("identification.delta4.commands", "register"),
    ("identification.commands.select", "register"),
    ("identification.commands.compare", "register"),
    ("identification.linear_delta.commands", "register"),
)


#: The variables that set the BLAS libraries' threads; with none of them set, a command starts its
#: BLAS on one thread (:func:`one_blas_thread_at_load`).
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                    "BLIS_NUM_THREADS")


def one_blas_thread_at_load() -> bool:
    """Have numpy's and SciPy's OpenBLAS start on one thread, unless a thread variable is set.

    OpenBLAS starts one thread per core when it is loaded, and they spin while the command goes on
    importing: a quarter of a second of CPU on two cores, for threads the fit does not use (it
    runs on ``[fit] threads``, default 1, and grows the pool when asked for more). The variable
    is set for the command's process and the processes it starts (a study's workers).

    Returns:
        Whether the variable was set (not when the user set one, or numpy is already loaded).
    """
    if "numpy" in sys.modules or any(name in os.environ for name in THREAD_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    return True


#: numpy's pure-Python submodules that SciPy's import executes (its array API layer copies every
#: name of ``numpy.__all__``, and these load when first named) and no command uses: about 0.1 s of
#: imports, some 5 % of a calibration's whole process (docs/speed.md)
_UNUSED_NUMPY = ("testing", "f2py", "ma")


def numpy_extras_lazily() -> list[str]:
    """Have numpy's submodules that nothing here uses load only when something reads them.

    Each is put in place as a lazy module (:class:`importlib.util.LazyLoader`): naming it costs
    nothing, its first attribute read executes it as an import would. Only when numpy is loaded
    and the submodule is not.

    Returns:
        The submodules put in place.
    """
    numpy = sys.modules.get("numpy")
    if numpy is None:
        return []
    import importlib.util

    done = []
    for name in _UNUSED_NUMPY:
        full = f"numpy.{name}"
        if full in sys.modules or name in vars(numpy):
            continue
        spec = importlib.util.find_spec(full)
        if spec is None or spec.loader is None:
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)
        setattr(numpy, name, module)
        done.append(full)
    return done


class _Parser(argparse.ArgumentParser):
    """argparse, whose errors are one line naming the command and the option (no usage block)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="delta-calib",
        description="Calibrate any robot on Pinocchio from a calibration.toml project (calibrate), or a Delta 4 "
        "with a laser displacement sensor by Maurine & Dombre's two-stage procedure (demo, simulate, identify...).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    from identification.linear_delta.calibrate_output import register_firmware_export

    register_firmware_export()  # the printer's --export: an output calibrate offers, not a part of it
    for module, register in _COMMANDS:
        getattr(importlib.import_module(module), register)(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    from identification.errors import exit_status
    from identification.outputs.atomic_output import Terminated, signals_raise

    one_blas_thread_at_load()  # before the parser: its commands' modules load numpy
    args = _parser().parse_args(argv)
    numpy_extras_lazily()  # numpy is loaded now, SciPy not yet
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
