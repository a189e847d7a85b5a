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


@pytest.mark.parametrize("first", ["", "from identification import fit\n", "import identification.fit.least_squares\n"])
def test_the_fit_package_and_the_fit_function_are_one_name(first):
    # ``identification.fit`` is the subpackage and the function at once: the dotted import of a
    # module under it works whichever was imported first, and calling it fits (a line through two
    # points, whose slope is their difference)
    code = (f"{first}import identification.fit.observability as o\nimport identification, numpy as np\n"
            "from identification.fit.least_squares import fit\n"
            "ev = lambda x, keys=None: (np.array([x[0] - 1.0, x[0] - 3.0]), np.ones((2, 1)))\n"
            "r = identification.fit(ev, ['a_mm'], np.zeros(1))\n"
            "print(o.__name__, identification.fit.fit is fit, round(r.estimates['a_mm'] / 1000.0, 9))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["identification.fit.observability", "True", "2.0"]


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


_EXTRAS = """
import json, sys, time
import identification.cli as c
c._parser()
done = c.numpy_extras_lazily()
again = c.numpy_extras_lazily()
import scipy.optimize, scipy.special
lazy = sorted(m for m in done if type(sys.modules[m]).__name__ == "_LazyModule")
import numpy as np
import numpy.testing
np.testing.assert_allclose([1.0], [1.0])
masked = float(np.ma.masked_array([1.0, 2.0, 4.0], [0, 1, 0]).sum())
from numpy.f2py import run_main
print(json.dumps([done, again, lazy, masked, callable(run_main), type(sys.modules["numpy.ma"]).__name__]))
"""


def test_numpy_extras_nothing_here_uses_load_when_read():
    """numpy's testing, f2py and masked arrays, which SciPy's import would execute, stay unexecuted
    through SciPy's import once a command has put them in place, and work as imported when read."""
    out = subprocess.run([sys.executable, "-c", _EXTRAS], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    done, again, lazy, masked, runs, kind = json.loads(out.strip().splitlines()[-1])
    assert done == ["numpy.testing", "numpy.f2py", "numpy.ma"] and again == []
    assert lazy == sorted(done)  # SciPy's import named them and did not execute them
    assert masked == 5.0 and runs and kind == "module"
