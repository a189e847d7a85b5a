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


# ---- the rule, on small problems whose answer is written here -----------------------------------------------

import math  # noqa: E402

from delta_pin import ClosedChainKinematics, robot_parameters, to_si  # noqa: E402
from identification.measurements import PointMeasurement, PoseMeasurement  # noqa: E402
from identification.project.absorption import (  # noqa: E402
    ABSORBED,
    SWAP_TOLERANCE,
    Absorption,
    absorbed_setup_values,
    swapped_columns,
)
from identification.project.measurement_files import MeasurementData  # noqa: E402
from identification.project.problem import CalibrationProblem  # noqa: E402

TOOL = ("tool0_px_mm", "tool0_py_mm", "tool0_pz_mm")
POSES = 12


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


def _markers(robot, sigma_a, sigma_b, keys=TOOL, truth=None, moved_a=(0.0, 0.0, 0.0), seed=3):
    """Two markers on the tool read at 12 poses: A (noise sigma_a mm) and B (sigma_b mm); A's true
    point ``moved_a`` (mm) off the stated one."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    stated = {"A": (0.05, 0.0, 0.1), "B": (-0.04, 0.03, 0.12)}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    kinematics.set_parameters(to_si(truth or {}))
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
    kinematics.set_parameters({})
    return CalibrationProblem(kinematics, data, keys, {}, {}, {})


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


def test_an_absorbed_value_that_moves_no_key_beyond_its_std_is_harmless(ur5):
    """A 1 mm error that moves each key by less than its std is not named, however absorbed."""
    solution = _markers(ur5, 5.0, 100.0, seed=8).solve()
    assert max(solution.fit.std[k] for k in TOOL) > 1.0
    assert solution.absorbed == ()


def test_the_instruments_frame_placement_is_a_setup_value_with_the_kinematics_derivative(ur5):
    """A camera reads the tool's pose; the tool's placement on the wrist is held (not identified):
    a rotation of the tool about the wrist's axis and an offset of that joint cannot be told apart."""
    keys = ("wrist_3_joint_off_deg", "d_z_mm")
    rng = np.random.default_rng(5)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    camera = PoseMeasurement("camera", "tool0", noise_mm=0.02, noise_deg=0.01)
    kinematics = ClosedChainKinematics(ur5, robot_parameters(ur5, keys))
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(camera.reading(kinematics, np.zeros(3)))
    sigma = np.array([0.02e-3] * 3 + [math.radians(0.01)] * 3)
    observed = np.array(clean) + rng.normal(size=(POSES, 6)) * sigma
    data = [MeasurementData(camera, q, observed, "camera.csv", tuple(range(2, 2 + POSES)))]
    solution = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve()
    named = {a.value: a for a in solution.absorbed}
    assert set(named) <= {f"tool0_{s}" for s in ("px_mm", "py_mm", "pz_mm", "rx_deg", "ry_deg", "rz_deg")}
    assert named, "the tool's rotation about the wrist axis is the wrist's offset"
    # each named placement key: its shift is the refit's, with the key truly one unit off
    for value, absorption in named.items():
        truth_kinematics = ClosedChainKinematics(ur5, robot_parameters(ur5, (*keys, value)))
        truth_kinematics.set_parameters(to_si({value: 0.01}))
        shifted = []
        for row in q:
            truth_kinematics.solve(row)
            shifted.append(camera.reading(truth_kinematics, np.zeros(3)))
        refit_data = [MeasurementData(camera, q, observed + np.array(shifted) - np.array(clean), "camera.csv",
                                      data[0].lines)]
        refit = CalibrationProblem(kinematics, refit_data, keys, {}, {}, {}).solve()
        for key, shift in absorption.shifts.items():
            moved = refit.fit.estimates[key] - solution.fit.estimates[key]
            assert moved == pytest.approx(0.01 * shift, rel=2e-2, abs=1e-6), (value, key)
        assert absorption.unit == value.rsplit("_", 1)[-1]
        assert absorption.leftover < ABSORBED


def test_nothing_is_absorbed_without_identified_keys_or_setup_values(ur5):
    problem = _markers(ur5, 0.01, 0.2)
    solution = problem.solve()
    from dataclasses import replace

    empty = CalibrationProblem(problem.kinematics, problem.data, (), {}, {}, {})
    assert absorbed_setup_values(replace(solution, problem=empty)) == ()
    assert swapped_columns(replace(solution, problem=empty)) == ()
    assert Absorption("A", "point_mm x", "mm", 0.0, {"tool0_px_mm": -1.0, "x_deg": 0.5, "k": 2.0},
                      {}).message().startswith("A: point_mm x and tool0_px_mm, x_deg, k cannot be told apart: a "
                                               "point_mm x truly 1 mm more than stated moves tool0_px_mm by -1 mm, "
                                               "x_deg by +0.5 deg, k by +2 (100.0% of its effect absorbed")


# ---- swapped columns ------------------------------------------------------------------------------------------


def _tracked(robot, q, stated=0.05, seed=2):
    keys = ("d_z_mm", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=stated)
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(marker.reading(kinematics, np.zeros(3)))
    observed = np.array(clean) + np.random.default_rng(seed).normal(0.0, stated * 1e-3, (len(q), 3))
    data = MeasurementData(marker, q, observed, "tracker.csv", tuple(range(2, 2 + len(q))))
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


def test_a_swap_fits_as_well_within_five_percent_and_one_unit_of_chi_square(ur5):
    """The swapped refit's weighted cost against the rule ``cost (1 + 0.05) + 1``, for wrist columns
    that differ by a little at one pose: named exactly when the cost the test refits is within it.
    The cost is about 11.4: a gap of 0.4 mrad adds about 1.3 (within 1.57, beyond both 0.57 and 1),
    0.7 mrad about 3."""
    assert SWAP_TOLERANCE == 0.05
    base = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    base[:, 4] = base[:, 3]
    outcomes = set()
    for gap in (0.0004, 0.0007):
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


def test_a_file_of_one_row_is_not_refitted_swapped(ur5):
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (8, 6))
    q[:, 4] = q[:, 3]
    problem = _tracked(ur5, q)
    one = MeasurementData(problem.data[0].measurement, q[:1], problem.data[0].observed[:1], "one.csv", (2,))
    solution = CalibrationProblem(problem.kinematics, [*problem.data, one], problem.keys, {}, {}, {}).solve()
    assert [n.split(":")[0] for n in swapped_columns(solution)] == ["tracker.csv"]
