"""``delta-calib calibrate calibration.toml``: identify any robot from its project file.

Reads the project, identifies the parameters from every measurement file together, prints the
table and the fit statistics, and writes ``result.json``, the calibrated URDF, the report and
the files of the outputs clients registered (:mod:`identification.outputs.solution_outputs`,
a printer's firmware settings for one) only once everything has succeeded. Exit 3 names every
unobservable combination when the data cannot separate the parameters (``--drop-unobservable``
fits the largest separable set instead).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from identification.outputs.atomic_output import OutputSet
    from identification.outputs.solution_outputs import RenderedOutput, SolutionOutput
    from identification.project.problem import CalibrationSolution
    from identification.project.project_file import CalibrationProject

__all__ = ["refuse_worse", "register", "run", "run_resolve"]


def register(sub, outputs: Sequence[SolutionOutput] | None = None) -> None:
    """Add the ``calibrate`` and ``resolve`` sub-commands to an argparse sub-parser collection.

    Args:
        sub: What ``ArgumentParser.add_subparsers`` returned.
        outputs: The clients' outputs ``calibrate`` offers, their options added after its own;
            None: every registered one (:func:`~identification.outputs.solution_outputs.register_output`).
    """
    from identification.commands.option_types import count, fraction, seed
    from identification.fit import LOSSES
    from identification.outputs.solution_outputs import registered_outputs

    outputs = registered_outputs() if outputs is None else tuple(outputs)
    p = sub.add_parser(
        "calibrate", help="identify any robot's parameters from a calibration.toml project",
        description="Identify the parameters of any robot from all the measurement files of a "
        "calibration.toml project together (file format: docs/file_formats.md).",
    )
    p.add_argument("project", help="the calibration.toml project file")
    p.add_argument("--json", metavar="OUT", help="write result.json here (default: write nothing)")
    p.add_argument("--urdf", metavar="OUT", help="write the calibrated URDF here (default: write nothing)")
    p.add_argument("--report", metavar="HTML", help="write a self-contained report page here (default: write nothing)")
    p.add_argument(
        "--drop-unobservable", action="store_true",
        help="identify the largest separable set instead of refusing; keys listed later are dropped first",
    )
    p.add_argument(
        "--validate", type=fraction, metavar="FRACTION",
        help="hold this fraction of the poses (their rows in every file) out of the fit and report how well "
        "the nominal and the calibrated model predict them (default: no hold-out)",
    )
    p.add_argument(
        "--folds", type=count(2), metavar="K",
        help="K-fold cross-validation over poses beside the fit: every pose held out once and predicted "
        "by a fit on the others (K = number of poses is leave-one-out; default: none)",
    )
    p.add_argument(
        "--select", action="store_true",
        help="first choose among identify and the [parameters] candidates by cross-validation over poses "
        "(K from --folds, else 5 or leave-one-out below 20 poses), then calibrate the recommended one with "
        "its unobservable keys dropped",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the held-out draw (default %(default)s)")
    p.add_argument("--loss", choices=LOSSES, default="linear", help="robust loss on residuals in noise units (default %(default)s)")
    p.add_argument("--strict", action="store_true",
                   help="any warning (a stated noise the residuals reject, bound, held-out check) exits with 3")
    p.add_argument("--force", action="store_true", help="write --urdf even when the held-out check says the calibration "
                   "predicts worse (an output never replaces an input, even so)")
    p.add_argument("--restarts", type=count(0), default=0, metavar="N",
                   help="local-minimum check: N more fits from starts drawn within the priors and bounds (default %(default)s)")
    p.add_argument("--bootstrap", type=count(0), default=0, metavar="N",
                   help="95 %% intervals from N refits on poses drawn with replacement, beside the linearised std "
                   "(default %(default)s: none)")
    p.add_argument("--threads", type=count(1), metavar="N",
                   help="BLAS threads of the fit's linear algebra (default: [fit] threads of the project, else 1; "
                   "the fit's matrices are small, more threads only pay on a large campaign)")
    p.add_argument("--view", action="store_true",
                   help="watch the fit live in the browser: the robot and every row at each evaluation's estimate, "
                   "beside the nominal robot (needs the viz extra)")
    p.add_argument("--keep-open", action="store_true", help="with --view: keep the viewer up after the fit, until Ctrl-C")
    p.add_argument("--host", default="127.0.0.1", help="with --view: address the viewer listens on (default %(default)s)")
    for output in outputs:
        for option in output.options:
            option.add_to(p)
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run, outputs=outputs)

    p = sub.add_parser(
        "resolve", help="solve a result.json again from its recorded project and files; say what changed",
        description="Check the files a result.json was computed from (SHA-256) and solve again with the "
        "recorded options; prints every parameter that moved.",
    )
    p.add_argument("result", help="a result.json written by calibrate --json")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=run_resolve, outputs=outputs)


def _table(solution) -> str:
    prior = solution.problem.prior
    from delta_pin import unit_scale

    lines = [f"{'parameter':<34}{'value':>13}{'std':>11}  note"]
    for key, value in solution.parameters.items():
        std = solution.std.get(key)
        note = ""
        if key in prior:
            v, s = prior[key]
            note = f"prior {v / unit_scale(key):.4g} +- {s / unit_scale(key):.3g}"
        elif std is None:
            note = "dropped" if key in {c.key for c in solution.dropped} else "known"
        if key in solution.fit.on_bound:
            note = (note + ", " if note else "") + "ON BOUND"
        std_text = "-" if std is None else f"{std:.4g}"
        lines.append(f"{key:<34}{value:>13.6g}{std_text:>11}  {note}".rstrip())
    return "\n".join(lines)


def _summary(solution, evaluations: int | None = None) -> str:
    """The fit's statistics; ``evaluations``: the model evaluations the progress line counted (every
    fit of the solve: the noise's refits, the observability rounds), beside the last fit's own."""
    fit = solution.fit
    lines = []
    for row in solution.residual_table():
        parts = []
        for unit in ("mm", "deg"):
            if f"rms_{unit}" in row["after"]:
                parts.append(
                    f"rms {row['before'][f'rms_{unit}']:.4g} -> {row['after'][f'rms_{unit}']:.4g} {unit}"
                )
        lines.append(f"{row['name']} ({row['type']}, {row['rows']} rows): {'; '.join(parts)}")
    noise = (
        f"chi-square {fit.chi_square:.4g} for {fit.chi_square_dof} degrees of freedom (p = {fit.chi_square_p:.3g})"
        if fit.noise_known else "std from the noise in use (table above)"
    )
    poses = solution.problem.poses
    if evaluations is None or evaluations == fit.evaluations:
        counted = f"{fit.evaluations} of {fit.max_evaluations} evaluations ({fit.message})"
    else:
        counted = (f"{evaluations} model evaluations (the last fit's solver: {fit.evaluations} of "
                   f"{fit.max_evaluations}, {fit.message})")
    lines.append(
        f"fit: {len(poses)} poses, {poses.rows} rows, {fit.n_observations} residuals, {len(fit.keys)} parameters, "
        f"condition number {fit.condition_number:.3g}, {counted}, {solution.time_s:.2f} s; {noise}"
    )
    for combination in solution.dropped:
        lines.append(f"dropped: {combination.absorbed_text()}")
    if solution.validation is not None:
        lines.append(solution.validation.verdict())
        for name, stats in solution.validation.calibrated.items():
            nominal = solution.validation.nominal[name]
            parts = [
                f"{nominal[f'rms_{u}']:.4g} -> {stats[f'rms_{u}']:.4g} {u}"
                for u in ("mm", "deg") if f"rms_{u}" in stats
            ]
            lines.append(f"  held-out {name}: rms {'; '.join(parts)}")
    if solution.cross_validation is not None:
        cv = solution.cross_validation
        lines.append(
            f"cross-validation over poses: {cv['folds']} folds of {cv['poses']} poses ({cv['rows']} rows): held-out "
            f"rms {cv['rms_noise_units']:.3g} +- {cv['se_noise_units']:.2g} times the noise in use"
        )
        for name, stats in cv["rms"].items():
            parts = [f"{stats[f'rms_{u}']:.4g} {u}" for u in ("mm", "deg") if f"rms_{u}" in stats]
            lines.append(f"  held-out {name}: rms {'; '.join(parts)}")
    for text in solution.warnings:
        lines.append(f"warning: {text}")
    for text in solution.swapped_columns:
        lines.append(f"note: {text}")
    return "\n".join(lines)


def _noise_table(solution) -> str:
    """One line per noise: stated, estimated, used, degrees of freedom and where ``used`` came from."""
    lines = [f"{'noise':<28}{'stated':>10}{'estimated':>11}{'used':>10}{'dof':>9}  source"]
    for e in solution.noise:
        c = e.component
        stated = "-" if c.stated is None else f"{c.stated:.4g}"
        label = f"{c.name} ({c.unit} {c.per})"
        lines.append(f"{label:<28}{stated:>10}{e.estimated:>11.4g}{e.used:>10.4g}{e.dof:>9.1f}  {e.source}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``calibrate``; returns the exit status (errors propagate to the CLI's handler).

    In steps: read and check everything that can be checked before the fit (the project, its
    files, every output's options); fit; print the table and the statistics; render the
    outputs; write every file together.
    """
    from identification.commands.command_files import project_inputs
    from identification.errors import SolverError

    inputs = project_inputs(args.project)   # checked as every input is, before the project's reader opens them
    project = _read_and_check(args)
    outputs = _claim_outputs(args, inputs)
    selection = None
    if getattr(args, "select", False):
        project, selection = _select(args, project)
    live = _live_view(args, project)
    try:
        solution, evaluations = _fit(args, project, watch=live)
        if live is not None:
            live.show_solution(solution)
        _print_solution(solution, evaluations)
        if args.strict and solution.warnings:
            raise SolverError(f"--strict: {len(solution.warnings)} warning(s), first: {solution.warnings[0]}")
        result = _result_json(args, project, solution)
        if selection is not None:
            result["selection"] = selection.to_dict()
        written = _write_all(args, project, solution, result, _render_outputs(args, solution), outputs, selection)
        if written:
            print(f"wrote {', '.join(written)}")
        if live is not None and getattr(args, "keep_open", False):
            import viz

            print("viewer running; press Ctrl-C to stop", flush=True)
            viewer, live = live.viewer, None
            viz.serve_forever(viewer)
    finally:
        if live is not None:
            live.viewer.close()
    return 0 if not math.isnan(solution.fit.residual_rms) else 3


def _live_view(args: argparse.Namespace, project: CalibrationProject):
    """``--view``: the meshcat server started and the project drawn at the nominal model, its URL
    printed; None without ``--view``."""
    if not getattr(args, "view", False):
        return None
    import viz
    from identification.view.live import LiveCalibrationView

    viewer = viz.SceneViewer(server=True, host=args.host)
    try:
        live = LiveCalibrationView(viewer, project.problem())
    except BaseException:
        viewer.close()
        raise
    print(f"viewer: {viewer.url}", flush=True)
    return live


def _read_and_check(args: argparse.Namespace) -> CalibrationProject:
    """The project read and said in one line, every output's options checked: all before the fit."""
    from identification.project.project_file import load_project

    project = load_project(args.project)
    robot = project.robot
    joints = f"{len(robot.actuated_joints)} actuated joints"
    if robot.held or robot.mimics:
        joints = f"{len(robot.read_joints)} read joints, {len(robot.mimics)} following them, {len(robot.held)} held"
    print(
        f"{project.path}: {robot.name} ({joints}, {len(robot.loops)} loops), {len(project.identify)} parameters to "
        "identify from " + ", ".join(f"{m.measurement.name} ({m.measurement.kind}, {len(m)} rows)" for m in project.measurements)
    )
    _check_options(args, project)
    for source, columns in _ignored_columns(project).items():
        print(f"{source}: ignored column(s) {', '.join(map(repr, columns))}: neither a read joint's, the "
              "measurement's own nor pose")
    for output in args.outputs:
        output.check(args, project)
    return project


def _ignored_columns(project: CalibrationProject) -> dict[str, list[str]]:
    """``{data file: its ignored columns}`` of the files that have some, each file once."""
    out: dict[str, list[str]] = {}
    for data in project.measurements:
        if data.ignored_columns:
            out.setdefault(data.source, list(data.ignored_columns))
    return out
def _check_options(args: argparse.Namespace, project: CalibrationProject) -> None:
    """The resampling options against the project's poses, before any fit spends time on them.

    Raises:
        SetupError: ``--folds`` above the number of poses, ``--validate`` on fewer than two poses,
            or ``--bootstrap 1`` (one refit gives no interval).
    """
    from identification.errors import SetupError
    from identification.project.poses import pose_index

    folds, validate = getattr(args, "folds", None), getattr(args, "validate", None)
    if folds is not None or validate is not None:
        poses = len(pose_index(project.measurements))
        if folds is not None and folds > poses:
            raise SetupError(project.path, f"--folds {folds}: must be between 2 and the number of poses ({poses})")
        if validate is not None and poses < 2:
            raise SetupError(project.path, f"--validate {validate:g}: {poses} pose cannot be split into fitted and "
                             "held-out poses")
    if getattr(args, "bootstrap", 0) == 1:
        raise SetupError(project.path, "--bootstrap 1: one refit gives no interval; give 0 (none) or at least 2")


def _select(args: argparse.Namespace, project: CalibrationProject):
    """``--select``: the selection's table printed; the project with the recommended candidate's
    keys as ``identify`` (fitted with the unobservable keys dropped, as the selection fitted it)."""
    from identification.commands.select import run_selection

    selection = run_selection(project, args.folds, seed=args.seed, loss=args.loss, quiet=args.quiet)
    chosen = next(c for c in (project.own_candidate(), *project.candidates) if c.name == selection.recommended)
    args.drop_unobservable = True
    print(f"calibrating {chosen.name}: {', '.join(chosen.items)}")
    return replace(project, identify=chosen.keys, identify_items=chosen.items), selection


def _claim_outputs(args: argparse.Namespace, inputs: Sequence[tuple[str, str]]) -> OutputSet:
    """Every output checked against the project's files and the other outputs, before the fit."""
    from identification.commands.command_files import claim_outputs

    files = [("--json", args.json), ("--urdf", args.urdf), ("--report", args.report)]
    for output in args.outputs:
        flags = [option.flag for option in output.options if option.names_file]
        for target in output.targets(args):
            flag = next((f for f in flags if getattr(args, f[2:].replace("-", "_"), None) == target), output.name)
            files.append((flag, target))
    return claim_outputs(inputs, files)


def _fit(args: argparse.Namespace, project: CalibrationProject, watch=None) -> tuple[CalibrationSolution, int]:
    """The solution: the fit with its options, the hold-out and the bootstrap when asked for, all on
    ``--threads`` BLAS threads (else the project's ``[fit] threads``); and the model evaluations
    the progress line counted. ``watch`` is called at every evaluation of the fit (a live view)."""
    from identification.fit.least_squares import blas_threads
    from identification.project.absorption import swapped_columns
    from identification.project.resampling import bootstrap, cross_validate, solve_with_validation

    if getattr(args, "threads", None) is not None:
        project = replace(project, threads=args.threads)

    seen = [0]

    def progress(state) -> None:
        seen[0] += 1
        if not args.quiet:
            print(f"\revaluation {seen[0]}: cost {state.cost:.6g}", end="", file=sys.stderr)
        if watch is not None:
            watch(state)

    with blas_threads(project.threads):
        try:
            if args.validate is not None:
                solution = solve_with_validation(
                    project, args.validate, seed=args.seed, drop_unobservable=args.drop_unobservable,
                    loss=args.loss, callback=progress, restarts=args.restarts, strict_noise=args.strict,
                )
            else:
                solution = project.problem().solve(
                    drop_unobservable=args.drop_unobservable, loss=args.loss, callback=progress,
                    restarts=args.restarts, seed=args.seed, strict_noise=args.strict,
                )
            if getattr(args, "folds", None) is not None:
                solution = replace(solution, cross_validation=cross_validate(
                    project, args.folds, seed=args.seed, drop_unobservable=args.drop_unobservable, loss=args.loss,
                ))
            if args.bootstrap > 0:
                solution = replace(solution, bootstrap=bootstrap(solution, args.bootstrap, args.seed))
            solution = replace(solution, swapped_columns=swapped_columns(solution))
        finally:
            if not args.quiet:
                print(file=sys.stderr)
    return solution, seen[0]


def _print_solution(solution: CalibrationSolution, evaluations: int | None = None) -> None:
    """The parameter table, the fit statistics and the bootstrap intervals."""
    print()
    print(_table(solution))
    print()
    print(_noise_table(solution))
    print()
    print(_summary(solution, evaluations))
    if solution.bootstrap is not None:
        print(_summary_of_bootstrap(solution))


def _result_json(args: argparse.Namespace, project: CalibrationProject, solution: CalibrationSolution) -> dict:
    """``result.json``: the solution, the project and the record of the run (files' SHA-256, command)."""
    from identification.outputs.run_record import record_run

    result = solution.to_json()
    ignored = _ignored_columns(project)
    if ignored:
        result["ignored_columns"] = ignored
    result["project"] = str(Path(args.project))
    result["record"] = record_run(project.path, [m.source for m in project.measurements], getattr(args, "argv", None)).to_json()
    return result


def _render_outputs(args: argparse.Namespace, solution: CalibrationSolution) -> list[RenderedOutput]:
    """Every client output asked for, rendered and its lines printed; nothing written yet.

    An output that holds the calibrated model is refused first, like ``--urdf``, when the
    held-out check says the calibration predicts worse.
    """
    rendered = []
    for output in args.outputs:
        targets = output.targets(args)
        if not targets:
            continue
        if output.calibrated_model:
            for target in targets:
                refuse_worse(solution, target, args.force)
        rendered.append(output.render(args, solution))
        for line in rendered[-1].lines:
            print(line)
    return rendered


def _write_all(
    args: argparse.Namespace, project: CalibrationProject, solution: CalibrationSolution, result: dict,
    rendered: Sequence[RenderedOutput], outputs: OutputSet, selection=None,
) -> list[str]:
    """Write ``--json``, ``--urdf``, the outputs' files and ``--report``, all or none; their names."""
    from delta_pin.calibrated_urdf import calibrated_urdf
    from identification.outputs.text_files import render_json

    with outputs as out:
        if args.json:
            out.add_text(args.json, render_json(result, args.json))
        if args.urdf:
            refuse_worse(solution, args.urdf, args.force)
            out.add_text(args.urdf, calibrated_urdf(solution.problem.kinematics))
        for output in rendered:
            for target, text in output.files.items():
                out.add_text(target, text)
        if args.report:
            from identification.report.report_page import project_report

            out.add_text(args.report, project_report(solution, project, selection))
    return [name for name in (args.json, args.urdf, args.report) if name] + [
        target for output in rendered for target in output.files
    ]


def refuse_worse(solution, target: str, force: bool) -> None:
    """Refuse to write a model that predicts held-out data worse than the nominal one."""
    from identification.errors import SolverError

    if solution.validation is not None and not solution.validation.improved and not force:
        raise SolverError(f"not writing {target}: {solution.validation.verdict()} (use --force to write it anyway)")


def _summary_of_bootstrap(solution) -> str:
    b = solution.bootstrap
    lines = [f"bootstrap over {b['poses']} poses ({b['rows']} rows): {b['resamples']} resamples ({b['failed']} failed)"]
    for key, (low, high) in solution.bootstrap["interval_95"].items():
        spread = solution.bootstrap["std"].get(key)
        lines.append(
            f"  {key:<32} 95 % [{low:.6g}, {high:.6g}]  bootstrap std {spread:.4g}  linearised {solution.fit.std[key]:.4g}"
        )
    return "\n".join(lines)


def run_resolve(args: argparse.Namespace) -> int:
    """``resolve``: check the recorded files, solve again with the recorded options, compare."""
    from identification.errors import InputFileError
    from identification.outputs.run_record import RunRecord, check_record
    from identification.outputs.text_files import read_text

    text = read_text(args.result)
    try:
        recorded = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputFileError(args.result, f"not valid JSON: {err.msg} (line {err.lineno})") from err
    if not isinstance(recorded, dict) or "record" not in recorded or "parameters" not in recorded:
        raise InputFileError(args.result, "holds no record: write it with delta-calib calibrate --json", key="record")
    record = RunRecord.from_json(recorded["record"], args.result)
    check = check_record(record, args.result)
    for line in check.summary():
        print(line)
    if check.files_unchanged:
        print(f"the project and its {len(record.inputs)} data file(s) are as recorded (SHA-256)")
    command = list(record.command)
    if "calibrate" not in command:
        raise InputFileError(args.result, "record.command is not a calibrate command", key="record.command")
    options = command[command.index("calibrate") + 1:]
    # the files it wrote: solving again writes nothing
    skip = {"--json", "--urdf", "--report", "--host",
            *(o.flag for out in args.outputs for o in out.options if o.names_file)}
    keep = []
    iterator = iter(options)
    for item in iterator:
        if item in skip:
            next(iterator, None)
            continue
        if item in ("--quiet", "--view", "--keep-open") or item.startswith("--host="):
            continue  # how the run was watched, not what it solved
        keep.append(item)
    if record.project is not None:
        keep[0] = record.project.path
    parser = argparse.ArgumentParser(prog="delta-calib")
    register(parser.add_subparsers(dest="command"), args.outputs)
    again = parser.parse_args(["calibrate", *keep, "--quiet"] if args.quiet else ["calibrate", *keep])
    print(f"solving again: delta-calib calibrate {shlex.join(keep)}")
    from identification.commands.command_files import project_inputs
    from identification.project.project_file import load_project

    project_inputs(again.project)  # the project's files checked as every input is, before they are read
    project = load_project(again.project)
    if again.select:
        project, _ = _select(again, project)  # the same folds (seed) choose the same candidate again
    from identification.fit.least_squares import blas_threads

    with blas_threads(again.threads if again.threads is not None else project.threads):
        if again.validate is not None:
            # the same poses held out (the seed draws them) as in the run recorded
            from identification.project.resampling import solve_with_validation

            solution = solve_with_validation(
                project, again.validate, seed=again.seed, drop_unobservable=again.drop_unobservable,
                loss=again.loss, restarts=again.restarts, strict_noise=again.strict,
            )
        else:
            solution = project.problem().solve(
                drop_unobservable=again.drop_unobservable, loss=again.loss, restarts=again.restarts,
                seed=again.seed, strict_noise=again.strict,
            )
    changed = []
    for key, value in solution.parameters.items():
        before = recorded["parameters"].get(key)
        if before is None or abs(value - before) > 1e-9 * max(1.0, abs(before)):
            changed.append((key, before, value))
    if changed:
        for key, before, value in changed:
            print(f"changed: {key} {before} -> {value}")
        print(f"{len(changed)} parameter(s) changed")
    else:
        print(f"unchanged: all {len(solution.parameters)} parameters as recorded (to 1e-9)")
    return 0 if not changed and check.files_unchanged else 1
