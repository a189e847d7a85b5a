"""Jacobians too large to copy: their triangular factor, built block by block, and what follows.

A campaign of 100,000 poses seen by three trackers has a Jacobian of 900,000 rows: hundreds of MB.
Whatever the fit asks of it beyond the solver's own steps (which columns the data separate, the
singular values, each row's leverage, how a set-up value leaks into the estimates) depends on it
only through ``J^T J``, so through the triangular factor ``R`` of ``J = Q R`` (``n x n``). ``R`` is
computed here a block of rows at a time (``R`` of ``[R_previous; block]``, the tall-skinny QR),
without a copy of ``J``: the memory of one block.

Every function gives what the dense computation gives in exact arithmetic; in floating point the
last digits differ. The fit's singular values, the leverages and the absorption analysis take
them only for Jacobians above :data:`LARGE_JACOBIAN_BYTES` (:func:`is_large`). The observability analysis works on ``R``
whenever the Jacobian has more rows than columns (one QR, then everything on n rows), and the
solver sees the problem on ``n + 1`` rows once its QR would cost more than the reduction
(:mod:`~identification.fit.least_squares`), with ``R`` from the Cholesky factor of ``J^T J`` while
the columns are far enough from dependent for ``J^T J`` to keep the digits the steps need
(:func:`gram_factor`): one product at the speed of a matrix product, where a QR walks the rows
column by column.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

__all__ = ["GRAM_CONDITION", "KEPT_JACOBIAN_BYTES", "LARGE_JACOBIAN_BYTES", "gram_factor", "is_large",
           "is_small", "least_squares_via_factor", "leverages", "triangular_factor"]

#: Jacobians above this size (in bytes) are reduced to their triangular factor block by block.
LARGE_JACOBIAN_BYTES = 32 * 2**20
#: Jacobians up to this size (in bytes) are kept beside the last one (the evaluation before it,
#: which the solver may ask again): above it a second copy costs more memory than an evaluation.
KEPT_JACOBIAN_BYTES = 4 * 2**20
#: Above this condition number of ``J`` with its columns at unit norm, :func:`gram_factor` declines:
#: ``J^T J`` then loses more than ``eps * GRAM_CONDITION**2`` (2e-6) of its smallest directions.
GRAM_CONDITION = 1e5
#: Rows of a block of the tall-skinny QR.
_BLOCK_ROWS = 8192


def is_large(jacobian: np.ndarray) -> bool:
    """Whether a Jacobian (m, n) is large enough to be worked on through its triangular factor."""
    return jacobian.ndim == 2 and jacobian.nbytes > LARGE_JACOBIAN_BYTES and jacobian.shape[0] > jacobian.shape[1]


def is_small(jacobian: np.ndarray) -> bool:
    """Whether a Jacobian is small enough to be kept beside the last one (:data:`KEPT_JACOBIAN_BYTES`)."""
    return jacobian.nbytes <= KEPT_JACOBIAN_BYTES


def triangular_factor(jacobian: np.ndarray, scales: np.ndarray | None = None,
                      column: np.ndarray | None = None) -> np.ndarray:
    """``R`` (n, n) of the QR of ``jacobian * scales`` (m, n), one block of rows at a time.

    Args:
        jacobian: (m, n) with m >= n.
        scales: (n,) column scales (default: none).
        column: (m,) a last column appended (the residuals): then ``R`` is (n + 1, n + 1), its last
            column ``Q^T r`` over the norm of the part of ``r`` that no column explains.
    """
    m, n = jacobian.shape
    n += column is not None
    factor = np.zeros((0, n))
    for first in range(0, m, _BLOCK_ROWS):
        block = jacobian[first:first + _BLOCK_ROWS]
        block = block * scales if scales is not None else np.array(block, dtype=float)
        if column is not None:
            block = np.column_stack([block, column[first:first + _BLOCK_ROWS]])
        factor = np.linalg.qr(np.vstack([factor, block]), mode="r")
    if factor.shape[0] < n:  # fewer rows than columns
        factor = np.vstack([factor, np.zeros((n - factor.shape[0], n))])
    return factor


def gram_factor(jacobian: np.ndarray) -> np.ndarray | None:
    """``R`` (n, n), upper triangular with ``R^T R = J^T J``, from the Cholesky factor of ``J^T J``;
    None when ``J`` (m, n) has a zero or non-finite column, or its condition number with the columns
    at unit norm is above :data:`GRAM_CONDITION` (LAPACK's estimate), where only a QR keeps the digits.

    ``J^T J`` is one product of ``J`` with itself (no copy of ``J``); the columns are brought to
    unit norm before the factorisation, so that its accuracy is that of the best-scaled problem.
    """
    gram = jacobian.T @ jacobian
    norms = np.sqrt(np.diag(gram))
    if not np.all(np.isfinite(gram)) or not np.all(norms > 0.0):
        return None
    factor, info = scipy.linalg.lapack.dpotrf(gram / np.outer(norms, norms))  # upper, the lower part zero
    if info != 0:
        return None
    rcond, info = scipy.linalg.lapack.dtrcon(factor)  # in the 1-norm, of the upper triangle
    if info != 0 or not rcond * GRAM_CONDITION >= 1.0:
        return None
    return factor * norms


def leverages(jacobian: np.ndarray) -> np.ndarray:
    """Each row's leverage, the diagonal of ``J (J^T J)^-1 J^T``: ``|R^-T j_i|^2`` block by block."""
    factor = triangular_factor(jacobian)
    out = np.empty(jacobian.shape[0])
    for first in range(0, jacobian.shape[0], _BLOCK_ROWS):
        block = jacobian[first:first + _BLOCK_ROWS]
        solved = scipy.linalg.solve_triangular(factor, block.T, trans="T", check_finite=False)
        out[first:first + block.shape[0]] = np.einsum("ij,ij->j", solved, solved)
    return out


def least_squares_via_factor(jacobian: np.ndarray, factor: np.ndarray, column: np.ndarray) -> np.ndarray:
    """``argmin |J a - c|`` from ``R`` of ``J`` (:func:`triangular_factor` without scales): the
    semi-normal equations ``R^T R a = J^T c`` and one step of refinement on the residual, which
    brings the accuracy to that of a QR solve for the condition numbers a fit accepts."""
    def solve(rhs: np.ndarray) -> np.ndarray:
        half = scipy.linalg.solve_triangular(factor, rhs, trans="T", check_finite=False)
        return scipy.linalg.solve_triangular(factor, half, check_finite=False)

    estimate = solve(jacobian.T @ column)
    return estimate + solve(jacobian.T @ (column - jacobian @ estimate))
