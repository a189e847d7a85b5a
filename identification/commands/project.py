"""``plan --project`` and ``study noise --project``: the campaign tools on any robot's project."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

__all__ = ["NOISE_STUDY_FILES", "plan_project", "study_project"]

#: The files ``study noise --project`` writes into its ``--out`` folder.
NOISE_STUDY_FILES = ("noise_study.csv", "summary.txt")


def plan_project(args: argparse.Namespace) -> int:
    """Choose poses for a project's first measurement file; print the bound; write the readings."""
    from identification.commands.command_files import claim_outputs, project_inputs
    from identification.project.measurement_files import joint_columns
    from identification.project.planning import plan_poses
    from identification.project.project_file import load_project

    inputs = project_inputs(args.project)
    project = load_project(args.project)
    outputs = claim_outputs(inputs, [("--out", args.out)])
    plan = plan_poses(project, args.poses, args.candidates, seed=args.seed)
    print(f"{project.path}: {plan.measurement}, {len(plan.readings)} poses chosen among the project's own "
          f"{len(project.measurements[0])} and {plan.candidates} reachable candidates (D-optimal)")
    for combination in plan.dropped:
        print(f"not planned: {combination.absorbed_text()} (the project's data cannot separate it; "
              "calibrate --drop-unobservable drops it too)")
    print(f"{'parameter':<34}{'bound, own rows':>17}{'bound, plan':>14}")
    for key in plan.bound_plan:
        print(f"{key:<34}{plan.bound_data[key]:>17.4g}{plan.bound_plan[key]:>14.4g}")
    print(f"worst bound: {max(plan.bound_data.values()):.4g} -> {max(plan.bound_plan.values()):.4g} "
          f"({plan.worst_ratio:.2f}x lower); log det of the information {plan.log_det_data:.2f} -> {plan.log_det_plan:.2f}")
    if args.out:
        robot = project.robot
        columns = joint_columns(robot)
        scales = np.array([1e-3 if c.endswith("_mm") else np.pi / 180.0 for c in columns])
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(columns)
        # the read joints' readings come first; a mimic joint has no column
        for row in plan.readings[:, : len(columns)] / scales:
            writer.writerow([repr(float(v)) for v in row])
        with outputs as out:
            out.add_text(args.out, text.getvalue())
        print(f"wrote {args.out}: the readings to measure at, one row per pose ({', '.join(columns)})")
    return 0


def study_project(args: argparse.Namespace) -> int:
    """The noise study of a project: its own poses simulated with its stated noise, refitted."""
    from identification.commands.command_files import claim_outputs, project_inputs
    from identification.errors import SetupError
    from identification.outputs.atomic_output import OutputError, made_folder
    from identification.project.planning import noise_study
    from identification.project.project_file import load_project

    if args.name != "noise":
        raise SetupError(args.project, f"study {args.name} is the Delta paper's; with --project only the noise study runs")
    inputs = project_inputs(args.project)
    project = load_project(args.project)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise OutputError(out, "is a file, not a folder", "--out")
    # a folder made by this study holds no input: only an existing one's files are claimed
    outputs = claim_outputs(inputs, [("--out", out / name) for name in NOISE_STUDY_FILES] if out.is_dir() else [])
    rows = noise_study(project, trials=args.trials, seed=args.seed)
    lines = [f"{'parameter':<34}{'bound':>12}{'spread':>12}{'spread/bound':>14}{'mean error':>13}"]
    for key, row in rows.items():
        lines.append(f"{key:<34}{row['bound']:>12.4g}{row['spread']:>12.4g}{row['ratio']:>14.3f}{row['mean_error']:>+13.3g}")
    table = "\n".join(lines)
    print(f"{project.path}: {args.trials} simulated campaigns on the project's own poses, with its stated noise")
    print(table)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["key", "bound", "spread", "ratio", "mean_error"])
    for key, row in rows.items():
        writer.writerow([key, row["bound"], row["spread"], row["ratio"], row["mean_error"]])
    with made_folder(out), outputs:     # a study that cannot be written leaves no folder it made
        outputs.add_text(out / NOISE_STUDY_FILES[0], text.getvalue())
        outputs.add_text(out / NOISE_STUDY_FILES[1], table + "\n")
    print(f"wrote {out / 'noise_study.csv'}, {out / 'summary.txt'}")
    return 0
