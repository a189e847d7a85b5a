"""``separable_keys``: the kept set of the observability walk, without its combinations.

The solve checks whether the kept set moved at the solution with it; it must keep exactly the
columns a planted dependence leaves independent, as the full analysis does, on a small Jacobian
and on one large enough to go through its triangular factor.
"""

from __future__ import annotations

import numpy as np
import pytest

from identification.fit.large_jacobians import LARGE_JACOBIAN_BYTES
from identification.fit.observability import analyse_observability, separable_keys

KEYS = ("a_mm", "b_mm", "c_deg", "d_mm", "e_mm", "f_deg")


def _planted(rows: int) -> np.ndarray:
    """Six columns: d = 2 a - b (in mm), f has no effect, the others independent."""
    rng = np.random.default_rng(5)
    jacobian = rng.normal(size=(rows, 6))
    jacobian[:, 3] = 2.0 * jacobian[:, 0] - jacobian[:, 1]
    jacobian[:, 5] = 0.0
    return jacobian


@pytest.mark.parametrize("rows", [40, LARGE_JACOBIAN_BYTES // (6 * 8) + 10])
def test_separable_keys_drop_the_planted_dependence(rows):
    jacobian = _planted(rows)
    kept = separable_keys(jacobian, KEYS)
    assert kept == ("a_mm", "b_mm", "c_deg", "e_mm")
    report = analyse_observability(jacobian, KEYS)
    assert kept == report.kept
    # the full analysis names the planted combination: 1 unit of d is 2 of a minus 1 of b
    (combination,) = [c for c in report.dropped if c.key == "d_mm"]
    assert combination.absorbed_by == pytest.approx({"a_mm": 2.0, "b_mm": -1.0}, abs=1e-9)


def test_separable_keys_keep_every_independent_column():
    jacobian = np.random.default_rng(9).normal(size=(30, 6))
    assert separable_keys(jacobian, KEYS) == KEYS


@pytest.mark.parametrize("rows", [12, 40])
def test_an_analysis_given_the_walk_is_the_analysis_that_walks(rows):
    """``analyse_observability(..., walked=separable_keys(...))`` skips the walk: the same kept keys,
    combinations and singular values as the analysis that walks, on a Jacobian with planted
    dependences (and a column of no effect)."""
    jacobian = _planted(rows)
    walking = analyse_observability(jacobian, KEYS)
    given = analyse_observability(jacobian, KEYS, walked=separable_keys(jacobian, KEYS))
    assert given.kept == walking.kept and given.dropped == walking.dropped
    assert [(c.key, bool(c.absorbed_by)) for c in walking.dropped] == [("d_mm", True), ("f_deg", False)]
    np.testing.assert_array_equal(given.singular_values, walking.singular_values)
