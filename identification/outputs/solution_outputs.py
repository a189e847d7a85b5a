"""Outputs a client adds to ``delta-calib calibrate``: files rendered from the solution.

The generic command names no robot. A client (the linear delta's firmware export) describes
what it writes as a :class:`SolutionOutput` and registers it; ``calibrate`` then adds the
output's options to its parser, runs its check once the project is read and before the fit (a
bad option fails in a second, not after the long fit), and after the fit writes what it renders
together with its own files: all of them or none.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from identification.errors import InvalidValueError

if TYPE_CHECKING:
    from identification.project.problem import CalibrationSolution
    from identification.project.project_file import CalibrationProject

__all__ = ["OutputOption", "RenderedOutput", "SolutionOutput", "register_output", "registered_outputs"]


@dataclass(frozen=True)
class OutputOption:
    """One command-line option of an output, as :meth:`argparse.ArgumentParser.add_argument` takes it.

    Attributes:
        flag: The option, ``--export-out``; its value is ``args.export_out``.
        help: Its help line, stating its default.
        type: Turns the text given into the value (``float``); None keeps the text.
        choices: The accepted values, or None for any.
        metavar: The value's name in the help, or None for argparse's own (the flag in capitals).
        names_file: The value is a file the output writes: ``delta-calib resolve``, which solves
            again and writes nothing, leaves the option out.
    """

    flag: str
    help: str
    type: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    names_file: bool = False

    def __post_init__(self) -> None:
        if not self.flag.startswith("--"):
            raise InvalidValueError("OutputOption.flag", self.flag, "a long option starting with --")

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        """Add the option to a parser; argparse's defaults stand for every field left None."""
        given = {"type": self.type, "choices": self.choices, "metavar": self.metavar}
        parser.add_argument(self.flag, help=self.help, **{k: v for k, v in given.items() if v is not None})


@dataclass(frozen=True)
class RenderedOutput:
    """What an output made from a solution.

    Attributes:
        files: Text by file path; the command writes them with its own files, all or none.
        lines: Lines for the command to print (the output itself never prints).
    """

    files: Mapping[str, str]
    lines: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "files", MappingProxyType(dict(self.files)))
        object.__setattr__(self, "lines", tuple(self.lines))


@dataclass(frozen=True)
class SolutionOutput:
    """A client's output of ``calibrate``: its options, its check before the fit, its files after.

    Attributes:
        name: What it writes, in words (``linear delta firmware export``); unique.
        options: Its command-line options, added after the command's own.
        targets: ``targets(args)``: the files this run asks it for, in order; empty when it was
            not asked for (it is then neither checked nor rendered).
        check: ``check(args, project)``, run for every output once the project is read and
            before the fit, asked for or not (it reads its own options); raises an
            :class:`~identification.errors.IdentificationError` for options that cannot work
            (an :class:`~identification.errors.InputFileError` exits with 2).
        render: ``render(args, solution)``: the files named by ``targets(args)`` and the lines to
            print, from the fitted solution.
        calibrated_model: Its files hold the calibrated model: like ``--urdf``, they are refused
            when the held-out check says the calibration predicts worse, unless ``--force``.
    """

    name: str
    options: tuple[OutputOption, ...]
    targets: Callable[[argparse.Namespace], tuple[str, ...]]
    check: Callable[[argparse.Namespace, CalibrationProject], None]
    render: Callable[[argparse.Namespace, CalibrationSolution], RenderedOutput]
    calibrated_model: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", tuple(self.options))
        flags = [option.flag for option in self.options]
        if len(set(flags)) != len(flags):
            raise InvalidValueError(f"SolutionOutput {self.name!r} options", flags, "each flag once")


_REGISTERED: dict[str, SolutionOutput] = {}
#: Flag -> name of the registered output that has it, to refuse a second output taking one.
_FLAGS: dict[str, str] = {}


def register_output(output: SolutionOutput) -> None:
    """Add an output to every ``calibrate`` parser built from now on; the same output again is a no-op.

    Raises:
        InvalidValueError: Another output under the same name, or one that already takes one of
            its flags.
    """
    known = _REGISTERED.get(output.name)
    if known == output:
        return
    if known is not None:
        raise InvalidValueError("SolutionOutput.name", output.name, "a name no other output has; taken by another output")
    for option in output.options:
        owner = _FLAGS.get(option.flag)
        if owner is not None:
            raise InvalidValueError(f"SolutionOutput {output.name!r} option", option.flag, f"a flag not taken; {owner!r} has it")
    _REGISTERED[output.name] = output
    _FLAGS.update({option.flag: output.name for option in output.options})


def registered_outputs() -> tuple[SolutionOutput, ...]:
    """Every registered output, in the order registered."""
    return tuple(_REGISTERED.values())
