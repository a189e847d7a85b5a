"""What the data can separate, against Jacobians whose dependences are written here.

Each Jacobian is built from chosen columns in key units (one mm, one degree), so which key is a
combination of which, and with what coefficients, is known before the analysis runs; the null
space is checked against the product with the Jacobian, the singular values against numpy's SVD,
and the dependence tolerance on both sides of its limit.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from delta_pin import unit_scale
from identification.fit.observability import DEPENDENCE_TOLERANCE, Combination, analyse_observability

KEYS = ("a_mm", "b_deg", "c_mm", "d_deg")
SCALES = np.array([unit_scale(k) for k in KEYS])


def _columns(m: int = 12, seed: int = 1) -> np.ndarray:
    """(m, 4) independent columns, per unit of each key, of unequal sizes."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, 4)) * np.array([1.0, 3.0, 0.5, 2.0])


def _jacobian(per_unit: np.ndarray, keys=KEYS) -> np.ndarray:
    """The SI Jacobian whose columns per unit of each key are ``per_unit``."""
    return per_unit / np.array([unit_scale(k) for k in keys])


def _orthogonal(vector: np.ndarray, seed: int = 9) -> np.ndarray:
    """A unit vector orthogonal to ``vector``."""
    other = np.random.default_rng(seed).normal(size=vector.size)
    other -= vector * (other @ vector) / (vector @ vector)
    return other / np.linalg.norm(other)


@pytest.mark.parametrize("rows", [12, 3])  # through the triangular factor, and fewer rows than keys
def test_a_combination_of_earlier_keys_is_dropped_with_its_coefficients_in_key_units(rows):
    per_unit = _columns(rows)
    per_unit[:, 2] = 2.0 * per_unit[:, 0] - 0.5 * per_unit[:, 1]  # 1 mm of c acts as 2 mm of a and -0.5 deg of b
    report = analyse_observability(_jacobian(per_unit), KEYS)
    assert report.keys == KEYS and report.kept == ("a_mm", "b_deg", "d_deg") and not report.separable
    (combination,) = report.dropped
    assert combination.key == "c_mm"
    assert list(combination.absorbed_by) == ["a_mm", "b_deg"]
    assert combination.absorbed_by == pytest.approx({"a_mm": 2.0, "b_deg": -0.5}, rel=1e-10)
    assert combination.describe() == "c_mm cannot be separated from +2 a_mm -0.5 b_deg"
    assert combination.absorbed_text() == "c_mm absorbed by a_mm, b_deg"
    assert report.message() == ("the data cannot separate 1 combination(s): c_mm cannot be separated from +2 a_mm "
                                "-0.5 b_deg; drop c_mm (or use --drop-unobservable)")
    # the null direction: 1 unit of c, -2 of a, +0.5 of b leaves the data unchanged
    np.testing.assert_allclose(report.null_space[:, 0], [-2.0, 0.5, 1.0, 0.0], rtol=1e-10, atol=1e-12)
    assert np.linalg.norm(per_unit @ report.null_space) < 1e-12 * np.linalg.norm(per_unit)
    np.testing.assert_allclose(report.singular_values, np.linalg.svd(per_unit, compute_uv=False), rtol=1e-12,
                               atol=1e-12)
    assert report.condition_number == math.inf


def test_the_key_listed_first_is_kept_and_coefficients_are_sorted_by_size_in_words():
    per_unit = _columns()
    per_unit[:, 0] = 0.25 * per_unit[:, 1] - 3.0 * per_unit[:, 3]
    keys = ("b_deg", "d_deg", "c_mm", "a_mm")  # a listed last: a is the one dropped
    jacobian = _jacobian(per_unit[:, [1, 3, 2, 0]], keys)
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("b_deg", "d_deg", "c_mm")
    assert report.dropped[0].describe() == "a_mm cannot be separated from -3 d_deg +0.25 b_deg"
    # the same data in the other order drops d instead: which one goes is the order's choice
    swapped = analyse_observability(_jacobian(per_unit), KEYS)
    assert swapped.kept == ("a_mm", "b_deg", "c_mm")
    assert swapped.dropped[0].absorbed_by == pytest.approx({"a_mm": -1 / 3, "b_deg": 0.25 / 3}, rel=1e-10)


def test_a_key_without_effect_is_dropped_alone_and_several_are_dropped_at_once():
    per_unit = _columns()
    per_unit[:, 1] = 0.0
    per_unit[:, 3] = per_unit[:, 0] + per_unit[:, 2]
    report = analyse_observability(_jacobian(per_unit), KEYS)
    assert report.kept == ("a_mm", "c_mm")
    assert [c.key for c in report.dropped] == ["b_deg", "d_deg"]
    assert report.dropped[0] == Combination("b_deg")
    assert report.dropped[0].describe() == "b_deg has no effect on these data"
    assert report.dropped[0].absorbed_text() == "b_deg (no effect on these data)"
    assert report.dropped[1].absorbed_by == pytest.approx({"a_mm": 1.0, "c_mm": 1.0}, rel=1e-10)
    assert report.message().startswith("the data cannot separate 2 combination(s): b_deg has no effect on these "
                                       "data; d_deg cannot be separated from ")
    assert report.message().endswith("; drop b_deg, d_deg (or use --drop-unobservable)")
    null = report.null_space
    assert null.shape == (4, 2)
    np.testing.assert_allclose(null[:, 0], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(null[:, 1], [-1.0, 0.0, -1.0, 1.0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("relative, kept", [(1e-8, True), (1e-10, False)])
def test_a_small_column_is_kept_above_the_tolerance_of_the_largest_and_dropped_below(relative, kept):
    per_unit = _columns()
    # independent of the others, but small: its norm a fraction of the largest column's
    small = _orthogonal(per_unit[:, 0])
    largest = np.linalg.norm(per_unit, axis=0).max()
    per_unit[:, 3] = small * relative * largest
    report = analyse_observability(_jacobian(per_unit), KEYS)
    assert ("d_deg" in report.kept) is kept
    if not kept:
        assert report.dropped == (Combination("d_deg"),)


@pytest.mark.parametrize("distance, kept", [(3e-9, True), (3e-10, False)])
def test_a_column_this_close_to_the_span_of_earlier_ones_is_kept_or_dropped(distance, kept):
    """The relative distance of a column to the span of the columns kept before it decides, at
    DEPENDENCE_TOLERANCE: one at 3 times the tolerance is kept, one at 0.3 of it dropped."""
    assert DEPENDENCE_TOLERANCE == 1e-9
    per_unit = _columns()[:, :2].copy()
    inside = per_unit[:, 0] / np.linalg.norm(per_unit[:, 0])
    away = _orthogonal(inside)
    away -= per_unit[:, 1] * (away @ per_unit[:, 1]) / (per_unit[:, 1] @ per_unit[:, 1])
    away -= inside * (away @ inside)
    away /= np.linalg.norm(away)
    column = 5.0 * (math.sqrt(1.0 - distance**2) * inside + distance * away)
    keys = ("a_mm", "b_deg", "c_mm")
    report = analyse_observability(_jacobian(np.column_stack([per_unit, column]), keys), keys)
    assert ("c_mm" in report.kept) is kept
    if not kept:
        assert report.dropped[0].absorbed_by == pytest.approx({"a_mm": 5.0 / np.linalg.norm(per_unit[:, 0])},
                                                              rel=1e-6)
    # a looser tolerance drops both
    assert "c_mm" not in analyse_observability(_jacobian(np.column_stack([per_unit, column]), keys), keys,
                                               tolerance=1e-8).kept


def test_a_negligible_coefficient_is_left_out_of_the_combination():
    """Coefficients below 1e-6 of the largest are rounding, not part of what absorbs the key."""
    per_unit = _columns()
    per_unit[:, 2] = per_unit[:, 0] + 1e-8 * per_unit[:, 1]
    per_unit[:, 3] = per_unit[:, 0] + 1e-4 * per_unit[:, 1]
    report = analyse_observability(_jacobian(per_unit), KEYS)
    assert [c.key for c in report.dropped] == ["c_mm", "d_deg"]
    assert list(report.dropped[0].absorbed_by) == ["a_mm"]
    assert report.dropped[1].absorbed_by == pytest.approx({"a_mm": 1.0, "b_deg": 1e-4}, rel=1e-6)


def test_a_separable_jacobian_keeps_every_key_with_its_condition_number():
    per_unit = _columns()
    report = analyse_observability(_jacobian(per_unit), KEYS)
    singular = np.linalg.svd(per_unit, compute_uv=False)
    assert report.separable and report.kept == KEYS and report.dropped == ()
    assert report.condition_number == pytest.approx(singular[0] / singular[-1], rel=1e-12)
    assert report.null_space.shape == (4, 0)
    # in SI the columns differ by 17.45 (deg against mm): the analysis works per unit of each key
    assert report.singular_values == pytest.approx(singular, rel=1e-12)


def test_no_keys_and_no_effect_at_all():
    empty = analyse_observability(np.zeros((5, 0)), ())
    assert empty.kept == () and empty.dropped == () and empty.separable
    assert empty.singular_values.size == 0 and empty.condition_number == math.inf
    nothing = analyse_observability(np.zeros((5, 2)), ("a_mm", "b_deg"))
    assert nothing.kept == () and nothing.dropped == (Combination("a_mm"), Combination("b_deg"))
    np.testing.assert_array_equal(nothing.singular_values, [0.0, 0.0])
    assert nothing.condition_number == math.inf


# ---- exactly at the limits, and the smallest cases ------------------------------------------------


def test_a_column_exactly_at_the_tolerance_counts_as_dependent():
    """Keys without a unit (scale 1) and columns whose norms and distances are exact in floating
    point: at ``tolerance`` of the largest norm a column has no effect, at ``tolerance`` from the
    span it is a combination (the limit belongs to dependence)."""
    keys = ("a", "b")
    at_norm = np.array([[1.0, 1e-9], [0.0, 0.0]])
    assert analyse_observability(at_norm, keys).dropped == (Combination("b"),)
    at_distance = np.array([[1.0, 1.0], [0.0, 1e-9]])
    report = analyse_observability(at_distance, keys)
    assert report.kept == ("a",) and report.dropped[0].absorbed_by == pytest.approx({"a": 1.0})
    above = np.array([[1.0, 1.0], [0.0, 2e-9]])
    assert analyse_observability(above, keys).kept == keys


def test_unit_columns_are_kept_and_one_key_has_condition_one():
    identity = analyse_observability(np.eye(3), ("a", "b", "c"))
    assert identity.kept == ("a", "b", "c") and identity.condition_number == 1.0
    single = analyse_observability(np.array([[3.0], [4.0]]), ("a",))
    assert single.kept == ("a",) and single.singular_values == pytest.approx([5.0]) and single.condition_number == 1.0


def test_the_condition_number_of_small_singular_values():
    """A separable Jacobian whose singular values are all below one still has a finite condition."""
    report = analyse_observability(np.diag([0.5, 0.02]), ("a", "b"))
    assert report.separable and report.condition_number == pytest.approx(25.0, rel=1e-12)


def test_a_negligible_coefficient_is_measured_against_the_largest_one():
    """Coefficients 4 and 1e-6: the second is below 1e-6 of the largest (4e-6) and is left out."""
    keys = ("a", "b", "c")
    jacobian = np.column_stack([np.eye(3)[:, 0], np.eye(3)[:, 1], 4.0 * np.eye(3)[:, 0] + 1e-6 * np.eye(3)[:, 1]])
    (combination,) = analyse_observability(jacobian, keys).dropped
    assert combination.absorbed_by == pytest.approx({"a": 4.0})


def test_a_coefficient_exactly_1e_6_of_the_largest_is_left_out():
    """Coefficients 1 and exactly 1e-6 (unit columns, so the least squares are exact): left out."""
    keys = ("a", "b", "c")
    jacobian = np.column_stack([np.eye(3)[:, 0], np.eye(3)[:, 1], np.eye(3)[:, 0] + 1e-6 * np.eye(3)[:, 1]])
    (combination,) = analyse_observability(jacobian, keys).dropped
    assert combination.absorbed_by == {"a": 1.0}


def test_nothing_to_analyse_raises_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        zero = analyse_observability(np.zeros((4, 2)), ("a", "b"))
        rows = analyse_observability(np.zeros((0, 2)), ("a", "b"))
    assert zero.condition_number == rows.condition_number == math.inf
    assert rows.dropped == (Combination("a"), Combination("b")) and rows.singular_values.size == 0


# ---- the walk's decisions, against a walk written here ------------------------------------------


def _reference_walk(per_unit: np.ndarray, tolerance: float = DEPENDENCE_TOLERANCE) -> list[int]:
    """The kept columns by definition: each column, in order, against the span of the columns kept
    before it (an orthonormal basis of them from numpy's Householder QR, the projection taken twice:
    a least-squares residual is only as accurate as the basis is well conditioned), kept when its
    relative distance exceeds the tolerance."""
    norms = np.linalg.norm(per_unit, axis=0)
    kept: list[int] = []
    for k in range(per_unit.shape[1]):
        if norms[k] <= tolerance * norms.max() or norms[k] == 0.0:
            continue
        column = per_unit[:, k] / norms[k]
        if kept:
            basis = np.linalg.qr(per_unit[:, kept])[0]
            for _ in range(2):
                column = column - basis @ (basis.T @ column)
        if np.linalg.norm(column) > tolerance:
            kept.append(k)
    return kept


def test_a_dropped_column_does_not_hide_a_later_one():
    """b is a with 1e-10 of e2 added (dropped: within the tolerance of a), c is e2 itself: c lies in
    the span of a and b, but not in the span of the kept a, so c is kept and b absorbed by a."""
    keys = ("a", "b", "c")
    e = np.eye(3)
    jacobian = np.column_stack([e[:, 0], e[:, 0] + 1e-10 * e[:, 1], e[:, 1] + 0.5 * e[:, 2]])
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("a", "c")
    assert report.dropped == (Combination("b", {"a": pytest.approx(1.0)}),)
    assert _reference_walk(jacobian) == [0, 2]


@pytest.mark.parametrize("seed", range(6))
def test_the_kept_keys_and_combinations_are_those_of_the_definition(seed):
    """Random Jacobians (rows fewer and more than columns) with planted combinations of earlier
    columns, some nudged off their span by 1e-11 (dropped) or 1e-7 (kept), and a column of no effect:
    the kept keys are the reference walk's, and each dropped key's coefficients reproduce it from
    the kept keys before it (up to the coefficients left out as negligible)."""
    rng = np.random.default_rng(seed)
    rows, count = (40, 12) if seed % 2 else (7, 12)
    per_unit = rng.normal(size=(rows, count)) * rng.uniform(0.1, 10.0, size=count)
    for k in rng.choice(np.arange(2, count), size=5, replace=False):
        sources = rng.choice(k, size=2, replace=False)
        per_unit[:, k] = per_unit[:, sources] @ rng.normal(size=2) + rng.choice([0.0, 1e-11, 1e-7]) * rng.normal(size=rows)
    per_unit[:, rng.integers(count)] = 0.0
    keys = tuple(f"k{i}" for i in range(count))
    report = analyse_observability(per_unit, keys)
    assert report.kept == tuple(keys[k] for k in _reference_walk(per_unit))
    assert len(report.kept) + len(report.dropped) == count
    for combination in report.dropped:
        k = keys.index(combination.key)
        if not combination.absorbed_by:
            assert np.linalg.norm(per_unit[:, k]) <= DEPENDENCE_TOLERANCE * np.linalg.norm(per_unit, axis=0).max()
            continue
        assert all(keys.index(j) < k for j in combination.absorbed_by)
        rebuilt = sum(value * per_unit[:, keys.index(j)] for j, value in combination.absorbed_by.items())
        # what the left-out coefficients (each below 1e-6 of the largest) may leave, and the
        # column's own distance to the span (below the tolerance)
        before = [keys.index(j) for j in report.kept if keys.index(j) < k]
        left_out = 1e-6 * max(map(abs, combination.absorbed_by.values())) * np.linalg.norm(per_unit[:, before],
                                                                                           axis=0).sum()
        assert np.linalg.norm(rebuilt - per_unit[:, k]) <= left_out + 1e-8 * np.linalg.norm(per_unit[:, k])


def test_the_walk_column_by_column_measures_each_column_against_its_own_norm():
    """A hidden direction again (above), its third column e2 at a hundred-thousandth of the others:
    in the span of the first two, but relative to its own norm far from the span of the first, so
    it is kept, by the walk column by column that the factorisations hand it to."""
    keys = ("a", "b", "c")
    e = np.eye(3)
    jacobian = np.column_stack([e[:, 0], e[:, 0] + 1e-10 * e[:, 1], 1e-5 * e[:, 1]])
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("a", "c") and _reference_walk(jacobian) == [0, 2]


def test_a_column_at_the_tolerance_is_dropped_also_by_the_walk_column_by_column():
    """A hidden direction sends the analysis to the walk column by column; there too a column exactly
    at the tolerance from the kept ones (unit columns: the distance is exact) is dropped."""
    keys = ("a", "b", "c", "d")
    e = np.eye(3)
    jacobian = np.column_stack([e[:, 0], e[:, 0] + 1e-10 * e[:, 1], e[:, 1], e[:, 0] + 1e-9 * e[:, 2]])
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("a", "c")
    assert [c.key for c in report.dropped] == ["b", "d"]


def test_a_combination_uses_the_keys_before_it_only():
    """b is a with 1e-10 of e2 (dropped), c is a with 1e-8 of e2 (kept: 1e-8 from a): b's combination
    is one unit of a, not the 1 % of c a least squares on every kept column would give it."""
    keys = ("a", "b", "c")
    e = np.eye(3)
    jacobian = np.column_stack([e[:, 0], e[:, 0] + 1e-10 * e[:, 1], e[:, 0] + 1e-8 * e[:, 1]])
    report = analyse_observability(jacobian, keys)
    assert report.kept == ("a", "c")
    assert report.dropped == (Combination("b", {"a": pytest.approx(1.0, abs=1e-12)}),)
