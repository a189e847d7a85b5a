"""Hold-out, cross-validation, the bootstrap and model selection, against loops written here.

Each figure is recomputed by the test from its definition with the problem's plain ``solve`` and
``raw_residuals``: the poses split as the seed draws them, every fold fitted on the other poses
and its held-out residuals weighed by the noise the definition names, the rms over every fold and
the standard error of the fold figures, the bootstrap's draws refitted one by one. Small campaigns
(a UR5, 12 poses, a tracker and a camera) keep each test to a second.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, robot_parameters, to_si, unit_scale
from identification.errors import SetupError, SolverError
from identification.fit import fit
from identification.measurements import EdgeMeasurement, PointMeasurement, PoseMeasurement
from identification.measurements.edge import RimTarget
from identification.project import resampling, selection
from identification.project.measurement_files import MeasurementData
from identification.project.poses import pose_index
from identification.project.problem import CalibrationProblem, unit_rms
from identification.project.project_file import CalibrationProject, ModelCandidate
from identification.project.resampling import (
    bootstrap,
    cross_validate,
    fit_and_predict,
    held_out_poses,
    held_out_rows,
    solve_with_validation,
)
from identification.project.selection import CandidateScore, ModelSelection, one_standard_error, select_model

KEYS = ("d_z_mm", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
MORE = (*KEYS, "wrist_1_joint_off_deg")
TRUTH = {"d_z_mm": 0.4, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3}
POSES = 12


@pytest.fixture(scope="module")
def ur5(ur5_robot):
    return ur5_robot


def _readings(robot, measurement, q, truth=TRUTH):
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, tuple(truth)))
    kinematics.set_parameters(to_si(truth))
    out = []
    for row in q:
        kinematics.solve(row)
        out.append(measurement.reading(kinematics, np.zeros(3)))
    return np.array(out)


def _project(robot, *, stated=True, camera=True, seed=1, identify=KEYS, candidates=None, poses=POSES,
             max_evaluations=None):
    """A tracker (0.05 mm) and a camera (0.1 mm, 0.02 deg) at random poses under TRUTH."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (poses, 6))
    measurements = [(PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=0.05 if stated else None),
                     np.array([0.05e-3] * 3))]
    if camera:
        measurements.append((PoseMeasurement("camera", "tool0", noise_mm=0.1 if stated else None,
                                             noise_deg=0.02 if stated else None),
                             np.array([0.1e-3] * 3 + [math.radians(0.02)] * 3)))
    data = []
    for measurement, sigma in measurements:
        observed = _readings(robot, measurement, q) + rng.normal(size=(poses, sigma.size)) * sigma
        data.append(MeasurementData(measurement, q, observed, f"{measurement.name}.csv", tuple(range(2, 2 + poses))))
    candidates = candidates or {}
    return CalibrationProject(
        "calibration.toml", robot, (0.0, 0.0, 0.0), tuple(identify), {}, {}, {}, tuple(data),
        max_evaluations=max_evaluations,
        candidates=tuple(ModelCandidate(name, *((tuple(k[0]), tuple(k[1])) if isinstance(k[0], tuple) else (tuple(k),
                                                                                                      tuple(k))))
                         for name, k in candidates.items()),
    )


def _drawn(project, seed: int, draws: int):
    """The files of each bootstrap draw, written here: ``POSES`` poses drawn with replacement by the
    seed's generator, each with all its rows in every file."""
    rng = np.random.default_rng(seed)
    poses = pose_index(project.measurements)
    for _ in range(draws):
        rows = poses.rows_of(rng.integers(0, POSES, POSES))
        yield [d.subset(rows[i]) for i, d in enumerate(project.measurements)]


def _fold_residuals(project, keys, fitted, held):
    """The held-out rows' raw residuals under a fit of ``keys`` on the fitted poses, and that fit."""
    poses = pose_index(project.measurements)
    rows_fit, rows_held = poses.rows_of(fitted), poses.rows_of(held)
    project = replace(project, identify=tuple(keys))
    solution = project.problem(rows=rows_fit).solve(drop_unobservable=True)
    x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in solution.problem.keys])
    data = [d.subset(rows_held[i]) for i, d in enumerate(project.measurements)]
    held_problem = CalibrationProblem(project.kinematics(), data, solution.problem.keys, {}, {}, {})
    return held_problem.raw_residuals(x), held_problem.raw_residuals(np.zeros(x.size)), solution


def _sigma(data, noise):
    """Each residual component's std under ``{(entry, unit): std in mm or deg}``."""
    out = []
    for d in data:
        scale = {"mm": 1e-3, "deg": math.pi / 180.0}
        out.append(np.array([noise[d.measurement.name, u] * scale[u] for u in d.measurement.units]))
    return out


# ---- splitting the poses ------------------------------------------------------------------------------


@pytest.mark.parametrize("fraction, held", [(0.25, 3), (0.01, 1), (0.99, 11), (0.5, 6)])
def test_the_held_out_poses_are_the_first_of_the_seeds_permutation(ur5, fraction, held):
    project = _project(ur5, camera=False)
    poses = pose_index(project.measurements)
    order = np.random.default_rng(4).permutation(POSES)
    fitted, held_out = held_out_poses(poses, fraction, seed=4)
    np.testing.assert_array_equal(held_out, np.sort(order[:held]))
    np.testing.assert_array_equal(fitted, np.sort(order[held:]))
    rows = held_out_rows(project, fraction, seed=4)
    assert list(rows) == [0]
    np.testing.assert_array_equal(rows[0][0], fitted)  # one file, one row per pose
    np.testing.assert_array_equal(rows[0][1], held_out)


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.2, 1.5])
def test_a_fraction_outside_zero_to_one_is_refused(ur5, fraction):
    poses = pose_index(_project(ur5, camera=False).measurements)
    with pytest.raises(SetupError, match=rf"^here: --validate {fraction:g}: the held-out fraction must be in \(0, 1\)$"):
        held_out_poses(poses, fraction, where="here")


def test_one_pose_cannot_be_split(ur5):
    poses = pose_index(_project(ur5, camera=False, poses=1).measurements)
    with pytest.raises(SetupError, match=r"--validate: 1 pose cannot be split into fitted and held-out poses"):
        held_out_poses(poses, 0.5)
    two = pose_index(_project(ur5, camera=False, poses=2).measurements)
    assert [len(part) for part in held_out_poses(two, 0.9)] == [1, 1]


# ---- fit on some poses, predict the others ------------------------------------------------------------


def test_a_prediction_is_the_held_out_residuals_of_a_fit_on_the_other_poses(ur5):
    project = _project(ur5)
    fitted, held = np.arange(0, 9), np.arange(9, 12)
    prediction = fit_and_predict(project, fitted, held)
    calibrated, nominal, solution = _fold_residuals(project, KEYS, fitted, held)
    assert prediction.names == ("tracker", "camera") and prediction.poses == 3
    assert prediction.solution.fit.estimates == pytest.approx(solution.fit.estimates, rel=1e-9)
    for got, want in zip(prediction.calibrated, calibrated):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)
    for got, want in zip(prediction.nominal, nominal):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)
    sigma = _sigma(prediction.data, {("tracker", "mm"): 0.05, ("camera", "mm"): 0.1, ("camera", "deg"): 0.02})
    for got, want in zip(prediction.sigma, sigma):
        np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-12)
    cost = sum(float(np.sum((r / s) ** 2)) for r, s in zip(calibrated, sigma))
    nominal_cost = sum(float(np.sum((r / s) ** 2)) for r, s in zip(nominal, sigma))
    assert prediction.cost() == pytest.approx(cost, rel=1e-9)
    assert prediction.cost(False) == pytest.approx(nominal_cost, rel=1e-9) and nominal_cost > 10 * cost
    assert prediction.rows == 6 and prediction.components == 3 * 3 + 3 * 6


def test_the_held_out_rows_are_weighed_by_the_noise_estimated_on_the_fitted_poses(ur5):
    project = _project(ur5, stated=False)
    prediction = fit_and_predict(project, np.arange(0, 9), np.arange(9, 12))
    used = {(e.component.name, e.component.unit): e.used for e in prediction.solution.noise}
    for got, want in zip(prediction.sigma, _sigma(prediction.data, used)):
        np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-12)


def test_a_file_without_held_out_rows_is_left_out_of_the_prediction(ur5):
    project = _project(ur5)
    tracker, camera = project.measurements
    late = MeasurementData(camera.measurement, camera.actuated[:6], camera.observed[:6], camera.source,
                           camera.lines[:6])
    partial = CalibrationProject(project.path, ur5, (0.0, 0.0, 0.0), KEYS, {}, {}, {}, (tracker, late))
    prediction = fit_and_predict(partial, np.arange(0, 8), np.arange(8, 12))
    assert prediction.names == ("tracker",) and prediction.rows == 4


# ---- the hold-out check ---------------------------------------------------------------------------------


def test_the_validation_is_the_prediction_in_words_and_figures(ur5):
    project = _project(ur5)
    solution = solve_with_validation(project, 0.25, seed=2)
    fitted, held = held_out_poses(pose_index(project.measurements), 0.25, seed=2)
    calibrated, nominal, _ = _fold_residuals(project, KEYS, fitted, held)
    v = solution.validation
    assert (v.poses, v.fitted_poses, v.rows) == (3, 9, {"tracker": 3, "camera": 3})
    data = [d.subset(held) for d in project.measurements]
    for d, r_cal, r_nom in zip(data, calibrated, nominal):
        assert v.calibrated[d.measurement.name] == pytest.approx(unit_rms(d, r_cal), rel=1e-8)
        assert v.nominal[d.measurement.name] == pytest.approx(unit_rms(d, r_nom), rel=1e-8)
    sigma = _sigma(data, {("tracker", "mm"): 0.05, ("camera", "mm"): 0.1, ("camera", "deg"): 0.02})
    assert v.calibrated_cost == pytest.approx(sum(np.sum((r / s) ** 2) for r, s in zip(calibrated, sigma)), rel=1e-8)
    assert v.nominal_cost == pytest.approx(sum(np.sum((r / s) ** 2) for r, s in zip(nominal, sigma)), rel=1e-8)
    assert v.improved and v.verdict() not in solution.warnings


def test_a_worse_prediction_is_a_warning(ur5):
    """No true error at all and a model fitted to the noise: the nominal model predicts better."""
    project = _project(ur5, camera=False)
    truthless = [MeasurementData(d.measurement, d.actuated, _readings(ur5, d.measurement, d.actuated, {}) +
                                 np.random.default_rng(3).normal(0.0, 0.05e-3, d.observed.shape), d.source, d.lines)
                 for d in project.measurements]
    worse = CalibrationProject(project.path, ur5, (0.0, 0.0, 0.0), MORE, {}, {}, {}, tuple(truthless))
    for seed in range(6):
        solution = solve_with_validation(worse, 0.25, seed=seed)
        assert (solution.warnings[-1] == solution.validation.verdict()) is (not solution.validation.improved)
        if not solution.validation.improved:
            assert "WORSE" in solution.warnings[-1]
            break
    else:
        pytest.fail("no seed made the noise-fitted model predict worse")


# ---- K-fold cross-validation ------------------------------------------------------------------------------


def _folds(seed, folds):
    order = np.random.default_rng(seed).permutation(POSES)
    return [np.sort(order[k::folds]) for k in range(folds)]


def test_cross_validation_is_every_fold_predicted_by_the_others(ur5):
    project = _project(ur5)
    cv = cross_validate(project, 3, seed=5)
    sigma_of = {("tracker", "mm"): 0.05, ("camera", "mm"): 0.1, ("camera", "deg"): 0.02}
    fold_rms, cost, count = [], 0.0, 0
    squares = {("tracker", "mm"): [], ("camera", "mm"): [], ("camera", "deg"): []}
    for held in _folds(5, 3):
        fitted = np.setdiff1d(np.arange(POSES), held)
        calibrated, _, _ = _fold_residuals(project, KEYS, fitted, held)
        data = [d.subset(held) for d in project.measurements]
        c = sum(float(np.sum((r / s) ** 2)) for r, s in zip(calibrated, _sigma(data, sigma_of)))
        n = sum(r.size for r in calibrated)
        fold_rms.append(math.sqrt(c / n))
        cost, count = cost + c, count + n
        for d, r in zip(data, calibrated):
            units = np.array(d.measurement.units)
            for unit, scale in (("mm", 1e-3), ("deg", math.pi / 180.0)):
                if (units == unit).any():
                    squares[d.measurement.name, unit] += list((r[:, units == unit] / scale).ravel() ** 2)
    assert (cv["folds"], cv["poses"], cv["rows"]) == (3, POSES, 2 * POSES)
    assert cv["fold_rms_noise_units"] == pytest.approx(fold_rms, rel=1e-7)
    assert cv["rms_noise_units"] == pytest.approx(math.sqrt(cost / count), rel=1e-7)
    assert cv["se_noise_units"] == pytest.approx(np.std(fold_rms, ddof=1) / math.sqrt(3), rel=1e-6)
    assert cv["rms"] == {
        "tracker": {"rms_mm": pytest.approx(math.sqrt(np.mean(squares["tracker", "mm"])), rel=1e-7)},
        "camera": {"rms_mm": pytest.approx(math.sqrt(np.mean(squares["camera", "mm"])), rel=1e-7),
                   "rms_deg": pytest.approx(math.sqrt(np.mean(squares["camera", "deg"])), rel=1e-7)},
    }
    # other keys: the folds fitted on them
    fewer = cross_validate(project, 3, seed=5, keys=KEYS[:2])
    assert fewer["rms_noise_units"] > cv["rms_noise_units"]


@pytest.mark.parametrize("folds", [1, 13])
def test_folds_outside_two_to_the_poses_are_refused(ur5, folds):
    with pytest.raises(SetupError, match=rf"--folds {folds}: must be between 2 and the number of poses \(12\)"):
        cross_validate(_project(ur5, camera=False), folds)


def test_leave_one_out_is_one_fold_per_pose(ur5):
    cv = cross_validate(_project(ur5, camera=False, poses=5), 5)
    assert cv["folds"] == 5 and len(cv["fold_rms_noise_units"]) == 5 and cv["rows"] == 5


# ---- the bootstrap ----------------------------------------------------------------------------------------


def test_the_bootstrap_refits_the_poses_the_seed_draws(ur5):
    project = _project(ur5)
    solution = project.problem().solve()
    result = bootstrap(solution, 6, seed=3)
    samples = []
    for data in _drawn(project, seed=3, draws=6):
        # weighed by the solution's noise in use (stated), from the nominal start
        refit = fit(CalibrationProblem(project.kinematics(), data, KEYS, {}, {}, {}).evaluate, KEYS, noise_known=True)
        samples.append([refit.estimates[k] for k in KEYS])
    samples = np.array(samples)
    assert (result["resamples"], result["failed"], result["poses"], result["rows"]) == (6, 0, POSES, 2 * POSES)
    assert result["std"] == pytest.approx(dict(zip(KEYS, samples.std(axis=0, ddof=1))), rel=1e-5)
    low, high = np.percentile(samples, [2.5, 97.5], axis=0)
    assert result["interval_95"] == {k: [pytest.approx(a, rel=1e-5), pytest.approx(b, rel=1e-5)]
                                     for k, a, b in zip(KEYS, low, high)}
    # the kinematics is left at the solution
    estimate = {k: solution.fit.estimates[k] * unit_scale(k) for k in KEYS}
    assert solution.problem.kinematics.values == pytest.approx(estimate, rel=1e-12)


def test_failed_resamples_are_counted_and_none_left_is_an_error(ur5, monkeypatch):
    solution = _project(ur5, camera=False).problem().solve()
    calls = []

    def failing_every_other(*args, **kwargs):
        calls.append(1)
        if len(calls) % 2:
            raise SolverError("no")
        return resampling_fit(*args, **kwargs)

    resampling_fit = resampling.fit
    monkeypatch.setattr(resampling, "fit", failing_every_other)
    result = bootstrap(solution, 4, seed=1)
    assert (result["resamples"], result["failed"]) == (2, 2)
    one = bootstrap(solution, 2, seed=1)
    assert one["resamples"] == 1 and one["std"] == {} and set(one["interval_95"]) == set(KEYS)
    monkeypatch.setattr(resampling, "fit", lambda *a, **k: (_ for _ in ()).throw(SolverError("no")))
    with pytest.raises(SolverError, match=r"^bootstrap: none of the 3 resampled fits converged$"):
        bootstrap(solution, 3)


# ---- model selection ---------------------------------------------------------------------------------------


def test_the_one_standard_error_rule_at_its_edges():
    # within: at most the best plus its se; ties in parameters go to the lower rms
    assert one_standard_error([3, 3, 5], [1.1, 1.05, 1.0], [0.1, 0.1, 0.1]) == 1
    assert one_standard_error([3, 5], [1.1, 1.0], [0.2, 0.1]) == 0  # exactly at the limit: within
    assert one_standard_error([3, 5], [1.1000001, 1.0], [0.2, 0.1]) == 1
    # a best se that is not finite counts as zero; a non-finite rms is never chosen unless all are
    assert one_standard_error([3, 5], [1.01, 1.0], [0.5, math.nan]) == 1
    assert one_standard_error([3, 5, 7], [math.nan, 1.2, 1.0], [0.1, 0.1, 0.5]) == 1
    assert one_standard_error([3, 5], [math.nan, math.inf], [0.1, 0.1]) == 0
    # a figure result.json wrote as null (a candidate without held-out figures) is one that is not finite
    assert one_standard_error([3, 5], [None, 1.0], [None, 0.1]) == 1


def test_the_standard_error_of_the_fold_figures():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(selection._se([1.0])) and math.isnan(selection._se([]))
        assert math.isnan(selection._se([1.0, math.nan, 2.0]))
    assert selection._se([1.0, 2.0]) == pytest.approx(0.5)  # std 0.707 over sqrt(2)
    assert selection._se([1.0, 2.0, 4.0]) == pytest.approx(np.std([1.0, 2.0, 4.0], ddof=1) / math.sqrt(3))


def test_held_out_rows_are_weighed_by_the_common_noise():
    """Each component's std scaled by common over used: a file the fold's fit did not use (no fitted
    rows: no noise of its own) keeps its base std times the common noise; one the common noise lacks
    keeps the fold's."""
    edge = EdgeMeasurement("rims", "tool0", [RimTarget((0.3, 0.2, 0.0), 0.05)], noise_deg=0.05)
    data = [MeasurementData(PoseMeasurement("camera", "tool0"), np.zeros((2, 6)), np.zeros((2, 6)), "camera.csv",
                            (2, 3)),
            MeasurementData(edge, np.zeros((2, 6)), np.zeros((2, 1)), "rims.csv", (2, 3))]
    sigma = [np.ones((2, 6)), np.full((2, 1), 2.0)]
    used = {("camera", "mm"): 0.5, ("rims", "deg"): 4.0}
    common = {("camera", "deg"): 3.0, ("rims", "deg"): 2.0}
    out = selection._common_sigma(data, sigma, used, common, ("deg",) * 6)
    np.testing.assert_allclose(out[0], [[1.0 / 0.5] * 3 + [3.0] * 3] * 2)
    np.testing.assert_allclose(out[1], [[2.0 * 2.0 / 4.0]] * 2)
    assert sigma[0].max() == 1.0  # the fold's own arrays are left as they were


def _selection_reference(project, candidates, folds, seed, common):
    """Per candidate: full-data fit rms (mm), held-out rms in mm and in common noise units, and se."""
    out = {}
    poses = pose_index(project.measurements)
    order = np.random.default_rng(seed).permutation(len(poses))
    for name, keys in candidates.items():
        full = replace(project, identify=tuple(keys)).problem().solve(drop_unobservable=True)
        fit_mm = [float(np.sum((a[:, np.array(d.measurement.units) == "mm"] / 1e-3) ** 2))
                  for d, a in zip(full.problem.data, full.after)]
        count_fit = sum(len(d) * list(d.measurement.units).count("mm") for d in full.problem.data)
        fold_noise, fold_mm, cost, count, mm, count_mm = [], [], 0.0, 0, 0.0, 0
        for k in range(folds):
            held = np.sort(order[k::folds])
            fitted = np.setdiff1d(np.arange(len(poses)), held)
            calibrated, _, _ = _fold_residuals(project, keys, fitted, held)
            data = [d.subset(held) for d in project.measurements]
            c = sum(float(np.sum((r / s) ** 2)) for r, s in zip(calibrated, _sigma(data, common)))
            n = sum(r.size for r in calibrated)
            s_mm = sum(float(np.sum((r[:, np.array(d.measurement.units) == "mm"] / 1e-3) ** 2))
                       for d, r in zip(data, calibrated))
            n_mm = sum(r[:, np.array(d.measurement.units) == "mm"].size for d, r in zip(data, calibrated))
            fold_noise.append(math.sqrt(c / n))
            fold_mm.append(math.sqrt(s_mm / n_mm))
            cost, count, mm, count_mm = cost + c, count + n, mm + s_mm, count_mm + n_mm
        out[name] = {
            "fit_rms_mm": math.sqrt(sum(fit_mm) / count_fit), "cv_rms_mm": math.sqrt(mm / count_mm),
            "cv_se_mm": np.std(fold_mm, ddof=1) / math.sqrt(folds), "cv_rms_noise": math.sqrt(cost / count),
            "cv_se_noise": np.std(fold_noise, ddof=1) / math.sqrt(folds), "fold_rms_noise": fold_noise,
            "identified": full.fit.keys,
        }
    return out


def test_every_candidates_figures_are_its_folds_in_the_common_noise(ur5):
    """The common noise: the noise in use of the project's own identify on all the data (here
    estimated: each candidate's own estimate would differ), for every candidate."""
    project = _project(ur5, stated=False, candidates={"more": MORE})
    calls = []
    result = select_model(project, 3, seed=7, progress=lambda *a: calls.append(a))
    own = project.problem().solve(drop_unobservable=True)
    common = {(e.component.name, e.component.unit): e.used for e in own.noise}
    reference = _selection_reference(project, {"identify": KEYS, "more": MORE}, 3, 7, common)
    assert (result.folds, result.poses) == (3, POSES)
    assert [c.name for c in result.candidates] == ["identify", "more"]
    for score in result.candidates:
        want = reference[score.name]
        assert score.identified == want["identified"] and score.n_parameters == len(want["identified"])
        for field in ("fit_rms_mm", "cv_rms_mm", "cv_se_mm", "cv_rms_noise", "cv_se_noise"):
            assert getattr(score, field) == pytest.approx(want[field], rel=1e-6), (score.name, field)
        assert score.fold_rms_noise == pytest.approx(want["fold_rms_noise"], rel=1e-6)
        assert score.failed == "" and score.solution is not None
    chosen = one_standard_error([len(reference[n]["identified"]) for n in reference],
                                [reference[n]["cv_rms_noise"] for n in reference],
                                [reference[n]["cv_se_noise"] for n in reference])
    assert result.recommended == list(reference)[chosen] and result.best.name == result.recommended
    assert calls == [(name, i + 4 * c + 1, 8) for c, name in enumerate(("identify", "more")) for i in range(4)]


def _recording(monkeypatch):
    """``selection.fit_and_predict`` recording each fold's fitted and held poses and options."""
    real = selection.fit_and_predict
    calls = []

    def recorded(project, fitted, held, **kwargs):
        calls.append((np.asarray(fitted), np.asarray(held), kwargs))
        return real(project, fitted, held, **kwargs)

    monkeypatch.setattr(selection, "fit_and_predict", recorded)
    return calls


def test_each_fold_is_fitted_as_the_definition_says(ur5, monkeypatch):
    """Two folds of the seed's permutation (by default seed 0); each fold fit of a candidate's keys,
    warm-started at its full-data solution, the unobservable dropped, in the loss asked for; an edge
    file's noise is on its joints (their units read from the robot)."""
    project = _project(ur5, camera=False, candidates={"more": MORE})
    q = project.measurements[0].actuated
    edge = EdgeMeasurement("rims", "tool0", [RimTarget((0.3, 0.2, 0.0), 0.05)], noise_deg=0.05)
    project = replace(project, measurements=(*project.measurements, MeasurementData(
        edge, q, np.zeros((POSES, 1)), "rims.csv", tuple(range(2, 2 + POSES)))))
    calls = _recording(monkeypatch)
    result = select_model(project, 2, loss="soft_l1")
    order = np.random.default_rng(0).permutation(POSES)
    held = [np.sort(order[0::2]), np.sort(order[1::2])]
    assert len(calls) == 4
    for (fitted, held_poses, kwargs), want, score in zip(calls, held * 2, [result.candidates[0]] * 2 +
                                                                         [result.candidates[1]] * 2):
        np.testing.assert_array_equal(held_poses, want)
        np.testing.assert_array_equal(fitted, np.setdiff1d(np.arange(POSES), want))
        assert kwargs["keys"] == score.identified and kwargs["loss"] == "soft_l1"
        assert kwargs["drop_unobservable"] is True
        assert kwargs["start"] == score.solution.fit.estimates
    assert all(c.solution.fit.loss == "soft_l1" for c in result.candidates)
    assert all(math.isfinite(c.cv_rms_noise) for c in result.candidates)


def test_a_candidate_like_another_is_scored_once_under_its_own_name(ur5):
    project = _project(ur5, camera=False, candidates={"same": (("base-like", "offsets-like"), KEYS),
                                                      "fewer": KEYS[:2]})
    calls = []
    result = select_model(project, 2, seed=1, progress=lambda *a: calls.append(a))
    own, same, _ = result.candidates
    assert same.name == "same" and same.items == ("base-like", "offsets-like") and own.items == KEYS
    assert (same.cv_rms_noise, same.fold_rms_noise, same.solution) == (own.cv_rms_noise, own.fold_rms_noise,
                                                                        own.solution)
    assert len(calls) == 6 and calls[-1][1:] == (6, 6)


def test_selection_json_and_a_failed_fold(ur5, monkeypatch):
    project = _project(ur5, camera=False, candidates={"more": MORE})
    real = selection.fit_and_predict
    folds_seen = []

    def second_fold_fails(project, fitted, held, **kwargs):
        if kwargs["keys"] == MORE:
            folds_seen.append(1)
            if len(folds_seen) == 2:
                raise SolverError("the fold's fit ran out")
        return real(project, fitted, held, **kwargs)

    monkeypatch.setattr(selection, "fit_and_predict", second_fold_fails)
    calls = []
    result = select_model(project, 3, seed=2, progress=lambda *a: calls.append(a))
    own, more = result.candidates
    assert more.failed == "fold 2 of 3: the fold's fit ran out"
    assert calls[4:] == [("more", i, 8) for i in range(5, 9)]  # the failed fold counted too
    assert math.isnan(more.cv_rms_noise) and math.isnan(more.cv_rms_mm) and math.isnan(more.cv_se_noise)
    assert math.isnan(more.fold_rms_noise[1]) and len(more.fold_rms_noise) == 3 and math.isfinite(more.fit_rms_mm)
    assert result.recommended == "identify"
    assert more.to_dict() == {"name": "more", "identify": list(MORE), "n_parameters": 4,
                              "fit_rms_mm": more.fit_rms_mm, "cv_rms_mm": None, "cv_se_mm": None,
                              "cv_rms_noise_units": None, "cv_se_noise_units": None,
                              "failed": "fold 2 of 3: the fold's fit ran out"}
    assert own.to_dict() == {"name": "identify", "identify": list(KEYS), "n_parameters": 3,
                             "fit_rms_mm": own.fit_rms_mm, "cv_rms_mm": own.cv_rms_mm, "cv_se_mm": own.cv_se_mm,
                             "cv_rms_noise_units": own.cv_rms_noise, "cv_se_noise_units": own.cv_se_noise}
    assert result.to_dict() == {"folds": 3, "poses": POSES, "candidates": [own.to_dict(), more.to_dict()],
                                "recommended": "identify"}


def test_a_candidate_whose_full_fit_fails_is_listed_and_never_recommended(ur5, monkeypatch):
    project = _project(ur5, camera=False, candidates={"more": MORE, "again": (("all",), MORE), "fewer": KEYS[:2]})
    real = CalibrationProblem.solve

    def failing(self, **kwargs):
        if self.keys == MORE:
            raise SolverError("budget gone")
        return real(self, **kwargs)

    monkeypatch.setattr(CalibrationProblem, "solve", failing)
    calls = []
    result = select_model(project, 2, progress=lambda *a: calls.append(a))
    _, more, again, fewer = result.candidates
    assert (more.name, more.items, again.name, again.items) == ("more", MORE, "again", ("all",))
    for failed in (more, again):
        assert failed.failed == "budget gone" and failed.solution is None and failed.identified == MORE
        assert all(math.isnan(getattr(failed, f)) for f in ("fit_rms_mm", "cv_rms_mm", "cv_se_mm", "cv_rms_noise",
                                                            "cv_se_noise"))
        assert failed.fold_rms_noise == ()
    assert fewer.failed == "" and math.isfinite(fewer.cv_rms_noise)  # the candidates after it are scored
    assert result.recommended in ("identify", "fewer")
    assert [c[0] for c in calls].count("more") == 3 and calls[-1][1:] == (9, 9)
    # the project's own identify is every candidate's yardstick: its failure is the error
    monkeypatch.setattr(CalibrationProblem, "solve", lambda self, **kwargs: (_ for _ in ()).throw(SolverError("x")))
    with pytest.raises(SolverError, match="^x$"):
        select_model(project, 2)


def test_selection_needs_candidates_and_folds_within_the_poses(ur5):
    with pytest.raises(SetupError) as none:
        select_model(_project(ur5, camera=False), 3)
    assert (none.value.path, none.value.key) == ("calibration.toml", "parameters.candidates")
    assert str(none.value) == ("calibration.toml: parameters.candidates: none declared; model selection weighs "
                               "candidates = { name = [keys and groups], ... } beside identify")
    with pytest.raises(SetupError) as many:
        select_model(_project(ur5, camera=False, candidates={"more": MORE}), 13)
    assert str(many.value) == "calibration.toml: --folds 13: must be between 2 and the number of poses (12)"
    with pytest.raises(SetupError, match="--folds 1: must be between 2"):
        select_model(_project(ur5, camera=False, candidates={"more": MORE}), 1)
    default = select_model(_project(ur5, camera=False, poses=4, candidates={"fewer": KEYS[:2]}))
    assert default.folds == 4  # leave-one-out below 20 poses


def test_scores_in_mm_leave_the_degrees_out(ur5):
    project = _project(ur5)
    score = select_model(replace_candidates(project, {"fewer": KEYS[:2]}), 2, seed=3).candidates[0]
    solution = score.solution
    mm = np.concatenate([a[:, :3].ravel() for a in solution.after]) / 1e-3
    assert score.fit_rms_mm == pytest.approx(math.sqrt(np.mean(mm**2)), rel=1e-9)


def replace_candidates(project, candidates):
    return replace(project, candidates=tuple(ModelCandidate(n, k, k) for n, k in candidates.items()))


def test_a_selection_names_its_best_candidate():
    scores = tuple(CandidateScore(n, (), (), 1.0, 1.0, 0.1, 1.0, 0.1, (), None) for n in ("a", "b"))
    assert ModelSelection(3, 10, scores, "b").best is scores[1]


# ---- the options reach the fits --------------------------------------------------------------------------------

UNSEPARATED = (*KEYS, "shoulder_pan_joint_off_deg", "delta_z_deg")  # the base's yaw and the first joint's offset


def test_the_options_of_a_fit_on_some_poses_reach_its_solve(ur5):
    project = _project(ur5, camera=False, poses=8)
    fitted, held = np.arange(0, 6), np.arange(6, 8)
    states = []
    start = {"d_z_mm": 0.3, "shoulder_lift_joint_off_deg": 0.1, "elbow_joint_off_deg": -0.2}
    prediction = fit_and_predict(project, fitted, held, callback=states.append, start=start, loss="soft_l1")
    np.testing.assert_allclose(states[0].x, [start[k] * unit_scale(k) for k in KEYS])
    assert prediction.solution.fit.loss == "soft_l1" and prediction.solution.minima == ()
    # the kinematics is left at the estimate
    estimate = {k: prediction.solution.fit.estimates[k] * unit_scale(k) for k in KEYS}
    assert prediction.solution.problem.kinematics.values == pytest.approx(estimate, rel=1e-12)
    restarted = fit_and_predict(project, fitted, held, restarts=2, seed=4)
    reference = project.problem(rows=pose_index(project.measurements).rows_of(fitted)).solve(restarts=2, seed=4)
    assert [m["starts"] for m in restarted.solution.minima] == [m["starts"] for m in reference.minima]
    assert [m["cost"] for m in restarted.solution.minima] == pytest.approx([m["cost"] for m in reference.minima])
    assert prediction.solution.problem.threads == 1
    assert fit_and_predict(replace(project, threads=2), fitted, held).solution.problem.threads == 2
    assert solve_with_validation(replace(project, threads=2), 0.25).problem.threads == 2
    default_seed = fit_and_predict(project, fitted, held, restarts=2)
    seed_zero = project.problem(rows=pose_index(project.measurements).rows_of(fitted)).solve(restarts=2, seed=0)
    assert [m["cost"] for m in default_seed.solution.minima] == pytest.approx([m["cost"] for m in seed_zero.minima])


def test_unobservable_keys_are_refused_unless_dropped(ur5):
    from identification.errors import UnobservableError

    project = replace(_project(ur5, camera=False, poses=8, identify=UNSEPARATED), path="ur5.toml")
    fitted, held = np.arange(0, 6), np.arange(6, 8)
    with pytest.raises(UnobservableError, match="^ur5.toml: the data cannot separate"):
        fit_and_predict(project, fitted, held)
    with pytest.raises(UnobservableError):
        solve_with_validation(project, 0.25)
    with pytest.raises(UnobservableError):
        cross_validate(project, 2)
    dropped = fit_and_predict(project, fitted, held, drop_unobservable=True)
    assert [c.key for c in dropped.solution.dropped] == ["delta_z_deg"]
    assert [c.key for c in solve_with_validation(project, 0.25, drop_unobservable=True).dropped] == ["delta_z_deg"]
    assert cross_validate(project, 2, drop_unobservable=True)["folds"] == 2


def test_a_rejected_stated_noise_is_an_error_when_strict(ur5):
    project = _project(ur5, camera=False, poses=8)
    wrong = replace(project, measurements=tuple(
        replace(d, measurement=PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=0.005))
        for d in project.measurements))
    fitted, held = np.arange(0, 6), np.arange(6, 8)
    assert fit_and_predict(wrong, fitted, held).solution.misfit
    assert solve_with_validation(wrong, 0.25).misfit
    with pytest.raises(SolverError, match="--strict: tracker: the residuals say"):
        fit_and_predict(wrong, fitted, held, strict_noise=True)
    with pytest.raises(SolverError, match="--strict: tracker: the residuals say"):
        solve_with_validation(wrong, 0.25, strict_noise=True)


def test_the_budget_and_the_restarts_seed_reach_the_fits(ur5, monkeypatch):
    project = _project(ur5, camera=False, poses=8, max_evaluations=2)
    fitted, held = np.arange(0, 6), np.arange(6, 8)
    with pytest.raises(SolverError, match=r"raise \[fit\] max_evaluations \(now 2\)"):
        fit_and_predict(project, fitted, held)
    seeds = []
    real = CalibrationProblem._restart

    def recorded(self, first, restarts, seed, bounds, loss):
        seeds.append(seed)
        return real(self, first, restarts, seed, bounds, loss)

    monkeypatch.setattr(CalibrationProblem, "_restart", recorded)
    project = _project(ur5, camera=False, poses=8)
    fit_and_predict(project, fitted, held, restarts=1)
    fit_and_predict(project, fitted, held, restarts=1, seed=4)
    solve_with_validation(project, 0.25, restarts=1)
    solve_with_validation(project, 0.25, restarts=1, seed=5)
    assert seeds == [0, 4, 0, 5]


def test_the_options_of_the_hold_out_reach_its_fit(ur5):
    project = _project(ur5, camera=False, poses=8)
    states = []
    solution = solve_with_validation(project, 0.25, callback=states.append, loss="huber", restarts=2, seed=3)
    fitted, _ = held_out_poses(pose_index(project.measurements), 0.25, seed=3)
    assert states and solution.fit.loss == "huber" and solution.validation.fitted_poses == len(fitted) == 6
    reference = project.problem(rows=pose_index(project.measurements).rows_of(fitted)).solve(
        loss="huber", restarts=2, seed=3)
    assert [m["cost"] for m in solution.minima] == pytest.approx([m["cost"] for m in reference.minima])
    default = solve_with_validation(project, 0.25)
    assert default.minima == () and default.validation.poses == 2
    fitted_zero, _ = held_out_poses(pose_index(project.measurements), 0.25, seed=0)
    assert default.validation.fitted_poses == len(fitted_zero)
    assert default.fit.estimates == pytest.approx(solve_with_validation(project, 0.25, seed=0).fit.estimates)


def test_the_splits_name_the_project_and_draw_with_seed_zero_by_default(ur5):
    project = replace(_project(ur5, camera=False, poses=8), path="ur5.toml")
    poses = pose_index(project.measurements)
    for fitted_default, fitted_zero in zip(held_out_poses(poses, 0.5), held_out_poses(poses, 0.5, seed=0)):
        np.testing.assert_array_equal(fitted_default, fitted_zero)
    for default, zero in zip(held_out_rows(project, 0.5)[0], held_out_rows(project, 0.5, seed=0)[0]):
        np.testing.assert_array_equal(default, zero)
    with pytest.raises(SetupError) as raised:
        held_out_rows(project, 1.0)
    assert str(raised.value) == "ur5.toml: --validate 1: the held-out fraction must be in (0, 1)"
    with pytest.raises(SetupError) as raised:
        solve_with_validation(project, 0.0)
    assert str(raised.value).startswith("ur5.toml: --validate 0:")
    with pytest.raises(SetupError) as raised:
        held_out_poses(poses, 0.0)
    assert str(raised.value).startswith("calibration.toml: --validate 0:")
    one = pose_index(_project(ur5, camera=False, poses=1).measurements)
    with pytest.raises(SetupError) as raised:
        held_out_poses(one, 0.5, where="here.toml")
    assert str(raised.value) == "here.toml: --validate: 1 pose cannot be split into fitted and held-out poses"
    with pytest.raises(SetupError) as raised:
        cross_validate(project, 9)
    assert str(raised.value) == "ur5.toml: --folds 9: must be between 2 and the number of poses (8)"


def test_two_folds_their_se_and_the_folds_options(ur5, monkeypatch):
    project = _project(ur5, camera=False, poses=8)
    calls = []
    real = resampling.fit_and_predict

    def recorded(project, fitted, held, **kwargs):
        calls.append(kwargs)
        return real(project, fitted, held, **kwargs)

    monkeypatch.setattr(resampling, "fit_and_predict", recorded)
    cv = cross_validate(project, 2, loss="soft_l1", keys=KEYS[:2])
    assert [c["loss"] for c in calls] == ["soft_l1"] * 2 and [c["keys"] for c in calls] == [KEYS[:2]] * 2
    folds = cv["fold_rms_noise_units"]
    assert len(folds) == 2 and cv["se_noise_units"] == pytest.approx(abs(folds[0] - folds[1]) / 2.0, rel=1e-9)
    calls.clear()
    default = cross_validate(project, 3)  # (seeds 0 and 1 split 8 poses into the same two folds)
    assert default == cross_validate(project, 3, seed=0) != cross_validate(project, 3, seed=1)


def test_folds_of_one_residual_each(ur5):
    """A probe reads one height a pose: leave-one-out folds of one held-out residual each, so each
    fold's rms in noise units is its one residual's size, and the whole rms the root mean square of
    the folds'."""
    from identification.measurements import ContactMeasurement

    probe = ContactMeasurement("probe", "tool0", (0.0, 0.0, 0.05), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), noise_mm=0.05)
    q = np.random.default_rng(6).uniform(-math.pi, math.pi, (6, 6))
    data = MeasurementData(probe, q, np.zeros((6, 0)), "probe.csv", tuple(range(2, 8)))
    project = CalibrationProject("probe.toml", ur5, (0.0, 0.0, 0.0), ("shoulder_lift_joint_off_deg", "probe_bias_mm"),
                                 {}, {}, {}, (data,))
    cv = cross_validate(project, 6)
    assert cv["rows"] == 6 and len(cv["fold_rms_noise_units"]) == 6
    assert cv["rms_noise_units"] == pytest.approx(math.sqrt(np.mean(np.square(cv["fold_rms_noise_units"]))), rel=1e-9)


def test_the_bootstrap_refits_with_the_noise_in_use_from_the_solution(ur5, monkeypatch):
    """Noise estimated: each resample weighed by the solution's noise in use, started at its estimate,
    within the project's budget; by default the seed is 0."""
    project = _project(ur5, stated=False)
    solution = project.problem().solve()
    assert len(set(solution.problem.noise_scale.values())) == 3  # three noises, weighed apart
    calls = []
    real = resampling.fit

    def recorded(evaluate, keys, x0, **kwargs):
        calls.append((np.array(x0), kwargs))
        return real(evaluate, keys, x0, **kwargs)

    monkeypatch.setattr(resampling, "fit", recorded)
    solution.problem.threads = 2  # [fit] threads reaches every refit
    result = bootstrap(solution, 3)
    assert result == bootstrap(solution, 3, seed=0)
    estimate = [solution.fit.estimates[k] * unit_scale(k) for k in KEYS]
    for x0, kwargs in calls:
        np.testing.assert_array_equal(x0, estimate)
        assert kwargs["noise_known"] is True and kwargs["max_evaluations"] == solution.problem.budget
        assert kwargs["threads"] == 2
    samples = []
    for data in _drawn(project, seed=0, draws=3):
        resampled = CalibrationProblem(project.kinematics(), data, KEYS, {}, {}, {},
                                       noise_scale=solution.problem.noise_scale)
        samples.append([real(resampled.evaluate, KEYS, noise_known=True).estimates[k] for k in KEYS])
    assert result["std"] == pytest.approx(dict(zip(KEYS, np.std(samples, axis=0, ddof=1))), rel=1e-5)
    # two refits left give a std
    tried = []

    def every_other(evaluate, keys, x0, **kwargs):
        tried.append(1)
        if len(tried) % 2:
            raise SolverError("no")
        return real(evaluate, keys, x0, **kwargs)

    monkeypatch.setattr(resampling, "fit", every_other)
    two = bootstrap(solution, 4, seed=2)
    assert two["resamples"] == 2 and set(two["std"]) == set(KEYS)
