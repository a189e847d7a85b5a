"""Set-up values the identified keys absorb, named; against the refit itself and closed forms.

- The UR5 probe example (data from plain Pinocchio): its table stated 20 mm higher than it is.
  The fit takes it into ``d_z_mm`` and the residuals stay at the noise; the warning names the
  plane and ``d_z_mm`` with the shift a plane height error causes (-1 mm per mm of true minus
  stated height, from the geometry: the tip's height above the plane is ``z_tip + d_z - h``), and
  the actual refit moves ``d_z_mm`` by that shift times the error. ``--strict`` exits 3 on it.
- A tracker of the xArm 7 fixed to the world, its placement guessed 3, -2, 1 mm off: with the base
  identified the base takes it (named, shifts -1 per mm, as a rigid move of the instrument is the
  opposite move of the robot), and the refit's base moves by exactly that; with the base known the
  error is not absorbed, no warning, and the misfit test rejects the fit instead.
"""

from __future__ import annotations

import json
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
XARM = "example-robot-data/robots/xarm_description/urdf/xarm7.urdf"


@pytest.fixture(scope="module")
def ur5_example(tmp_path_factory, ur5_urdf) -> Path:
    folder = tmp_path_factory.mktemp("absorption") / "ur5"
    shutil.copytree(ROOT / "examples" / "ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True,
                   capture_output=True)
    return folder


def _calibrate(project: Path, *flags: str) -> tuple[int, dict | None]:
    out = project.parent / f"{project.stem}.json"
    status = main(["calibrate", str(project), "--quiet", "--json", str(out), *flags])
    return status, json.loads(out.read_text()) if out.exists() else None


def test_a_table_stated_20_mm_off_is_named_with_the_shift_the_refit_shows(ur5_example, capsys):
    status, right = _calibrate(ur5_example / "probe.toml")
    assert status == 0
    wrong = ur5_example / "wrong_table.toml"
    wrong.write_text((ur5_example / "probe.toml").read_text().replace(
        "plane_point_mm = [0.0, 0.0, -200.0]", "plane_point_mm = [0.0, 0.0, -180.0]"))
    status, result = _calibrate(wrong)
    assert status == 0
    (named,) = [a for a in result["absorbed"] if a["value"] == "plane_point_mm along the normal"]
    assert list(named["shifts"])[0] == "d_z_mm" and named["shifts"]["d_z_mm"] == pytest.approx(-1.0, abs=1e-6)
    assert named["leftover"] < 1e-6
    # the fit absorbed it: the residuals are the noise, the misfit test is silent ...
    assert not result["misfit"]
    assert result["residuals"][0]["after"]["rms_mm"] < 2 * 0.005
    # ... and d_z_mm moved by the predicted shift times the error (true minus stated: -200 - -180 mm)
    moved = result["parameters"]["d_z_mm"] - right["parameters"]["d_z_mm"]
    assert moved == pytest.approx(named["shifts"]["d_z_mm"] * -20.0, abs=1e-3)
    assert "plane_point_mm along the normal and d_z_mm cannot be told apart" in capsys.readouterr().out
    status, _ = _calibrate(wrong, "--strict")
    assert status == 3
    assert re.search(r"--strict: .*cannot be told apart", capsys.readouterr().err)


def _xarm() -> Path:
    share = robots_share_path()
    if share is None or not (share / XARM).is_file():
        from conftest import missing

        missing(f"{XARM} not found (pip install example-robot-data)")
    return share / XARM


def _tracker_project(folder: Path, identify: list[str], known: str) -> Path:
    """A marker on the xArm's flange read by a world-fixed tracker whose true placement is 3, -2, 1 mm
    from the stated one (plain Pinocchio), 0.01 mm noise."""
    urdf = _xarm()
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    eef = model.getFrameId("link_eef")
    marker = np.array([0.03, 0.01, 0.05])
    tracker_true = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.pi), np.array([1.503, -0.002, 0.501]))
    rng = np.random.default_rng(4)
    joints = [f"joint{k}" for k in range(1, 8)]
    lines = [",".join([f"{j}_deg" for j in joints] + ["x_mm", "y_mm", "z_mm"])]
    for _ in range(40):
        q = rng.uniform(-2.0, 2.0, 7)
        pin.framesForwardKinematics(model, data, q)
        seen = tracker_true.actInv(data.oMf[eef].act(marker)) * 1e3 + rng.normal(0.0, 0.01, 3)
        lines.append(",".join(repr(float(v)) for v in (*np.degrees(q), *seen)))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tracker.csv").write_text("\n".join(lines) + "\n")
    project = folder / "calibration.toml"
    project.write_text(
        f'[robot]\nmodel = "{urdf}"\n\n[[frames]]\nname = "tracker"\nparent = "world"\n'
        "position_mm = [1500.0, 0.0, 500.0]\nrpy_deg = [0.0, 0.0, 180.0]\n\n"
        f"[parameters]\nidentify = {json.dumps(identify)}\n{known}\n\n"
        '[[measurements]]\nname = "tracker"\ntype = "point"\nframe = "link_eef"\nobserver = "tracker"\n'
        'point_mm = [30.0, 10.0, 50.0]\ndata = "tracker.csv"\nnoise_mm = 0.01\n'
    )
    return project


def test_a_tracker_placed_wrong_is_taken_by_the_base_and_named(tmp_path):
    project = _tracker_project(tmp_path / "base", ["base", "joint2_off_deg", "joint3_off_deg"], "")
    status, result = _calibrate(project)
    assert status == 0
    named = {a["value"]: a for a in result["absorbed"]}
    # the instrument truly 1 mm further along the world's x than stated (its placement keys are in
    # its parent's frame, the world) sees the robot 1 mm nearer: the base comes out -1 mm along x
    for key, base in (("tracker_px_mm", "d_x_mm"), ("tracker_py_mm", "d_y_mm"), ("tracker_pz_mm", "d_z_mm")):
        assert key in named, (key, list(named))
        assert named[key]["shifts"][base] == pytest.approx(-1.0, abs=1e-6)
    # the refit's base is the tracker's error, as a rigid move of the whole cell
    assert result["parameters"]["d_x_mm"] == pytest.approx(-3.0, abs=0.02)
    assert result["parameters"]["d_y_mm"] == pytest.approx(2.0, abs=0.02)
    assert result["parameters"]["d_z_mm"] == pytest.approx(-1.0, abs=0.02)
    assert not result["misfit"]
    # with the base known, nothing takes the error: no warning, and the misfit test sees it
    project = _tracker_project(tmp_path / "known", ["joint2_off_deg", "joint3_off_deg"], "")
    status, result = _calibrate(project)
    assert status == 0
    assert not [a for a in result["absorbed"] if a["value"].startswith("tracker_p")]
    assert result["misfit"]


def test_swapped_columns_are_named_where_the_data_cannot_tell_them_apart(ur5_example, tmp_path):
    """A delta printer probed on its bed: the mirrored printer fits the same heights, so every pair of
    carriage columns fits as well swapped (named); a UR5 read by a tracker: no pair does."""
    status, result = _calibrate(ur5_example / "tracker.toml", "--drop-unobservable")
    assert status == 0 and result["swapped_columns"] == []
    printer = tmp_path / "printer"
    shutil.copytree(ROOT / "examples" / "linear_delta_printer", printer)
    subprocess.run([sys.executable, str(printer / "generate_data.py"), "--out", str(printer)], check=True,
                   capture_output=True)
    status, result = _calibrate(printer / "calibration.toml", "--drop-unobservable")
    assert status == 0
    (note,) = result["swapped_columns"]
    for pair in ("carriage_1_mm and carriage_2_mm", "carriage_1_mm and carriage_3_mm",
                 "carriage_2_mm and carriage_3_mm"):
        assert pair in note
    # the swapped file itself, calibrated: as good a fit, a different printer
    swapped = printer / "swapped.csv"
    rows = [line.split(",") for line in (printer / "probe.csv").read_text().splitlines()]
    body = [",".join([r[1], r[0], *r[2:]]) for r in rows[1:]]  # the values swapped under the same header
    swapped.write_text("\n".join([",".join(rows[0]), *body]) + "\n")
    project = printer / "swapped.toml"
    project.write_text((printer / "calibration.toml").read_text().replace('"probe.csv"', '"swapped.csv"'))
    status, other = _calibrate(project, "--drop-unobservable")
    assert status == 0
    assert other["chi_square"] == pytest.approx(result["chi_square"], rel=0.05)
    assert other["parameters"] != result["parameters"]


@pytest.mark.parametrize("example", ["ur5", "printer"])
def test_the_swap_screen_names_what_the_full_refits_name_at_a_fraction_of_their_evaluations(
        example, ur5_example, tmp_path, monkeypatch):
    """The swapped refits first get a few evaluations: a pair still far above the cost it must reach
    is dropped there. The notes equal those of full refits of every pair (the screen off); on the
    tracked UR5, whose 15 swaps all stay 1e8 times off, every refit stops at the screen."""
    from identification.project import absorption
    from identification.project.problem import CalibrationProblem
    from identification.project.project_file import load_project

    if example == "ur5":
        project = load_project(ur5_example / "tracker.toml")
    else:
        shutil.copytree(ROOT / "examples" / "linear_delta_printer", tmp_path / "printer")
        subprocess.run([sys.executable, str(tmp_path / "printer" / "generate_data.py"), "--out",
                        str(tmp_path / "printer")], check=True, capture_output=True)
        project = load_project(tmp_path / "printer" / "calibration.toml")
    solution = project.problem().solve(drop_unobservable=True)
    calls = [0]
    evaluate = CalibrationProblem.evaluate

    def counted(self, x, keys=None):
        calls[0] += 1
        return evaluate(self, x, keys)

    monkeypatch.setattr(CalibrationProblem, "evaluate", counted)
    screened, screened_calls = absorption.swapped_columns(solution), calls[0]
    monkeypatch.setattr(absorption, "_SWAP_HOPELESS", np.inf)
    calls[0] = 0
    full, full_calls = absorption.swapped_columns(solution), calls[0]
    assert screened == full
    if example == "ur5":
        assert screened == ()
        assert screened_calls <= 15 * (absorption._SWAP_SCREEN + 2) < full_calls
    else:
        (note,) = screened
        assert note.count(" and carriage_") == 3
        assert screened_calls == full_calls  # every swap converges within the screen: nothing to cut
