"""Loop errors with their exact Jacobians, rank-revealing steps and damped least-squares assembly.

The loop error of a point loop is the world-frame ``p1 - p2``; a frame loop adds the rotation
error ``log3(R2^T R1)`` (in [rad], in frame 2's axes). With ``E = R2^T R1`` and the world angular
velocities ``w1 = J1w qdot``, ``w2 = J2w qdot``, ``dE = E [R1^T (w1 - w2)]x``, so the rotation rows'
Jacobian is exactly ``Jlog3(E) R1^T (J1w - J2w)``: the same zero set as Pinocchio's constraint
errors, and a Jacobian that is the derivative of the error also far from the solution, which the
damped least squares below needs.

A loop system ``C_p dq_p = -c`` may be redundant (6D loops on a planar linkage repeat three
equations) and may leave passive directions free (a rod spinning between two ball joints). Its
generic rank ``r`` is read at the assembled home from the singular values; each step then keeps
the ``r`` largest singular directions (the minimum-norm step: the free directions are held) and a
configuration where the ``r``-th singular value falls below ``SINGULAR_TOLERANCE`` of the largest
is singular.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

__all__ = [
    "CONTINUATION_STEP",
    "NEWTON_NOISE",
    "PATH_TOLERANCE",
    "RANK_TOLERANCE",
    "SINGULAR_TOLERANCE",
    "LoopSystem",
    "chordal_loop_errors",
    "damped_least_squares",
    "loop_errors",
    "min_norm_solve",
    "system_rank",
]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: Singular values below this fraction of the largest count as zero (the generic rank).
RANK_TOLERANCE = 1e-9
#: A configuration whose ``rank``-th singular value falls below this fraction of the largest is
#: singular: Newton's error, quadratic in the distance to a singular point, reaches 1e-12 m
#: within about 1e-6 of it, and derivatives there are amplified a million times.
SINGULAR_TOLERANCE = 1e-6
#: Largest loop error below which an error that grows between Newton iterations is rounding, not
#: divergence, in [m].
NEWTON_NOISE = 1e-10
#: Largest change of a reading per continuation step, in [rad] or [m]: the assembly is followed
#: from a start to far readings in steps of at most this (one pose or a batch of rows alike).
CONTINUATION_STEP = 0.2
#: Loop error accepted on a continuation path's intermediate steps, in [m].
PATH_TOLERANCE = 1e-8


@dataclass(frozen=True)
class LoopSystem:
    """The structure of a robot's loop equations on its passive joints, read at home.

    Attributes:
        equations: Scalar loop equations (3 per point loop, 6 per frame loop).
        passive: Passive velocity components.
        rank: Generic rank of the passive loop Jacobian.
        smallest_singular_value: The ``rank``-th singular value at home (position rows in [m],
            rotation rows in [rad], per unit of the passive velocities).
    """

    equations: int
    passive: int
    rank: int
    smallest_singular_value: float

    @property
    def free_directions(self) -> int:
        """Passive directions the loops leave free (held by the minimum-norm step)."""
        return self.passive - self.rank

    @property
    def redundant_equations(self) -> int:
        """Loop equations implied by the others."""
        return self.equations - self.rank


def loop_errors(
    model: pin.Model,
    data: pin.Data,
    loops: list[tuple[int, int, int]],
    error: np.ndarray,
    jacobian: np.ndarray,
) -> None:
    """Stacked loop errors and their exact Jacobian, written into ``error`` and ``jacobian``.

    Call ``pin.computeJointJacobians(model, data, q)`` first.

    Args:
        model: The model.
        data: Its data, joint placements and Jacobians computed.
        loops: ``(frame1, frame2, size)`` per loop, size 3 (point) or 6 (frame).
        error: Output, ``sum(size)`` entries: ``p1 - p2`` in [m] then, for a frame loop,
            ``log3(R2^T R1)`` in [rad].
        jacobian: Output, ``(sum(size), nv)``.
    """
    row = 0
    update, get = pin.updateFramePlacement, pin.getFrameJacobian
    for f1, f2, size in loops:
        m1 = update(model, data, f1)
        m2 = update(model, data, f2)
        j1 = get(model, data, f1, _LWA)
        j2 = get(model, data, f2, _LWA)
        error[row:row + 3] = m1.translation - m2.translation
        jacobian[row:row + 3] = j1[:3] - j2[:3]
        if size == 6:
            relative = m2.rotation.T @ m1.rotation
            error[row + 3:row + 6] = pin.log3(relative)
            jacobian[row + 3:row + 6] = pin.Jlog3(relative) @ m1.rotation.T @ (j1[3:] - j2[3:])
        row += size


def chordal_loop_errors(
    model: pin.Model, data: pin.Data, loops: list[tuple[int, int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Loop errors for assembling far from a solution: ``p1 - p2`` and, for a frame loop, the
    nine entries of ``E - I`` (``E = R2^T R1``) instead of ``log3(E)``.

    ``|E - I|^2 = 4 (1 - cos theta)`` is smooth for every relative rotation and has no zero
    but ``E = I``, where ``log3`` is not smooth at half a turn (frames built upside down, which
    legged robots' sidecars have at their zero configuration). With ``dE = E [w]x``,
    ``w = R1^T (w1 - w2)``, column k of ``d vec(E) / dw`` is ``vec(E [e_k]x)``.
    Call ``pin.computeJointJacobians(model, data, q)`` first.

    Returns:
        The errors and their Jacobian (rows: 3 per point loop, 12 per frame loop).
    """
    rows = sum(3 if size == 3 else 12 for _, _, size in loops)
    error = np.zeros(rows)
    jacobian = np.zeros((rows, model.nv))
    update, get = pin.updateFramePlacement, pin.getFrameJacobian
    row = 0
    for f1, f2, size in loops:
        m1 = update(model, data, f1)
        m2 = update(model, data, f2)
        j1 = get(model, data, f1, _LWA)
        j2 = get(model, data, f2, _LWA)
        error[row:row + 3] = m1.translation - m2.translation
        jacobian[row:row + 3] = j1[:3] - j2[:3]
        row += 3
        if size == 6:
            relative = m2.rotation.T @ m1.rotation
            error[row:row + 9] = (relative - np.eye(3)).reshape(-1)
            columns = np.stack([(relative @ pin.skew(axis)).reshape(-1) for axis in np.eye(3)], axis=1)
            jacobian[row:row + 9] = columns @ m1.rotation.T @ (j1[3:] - j2[3:])
            row += 9
    return error, jacobian


def system_rank(jacobian: np.ndarray, tolerance: float = RANK_TOLERANCE) -> tuple[int, np.ndarray]:
    """Numerical rank of a matrix (singular values above ``tolerance`` of the largest) and its
    singular values (largest first)."""
    if jacobian.size == 0:
        return 0, np.zeros(0)
    singular = np.linalg.svd(jacobian, compute_uv=False)
    if singular[0] == 0.0:
        return 0, singular
    return int(np.sum(singular > tolerance * singular[0])), singular


def min_norm_solve(
    jacobian: np.ndarray, rhs: np.ndarray, rank: int
) -> tuple[np.ndarray, bool]:
    """Minimum-norm least-squares solution of ``jacobian x = rhs`` kept to ``rank`` directions.

    Args:
        jacobian: (m, n) matrix.
        rhs: (m,) or (m, k) right-hand side.
        rank: Singular directions kept (the system's generic rank).

    Returns:
        The solution and whether the matrix is regular there (its ``rank``-th singular value
        above ``SINGULAR_TOLERANCE`` of the largest).
    """
    u, singular, vt = np.linalg.svd(jacobian, full_matrices=False)
    rank = min(rank, singular.size)
    regular = rank == 0 or singular[rank - 1] > SINGULAR_TOLERANCE * singular[0]
    if rank == 0:
        return np.zeros((jacobian.shape[1], *rhs.shape[1:])), regular
    coefficients = (u[:, :rank].T @ rhs) / (
        singular[:rank, None] if rhs.ndim == 2 else singular[:rank]
    )
    return vt[:rank].T @ coefficients, bool(regular)


def damped_least_squares(
    residual: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    q: np.ndarray,
    converged: Callable[[np.ndarray], bool],
    *,
    max_iterations: int = 500,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on ``min 0.5 |r(q)|^2`` from ``q``, for assembling loops far from home.

    Each iteration solves ``(J^T J + lambda diag(J^T J)) h = -J^T r`` (Marquardt's scaling) and
    accepts the step when the cost drops; the gain ratio of actual to predicted decrease adjusts
    ``lambda`` (Nielsen's rule), which makes the step a line search between Gauss-Newton and
    scaled gradient descent. Stops at convergence, at a stationary point of the cost (a
    least-squares solution with a non-zero residual) or after ``max_iterations``.

    Args:
        residual: ``q -> (r, J)``, J the derivative of r by the moving velocity components.
        step: ``(q, h) -> q`` moving along those components.
        q: Start.
        converged: ``r -> bool``, the acceptance test (separate position and angle tolerances).
        max_iterations: Residual evaluations allowed.

    Returns:
        The last accepted configuration and its residual.
    """
    r, jacobian = residual(q)
    cost = 0.5 * float(r @ r)
    if converged(r):
        return q, r
    normal = jacobian.T @ jacobian
    damping = 1e-3 * max(float(np.max(np.diag(normal))), 1e-12)
    growth = 2.0
    for _ in range(max_iterations):
        gradient = jacobian.T @ r
        if float(np.max(np.abs(gradient))) <= 1e-15 * max(1.0, cost):
            break
        scale = np.maximum(np.diag(normal), 1e-12 * max(float(np.max(np.diag(normal))), 1e-300))
        try:
            h = -np.linalg.solve(normal + damping * np.diag(scale), gradient)
        except np.linalg.LinAlgError:
            damping *= growth
            growth *= 2.0
            continue
        trial = step(q, h)
        r_trial, j_trial = residual(trial)
        cost_trial = 0.5 * float(r_trial @ r_trial)
        predicted = 0.5 * float(h @ (damping * scale * h - gradient))
        if math.isfinite(cost_trial) and cost_trial < cost:
            ratio = (cost - cost_trial) / predicted if predicted > 0.0 else 1.0
            q, r, jacobian, cost = trial, r_trial, j_trial, cost_trial
            if converged(r):
                break
            normal = jacobian.T @ jacobian
            damping *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
            growth = 2.0
        else:
            damping *= growth
            growth *= 2.0
            if damping > 1e30:
                break
    return q, r
