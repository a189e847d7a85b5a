"""``delta-calib view calibration.toml``: any robot's calibration in the browser, or one page.

The project's rows are drawn under the nominal model and, with ``--result``, under the calibrated
one (the ``parameters`` of a ``result.json``, its noise in use and its outliers): the robot's own
meshes at every pose, each row modelled and read, the errors magnified
(:mod:`identification.view.drawing`). The parser is a client's: the command takes a client's own
set-up file too, and hands a project here (:func:`is_project_file` tells them apart).
"""

from __future__ import annotations

import argparse
import tomllib
from os import PathLike

__all__ = ["is_project_file", "run_view"]


def is_project_file(path: str | PathLike[str]) -> bool:
    """Whether a file is a ``calibration.toml``: it has ``[[measurements]]`` or ``[parameters]`` (a
    client's set-up file has neither); a file that is not TOML counts as one, so that the
    project's reader says what is wrong with it.

    Raises:
        InputFileError: The file is missing, not a regular file, too large or not UTF-8.
    """
    from identification.outputs.text_files import read_text

    text = read_text(path)
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return True
    return "measurements" in document or "parameters" in document


def run_view(args: argparse.Namespace) -> int:
    """Run ``view`` on a project: write ``--html``, or serve the scene until Ctrl-C.

    ``args`` carries ``file`` (the project), ``result``, ``html``, ``host`` and ``magnify``.
    """
    from identification.commands.command_files import claim_outputs, project_inputs
    from identification.errors import UsageError

    if getattr(args, "plane", None) or getattr(args, "edges", None):
        raise UsageError(f"{args.file}: --plane and --edges are a campaign set-up's options; a calibration.toml "
                         "names its own measurement files")
    inputs = list(project_inputs(args.file))
    if args.result:
        inputs.append((args.result, "the result"))
    outputs = claim_outputs(inputs, [("--html", args.html)])
    scene, robot = _scene(args)
    import viz
    from identification.view.drawing import CalibrationDrawing, scene_page

    if args.html:
        text = scene_page(scene, robot)
        with outputs as out:
            out.add_text(args.html, text)
        print(f"wrote {args.html}")
        return 0
    viewer = viz.SceneViewer(server=True, host=args.host)
    try:
        drawing = CalibrationDrawing(viewer, robot)
        drawing.draw(scene)
        drawing.aim_live_camera(scene)
    except BaseException:
        viewer.close()
        raise
    print(f"viewer: {viewer.url}", flush=True)
    print("viewer running; press Ctrl-C to stop", flush=True)
    viz.serve_forever(viewer)
    return 0


def _scene(args: argparse.Namespace):
    """The project's scene: nominal, and calibrated first with ``--result``; and its robot."""
    from identification.outputs.text_files import read_json, read_parameters_json
    from identification.project.project_file import load_project
    from identification.view.scene import ModelState, calibration_scene, nominal_values, result_models

    project = load_project(args.file)
    problem = project.problem()
    magnify = getattr(args, "magnify", None)
    if args.result:
        valid = (*problem.keys, *problem.known, *sorted(problem.measurement_keys))
        parameters = read_parameters_json(args.result, valid)
        recorded = read_json(args.result)
        noise = recorded.get("noise") if isinstance(recorded.get("noise"), dict) else None
        outliers = recorded.get("outliers") if isinstance(recorded.get("outliers"), list) else ()
        states = list(result_models(problem, parameters, noise, outliers, source=str(args.result)))
    else:
        states = [ModelState("nominal", "nominal", nominal_values(problem))]
    if magnify is not None:
        states = [ModelState(s.name, s.label, s.values, s.outliers, float(magnify)) for s in states]
    title = f"{project.path}: {project.robot.name}" + (f", {args.result}" if args.result else ", nominal")
    return calibration_scene(problem, states, title=title), project.robot
