"""The fit's linear algebra on one BLAS thread unless told otherwise ([fit] threads, --threads)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from identification.errors import SetupError
from identification.fit.least_squares import blas_threads, fit
from identification.outputs.toml_files import TomlReader
from identification.project.project_file import _read_fit


def _blas_threads() -> set[int]:
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


def _line_fit(seen: list[set[int]]):
    """A straight line through noise-free points: the fit's evaluations record the BLAS threads."""
    t = np.linspace(0.0, 1.0, 20)

    def evaluate(x):
        seen.append(_blas_threads())
        return x[0] + x[1] * t - (0.5 + 2.0 * t) + 1e-3 * np.sin(7 * t), np.column_stack([np.ones_like(t), t])

    return evaluate


def test_blas_threads_limits_the_block_and_restores():
    before = _blas_threads()
    with blas_threads(1):
        assert _blas_threads() == {1}
    assert _blas_threads() == before
    with blas_threads(None):
        assert _blas_threads() == before


def test_a_fit_runs_on_one_thread_unless_told_otherwise():
    seen: list[set[int]] = []
    result = fit(_line_fit(seen), ("a", "b"))
    assert result.estimates["a"] == pytest.approx(0.5, abs=1e-2)
    assert seen and all(s == {1} for s in seen), seen
    before, seen = _blas_threads(), []
    fit(_line_fit(seen), ("a", "b"), threads=None)
    assert seen and all(s == before for s in seen), seen


def test_fit_threads_is_read_and_checked(tmp_path: Path):
    reader = TomlReader(tmp_path / "calibration.toml")
    assert _read_fit(reader, {}) == (None, 1)
    assert _read_fit(reader, {"threads": 2, "max_evaluations": 300}) == (300, 2)
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(SetupError, match="fit.threads"):
            _read_fit(reader, {"threads": bad})


_LOADED_THREADS = """
import json, sys
from identification.cli import main
status = main(sys.argv[1:])
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
from identification.fit.least_squares import blas_threads
loaded = sorted(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")
with blas_threads(2):
    grown = sorted(lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas")
print(json.dumps([status, loaded, grown]))
"""


def _command_threads(environment: dict[str, str], tmp_path: Path) -> tuple[int, list[int], list[int]]:
    """A fresh process runs a command that stops before numpy loads (a missing project), then
    loads numpy and SciPy: their BLAS threads as threadpoolctl finds them, and under ``blas_threads(2)``."""
    import json
    import subprocess
    import sys

    from identification.cli import THREAD_VARIABLES

    clean = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    done = subprocess.run(
        [sys.executable, "-c", _LOADED_THREADS, "calibrate", str(tmp_path / "missing.toml")],
        env={**clean, **environment}, capture_output=True, text=True, check=True, cwd=tmp_path,
    )
    return tuple(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: OpenBLAS starts one thread anyway")
def test_a_command_starts_the_blas_on_one_thread_and_the_fit_can_grow_it(tmp_path: Path):
    """Without a thread variable, OpenBLAS would start one thread per core; the command starts both
    libraries (numpy's and SciPy's) on one, and ``--threads 2`` still gets two."""
    status, loaded, grown = _command_threads({}, tmp_path)
    assert status == 2  # the missing project, refused before anything loads
    assert loaded and set(loaded) == {1}, loaded
    assert set(grown) == {2}, grown


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: OpenBLAS starts one thread anyway")
def test_a_thread_variable_the_user_set_is_left_alone(tmp_path: Path):
    _, loaded, _ = _command_threads({"OMP_NUM_THREADS": "2"}, tmp_path)
    assert loaded and set(loaded) == {2}, loaded
