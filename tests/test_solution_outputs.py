"""The outputs clients add to ``calibrate``: the generic command imports no client, offers every
registered output's options, checks them before the fit, and writes what they render with its
own files; the linear delta's firmware export is one such output."""

from __future__ import annotations

import argparse
import ast
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from identification.cli import main
from identification.commands.calibrate import register
from identification.errors import InputFileError, InvalidValueError, SolverError
from identification.linear_delta.calibrate_output import FIRMWARE_EXPORT
from identification.outputs.solution_outputs import (
    OutputOption,
    RenderedOutput,
    SolutionOutput,
    register_output,
    registered_outputs,
)
from identification.project.problem import CalibrationProblem, Validation

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def printer(tmp_path_factory):
    folder = tmp_path_factory.mktemp("outputs") / "printer"
    shutil.copytree(ROOT / "examples/linear_delta_printer", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True, capture_output=True)
    return folder


def _imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("name", ["identification/commands/calibrate.py", "identification/outputs/solution_outputs.py"])
def test_the_generic_command_imports_no_client(name):
    clients = ("identification.linear_delta", "identification.delta4")
    imported = _imported_modules(ROOT / name)
    assert not [m for m in imported if m.startswith(clients)], imported
    assert "linear_delta" not in (ROOT / name).read_text().replace("linear_delta_", "")


def _echo(calls: list[str], *, check_fails: bool = False, calibrated_model: bool = True) -> SolutionOutput:
    """An output that writes the identified values one per line, recording when it is called."""

    def check(args, project):
        calls.append("check")
        if check_fails and args.echo_out:
            raise InputFileError(project.path, "--echo-out refused by the check")

    def render(args, solution):
        calls.append("render")
        text = "".join(f"{key} {value!r}\n" for key, value in solution.parameters.items())
        return RenderedOutput({args.echo_out: text}, (f"echo: {len(solution.parameters)} values",))

    return SolutionOutput(
        name="echo",
        options=(OutputOption("--echo-out", metavar="FILE", names_file=True, help="write the values here (default: nowhere)"),
                 OutputOption("--echo-digits", type=int, help="digits (default: all)")),
        targets=lambda args: (args.echo_out,) if args.echo_out else (),
        check=check,
        render=render,
        calibrated_model=calibrated_model,
    )


def _run(argv: list[str], *outputs: SolutionOutput) -> int:
    parser = argparse.ArgumentParser(prog="delta-calib")
    register(parser.add_subparsers(dest="command"), outputs)
    args = parser.parse_args(argv)
    return args.run(args)


def test_an_output_is_offered_checked_before_the_fit_and_written_with_the_rest(printer, tmp_path, capsys):
    calls = []
    solve = CalibrationProblem.solve

    def solve_and_note(self, *args, **kwargs):
        calls.append("fit")
        return solve(self, *args, **kwargs)

    echo, result = tmp_path / "echo.txt", tmp_path / "r.json"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(CalibrationProblem, "solve", solve_and_note)
        assert _run(["calibrate", str(printer / "calibration.toml"), "--quiet", "--json", str(result),
                     "--echo-out", str(echo), "--echo-digits", "3"], _echo(calls)) == 0
    assert calls == ["check", "fit", "render"]
    values = json.loads(result.read_text())["parameters"]
    assert echo.read_text() == "".join(f"{key} {value!r}\n" for key, value in values.items())
    out = capsys.readouterr().out
    assert "echo: 10 values" in out
    assert out.splitlines()[-1] == f"wrote {result}, {echo}"

    calls.clear()
    with pytest.raises(InputFileError, match="refused by the check"):
        _run(["calibrate", str(printer / "calibration.toml"), "--quiet", "--echo-out", str(echo)],
             _echo(calls, check_fails=True))
    assert calls == ["check"]                 # no fit, nothing rendered

    calls.clear()
    assert _run(["calibrate", str(printer / "calibration.toml"), "--quiet"], _echo(calls)) == 0
    assert calls == ["check"]                 # checked, but not asked for: not rendered


def test_a_calibrated_model_output_is_refused_like_the_urdf(printer, tmp_path, monkeypatch):
    monkeypatch.setattr(Validation, "improved", property(lambda self: False))
    echo, result = tmp_path / "echo.txt", tmp_path / "r.json"
    argv = ["calibrate", str(printer / "calibration.toml"), "--quiet", "--validate", "0.3", "--json", str(result),
            "--echo-out", str(echo)]
    calls = []
    with pytest.raises(SolverError, match=f"not writing {re.escape(str(echo))}: .*WORSE.*--force"):
        _run(argv, _echo(calls))
    assert calls == ["check"] and not echo.exists() and not result.exists()
    assert _run(argv, _echo(calls, calibrated_model=False)) == 0 and echo.exists()
    assert _run([*argv, "--force"], _echo(calls)) == 0


def test_the_calibrate_options_end_with_the_outputs_then_quiet():
    parser = argparse.ArgumentParser(prog="delta-calib")
    sub = parser.add_subparsers(dest="command")
    register(sub, (FIRMWARE_EXPORT,))
    flags = [a.option_strings[0] for a in sub.choices["calibrate"]._actions
             if a.option_strings and not isinstance(a, argparse._HelpAction)]
    assert flags[-4:] == ["--export", "--export-out", "--homed-height-mm", "--quiet"]
    args = parser.parse_args(["calibrate", "p.toml", "--export", "marlin", "--homed-height-mm", "300"])
    assert (args.export, args.export_out, args.homed_height_mm) == ("marlin", None, 300.0)
    assert args.outputs == (FIRMWARE_EXPORT,)


def test_the_command_line_registers_the_firmware_export():
    from identification.cli import _parser

    _parser()
    assert FIRMWARE_EXPORT in registered_outputs()
    _parser()                                  # registering it again changes nothing
    assert registered_outputs().count(FIRMWARE_EXPORT) == 1


def test_a_second_output_under_a_taken_name_or_flag_is_refused():
    echo = _echo([])
    with pytest.raises(InvalidValueError, match="taken by another output"):
        register_output(SolutionOutput(FIRMWARE_EXPORT.name, echo.options, echo.targets, echo.check, echo.render))
    with pytest.raises(InvalidValueError, match="'--export-out'.*'linear delta firmware export' has it"):
        register_output(SolutionOutput("echo", FIRMWARE_EXPORT.options[1:2], echo.targets, echo.check, echo.render))
    with pytest.raises(InvalidValueError, match="each flag once"):
        SolutionOutput("echo", echo.options * 2, echo.targets, echo.check, echo.render)
    with pytest.raises(InvalidValueError, match="a long option"):
        OutputOption("-e", help="short")
    assert [o.name for o in registered_outputs()].count("echo") == 0


def test_the_export_check_fails_before_the_fit(printer, monkeypatch, capsys):
    def no_fit(*args, **kwargs):
        raise AssertionError("the fit ran before the options were checked")

    monkeypatch.setattr(CalibrationProblem, "solve", no_fit)
    assert main(["calibrate", str(printer / "calibration.toml"), "--quiet", "--export", "klipper",
                 "--export-out", "x.cfg"]) == 2
    assert capsys.readouterr().err.strip().endswith("--export needs --homed-height-mm and --export-out")


def test_resolve_solves_an_exported_run_again_without_writing_the_export(printer, tmp_path, capsys):
    exported, result = tmp_path / "printer.cfg", tmp_path / "r.json"
    assert main(["calibrate", str(printer / "calibration.toml"), "--quiet", "--json", str(result), "--export",
                 "klipper", "--export-out", str(exported), "--homed-height-mm", "300"]) == 0
    exported.unlink()
    capsys.readouterr()
    assert main(["resolve", str(result), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "--export klipper --homed-height-mm 300" in out and "--export-out" not in out
    assert "unchanged" in out and not exported.exists()
