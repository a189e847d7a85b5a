"""The statistics of a least-squares fit, written once: the misfit test and the covariance.

A fit whose residuals are divided by their stated noise leaves ``chi^2 = sum (r_i / sigma_i)^2``
on ``m - n`` degrees of freedom when that noise is right. :func:`chi_square_test` tests it on
both tails at :data:`MISFIT_SIGNIFICANCE` each: too large a statistic is a misfit (a wrong
set-up value, data that do not belong together), too small a one says the stated noise is too
large (or the readings are not raw). Every misfit verdict (the fit's warning, the Delta
procedure's checks, ``result.json``, both report pages) is this one rule.

:func:`least_squares_covariance` is the covariance of the estimate from the Jacobian of the
residuals at the solution: ``(J^T J)^-1`` when they are in noise units, ``s^2 (J^T J)^-1`` with
``s^2 = |r|^2 / (m - n)`` when the noise is estimated from them, and the sandwich
``A diag(sigma^2) A^T`` (``A = (J^T J)^-1 J^T``) when the rows have stated std the fit did not
weight by. :func:`block_diagonal` stacks independent estimates (stages fitted one after the
other).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtr, chdtrc

from identification.errors import IdentificationError

__all__ = [
    "MISFIT_SIGNIFICANCE",
    "ChiSquareTest",
    "block_diagonal",
    "chi_square_test",
    "least_squares_covariance",
]

#: Significance of each tail of the misfit test: an upper-tail p-value below it is a misfit, a
#: lower-tail one below it says the stated noise is too large (false alarms 2 x 1e-3 in all).
MISFIT_SIGNIFICANCE = 1e-3


@dataclass(frozen=True)
class ChiSquareTest:
    """A chi-square statistic tested against chi-square(dof) on both tails.

    Attributes:
        statistic: ``sum (r_i / sigma_i)^2`` (or its generalisation ``r^T S^+ r``), dimensionless.
        dof: Degrees of freedom (residuals minus identified parameters).
        p_value: Upper tail, ``P(X >= statistic)``: small when the residuals are too large.
        p_below: Lower tail, ``P(X <= statistic)``: small when they are too small.
        significance: Each tail's threshold (:data:`MISFIT_SIGNIFICANCE`).
    """

    statistic: float
    dof: int
    p_value: float
    p_below: float
    significance: float = MISFIT_SIGNIFICANCE

    @property
    def too_large(self) -> bool:
        """The residuals are larger than the stated noise explains (a misfit)."""
        return self.p_value < self.significance

    @property
    def too_small(self) -> bool:
        """The residuals are smaller than the stated noise (it is overstated)."""
        return self.p_below < self.significance

    @property
    def passed(self) -> bool:
        """Neither tail rejects (also when there is nothing to test: ``dof <= 0``)."""
        return not (self.too_large or self.too_small)

    @property
    def verdict(self) -> str:
        """"misfit", "noise overstated", "fits" or "untested" (no degrees of freedom)."""
        if self.too_large:
            return "misfit"
        if self.too_small:
            return "noise overstated"
        return "fits" if self.dof > 0 else "untested"

    @property
    def description(self) -> str:
        """One line: the statistic, its tails and the verdict."""
        if self.dof <= 0:
            return f"chi-square {self.statistic:.4g} with no degrees of freedom: untested"
        return (
            f"chi-square {self.statistic:.4g} for {self.dof} degrees of freedom (p = {self.p_value:.3g} above, "
            f"{self.p_below:.3g} below; each tail at {self.significance:g}): {self.verdict}"
        )


def chi_square_test(statistic: float, dof: int, significance: float = MISFIT_SIGNIFICANCE) -> ChiSquareTest:
    """Test a chi-square statistic on ``dof`` degrees of freedom (both tails at ``significance``).

    Args:
        statistic: The chi-square statistic, dimensionless.
        dof: Its degrees of freedom; with none (``dof <= 0``) both tails are NaN and it passes.
        significance: Each tail's threshold, in (0, 0.5).

    Raises:
        IdentificationError: A significance outside (0, 0.5).
    """
    if not 0.0 < significance < 0.5:
        raise IdentificationError(f"significance {significance!r}: valid is a probability in (0, 0.5)")
    statistic, dof = float(statistic), int(dof)
    if dof <= 0:
        return ChiSquareTest(statistic, dof, math.nan, math.nan, significance)
    # scipy.stats.chi2's sf and cdf are these ufuncs, without its per-call overhead; the lower
    # tail is computed, not 1 - sf, so it keeps its precision when it is tiny
    return ChiSquareTest(statistic, dof, float(chdtrc(dof, statistic)), float(chdtr(dof, statistic)), significance)


def least_squares_covariance(
    jacobian: np.ndarray,
    *,
    residuals: np.ndarray | None = None,
    row_std: np.ndarray | None = None,
) -> np.ndarray:
    """Covariance of a least-squares estimate ``x = argmin |r(x)|^2``, to first order.

    ``J`` is the Jacobian of the residuals as the fit minimised them (weighted if it weighted
    them) at the solution; the covariance has the units of ``x`` squared (SI in this package).

    - neither ``residuals`` nor ``row_std``: the residuals are in noise units (divided by their
      known std), so ``C = (J^T J)^-1`` (the Cramer-Rao bound for Gaussian noise);
    - ``residuals``: the noise is estimated from them, ``C = s^2 (J^T J)^-1`` with
      ``s^2 = |r|^2 / (m - n)``;
    - ``row_std``: each residual has that stated std but the fit did not weight by it, so
      ``C = A diag(row_std^2) A^T`` with ``A = (J^T J)^-1 J^T``.

    Args:
        jacobian: (m, n) Jacobian of full column rank (``m >= n``; ``m > n`` to estimate the noise).
        residuals: (m,) residuals at the solution, or None.
        row_std: (m,) std of each residual in its unit, or None.

    Raises:
        IdentificationError: Both ``residuals`` and ``row_std``, or shapes that do not match.
        numpy.linalg.LinAlgError: A singular ``J^T J``.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    if jacobian.ndim != 2 or jacobian.shape[0] < jacobian.shape[1] or (
            residuals is not None and jacobian.shape[0] == jacobian.shape[1]):
        raise IdentificationError(
            f"jacobian must be (m, n) with m >= n (m > n to estimate the noise), got shape {np.shape(jacobian)}"
        )
    m, n = jacobian.shape
    if residuals is not None and row_std is not None:
        raise IdentificationError("give residuals (noise estimated) or row_std (noise stated), not both")
    for name, value in (("residuals", residuals), ("row_std", row_std)):
        if value is not None and np.shape(value) != (m,):
            raise IdentificationError(f"{name} must be ({m},) like the jacobian's rows, got shape {np.shape(value)}")
    if row_std is not None:
        gain = np.linalg.solve(jacobian.T @ jacobian, jacobian.T)
        return (gain * np.asarray(row_std, dtype=float) ** 2) @ gain.T
    normal_inverse = np.linalg.inv(jacobian.T @ jacobian)
    if residuals is None:
        return normal_inverse
    residuals = np.asarray(residuals, dtype=float)
    return float(residuals @ residuals) / (m - n) * normal_inverse


def block_diagonal(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """Square blocks stacked on the diagonal, zero elsewhere: independent estimates side by side.

    Args:
        blocks: Square matrices (covariances or correlations), in order.

    Raises:
        IdentificationError: A block that is not square.
    """
    blocks = [np.atleast_2d(np.asarray(b, dtype=float)) for b in blocks]
    for i, block in enumerate(blocks):
        if block.ndim != 2 or block.shape[0] != block.shape[1]:
            raise IdentificationError(f"block {i} must be square, got shape {block.shape}")
    size = sum(len(b) for b in blocks)
    out = np.zeros((size, size))
    at = 0
    for block in blocks:
        out[at:at + len(block), at:at + len(block)] = block
        at += len(block)
    return out
