"""``delta-calib select calibration.toml``: which parameter set the data support.

Fits the project's own ``identify`` and every ``[parameters] candidates`` entry (each with the
unobservable keys dropped), cross-validates each over poses and prints one row per candidate
with the one the one-standard-error rule recommends marked
(:func:`~identification.project.selection.select_model`). ``--json`` writes the table as
``{"selection": ...}``; ``calibrate --select`` runs the same selection and then calibrates the
recommended candidate.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from identification.project.project_file import CalibrationProject
    from identification.project.selection import ModelSelection

__all__ = ["register", "run", "run_selection", "selection_table"]


def register(sub) -> None:
    """Add the ``select`` sub-command to an argparse sub-parser collection."""
    from identification.commands.option_types import count, seed

    p = sub.add_parser(
        "select", help="choose among [parameters] candidates by cross-validation over poses",
        description="Fit the project's identify and every [parameters] candidates entry (unobservable keys "
        "dropped), score each by its held-out rms over poses and recommend the one with the fewest parameters "
        "within one standard error of the best (file format: docs/file_formats.md).",
    )
    p.add_argument("project", help="the calibration.toml project file")
    p.add_argument("--folds", type=count(2), metavar="K",
                   help="folds over poses (default: 5, or leave-one-out below 20 poses)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the folds' draw (default %(default)s)")
    p.add_argument("--json", metavar="OUT", help="write {\"selection\": ...} here (default: write nothing)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run ``select``; returns the exit status (errors propagate to the CLI's handler)."""
    from identification.commands.command_files import claim_outputs, project_inputs
    from identification.outputs.text_files import render_json
    from identification.project.project_file import load_project

    inputs = project_inputs(args.project)
    project = load_project(args.project)
    outputs = claim_outputs(inputs, [("--json", args.json)])
    selection = run_selection(project, args.folds, seed=args.seed, quiet=args.quiet)
    if args.json:
        with outputs as out:
            out.add_text(args.json, render_json({"project": args.project, "selection": selection.to_dict()}, args.json))
        print(f"wrote {args.json}")
    return 0


def run_selection(
    project: CalibrationProject, folds: int | None, *, seed: int = 0, loss: str = "linear", quiet: bool = False,
) -> ModelSelection:
    """The selection with a progress line on stderr, its table printed."""
    from identification.project.selection import select_model

    def progress(name: str, done: int, steps: int) -> None:
        if not quiet:
            print(f"\rfit {done} of {steps}: {name}", end="", file=sys.stderr)

    try:
        selection = select_model(project, folds, seed=seed, loss=loss, progress=progress)
    finally:
        if not quiet:
            print(file=sys.stderr)
    print(selection_table(selection))
    return selection


def selection_table(selection: ModelSelection) -> str:
    """One line per candidate: parameters, fit rms, held-out rms +- its standard error; ``*`` marks the
    recommended one."""
    def mm(value: float, digits: int = 4) -> str:
        return "-" if value != value else f"{value:.{digits}g}"

    lines = [
        f"model selection: {selection.folds}-fold cross-validation over {selection.poses} poses",
        f"  {'candidate':<20}{'parameters':>11}{'fit rms mm':>12}{'held-out rms mm':>22}{'held-out / noise':>22}",
    ]
    for c in selection.candidates:
        mark = "*" if c.name == selection.recommended else " "
        held = f"{mm(c.cv_rms_mm)} +- {mm(c.cv_se_mm, 2)}"
        noise = f"{mm(c.cv_rms_noise)} +- {mm(c.cv_se_noise, 2)}"
        if c.solution is None:
            lines.append(f"{mark} {c.name:<20}{'-':>11}  fit failed: {c.failed}")
            continue
        lines.append(f"{mark} {c.name:<20}{c.n_parameters:>11}{mm(c.fit_rms_mm):>12}{held:>22}{noise:>22}")
        if c.failed:
            lines.append(f"    {c.name}: no held-out figures, {c.failed}")
    lines.append(
        f"recommended: {selection.recommended} (the fewest parameters whose held-out rms is within one standard "
        "error of the best; held-out / noise in units of the identify fit's noise in use)"
    )
    return "\n".join(lines)
