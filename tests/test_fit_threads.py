"""The fit's linear algebra on one BLAS thread unless told otherwise ([fit] threads, --threads)."""

from __future__ import annotations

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
