"""Model selection: the one-standard-error rule, and what cross-validation over poses recommends on
simulated arms whose true errors are known (offsets only, or every joint's placement too).

The reference is the simulation's truth: with offsets alone true, the full geometric model only
fits the noise and must lose on held-out poses; with placement errors far above the noise, the
offsets alone cannot predict and the full model must win.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import example_with_data
from delta_pin import ClosedChainKinematics, robot_parameters, to_si
from delta_pin.calibration_parameters import expand_keys
from identification.errors import SetupError
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.project_file import CalibrationProject, ModelCandidate
from identification.project.selection import default_folds, one_standard_error, select_model

OFFSETS = {"d_z_mm": 0.5, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3,
           "wrist_1_joint_off_deg": 0.25, "wrist_2_joint_off_deg": 0.15}
OFFSET_ITEMS = ("base", "offsets")
FULL_ITEMS = ("base", "offsets", "geometry")


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


def _project(robot, truth, poses, noise_mm, seed, identify, candidates):
    """A project of one tracker marker on the tool, read at random poses under ``truth``."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (poses, 6))
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=noise_mm)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, tuple(truth)))
    kinematics.set_parameters(to_si(truth))
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(marker.reading(kinematics, np.zeros(3)))
    observed = np.array(clean) + rng.normal(0.0, noise_mm * 1e-3, (poses, 3))
    data = MeasurementData(marker, q, observed, "tracker.csv", tuple(range(2, 2 + poses)), None)
    return CalibrationProject(
        "calibration.toml", robot, (0.0, 0.0, 0.0), expand_keys(robot, identify), {}, {}, {}, (data,),
        candidates=tuple(ModelCandidate(name, items, expand_keys(robot, items)) for name, items in candidates.items()),
        identify_items=tuple(identify),
    )


def test_one_standard_error_rule_on_a_constructed_table():
    # best is 2 (rms 1.00 +- 0.10): 1 (1.08, fewer parameters) is within one se, 0 (1.2) is not
    assert one_standard_error([5, 10, 30], [1.2, 1.08, 1.0], [0.05, 0.05, 0.1]) == 1
    # the se is the best one's, not the candidate's own: 1.15 is outside 1.0 + 0.1 despite its own se of 1
    assert one_standard_error([5, 10, 30], [1.15, 1.3, 1.0], [1.0, 0.05, 0.1]) == 2
    # exactly on the edge counts as within
    assert one_standard_error([3, 30], [1.1, 1.0], [0.5, 0.1]) == 0
    # equal parameter counts: the lower rms
    assert one_standard_error([10, 10, 30], [1.05, 1.02, 1.0], [0.1, 0.1, 0.1]) == 1
    # a candidate whose folds failed is never chosen
    assert one_standard_error([3, 30], [math.nan, 1.0], [math.nan, 0.1]) == 1


def test_default_folds_are_five_or_leave_one_out_below_twenty_poses():
    assert [default_folds(n) for n in (2, 19, 20, 300)] == [2, 19, 5, 5]


@pytest.mark.slow
def test_offsets_only_truth_recommends_offsets_over_the_full_model(ur5):
    chosen = []
    for seed in range(10):
        project = _project(ur5, OFFSETS, 30, 0.5, seed, FULL_ITEMS, {"offsets": OFFSET_ITEMS})
        selection = select_model(project)
        assert selection.folds == 5 and selection.poses == 30
        full, offsets = selection.candidates
        assert (full.name, offsets.name) == ("identify", "offsets")
        assert full.fit_rms_mm < offsets.fit_rms_mm  # the richer model always fits better
        # a win by forfeit (a fold of the full model that did not converge) does not count
        chosen.append(selection.recommended if math.isfinite(full.cv_rms_mm) else "forfeit")
    assert chosen.count("offsets") >= 9, chosen


def test_placement_errors_recommend_the_full_model(ur5):
    rng = np.random.default_rng(7)
    geometry = {k: (1.0 if k.endswith("_mm") else 0.1) * rng.choice([-1.0, 1.0]) for k in expand_keys(ur5, ["geometry"])}
    project = _project(ur5, {**OFFSETS, **geometry}, 100, 0.5, 1, OFFSET_ITEMS, {"full": FULL_ITEMS})
    selection = select_model(project)
    assert selection.recommended == "full"
    own, full = selection.candidates
    assert full.n_parameters > own.n_parameters
    # the full model predicts to the noise; offsets alone cannot (placement errors of 1 mm)
    assert full.cv_rms_mm < 0.7 < 2.0 < own.cv_rms_mm
    table = selection.to_dict()
    assert table["recommended"] == "full" and table["folds"] == 5
    assert [set(c) >= {"name", "identify", "n_parameters", "fit_rms_mm", "cv_rms_mm", "cv_se_mm"}
            for c in table["candidates"]] == [True, True]
    assert table["candidates"][1]["identify"] == list(FULL_ITEMS)


def test_folds_outside_two_to_the_poses_and_no_candidates_are_refused(ur5):
    project = _project(ur5, OFFSETS, 12, 0.5, 0, OFFSET_ITEMS, {"full": FULL_ITEMS})
    for folds in (1, 13):
        with pytest.raises(SetupError, match=f"--folds {folds}: must be between 2 and the number of poses \\(12\\)"):
            select_model(project, folds)
    bare = _project(ur5, OFFSETS, 12, 0.5, 0, OFFSET_ITEMS, {})
    with pytest.raises(SetupError, match="parameters.candidates: none declared"):
        select_model(bare)


def test_a_candidate_equal_to_identify_is_fitted_once_and_scored_alike(ur5):
    project = _project(ur5, OFFSETS, 12, 0.5, 0, OFFSET_ITEMS, {"same": OFFSET_ITEMS, "full": FULL_ITEMS})
    calls = []
    selection = select_model(project, progress=lambda name, done, steps: calls.append((name, done, steps)))
    assert selection.folds == 12  # leave-one-out below 20 poses
    own, same, _ = selection.candidates
    assert own.cv_rms_mm == same.cv_rms_mm and same.name == "same"
    assert calls[-1][1:] == (26, 26)  # two distinct key sets, 1 + 12 fits each


# ---- the project file and the command line --------------------------------------------------------


@pytest.fixture(scope="module")
def tracker(tmp_path_factory, ur5_urdf):
    """The UR5 tracker example's data (50 poses, offsets and two placement errors true, 0.01 mm)."""
    return example_with_data("ur5", tmp_path_factory.mktemp("selection") / "ur5")


def _write(folder, candidates: str, name: str = "select.toml"):
    text = (folder / "tracker.toml").read_text()
    text = text.replace('wrist_1_joint_py_mm"]', 'wrist_1_joint_py_mm"]\n' + candidates)
    path = folder / name
    path.write_text(text)
    return path


def test_select_prints_the_table_and_writes_the_selection(tracker, capsys):
    import json

    from identification.cli import main

    project = _write(tracker, 'candidates = { offsets = ["base", "offsets"] }')
    out = tracker / "selection.json"
    assert main(["select", str(project), "--quiet", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "* identify" in printed and "  offsets" in printed and "recommended: identify" in printed
    selection = json.loads(out.read_text())["selection"]
    assert selection["folds"] == 5 and selection["recommended"] == "identify"
    own, offsets = selection["candidates"]
    # the two placement errors are true (0.13 mm and more): offsets alone predict far worse than the noise
    assert offsets["cv_rms_mm"] > 10 * own["cv_rms_mm"] and own["cv_rms_mm"] < 0.02
    assert (own["n_parameters"], offsets["n_parameters"]) == (13, 11)  # the pan offset dropped, as calibrate does


def test_calibrate_select_calibrates_the_recommended_candidate_and_reports_the_table(tracker, capsys):
    import json

    from identification.cli import main

    project = _write(tracker, 'candidates = { offsets = ["base", "offsets"] }')
    result, report = tracker / "result.json", tracker / "report.html"
    assert main(["calibrate", str(project), "--select", "--quiet", "--json", str(result), "--report", str(report)]) == 0
    data = json.loads(result.read_text())
    assert data["selection"]["recommended"] == "identify"
    assert "elbow_joint_pz_mm" in data["identified"] and "shoulder_pan_joint_off_deg" not in data["identified"]
    page = report.read_text()
    assert "id='selection-table'" in page and "identify (recommended)" in page
    assert "calibrating identify" in capsys.readouterr().out


@pytest.mark.parametrize("candidates, message", [
    ('candidates = { wide = ["base", "no_such_joint_off_deg"] }', "parameters.candidates.wide: .*no_such_joint"),
    ('candidates = { none = [] }', "parameters.candidates.none: must be a non-empty list of keys and groups"),
    ('candidates = { framed = ["base", "frames"] }',
     "parameters.candidates.framed: group 'frames' has no keys on robot"),
    ('candidates = { identify = ["base"] }', "the name 'identify' is the project's own identify"),
    ('candidates = ["base"]', "parameters.candidates: must be a table"),
])
def test_bad_candidates_are_refused_naming_the_candidate(tracker, capsys, candidates, message):
    import re

    from identification.cli import main

    project = _write(tracker, candidates, "bad.toml")
    assert main(["select", str(project), "--quiet"]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_unknown_key_lists_the_valid_keys(tracker):
    from identification.project.project_file import load_project

    project = _write(tracker, 'candidates = { wide = ["base", "no_such_joint_off_deg"] }', "bad.toml")
    with pytest.raises(SetupError, match="parameters.candidates.wide") as caught:
        load_project(project)
    assert "unknown parameter key 'no_such_joint_off_deg'" in str(caught.value)
    assert str(caught.value).endswith("base, offsets, geometry, frames, compliance")  # the valid keys and groups


@pytest.mark.parametrize("folds, status, message", [
    ("1", 2, "argument --folds: 1 is out of range"),
    ("51", 2, "--folds 51: must be between 2 and the number of poses \\(50\\)"),
])
def test_folds_out_of_range_exit_2(tracker, capsys, folds, status, message):
    import re

    from identification.cli import main

    project = _write(tracker, 'candidates = { offsets = ["base", "offsets"] }')
    if folds == "1":
        with pytest.raises(SystemExit) as caught:
            main(["select", str(project), "--folds", folds, "--quiet"])
        assert caught.value.code == status
    else:
        assert main(["select", str(project), "--folds", folds, "--quiet"]) == status
    assert re.search(message, capsys.readouterr().err)


def test_select_never_writes_over_an_input(tracker, capsys):
    from identification.cli import main

    project = _write(tracker, 'candidates = { offsets = ["base", "offsets"] }')
    before = (tracker / "tracker.csv").read_bytes()
    assert main(["select", str(project), "--quiet", "--json", str(tracker / "tracker.csv")]) == 2
    assert "--json" in capsys.readouterr().err
    assert (tracker / "tracker.csv").read_bytes() == before


def test_resolve_of_a_selected_calibration_selects_again_and_finds_it_unchanged(tracker, capsys):
    from identification.cli import main

    project = _write(tracker, 'candidates = { offsets = ["base", "offsets"] }')
    result = tracker / "selected.json"
    assert main(["calibrate", str(project), "--select", "--quiet", "--json", str(result)]) == 0
    capsys.readouterr()
    assert main(["resolve", str(result), "--quiet"]) == 0
    assert "unchanged: all" in capsys.readouterr().out
