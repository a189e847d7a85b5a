"""What calibration users ask for: outliers and robust losses, priors on weak keys, restarts that
find a second minimum, a held-out verdict that refuses mixed data, bootstrap intervals, the
run record and ``resolve``, and the firmware export from ``calibrate``."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters
from delta_pin.robots import load_robot
from identification.cli import main
from identification.errors import SolverError
from identification.measurements import DistanceMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

ROOT = Path(__file__).resolve().parents[1]


def _printer_generator():
    spec = importlib.util.spec_from_file_location("printer_data", ROOT / "examples/linear_delta_printer/generate_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture()
def printer(tmp_path):
    folder = tmp_path / "printer"
    shutil.copytree(ROOT / "examples/linear_delta_printer", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True, capture_output=True)
    return folder


def _estimates(folder, *flags, project="calibration.toml"):
    out = folder / "r.json"
    assert main(["calibrate", str(folder / project), "--quiet", "--json", str(out), *flags]) == 0
    return json.loads(out.read_text())


def test_a_far_start_whose_steps_leave_the_printers_reach_ends_on_the_same_minimum(printer, monkeypatch):
    """From 80 mm off on the delta radius, a trial step takes probe points out of the rods' reach.
    The solver rejects that step (it used to stop the fit, blaming the file's first row) and ends
    on the minimum the fit from the nominal start finds."""
    from identification.errors import ModelDomainError
    from identification.project.project_file import load_project

    problem = load_project(printer / "calibration.toml").problem()
    short = np.zeros(len(problem.keys))
    short[problem.keys.index("rod_mm")] = -0.150
    with pytest.raises(ModelDomainError, match=r"probe.csv row 1 \(line 2\): loops do not close"):
        problem.evaluate(short)
    nominal = problem.solve().fit
    failed = []
    evaluate = CalibrationProblem.evaluate

    def counted(self, x, keys=None, **options):
        try:
            return evaluate(self, x, keys, **options)
        except ModelDomainError:
            failed.append(np.array(x))
            raise

    monkeypatch.setattr(CalibrationProblem, "evaluate", counted)
    far = problem.solve(start={"delta_radius_mm": 80.0}).fit
    assert failed
    for key in problem.keys:
        assert abs(far.estimates[key] - nominal.estimates[key]) <= 1e-6 * nominal.std[key], key


def test_restarts_out_of_a_local_minimum_refit_the_noise_where_they_end(printer):
    """Started 95 mm off on the rod length, the printer's fit ends in a local minimum whose
    residuals reject the stated noise. Ten restarts drawn about it (most first where the rods
    cannot reach the probe points, then nearer) find the minimum the nominal start finds; the
    noise is then tested there again, so the solution is the nominal start's, std included, and
    the note counts the restarts that found no minimum."""
    from identification.project.project_file import load_project

    problem = load_project(printer / "calibration.toml").problem()
    nominal = problem.solve()
    far = problem.solve(start={"rod_mm": -95.0})
    assert far.misfit and abs(far.fit.estimates["rod_mm"] - nominal.fit.estimates["rod_mm"]) > 100.0
    restarted = problem.solve(start={"rod_mm": -95.0}, restarts=10)
    for key in problem.keys:
        assert abs(restarted.fit.estimates[key] - nominal.fit.estimates[key]) <= 1e-6 * nominal.fit.std[key], key
        assert restarted.fit.std[key] == pytest.approx(nominal.fit.std[key], rel=1e-9), key
    assert not restarted.misfit and restarted.fit.noise_known
    assert not any(w.startswith("misfit") for w in restarted.warnings)
    lost = 10 - (sum(m["starts"] for m in restarted.minima) - 1)
    notes = [w for w in restarted.warnings if "restarts found" in w]
    costs = ", ".join(f"{m['cost']:.6g}" for m in restarted.minima)
    assert len(notes) == 1 and notes[0].startswith(
        f"the 10 restarts found {len(restarted.minima)} distinct minima (costs {costs}): the lowest is reported; see "
        f"'minima' in the result; the first fit had stopped in a local minimum; {lost} of the 10 restarts found no "
        "minimum, so they tested nothing (the first: no start the model can be evaluated at in 5 draws (")
    assert lost > 0 and "loops do not close" in notes[0]


def test_a_bad_probe_point_is_flagged_and_the_robust_loss_ignores_it(printer):
    clean = _estimates(printer)
    lines = (printer / "probe.csv").read_text().splitlines()
    # row 6 triggered 0.4 mm late: every carriage 0.4 mm lower (60 times the probe noise)
    lines[6] = ",".join(repr(float(v) - 0.4) for v in lines[6].split(","))
    (printer / "probe.csv").write_text("\n".join(lines) + "\n")
    plain = _estimates(printer)
    assert [o["line"] for o in plain["outliers"]][:1] == [7]  # the header is line 1
    assert any("outlying" in w for w in plain["warnings"])
    robust = _estimates(printer, "--loss", "soft_l1")
    moved_plain = max(abs(plain["parameters"][k] - clean["parameters"][k]) / clean["std"][k] for k in clean["identified"])
    moved_robust = max(abs(robust["parameters"][k] - clean["parameters"][k]) / clean["std"][k] for k in clean["identified"])
    assert moved_robust < 1.0 < moved_plain


def test_a_prior_holds_a_weakly_observed_rod(tmp_path):
    """Probes within 60 mm of the centre barely see the rod: a measured 217 +- 1 mm holds it."""
    gen = _printer_generator()
    truth = {**gen.TRUTH, "rod_mm": 2.0}
    rng = np.random.default_rng(5)
    rows = ["carriage_1_mm,carriage_2_mm,carriage_3_mm"]
    tilt = gen.rotation(math.radians(truth["delta_x_deg"]), math.radians(truth["delta_y_deg"]))
    from scipy.optimize import brentq

    for x, y in [p for p in gen.probe_points() if math.hypot(*p) < 65.0]:
        h = brentq(lambda h: (tilt @ np.array([x, y, h]))[2], -50.0, 50.0) + rng.normal(0.0, 0.05)
        recorded = gen.carriages(np.array([x, y, h]), truth) - np.array([truth[f"carriage_{i}_off_mm"] for i in (1, 2, 3)])
        rows.append(",".join(repr(float(v)) for v in recorded))
    (tmp_path / "probe.csv").write_text("\n".join(rows) + "\n")
    text = (ROOT / "examples/linear_delta_printer/calibration.toml").read_text().replace("noise_mm = 0.01", "noise_mm = 0.05")
    (tmp_path / "free.toml").write_text(text)
    with_prior = text.replace("known = { d_z_mm = 0.0 }", "known = { d_z_mm = 0.0 }\nprior = { rod_mm = [2.0, 1.0] }")
    (tmp_path / "prior.toml").write_text(with_prior)
    free = _estimates(tmp_path, project="free.toml")
    held = _estimates(tmp_path, project="prior.toml")
    assert free["std"]["rod_mm"] > 3.0
    assert held["std"]["rod_mm"] < 1.0
    assert abs(held["parameters"]["rod_mm"] - 2.0) < 2.0 * held["std"]["rod_mm"]
    assert held["priors"]["rod_mm"] == {"value": 2.0, "std": 1.0, "estimate": held["parameters"]["rod_mm"]}


def test_restarts_find_the_mirror_minimum_of_a_sensor_tilt(ur5_urdf):
    """A laser on the shoulder (always near vertical) over a plane: a mounting tilt of +4 deg and
    about -6 deg (mirrored about the base tilt of 1 deg) give almost the same distances."""
    robot = load_robot(ur5_urdf)
    keys = ("shoulder_link_rx_deg",)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, (*keys, "delta_x_deg")))
    # data by plain Pinocchio: the shoulder frame's -z, turned by the mounting tilt, to z = -0.3
    model = pin.buildModelFromUrdf(str(ur5_urdf), pin.JointModelFreeFlyer())
    data = model.createData()
    frame = model.getFrameId("shoulder_link")
    base = pin.SE3ToXYZQUAT(pin.SE3(pin.rpy.rpyToMatrix(math.radians(1.0), 0.0, 0.0), np.zeros(3)))
    tilt = pin.utils.rotate("x", math.radians(4.0))
    rng = np.random.default_rng(2)
    q = np.column_stack([rng.uniform(-0.3, 0.3, 30), rng.uniform(-math.pi, math.pi, (30, 5))])
    distances = []
    for row in q:
        pin.framesForwardKinematics(model, data, np.concatenate([base, row]))
        placement = data.oMf[frame]
        ray = -(placement.rotation @ tilt)[:, 2]
        distances.append((-0.3 - placement.translation[2]) / ray[2])
    measurement = DistanceMeasurement("laser", "shoulder_link", (0.0, 0.0, -0.3), noise_mm=0.001)
    rows = MeasurementData(measurement, q, np.array(distances)[:, None], "laser.csv", tuple(range(2, 32)))
    problem = CalibrationProblem(kinematics, [rows], keys, {"delta_x_deg": math.radians(1.0)}, {}, {})
    single = problem.solve()
    restarted = problem.solve(restarts=12, seed=1)
    assert single.parameters["shoulder_link_rx_deg"] == pytest.approx(4.0, abs=1e-6)
    assert len(restarted.minima) == 2
    other = [m for m in restarted.minima if not m["chosen"]][0]
    assert other["parameters"]["shoulder_link_rx_deg"] == pytest.approx(-6.0, abs=0.3)
    assert other["cost"] > restarted.fit.chi_square
    assert restarted.parameters["shoulder_link_rx_deg"] == pytest.approx(4.0, abs=1e-6)
    costs = ", ".join(f"{m['cost']:.6g}" for m in restarted.minima)
    assert [w for w in restarted.warnings if "restarts" in w] == [
        f"the 12 restarts found 2 distinct minima (costs {costs}): the lowest is reported; see 'minima' in the result"]


def test_the_verdict_refuses_a_model_fitted_to_mixed_data(tmp_path, ur5_urdf):
    """Half the tracker rows from one UR5, half from its mirror twin (every error of opposite
    sign): the fit on one part predicts the other worse than the nominal model."""

    spec = importlib.util.spec_from_file_location("ur5_data", ROOT / "examples/ur5/generate_data.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    folder = tmp_path / "mixed"
    shutil.copytree(ROOT / "examples/ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True, capture_output=True)
    first = (folder / "tracker.csv").read_text().splitlines()
    mirrored = {k: -v for k, v in gen.TRUTH.items()}
    robot = gen.TrueUR5.__new__(gen.TrueUR5)
    original = gen.TRUTH.copy()
    gen.TRUTH.clear()
    gen.TRUTH.update(mirrored)
    robot.__init__(gen.ur5_urdf())
    gen.TRUTH.clear()
    gen.TRUTH.update(original)
    lines = [first[0]]
    for k, line in enumerate(first[1:]):
        values = [float(v) for v in line.split(",")]
        if k % 2:
            point = robot.tool_pose(np.radians(values[:6])).act(gen.TRACKER_POINT) * 1e3
            values[6:] = [float(v) for v in point]
        lines.append(",".join(repr(v) for v in values))
    (folder / "tracker.csv").write_text("\n".join(lines) + "\n")
    urdf = tmp_path / "out.urdf"
    status = main(["calibrate", str(folder / "tracker.toml"), "--quiet", "--drop-unobservable",
                   "--validate", "0.5", "--urdf", str(urdf)])
    assert status == 3 and not urdf.exists()
    assert main(["calibrate", str(folder / "tracker.toml"), "--quiet", "--drop-unobservable",
                 "--validate", "0.5", "--urdf", str(urdf), "--force"]) == 0
    assert urdf.exists()


def test_bootstrap_intervals_agree_with_the_linearised_std(tmp_path):
    folder = tmp_path / "ur5"
    shutil.copytree(ROOT / "examples/ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True, capture_output=True)
    result = _estimates(folder, "--bootstrap", "150", project="camera.toml")
    boot = result["bootstrap"]
    assert boot["resamples"] + boot["failed"] == 150 and boot["failed"] == 0
    for key in result["identified"]:
        ratio = boot["std"][key] / result["std"][key]
        assert 0.7 < ratio < 1.4, (key, ratio)
        low, high = boot["interval_95"][key]
        assert low < result["parameters"][key] < high


def test_the_record_and_resolve(printer, capsys):
    result = _estimates(printer)
    record = result["record"]
    assert record["project"]["sha256"] and record["inputs"][0]["path"].endswith("probe.csv")
    assert record["command"][:2] == ["delta-calib", "calibrate"]
    assert main(["resolve", str(printer / "r.json"), "--quiet"]) == 0
    assert "unchanged" in capsys.readouterr().out
    lines = (printer / "probe.csv").read_text().splitlines()
    lines[3] = ",".join(repr(float(v) + 0.05) for v in lines[3].split(","))
    (printer / "probe.csv").write_text("\n".join(lines) + "\n")
    assert main(["resolve", str(printer / "r.json"), "--quiet"]) == 1
    printed = capsys.readouterr().out
    assert "probe.csv: changed" in printed and "parameter(s) changed" in printed


def test_resolve_replays_the_hold_out_of_a_validated_run(printer, capsys):
    validated = _estimates(printer, "--validate", "0.25", "--seed", "3")
    plain = _estimates(printer)
    # the hold-out fits fewer poses: its estimates differ from the fit on all of them
    assert any(abs(validated["parameters"][k] - plain["parameters"][k]) > 1e-6 for k in plain["identified"])
    _estimates(printer, "--validate", "0.25", "--seed", "3")
    assert main(["resolve", str(printer / "r.json"), "--quiet"]) == 0
    assert "unchanged" in capsys.readouterr().out


def test_calibrate_exports_the_firmware_factors(printer):
    out = printer / "rrf.g"
    assert main(["calibrate", str(printer / "calibration.toml"), "--quiet", "--export", "rrf",
                 "--export-out", str(out), "--homed-height-mm", "250"]) == 0
    text = out.read_text()
    assert "M665" in text and "M666" in text
    assert main(["calibrate", str(printer / "calibration.toml"), "--quiet", "--export", "rrf"]) == 2


def test_a_probe_trigger_height_is_its_own_key_not_kinematics(tmp_path):
    """An inductive probe that fires 0.7 mm above the bed beside touches of the nozzle itself:
    with ``inductive_bias_mm`` identified the printer's factors come out exact; without, the two
    files disagree and the misfit test says so."""
    gen = _printer_generator()
    from scipy.optimize import brentq

    tilt = gen.rotation(math.radians(gen.TRUTH["delta_x_deg"]), math.radians(gen.TRUTH["delta_y_deg"]))
    offsets = np.array([gen.TRUTH[f"carriage_{i}_off_mm"] for i in (1, 2, 3)])
    for name, height in (("nozzle", 0.0), ("inductive", 0.7)):
        rows = ["carriage_1_mm,carriage_2_mm,carriage_3_mm"]
        for x, y in gen.probe_points():
            h = brentq(lambda h: (tilt @ np.array([x, y, h]))[2] - height, -50.0, 50.0, xtol=1e-14)
            rows.append(",".join(repr(float(v)) for v in gen.carriages(np.array([x, y, h]), gen.TRUTH) - offsets))
        (tmp_path / f"{name}.csv").write_text("\n".join(rows) + "\n")
    base = (ROOT / "examples/linear_delta_printer/calibration.toml").read_text()
    head, table = base.split("[[measurements]]")
    two = head + "[[measurements]]" + table.replace('"bed"', '"nozzle"').replace("probe.csv", "nozzle.csv")
    two += "\n[[measurements]]" + table.replace('"bed"', '"inductive"').replace("probe.csv", "inductive.csv")
    (tmp_path / "without.toml").write_text(two)
    (tmp_path / "with.toml").write_text(two.replace('"delta_y_deg"]', '"delta_y_deg", "inductive_bias_mm"]'))
    exact = _estimates(tmp_path, project="with.toml")
    for key, value in gen.TRUTH.items():
        assert exact["parameters"][key] == pytest.approx(value, abs=1e-8), key
    assert exact["parameters"]["inductive_bias_mm"] == pytest.approx(0.7, abs=1e-8)
    mixed = _estimates(tmp_path, project="without.toml")
    assert mixed["misfit"] and any(w.startswith("misfit") for w in mixed["warnings"])


def _restart_problem(ur5_urdf, fits):
    """A UR5 problem of three keys (a prior on one, bounds on another), its first fit, and its
    ``_fit`` replaced by ``fits(start)``: what each restart gets is the test's to say."""
    robot = load_robot(ur5_urdf)
    keys = ("shoulder_link_rx_deg", "delta_x_deg", "shoulder_link_ry_deg")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    q = np.random.default_rng(2).uniform(-1.0, 1.0, (12, 6))
    measurement = DistanceMeasurement("laser", "shoulder_link", (0.0, 0.0, -0.3), noise_mm=0.001)
    rows = MeasurementData(measurement, q, np.full((12, 1), 0.4), "laser.csv", tuple(range(2, 14)))
    prior = {"delta_x_deg": (math.radians(2.0), math.radians(0.5))}
    bounds = {"shoulder_link_ry_deg": (math.radians(-3.0), math.radians(1.0))}
    problem = CalibrationProblem(kinematics, [rows], keys, {}, prior, bounds)
    import dataclasses

    from identification.fit.least_squares import fit

    design = np.random.default_rng(4).normal(size=(12, 3)) * 100.0
    first = fit(lambda x: (design @ x - 1.0, design), keys)  # a result of these keys, its fields then set

    first = dataclasses.replace(first, estimates={k: v for k, v in zip(keys, (5.0, 1.0, -1.0))},
                                std={k: 0.01 for k in keys}, chi_square=10.0)
    problem._fit = lambda start, loss: fits(np.array(start), first)
    return problem, first


def test_restarts_draw_from_the_priors_the_bounds_and_about_the_estimate(ur5_urdf):
    """400 restarts whose fits all fail: their starts follow the prior (mean 2 deg, std 0.5), fill
    the bounds (-3 to 1 deg), and spread about the estimate by 3 times its size (5 deg: 30 times
    its std is less); the same seed draws the same starts; the note counts the lost restarts and
    gives the first one's reason."""
    starts = []

    def failing(start, first):
        starts.append(np.degrees(start))
        raise SolverError(f"fit {len(starts)} failed")

    problem, first = _restart_problem(ur5_urdf, failing)
    best, minima, note = problem._restart(first, 400, 3, problem._bounds(), "linear")
    assert best is first and len(minima) == 1 and minima[0]["starts"] == 1
    assert note == "400 of the 400 restarts found no minimum, so they tested nothing (the first: fit 1 failed)"
    drawn = np.array(starts)
    free, prior, bounded = drawn.T
    assert abs(prior.mean() - 2.0) < 4 * 0.5 / 20 and prior.std() == pytest.approx(0.5, rel=0.15)
    assert np.all((bounded >= -3.0) & (bounded <= 1.0)) and bounded.min() < -2.8 and bounded.max() > 0.8
    assert abs(free.mean() - 5.0) < 4 * 15.0 / 20 and free.std() == pytest.approx(15.0, rel=0.15)
    again = []
    problem._fit = lambda start, loss: (again.append(np.degrees(start)), failing(start, first))[1]
    starts.clear()
    problem._restart(first, 5, 3, problem._bounds(), "linear")
    np.testing.assert_array_equal(np.array(again), drawn[:5])


def test_restarts_count_a_minimum_within_three_std_as_the_same_and_keep_the_first_unless_lower(ur5_urdf):
    """Restarts ending 2.9 std from the first minimum (the same one), 3.5 std away (another), on a
    cost lower by only 1e-12 (another, not chosen: the first stays) and on a higher cost (not
    chosen); then restarts that all end on the first minimum leave no note."""
    import dataclasses

    ends = [(2.9, 10.0), (3.5, 10.0), (10.0, 10.0 * (1.0 - 1e-12)), (20.0, 15.0)]

    def crafted(start, first):
        shift, cost = ends.pop(0)
        return dataclasses.replace(first, estimates={**first.estimates, "shoulder_link_rx_deg": 5.0 + 0.01 * shift},
                                   chi_square=cost)

    problem, first = _restart_problem(ur5_urdf, crafted)
    best, minima, note = problem._restart(first, 4, 0, problem._bounds(), "linear")
    assert best is first
    assert [(m["parameters"]["shoulder_link_rx_deg"], m["starts"], m["chosen"]) for m in minima] == [
        (5.0, 2, True), (pytest.approx(5.035), 1, False), (pytest.approx(5.1), 1, False), (pytest.approx(5.2), 1, False)]
    costs = ", ".join(f"{c:.6g}" for c in (10.0, 10.0, 10.0 * (1.0 - 1e-12), 15.0))
    assert note == (f"the 4 restarts found 4 distinct minima (costs {costs}): the lowest is reported; see 'minima' "
                    "in the result")
    problem._fit = lambda start, loss: first
    assert problem._restart(first, 3, 0, problem._bounds(), "linear") == (
        first, [{"parameters": first.estimates, "cost": 10.0, "starts": 4, "chosen": True}], "")
