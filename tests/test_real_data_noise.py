"""Real data: noise estimated or tested per instrument, poses as the unit of resampling, outliers
in noise units, observability at the solution, the evaluation budget.

The references are independent of the fit's own formulas: the true noise of the simulation,
the spread of the estimates over Monte Carlo replications, the pose labels the files were written
with, and the false-alarm rate of a chi-square quantile on pure Gaussian noise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters, to_si
from identification.errors import SolverError
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.poses import pose_index
from identification.project.problem import CalibrationProblem
from identification.project.resampling import bootstrap

KEYS = ("d_z_mm", "delta_x_deg", "delta_y_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg",
        "wrist_1_joint_off_deg")
TRUTH = {"d_z_mm": 0.5, "delta_x_deg": 0.15, "delta_y_deg": -0.1, "shoulder_lift_joint_off_deg": 0.2,
         "elbow_joint_off_deg": -0.3, "wrist_1_joint_off_deg": 0.25}
#: three markers on the tool, read by three instruments of these noises (mm), none stated
MARKERS = {"fine": ((0.05, 0.0, 0.10), 0.05), "mid": ((0.0, 0.06, 0.08), 0.2), "coarse": ((-0.04, -0.03, 0.12), 1.0)}
POSES = 60


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


def _kinematics(robot, keys=KEYS):
    return ClosedChainKinematics(robot, robot_parameters(robot, keys))


def _clean(kinematics, measurements, q, truth=TRUTH):
    """Noise-free readings (SI) of each measurement at every pose, under ``truth``."""
    kinematics.set_parameters(to_si(truth))
    out = {m.name: [] for m in measurements}
    for row in q:
        kinematics.solve(row)
        for m in measurements:
            out[m.name].append(m.reading(kinematics, np.zeros(3)))
    kinematics.set_parameters({k: 0.0 for k in kinematics.parameters.keys})
    return {k: np.array(v) for k, v in out.items()}


def _data(measurement, q, observed, poses=None):
    return MeasurementData(measurement, q, observed, f"{measurement.name}.csv", tuple(range(2, 2 + len(q))), poses)


def _three(stated=None):
    return [PointMeasurement(name, "tool0", point, noise_mm=(stated or {}).get(name))
            for name, (point, _) in MARKERS.items()]


@pytest.fixture(scope="module")
def campaign(ur5):
    rng = np.random.default_rng(2024)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    kinematics = _kinematics(ur5)
    return kinematics, q, _clean(kinematics, _three(), q)


def _noisy(campaign, rng, stated=None):
    kinematics, q, clean = campaign
    return [_data(m, q, clean[m.name] + rng.normal(0.0, MARKERS[m.name][1] * 1e-3, clean[m.name].shape))
            for m in _three(stated)]


@pytest.mark.slow
def test_three_instruments_of_unstated_noise_estimates_and_std_against_monte_carlo(campaign):
    kinematics = campaign[0]
    rng = np.random.default_rng(7)
    estimates, values, stds = [], [], []
    for _ in range(100):
        solution = CalibrationProblem(kinematics, _noisy(campaign, rng), KEYS, {}, {}, {}).solve()
        estimates.append([e.estimated for e in solution.noise])
        values.append([solution.parameters[k] for k in KEYS])
        stds.append([solution.std[k] for k in KEYS])
    truth = np.array([noise for _, noise in MARKERS.values()])
    ratio = np.array(estimates) / truth
    # an estimate on about 177 degrees of freedom has a sampling error of 1 / sqrt(2 x 177) = 5.3 %:
    # within 15 % (2.8 of them) in 99.5 % of replications, so at most 1 in 100 may miss
    assert np.mean(np.abs(ratio - 1.0) < 0.15, axis=0).min() >= 0.99, np.abs(ratio - 1.0).max(axis=0)
    np.testing.assert_allclose(ratio.mean(axis=0), 1.0, atol=0.02)
    np.testing.assert_allclose(ratio.std(axis=0, ddof=1), 1.0 / math.sqrt(2 * 177), rtol=0.25)
    spread = np.array(values).std(axis=0, ddof=1)
    reported = np.array(stds).mean(axis=0)
    np.testing.assert_allclose(reported / spread, 1.0, atol=0.25)
    # and the fit weighs the instruments: the std beat those of a fit on the fine marker alone?
    # (no: all three together carry more information than the fine one alone, never less)
    fine = CalibrationProblem(kinematics, _noisy(campaign, rng)[:1], KEYS, {}, {}, {}).solve()
    assert all(reported[i] <= 1.05 * fine.std[k] for i, k in enumerate(KEYS))


def test_the_noise_table_of_unstated_noise(campaign):
    solution = CalibrationProblem(campaign[0], _noisy(campaign, np.random.default_rng(3)), KEYS, {}, {}, {}).solve()
    noise = solution.to_json()["noise"]
    assert set(noise) == set(MARKERS)
    for name, (_, sigma) in MARKERS.items():
        assert noise[name]["stated_mm"] is None
        assert noise[name]["used_mm"] == pytest.approx(noise[name]["estimated_mm"], rel=0.011)
        assert noise[name]["estimated_mm"] == pytest.approx(sigma, rel=0.15)
        # 180 coordinates less the parameters this instrument spends (its share of 6)
        assert 174.0 < noise[name]["dof"] < 180.0
    assert sum(e.dof for e in solution.noise) == pytest.approx(3 * 3 * POSES - len(KEYS))
    assert not solution.misfit and not solution.outliers()


def test_a_wrong_stated_noise_is_rejected_and_replaced(campaign):
    rng = np.random.default_rng(11)
    # "mid" is really 0.2 mm: stating 0.05 mm is 4 times too small
    data = _noisy(campaign, rng, stated={"fine": 0.05, "mid": 0.05, "coarse": 1.0})
    solution = CalibrationProblem(campaign[0], data, KEYS, {}, {}, {}).solve()
    by_name = {e.component.name: e for e in solution.noise}
    assert by_name["mid"].rejected and not by_name["fine"].rejected and not by_name["coarse"].rejected
    assert by_name["mid"].used == pytest.approx(0.2, rel=0.15)
    assert by_name["fine"].used == 0.05 and by_name["coarse"].used == 1.0
    assert solution.misfit
    message = next(w for w in solution.warnings if "the residuals say" in w)
    assert message.startswith("misfit: mid: the residuals say 0.") and "stated 0.0500 mm" in message
    # the std come from the estimate: as those of the same data with the right noise stated
    right = CalibrationProblem(campaign[0], [
        _data(PointMeasurement(d.measurement.name, "tool0", d.measurement.point, noise_mm=n), d.actuated, d.observed)
        for d, n in zip(data, (0.05, by_name["mid"].used, 1.0))
    ], KEYS, {}, {}, {}).solve()
    for k in KEYS:
        assert solution.std[k] == pytest.approx(right.std[k], rel=0.02)
    with pytest.raises(SolverError, match="--strict: mid: the residuals say"):
        CalibrationProblem(campaign[0], data, KEYS, {}, {}, {}).solve(strict_noise=True)


def test_a_right_stated_noise_passes_and_nothing_changes(campaign):
    data = _noisy(campaign, np.random.default_rng(5), stated={n: s for n, (_, s) in MARKERS.items()})
    problem = CalibrationProblem(campaign[0], data, KEYS, {}, {}, {})
    solution = problem.solve()
    assert not any(e.rejected for e in solution.noise)
    assert [e.used for e in solution.noise] == [0.05, 0.2, 1.0]
    assert solution.fit.noise_known and not solution.misfit


def test_pose_hold_out_never_splits_a_pose(campaign, tmp_path):
    from identification.project.resampling import held_out_poses

    data = _noisy(campaign, np.random.default_rng(1))
    # the third file is read in another order: poses are found by their joint readings
    order = np.random.default_rng(2).permutation(POSES)
    data[2] = _data(data[2].measurement, data[2].actuated[order], data[2].observed[order])
    poses = pose_index(data)
    assert len(poses) == POSES and poses.rows == 3 * POSES
    np.testing.assert_array_equal(poses.of_rows[2], poses.of_rows[0][order])
    for seed in range(5):
        fitted, held = held_out_poses(poses, 0.25, seed)
        assert len(held) == 15 and not set(fitted) & set(held)
        rows_fit, rows_held = poses.rows_of(fitted), poses.rows_of(held)
        for i in range(3):
            assert not set(poses.of_rows[i][rows_fit[i]]) & set(poses.of_rows[i][rows_held[i]])
            assert len(rows_held[i]) == 15
    # a pose column rules: two labels at equal readings are two poses, one label at two readings one
    labels = tuple(f"p{k // 2}" for k in range(POSES))
    labelled = [_data(d.measurement, d.actuated, d.observed, labels) for d in data[:2]]
    index = pose_index(labelled)
    assert len(index) == POSES // 2
    np.testing.assert_array_equal(index.of_rows[0], index.of_rows[1])


def test_validate_and_folds_hold_out_whole_poses_from_the_command_line(campaign, tmp_path, ur5_urdf, capsys):
    import json

    from identification.cli import main
    from identification.project.measurement_files import render_measurement_csv

    kinematics, q, _ = campaign
    tables = []
    for d in _noisy(campaign, np.random.default_rng(4)):
        (tmp_path / f"{d.measurement.name}.csv").write_text(
            render_measurement_csv(kinematics.robot, d.measurement, d.actuated, d.observed))
        point = ", ".join(f"{v * 1e3:.6g}" for v in d.measurement.point)
        tables.append(f'[[measurements]]\nname = "{d.measurement.name}"\ntype = "point"\nframe = "tool0"\n'
                      f'point_mm = [{point}]\ndata = "{d.measurement.name}.csv"\nnoise_mm = "estimate"\n')
    identify = ", ".join(f'"{k}"' for k in KEYS)
    (tmp_path / "c.toml").write_text(
        f'[robot]\nmodel = "{ur5_urdf}"\n\n[parameters]\nidentify = [{identify}]\n\n' + "\n".join(tables))
    out = tmp_path / "r.json"
    assert main(["calibrate", str(tmp_path / "c.toml"), "--quiet", "--validate", "0.25", "--folds", "4",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "mid (mm per coordinate)" in printed and "estimated" in printed
    result = json.loads(out.read_text())
    assert result["poses"] == 45 and result["rows"] == 135
    assert result["validation"]["poses"] == 15 and result["validation"]["rows"] == {n: 15 for n in MARKERS}
    cv = result["cross_validation"]
    assert cv["folds"] == 4 and cv["poses"] == POSES and cv["rows"] == 3 * POSES
    # the model is right: held out, it predicts as well as the noise allows (about 1 in noise units)
    assert 0.85 < cv["rms_noise_units"] < 1.25
    (tmp_path / "budget.toml").write_text((tmp_path / "c.toml").read_text().replace(
        "[parameters]", "[fit]\nmax_evaluations = 2\n\n[parameters]"))
    assert main(["calibrate", str(tmp_path / "budget.toml"), "--quiet"]) == 3
    assert "max_evaluations (now 2)" in capsys.readouterr().err


@pytest.mark.slow
def test_the_pose_bootstrap_agrees_with_the_linearised_std(ur5):
    """Known noise: over poses drawn with replacement, the spread of the refits is the linearised
    std within 20 % (a bootstrap of n poses carries a sampling error of its own, about
    1 / sqrt(2 n): 5 % for 200 poses, plus 1 / sqrt(2 x 200 resamples))."""
    kinematics = _kinematics(ur5)
    poses = 200
    q = np.random.default_rng(21).uniform(-math.pi, math.pi, (poses, 6))
    clean = _clean(kinematics, _three(), q)
    rng = np.random.default_rng(22)
    data = [_data(m, q, clean[m.name] + rng.normal(0.0, MARKERS[m.name][1] * 1e-3, clean[m.name].shape))
            for m in _three({n: s for n, (_, s) in MARKERS.items()})]
    solution = CalibrationProblem(kinematics, data, KEYS, {}, {}, {}).solve()
    spread = bootstrap(solution, 200, seed=1)
    assert spread["poses"] == poses and spread["rows"] == 3 * poses and spread["failed"] == 0
    for k in KEYS:
        assert spread["std"][k] == pytest.approx(solution.std[k], rel=0.2), k


def test_outliers_on_gaussian_rows_are_rare_and_a_gross_one_is_named_by_its_line(ur5):
    kinematics = _kinematics(ur5)
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=0.1)
    rng = np.random.default_rng(0)
    q = rng.uniform(-math.pi, math.pi, (300, 6))
    clean = _clean(kinematics, [marker], q)["tracker"]
    flags = 0
    seeds = 20
    for seed in range(seeds):
        noise = np.random.default_rng(100 + seed).normal(0.0, 1e-4, clean.shape)
        flags += len(CalibrationProblem(kinematics, [_data(marker, q, clean + noise)], KEYS, {}, {}, {}).solve().outliers())
    # 300 rows x 1e-4 = 0.03 false flags expected per fit, 0.6 over the seeds: more than 3 has p < 0.4 %
    assert flags <= 3, flags
    observed = clean + np.random.default_rng(1).normal(0.0, 1e-4, clean.shape)
    observed[41, 2] += 2e-3  # 20 sigma on the z of row 42: line 43 of its file
    unstated = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1))
    for m in (marker, unstated):
        solution = CalibrationProblem(kinematics, [_data(m, q, observed)], KEYS, {}, {}, {}).solve()
        assert [(o["file"], o["line"]) for o in solution.outliers()] == [("tracker.csv", 43)]
        assert any("tracker.csv line 43" in w for w in solution.warnings)


def test_a_far_start_gives_the_keys_and_values_of_a_near_start(ur5):
    """A marker 100 mm off the flange, its position identified. Started at the flange (on the
    wrist's axis), the wrist's offset has no effect and is dropped at the start; at the solution
    it moves the marker, and the key the data cannot separate is the one listed last, as from a
    start at the truth: the same keys and the same values either way."""
    keys = (*KEYS, "wrist_2_joint_off_deg", "wrist_3_joint_off_deg", "tool0_px_mm", "tool0_py_mm", "tool0_pz_mm")
    truth = {**TRUTH, "wrist_2_joint_off_deg": 0.1, "wrist_3_joint_off_deg": -0.2,
             "tool0_px_mm": 100.0, "tool0_py_mm": 5.0, "tool0_pz_mm": 0.0}
    kinematics = _kinematics(ur5, keys)
    marker = PointMeasurement("marker", "tool0", noise_mm=0.05)
    q = np.random.default_rng(8).uniform(-math.pi, math.pi, (40, 6))
    clean = _clean(kinematics, [marker], q, truth)["marker"]
    data = [_data(marker, q, clean + np.random.default_rng(9).normal(0.0, 5e-5, clean.shape))]
    problem = CalibrationProblem(kinematics, data, keys, {}, {}, {})
    assert [c.key for c in problem.observability().dropped] == ["wrist_3_joint_off_deg"]
    far = problem.solve(drop_unobservable=True)
    near = CalibrationProblem(kinematics, data, keys, {}, {}, {}).solve(drop_unobservable=True, start=truth)
    assert [c.key for c in far.dropped] == [c.key for c in near.dropped] == ["tool0_pz_mm"]
    assert far.fit.keys == near.fit.keys
    for k in keys:
        assert far.parameters[k] == pytest.approx(near.parameters[k], abs=1e-7)
        if k in far.fit.keys:
            assert far.parameters[k] == pytest.approx(truth[k], abs=5 * far.std[k])


def test_a_kept_set_that_moves_at_the_solution_refits_from_the_absorbed_values(monkeypatch):
    """A UR10's full geometric model, errors on the keys the nominal model separates: at the
    solution the data separate the elbow's px instead of its rz, so the solve fits a second time.
    That fit starts from the first one's values, each key it now holds moved onto the keys that
    absorb it; started instead from the held keys' nominal values (the path before), it reaches
    the same minimum, in more evaluations."""
    from conftest import robots_share_path
    from delta_pin import expand_keys
    from delta_pin.robots import load_robot

    share = robots_share_path()
    if share is None:
        pytest.skip("example-robot-data is not installed")
    robot = load_robot(share / "example-robot-data/robots/ur_description/urdf/ur10_robot.urdf")
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    rng = np.random.default_rng(0)
    q = rng.uniform(-math.pi, math.pi, (80, 6))
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.02, 0.10), noise_mm=0.01)
    kept = CalibrationProblem(_kinematics(robot, keys), [_data(marker, q, np.zeros((80, 3)))], keys, {}, {}, {}
                              ).observability().kept
    truth = {k: rng.normal(0.0, 0.3) for k in kept}
    clean = _clean(_kinematics(robot, kept), [marker], q, truth)["tracker"]
    data = [_data(marker, q, clean + rng.normal(0.0, 1e-5, clean.shape))]

    def solve():
        counted = []
        problem = CalibrationProblem(_kinematics(robot, keys), data, keys, {}, {}, {})
        return problem.solve(drop_unobservable=True, callback=counted.append), len(counted)

    mapped, mapped_evaluations = solve()
    assert set(mapped.fit.keys) != set(kept)  # the kept set moved: two fits
    monkeypatch.setattr(CalibrationProblem, "_absorbed_start", lambda self, report, x: x)
    nominal, nominal_evaluations = solve()
    assert nominal.fit.keys == mapped.fit.keys
    assert mapped.fit.chi_square == pytest.approx(nominal.fit.chi_square, rel=1e-9)
    for k in mapped.fit.keys:
        assert mapped.parameters[k] == pytest.approx(nominal.parameters[k], abs=1e-6 * mapped.std[k]), k
    assert mapped_evaluations < nominal_evaluations
    # the fitted model puts the marker where the true one does (noise 0.01 mm a coordinate)
    fitted = {k: mapped.parameters[k] for k in mapped.fit.keys}
    predicted = _clean(_kinematics(robot, mapped.fit.keys), [marker], q, fitted)["tracker"]
    assert np.abs(predicted - clean).max() < 3e-5


@pytest.mark.parametrize("seed, absorbed", [(1, False), (3, True)])
def test_a_refit_that_crawls_from_the_absorbed_values_starts_again_from_the_nominal_ones(ur5, seed, absorbed,
                                                                                         monkeypatch):
    """A UR5's full model from 30 poses of 0.5 mm, offsets the only errors: the kept set moves at
    the solution. From the absorbed values the second fit converges within its budget (seed 3) or
    does not (seed 1: large coefficients of a near-degenerate combination throw it where it
    crawls); then the round starts from the nominal values, as without the absorbed start, and
    reaches what that start reaches. Either way the solution keeps the project's budget."""
    from delta_pin import expand_keys
    from identification.project import problem as module

    truth = {"d_z_mm": 0.5, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3,
             "wrist_1_joint_off_deg": 0.25, "wrist_2_joint_off_deg": 0.15}
    keys = expand_keys(ur5, ("base", "offsets", "geometry"))
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (30, 6))
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=0.5)
    clean = _clean(_kinematics(ur5, tuple(truth)), [marker], q, truth)["tracker"]
    data = [_data(marker, q, clean + rng.normal(0.0, 5e-4, clean.shape))]
    attempts = []
    real = CalibrationProblem._absorbed_round

    def recorded(self, *args):
        attempts.append(real(self, *args))
        return attempts[-1]

    def solve(counted):
        problem = CalibrationProblem(_kinematics(ur5, keys), data, keys, {}, {}, {})
        return problem.solve(drop_unobservable=True, callback=counted.append)

    monkeypatch.setattr(CalibrationProblem, "_absorbed_round", recorded)
    with_absorbed = []
    solution = solve(with_absorbed)
    assert len(attempts) == 1 and (attempts[0] is not None) is absorbed
    monkeypatch.setattr(CalibrationProblem, "_absorbed_round", lambda self, *args: None)
    nominal = []
    reference = solve(nominal)
    assert solution.fit.keys == reference.fit.keys
    assert solution.problem.max_evaluations is None and solution.problem.budget == reference.problem.budget
    if absorbed:
        assert len(with_absorbed) < len(nominal)
        assert solution.fit.chi_square == pytest.approx(reference.fit.chi_square, rel=1e-8)
    else:
        # the plain round is the nominal start's, bit for bit, after the attempt's evaluations
        assert solution.parameters == reference.parameters
        # the attempt spent its whole budget, at least _ABSORBED_LEAST evaluations, before the plain round
        assert len(with_absorbed) - len(nominal) >= module._ABSORBED_LEAST


def test_a_solve_does_not_start_from_the_noise_another_solve_left(tmp_path):
    """The xArm's two trackers (one stated, one estimated): a solve with a robust loss moves the
    noise in use; a plain solve after it gives what a fresh problem's plain solve gives (it used to
    start from the robust one's noise and stop within its 1 % of another point: 8 % on the std)."""
    from conftest import example_with_data
    from identification.project.project_file import load_project

    project = example_with_data("xarm7", tmp_path / "xarm7") / "two_trackers.toml"
    fresh = load_project(project).problem().solve(drop_unobservable=True)
    problem = load_project(project).problem()
    robust = problem.solve(drop_unobservable=True, loss="soft_l1")
    assert [n.used for n in robust.noise] != pytest.approx([n.used for n in fresh.noise], rel=1e-3)
    again = problem.solve(drop_unobservable=True)
    assert [n.used for n in again.noise] == [n.used for n in fresh.noise]
    assert again.fit.estimates == fresh.fit.estimates and again.fit.std == fresh.fit.std
