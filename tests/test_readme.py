"""The README's code blocks run, in order, as a user would run them, and say what they claim.

Every ```bash and ```python block of README.md is executed in one temporary folder (the
README's commands are written from a clone's root: the folder holds a link to the repository's
``examples/``), with the venv's ``bin`` first on PATH. Two kinds of lines are not run, for a
stated reason: ``pip install ...`` (the package is already installed in this venv; installing
again needs the network and minutes) and ``python -m pytest`` (it is this test suite). What
follows ``pip install ... &&`` on the same line is run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from identification.cli import _parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The contract this project was built to, which is not shipped: nothing shipped may cite it (the
#: name is written in two halves so that this file does not cite it either).
UNSHIPPED = "SP" + "EC"
SKIPPED = {
    "pip install": "the package is installed in the test's venv; reinstalling needs the network and minutes",
    "python -m pytest": "the test suite itself",
}


def _blocks(text: str | None = None) -> list[tuple[str, str]]:
    """The ```bash and ```python blocks of a page (default: the README), in order."""
    text = README.read_text() if text is None else text
    return [(m.group(1), m.group(2)) for m in re.finditer(r"```(bash|python)\n(.*?)```", text, re.S)]


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(ROOT)
    return env


def _commands(block: str) -> tuple[list[str], list[tuple[str, str]]]:
    """The shell commands of a block (continuations joined), and the skipped parts with a reason."""
    joined = re.sub(r"\\\n\s*", " ", block)
    run, skipped = [], []
    for line in joined.splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if not line:
            continue
        parts = [p.strip() for p in line.split("&&")]
        kept = []
        for part in parts:
            reason = next((why for start, why in SKIPPED.items() if part.startswith(start)), None)
            if reason is None:
                kept.append(part)
            else:
                skipped.append((part, reason))
        if kept:
            run.append(" && ".join(kept))
    return run, skipped


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    (folder / "examples").symlink_to(ROOT / "examples")
    env = _environment()
    outputs, skipped = [], []
    for kind, block in _blocks():
        if kind == "bash":
            commands, skips = _commands(block)
            skipped += skips
            for command in commands:
                done = subprocess.run(["bash", "-e", "-c", command], cwd=folder, env=env, capture_output=True,
                                      text=True, timeout=600)
                assert done.returncode == 0, f"{command}\n{done.stderr[-2000:]}"
                outputs.append((command, done.stdout))
        else:
            script = folder / f"block_{len(outputs)}.py"
            script.write_text(block)
            done = subprocess.run([sys.executable, str(script)], cwd=folder, env=env, capture_output=True,
                                  text=True, timeout=600)
            assert done.returncode == 0, f"{block}\n{done.stderr[-2000:]}"
            outputs.append((block, done.stdout))
    return folder, outputs, skipped


def test_readme_has_bash_and_python_blocks_and_skips_only_the_install_and_suite_lines(session):
    _, outputs, skipped = session
    assert any("delta-calib identify" in c for c, _ in outputs)
    assert sum("load_project" in c or "calibrate(" in c for c, _ in outputs) == 2
    assert {part.split()[0] + " " + part.split()[1] for part, _ in skipped} <= {"pip install", "python -m"}


def _printed_estimates(stdout: str) -> dict[str, tuple[float, float]]:
    found = re.findall(r"^(\w+)\s+([+-]?\d+\.\d+) \+- (\d+\.\d+)$", stdout, re.M)
    return {k: (float(v), float(s)) for k, v, s in found}


def test_the_api_examples_find_the_truth_within_their_std(session):
    folder, outputs, _ = session
    delta = next(out for code, out in outputs if "calibrate(kinematics" in code)
    ur5 = next(out for code, out in outputs if "load_project" in code)
    for stdout, truth_file in ((delta, folder / "demo" / "truth.json"), (ur5, folder / "ur5" / "truth.json")):
        estimates = _printed_estimates(stdout)
        truth = json.loads(truth_file.read_text())
        assert len(estimates) >= 9
        for key, (value, std) in estimates.items():
            # 5 std: the demo's sensor is mounted off-nominal on purpose, a small bias on the offsets
            assert abs(value - truth.get(key, 0.0)) <= 5 * std + 1e-3, key
    assert (folder / "ur5_calibrated.urdf").read_text().startswith("<?xml")
    for name in ("result.json", "calibrated.urdf", "report.html", "scene.html"):
        assert (folder / "sim" / name).stat().st_size > 0, name
    assert "knots_mm" in (folder / "planned" / "setup.toml").read_text()


def _options():
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        for action in command._actions:
            if not isinstance(action, argparse._HelpAction):
                yield name, action


#: Commands exempt from stating defaults (none: every option says its default).
ELSEWHERE: dict[str, str] = {}


def test_every_option_has_a_help_line_saying_its_default():
    for name, action in _options():
        label = f"{name} {'/'.join(action.option_strings) or action.dest}"
        assert action.help, label
        if name in ELSEWHERE:
            continue
        assert action.help, label
        takes_value = action.option_strings and action.nargs != 0
        if takes_value and not action.required and action.choices is None:
            assert "default" in action.help, label
        if action.choices is not None and action.option_strings:
            assert "%(default)s" in action.help or "default" in action.help, label


def test_docs_command_line_lists_every_option():
    text = (ROOT / "docs" / "command_line.md").read_text()
    for name, action in _options():
        assert f"### `delta-calib {name}`" in text, name
        for option in action.option_strings:
            assert f"`{option}" in text, f"{name} {option}"


def _pages_with_bash() -> list[str]:
    return sorted(p.name for p in (ROOT / "docs").glob("*.md") if "```bash\n" in p.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("page", _pages_with_bash())
def test_the_docs_bash_blocks_run_as_written(page, tmp_path):
    """docs/command_line.md: a ```bash block of a docs page runs from a clone's root, as the
    README's do (an ```sh block is a template with names to fill in, and is not run)."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    ran = 0
    for kind, block in _blocks((ROOT / "docs" / page).read_text()):
        if kind != "bash":
            continue
        commands, skipped = _commands(block)
        assert not skipped, skipped
        for command in commands:
            done = subprocess.run(["bash", "-e", "-c", command], cwd=tmp_path, env=_environment(),
                                  capture_output=True, text=True, timeout=600)
            assert done.returncode == 0, f"{page}: {command}\n{done.stderr[-2000:]}"
            ran += 1
    assert ran > 0


def test_the_docs_pages_with_commands_to_run_are_found():
    assert "command_line.md" in _pages_with_bash()


def test_no_help_text_shows_an_escaped_percent():
    """argparse expands ``%%`` to ``%`` in an option's help; a page or a description that shows the
    raw string would read ``95 %%``."""
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        shown = command.format_help()
        assert "%%" not in shown, name
        assert "%(" not in shown, name
    for page in [README, *(ROOT / "docs").glob("*.md")]:
        assert "%%" not in page.read_text(), page.name


def test_nothing_shipped_cites_the_unshipped_spec():
    word = re.compile(rf"\b{UNSHIPPED}\b")
    folders = ("delta_pin", "identification", "viz", "tests", "docs", "examples", "benchmarks")
    files = [README, *(p for f in folders if (ROOT / f).is_dir() for p in (ROOT / f).rglob("*")
                       if p.suffix in {".py", ".md", ".toml", ".yaml", ".txt"} and p.is_file())]
    cited = [f"{p.relative_to(ROOT)}:{n}" for p in files for n, line in enumerate(p.read_text().splitlines(), 1)
             if word.search(line)]
    assert not cited, cited


def test_nothing_the_project_writes_cites_a_file_outside_the_repository():
    from identification.delta4.setup import paper_setup, render_setup

    assert UNSHIPPED not in render_setup(paper_setup())
    assert "docs/file_formats.md" in render_setup(paper_setup())
    assert UNSHIPPED not in README.read_text()
    for page in (ROOT / "docs").glob("*.md"):
        for link in re.findall(r"\]\(([^)#]+)", page.read_text()):
            if not link.startswith("http"):
                assert (page.parent / link).exists(), f"{page.name}: {link}"


def test_silent_assumptions_are_said(session, capsys):
    from identification.cli import main

    folder, _, _ = session
    setup, plane, edges = (str(folder / "sim" / name) for name in ("setup.toml", "plane.csv", "edges.csv"))
    capsys.readouterr()
    assert main(["identify", "--setup", setup, "--edges", edges, "--quiet"]) == 0
    assert "stage 2 alone" in capsys.readouterr().out
    assert main(["identify", "--setup", setup, "--plane", plane, "--edges", edges, "--offsets-in-edges", "--quiet"]) == 0
    text = capsys.readouterr().out
    lines = [line for line in text.splitlines() if line.strip().startswith("theta") and "difference" in line]
    assert len(lines) == 3
    for line in lines:
        plane_value, edge_value, difference = (float(v) for v in re.findall(r"[+-]\d+\.\d+", line))
        assert difference == pytest.approx(edge_value - plane_value, abs=2e-4)


def test_progress_and_summary_count_the_same_evaluations_in_named_units(session, capsys):
    from identification.cli import main

    folder, _, _ = session
    setup, plane = str(folder / "sim" / "setup.toml"), str(folder / "sim" / "plane.csv")
    capsys.readouterr()
    assert main(["identify", "--setup", setup, "--plane", plane]) == 0
    captured = capsys.readouterr()
    bar = re.findall(r"plane\s*:?\s*(\d+) eval.*?rms ([\d.e+-]+) mm", captured.err)
    summary = re.search(r"stage 1 \(plane\): \d+ residuals, rms ([\d.e+-]+) mm, .*?, (\d+) model evaluations",
                        captured.out)
    assert bar and summary, (captured.err[-500:], captured.out[-500:])
    assert int(bar[-1][0]) == int(summary.group(2))
    assert float(bar[-1][1]) == pytest.approx(float(summary.group(1)), rel=1e-3)
    result = json.loads((folder / "sim" / "result.json").read_text())
    stage = result["stages"]["plane"]
    assert stage["residual_rms_mm"] == pytest.approx(stage["residual_rms"] * 1e3)
    assert result["stages"]["edges"]["residual_rms_deg"] == pytest.approx(
        math.degrees(result["stages"]["edges"]["residual_rms"]))


def test_study_summary_lists_the_spread_over_the_bound(tmp_path):
    from identification.delta4.commands import _study_summary

    csv_path = tmp_path / "s.csv"
    csv_path.write_text("parameter,std,crb_std,failed\na_mm,0.2,0.1,0\nb_deg,0.05,0.1,1\n")
    (tmp_path / "summary.txt").write_text("line 1\nline 2\n")
    lines = _study_summary(csv_path, [csv_path, tmp_path / "summary.txt"])
    assert "0.50 to 2.00 (largest: a_mm)" in lines[0]
    assert any("1 trials failed" in line for line in lines)
    assert lines[-2:] == ["line 1", "line 2"]
