"""The Delta 4 campaign's commands: demo, simulate, identify, fk, ik, plan, view, study.

Every boundary is in mm and degrees. ``plan --project`` and ``study noise --project`` hand over to
the core's commands on any robot's project (:mod:`identification.commands.project`).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from identification.errors import StrictError, UsageError

if TYPE_CHECKING:
    import numpy as np

__all__ = ["DEMO_NOISE", "DEMO_TRUTH", "register"]

#: The demo's true errors: the paper's section 6 values, Table 2's fourth row for d_x, d_y,
#: delta_z, and a roughly mounted sensor (lateral errors only: a z error goes into d_z).
DEMO_TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
    "sensor_d_x_mm": 0.5, "sensor_d_y_mm": -0.3, "sensor_delta_x_deg": 0.1,
}
#: The demo's noise: the paper's +-0.1 mm on distances, +-0.05 deg on the joints at an edge.
DEMO_NOISE = {"noise_mm": 0.1, "edge_noise_deg": 0.05}


class _Progress:
    """A progress bar on stderr for the solver's evaluations (tqdm when it is installed)."""

    #: How each stage's residual RMS (SI) is shown: factor and unit.
    UNITS = {"plane": (1e3, "mm"), "edges": (180.0 / math.pi, "deg"), "joint": (1.0, "(weighted)")}

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._bar = None
        self._stage = None
        #: Model evaluations seen per stage, over all its fits (also counted when the bar is off):
        #: the number the bar ends on.
        self.counts: dict[str, int] = {}
        #: Fits per stage: stage 2 fits again with the sensor's lateral keys when theta4 turns.
        self.fits: dict[str, int] = {}

    def __call__(self, state) -> None:
        self.counts[state.stage] = self.counts.get(state.stage, 0) + 1
        if state.evaluation == 1:  # each fit counts its own evaluations from 1
            self.fits[state.stage] = self.fits.get(state.stage, 0) + 1
        if not self.enabled:
            return
        if state.stage != self._stage:
            self.close()
            self._stage = state.stage
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            self._bar = tqdm(desc=f"{state.stage:6s}", unit=" eval", file=sys.stderr, leave=True) if tqdm else None
        factor, unit = self.UNITS.get(state.stage, (1.0, ""))
        rms = f"rms {state.residual_rms * factor:.4g} {unit}"
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(rms)
        else:
            print(f"\r{state.stage}: evaluation {self.counts[state.stage]}, {rms}", end="", file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self._stage is not None and self.enabled:
            print(file=sys.stderr)
        self._bar = None


def _keys():
    from delta_pin.robots.delta4 import DELTA_CALIBRATION_KEYS, SENSOR_KEYS

    return DELTA_CALIBRATION_KEYS, SENSOR_KEYS


def _all_keys() -> tuple[str, ...]:
    nine, sensor = _keys()
    return (*nine, *sensor)


def _table(result, truth: dict | None = None) -> str:
    nine, _ = _keys()
    lines = []
    if truth is None:
        lines.append(f"{'parameter':<16}{'identified':>13}{'std':>11}")
    else:
        lines.append(f"{'parameter':<16}{'true':>10}{'identified':>13}{'std':>11}{'error':>11}")
    for key in nine:
        value, std = result.parameters[key], result.std[key]
        std_text = "-" if math.isnan(std) else f"{std:.4f}"
        if truth is None:
            lines.append(f"{key:<16}{value:>13.4f}{std_text:>11}")
        else:
            true = truth.get(key, 0.0)
            lines.append(f"{key:<16}{true:>10.3f}{value:>13.4f}{std_text:>11}{value - true:>+11.4f}")
    return "\n".join(lines)


def _fit_summary(result, counts: dict[str, int] | None = None, fits: dict[str, int] | None = None) -> str:
    """The fit statistics, residual RMS in mm (plane) and deg of joint angle (edges).

    ``counts`` are the model evaluations the progress bar counted over all of a stage's fits
    (``fits``, stage 2 may fit twice); the kept fit's solver count (which leaves out the
    evaluation at the solution for the statistics) is given beside.
    """
    lines = []
    stages = (
        ("stage 1 (plane)", "plane", result.plane, 1e3, "mm"),
        ("stage 2 (edges)", "edges", result.edges, 180.0 / math.pi, "deg of joint angle"),
        ("joint", "joint", result.joint, 1.0, "(weighted, 1 = the stage's rms)"),
    )
    for name, stage, fit, factor, unit in stages:
        if fit is None:
            continue
        seen, runs = (counts or {}).get(stage), (fits or {}).get(stage, 1)
        if seen is None or (seen == fit.evaluations and runs == 1):
            evaluations = f"{fit.evaluations} model evaluations"
        elif runs == 1:
            evaluations = f"{seen} model evaluations ({fit.evaluations} by the solver)"
        else:
            evaluations = f"{seen} model evaluations in {runs} fits (the fit kept: {fit.evaluations} by its solver)"
        lines.append(
            f"{name}: {fit.n_observations} residuals, rms {fit.residual_rms * factor:.4g} {unit}, condition number "
            f"{fit.condition_number:.3g}, {evaluations}, {fit.time_s:.2f} s"
        )
    for text in result.warnings:
        lines.append(f"warning: {text}")
    return "\n".join(lines)


def _assumptions(args, result) -> list[str]:
    """Lines saying what the run assumed without being told, and the cross-check it made."""
    lines = []
    if args.plane is None and args.edges is not None:
        lines.append(
            "warning: stage 2 alone: delta_x_deg, delta_y_deg, d_z_mm and the three joint offsets are "
            "held at 0 (not identified); if the robot has such errors, d_x_mm, d_y_mm and delta_z_deg "
            "absorb them. Give --plane too, or --offsets-in-edges to identify the offsets here."
        )
    if args.edges is None and args.plane is not None:
        lines.append("note: stage 1 alone: d_x_mm, d_y_mm and delta_z_deg are not identified (reported as 0).")
    check = result.extra.get("cross_check") if getattr(args, "offsets_in_edges", False) else None
    if check:
        lines.append("cross-check of the joint offsets (stage 1 plane vs stage 2 edges), deg:")
        for key, row in check.items():
            lines.append(f"  {key:<16} plane {row['plane']:+.4f}  edges {row['edges']:+.4f}  "
                         f"difference {row['difference']:+.4f}")
    elif getattr(args, "offsets_in_edges", False) and args.plane is None:
        lines.append("note: --offsets-in-edges without --plane: the offsets come from the edges alone (no cross-check).")
    return lines


def _report_page(result, setup, plane, edges, **options) -> str:
    """The self-contained report page (identification/report/report_page.py, filled by identification/delta4/report.py)."""
    from identification.delta4.report import delta_report_data
    from identification.report.report_page import render_report

    return render_report(delta_report_data(result, setup, plane, edges, **options))


def _workspace_targets(setup) -> np.ndarray:
    import numpy as np

    x0, y0, _ = setup.base_position
    grid = setup.grid
    z_mid = grid.height if grid is not None else -0.55
    points = [
        (x0 + x, y0 + y, z_mid + z)
        for z in (-0.05, 0.0, 0.05) for y in np.linspace(-0.15, 0.15, 4) for x in np.linspace(-0.15, 0.15, 4)
    ]
    return np.array(points)


def _campaign_time(setup) -> str:
    from identification.delta4.duration import campaign_duration

    return campaign_duration(setup).summary()


def _with_stated_noise(setup, noise_mm: float, edge_noise_deg: float, noise_kind: str = "uniform"):
    """The set-up stating the simulated noise (as a std) where it states none, for the misfit tests."""
    import dataclasses

    from identification.delta4.noise_models import NoiseModel

    sensor_noise, edge_noise = setup.sensor_noise, setup.edge_noise
    if sensor_noise is None and noise_mm > 0.0:
        sensor_noise = NoiseModel(noise_mm * 1e-3, noise_kind).std
    if edge_noise is None and edge_noise_deg > 0.0:
        edge_noise = NoiseModel(math.radians(edge_noise_deg), noise_kind).std
    return dataclasses.replace(setup, sensor_noise=sensor_noise, edge_noise=edge_noise)


def _simulate(setup, truth_mm_deg: dict, out: Path | None, seed: int, noise_mm: float, edge_noise_deg: float, noise_kind: str = "uniform"):
    import numpy as np

    from delta_pin.calibration_parameters import to_si
    from identification.delta4.noise_models import NoiseModel
    from identification.delta4.plane_stage import PLANE_KEYS
    from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
    from identification.delta4.simulator import simulate_edges, simulate_plane

    robot = campaign_robot(setup)
    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(truth_mm_deg))
    rng = np.random.default_rng(seed)
    plane = edges = None
    if setup.grid is not None:
        plane = simulate_plane(true, setup, campaign_planner(setup, robot), rng, NoiseModel(noise_mm * 1e-3, noise_kind))
    if setup.sweep is not None and setup.cylinders:
        stage1 = {k: truth_mm_deg.get(k, 0.0) for k in PLANE_KEYS}
        planner = campaign_planner(setup, robot, stage1)
        edges = simulate_edges(true, setup, planner, rng, NoiseModel(math.radians(edge_noise_deg), noise_kind))
    return robot, true, plane, edges


#: The files of a campaign folder: a new campaign replaces all of them, never some.
CAMPAIGN_FILES = ("setup.toml", "truth.json", "plane.csv", "edges.csv", "result.json")


def _campaign_files(setup, truth: dict, plane, edges) -> dict[str, str]:
    from identification.delta4.files import render_edges_csv, render_plane_csv
    from identification.delta4.setup import render_setup
    from identification.outputs.text_files import render_json

    files = {"setup.toml": render_setup(setup), "truth.json": render_json(truth, "truth.json")}
    if plane is not None:
        files["plane.csv"] = render_plane_csv(plane)
    if edges is not None:
        files["edges.csv"] = render_edges_csv(edges)
    return files


def _add_campaign(out, folder: Path, files: dict[str, str], force: bool) -> None:
    """Collect a campaign folder: refused over another campaign unless ``force``, then whole."""
    present = [name for name in CAMPAIGN_FILES if (folder / name).exists()]
    if present and not force:
        raise UsageError(
            f"{folder} already holds a campaign ({', '.join(present)}); give --force to "
            "replace it whole"
        )
    if out is not None:
        out.add_folder(folder, files, keep_others=True, drop=CAMPAIGN_FILES)


def _claim_campaign(outputs, folder: Path, force: bool, also: Sequence[str] = ()) -> None:
    """Before any work: ``--out`` refused over another campaign unless ``force``, and checked
    against the command's inputs and other outputs (``also``: more names it writes)."""
    _add_campaign(None, folder, {}, force)
    outputs.claim_folder("--out", folder, replaces=(*CAMPAIGN_FILES, *also), force=force)


def _setup_inputs(path: str, setup) -> list[tuple[str, str]]:
    """The files a campaign's set-up reads: the file itself and its robot's URDF (checked as inputs are)."""
    from identification.outputs.text_files import check_input_file

    inputs = [(path, "the campaign's setup")]
    if Path(setup.robot).is_absolute():
        check_input_file(setup.robot)
        inputs.append((setup.robot, "the robot's URDF"))
    return inputs


def _cmd_demo(args) -> int:
    from identification.delta4.procedure import calibrate, calibration_kinematics, campaign_planner, positioning_error
    from identification.delta4.setup import paper_setup
    from identification.outputs.atomic_output import OutputError, OutputSet
    from identification.outputs.text_files import render_json

    setup = _with_stated_noise(paper_setup(), DEMO_NOISE["noise_mm"], DEMO_NOISE["edge_noise_deg"])
    outputs = OutputSet()
    # a report beside the campaign's files goes into the folder, written with them
    report_inside = (args.out is not None and args.report is not None
                     and Path(args.report).resolve().parent == Path(args.out).resolve())
    if report_inside and Path(args.report).name in CAMPAIGN_FILES:
        raise OutputError(args.report, f"is the campaign's {Path(args.report).name}, which --out writes", "--report")
    if args.out is not None:
        _claim_campaign(outputs, Path(args.out), args.force, (Path(args.report).name,) if report_inside else ())
    if args.report is not None and not report_inside:
        outputs.claim_file("--report", args.report)
    truth = dict(DEMO_TRUTH)
    print("delta-calib demo: the paper's set-up (plane at -650 mm, 10 x 10 knots on 200 x 200 mm at "
          "theta4 and theta4 + 180 deg, 30 readings each; 8 cylinders on a 200 mm circle)")
    print(f"noise: +-{DEMO_NOISE['noise_mm']} mm on distances, +-{DEMO_NOISE['edge_noise_deg']} deg on joints at edges; seed {args.seed}")
    start = time.perf_counter()
    robot, true, plane, edges = _simulate(setup, truth, None, args.seed, DEMO_NOISE["noise_mm"], DEMO_NOISE["edge_noise_deg"])
    print(f"simulated {len(plane)} plane readings and {len(edges)} edge detections in {time.perf_counter() - start:.1f} s")
    print(_campaign_time(setup))
    identified = calibration_kinematics(robot, setup)
    progress = _Progress(not args.quiet)
    try:
        result = calibrate(identified, setup, plane, edges, callback=progress)
    finally:
        progress.close()
    print()
    print(_table(result, truth))
    print()
    print(_fit_summary(result, progress.counts, progress.fits))
    error = positioning_error(true, identified, campaign_planner(setup, robot), _workspace_targets(setup))
    figures = error.to_dict()
    print(
        f"plate positioning error over {figures['targets']} workspace targets: before "
        f"max {figures['before_max_mm']:.3f} mm, rms {figures['before_rms_mm']:.3f} mm; after "
        f"max {figures['after_max_mm']:.3f} mm, rms {figures['after_rms_mm']:.3f} mm"
    )
    report = None
    if args.report:
        report = _report_page(result, setup, plane, edges, truth_mm_deg=truth,
                              noise_mm=DEMO_NOISE["noise_mm"], edge_noise_deg=DEMO_NOISE["edge_noise_deg"])
    with outputs as out:        # the report and the campaign folder together, or neither
        if args.out is not None:
            folder = Path(args.out)
            files = _campaign_files(setup, truth, plane, edges)
            files["result.json"] = render_json({**result.to_json(), "positioning_error": figures}, "result.json")
            if report is not None and report_inside:
                files[Path(args.report).name], report = report, None
            _add_campaign(out, folder, files, args.force)
        if report is not None:
            out.add_text(args.report, report)
    if args.report:
        print(f"wrote {args.report}")
    if args.out is not None:
        print(f"wrote setup.toml, truth.json, plane.csv, edges.csv, result.json to {args.out}")
    return 0


def _cmd_simulate(args) -> int:
    from identification.commands.command_files import claim_outputs
    from identification.delta4.setup import load_setup
    from identification.outputs.text_files import read_parameters_json

    setup = load_setup(args.setup)
    truth = read_parameters_json(args.truth, _all_keys())
    out = Path(args.out)
    outputs = claim_outputs([*_setup_inputs(args.setup, setup), (args.truth, "the truth")], [])
    _claim_campaign(outputs, out, args.force)
    setup = _with_stated_noise(setup, args.noise_mm, args.edge_noise_deg, args.noise_kind)
    _, _, plane, edges = _simulate(setup, truth, None, args.seed, args.noise_mm, args.edge_noise_deg, args.noise_kind)
    with outputs:
        _add_campaign(outputs, out, _campaign_files(setup, truth, plane, edges), args.force)
    print(f"wrote {out / 'setup.toml'}, {out / 'truth.json'}"
          + (f", {out / 'plane.csv'} ({len(plane)} readings)" if plane is not None else "")
          + (f", {out / 'edges.csv'} ({len(edges)} edges)" if edges is not None else ""))
    print(_campaign_time(setup))
    return 0


def _cmd_identify(args) -> int:
    from delta_pin.calibrated_urdf import calibrated_urdf
    from identification.commands.command_files import claim_outputs
    from identification.delta4.files import read_edges_csv, read_plane_csv
    from identification.delta4.procedure import calibrate, calibration_kinematics, campaign_robot
    from identification.delta4.setup import load_setup
    from identification.outputs.text_files import render_json

    if args.plane is None and args.edges is None:
        raise UsageError("identify needs --plane, --edges or both")
    setup = load_setup(args.setup)
    inputs = _setup_inputs(args.setup, setup)
    inputs += [(path, what) for path, what in ((args.plane, "the plane readings"), (args.edges, "the edge crossings")) if path]
    plane = read_plane_csv(args.plane, tuple(setup.sensor_range)) if args.plane else None
    edges = read_edges_csv(args.edges, len(setup.cylinders)) if args.edges else None
    outputs = claim_outputs(inputs, [("--json", args.json), ("--urdf", args.urdf), ("--report", args.report)])
    if args.average_edges and edges is not None:
        import dataclasses

        from identification.delta4.edge_averaging import average_edge_detections
        from identification.delta4.files import EdgeReadings

        # section 5: each theta4 / theta4 + pi pair's mean motor readings, one row per pair,
        # whose joint noise is the single reading's over sqrt(2)
        index, joints = average_edge_detections(edges.cylinder, edges.joints)
        edges = EdgeReadings(index, joints, edges.source)
        if setup.edge_noise is not None:
            setup = dataclasses.replace(setup, edge_noise=setup.edge_noise / math.sqrt(2.0))
        print(f"averaged the theta4 / theta4 + 180 deg edge pairs: {len(edges)} mean detections")
    robot = campaign_robot(setup)
    kinematics = calibration_kinematics(robot, setup)
    callbacks = []
    progress = _Progress(not args.quiet)
    callbacks.append(progress)
    viewer = None
    if args.view:
        import viz
        from identification.delta4.view import CampaignView, live_callback

        viewer = viz.SceneViewer(server=True, host=args.host)
    try:
        if viewer is not None:
            view = CampaignView(viewer, robot, setup)
            print(f"viewer: {viewer.url}", flush=True)
            callbacks.append(live_callback(view))
        validation = None
        fitted_plane, fitted_edges = plane, edges
        if args.validate is not None:
            from identification.delta4.validation import split_campaign

            fitted_plane, held_plane, fitted_edges, held_edges = split_campaign(plane, edges, args.validate, args.seed)
        try:
            result = calibrate(
                kinematics, setup, fitted_plane, fitted_edges, combine=args.combine,
                offsets_in_edges=args.offsets_in_edges, joint=args.joint,
                callback=lambda state: [cb(state) for cb in callbacks],
            )
        finally:
            progress.close()
        if args.validate is not None:
            from identification.delta4.validation import held_out_prediction

            validation = held_out_prediction(kinematics, setup, held_plane, held_edges, result.parameters)
            result.extra["validation"] = validation.to_dict()
        kinematics.set_parameters(__import__("delta_pin").to_si(result.parameters))
        print(_table(result))
        print()
        print(_fit_summary(result, progress.counts, progress.fits))
        if validation is not None:
            print(validation.verdict())
            if args.urdf and not validation.improved and not args.force:
                from identification.errors import SolverError

                raise SolverError(f"not writing {args.urdf}: {validation.verdict()} (use --force to write it anyway)")
        for line in _assumptions(args, result):
            print(line)
        _check_strict(args, result)
        with outputs as out:
            if args.json:
                out.add_text(args.json, render_json(result.to_json(), args.json))
            if args.urdf:
                out.add_text(args.urdf, calibrated_urdf(kinematics))
            if args.report:
                out.add_text(args.report, _report_page(
                    result, setup, plane, edges, combine=args.combine, noise_kind="gaussian",
                    noise_mm=None if setup.sensor_noise is None else setup.sensor_noise * 1e3,
                    edge_noise_deg=None if setup.edge_noise is None else math.degrees(setup.edge_noise)))
        for path in (args.json, args.urdf, args.report):
            if path:
                print(f"wrote {path}")
        if viewer is not None and args.keep_open:
            _wait(viewer)
            viewer = None
    finally:
        if viewer is not None:
            viewer.close()
    return 0


def _check_strict(args, result) -> None:
    checks = getattr(result, "checks", ())
    if getattr(args, "strict", False) and checks:
        more = f" (and {len(checks) - 1} more)" if len(checks) > 1 else ""
        raise StrictError(f"--strict: {checks[0]}{more}; nothing written")


def _wait(viewer) -> None:
    from identification.delta4.view import serve_forever

    print("viewer running; press Ctrl-C to stop", flush=True)
    serve_forever(viewer)


def _result_kinematics(result_path: str | None):
    from delta_pin.calibration_parameters import to_si
    from identification.delta4.procedure import calibration_kinematics, campaign_robot
    from identification.delta4.setup import paper_setup
    from identification.outputs.text_files import read_parameters_json

    setup = paper_setup()
    robot = campaign_robot(setup)
    kinematics = calibration_kinematics(robot, setup)
    if result_path:
        kinematics.set_parameters(to_si(read_parameters_json(result_path, _all_keys())))
    return setup, robot, kinematics


#: Bounds of fk's joint angles and ik's target: beyond, nothing a Delta reaches (and overflow).
_MAX_JOINT_DEG = 3600.0
_MAX_TARGET_MM = 1e5


def _cmd_fk(args) -> int:
    import numpy as np

    setup, _, kinematics = _result_kinematics(args.result)
    readings = np.radians([args.t1, args.t2, args.t3, args.theta4])
    if np.any(np.abs(np.degrees(readings)) > _MAX_JOINT_DEG):
        raise UsageError(f"joint angles must lie within +-{_MAX_JOINT_DEG:g} deg")
    from delta_pin.errors import DeltaPinError

    try:
        plate = kinematics.frame_placement("plate", readings).translation * 1e3
    except DeltaPinError as err:
        raise UsageError(f"the robot cannot take the joint angles {args.t1:g} {args.t2:g} {args.t3:g} deg: {err}") from err
    laser = kinematics.frame_placement("laser").translation * 1e3
    frame = "world" if args.result else "base (nominal)"
    print(f"plate centre ({frame}), mm: {plate[0]:.4f} {plate[1]:.4f} {plate[2]:.4f}")
    print(f"sensor origin ({frame}), mm: {laser[0]:.4f} {laser[1]:.4f} {laser[2]:.4f}")
    return 0


def _cmd_ik(args) -> int:
    import numpy as np

    from delta_pin.robots.delta4 import DeltaGeometry, delta_closed_form_ik
    from identification.delta4.procedure import compensated_commands

    target = np.array([args.x, args.y, args.z]) * 1e-3
    if np.any(np.abs(target) > _MAX_TARGET_MM * 1e-3) or abs(args.theta4) > _MAX_JOINT_DEG:
        raise UsageError(f"the target must lie within +-{_MAX_TARGET_MM:g} mm (theta4 +-{_MAX_JOINT_DEG:g} deg)")
    from delta_pin.errors import UnreachablePoseError

    try:
        nominal = np.append(delta_closed_form_ik(DeltaGeometry(), target), math.radians(args.theta4))
    except UnreachablePoseError as err:
        raise UsageError(str(err)) from err
    if args.result:
        _, _, kinematics = _result_kinematics(args.result)
        commands = compensated_commands(kinematics, target, math.radians(args.theta4), nominal)
        label = "compensated joint commands"
    else:
        commands = nominal
        label = "joint angles"
    t = np.degrees(commands)
    print(f"{label}, deg: theta1 {t[0]:.6f} theta2 {t[1]:.6f} theta3 {t[2]:.6f}")
    return 0


def _cmd_plan(args) -> int:
    import numpy as np

    if args.project:
        from identification.commands.project import plan_project

        return plan_project(args)
    if not args.setup:
        raise UsageError("plan needs --setup (a Delta campaign) or --project (a calibration.toml)")
    from identification.commands.command_files import claim_outputs
    from identification.delta4.planner import DEFAULT_PRIOR_BOX_MM_DEG, format_plan_comparison, propose_plan
    from identification.delta4.setup import load_setup

    setup = load_setup(args.setup)
    outputs = claim_outputs(_setup_inputs(args.setup, setup), [])
    if args.out:
        _claim_campaign(outputs, Path(args.out), args.force)
    box = {k: v * args.prior_scale for k, v in DEFAULT_PRIOR_BOX_MM_DEG.items()}
    readings_budget = None
    if args.time_budget is not None:
        from identification.delta4.duration import largest_grid_within

        if setup.grid is None:
            raise UsageError(f"{args.setup}: --time-budget needs a [grid] (its samples and theta4 set the pace)")
        side = largest_grid_within(args.time_budget * 60.0, setup.grid)
        if side is None:
            raise UsageError(f"--time-budget {args.time_budget:g} min: not even one knot fits")
        readings_budget = side * side * len(setup.grid.theta4) * setup.grid.samples
        print(f"time budget {args.time_budget:g} min for stage 1: {side * side} knots "
              f"({readings_budget} readings) at the grid's pace")
    bar = _PhaseBar(not args.quiet)
    try:
        plan = propose_plan(setup, readings_budget, criterion=args.criterion, prior_box=box,
                            half_extent=args.half_extent_mm * 1e-3, progress=bar)
    finally:
        bar.close()
    print(format_plan_comparison(plan))
    if setup.grid is not None:
        from identification.delta4.duration import plane_stage_duration, stops_duration

        theta4 = setup.grid.theta4
        visits = stops_duration(np.repeat(plan.knots, len(theta4), axis=0), np.tile(theta4, len(plan.knots)),
                                setup.grid.samples)
        print(f"stage 1 time: the plan {visits.total / 60.0:.1f} min ({len(plan.knots)} knots), the set-up's grid "
              f"{plane_stage_duration(setup.grid).total / 60.0:.1f} min")
    if args.out:
        from identification.delta4.setup import render_setup

        path = Path(args.out) / "setup.toml"
        text = render_setup(plan.to_setup(), path)
        with outputs as out:        # a new campaign: the old one's readings and results go with it
            _add_campaign(out, Path(args.out), {"setup.toml": text}, args.force)
        print(f"wrote {path} (the chosen knots in [grid] knots_mm; simulate, view and identify read it)")
    return 0


class _PhaseBar:
    """A tqdm bar on stderr per phase of a long computation, called as ``(phase, done, total)``."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._bar = None
        self._phase = None

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        if phase != self._phase:
            self.close()
            self._phase = phase
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            self._bar = tqdm(total=total, desc=phase, file=sys.stderr) if tqdm else None
        if self._bar is not None:
            self._bar.total = total
            self._bar.n = done
            self._bar.refresh()
        else:
            print(f"\r{phase}: {done}/{total}", end="", file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self._phase is not None and self.enabled:
            print(file=sys.stderr)
        self._bar = None
        self._phase = None


def _cmd_view(args) -> int:
    from identification.commands.command_files import claim_outputs
    from identification.commands.view import is_project_file, run_view
    from identification.delta4.setup import load_setup
    from identification.delta4.view import view_campaign

    if args.file is not None and args.setup is not None:
        raise UsageError(f"view takes one file: {args.file} or --setup {args.setup}, not both")
    if args.file is None and args.setup is None:
        raise UsageError("view needs a calibration.toml (any robot) or a Delta 4 campaign's setup.toml")
    if args.setup is None and is_project_file(args.file):
        return run_view(args)  # any robot's project: the core's view
    args.setup = args.setup or args.file
    if args.magnify is not None:
        raise UsageError("--magnify is for a calibration.toml; a campaign's rays are drawn as they are")
    if args.html:
        inputs = _setup_inputs(args.setup, load_setup(args.setup))
        inputs += [(path, what) for path, what in ((args.plane, "the plane readings"), (args.edges, "the edge crossings"),
                                                   (args.result, "the result")) if path]
        claim_outputs(inputs, [("--html", args.html)])
    location, viewer = view_campaign(args.setup, args.plane, args.edges, args.result, args.html, host=args.host)
    if viewer is None:
        print(f"wrote {location}")
        return 0
    print(f"viewer: {location}", flush=True)
    _wait(viewer)
    return 0


#: The files each study writes into its ``--out`` folder (identification/delta4/studies/).
_STUDY_FILES = {
    "edge-sensor-location": ("edge-sensor-location.csv", "edge-sensor-location.png", "summary.txt"),
    "first-order": ("first_order_study.csv", "first_order_study.png", "summary.txt"),
    "grid-size": ("grid-size.csv", "grid-size.png", "summary.txt"),
    "noise": ("noise.csv", "noise.png", "summary.txt"),
    "noise-readings": ("noise-readings.csv", "noise-readings.png", "summary.txt"),
    "paper": ("paper.md",),         # and the folder paper/, replaced whole
    "reference-campaign": ("reference-campaign.csv", "reference-campaign.png", "summary.txt"),
    "sensor": ("sensor_study.csv", "sensor_study.png", "summary.txt"),
    "sensor-location": ("sensor-location.csv", "sensor-location.png", "summary.txt"),
    "table-causes": ("table-causes.csv", "table-noise.csv", "table-causes.png", "summary.txt"),
    "tables": ("tables.csv", "tables.png", "tables.txt"),
}
#: The studies of section 6, run by default at its setting (h_u = -530 mm); the others at the
#: experiment's (h_u = -520 mm, a 40 mm stand-off).
_SECTION6_STUDIES = ("edge-sensor-location", "grid-size", "noise", "noise-readings", "sensor-location")
#: Trials per point when --trials is not given: the paper page runs every study in minutes.
_DEFAULT_TRIALS = 50
_PAPER_TRIALS = 10


def _cmd_study(args) -> int:
    if args.project:
        from identification.commands.project import study_project

        return study_project(args)
    from identification.delta4.setup import load_setup, paper_setup
    from identification.delta4.studies.runner import run_study

    if args.dask and args.scheduler:
        raise UsageError("--dask starts a local cluster and --scheduler names one: give one of them")
    if args.scheduler and args.workers is not None:
        raise UsageError("--workers sets the local pool or --dask cluster; a --scheduler cluster has its own workers")
    from identification.delta4.setup import section6_setup

    default = section6_setup() if args.name in _SECTION6_STUDIES else paper_setup()
    setup = load_setup(args.setup) if args.setup else default
    trials = args.trials if args.trials is not None else (_PAPER_TRIALS if args.name == "paper" else _DEFAULT_TRIALS)
    folder = Path(args.out)
    if folder.is_dir():     # a folder made by the study holds no input
        from identification.commands.command_files import claim_outputs

        claim_outputs(_setup_inputs(args.setup, setup) if args.setup else [],
                      [("--out", folder / name) for name in _STUDY_FILES[args.name]])
    state = {"bar": None}

    def progress(done: int, total: int) -> None:
        if args.quiet:
            return
        try:
            from tqdm import tqdm
        except ImportError:
            print(f"\r{args.name}: {done}/{total} trials", end="", file=sys.stderr)
            return
        if state["bar"] is None:
            state["bar"] = tqdm(total=total, desc=args.name, unit=" trial", file=sys.stderr)
        state["bar"].total = total      # the paper's studies run one after another
        state["bar"].n = done
        state["bar"].refresh()

    before = {p: p.stat().st_mtime_ns for p in folder.iterdir()} if folder.is_dir() else {}
    try:
        with contextlib.ExitStack() as stack:
            executor = None
            if args.dask or args.scheduler:
                from identification.delta4.studies.runner import dask_executor

                executor = stack.enter_context(dask_executor(args.scheduler, args.workers))
            path = run_study(args.name, setup, folder, trials=trials, seed=args.seed, workers=args.workers,
                             executor=executor, progress=progress)
    finally:
        if state["bar"] is not None:
            state["bar"].close()
    if args.name == "paper":
        page = path.read_text().splitlines()
        count = sum(1 for p in (folder / "paper").iterdir() if p.is_file())
        print(f"wrote {path} and {count} files to {folder / 'paper'}")
        print("\n".join(line for line in page if line.startswith("| ") and "](#" in line))
        return 0
    written = sorted(p for p in folder.iterdir() if p.is_file() and before.get(p) != p.stat().st_mtime_ns)
    print(f"wrote {len(written)} files to {folder}: {', '.join(p.name for p in written)}")
    for line in _study_summary(path, written):
        print(line)
    return 0


def _study_summary(csv_path: Path, written: Sequence[Path], lines: int = 12) -> list[str]:
    """A few lines on what a study found: its summary text, and Monte Carlo spread over the bound."""
    import csv

    out = []
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    ratios = [(float(r["std"]) / float(r["crb_std"]), r) for r in rows
              if r.get("std") and r.get("crb_std") and float(r["crb_std"]) > 0 and math.isfinite(float(r["std"]))]
    if ratios:
        low, high = min(ratios, key=lambda t: t[0]), max(ratios, key=lambda t: t[0])
        out.append(f"Monte Carlo std / Cramer-Rao bound over {len(ratios)} rows: {low[0]:.2f} to {high[0]:.2f} "
                   f"(largest: {high[1].get('parameter', '?')})")
    failed = sum(int(r.get("failed") or 0) for r in rows)
    if failed:
        out.append(f"warning: {failed} trials failed (see the 'failed' column of {csv_path.name})")
    for text in written:
        if text.suffix == ".txt":
            body = text.read_text().splitlines()
            out.append(f"--- {text.name} (first {min(lines, len(body))} of {len(body)} lines):")
            out += body[:lines]
    return out


def register(sub) -> None:
    """Add the Delta 4 campaign's commands to the ``delta-calib`` parser's sub-commands."""
    from identification.commands.option_types import count, finite, fraction, seed

    p = sub.add_parser("demo", help="simulate the paper's set-up with known errors, identify, print true vs identified")
    p.add_argument("--out", help="folder for the campaign files and result.json (default: write nothing)")
    p.add_argument("--seed", type=seed, default=1, help="seed of the simulated noise (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report", metavar="HTML", help="write a self-contained calibration report page here (default: not written)")
    p.add_argument("--force", action="store_true", help="replace a campaign already in --out, whole")
    p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("simulate", help="write the readings of a simulated campaign")
    p.add_argument("--setup", required=True, help="the campaign's setup.toml (docs/file_formats.md)")
    p.add_argument("--truth", required=True, help="truth.json: the true errors, mm and deg (missing keys are 0)")
    p.add_argument("--out", required=True, help="folder for setup.toml, truth.json, plane.csv, edges.csv")
    p.add_argument("--seed", type=seed, default=1, help="seed of the noise (default %(default)s)")
    p.add_argument("--noise-mm", type=finite(at_least=0.0), default=DEMO_NOISE["noise_mm"],
                   help="distance noise, mm: half-width of the uniform law, the paper's (default %(default)s; 0: clean)")
    p.add_argument("--edge-noise-deg", type=finite(at_least=0.0), default=DEMO_NOISE["edge_noise_deg"],
                   help="noise on each joint at an edge detection, deg: half-width (default %(default)s; 0: clean)")
    p.add_argument("--noise-kind", choices=("uniform", "gaussian"), default="uniform",
                   help="law of the noise; gaussian: the amplitude is the standard deviation (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace a campaign already in --out, whole")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("identify", help="identify the parameters from a campaign's readings")
    p.add_argument("--setup", required=True, help="the campaign's setup.toml (docs/file_formats.md)")
    p.add_argument("--plane", help="plane.csv, stage 1's readings (alone: stage 1 only; default: no stage 1)")
    p.add_argument("--edges", help="edges.csv, stage 2's edge crossings (alone: stage 2 only, stage 1 held at 0; default: no stage 2)")
    p.add_argument("--json", help="write result.json here (default: not written)")
    p.add_argument("--urdf", help="write the calibrated URDF here (default: not written)")
    p.add_argument("--report", metavar="HTML", help="write a self-contained calibration report page here (default: not written)")
    p.add_argument("--view", action="store_true", help="watch the fit live in the browser")
    p.add_argument("--keep-open", action="store_true", help="with --view: keep the viewer up after the fit, until Ctrl-C")
    p.add_argument("--host", default="127.0.0.1", help="with --view: address the viewer listens on (default 127.0.0.1)")
    p.add_argument("--strict", action="store_true", help="a misfit or implausible estimate is an error (exit 3), nothing written")
    p.add_argument("--combine", choices=("paper", "inverse-variance", "separate"), default="paper",
                   help="how a knot's theta4 visits are weighed: the paper's 1/sigma, 1/sigma^2, or equally (default %(default)s)")
    p.add_argument("--offsets-in-edges", action="store_true", help="identify the offsets again in stage 2 (cross-check)")
    p.add_argument("--average-edges", action="store_true",
                   help="fit the mean of each theta4 / theta4 + 180 deg pair of edge detections (the paper's section 5) "
                   "instead of every detection")
    p.add_argument("--joint", action="store_true", help="also identify all nine on both data sets")
    p.add_argument("--validate", type=fraction, metavar="FRACTION",
                   help="hold this fraction of the knots and edges out of the fit and report how well the nominal "
                   "and the identified model predict them (default: no hold-out)")
    p.add_argument("--seed", type=seed, default=0, help="with --validate: seed of the held-out draw (default %(default)s)")
    p.add_argument("--force", action="store_true", help="write --urdf even when the held-out check says the model predicts worse")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_identify)

    p = sub.add_parser("fk", help="plate centre and sensor origin for joint angles (deg)")
    for i, name in enumerate(("t1", "t2", "t3"), start=1):
        p.add_argument(name, type=finite(), help=f"recorded angle of motor {i}, deg")
    p.add_argument("--theta4", type=finite(), default=0.0, help="4th axis angle, deg (default %(default)s)")
    p.add_argument("--result", help="result.json: use its identified parameters (default: the nominal robot)")
    p.set_defaults(run=_cmd_fk)

    p = sub.add_parser("ik", help="joint angles (deg) for a plate centre (mm)")
    for name in ("x", "y", "z"):
        p.add_argument(name, type=finite(), help=f"plate centre {name}, mm (base frame; world with --result)")
    p.add_argument("--theta4", type=finite(), default=0.0, help="4th axis angle, deg (default %(default)s)")
    p.add_argument("--result", help="result.json: compensated commands under its parameters (default: nominal)")
    p.set_defaults(run=_cmd_ik)

    p = sub.add_parser("plan", help="a measurement plan that lowers the Cramer-Rao bound")
    p.add_argument("--setup", help="the Delta campaign's setup.toml; its [grid] is the reference plan (default: none, give --project)")
    p.add_argument("--project", help="instead of --setup: a calibration.toml of any robot; plans its first measurement file's poses "
                   "(default: none)")
    p.add_argument("--poses", type=count(1), help="with --project: poses to choose (default: as many as the file has)")
    p.add_argument("--candidates", type=count(0), default=400,
                   help="with --project: reachable candidates to draw (default %(default)s)")
    p.add_argument("--seed", type=seed, default=0, help="with --project: seed of the candidates (default %(default)s)")
    p.add_argument("--out", help="folder to write the planned setup.toml into ([grid] knots_mm), or with --project the "
                   "planned readings' CSV file (default: print only)")
    p.add_argument("--criterion", choices=("D", "A"), default="D",
                   help="D: log det of the covariance, A: its trace (default %(default)s)")
    p.add_argument("--prior-scale", type=finite(at_least=0.0), default=1.0,
                   help="scale of the prior error box every reading must tolerate, 0: nominal only (default %(default)s)")
    p.add_argument("--time-budget", type=finite(above=0.0), metavar="MINUTES",
                   help="stage 1 may take at most this long: as many knots as fit at the grid's pace (default: the grid's readings)")
    p.add_argument("--half-extent-mm", type=finite(above=0.0, at_most=1000.0), default=200.0,
                   help="half-side of the square of candidate knots around the base axis, mm (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace a campaign already in --out, whole")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_plan)

    p = sub.add_parser("view", help="a calibration in the browser, or one standalone HTML page: any robot's "
                       "calibration.toml, or a Delta 4 campaign's setup.toml",
                       description="Draw a calibration.toml project's rows (the robot's meshes at every pose, each "
                       "row modelled and read, the errors magnified, coloured by residual in noise units) under "
                       "the nominal and, with --result, the calibrated model; or a Delta 4 campaign (setup.toml, "
                       "its plane and edge readings).")
    p.add_argument("file", nargs="?", help="calibration.toml (any robot), or a Delta 4 campaign's setup.toml "
                   "(default: none, give --setup)")
    p.add_argument("--setup", help="the Delta 4 campaign's setup.toml (default: none, give the file)")
    p.add_argument("--plane", help="with a setup.toml: plane.csv, draw one ray per visit (default: none)")
    p.add_argument("--edges", help="with a setup.toml: edges.csv, draw one ray per edge crossing (default: none)")
    p.add_argument("--result", help="result.json: draw the calibrated robot beside the nominal one, rows coloured by "
                   "its residuals (default: the nominal robot)")
    p.add_argument("--html", help="write one standalone HTML page here instead of serving (default: serve on --host)")
    p.add_argument("--host", default="127.0.0.1", help="address the viewer listens on (default 127.0.0.1)")
    p.add_argument("--magnify", type=finite(above=0.0), metavar="FACTOR",
                   help="with a calibration.toml: draw every error this many times longer (default: a round "
                   "factor per model that makes its errors visible, stated on the page)")
    p.set_defaults(run=_cmd_view)

    p = sub.add_parser("study", help="the paper's simulation studies (CSV, PNG and a summary), or the whole paper (paper)")
    p.add_argument("name", choices=tuple(_STUDY_FILES), help="which study; paper: every study and docs/paper.md")
    p.add_argument("--setup", help="setup.toml of the campaign to study (default: the paper's, at h_u = -530 mm "
                                   "for the section-6 studies)")
    p.add_argument("--project", help="with noise: a calibration.toml of any robot, simulated on its own poses with its stated noise "
                   "(default: none, the Delta campaign)")
    p.add_argument("--out", required=True, help="folder for the study's CSV, PNG and text files")
    p.add_argument("--trials", type=count(2), default=None,
                   help=f"Monte Carlo trials per point (default {_DEFAULT_TRIALS}, {_PAPER_TRIALS} for paper)")
    p.add_argument("--seed", type=seed, default=0, help="base seed (default %(default)s)")
    p.add_argument("--workers", type=count(1), help="worker processes, of the local pool or with --dask (default: one per CPU)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the trials on the dask.distributed scheduler at this address (needs the "
                        "distributed extra; default: a local process pool)")
    p.add_argument("--dask", action="store_true",
                   help="run the trials on a dask.distributed LocalCluster of --workers processes on 127.0.0.1")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_study)
