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
import math
import re
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import robots_share_path
from delta_pin import ClosedChainKinematics, robot_parameters, to_si, unit_scale
from identification.cli import main
from identification.errors import SolverError
from identification.measurements import PointMeasurement, PoseMeasurement
from identification.project.absorption import (
    ABSORBED,
    SWAP_TOLERANCE,
    Absorption,
    absorbed_setup_values,
    swapped_columns,
)
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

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

    def counted(self, x, keys=None, **options):
        calls[0] += 1
        return evaluate(self, x, keys, **options)

    monkeypatch.setattr(CalibrationProblem, "evaluate", counted)
    screened, screened_calls = absorption.swapped_columns(solution), calls[0]
    monkeypatch.setattr(absorption, "_SWAP_HOPELESS", np.inf)
    calls[0] = 0
    full, full_calls = absorption.swapped_columns(solution), calls[0]
    assert screened == full
    if example == "ur5":
        assert screened == ()
        assert screened_calls <= 15 * (max(absorption._SWAP_SCREEN, solution.fit.evaluations + 2) + 2) < full_calls
    else:
        (note,) = screened
        assert note.count(" and carriage_") == 3
        assert screened_calls == full_calls  # every swap converges within the screen: nothing to cut


# ---- the rule, on small problems whose answer is written here -----------------------------------------------

TOOL = ("tool0_px_mm", "tool0_py_mm", "tool0_pz_mm")
POSES = 12


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


def _markers(robot, sigma_a, sigma_b, keys=TOOL, known=None, moved_a=(0.0, 0.0, 0.0), seed=3):
    """Two markers on the tool read at 12 poses: A (noise sigma_a mm) and B (sigma_b mm); A's true
    point ``moved_a`` (mm) off the stated one; ``known`` values held (and true)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    stated = {"A": (0.05, 0.0, 0.1), "B": (-0.04, 0.03, 0.12)}
    known = known or {}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, (*keys, *known)))
    kinematics.set_parameters(to_si(known))
    data = []
    for name, sigma in (("A", sigma_a), ("B", sigma_b)):
        true_point = np.array(stated[name]) + (np.array(moved_a) * 1e-3 if name == "A" else 0.0)
        reader = PointMeasurement(name, "tool0", true_point)
        clean = []
        for row in q:
            kinematics.solve(row)
            clean.append(reader.reading(kinematics, np.zeros(3)))
        observed = np.array(clean) + rng.normal(0.0, sigma * 1e-3, (POSES, 3))
        data.append(MeasurementData(PointMeasurement(name, "tool0", stated[name], noise_mm=sigma), q, observed,
                                    f"{name}.csv", tuple(range(2, 2 + POSES))))
    return CalibrationProblem(kinematics, data, keys, to_si(known), {}, {})


@pytest.mark.parametrize("sigma_b, reported", [(0.2, True), (0.105, True), (0.095, False), (0.01, False)])
def test_a_point_is_absorbed_when_the_keys_mimic_all_but_a_tenth_of_its_effect(ur5, sigma_b, reported):
    """The tool's translation moves both markers alike; A's point moves A only. Projected on the
    translation, A's point leaves ``rho / sqrt(1 + rho^2)`` of its effect, rho = sigma_A / sigma_B:
    0.050 and 0.095 (absorbed), 0.105 and 0.707 (not)."""
    assert ABSORBED == 0.1
    solution = _markers(ur5, 0.01, sigma_b).solve()
    assert not any(e.rejected for e in solution.noise)
    rho = 0.01 / sigma_b
    leftover = rho / math.sqrt(1.0 + rho**2)
    named = {a.value: a for a in solution.absorbed if a.entry == "A"}
    assert not [a for a in solution.absorbed if a.entry == "B"]  # B's own point: leftover 1 / sqrt(1 + rho^2)
    if not reported:
        assert named == {}
        return
    assert set(named) == {"point_mm x", "point_mm y", "point_mm z"}
    # the tool's frame turns its x, y, z into the wrist's x, -z, y: A's point absorbed by 1 / (1 + rho^2) of a move
    share = 1.0 / (1.0 + rho**2)
    assert named["point_mm x"].shifts == pytest.approx({"tool0_px_mm": share}, rel=1e-6)
    assert named["point_mm y"].shifts == pytest.approx({"tool0_pz_mm": -share}, rel=1e-6)
    assert named["point_mm z"].shifts == pytest.approx({"tool0_py_mm": share}, rel=1e-6)
    for a in named.values():
        assert a.leftover == pytest.approx(leftover, rel=1e-6) and a.unit == "mm"
        assert a.message() in solution.warnings
        assert a.stds == {k: solution.fit.std[k] for k in a.shifts}


def test_the_shift_of_an_absorbed_point_is_the_refits(ur5):
    """A's true point 0.05 mm off along z: the refit's estimates move by 0.05 times the reported shift
    (and A's stated noise still passes: 5 % of 0.05 mm is left in its residuals)."""
    solution = _markers(ur5, 0.01, 0.2).solve()
    (along_z,) = [a for a in solution.absorbed if a.value == "point_mm z"]
    moved = _markers(ur5, 0.01, 0.2, moved_a=(0.0, 0.0, 0.05)).solve()
    assert not any(e.rejected for e in moved.noise)
    for key, shift in along_z.shifts.items():
        assert moved.fit.estimates[key] - solution.fit.estimates[key] == pytest.approx(0.05 * shift, rel=1e-4)
    # the keys named are those it moves by at least a tenth of the most, in their std, the most first
    weights = {k: abs(v) / solution.fit.std[k] for k, v in along_z.shifts.items()}
    assert list(weights) == sorted(weights, key=weights.get, reverse=True)
    assert min(weights.values()) >= 0.1 * max(weights.values())
    assert along_z.message() == (
        f"A: point_mm z and {', '.join(along_z.shifts)} cannot be told apart: a point_mm z truly 1 mm more than stated "
        "moves " + ", ".join(f"{k} by {v:+.3g} mm" for k, v in along_z.shifts.items())
        + f" ({1.0 - along_z.leftover**2:.1%} of its effect absorbed, so no misfit test sees it); check the set-up "
        "value, the fit cannot")
    assert along_z.to_json() == {"measurement": "A", "value": "point_mm z", "unit": "mm",
                                 "leftover": along_z.leftover, "shifts": along_z.shifts,
                                 "message": along_z.message()}
    assert solution.to_json()["absorbed"] == [a.to_json() for a in solution.absorbed]


@pytest.mark.parametrize("sigma_a, reported", [(2.0, True), (4.0, False)])
def test_an_absorbed_value_is_named_only_when_it_moves_a_key_beyond_its_std(ur5, sigma_a, reported):
    """A 1 mm error moving the tool's keys by 1.7 of their std is named; by 0.87 of it, harmless."""
    solution = _markers(ur5, sigma_a, sigma_a / 0.05).solve()
    weights = [abs(a.shifts[k]) / a.stds[k] for a in solution.absorbed for k in a.shifts]
    if reported:
        assert len(solution.absorbed) == 3 and 1.0 < min(weights) < 2.0
    else:
        assert solution.absorbed == ()
        assert max(solution.fit.std[k] for k in TOOL) > 1.0


def test_a_key_a_value_moves_by_less_than_a_tenth_of_the_most_is_not_named(ur5):
    """The tool turned 3 deg on the wrist (held): A's point moves a second translation key by about
    5 % of the first (in their std); keys are named from a tenth of the most."""
    solution = _markers(ur5, 0.01, 0.2, known={"tool0_rx_deg": 3.0}).solve()
    (along_y,) = [a for a in solution.absorbed if a.value == "point_mm y"]
    moved = _markers(ur5, 0.01, 0.2, known={"tool0_rx_deg": 3.0}, moved_a=(0.0, 0.05, 0.0)).solve()
    shifts = {k: (moved.fit.estimates[k] - solution.fit.estimates[k]) / 0.05 for k in TOOL}
    weights = {k: abs(v) / solution.fit.std[k] for k, v in shifts.items()}
    top = max(weights.values())
    assert sorted(weights.values())[-2] > 0.02 * top  # a second key moves, ...
    assert set(along_y.shifts) == {k for k, w in weights.items() if w >= 0.1 * top}  # ... and is not named
    assert len(along_y.shifts) == 1


def _two_files(robot):
    """A harmless file (A and B far noisier: every shift within its std) before a file whose point
    the tool's keys take."""
    harmless = _markers(robot, 4.0, 80.0)
    named = _markers(robot, 0.01, 0.2, seed=5)
    data = [*harmless.data, *(replace(d, measurement=PointMeasurement(
        d.measurement.name + "2", "tool0", d.measurement.point, noise_mm=d.measurement.noise_mm),
        source=d.source.replace(".csv", "2.csv")) for d in named.data)]
    return CalibrationProblem(harmless.kinematics, data, TOOL, {}, {}, {})


def test_a_harmless_file_first_does_not_hide_the_next(ur5):
    solution = _two_files(ur5).solve()
    assert {a.entry for a in solution.absorbed} == {"A2"}


FRAME_KEYS = ("wrist_3_joint_off_deg", "tool0_px_mm", "wrist_1_joint_px_mm", "wrist_1_joint_py_mm",
              "wrist_1_joint_pz_mm", "elbow_joint_k_deg_per_Nm")
FRAME_KNOWN = {"wrist_1_joint_off_deg": 20.0, "tool0_pz_mm": 30.0}


def _frames_problem(robot, truth=None, seed=3):
    """A camera reading the tool's pose (noise estimated), a second one (stated), and a marker on the
    tool read from a frame on the forearm; the robot's base off the world origin, a compliance
    identified, a joint offset and the tool's height on the wrist held."""
    truth = {"wrist_3_joint_off_deg": 2.0, **FRAME_KNOWN, **(truth or {})}
    keys = tuple(k for k in (*FRAME_KEYS, *FRAME_KNOWN, *truth) if "_k_" not in k)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, tuple(dict.fromkeys(keys))),
                                       base_position=(0.1, 0.2, 0.0))
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    pose_sigma = np.array([0.5e-3] * 3 + [math.radians(0.05)] * 3)
    measurements = [(PoseMeasurement("camera", "tool0"), pose_sigma),
                    (PointMeasurement("forearm_cam", "tool0", (0.05, 0.0, 0.1), noise_mm=0.01,
                                      observer="forearm_link"), np.array([0.01e-3] * 3)),
                    (PoseMeasurement("camera2", "tool0", noise_mm=0.5, noise_deg=0.05), pose_sigma)]
    kinematics.set_parameters(to_si(truth))
    data = []
    for measurement, sigma in measurements:
        clean = []
        for row in q:
            kinematics.solve(row)
            clean.append(measurement.reading(kinematics, np.zeros(3)))
        observed = np.array(clean) + rng.normal(size=(POSES, sigma.size)) * sigma
        data.append(MeasurementData(measurement, q, observed, f"{measurement.name}.csv", tuple(range(2, 2 + POSES))))
    kinematics.set_parameters(to_si(FRAME_KNOWN))
    return CalibrationProblem(kinematics, data, FRAME_KEYS, to_si(FRAME_KNOWN), {}, {})


def test_the_placements_of_the_measured_frame_and_of_the_observer_are_setup_values(ur5):
    """The tool's placement keys not identified (each once, from the first file on it) and the
    forearm frame the marker is read from: the tool's rotation about the wrist's axis is the wrist's
    offset, its lever arm of 30 mm a move of 0.524 mm per deg of the tool's x; the forearm frame's
    translation is the opposite translation of the next joint."""
    solution = _frames_problem(ur5).solve()
    named = {(a.entry, a.value): a for a in solution.absorbed}
    values = [value for _, value in named]
    assert len(values) == len(set(values)) and all(entry != "camera2" for entry, _ in named)
    assert not any(value in FRAME_KEYS for value in values)
    turn = named["camera", "tool0_ry_deg"]
    assert turn.unit == "deg" and turn.leftover < 1e-3
    assert turn.shifts == pytest.approx({"wrist_3_joint_off_deg": 1.0,
                                         "tool0_px_mm": -30.0 * math.pi / 180.0}, rel=2e-3)
    forearm = {value: a for (entry, value), a in named.items() if entry == "forearm_cam"}
    assert {"forearm_link_px_mm", "forearm_link_py_mm", "forearm_link_pz_mm"} <= set(forearm)
    for axis in "xyz":
        (key, shift), *_ = forearm[f"forearm_link_p{axis}_mm"].shifts.items()
        assert key.startswith("wrist_1_joint_p") and abs(shift) == pytest.approx(1.0, rel=0.02)
    # the refit of data whose tool is truly turned 0.01 deg moves the keys by 0.01 of the shifts
    refit = _frames_problem(ur5, truth={"tool0_ry_deg": 0.01}).solve()
    for key, shift in turn.shifts.items():
        assert refit.fit.estimates[key] - solution.fit.estimates[key] == pytest.approx(0.01 * shift, rel=0.05)


def _held_frame_keys_agree(robot, solution, base) -> set[str]:
    """Each held placement key's shifts and leftover against its column computed here: the Jacobian
    column of the same problem identifying it too (same base, same held values, same noise in use
    per instrument) at the solution, and its least squares on the fitted columns, per key unit."""
    problem = solution.problem
    keys = problem.keys
    scales = np.array([unit_scale(k) for k in keys])
    x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in keys])
    held = [a for a in solution.absorbed if " " not in a.value]
    for a in held:
        known = {k: v for k, v in problem.known.items() if k != a.value}
        every = tuple(k for k in dict.fromkeys((*keys, *problem.known, a.value)) if "_k_" not in k)
        wider = CalibrationProblem(
            ClosedChainKinematics(robot, robot_parameters(robot, every), base_position=base), problem.data,
            (*keys, a.value), known, {}, {}, noise_scale=problem.noise_scale)
        _, jacobian = wider.evaluate(np.append(x, problem.known.get(a.value, 0.0)))
        column = jacobian[:, -1] * unit_scale(a.value)
        shift, *_ = np.linalg.lstsq(jacobian[:, :-1], column, rcond=None)
        assert a.leftover == pytest.approx(np.linalg.norm(column - jacobian[:, :-1] @ shift) / np.linalg.norm(column),
                                           rel=1e-6, abs=1e-9)
        assert a.shifts == pytest.approx({k: shift[keys.index(k)] / scales[keys.index(k)] for k in a.shifts},
                                         rel=1e-6)
    return {a.value for a in held}


def test_a_held_frame_keys_shift_is_the_least_squares_of_its_column_on_the_fitted_ones(ur5):
    """Two cameras and a marker read from the forearm, one noise estimated and two stated, values held."""
    solution = _frames_problem(ur5).solve()
    assert len(set(solution.problem.noise_scale.values())) > 1
    assert _held_frame_keys_agree(ur5, solution, (0.1, 0.2, 0.0)) >= {"tool0_ry_deg", "forearm_link_px_mm"}


def test_a_held_frame_keys_shift_on_a_robot_off_the_origin(ur5):
    """A laser on the tool reads a floor the robot stands 0.3 m away from: the laser's placement
    columns depend on where the base is."""
    from identification.measurements.distance import DistanceMeasurement

    keys = ("d_z_mm", "delta_x_deg", "elbow_joint_off_deg", "wrist_1_joint_off_deg")
    base = (0.3, -0.2, 0.1)
    kinematics = ClosedChainKinematics(ur5, robot_parameters(ur5, keys), base_position=base)
    laser = DistanceMeasurement("laser", "tool0", (0.0, 0.0, -0.2), (0.0, 0.1, 1.0), noise_mm=0.01)
    rng = np.random.default_rng(7)
    q = np.array([0.0, -1.3, 1.6, -1.87, 1.5708, 0.0]) + rng.normal(0.0, 0.2, (POSES, 6))
    model = CalibrationProblem(kinematics, [MeasurementData(laser, q, np.zeros((POSES, 1)), "laser.csv",
                                                            tuple(range(2, 2 + POSES)))], keys, {}, {}, {})
    distances = model.raw_residuals(np.zeros(len(keys)))[0]
    data = [MeasurementData(laser, q, distances + rng.normal(0.0, 0.01e-3, distances.shape), "laser.csv",
                            tuple(range(2, 2 + POSES)))]
    solution = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve()
    assert _held_frame_keys_agree(ur5, solution, base)


def test_a_file_without_set_up_values_first_does_not_hide_the_next(ur5):
    """A camera reading the forearm's pose (no set-up value of its own, none of the tool's keys) read
    first: marker A's point is absorbed as without it."""
    alone = _markers(ur5, 0.01, 0.2).solve()
    problem = _markers(ur5, 0.01, 0.2)
    kinematics, q = problem.kinematics, problem.data[0].actuated
    camera = PoseMeasurement("camera", "forearm_link", noise_mm=0.1, noise_deg=0.05)
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(camera.reading(kinematics, np.zeros(3)))
    first = MeasurementData(camera, q, np.array(clean), "camera.csv", tuple(range(2, 2 + POSES)))
    both = CalibrationProblem(kinematics, [first, *problem.data], problem.keys, {}, {}, {}).solve()
    named = {a.value: a for a in both.absorbed if a.entry == "A"}
    reference = {a.value: a for a in alone.absorbed if a.entry == "A"}
    assert set(named) == set(reference) == {"point_mm x", "point_mm y", "point_mm z"}
    for value, a in named.items():
        assert a.shifts == pytest.approx(reference[value].shifts, rel=1e-3)


def test_a_plane_is_absorbed_by_the_base_that_turns_and_lifts_the_robot_about_the_same_point(ur5):
    """A laser reads the distance to the floor through the base's origin: the floor 1 mm higher is the
    robot 1 mm lower (d_z by -1 mm), the floor tilted 1 deg about x or y the robot tilted -1 deg."""
    from identification.measurements.distance import DistanceMeasurement

    keys = ("d_z_mm", "delta_x_deg", "delta_y_deg", "elbow_joint_off_deg")
    kinematics = ClosedChainKinematics(ur5, robot_parameters(ur5, keys))
    laser = DistanceMeasurement("laser", "tool0", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), noise_mm=0.01)
    rng = np.random.default_rng(7)
    q = np.array([0.0, -1.3, 1.6, -1.87, 1.5708, 0.0]) + rng.normal(0.0, 0.2, (POSES, 6))
    model = CalibrationProblem(kinematics, [MeasurementData(laser, q, np.zeros((POSES, 1)), "laser.csv",
                                                            tuple(range(2, 2 + POSES)))], keys, {}, {}, {})
    distances = model.raw_residuals(np.zeros(4))[0]  # the model's distances: observed 0, residual t
    assert (distances > 0.1).all()
    data = [MeasurementData(laser, q, distances + rng.normal(0.0, 0.01e-3, distances.shape), "laser.csv",
                            tuple(range(2, 2 + POSES)))]
    solution = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve()
    named = {a.value: a for a in solution.absorbed}
    assert named["plane_point_mm along the normal"].shifts == pytest.approx({"d_z_mm": -1.0}, rel=1e-6)
    assert named["plane_normal tilted about x"].unit == "deg"
    assert named["plane_normal tilted about x"].shifts == pytest.approx({"delta_x_deg": -1.0}, rel=1e-6)
    assert named["plane_normal tilted about y"].shifts == pytest.approx({"delta_y_deg": -1.0}, rel=1e-6)
    assert all(named[v].leftover < 1e-6 for v in ("plane_point_mm along the normal", "plane_normal tilted about x",
                                                  "plane_normal tilted about y"))


def test_nothing_is_absorbed_without_identified_keys_or_setup_values(ur5):
    problem = _markers(ur5, 0.01, 0.2)
    solution = problem.solve()
    empty = CalibrationProblem(problem.kinematics, problem.data, (), {}, {}, {})
    assert absorbed_setup_values(replace(solution, problem=empty)) == ()
    assert swapped_columns(replace(solution, problem=empty)) == ()
    four = Absorption("A", "point_mm x", "mm", 0.3, {"a_mm": 4.0, "b_mm": 3.0, "c_mm": 2.0, "d_mm": 1.0}, {})
    assert four.message() == ("A: point_mm x and a_mm, b_mm, c_mm cannot be told apart: a point_mm x truly 1 mm more "
                              "than stated moves a_mm by +4 mm, b_mm by +3 mm, c_mm by +2 mm (91.0% of its effect "
                              "absorbed, so no misfit test sees it); check the set-up value, the fit cannot")
    assert Absorption("A", "point_mm x", "mm", 0.0, {"tool0_px_mm": -1.0, "x_deg": 0.5, "k": 2.0},
                      {}).message().startswith("A: point_mm x and tool0_px_mm, x_deg, k cannot be told apart: a "
                                               "point_mm x truly 1 mm more than stated moves tool0_px_mm by -1 mm, "
                                               "x_deg by +0.5 deg, k by +2 (100.0% of its effect absorbed")


# ---- swapped columns ------------------------------------------------------------------------------------------


def _tracked(robot, q, stated=0.05, seed=2, base=(0.0, 0.0, 0.0), name="tracker"):
    keys = ("d_z_mm", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys), base_position=base)
    marker = PointMeasurement(name, "tool0", (0.05, 0.0, 0.1), noise_mm=stated)
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(marker.reading(kinematics, np.zeros(3)))
    observed = np.array(clean) + np.random.default_rng(seed).normal(0.0, 0.05e-3, (len(q), 3))
    data = MeasurementData(marker, q, observed, f"{name}.csv", tuple(range(2, 2 + len(q))))
    return CalibrationProblem(kinematics, [data], keys, {}, {}, {})


def test_two_columns_that_read_alike_fit_as_well_swapped(ur5):
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    assert swapped_columns(_tracked(ur5, q).solve()) == ()
    q[:, 4] = q[:, 3]  # wrist 1 and wrist 2 read the same at every pose: swapped, nothing changes
    solution = _tracked(ur5, q).solve()
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    (note,) = swapped_columns(solution)
    assert note == (f"tracker.csv: the data cannot tell columns apart: wrist_1_joint_deg and wrist_2_joint_deg swapped "
                    f"fit as well as in their order (weighted cost up to {cost:.6g} against {cost:.6g}); check that the "
                    "header names each column as the robot's controller does")
    # three alike, the noise estimated, the base off the origin: every pair named, the cost the estimate's
    q[:, 5] = q[:, 3]
    solution = _tracked(ur5, q, stated=None, base=(0.2, -0.1, 0.05)).solve()
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    (note,) = swapped_columns(solution)
    assert note.startswith("tracker.csv: the data cannot tell columns apart: wrist_1_joint_deg and wrist_2_joint_deg; "
                           "wrist_1_joint_deg and wrist_3_joint_deg; wrist_2_joint_deg and wrist_3_joint_deg swapped")
    assert f"(weighted cost up to {cost:.6g} against {cost:.6g})" in note


def test_a_swap_the_budget_cannot_refit_is_not_named(ur5):
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    solution.problem.max_evaluations = 2  # the swapped refits from the nominal start need more
    assert swapped_columns(solution) == ()


def test_a_file_beyond_the_row_limit_is_not_refitted_swapped(ur5, monkeypatch):
    """The refits cost a fit per pair: a file of more rows than the limit is skipped, one of as many
    refitted (the limit set to the file's 8 rows, then to 7)."""
    from identification.project import absorption

    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    assert absorption._SWAP_ROWS == 5000
    monkeypatch.setattr(absorption, "_SWAP_ROWS", 8)
    assert len(swapped_columns(solution)) == 1
    monkeypatch.setattr(absorption, "_SWAP_ROWS", 7)
    assert swapped_columns(solution) == ()


def test_a_set_up_value_without_effect_or_not_finite_is_skipped(ur5, monkeypatch):
    """A column of zeros (a value the data do not see), one of NaN and a harmless one (absorbed, but
    a unit of it moves no key beyond its std), ahead of the others: skipped, and the values after
    them are judged as without them."""
    from identification.project import absorption

    solution = _markers(ur5, 0.01, 0.2).solve()
    reference = absorbed_setup_values(solution)
    assert reference
    real = absorption._columns

    def with_blank(problem, x):
        jacobian, columns = real(problem, x)
        rows = jacobian.shape[0]
        faint = ("A", "faint", "mm", 1e-9 * columns[0][3])  # A's point x, absorbed: moves no key by its std
        return jacobian, [("A", "unseen", "mm", np.zeros(rows)), ("A", "broken", "mm", np.full(rows, np.nan)), faint,
                          *columns]

    monkeypatch.setattr(absorption, "_columns", with_blank)
    assert absorbed_setup_values(solution) == reference


def test_each_swapped_refit_has_its_own_budget_and_a_failed_one_does_not_end_the_others(ur5, monkeypatch):
    """The budget of a swapped refit is 30 evaluations per key and 60, within the problem's own (after
    the screen's); a
    refit that fails (wrist 1 and 2 swapped) leaves the next pair of the same column (wrist 1 and 3)
    to be tried."""
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 5] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    budgets = []
    real = CalibrationProblem._fit

    def recorded(self, x0, loss, evaluate=None):
        budgets.append(self.budget)
        if np.array_equal(self.data[0].actuated[:, 3], q[:, 4]):
            raise SolverError("no")
        return real(self, x0, loss, evaluate)

    monkeypatch.setattr(CalibrationProblem, "_fit", recorded)
    (note,) = swapped_columns(solution)
    assert "wrist_1_joint_deg and wrist_3_joint_deg" in note and "wrist_2" not in note
    # each refit first gets the screen's budget, then (if still in the running) the whole of its own
    from identification.project import absorption

    full = min(solution.problem.budget, 30 * 3 + 60)
    screen = min(full, max(absorption._SWAP_SCREEN, solution.fit.evaluations + 2))
    assert budgets and budgets[0] == screen and set(budgets) <= {screen, full}
    solution.problem.max_evaluations = 100
    budgets.clear()
    swapped_columns(solution)
    assert budgets[0] == min(100, screen) and set(budgets) <= {min(100, screen), 100}
    # a solution whose own fit took 9 evaluations: each refit's screen is two more than those
    from dataclasses import replace

    budgets.clear()
    swapped_columns(replace(solution, fit=replace(solution.fit, evaluations=9)))
    assert budgets[0] == 11 > absorption._SWAP_SCREEN


def test_a_pair_of_other_units_is_skipped_and_the_next_pair_tried(ur5, monkeypatch):
    """Wrist 2 read in mm (as a prismatic joint would be): wrist 1 and 2 are not swapped, wrist 1 and 3
    (same unit, same readings) still are."""
    from identification.project import measurement_files

    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 5] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    monkeypatch.setattr(measurement_files, "joint_units", lambda robot: ["deg", "deg", "deg", "deg", "mm", "deg"])
    (note,) = swapped_columns(solution)
    assert "wrist_1_joint_deg and wrist_3_joint_deg" in note and "wrist_2" not in note


def test_the_cost_of_a_swap_is_said_when_it_is_below_one(ur5):
    """Two poses, the noise stated three times the true one: a weighted cost well below 1, said as
    it is (the swapped refit of identical columns reaches the same cost)."""
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (2, 6))
    q[:, 4] = q[:, 3]
    solution = _tracked(ur5, q, stated=0.15).solve()
    assert not any(e.rejected for e in solution.noise)
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    assert cost < 0.9
    (note,) = swapped_columns(solution)
    worst = float(re.search(r"weighted cost up to (\S+) against", note).group(1))
    assert worst == pytest.approx(cost, rel=1e-3, abs=1e-6)


def test_files_too_small_to_refit_are_skipped_and_the_others_refitted(ur5):
    """A file of one row is not refitted swapped; one of two is, and so is every file after them."""
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    main = _tracked(ur5, q).data[0]
    one = replace(_tracked(ur5, q[:1], name="one").data[0])
    two = replace(_tracked(ur5, q[:2], name="two").data[0])
    kinematics = _tracked(ur5, q).kinematics
    keys = ("d_z_mm", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
    solution = CalibrationProblem(kinematics, [one, two, main], keys, {}, {}, {}).solve()
    assert [n.split(":")[0] for n in swapped_columns(solution)] == ["two.csv", "tracker.csv"]


def test_a_swap_fits_as_well_within_five_percent_and_one_unit_of_chi_square(ur5):
    """The swapped refit's weighted cost against the rule ``cost (1 + 0.05) + 1``, for wrist columns
    that differ by a little at one pose: named exactly when the cost the test refits is within it.
    The cost is about 11.4: a gap of 0.4 mrad adds about 1.3 (within 1.57, beyond both 0.57 and 1),
    0.5 mrad 1.8 (beyond, within 2.57), 0.7 mrad 3."""
    assert SWAP_TOLERANCE == 0.05
    base = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    base[:, 4] = base[:, 3]
    outcomes = set()
    for gap in (0.0004, 0.0005, 0.0007):
        q = base.copy()
        q[0, 4] += gap
        solution = _tracked(ur5, q).solve()
        cost = float(solution.fit.residuals @ solution.fit.residuals)
        swapped = q.copy()
        swapped[:, [3, 4]] = swapped[:, [4, 3]]
        problem = solution.problem
        refit = CalibrationProblem(problem.kinematics, [MeasurementData(
            problem.data[0].measurement, swapped, problem.data[0].observed, "tracker.csv", problem.data[0].lines)],
            problem.keys, {}, {}, {}, noise_scale=problem.noise_scale)._fit(np.zeros(3), "linear")
        other = float(refit.residuals @ refit.residuals)
        named = any("wrist_1_joint_deg and wrist_2_joint_deg" in n for n in swapped_columns(solution))
        assert named is (other <= cost * (1.0 + SWAP_TOLERANCE) + 1.0), (gap, cost, other)
        assert (1.0 < other - cost < 1.57) is named
        outcomes.add(named)
    assert outcomes == {True, False}


@pytest.mark.parametrize("above", [False, True])
def test_the_screen_drops_a_refit_still_far_off_and_refits_one_nearer(ur5, monkeypatch, above):
    """Wrist 1 and 2 read alike, so swapped they fit exactly as well. The screen is made to run out at
    the nominal start (whose cost, the data being the same, is the solution problem's there): with
    the hopeless factor just below that cost over the bound the pair is dropped, just above it the
    refit runs to the end, with its whole budget (30 evaluations a key and 60), and names the pair."""
    from identification.project import absorption

    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    bound = cost * (1.0 + SWAP_TOLERANCE) + 1.0
    r0 = solution.problem.evaluate(np.zeros(3))[0]
    ratio = float(r0 @ r0) / bound  # the factor is set around it: the rule, not its value, is tested
    screen = max(absorption._SWAP_SCREEN, solution.fit.evaluations + 2)
    real = CalibrationProblem._fit

    budgets = []

    def screened(self, x0, loss, evaluate=None):
        budgets.append(self.budget)
        if self.budget == screen:
            evaluate(np.zeros(len(self.keys)))
            raise SolverError(f"did not converge within its budget of {screen} evaluations")
        return real(self, x0, loss, evaluate)

    monkeypatch.setattr(CalibrationProblem, "_fit", screened)
    monkeypatch.setattr(absorption, "_SWAP_HOPELESS", ratio * (1.01 if above else 0.99))
    named = any("wrist_1_joint_deg and wrist_2_joint_deg" in n for n in swapped_columns(solution))
    assert named is above
    assert (min(solution.problem.budget, 30 * 3 + 60) in budgets) is above


def test_a_refit_already_within_its_bound_when_the_screen_runs_out_is_named_as_it_stands(ur5, monkeypatch):
    """The screen runs out at the solution's own estimates (wrist 1 and 2 read alike: swapped, the
    same cost): the pair is named with that cost, and no refit runs past the screen."""
    from identification.project import absorption

    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    solution = _tracked(ur5, q).solve()
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in solution.problem.keys])
    screen = max(absorption._SWAP_SCREEN, solution.fit.evaluations + 2)
    budgets = []

    def screened(self, x0, loss, evaluate=None):
        budgets.append(self.budget)
        if not np.array_equal(self.data[0].actuated, solution.problem.data[0].actuated):
            raise SolverError("not this pair")  # a failed refit: the pair is not named
        evaluate(x)
        raise SolverError(f"did not converge within its budget of {screen} evaluations")

    monkeypatch.setattr(CalibrationProblem, "_fit", screened)
    (note,) = swapped_columns(solution)
    assert "wrist_1_joint_deg and wrist_2_joint_deg" in note
    assert f"(weighted cost up to {cost:.6g} against {cost:.6g})" in note
    assert set(budgets) == {screen}
