"""Numerical inverse kinematics of a frame's position, through the closed loops.

With ``p(theta)`` the frame's world position as a function of the actuated readings (the loops
solved by :meth:`ClosedChainKinematics.solve`) and ``e = p* - p(theta)``, each iteration takes the
damped least-squares (Levenberg-Marquardt) step

    dtheta = J^T (J J^T + lambda I)^{-1} e,    J = dp/dtheta (implicit function theorem),

on the joints allowed to move; ``lambda`` shrinks after a step that lowers ``|e|`` and grows
after one that does not (or that leaves the loops unable to close), so the iteration is Newton's
near the solution and gradient descent near a singularity or the workspace boundary.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .closed_chain import ClosedChainKinematics
from .errors import InvalidInputError, UnknownNameError, UnreachablePoseError

__all__ = ["solve_inverse_kinematics"]

_MAX_STEP = 0.5  # [rad] or [m] per reading and iteration: keeps Newton inside its basin
_DAMPING_START = 1e-6  # [m^2]
_DAMPING_MIN = 1e-14  # [m^2]
_DAMPING_MAX = 1e4  # [m^2]: beyond, the step is nil and the target is out of reach


def _finite_vector(values, size: int, what: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"{what} must be {size} numbers, got {values!r}") from err
    if array.size != size:
        raise InvalidInputError(f"{what} must be {size} numbers, got {array.size}")
    if not np.all(np.isfinite(array)):
        raise InvalidInputError(f"{what} must be finite, got {array.tolist()}")
    return array


def solve_inverse_kinematics(
    kinematics: ClosedChainKinematics,
    frame: str,
    target_in_world: np.ndarray,
    initial: Sequence[float],
    *,
    joints: Sequence[str] | None = None,
    tolerance: float = 1e-12,
    max_iterations: int = 50,
) -> np.ndarray:
    """Actuated readings that put a frame's origin at a world point.

    On return, ``kinematics`` holds the solved configuration (as after :meth:`solve`).

    Args:
        kinematics: The closed-chain (or serial) kinematics, under its current parameters.
        frame: Name of the frame whose origin is placed.
        target_in_world: Wanted origin in the world, in [m].
        initial: Starting readings, one per actuated joint, in [rad] (or [m]); joints not in
            ``joints`` keep their value.
        joints: Actuated joints that may move (default: all).
        tolerance: Largest accepted distance to the target, in [m].
        max_iterations: Accepted steps before giving up.

    Returns:
        All actuated readings, in ``kinematics.actuated_joints`` order, in [rad] (or [m]).

    Raises:
        InvalidInputError: A non-finite or wrongly sized target or start.
        UnknownNameError: Unknown frame, or a joint that is not actuated (lists the valid ones).
        UnreachablePoseError: The target is out of reach (no convergence, or the loops cannot
            close at the start).
    """
    names = kinematics.actuated_joints
    kinematics.robot.frame_id(frame)
    target = _finite_vector(target_in_world, 3, "IK target")
    readings = _finite_vector(initial, len(names), f"IK start ({', '.join(names)})")
    if joints is None:
        columns = np.arange(len(names))
    else:
        for name in joints:
            if name not in names:
                raise UnknownNameError("actuated joint", name, names, kinematics.robot.source)
        columns = np.array([names.index(name) for name in dict.fromkeys(joints)], dtype=int)
    if not (math.isfinite(tolerance) and tolerance > 0.0):
        raise InvalidInputError(f"IK tolerance must be positive, got {tolerance}")

    def shown() -> str:
        return f"frame {frame!r} target {np.round(target * 1e3, 3).tolist()} mm (world)"

    try:
        kinematics.solve(readings)
    except UnreachablePoseError as err:
        raise UnreachablePoseError(f"IK of {shown()}: the start is not assemblable: {err}") from err
    derivatives = kinematics.frame_derivatives(frame, keys=())
    error = target - derivatives.position
    norm = float(np.linalg.norm(error))
    damping = _DAMPING_START
    for _ in range(max_iterations):
        if norm <= tolerance:
            return readings
        jacobian = derivatives.d_position_d_actuated[:, columns]
        jjt = jacobian @ jacobian.T
        while True:
            step = jacobian.T @ np.linalg.solve(jjt + damping * np.eye(3), error)
            largest = float(np.max(np.abs(step))) if step.size else 0.0
            if largest > _MAX_STEP:
                step *= _MAX_STEP / largest
            trial = readings.copy()
            trial[columns] += step
            try:
                kinematics.solve(trial)
            except UnreachablePoseError:
                trial_norm = math.inf
            else:
                trial_derivatives = kinematics.frame_derivatives(frame, keys=())
                trial_error = target - trial_derivatives.position
                trial_norm = float(np.linalg.norm(trial_error))
            if trial_norm < norm:
                readings, derivatives, error, norm = trial, trial_derivatives, trial_error, trial_norm
                damping = max(damping * 0.1, _DAMPING_MIN)
                break
            damping *= 10.0
            if damping > _DAMPING_MAX or largest == 0.0:
                kinematics.solve(readings)
                raise UnreachablePoseError(
                    f"IK of {shown()}: out of reach, closest at {norm * 1e3:.6g} mm"
                )
    if norm <= tolerance:
        return readings
    kinematics.solve(readings)
    raise UnreachablePoseError(
        f"IK of {shown()}: no convergence in {max_iterations} iterations, "
        f"{norm * 1e3:.6g} mm away"
    )
