"""The files a command reads and writes, declared before any work.

Every command lists its inputs (the project file, its URDF, its loops, every data file; a
client's command its own files) and claims its outputs by option in an
:class:`~identification.outputs.atomic_output.OutputSet` before it fits or simulates anything:
an output that would replace an input, or another output, fails in one line naming the option
and the file, and nothing is written (docs/command_line.md).
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

from identification.outputs.atomic_output import OutputSet
from identification.outputs.text_files import check_input_file, read_text

__all__ = ["claim_outputs", "project_inputs"]


def project_inputs(path: str | PathLike[str]) -> tuple[tuple[str, str], ...]:
    """Every file a ``calibration.toml`` names, as ``(path, what it is)``, the project first.

    The project file, its URDF and its loops (sidecar) are checked here as :func:`read_text`
    checks what it reads (a regular file within the size limit, UTF-8), since other readers
    read them; the data files are read by :func:`read_text` itself. A project that does not
    parse gives itself alone: reading it names what is wrong.

    Raises:
        InputFileError: The project, its URDF or its loops file is missing, not a regular file
            or too large.
    """
    project = Path(path)
    text = read_text(project)
    inputs = [(str(project), "the project file")]
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return tuple(inputs)
    folder = project.parent
    robot = document.get("robot")
    if isinstance(robot, dict):
        from delta_pin.robots.registry import BUILTIN_ROBOTS

        model, loops = robot.get("model"), robot.get("loops")
        if isinstance(model, str) and model and model not in BUILTIN_ROBOTS and (folder / model).exists():
            check_input_file(folder / model)
            inputs.append((str(folder / model), "the robot's URDF"))
        if isinstance(loops, str) and loops and (folder / loops).exists():
            check_input_file(folder / loops)
            inputs.append((str(folder / loops), "the robot's loops file"))
    tables = document.get("measurements")
    for table in tables if isinstance(tables, list) else ():
        if isinstance(table, dict) and isinstance(table.get("data"), str) and table["data"]:
            name = table.get("name")
            what = f"the data of measurement {name!r}" if isinstance(name, str) else "a measurement file"
            inputs.append((str(folder / table["data"]), what))
    return tuple(inputs)


def claim_outputs(
    inputs: Iterable[tuple[str | PathLike[str], str]],
    files: Iterable[tuple[str, str | PathLike[str] | None]],
) -> OutputSet:
    """An output set that knows the command's inputs and has claimed its output files.

    Args:
        inputs: ``(path, what it is)`` of every file the command reads.
        files: ``(option, path)`` of every output file; a path of None (not asked for) is skipped.

    Raises:
        OutputError: An output that is an input, another output, a folder, a device or a FIFO,
            or whose folder does not exist; the message names the option and the file.
    """
    out = OutputSet()
    for path, what in inputs:
        out.add_input(path, what)
    for option, path in files:
        if path:
            out.claim_file(option, path)
    return out
