"""What the fit's evaluations keep between calls gives what a fresh computation gives.

A fit evaluates the model at every iteration with new parameter values. The kinematics keeps the
parameters' padded coefficients, rebuilds only the placements whose error changed, and its batch
evaluator reads only those again; the problem writes every block straight into the stacked
Jacobian. Each is checked here against the same quantity computed afresh (a new kinematics set
to the final values, a new batch evaluator, plain Pinocchio, finite differences, a Jacobian with a
planted dependence).
"""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, expand_keys, robot_parameter, robot_parameters, unit_scale
from delta_pin.robots import load_robot
from delta_pin.tree_batch import TreeBatch
from identification.fit.observability import analyse_observability
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

MARKER = np.array([0.05, 0.02, 0.10])  # [m] in tool0


@pytest.fixture(scope="module")
def ur5(ur5_urdf):
    robot = load_robot(ur5_urdf)
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    return robot, keys


def _values(keys, rng, scale=1e-3):
    return {k: float(v) for k, v in zip(keys, rng.normal(0.0, scale, len(keys)))}


def test_effects_are_padded_once_and_read_only(ur5):
    robot, _ = ur5
    parameter = robot_parameter(robot, "elbow_joint_off_deg")
    effects = parameter.effects
    assert effects is parameter.effects  # computed once
    for (kind, name, coefficients), (raw_kind, raw_name, raw) in zip(effects, parameter.effects_raw):
        assert (kind, name) == (raw_kind, raw_name)
        assert coefficients.shape == (9,)
        np.testing.assert_array_equal(coefficients, [*raw, *([0.0] * (9 - len(raw)))])
        with pytest.raises(ValueError):
            coefficients[0] = 1.0


def test_placements_after_a_sequence_of_values_equal_a_fresh_kinematics(ur5):
    robot, keys = ur5
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (40, 6))
    moved = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    first = _values(keys, rng)
    second = dict(first, elbow_joint_px_mm=2e-3, d_z_mm=-1e-3)  # two placements move
    third = {k: v for k, v in second.items() if not k.startswith("wrist_1")}  # one back to nominal
    for values in (first, second, third):
        moved.set_parameters(values)
        got = moved.frame_derivatives_many("tool0", q, keys)
    fresh = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    fresh.set_parameters(third)
    want = fresh.frame_derivatives_many("tool0", q, keys)
    for field in ("position", "rotation", "d_position_d_parameters", "d_rotation_d_parameters",
                  "d_position_d_actuated", "d_rotation_d_actuated"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    # the batch evaluator read what it had to again: it equals one built on the model now
    rebuilt = TreeBatch.build(moved.model)
    for (_, r1, t1, i1), (_, r2, t2, i2) in zip(moved._batch.tree()._joints, rebuilt._joints):
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(t1, t2)
        assert i1 == i2
    for (j1, r1, t1), (j2, r2, t2) in zip(moved._batch.tree()._frames, rebuilt._frames):
        assert j1 == j2
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(t1, t2)
    # and plain Pinocchio puts the tool where the batch does
    data = moved.model.createData()
    full = pin.neutral(moved.model)
    full[:7] = pin.SE3ToXYZQUAT(moved.base_placement())
    for row in (0, 17, 39):
        full[moved._act_q] = q[row]
        pin.framesForwardKinematics(moved.model, data, full)
        np.testing.assert_allclose(got.position[row], data.oMf[robot.frame_id("tool0")].translation, atol=1e-14)


def test_closed_chain_after_a_sequence_of_values_equals_a_fresh_kinematics(delta_robot):
    keys = ("d_x_mm", "d_z_mm", "delta_y_deg", "theta1_off_deg", "theta3_off_deg")
    rng = np.random.default_rng(4)
    moved = ClosedChainKinematics(delta_robot, robot_parameters(delta_robot, keys))
    readings = moved.home_readings + rng.uniform(-0.2, 0.2, (30, 4))
    for values in (_values(keys, rng), _values(keys[:3], rng), {"theta1_off_deg": 2e-3}):
        moved.set_parameters(values)
        got = moved.frame_derivatives_many("laser", readings, keys)
    fresh = ClosedChainKinematics(delta_robot, robot_parameters(delta_robot, keys))
    fresh.set_parameters({"theta1_off_deg": 2e-3})
    want = fresh.frame_derivatives_many("laser", readings, keys)
    np.testing.assert_allclose(got.position, want.position, atol=1e-12)
    np.testing.assert_allclose(got.d_position_d_parameters, want.d_position_d_parameters, atol=1e-9)


def _problem(robot, keys, prior=None, rng=None):
    rng = rng or np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (25, 6))
    points = rng.normal(0.0, 0.5, (25, 3))
    data = MeasurementData(PointMeasurement("tracker", "tool0", MARKER, noise_mm=0.02), q, points, "tracker.csv",
                           tuple(range(2, 27)))
    return CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), [data], keys, {},
                              prior or {}, {})


def test_evaluate_matches_finite_differences_and_hands_out_its_own_arrays(ur5):
    robot, _ = ur5
    keys = ("d_x_mm", "delta_y_deg", "shoulder_lift_joint_off_deg", "elbow_joint_py_mm", "wrist_2_joint_rx_deg")
    problem = _problem(robot, keys, prior={"elbow_joint_py_mm": (1e-3, 2e-3)})
    x = np.array([1e-3, 2e-3, -1e-3, 5e-4, 3e-3])
    r, j = problem.evaluate(x)
    assert r.shape == (25 * 3 + 1,) and j.shape == (76, 5)
    step = 1e-7
    for k in range(len(keys)):
        up, down = x.copy(), x.copy()
        up[k] += step
        down[k] -= step
        numeric = (problem.evaluate(up)[0] - problem.evaluate(down)[0]) / (2 * step)
        np.testing.assert_allclose(j[:, k], numeric, rtol=1e-5, atol=1e-4)
    # the prior's row, written in the test: (x - value) / std and 1 / std
    assert r[-1] == pytest.approx((x[3] - 1e-3) / 2e-3)
    np.testing.assert_array_equal(j[-1], [0.0, 0.0, 0.0, 1.0 / 2e-3, 0.0])
    # what a caller does to the returned arrays does not reach the next evaluation at the same x
    r_again, j_again = problem.evaluate(x)
    r_again[:] = 0.0
    j_again[:] = 0.0
    r_third, j_third = problem.evaluate(x)
    np.testing.assert_array_equal(r_third, r)
    np.testing.assert_array_equal(j_third, j)


def test_compliance_keys_follow_the_held_keys(ur5):
    robot, _ = ur5
    problem = _problem(robot, ("d_x_mm",))
    assert problem.compliance_keys == {}
    problem.known = {"elbow_joint_k_deg_per_Nm": 0.0}  # what the hold-out does to its problem
    assert problem.compliance_keys == {"elbow_joint_k_deg_per_Nm": 2}


def test_observability_finds_a_planted_combination():
    rng = np.random.default_rng(7)
    columns = rng.normal(size=(60, 4))
    planted = 2.0 * columns[:, 0] - 0.5 * columns[:, 2]
    jacobian = np.column_stack([columns[:, 0], columns[:, 1], columns[:, 2], planted, columns[:, 3]])
    keys = ("a", "b", "c", "d", "e")  # unitless keys: scale 1
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("a", "b", "c", "e")
    (combination,) = report.dropped
    assert combination.key == "d"
    assert combination.absorbed_by == pytest.approx({"a": 2.0, "c": -0.5})


@pytest.mark.parametrize("observer", ["world", "wrist_1_link"])
def test_placements_alone_are_the_placements_of_the_derivatives(ur5, observer):
    robot, keys = ur5
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    kinematics.set_parameters(_values(keys, np.random.default_rng(8)))
    q = np.random.default_rng(9).uniform(-np.pi, np.pi, (30, 6))
    measurement = PointMeasurement("tracker", "tool0", MARKER, observer=observer)
    alone = measurement.placements_at(kinematics, q)
    full = measurement.frames_at(kinematics, q, keys)
    np.testing.assert_array_equal(alone.position, full.position)
    np.testing.assert_array_equal(alone.rotation, full.rotation)
    observed = np.zeros((30, 3))
    np.testing.assert_array_equal(measurement.residuals(alone, observed).value,
                                  measurement.residuals(full, observed).value)


def test_closed_chain_placements_alone_are_those_of_the_derivatives(delta_robot):
    keys = ("d_x_mm", "theta2_off_deg")
    kinematics = ClosedChainKinematics(delta_robot, robot_parameters(delta_robot, keys))
    kinematics.set_parameters({"d_x_mm": 1e-3, "theta2_off_deg": 2e-3})
    readings = kinematics.home_readings + np.random.default_rng(10).uniform(-0.2, 0.2, (20, 4))
    from identification.measurements import DistanceMeasurement

    measurement = DistanceMeasurement("plane", "laser", plane_point=(0.0, 0.0, -0.65), plane_normal=(0.0, 0.0, 1.0))
    full = measurement.frames_at(kinematics, readings, keys)
    alone = measurement.placements_at(kinematics, readings)
    np.testing.assert_allclose(alone.position, full.position, atol=1e-13)
    np.testing.assert_allclose(alone.rotation, full.rotation, atol=1e-13)


@pytest.fixture(scope="module")
def delta4_project(tmp_path_factory):
    from conftest import example_with_data
    from identification.project.project_file import load_project

    folder = example_with_data("delta4_laser", tmp_path_factory.mktemp("delta4") / "delta4_laser")
    return load_project(folder / "calibration.toml")


def _batches(monkeypatch) -> list[int]:
    """The rows of every batch the closed chains solve from here on."""
    from delta_pin.chain_batch import ChainBatch

    rows: list[int] = []
    solve_together = ChainBatch.solve_together

    def counted(self, k, fids, targets, readings, derivatives, **options):
        rows.append(len(readings))
        return solve_together(self, k, fids, targets, readings, derivatives, **options)

    monkeypatch.setattr(ChainBatch, "solve_together", counted)
    return rows


def test_files_measuring_one_frame_are_solved_in_one_batch_as_each_alone(delta4_project, monkeypatch):
    """The Delta 4's plane distances and rim crossings both measure the laser: one batch of all
    their rows gives the residuals and Jacobian that a batch per file gives."""
    together = delta4_project.problem()
    alone = delta4_project.problem()
    sizes = [len(d) for d in together.data]
    assert len(sizes) == 2 and len({d.measurement.frame for d in together.data}) == 1
    x, y = np.random.default_rng(6).normal(0.0, 1e-4, (2, len(together.keys)))
    together.evaluate(np.zeros(len(x)))  # from home once: then every row starts from its last solution
    rows = _batches(monkeypatch)
    r, j = together.evaluate(x)
    raw = together.raw_residuals(y)  # not x: its values would be the evaluation's, kept
    assert rows == [sum(sizes), sum(sizes)]
    monkeypatch.setattr(CalibrationProblem, "_together", lambda self, files, keys: {})
    alone.evaluate(np.zeros(len(x)))
    rows.clear()
    r_alone, j_alone = alone.evaluate(x)
    raw_alone = alone.raw_residuals(y)
    assert rows == [*sizes, *sizes]
    assert np.allclose(r, r_alone, rtol=0.0, atol=1e-9) and np.allclose(j, j_alone, rtol=1e-9, atol=1e-9)
    for a, b in zip(raw, raw_alone):
        assert np.allclose(a, b, rtol=0.0, atol=1e-12)


def test_a_row_that_cannot_close_in_a_shared_batch_is_named_by_its_own_file_and_row(delta4_project):
    from dataclasses import replace

    from identification.errors import SolverError

    problem = delta4_project.problem()
    plane, edges = problem.data
    actuated = np.array(edges.actuated)
    actuated[5] = (2.8, 0.0, 0.0, 0.0)  # the first arm near its reach: 10 deg more and the loop cannot close
    problem = CalibrationProblem(problem.kinematics, [plane, replace(edges, actuated=actuated)], problem.keys,
                                 {}, {}, {}, problem.source)
    x = np.where(np.array(problem.keys) == "theta1_off_deg", np.radians(10.0), 0.0)
    for call in (problem.evaluate, problem.raw_residuals):
        with pytest.raises(SolverError, match="^" + re.escape(f"{edges.where(5)}: loops do not close")):
            call(x)


@pytest.mark.parametrize("robot", ["ur5", "delta4"])
def test_the_residuals_before_are_the_nominal_models(robot, ur5, delta4_project):
    """From the nominal start, the residuals "before" come from the solve's first evaluation: what a
    fresh problem's residuals at the nominal values are, bit for bit for a tree (a closed chain's to
    Newton's tolerance: its loops may close from other starts)."""
    if robot == "ur5":
        arm, keys = ur5
        rng = np.random.default_rng(12)
        q = rng.uniform(-np.pi, np.pi, (30, 6))
        kinematics = ClosedChainKinematics(arm, robot_parameters(arm, keys))
        kinematics.set_parameters(_values(keys, rng))
        points = kinematics.frame_placements_many("tool0", q)[0] + rng.normal(0.0, 1e-5, (30, 3))
        measurement = PointMeasurement("tracker", "tool0", noise_mm=0.01)
        data = [MeasurementData(measurement, q, points, "tracker.csv", tuple(range(2, 32)))]

        def fresh():
            return CalibrationProblem(ClosedChainKinematics(arm, robot_parameters(arm, keys)), data, keys, {}, {}, {})
    else:
        def fresh():
            return delta4_project.problem()
    solution = fresh().solve(drop_unobservable=True)
    reference = fresh().raw_residuals(np.zeros(len(fresh().keys)))
    started = fresh().solve(drop_unobservable=True, start={"d_x_mm": 0.01})  # not from the nominal values
    for before, elsewhere, nominal in zip(solution.before, started.before, reference, strict=True):
        assert np.allclose(elsewhere, nominal, rtol=0.0, atol=1e-12)
        if robot == "ur5":
            assert np.array_equal(before, nominal)
        else:
            assert np.allclose(before, nominal, rtol=0.0, atol=1e-12)


def _simulated(robot, keys, poses=30, seed=21):
    """A UR5 tracker campaign whose model is off in every key (0.5 mm or so), 0.01 mm of noise."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (poses, 6))
    truth = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    truth.set_parameters(_values(keys, rng, 5e-4))
    positions, rotations = truth.frame_placements_many("tool0", q)
    points = positions + rotations @ MARKER + rng.normal(0.0, 1e-5, (poses, 3))
    measurement = PointMeasurement("tracker", "tool0", MARKER, noise_mm=0.01)
    return [MeasurementData(measurement, q, points, "tracker.csv", tuple(range(2, poses + 2)))]


@pytest.mark.parametrize("below", [0, 1])
def test_a_fit_evaluates_no_point_twice(ur5, monkeypatch, below):
    """The solver asks for the residuals at trial points and for the Jacobian at its best point,
    which after a rejected trial is the point before: no parameter values are evaluated twice while
    the Jacobian is at most ``KEPT_JACOBIAN_BYTES``; one byte above it the point before is not kept,
    and the solver's return to it is evaluated again."""
    from identification.fit import large_jacobians
    from identification.fit.least_squares import fit

    robot, keys = ur5
    kept = ("d_x_mm", "d_y_mm", "delta_z_deg", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg")
    problem = CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, kept)),
                                 _simulated(robot, kept), kept, {}, {}, {})
    monkeypatch.setattr(large_jacobians, "KEPT_JACOBIAN_BYTES", problem.evaluate(np.zeros(len(kept)))[1].nbytes - below)
    problem.set_noise_scale({key: 1.5 for key in problem.noise_scale})  # nothing kept from that evaluation
    seen = []

    def evaluate(x):
        seen.append(np.array(x))
        return problem.evaluate(x)

    result = fit(evaluate, kept, np.full(len(kept), 0.05), noise_known=True)
    assert result.evaluations >= 3
    assert (len({x.tobytes() for x in seen}) == len(seen)) is (below == 0)
    # the solver's last trial was rejected: the solution is the problem's evaluation before the last,
    # which it answers from what it kept (above the limit the fit evaluated it again, last)
    points = [x.tobytes() for x in seen]
    solution = result.x().tobytes()
    if below == 0:
        assert points.index(solution) == len(points) - 2
    else:
        assert points[-1] == solution and points.count(solution) == 2
    parts = []
    monkeypatch.setattr(problem, "_residual_parts", lambda *args: parts.append(1) or
                        CalibrationProblem._residual_parts(problem, *args))
    r, j = problem.evaluate(result.x())
    assert parts == []
    np.testing.assert_array_equal(r, result.residuals)
    np.testing.assert_array_equal(j, result.jacobian)
    # the solution the result carries is the solver's own point, the estimates those values in units
    np.testing.assert_array_equal(result.x(), result.solution_si)
    np.testing.assert_allclose(result.x(), [result.estimates[k] * (1e-3 if k.endswith("_mm") else np.pi / 180)
                                            for k in kept], rtol=1e-15)


def test_the_kept_problem_starts_from_the_analysed_evaluation_and_weights_keep_or_drop_it(ur5):
    """The kept keys' problem at the point the observability was analysed at reads that evaluation's
    columns: what a fresh problem on the kept keys computes there. Setting the same weights keeps an
    evaluation; other weights evaluate again, with them."""
    robot, keys = ur5
    data = _simulated(robot, keys)
    problem = CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, keys, {}, {}, {})
    report = problem.observability()
    assert report.dropped
    kept = problem._kept(report)
    r, j = kept.evaluate(np.zeros(len(kept.keys)))
    fresh = CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, report.kept,
                               {c.key: 0.0 for c in report.dropped}, {}, {})
    r_fresh, j_fresh = fresh.evaluate(np.zeros(len(fresh.keys)))
    np.testing.assert_allclose(r, r_fresh, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(j, j_fresh, rtol=1e-12, atol=1e-9 * np.abs(j_fresh).max())
    # the same weights: the evaluation kept is returned as it was
    x = np.full(len(kept.keys), 1e-4)
    first = kept.evaluate(x)[0]
    memo = kept._memo
    kept.set_noise_scale(dict(kept.noise_scale))
    assert kept._memo is memo
    np.testing.assert_array_equal(kept.evaluate(x)[0], first)
    # twice the noise: half the weighted residuals, from a new evaluation, also at the point before
    # the last (kept beside it until then)
    kept.evaluate(2.0 * x)
    assert kept._remembered(x) is not None
    kept.set_noise_scale({key: 2.0 for key in kept.noise_scale})
    assert "_memo" not in kept.__dict__ and kept._remembered(x) is None
    np.testing.assert_allclose(kept.evaluate(x)[0], first / 2.0, rtol=1e-15)


def test_a_problem_on_fewer_keys_has_the_noise_it_is_handed(delta4_project):
    """The rim crossings' noise is the joint noise carried through the nominal sensitivity (a solve
    at the nominal values): a problem on some of the keys, the others held at their nominal 0,
    computes the same noise, so the kept problem and the absorption's wider one are handed it."""
    problem = delta4_project.problem()
    assert any(d.measurement.noise_on_joints for d in problem.data)
    kept = problem.keys[:-2]
    held = {k: 0.0 for k in problem.keys[-2:]}
    fresh = CalibrationProblem(problem.kinematics, problem.data, kept, held, {}, {})
    handed = CalibrationProblem(problem.kinematics, problem.data, kept, held, {}, {}, base_sigma=problem._base_sigma)
    for computed, given, own in zip(fresh._base_sigma, handed._base_sigma, problem._base_sigma, strict=True):
        np.testing.assert_allclose(computed, own, rtol=1e-12, atol=0.0)
        assert given is own
    np.testing.assert_allclose(fresh.evaluate(np.zeros(len(kept)))[0], handed.evaluate(np.zeros(len(kept)))[0],
                               rtol=1e-12, atol=1e-12)


def test_a_fit_through_unconfirmed_steps_ends_where_one_through_confirmed_steps_does(delta4_project, monkeypatch):
    """The fit's trial points let the Delta 4's loops take Newton's last step unconfirmed (a tree
    pass less). Such an evaluation is not kept for later calls, the statistics come from the
    solution evaluated closed (the same residuals and Jacobian as a fresh problem's there, to
    1e-10), and the fit ends where one whose every step is confirmed ends: estimates within 1e-9 of
    their std, the same std to 1e-9, in as many evaluations."""
    import delta_pin.chain_batch as chain_batch
    from identification.project.problem import CalibrationProblem

    evaluate = CalibrationProblem.evaluate
    unconfirmed = []

    def recorded(self, x, keys=None, trial=False):
        out = evaluate(self, x, keys, trial)
        if self.kinematics.took_unconfirmed_step:
            assert trial and self._remembered(x) is None
            unconfirmed.append(np.array(x))
        return out

    monkeypatch.setattr(CalibrationProblem, "evaluate", recorded)
    fast = delta4_project.problem().solve().fit
    assert unconfirmed
    monkeypatch.setattr(chain_batch, "UNCONFIRMED_MARGIN", np.inf)
    unconfirmed.clear()
    confirmed = delta4_project.problem().solve().fit
    assert not unconfirmed
    assert fast.evaluations == confirmed.evaluations
    for key in confirmed.keys:
        assert abs(fast.estimates[key] - confirmed.estimates[key]) <= 1e-9 * confirmed.std[key], key
        assert fast.std[key] == pytest.approx(confirmed.std[key], rel=1e-9), key
    x = np.array([fast.estimates[key] * unit_scale(key) for key in fast.keys])
    r, j = delta4_project.problem().evaluate(x)
    assert np.abs(j - fast.jacobian).max() <= 1e-10 * np.abs(j).max()
    assert np.abs(r - fast.residuals).max() <= 1e-10 * np.abs(r).max()


def test_a_solution_whose_trial_evaluation_was_unconfirmed_takes_its_statistics_from_a_closed_one(
        delta4_project, monkeypatch):
    """When the solver's own evaluation at its solution took an unconfirmed step, the fit's
    statistics come from that point evaluated again with every step confirmed. Here every trial
    evaluation says it took one, with a Jacobian 1 % off: the fit still ends on the minimum, and its
    Jacobian and covariance are those of a fresh problem's evaluation there (to 1e-9), kept for the
    next call; the kinematics is left confirming every step."""
    from identification.project.problem import CalibrationProblem

    evaluated = CalibrationProblem._evaluated

    def loose(self, x, keys):
        r, j, raw = evaluated(self, x, keys)
        if self.kinematics.allow_unconfirmed_step:
            self.kinematics.took_unconfirmed_step = True
            j = j * 1.01
        return r, j, raw

    monkeypatch.setattr(CalibrationProblem, "_evaluated", loose)
    problem = delta4_project.problem()
    fit = problem._fit(np.zeros(len(problem.keys)), "linear")
    assert problem.kinematics.allow_unconfirmed_step is False
    assert problem._remembered(fit.solution_si) is not None
    r, j = delta4_project.problem().evaluate(fit.solution_si)
    assert np.abs(fit.jacobian - j).max() <= 1e-9 * np.abs(j).max()
    assert np.abs(fit.residuals - r).max() <= 1e-9 * np.abs(r).max()
    np.testing.assert_allclose(fit.covariance, np.linalg.inv(j.T @ j), rtol=1e-8, atol=0.0)
    monkeypatch.setattr(CalibrationProblem, "_evaluated", evaluated)
    exact = delta4_project.problem()._fit(np.zeros(len(problem.keys)), "linear")
    for key in exact.keys:
        assert abs(fit.estimates[key] - exact.estimates[key]) <= 1e-6 * exact.std[key], key
