"""``identify --validate``: whole knots and single edges held out, predicted nominal and identified."""

from __future__ import annotations

import json

import numpy as np
import pytest

from identification.cli import main
from identification.delta4.files import read_edges_csv, read_plane_csv
from identification.delta4.validation import split_campaign
from identification.errors import InputFileError


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--quiet", "--out", str(folder)]) == 0
    return folder


def test_split_keeps_whole_knots_and_partitions_the_rows(demo):
    plane = read_plane_csv(demo / "plane.csv")
    edges = read_edges_csv(demo / "edges.csv")
    fit_p, held_p, fit_e, held_e = split_campaign(plane, edges, 0.3, seed=4)
    assert len(fit_p) + len(held_p) == len(plane) and len(fit_e) + len(held_e) == len(edges)
    assert not set(fit_p.knot.tolist()) & set(held_p.knot.tolist())
    assert np.unique(held_p.knot).size == round(0.3 * np.unique(plane.knot).size)
    with pytest.raises(InputFileError, match="fraction"):
        split_campaign(plane, edges, 1.0)


def test_identify_validate_predicts_held_out_data_at_the_noise(demo, tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["identify", "--setup", str(demo / "setup.toml"), "--plane", str(demo / "plane.csv"),
            "--edges", str(demo / "edges.csv"), "--validate", "0.25", "--quiet", "--json", str(out)]
    assert main(args) == 0
    validation = json.loads(out.read_text())["validation"]
    assert validation["improved"]
    # the demo's distance noise is +-0.1 mm uniform: 0.058 mm rms; the nominal model is mm off
    assert validation["calibrated"]["plane_rms_mm"] < 0.08 < 1.0 < validation["nominal"]["plane_rms_mm"]
    assert validation["calibrated"]["edges_rms_mm"] < validation["nominal"]["edges_rms_mm"] / 5
    assert "held-out check (25 knots" in capsys.readouterr().out


def test_identify_average_edges_fits_the_pair_means(demo, tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["identify", "--setup", str(demo / "setup.toml"), "--plane", str(demo / "plane.csv"),
            "--edges", str(demo / "edges.csv"), "--average-edges", "--quiet", "--json", str(out)]
    assert main(args) == 0
    assert "16 mean detections" in capsys.readouterr().out
    result = json.loads(out.read_text())
    truth = json.loads((demo / "truth.json").read_text())
    for key in ("d_x_mm", "d_y_mm", "delta_z_deg"):
        assert abs(result["parameters"][key] - truth[key]) < 4 * result["std"][key], key
    assert result["stages"]["edges"]["n_observations"] == 16


def test_plan_within_a_time_budget(demo, capsys):
    import re

    assert main(["plan", "--setup", str(demo / "setup.toml"), "--time-budget", "3", "--quiet"]) == 0
    printed = capsys.readouterr().out
    knots = int(re.search(r"time budget 3 min for stage 1: (\d+) knots", printed).group(1))
    minutes, planned = re.search(r"stage 1 time: the plan ([\d.]+) min \((\d+) knots\)", printed).groups()
    assert float(minutes) <= 3.0 and int(planned) == knots < 100
