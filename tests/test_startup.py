"""Start-up stays light: the command line loads neither SciPy nor Pinocchio (nor the viewer, the
plots or dask) until a command runs, and every ``--help`` works."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("scipy", "pinocchio", "matplotlib", "meshcat", "dask")


def _loaded(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    modules = json.loads(out)
    return sorted({m.split(".")[0] for m in modules} & set(HEAVY))


def test_importing_the_command_line_loads_nothing_heavy():
    assert _loaded("import identification.cli, json, sys; print(json.dumps(sorted(sys.modules)))") == []


def test_building_the_parser_loads_nothing_heavy():
    code = "import identification.cli as c, json, sys; c._parser(); print(json.dumps(sorted(sys.modules)))"
    assert _loaded(code) == []


def test_the_packages_load_their_names_when_used():
    assert _loaded("import delta_pin, identification, json, sys; print(json.dumps(sorted(sys.modules)))") == []
    code = ("import json, sys\nfrom identification import CalibrationProblem, fit\nimport identification.fit\n"
            "from identification import fit as again\nassert callable(fit) and again is fit, again\n"
            "from delta_pin import ClosedChainKinematics\nprint(json.dumps(sorted(sys.modules)))")
    assert "scipy" in _loaded(code)


def _commands() -> list[str]:
    from identification.cli import _parser

    sub = next(a for a in _parser()._actions if a.dest == "command")
    return sorted(sub.choices)


@pytest.mark.parametrize("argv", [[], *([name] for name in _commands())], ids=lambda a: " ".join(a) or "top")
def test_every_help_works(argv):
    done = subprocess.run([sys.executable, "-m", "identification.cli", *argv, "--help"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "usage: delta-calib" in done.stdout
