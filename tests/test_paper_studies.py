"""The paper's studies against independent references: each summary's Monte Carlo spread
against its Cramer-Rao bound (within the Monte Carlo error), closed forms written here for
the first-order model's bias, the sensor's spot offset and the tables' noise."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from delta_pin import to_si
from identification.delta4.cramer_rao import plane_stage_bound, with_grid
from identification.delta4.noise_models import NoiseModel
from identification.delta4.setup import paper_setup, section6_setup
from identification.delta4.studies import edge_sensor_location, noise_readings
from identification.delta4.studies.runner import PAPER_TRUTH_MM_DEG, run_study

TRIALS = 12
#: A ratio of a std from n draws to the true std has a relative error 1 / sqrt(2 (n - 1)):
#: 4 of those either side, once per checked row.
TOLERANCE = 4.0 / math.sqrt(2.0 * (TRIALS - 1))


def _csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _small(setup):
    # 30 readings a visit as in the paper: with a handful, the paper's 1/s weights (s each visit's
    # sample std) scatter enough to spread the estimates beyond the bound
    return with_grid(setup, knots=(4, 4), samples=30)


def _ratio_line(summary: str) -> str:
    return next(line for line in summary.splitlines() if "Monte Carlo std / " in line)


def test_section6_setting_is_the_papers_and_its_readings_leave_the_lb12_range():
    setup = section6_setup()
    assert setup.grid.height == pytest.approx(-0.53)
    # the sensor 90 mm below the plate: a 30 mm stand-off, the LB-12's near end
    assert setup.grid.height + setup.sensor_offset[2] - setup.plane_height == pytest.approx(0.03)
    assert paper_setup().grid.height == pytest.approx(-0.52)


def test_edge_sensor_location_summary_against_its_bound_and_the_spot_offset(tmp_path, monkeypatch):
    monkeypatch.setattr(edge_sensor_location, "EDGE_SENSOR_ERRORS", (("sensor_d_x_mm", (1.0,)),))
    monkeypatch.setattr(edge_sensor_location, "EDGE_MODES", edge_sensor_location.EDGE_MODES[:2])
    run_study("edge-sensor-location", section6_setup(), tmp_path, trials=TRIALS, workers=2)
    summary = (tmp_path / "summary.txt").read_text()
    assert "section 6d" in summary and "Monte Carlo std / Cramer-Rao bound" in _ratio_line(summary)
    rows = _csv(tmp_path / "edge-sensor-location.csv")
    for row in rows:
        assert abs(float(row["std"]) / float(row["crb_std"]) - 1.0) < TOLERANCE, row
    # theta4 alone: the plate is at rim - R e when the spot (1 mm off axis) crosses the rim, so the
    # fit reads a base shift of +R e, R the base's yaw (-1 deg): (cos, sin)(-1 deg) mm
    alone = {r["parameter"]: float(r["noise_free_shift"]) for r in rows if r["theta4_mode"] == "theta4"}
    yaw = math.radians(PAPER_TRUTH_MM_DEG["delta_z_deg"])
    assert alone["d_x_mm"] == pytest.approx(math.cos(yaw), abs=2e-3)
    assert alone["d_y_mm"] == pytest.approx(math.sin(yaw), abs=2e-3)
    pair = {r["parameter"]: float(r["noise_free_shift"]) for r in rows if r["theta4_mode"] == "theta4+pi"}
    assert max(abs(v) for v in pair.values()) < 0.05      # cancelled to first order


def test_noise_readings_summary_against_its_bound_and_per_distance_is_sqrt_2k_times_per_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(noise_readings, "GRID_SIDES", (4,))
    monkeypatch.setattr(noise_readings, "NOISE_LEVELS_MM", (0.3,))
    monkeypatch.setattr(noise_readings, "_single_runs", lambda per_trial: {
        (r, k): (0.0, 0.0, 0) for r in noise_readings.READINGS for k in PAPER_TRUTH_MM_DEG})
    setup = _small(section6_setup())
    run_study("noise-readings", setup, tmp_path, trials=TRIALS, workers=2)
    summary = (tmp_path / "summary.txt").read_text()
    assert "section 6b" in summary and "Fig. 6" in summary
    rows = _csv(tmp_path / "noise-readings.csv")
    for row in rows:
        assert abs(float(row["std_over_crb"]) - 1.0) < TOLERANCE, row
    # the same knots: per reading, d_i averages 2 visits x K = 30 readings, so per distance its
    # variance is 60 times more and every bound sqrt(60) times
    bound = {(r["reading"], r["parameter"]): float(r["crb_std"]) for r in rows if r["sweep"] == "noise"}
    for key in ("delta_x_deg", "theta1_off_deg"):
        assert bound[("per distance", key)] / bound[("per reading", key)] == pytest.approx(math.sqrt(60.0), rel=1e-6)
    # and the per-reading bound is the one of 0.3 mm uniform on each of the 4 readings
    direct = plane_stage_bound(setup, to_si({k: v for k, v in PAPER_TRUTH_MM_DEG.items()}), NoiseModel(3e-4))
    assert bound[("per reading", "delta_x_deg")] == pytest.approx(direct.std["delta_x_deg"], rel=1e-3)


def test_reference_campaign_summary_against_its_bound_and_the_offsets_it_leaves(tmp_path):
    from identification.delta4.studies.reference_campaign_study import REFERENCE_OFFSETS

    setup = with_grid(paper_setup(), knots=(5, 5), samples=4)
    run_study("reference-campaign", setup, tmp_path, trials=TRIALS, workers=2)
    assert "section 7c" in (tmp_path / "summary.txt").read_text()
    rows = {(r["mode"], r["parameter"]): r for r in _csv(tmp_path / "reference-campaign.csv")}
    for key in ("delta_x_deg", "delta_y_deg", "d_z_mm", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg"):
        row = rows[("registered", key)]
        assert abs(float(row["std"]) / float(row["crb_std"]) - 1.0) < TOLERANCE, row
        assert abs(float(row["noise_free_error"])) < 1e-6
    for key, value in REFERENCE_OFFSETS.items():
        assert float(rows[("targets only", key)]["noise_free_error"]) == pytest.approx(value, abs=1e-6)


def test_first_order_bias_of_d_z_for_one_tilt_matches_the_dropped_cosine():
    from identification.delta4.studies.first_order_study import first_order_trial, study_setup

    setup = paper_setup()
    tilt = math.radians(2.0)
    errors = first_order_trial(study_setup(setup), {"delta_x_deg": 2.0})
    # The first-order model takes the base rotation's diagonal as 1 and the ray's length as the
    # height difference. The exact chain from the base to the plane, 650 mm long (base at 0,
    # plane at -650 mm), is shortened by the tilt to 650 cos(tilt): the first-order fit makes up
    # for it with d_z = 650 (1 - cos tilt) ~ 650 tilt^2 / 2 mm (0.396 mm at 2 deg).
    expected = (setup.base_position[2] - setup.plane_height) * 1e3 * (1.0 - math.cos(tilt))
    assert errors["first_order"]["d_z_mm"] == pytest.approx(expected, rel=0.03)
    assert abs(errors["exact"]["d_z_mm"]) < 1e-6


def test_table_noise_per_key_is_the_scatter_over_the_bound():
    from identification.delta4.studies.runner import PAPER_TABLE_1, TABLE_1_KEYS
    from identification.delta4.studies.table_analysis import table_noise

    setup = paper_setup()
    noise = table_noise(setup, "1")
    errors = np.array([[i - n for i, n in zip(row[2], row[1])] for row in PAPER_TABLE_1])
    key = "theta3_off_deg"
    column = errors[:, TABLE_1_KEYS.index(key)]
    assert noise["mean"][key] == pytest.approx(0.19125, abs=1e-9)      # 1.53 / 8
    units = []
    for m, nominal, _ in PAPER_TABLE_1:
        n = int(round(math.sqrt(m)))
        truth = to_si(dict(zip(TABLE_1_KEYS, map(float, nominal))))
        units.append(plane_stage_bound(with_grid(setup, knots=(n, n)), truth, NoiseModel(1e-3)).std[key])
    expected = math.sqrt(np.sum(((column - column.mean()) / np.array(units)) ** 2) / (len(column) - 1))
    assert noise["per_key"][key] == pytest.approx(expected, rel=1e-9)


def test_a_sensor_gain_moves_d_z_by_the_gain_times_the_stand_off():
    from identification.delta4.studies.table_analysis import FixedSensorState, table_row_trial

    setup = with_grid(paper_setup(), knots=(5, 5), samples=1)
    gain = 0.005
    plain = table_row_trial(setup, {}, NoiseModel(), None, (0, 0, 0))
    gained = table_row_trial(setup, {}, FixedSensorState(gain_value=gain), None, (0, 0, 0))
    # every reading (1 + g) t0, t0 the 40 mm stand-off: the sensor seems g t0 further from the
    # fixed plane, i.e. the base g t0 higher, d_z = +g t0 (the readings' spread, 2 mm here, only
    # scales the tilts and offsets by 1 + g: they are 0)
    stand_off_mm = (setup.grid.height + setup.sensor_offset[2] - setup.plane_height) * 1e3
    assert gained["d_z_mm"] - plain["d_z_mm"] == pytest.approx(gain * stand_off_mm, rel=1e-3)
    assert abs(gained["theta3_off_deg"] - plain["theta3_off_deg"]) < 1e-6


def test_noise_study_summary_names_fig6_and_its_spread_is_the_bound(tmp_path, monkeypatch):
    from identification.delta4.studies import runner

    monkeypatch.setattr(runner, "_PLANE_NOISE_MM", (0.3,))
    monkeypatch.setattr(runner, "_JOINT_NOISE_DEG", (0.2,))
    run_study("noise", _small(section6_setup()), tmp_path, trials=TRIALS, workers=2)
    summary = (tmp_path / "summary.txt").read_text()
    assert "Fig. 6" in summary and "section 6d" in summary
    for row in _csv(tmp_path / "noise.csv"):
        assert abs(float(row["std"]) / float(row["crb_std"]) - 1.0) < TOLERANCE, row


def test_sensor_study_summary_names_its_sections_and_its_spread_is_the_prediction(tmp_path, monkeypatch):
    from identification.delta4.studies import sensor_studies

    setup = _small(paper_setup())
    truth = dict(sensor_studies.SENSOR_STUDY_TRUTH)

    def points(_setup):
        return [("surface", s_um, setup, truth, NoiseModel.lb12(1e-4, surface=s_um * 1e-6)) for s_um in (0.0, 10.0)]

    monkeypatch.setattr(sensor_studies, "_points", points)
    run_study("sensor", setup, tmp_path, trials=TRIALS, workers=2)
    summary = (tmp_path / "summary.txt").read_text()
    assert "sections 6c" in summary and "7a" in summary
    for row in _csv(tmp_path / "sensor_study.csv"):
        # the prediction: the bound with the surface state as per-knot noise and the gain in d_z
        assert abs(float(row["std"]) / float(row["predicted_std"]) - 1.0) < TOLERANCE, row


def test_every_study_names_its_paper_item_and_is_documented():
    from pathlib import Path

    from identification.delta4.studies.paper_page import PAPER_STUDIES
    from identification.delta4.studies.runner import PAPER_ITEMS, STUDIES

    assert set(PAPER_ITEMS) == set(STUDIES)
    docs = Path(__file__).resolve().parents[1] / "docs"
    table = (docs / "command_line.md").read_text()
    for name in STUDIES:
        assert f"| `{name}` |" in table, name
    # the page runs every study but the two its own sweeps contain (grid-size: noise-readings)
    assert {name for name, _ in PAPER_STUDIES} == set(STUDIES) - {"paper", "grid-size"}


def test_grid_size_summary_names_section_6b_and_its_spread_is_the_bound(tmp_path, monkeypatch):
    from identification.delta4.studies import runner

    monkeypatch.setattr(runner, "_GRID_SIDES", (3, 4))
    run_study("grid-size", _small(section6_setup()), tmp_path, trials=TRIALS, workers=2)
    assert "section 6b" in (tmp_path / "summary.txt").read_text()
    for row in _csv(tmp_path / "grid-size.csv"):
        assert abs(float(row["std_over_crb"]) - 1.0) < TOLERANCE, row


def test_sensor_location_summary_names_fig5_and_its_spread_is_the_bound(tmp_path, monkeypatch):
    from identification.delta4.studies import runner

    monkeypatch.setattr(runner, "_SENSOR_ERRORS", (("sensor_d_x_mm", (0.0, 5.0)), ("sensor_delta_x_deg", (0.0,)),
                                                   ("sensor_d_z_mm", (0.0,))))
    run_study("sensor-location", _small(section6_setup()), tmp_path, trials=TRIALS, workers=2)
    assert "Fig. 5" in (tmp_path / "summary.txt").read_text()
    for row in _csv(tmp_path / "sensor-location.csv"):
        if row["error_key"] == "sensor_d_x_mm" and float(row["error_value"]) == 5.0 and row["theta4_mode"] == "theta4+pi":
            continue    # the paper's 1/s weights spoil the cancellation there (the summary's inflation line)
        assert abs(float(row["std"]) / float(row["crb_std"]) - 1.0) < TOLERANCE, row
