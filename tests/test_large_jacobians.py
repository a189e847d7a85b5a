"""A large Jacobian is worked on through its triangular factor: the same answers, a fraction of the memory.

The functions of :mod:`identification.fit.large_jacobians` are checked against numpy's dense
QR, least squares and hat matrix; a whole calibration solved with the large path forced (the
size limit set to 0) against the same calibration solved densely; and the memory the solve
allocates against the size of its Jacobian (tracemalloc: deterministic, no wall time).
"""

from __future__ import annotations

import math
import tracemalloc
import warnings

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, expand_keys, robot_parameters, unit_scale
from delta_pin.robots import load_robot
from identification.fit import large_jacobians
from identification.fit.observability import analyse_observability
from identification.fit.variance_components import hat_diagonal
from identification.measurements import PointMeasurement
from identification.project import problem as problem_module
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem


def _force_large(monkeypatch) -> None:
    monkeypatch.setattr(large_jacobians, "LARGE_JACOBIAN_BYTES", 0)
    monkeypatch.setattr(problem_module, "LARGE_JACOBIAN_BYTES", 0)
    monkeypatch.setattr(problem_module, "_PART_ROWS", 16)  # several parts per file


def test_triangular_factor_leverages_and_least_squares_match_the_dense_ones(monkeypatch):
    monkeypatch.setattr(large_jacobians, "_BLOCK_ROWS", 37)  # many blocks, the last one short
    rng = np.random.default_rng(1)
    jacobian = rng.normal(size=(500, 6)) * [1.0, 10.0, 0.1, 1.0, 3.0, 1e-3]
    residuals = rng.normal(size=500)
    scales = np.array([1e-3, 1.0, 2.0, 0.5, 1.0, 10.0])
    factor = large_jacobians.triangular_factor(jacobian, scales)
    scaled = jacobian * scales
    np.testing.assert_allclose(factor.T @ factor, scaled.T @ scaled, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.linalg.svd(factor, compute_uv=False), np.linalg.svd(scaled, compute_uv=False),
                               rtol=1e-12)
    augmented = large_jacobians.triangular_factor(jacobian, column=residuals)
    solution, *_ = np.linalg.lstsq(jacobian, residuals, rcond=None)
    unexplained = np.linalg.norm(residuals - jacobian @ solution)
    assert abs(augmented[6, 6]) == pytest.approx(unexplained, rel=1e-12)
    assert np.linalg.norm(augmented[:, 6]) == pytest.approx(np.linalg.norm(residuals), rel=1e-12)
    np.testing.assert_allclose(large_jacobians.leverages(jacobian), hat_diagonal(jacobian), rtol=1e-10, atol=1e-14)
    via_factor = large_jacobians.least_squares_via_factor(jacobian, large_jacobians.triangular_factor(jacobian),
                                                          residuals)
    np.testing.assert_allclose(via_factor, solution, rtol=1e-10)


def test_the_observability_of_a_large_jacobian_is_that_of_the_dense_one(monkeypatch):
    rng = np.random.default_rng(2)
    columns = rng.normal(size=(300, 4))
    jacobian = np.column_stack([columns[:, 0], columns[:, 1], 3.0 * columns[:, 0] + columns[:, 1], columns[:, 2],
                                np.zeros(300), columns[:, 3]])
    keys = ("a_mm", "b_deg", "c_mm", "d", "e", "f_deg")
    dense = analyse_observability(jacobian, keys)
    monkeypatch.setattr(large_jacobians, "LARGE_JACOBIAN_BYTES", 0)
    monkeypatch.setattr(large_jacobians, "_BLOCK_ROWS", 50)
    large = analyse_observability(jacobian, keys)
    assert large.kept == dense.kept == ("a_mm", "b_deg", "d", "f_deg")
    assert [c.key for c in large.dropped] == ["c_mm", "e"]
    for a, b in zip(large.dropped, dense.dropped):
        assert a.absorbed_by == pytest.approx(b.absorbed_by, rel=1e-9)
    np.testing.assert_allclose(large.singular_values[:4], dense.singular_values[:4], rtol=1e-10)


def _arm_problem(poses: int, ur5_urdf) -> CalibrationProblem:
    robot = load_robot(ur5_urdf)
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (poses, 6))
    points = ((0.05, 0.0, 0.1), (-0.04, 0.03, 0.08))
    measurements = [PointMeasurement(f"tracker_{k}", "tool0", p, noise_mm=0.01) for k, p in enumerate(points)]
    zero = np.zeros((poses, 3))
    lines = tuple(range(2, poses + 2))
    clean = [MeasurementData(m, q, zero, f"t{k}.csv", lines) for k, m in enumerate(measurements)]
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    truth = np.array([rng.normal(0.0, 0.2) * unit_scale(k) for k in keys])
    exact = CalibrationProblem(kinematics, clean, keys, {}, {}, {}).raw_residuals(truth)
    data = [MeasurementData(m, q, p + rng.normal(0.0, 1e-5, p.shape), f"t{k}.csv", lines)
            for k, (m, p) in enumerate(zip(measurements, exact))]
    return CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, keys, {}, {}, {})


def test_a_calibration_solved_the_large_way_is_the_dense_one(monkeypatch, ur5_urdf):
    dense = _arm_problem(60, ur5_urdf).solve(drop_unobservable=True)
    _force_large(monkeypatch)
    large = _arm_problem(60, ur5_urdf).solve(drop_unobservable=True)
    assert large.problem.keys == dense.problem.keys
    assert [c.key for c in large.dropped] == [c.key for c in dense.dropped]
    for key in dense.problem.keys:
        std = dense.fit.std[key]
        assert large.fit.estimates[key] == pytest.approx(dense.fit.estimates[key], abs=1e-4 * std)  # within the solver's own tolerance
        assert large.fit.std[key] == pytest.approx(std, rel=1e-8)
    assert large.fit.chi_square == pytest.approx(dense.fit.chi_square, rel=1e-8)
    np.testing.assert_allclose(large.fit.singular_values, dense.fit.singular_values, rtol=1e-8)
    for a, b in zip(large.noise, dense.noise):
        assert a.dof == pytest.approx(b.dof, rel=1e-9)
    assert [a.value for a in large.absorbed] == [a.value for a in dense.absorbed]
    for a, b in zip(large.absorbed, dense.absorbed):
        assert a.leftover == pytest.approx(b.leftover, rel=1e-6, abs=1e-9)
        assert a.shifts == pytest.approx(b.shifts, rel=1e-6)


def _solve_peak(problem: CalibrationProblem) -> tuple[int, int]:
    tracemalloc.start()
    try:
        solution = problem.solve(drop_unobservable=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return peak, solution.fit.jacobian.nbytes


def test_a_large_solve_holds_few_jacobians_at_once(monkeypatch, ur5_urdf):
    dense_peak, jacobian = _solve_peak(_arm_problem(800, ur5_urdf))
    _force_large(monkeypatch)
    monkeypatch.setattr(large_jacobians, "_BLOCK_ROWS", 64)
    large_peak, _ = _solve_peak(_arm_problem(800, ur5_urdf))
    # the full key set's Jacobian (48 keys against the 26 identified: 1.8 of the fit's), the fit's
    # own, and what one block of rows needs (a larger share at this small size); the dense path
    # holds the solver's copies too
    assert large_peak < 5.0 * jacobian
    assert dense_peak > 2.0 * large_peak


def test_a_large_jacobian_is_evaluated_again_at_the_same_point(monkeypatch, ur5_urdf):
    """A large Jacobian is not kept between evaluations (a second copy of it): evaluated twice at the
    same point, the second call computes it again, and gives what the first gave."""
    _force_large(monkeypatch)
    problem = _arm_problem(60, ur5_urdf)
    x = np.full(len(problem.keys), 1e-4)
    first = problem.evaluate(x)
    assert problem._memo[2] is None  # the residuals kept, the Jacobian not
    again = problem.evaluate(x)
    for a, b in zip(first, again):
        assert a is not b and np.array_equal(a, b)


def test_the_gram_factor_is_the_triangular_factor_while_the_columns_stay_apart(monkeypatch):
    """``R^T R = J^T J`` and the singular values of the QR's ``R`` for columns of very different
    norms; declined for a zero column, a non-finite entry, and above the condition it allows
    (columns at unit norm: a pair at angle 1e-6, condition about 1.4e6)."""
    rng = np.random.default_rng(4)
    jacobian = rng.normal(size=(400, 7)) * [1.0, 1e3, 1e-4, 1.0, 30.0, 1e-2, 5.0]
    factor = large_jacobians.gram_factor(jacobian)
    assert np.array_equal(factor, np.triu(factor))
    np.testing.assert_allclose(factor.T @ factor, jacobian.T @ jacobian, rtol=1e-12, atol=0.0)
    qr_factor = np.linalg.qr(jacobian, mode="r")
    np.testing.assert_allclose(np.abs(factor), np.abs(qr_factor), rtol=1e-11, atol=1e-13 * np.abs(qr_factor).max())
    near = np.column_stack([jacobian[:, :2], jacobian[:, 0] + 1e-6 * rng.normal(size=400)])
    assert np.linalg.cond(near / np.linalg.norm(near, axis=0)) > large_jacobians.GRAM_CONDITION
    assert large_jacobians.gram_factor(near) is None
    apart = np.column_stack([jacobian[:, :2], jacobian[:, 0] + 1e-3 * rng.normal(size=400)])
    assert large_jacobians.gram_factor(apart) is not None
    for bad in (0.0, np.nan):
        broken = jacobian.copy()
        broken[:, 3] = bad
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # declined before any division by a zero norm
            assert large_jacobians.gram_factor(broken) is None
    monkeypatch.setattr(large_jacobians, "GRAM_CONDITION", 0.0)
    assert large_jacobians.gram_factor(jacobian) is None


@pytest.mark.parametrize("condition", [0.98e5, 1.02e5])
def test_the_gram_factor_is_declined_from_its_condition_on(condition):
    """Two unit columns ``Q [[1, c], [0, s]]``, whose factor's condition in the 1-norm (numpy's, of
    the 2 x 2 factor) is just below or just above :data:`GRAM_CONDITION`."""
    sine = 2.0 / condition
    corner = np.array([[1.0, math.sqrt(1.0 - sine**2)], [0.0, sine]])
    measured = np.linalg.cond(corner, 1)
    assert abs(measured / condition - 1.0) < 1e-4
    q, _ = np.linalg.qr(np.random.default_rng(5).normal(size=(50, 2)))
    factor = large_jacobians.gram_factor(q @ corner)
    if measured < large_jacobians.GRAM_CONDITION:
        np.testing.assert_allclose(np.abs(factor), corner, rtol=1e-5, atol=1e-12)
    else:
        assert factor is None
