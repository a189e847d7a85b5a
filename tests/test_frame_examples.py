"""The xArm 7 example projects of ``examples/xarm7/``: declared frames and observers, end to end.

``generate_data.py`` (plain Pinocchio, not delta-pin) writes the data of the four set-ups into a
temporary folder with the errors it put in (``truth.json``); ``delta-calib calibrate`` on each
project must find every identified key within 4.5 std of that truth, and the noise it estimates
near the generator's. Left free, the joint offsets the projects hold are exactly what the fit
says the data cannot separate (the gauges the projects' comments and docs name). ``select``
prefers the offsets to the classic hand-eye model (placements only), and the calibrated URDF of
the hand-eye project holds the camera and the board where the fit put them.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import robots_share_path
from identification.cli import main

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "examples" / "xarm7"
PROJECTS = ("marker", "two_trackers", "hand_eye", "head_camera")


@pytest.fixture(scope="module")
def generator():
    share = robots_share_path()
    if share is None or not (share / "example-robot-data/robots/xarm_description/urdf/xarm7.urdf").is_file():
        from conftest import missing

        missing("the xArm 7 of example-robot-data is not installed (pip install example-robot-data)")
    spec = importlib.util.spec_from_file_location("xarm7_generate_data", FOLDER / "generate_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def example(tmp_path_factory, generator) -> Path:
    folder = tmp_path_factory.mktemp("xarm7")
    for project in PROJECTS:
        shutil.copyfile(FOLDER / f"{project}.toml", folder / f"{project}.toml")
    # the documented command, from a folder that is not the script's
    subprocess.run([sys.executable, str(FOLDER / "generate_data.py"), "--seed", "1", "--out", str(folder)],
                   check=True, capture_output=True, cwd=folder)
    return folder


def _calibrate(project: Path, out: Path, *flags: str) -> dict:
    assert main(["calibrate", str(project), "--quiet", "--json", str(out), *flags]) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("project", PROJECTS)
def test_each_example_recovers_its_truth_within_its_std(example, generator, tmp_path, project):
    result = _calibrate(example / f"{project}.toml", tmp_path / "result.json")
    truth = json.loads((example / "truth.json").read_text())
    assert result["identified"]
    for key in result["identified"]:
        error = result["parameters"][key] - truth[key]
        assert abs(error) <= 4.5 * result["std"][key], (key, result["parameters"][key], truth[key], result["std"][key])
    for name, entry in result["noise"].items():
        for unit in ("mm", "deg"):
            if f"estimated_{unit}" in entry:
                assert entry[f"estimated_{unit}"] == pytest.approx(generator.NOISE[f"{name}_{unit}"], rel=0.25)
    stated = [e for e in result["noise"].values() if e.get("stated_mm") is not None]
    assert not result.get("misfit")
    if len(stated) == len(result["noise"]):
        assert result["noise_known"] and 1e-3 < result["chi_square_p"] < 0.999


#: What each set-up cannot separate, with every offset left free and listed last (so that the fit
#: drops an offset rather than a placement key): the first joint's for a world-fixed instrument or
#: a base in the instrument's frame, the last joint's for a marker or a camera on the flange, and
#: for the camera on link2 also joint 3 (the first joint after its link) and joints 1 and 2 (they
#: move the camera and the marker together).
GAUGES = {
    "marker": ({"joint1_off_deg", "joint7_off_deg"},
               '["base", "marker_px_mm", "marker_py_mm", "marker_pz_mm", "offsets"]'),
    "two_trackers": ({"joint1_off_deg", "joint7_off_deg", "smr_rx_deg", "smr_ry_deg", "smr_rz_deg"},
                     '["frames", "offsets"]'),
    "hand_eye": ({"joint1_off_deg", "joint7_off_deg"}, '["frames", "offsets"]'),
    "head_camera": ({"joint1_off_deg", "joint2_off_deg", "joint3_off_deg", "joint7_off_deg"},
                    '["frames", "offsets"]'),
}


@pytest.mark.parametrize("project", PROJECTS)
def test_the_offsets_held_are_the_gauges_the_fit_names(example, tmp_path, capsys, project):
    expected, identify = GAUGES[project]
    text = (example / f"{project}.toml").read_text()
    text, count = re.subn(r"^identify = \[.*?\]$", f"identify = {identify}", text, flags=re.S | re.M)
    text = re.sub(r"^(known|candidates) = .*$", "", text, flags=re.M)
    assert count == 1
    free = example / f"free_{project}.toml"
    free.write_text(text)
    assert main(["calibrate", str(free), "--quiet"]) == 3  # without leave to drop: refused, naming them
    refusal = capsys.readouterr().err
    assert all(key in refusal for key in expected), refusal
    result = _calibrate(free, tmp_path / "free.json", "--drop-unobservable")
    assert {d["key"] for d in result["dropped"]} == expected


def test_select_prefers_the_offsets_to_the_placements_alone(example, tmp_path, capsys):
    out = tmp_path / "selection.json"
    assert main(["select", str(example / "hand_eye.toml"), "--quiet", "--json", str(out)]) == 0
    selection = json.loads(out.read_text())["selection"]
    scores = {c["name"]: c for c in selection["candidates"]}
    assert set(scores) == {"identify", "placements_only"} and selection["recommended"] == "identify"
    # joint offsets of 0.15-0.3 deg move the camera by far more than the 0.2 mm noise
    assert scores["placements_only"]["cv_rms_mm"] > 1.5 * scores["identify"]["cv_rms_mm"]
    assert "recommended: identify" in capsys.readouterr().out


def test_calibrated_urdf_holds_the_camera_and_the_board_where_the_fit_put_them(example, generator, tmp_path):
    from delta_pin import load_robot_file, to_si
    from identification.project import load_project

    out, urdf = tmp_path / "result.json", tmp_path / "calibrated.urdf"
    result = _calibrate(example / "hand_eye.toml", out, "--urdf", str(urdf))
    written = load_robot_file(urdf, free_flyer=False)
    data = written.model.createData()
    kinematics = load_project(example / "hand_eye.toml").kinematics()
    kinematics.set_parameters(to_si(result["parameters"]))
    joints = [written.model.joints[written.model.getJointId(f"joint{k}")].idx_q for k in range(1, 8)]
    rows = np.radians(np.loadtxt(example / "hand_eye.csv", delimiter=",", skiprows=1)[:5, :7])
    for q in rows:
        full = pin.neutral(written.model)
        full[joints] = q
        pin.framesForwardKinematics(written.model, data, full)
        kinematics.solve(q)
        for frame in ("camera", "board", "link_eef"):
            got = data.oMf[written.model.getFrameId(frame, pin.FrameType.BODY)]
            expected = kinematics.frame_placement(frame)
            np.testing.assert_allclose(got.translation, expected.translation, atol=1e-9)
            np.testing.assert_allclose(got.rotation, expected.rotation, atol=1e-9)
    # and the camera there is the true one (the generator's composition of truth.json's keys) to
    # the fit's precision, about 0.1 mm and 0.02 deg
    truth = json.loads((example / "truth.json").read_text())
    error = ([truth[f"camera_p{a}_mm"] for a in "xyz"], [truth[f"camera_r{a}_deg"] for a in "xyz"])
    parent, position_mm, rpy_deg = generator.FRAMES["camera"]
    true_camera = generator.with_error(position_mm, rpy_deg, *error)
    eef = data.oMf[written.model.getFrameId(parent, pin.FrameType.BODY)]
    camera = eef.actInv(data.oMf[written.model.getFrameId("camera", pin.FrameType.BODY)])
    assert np.linalg.norm(camera.translation - true_camera.translation) < 1e-3
    assert math.degrees(np.linalg.norm(pin.log3(camera.rotation.T @ true_camera.rotation))) < 0.2


@pytest.mark.parametrize("page, project", [("marker.md", "marker"), ("two_instruments.md", "two_trackers"),
                                           ("hand_eye.md", "hand_eye"), ("head_camera.md", "head_camera")])
def test_each_case_page_quotes_its_project_as_it_is(page, project):
    def lines(text: str) -> list[str]:
        return [re.sub(r"\s+#.*$", "", line).rstrip() for line in text.splitlines() if line.strip()
                and not line.lstrip().startswith("#")]

    text = (ROOT / "docs" / page).read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert blocks, page
    own = set(lines((FOLDER / f"{project}.toml").read_text()))
    quoted = [line for block in blocks for line in lines(block)]
    assert not [line for line in quoted if line not in own], page
    assert "python generate_data.py" in text and f"delta-calib calibrate {project}.toml" in text
