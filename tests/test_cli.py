"""The ``delta-calib`` command line, run in-process (and once as a subprocess for the status).

A simulated campaign identified through the files must give the truth back; ``fk`` and ``ik``
must invert each other; every kind of bad input must end with status 2, one line on stderr
naming the file and the row or key, and no output file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, to_si
from delta_pin.robots import DELTA_CALIBRATION_KEYS, load_robot
from identification.cli import main
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.setup import paper_setup, write_setup
from identification.outputs.text_files import write_json

ROOT = Path(__file__).resolve().parents[1]
TRUTH = {
    "delta_x_deg": 0.9, "delta_y_deg": -1.3, "d_z_mm": 1.2,
    "theta1_off_deg": -0.8, "theta2_off_deg": 1.1, "theta3_off_deg": 0.6,
    "d_x_mm": 2.0, "d_y_mm": -3.0, "delta_z_deg": 0.7,
}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A small noise-free campaign written by ``simulate``."""
    folder = tmp_path_factory.mktemp("campaign")
    setup = paper_setup()
    setup = dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(6, 6), samples=2))
    write_setup(setup, folder / "input.toml")
    write_json(TRUTH, folder / "input_truth.json")
    status = main(["simulate", "--setup", str(folder / "input.toml"), "--truth",
                   str(folder / "input_truth.json"), "--out", str(folder),
                   "--noise-mm", "0", "--edge-noise-deg", "0"])  # the defaults are the paper's noise
    assert status == 0
    return folder


def _identify(folder: Path, *extra: str) -> list[str]:
    return ["identify", "--setup", str(folder / "setup.toml"), "--plane", str(folder / "plane.csv"),
            "--edges", str(folder / "edges.csv"), "--quiet", *extra]


def test_simulate_then_identify_recovers_the_truth(campaign, tmp_path, capsys):
    capsys.readouterr()
    out_json, out_urdf = tmp_path / "result.json", tmp_path / "calibrated.urdf"
    assert main(_identify(campaign, "--json", str(out_json), "--urdf", str(out_urdf))) == 0
    printed = capsys.readouterr().out
    result = json.loads(out_json.read_text())
    for key in DELTA_CALIBRATION_KEYS:
        assert result["parameters"][key] == pytest.approx(TRUTH[key], abs=1e-5), key
        assert key in printed
    # the calibrated URDF is the true robot
    setup = paper_setup()
    true = calibration_kinematics(campaign_robot(setup), setup)
    true.set_parameters(to_si(TRUTH))
    calibrated = ClosedChainKinematics(load_robot(out_urdf, free_flyer=False))
    q = np.radians([12.0, 25.0, 8.0, 40.0])
    np.testing.assert_allclose(calibrated.frame_placement("laser", q).translation,
                               true.frame_placement("laser", q).translation, atol=1e-7)


def _numbers(line: str) -> list[float]:
    return [float(v) for v in re.findall(r"-?\d+\.\d+", line.split(":", 1)[1])]


def _fk(capsys, angles, *extra):
    capsys.readouterr()
    assert main(["fk", *map(str, angles), *extra]) == 0
    lines = capsys.readouterr().out.splitlines()
    plate = next(line for line in lines if line.startswith("plate centre"))
    return _numbers(plate)


def _ik(capsys, point, *extra):
    capsys.readouterr()
    assert main(["ik", *map(str, point), *extra]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    return [float(v) for v in re.findall(r"theta\d (-?\d+\.\d+)", line)]


@pytest.mark.parametrize("with_result", [False, True], ids=["nominal", "result"])
def test_fk_and_ik_invert_each_other(campaign, tmp_path, capsys, with_result):
    extra = ()
    if with_result:
        write_json(TRUTH, tmp_path / "identified.json")
        extra = ("--result", str(tmp_path / "identified.json"))
    angles = [14.0, 27.5, 9.25]
    plate = _fk(capsys, angles, *extra)
    back = _ik(capsys, plate, *extra)
    np.testing.assert_allclose(back, angles, atol=2e-4)
    if with_result:
        # the identified errors do move the plate: the comparison is not the nominal one again
        assert np.max(np.abs(np.array(plate) - np.array(_fk(capsys, angles)))) > 1.0


def test_fk_nominal_home_height(capsys):
    """docs/parameters.md (the Delta 4): all joints at 0 put the plate centre at z = -536.190 mm."""
    x, y, z = _fk(capsys, [0.0, 0.0, 0.0])
    assert (x, y) == pytest.approx((0.0, 0.0), abs=1e-4)
    assert z == pytest.approx(-math.sqrt(700.0**2 - 450.0**2), abs=1e-3)


# ---- bad input ------------------------------------------------------------------------------

def _copy(campaign: Path, folder: Path) -> Path:
    for name in ("setup.toml", "plane.csv", "edges.csv", "truth.json"):
        (folder / name).write_text((campaign / name).read_text())
    return folder


def _drop_column(path: Path, column: str) -> None:
    lines = path.read_text().splitlines()
    index = lines[0].split(",").index(column)
    path.write_text("\n".join(",".join(c for k, c in enumerate(line.split(",")) if k != index)
                              for line in lines) + "\n")


def _set_field(path: Path, row: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines()
    index = lines[0].split(",").index(column)
    cells = lines[row].split(",")
    cells[index] = value
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def _keep_knots(path: Path, knots: int) -> None:
    lines = path.read_text().splitlines()
    index = lines[0].split(",").index("knot")
    path.write_text("\n".join([lines[0]] + [row for row in lines[1:] if int(row.split(",")[index]) < knots]) + "\n")


def _add_setup_key(path: Path) -> None:
    path.write_text(path.read_text().replace("[plane]\n", "[plane]\ncolour = \"white\"\n"))


BAD_INPUTS = {
    # name: (corrupt(folder), command, words the message must hold)
    "missing column": (lambda f: _drop_column(f / "plane.csv", "theta2_deg"), "identify",
                       ("plane.csv", "theta2_deg")),
    "nan": (lambda f: _set_field(f / "plane.csv", 5, "distance_mm", "nan"), "identify",
            ("plane.csv", "row 5", "distance_mm")),
    "unknown cylinder": (lambda f: _set_field(f / "edges.csv", 3, "cylinder", "12"), "identify",
                         ("edges.csv", "row 3", "12")),
    "out of range": (lambda f: _set_field(f / "plane.csv", 7, "distance_mm", "61.5"), "identify",
                     ("plane.csv", "row 7", "distance_mm")),
    "unknown setup key": (lambda f: _add_setup_key(f / "setup.toml"), "identify",
                          ("setup.toml", "colour")),
    "unknown truth key": (lambda f: (f / "truth.json").write_text('{"d_x_mm": 1.0, "d_w_mm": 2.0}'),
                          "simulate", ("truth.json", "d_w_mm")),
    "too few knots": (lambda f: _keep_knots(f / "plane.csv", 4), "identify", ("plane.csv", "knots")),
}


def _command(kind: str, folder: Path, out: Path) -> list[str]:
    if kind == "simulate":
        return ["simulate", "--setup", str(folder / "setup.toml"), "--truth", str(folder / "truth.json"),
                "--out", str(out)]
    return _identify(folder, "--json", str(out / "result.json"), "--urdf", str(out / "calibrated.urdf"))


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_one_line_status_2_nothing_written(campaign, tmp_path, capsys, name):
    corrupt, kind, words = BAD_INPUTS[name]
    folder = _copy(campaign, tmp_path)
    corrupt(folder)
    out = tmp_path / "out"
    out.mkdir()     # a missing output folder is refused first, before the inputs are checked by the fit
    capsys.readouterr()
    assert main(_command(kind, folder, out)) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert "Traceback" not in captured.err
    assert not (out / "result.json").exists()
    assert not (out / "calibrated.urdf").exists()
    assert not (out / "plane.csv").exists()


def test_module_exit_status_in_a_subprocess(campaign, tmp_path):
    folder = _copy(campaign, tmp_path)
    _set_field(folder / "plane.csv", 2, "distance_mm", "nan")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-m", "identification.cli", *_command("identify", folder, tmp_path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "plane.csv" in done.stderr
    assert not (tmp_path / "result.json").exists()


@pytest.mark.slow
def test_demo_identifies_within_four_std(tmp_path, capsys):
    assert main(["demo", "--quiet", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out.splitlines()
    rows = {
        line.split()[0]: line.split()
        for line in printed if line.split() and line.split()[0] in DELTA_CALIBRATION_KEYS
    }
    assert set(rows) == set(DELTA_CALIBRATION_KEYS)
    for key, (_, true, identified, std, error) in rows.items():
        assert float(identified) - float(true) == pytest.approx(float(error), abs=2e-4)
        assert abs(float(error)) < 4.0 * float(std), key
    assert (tmp_path / "result.json").exists()


def _bar_ends(stderr: str) -> dict[str, int]:
    """The count each stage's progress bar ends on (its last redraw)."""
    ends = {}
    for stage, count in re.findall(r"(plane|edges|joint)\s*:\s*(?:evaluation )?(\d+)(?: eval|,)", stderr):
        ends[stage] = int(count)
    return ends


def test_the_demos_progress_bars_end_on_the_evaluations_its_summary_counts(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 0
    captured = capsys.readouterr()
    bars = _bar_ends(captured.err)
    assert set(bars) == {"plane", "edges"}, captured.err[-800:]
    result = json.loads((tmp_path / "demo" / "result.json").read_text())
    for name, stage in (("stage 1 (plane)", "plane"), ("stage 2 (edges)", "edges")):
        line = next(x for x in captured.out.splitlines() if x.startswith(name + ":"))
        said = re.search(r"(\d+) model evaluations", line)
        assert int(said.group(1)) == bars[stage], (line, bars)
        # the solver's count of the fit kept, result.json's, is never given as the bar's
        solver = result["stages"][stage]["evaluations"]
        assert solver <= bars[stage] and (solver == bars[stage] or f"{solver} by" in line), line
    # the demo's sensor is mounted off its nominal place, so stage 2 fits again with its lateral keys
    assert set(result["stage2_nuisance"]) == {"sensor_d_x_mm", "sensor_d_y_mm"}
    assert "in 2 fits" in next(x for x in captured.out.splitlines() if x.startswith("stage 2 (edges):"))


def test_calibrates_progress_line_ends_on_the_evaluations_its_summary_counts(tmp_path, ur5_urdf, capsys):
    import shutil

    from identification.project.project_file import load_project

    folder = tmp_path / "ur5"
    shutil.copytree(ROOT / "examples" / "ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py")], check=True, capture_output=True)
    assert main(["calibrate", str(folder / "probe.toml"), "--drop-unobservable"]) == 0
    captured = capsys.readouterr()
    shown = int(re.findall(r"evaluation (\d+): cost", captured.err)[-1])
    # the count of every fit, beside the last fit's solver's; one figure when they are the same
    said = re.search(r"^fit: .*?, (\d+) model evaluations \(the last fit's solver: (\d+) of", captured.out, re.M) \
        or re.search(r"^fit: .*?, ((\d+)) of \d+ evaluations \(", captured.out, re.M)
    assert said and int(said.group(1)) == shown, captured.out[-600:]
    # counted apart: the same solve with a callback of the test's own
    calls = []
    solution = load_project(folder / "probe.toml").problem().solve(drop_unobservable=True, callback=calls.append)
    assert len(calls) == shown and int(said.group(2)) == solution.fit.evaluations


@pytest.mark.parametrize("argv, option", [
    (["calibrate", "project.toml", "--seed", "-1"], "--seed"),
    (["calibrate", "project.toml", "--bootstrap", "x"], "--bootstrap"),
    (["demo", "--seed", "nan"], "--seed"),
    (["nosuch"], "command"),
])
def test_a_bad_option_is_one_line_naming_it(argv, option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert option in err and err.startswith("delta-calib")
