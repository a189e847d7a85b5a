"""Studies run on a passed-in executor and write their CSV and PNG."""

from __future__ import annotations

import csv
import math
from concurrent.futures import ThreadPoolExecutor

import pytest

from identification.delta4.setup import paper_setup
from identification.delta4.studies.runner import PAPER_TRUTH_MM_DEG, predicted_d_z_shift, run_study
from identification.errors import IdentificationError


def test_noise_study_on_a_thread_pool_writes_csv_and_png(tmp_path):
    calls = []
    with ThreadPoolExecutor(2) as executor:
        path = run_study("noise", paper_setup(), tmp_path, trials=2, executor=executor,
                         progress=lambda done, total: calls.append((done, total)))
    assert path == tmp_path / "noise.csv"
    assert (tmp_path / "noise.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(path.open()))
    assert {r["stage"] for r in rows} == {"plane", "edges"}
    zero = [r for r in rows if float(r["noise_amplitude"]) == 0.0]
    # Noise-free campaigns identify the truth exactly.
    assert all(abs(float(r["mean"]) - float(r["truth"])) < 1e-6 for r in zero)
    assert calls[-1] == (24, 24) and len(calls) == 24


def test_theta4_alone_sends_the_lateral_error_times_the_tilt_into_d_z():
    setup = paper_setup()
    shift = predicted_d_z_shift(setup, PAPER_TRUTH_MM_DEG, "sensor_d_x_mm", 5.0, (0.0,))
    assert shift == pytest.approx(-5.0 * math.sin(math.radians(PAPER_TRUTH_MM_DEG["delta_y_deg"])))
    both = predicted_d_z_shift(setup, PAPER_TRUTH_MM_DEG, "sensor_d_x_mm", 5.0, (0.0, math.pi))
    assert both == pytest.approx(0.0, abs=1e-12)


def test_unknown_study_lists_the_valid_ones(tmp_path):
    with pytest.raises(IdentificationError, match="valid: edge-sensor-location, first-order, grid-size, noise, "
                                                  "noise-readings, paper, reference-campaign, sensor, sensor-location, "
                                                  "table-causes, tables"):
        run_study("nope", paper_setup(), tmp_path)
