"""Variance components: one noise per block of residuals, estimated from the residuals.

A weighted least-squares fit whose rows fall into blocks (one per instrument and unit) spends
``p_k = sum_{i in k} H_ii`` of its parameters on block k, ``H = J (J^T J)^-1 J^T`` the hat matrix
of the weighted Jacobian at the solution (``sum_k p_k`` is the number of parameters, less what the
priors' rows take). With the block's residuals ``e_k`` in units of the std the fit weighed it by,

    s_k^2 = e_k^T e_k / (n_k - p_k)

is the factor by which that std must grow for the block's residuals to be noise (the estimate of
Foerstner / Helmert variance components, refitted until the factors settle). A stated noise is
tested the same way: ``e_k^T e_k`` over ``n_k - p_k`` degrees of freedom against chi-square, on
both tails at :data:`NOISE_SIGNIFICANCE` in all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtr, chdtrc

from identification.fit.large_jacobians import is_large, leverages

__all__ = ["NOISE_SIGNIFICANCE", "BlockVariance", "block_variances", "hat_diagonal"]

#: A stated noise is rejected when the residuals' chi-square falls in either tail, 1 % in all.
NOISE_SIGNIFICANCE = 0.01
# a block's leverage sums its rows' to about 1e-15 each: degrees of freedom within this of zero
# are none (a key that fits the block's one row alone), whatever the rounding left
_NO_DOF = 1e-9


@dataclass(frozen=True)
class BlockVariance:
    """What one block's residuals say about the std it was weighed by.

    Attributes:
        factor: ``s_k``: the std the residuals say, over the std the fit used (dimensionless).
        statistic: ``e_k^T e_k``, the block's chi-square under the std the fit used.
        dof: ``n_k - p_k``, its degrees of freedom (not an integer).
        rows: ``n_k``, its number of residuals.
        p_above: ``P(X >= statistic)`` for X chi-square(dof): small when the std used is too small.
        p_below: ``P(X <= statistic)``: small when the std used is too large.
    """

    factor: float
    statistic: float
    dof: float
    rows: int
    p_above: float
    p_below: float

    @property
    def rejected(self) -> bool:
        """Whether the std used is rejected on either tail (:data:`NOISE_SIGNIFICANCE` in all)."""
        return min(self.p_above, self.p_below) < NOISE_SIGNIFICANCE / 2.0


def hat_diagonal(jacobian: np.ndarray) -> np.ndarray:
    """The diagonal of ``J (J^T J)^-1 J^T`` (each row's leverage), from a thin QR of ``J`` (m, n)
    (of its triangular factor, block by block, when it is large: :mod:`~identification.fit.large_jacobians`)."""
    jacobian = np.asarray(jacobian, dtype=float)
    if is_large(jacobian):
        return leverages(jacobian)
    q, _ = np.linalg.qr(jacobian)
    return np.einsum("ij,ij->i", q, q)


def block_variances(residuals: np.ndarray, jacobian: np.ndarray, blocks: Sequence[np.ndarray]) -> list[BlockVariance]:
    """Each block's variance factor from weighted residuals and Jacobian at the solution.

    Args:
        residuals: (m,) residuals divided by the std the fit used.
        jacobian: (m, n) their Jacobian (every row, priors' included: they take leverage too).
        blocks: Row indices of each block.
    """
    residuals = np.asarray(residuals, dtype=float)
    leverage = hat_diagonal(jacobian)
    out = []
    for rows in blocks:
        rows = np.asarray(rows, dtype=int)
        statistic = float(residuals[rows] @ residuals[rows])
        dof = float(rows.size - leverage[rows].sum())
        if dof <= _NO_DOF:
            dof = min(dof, 0.0)
            out.append(BlockVariance(np.nan, statistic, dof, int(rows.size), np.nan, np.nan))
            continue
        out.append(BlockVariance(
            float(np.sqrt(statistic / dof)), statistic, dof, int(rows.size),
            float(chdtrc(dof, statistic)), float(chdtr(dof, statistic)),
        ))
    return out
