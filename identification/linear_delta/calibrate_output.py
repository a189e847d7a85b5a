"""The firmware export as an output of ``delta-calib calibrate``: ``--export``, ``--export-out``,
``--homed-height-mm`` (docs/command_line.md, docs/firmware_export.md).

The generic command does not know the printer: :func:`register_firmware_export` registers
:data:`FIRMWARE_EXPORT` with the core's outputs, and ``calibrate`` offers its options, checks
them before the fit and writes its file with its own.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import TYPE_CHECKING

from identification.commands.option_types import finite
from identification.errors import SetupError
from identification.outputs.solution_outputs import OutputOption, RenderedOutput, SolutionOutput, register_output

if TYPE_CHECKING:
    from identification.project.problem import CalibrationSolution
    from identification.project.project_file import CalibrationProject

__all__ = ["FIRMWARE_EXPORT", "register_firmware_export"]


def _targets(args: argparse.Namespace) -> tuple[str, ...]:
    return (args.export_out,) if args.export else ()


def _check(args: argparse.Namespace, project: CalibrationProject) -> None:
    """The export's options before the fit: together, on a linear delta."""
    from delta_pin.errors import InvalidInputError
    from delta_pin.robots.linear_delta import linear_delta_geometry

    if not args.export:
        given = [flag for flag, value in (("--export-out", args.export_out), ("--homed-height-mm", args.homed_height_mm))
                 if value is not None]
        if given:
            raise SetupError(project.path, f"{' and '.join(given)} without --export: give --export rrf, klipper or "
                             "marlin too, or leave them out")
        return
    if args.homed_height_mm is None or not args.export_out:
        raise SetupError(project.path, "--export needs --homed-height-mm and --export-out")
    try:
        linear_delta_geometry(project.robot)
    except InvalidInputError as err:
        raise SetupError(project.path, f"--export {args.export}: {err}; the export writes a linear delta "
                         "printer's firmware settings") from err
    if args.export and not (math.isfinite(args.homed_height_mm) and args.homed_height_mm > 0.0):
        # argparse's type checks the command line; a namespace built in code comes here unchecked
        raise SetupError(project.path, f"--homed-height-mm {args.homed_height_mm}: a height in mm, finite and > 0")


def _render(args: argparse.Namespace, solution: CalibrationSolution) -> RenderedOutput:
    """The firmware's own refit in ``--export-out``; printed on one line, then what it leaves.

    The nominal printer is the project's own (its ``[robot] geometry``), read back from the model.
    """
    # here, not at the top: the command line registers this output on every start, even for --help
    from delta_pin.robots.linear_delta import linear_delta_geometry
    from identification.linear_delta.firmware_export import NominalDelta
    from identification.linear_delta.firmware_refit import refit_for_firmware

    geometry = linear_delta_geometry(solution.problem.kinematics.robot)
    nominal = NominalDelta.from_geometry(geometry, homed_height_mm=args.homed_height_mm)
    refit = refit_for_firmware(args.export, solution, nominal)
    export = replace(refit.export, warnings=refit.warnings)
    lines = [f"{args.export}: " + "; ".join(export.text.strip().splitlines())]
    lines.append(
        f"{args.export}: refitted with its own calibration set ({', '.join(refit.keys)}): probe rms "
        f"{refit.fit_rms_mm:.4f} mm, the full calibration {refit.full_rms_mm:.4f} mm"
    )
    if refit.selection_line():
        lines.append(f"{args.export}: {refit.selection_line()}")
    lines += [f"warning: {args.export}: {text}" for text in export.warnings]
    return RenderedOutput({args.export_out: export.annotated_text()}, tuple(lines))


#: The identified linear delta's factors in a firmware's terms, written to ``--export-out``.
FIRMWARE_EXPORT = SolutionOutput(
    name="linear delta firmware export",
    options=(
        OutputOption("--export", choices=("rrf", "klipper", "marlin"),
                     help="write the linear delta's factors in this firmware's terms (with --export-out; default: none)"),
        OutputOption("--export-out", metavar="FILE", names_file=True,
                     help="where --export writes (G-code or printer.cfg lines; default: nowhere)"),
        OutputOption("--homed-height-mm", type=finite(above=0.0),
                     help="with --export: the firmware's homed height H the probes were recorded under, mm "
                     "(default: none, required)"),
    ),
    targets=_targets,
    check=_check,
    render=_render,
)


def register_firmware_export() -> None:
    """Offer the firmware export in every ``calibrate`` parser built from now on (idempotent)."""
    register_output(FIRMWARE_EXPORT)
