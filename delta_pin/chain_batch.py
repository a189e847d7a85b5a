"""Many rows of actuated readings solved together, for the closed-chain kinematics' ``*_many`` methods.

The tree is evaluated for all rows at once in numpy (:class:`~delta_pin.tree_batch.TreeBatch`);
the readings move from each row's start to its target in equal continuation steps, all rows
together, each corrected by Newton on every row at once, as
:meth:`~delta_pin.closed_chain.ClosedChainKinematics.solve` does for one. The rows the batch
leaves (diverging, slow or singular) go to that ``solve``, one by one. Each batch's solutions
are kept as the next batches' warm starts: a fit solves the same rows at every evaluation. After
a batch's derivatives, what they used of the loops is kept too, and the next solve of the same
rows starts from the solutions predicted to first order under the new parameter values
(:meth:`ChainBatch.keep_predictor`).

:class:`ChainBatch` holds that state; the kinematics owns one and passes itself to each call,
whose private state (loops, home, tolerances) the batch reads, and whose last solution it sets.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .errors import ConvergenceError, InvalidInputError, RowError, UnreachablePoseError
from .loop_assembly import CONTINUATION_STEP, NEWTON_NOISE, PATH_TOLERANCE, SINGULAR_TOLERANCE
from .tree_batch import TreeBatch, log3_many, pivot_ratios

if TYPE_CHECKING:
    from .closed_chain import ClosedChainKinematics

__all__ = ["ChainBatch"]

_EYE3 = np.eye(3)
_EYE3.flags.writeable = False

_BATCH_ITERATIONS = 8  # Newton iterations of a batch before its slow rows are solved one by one
#: An unconfirmed Newton step (:meth:`ChainBatch._newton`) is taken when its leftover predicted
#: from the last step's quadratic convergence, times this margin, is within the tolerance ...
UNCONFIRMED_MARGIN = 100.0
#: ... and its loop errors are at most this, in [m] (the derivatives read before the step are then
#: off by its size relative, about 1e-6 at most)
UNCONFIRMED_ERROR = 1e-6
_BATCH_ROWS = 8  # rows from which a batch without warm starts is solved together
_BATCH_BLOCK = 1024  # rows solved together at most
_STORED_BATCHES = 16  # batches whose solutions are kept as warm starts
_NEARBY_BATCHES = _STORED_BATCHES  # latest batches searched for a new batch's starts
_COARSE_ROWS = 64  # rows from which a batch far from known solutions is first solved coarsely
_COARSE_STRIDE = 8  # every this many rows solved first
_NEARBY_PAIRS = 2_000_000  # (new row, stored row) pairs compared at most for one new batch
_PREDICTOR_BYTES = 8 * 2**20  # a batch's sensitivities to the parameters kept as its predictor, at most


class ChainBatch:
    """The batch evaluator of one kinematics and the solutions of its latest batches.

    The kinematics passes itself to every call rather than being held here: it owns this
    object, and a reference back would make the two a cycle that only the garbage collector
    frees (and a shallow copy of the kinematics would solve through the original).

    Args:
        model: The kinematics' Pinocchio model (the same object, whose placements the
            parameters move).
        suits: Whether the passive joints have one coordinate each, which the batched Newton
            needs.

    Attributes:
        solutions: Per batch of readings (keyed by them), its solutions (R, nq), least recently
            used first; at most ``_STORED_BATCHES``.
    """

    def __init__(self, model: pin.Model, suits: bool) -> None:
        self._model = model
        self._suits = suits
        self._tree: TreeBatch | None = None
        self._tree_built = False  # _tree stays None also for a model TreeBatch cannot do
        self.solutions: dict[tuple, np.ndarray] = {}
        # per batch whose derivatives were computed at its stored solutions: the parameter values
        # then, the derivatives' keys, and the loops' passive Jacobian and derivatives by those keys
        # (see keep_predictor)
        self._predictors: dict[tuple, tuple] = {}

    def tree(self) -> TreeBatch | None:
        """The batch evaluator, when the passive joints have one coordinate each (and every
        joint is one it can do, see :meth:`TreeBatch.build`); built at the first call."""
        if not self._tree_built:
            self._tree = TreeBatch.build(self._model) if self._suits else None
            self._tree_built = True
        return self._tree

    def refresh(self, joints: Sequence[int] | None = None, frames: Sequence[int] | None = None,
                given: dict | None = None) -> None:
        """Read the model's placements again, after the parameters moved them (only those of
        ``joints`` and ``frames`` when given; ``given``: see :meth:`TreeBatch.refresh`)."""
        if self._tree is not None:
            self._tree.refresh(joints, frames, given)

    def forget(self) -> None:
        """Drop the stored solutions: the next batch starts from home."""
        self.solutions = {}
        self._predictors = {}

    def start_from(self, solutions: dict[tuple, np.ndarray]) -> None:
        """Take another batch evaluator's solutions as the warm starts (copies; no predictors)."""
        self.solutions = {token: solved.copy() for token, solved in solutions.items()}
        self._predictors = {}

    # ----------------------------------------------------------------- predictors
    def keep_predictor(self, readings: np.ndarray, values: dict[str, float], keys: tuple[str, ...],
                       sensitivity: np.ndarray) -> None:
        """Keep what predicts this batch's next solutions under other parameter values.

        A fit solves the same rows at every evaluation with slightly moved parameters. From the
        loop equations ``r(q_p, pi) = 0`` at the stored solutions, the passive joints move by
        ``dq_p = -C_p^-1 (dr/dpi) dpi`` to first order: the next batch starts there (one product
        per row) instead of at the last solution, and Newton, which checks every row, then most
        often has nothing left to correct.

        Args:
            readings: The batch's readings (its key among the stored solutions).
            values: The parameter values the solutions were solved under (not to be changed).
            keys: The keys of the columns of ``sensitivity``.
            sensitivity: ``C_p^-1 dr/dpi`` per row at the solutions (R, passive joints, keys), from
                the inverse the derivatives computed there.
        """
        token = self._token(readings)
        if token not in self.solutions or sensitivity.nbytes > _PREDICTOR_BYTES:
            return
        self._predictors.pop(token, None)
        self._predictors[token] = (values, keys, sensitivity)
        while len(self._predictors) > _STORED_BATCHES:
            self._predictors.pop(next(iter(self._predictors)))

    def _predicted(self, k: ClosedChainKinematics, token: tuple, previous: np.ndarray) -> np.ndarray:
        """The batch's starts: its last solutions moved by its predictor (:meth:`keep_predictor`)
        to the current parameter values, or the last solutions as they are when there is no
        predictor, a key outside its keys changed, or a step would be large or not finite."""
        entry = self._predictors.get(token)
        if entry is None:
            return previous
        values, keys, sensitivity = entry
        now = k._values
        if now is values:
            return previous
        fitted = set(keys)
        if any(now.get(key, 0.0) != values.get(key, 0.0) for key in now.keys() | values.keys() if key not in fitted):
            return previous
        delta = np.array([now.get(key, 0.0) - values.get(key, 0.0) for key in keys])
        if not delta.any():
            return previous
        step = sensitivity @ delta
        if not np.all(np.isfinite(step)) or float(np.abs(step).max(initial=0.0)) > CONTINUATION_STEP:
            return previous
        start = previous.copy()
        start[:, k._passive_q] -= step
        return start

    # ----------------------------------------------------------------- warm starts
    @staticmethod
    def _far(k: ClosedChainKinematics, start: np.ndarray, readings: np.ndarray) -> bool:
        """Whether some row's readings lie more than one continuation step from its start."""
        change = (readings - start[:, k._act_q])[:, k._act_in_loops]
        return bool(change.size) and float(np.abs(change).max()) > CONTINUATION_STEP

    @staticmethod
    def _nearby_solutions(k: ClosedChainKinematics, solutions: dict, readings: np.ndarray) -> np.ndarray:
        """Starts for a new batch: per row, the stored solution (of the latest batches) whose
        readings are nearest, when that is nearer than home, else home (a continuation from
        either follows the same assembly: every stored solution was reached from home)."""
        loops = k._act_in_loops
        target = readings[:, loops]
        latest = list(reversed(solutions.values()))[:_NEARBY_BATCHES]
        # the cheap case first: a batch of as many rows, each within a step of its new readings
        for solved in latest:
            if solved.shape[0] == len(readings):
                change = target - solved[:, k._act_q][:, loops]
                if not change.size or float(np.abs(change).max()) <= CONTINUATION_STEP:
                    return solved
        start = np.array(np.broadcast_to(k._home, (len(readings), k.model.nq)))
        gap = np.abs(target - k._home[k._act_q][loops]).max(axis=1, initial=0.0)
        budget = _NEARBY_PAIRS
        for solved in latest:
            budget -= solved.shape[0] * len(readings)
            if budget < 0:
                break
            distance = np.abs(target[:, None, :] - solved[None, :, k._act_q][..., loops]).max(axis=2, initial=0.0)
            nearest = distance.argmin(axis=1)
            closer = distance[np.arange(len(readings)), nearest] < gap
            start[closer] = solved[nearest[closer]]
            gap[closer] = distance[np.arange(len(readings)), nearest][closer]
        return start

    def _solutions_of(self, readings: np.ndarray) -> tuple[dict, tuple, np.ndarray | None]:
        """The store of each batch's solutions, this batch's key in it and its last solutions.

        A fit solves the same rows at every evaluation with slightly moved parameters: each
        row starts from its own last solution (a Newton step or two) instead of its neighbour's.
        """
        solutions = self.solutions
        token = self._token(readings)
        previous = solutions.pop(token, None)
        if previous is not None:
            solutions[token] = previous  # the latest used last: the oldest are dropped first
        return solutions, token, previous

    @staticmethod
    def _token(readings: np.ndarray) -> tuple:
        data = readings.tobytes()
        return (readings.shape, data) if readings.size <= 4096 else (readings.shape, hash(data))

    def _store(self, solutions: dict, token: tuple, solved: np.ndarray) -> None:
        # new solutions: the predictor, of the last ones, goes (the derivatives keep a new one)
        self._predictors.pop(token, None)
        solutions.pop(token, None)
        solutions[token] = solved
        while len(solutions) > _STORED_BATCHES:
            solutions.pop(next(iter(solutions)))

    # ----------------------------------------------------------------- one Newton iteration
    @staticmethod
    def _evaluate(k: ClosedChainKinematics, tree: TreeBatch, fids: tuple[int, ...], q: np.ndarray) -> tuple:
        """What one Newton iteration needs of every row of ``q``.

        Returns:
            Placements, frame points, joint axes, the loops' world Jacobian ``J1 - J2``
            (R, rows, nv; the derivatives' form), the loop errors (R, rows: ``p1 - p2`` and, for
            a frame loop, ``log3(R2^T R1)``), their Jacobian (Newton's; for a frame loop its
            rotation rows are ``Jlog3 R1^T (w1 - w2)``) and the rows Newton cannot use (a frame
            loop near half a turn).
        """
        placements = tree.forward(q)
        points = tree.frame_points(placements, fids)
        axes = tree.joint_axes(placements)
        count, nv = len(q), k.model.nv
        if not k._loop_frames:
            empty = np.zeros((count, 0, nv))
            return placements, points, axes, empty, np.zeros((count, 0)), empty, np.zeros(count, dtype=bool)
        if k._points_only:
            ends = tree.point_jacobians(axes, points[:, 1:], fids[1:])
            loop_jacobian = (ends[:, 0::2] - ends[:, 1::2]).reshape(count, -1, nv)
            error = (points[:, 1::2] - points[:, 2::2]).reshape(count, -1)
            return placements, points, axes, loop_jacobian, error, loop_jacobian, np.zeros(count, dtype=bool)
        ends = tree.point_jacobians(axes, points[:, 1:], fids[1:], angular=True)
        rotations = tree.frame_rotations(placements, fids[1:])
        loop_jacobian = np.empty((count, k._loop_rows, nv))
        newton_jacobian = np.empty((count, k._loop_rows, nv))
        error = np.empty((count, k._loop_rows))
        far = np.zeros(count, dtype=bool)
        row = 0
        for f, (_, _, size) in enumerate(k._loop_frames):
            difference = ends[:, 2 * f, :size] - ends[:, 2 * f + 1, :size]
            loop_jacobian[:, row:row + size] = difference
            newton_jacobian[:, row:row + 3] = difference[:, :3]
            error[:, row:row + 3] = points[:, 1 + 2 * f] - points[:, 2 + 2 * f]
            if size == 6:
                r1, r2 = rotations[:, 2 * f], rotations[:, 2 * f + 1]
                w, jlog, half_turn = log3_many(r2.transpose(0, 2, 1) @ r1)
                error[:, row + 3:row + 6] = w
                newton_jacobian[:, row + 3:row + 6] = jlog @ r1.transpose(0, 2, 1) @ difference[:, 3:]
                far |= half_turn
            row += size
        return placements, points, axes, loop_jacobian, error, newton_jacobian, far

    def _passive_steps(self, k: ClosedChainKinematics, q: np.ndarray | None, jacobian: np.ndarray,
                       rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Solve the passive loop system of each row, as the kinematics' ``_newton`` does for one.

        Args:
            k: The kinematics.
            q: The rows' configurations (R, nq): Newton's step holds the free passive
                directions at home's; None for a sensitivity (they do not move).
            jacobian: The rows' loop Jacobians by the passive joints (R, rows, np).
            rhs: Right-hand sides (R, rows, m).

        Returns:
            The solutions (R, np, m) and the rows solved (False where singular).
        """
        if k._square and k._rank == k._passive_v.size:
            return self._solve_rows(jacobian, rhs)
        count = len(jacobian)
        if k._hold is not None:
            extra = np.zeros((count, k._hold.shape[0], rhs.shape[2]))
            if q is not None:
                extra[:, :, 0] = (q[:, k._passive_q] - k._home[k._passive_q]) @ k._hold.T
            jacobian = np.concatenate([jacobian, np.broadcast_to(k._hold, (count, *k._hold.shape))], axis=1)
            rhs = np.concatenate([rhs, extra], axis=1)
            kept = k._passive_v.size
        else:
            kept = k._rank
        # the minimum-norm least-squares solution on the kept singular directions
        try:
            u, singular, vt = np.linalg.svd(jacobian, full_matrices=False)
        except np.linalg.LinAlgError:
            return np.zeros((count, k._passive_v.size, rhs.shape[2])), np.zeros(count, dtype=bool)
        kept = min(kept, singular.shape[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            coefficients = (u[..., :kept].transpose(0, 2, 1) @ rhs) / singular[:, :kept, None]
        solution = vt[:, :kept].transpose(0, 2, 1) @ coefficients
        return solution, np.all(np.isfinite(solution), axis=(1, 2))

    @staticmethod
    def _regular(k: ClosedChainKinematics, newton_jacobian: np.ndarray,
                 invert: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The kinematics' ``_regular`` test for every row of Newton's last loop Jacobian, and with
        ``invert`` (a square system of full rank) the passive columns' inverse ``C_p^-1`` of each
        row, else None.

        With the inverse, the LU's pivots are bounded without the LU: with partial pivoting
        ``|l_ij| <= 1`` and ``max |u_kk| <= 2^(n-1) max |a_ij|``, and ``U^-1 = A^-1 P^T L``, so
        ``min |u_kk| >= 1 / (n |A^-1|_inf)``. A row whose bound on ``min / max`` exceeds twice the
        test's limit passes it (the factor 2 covers the factorisation's rounding); the others take
        the LU's pivots themselves. The verdicts are those of the pivots, each row."""
        jacobian = newton_jacobian[..., k._passive_v]
        if k._square and k._rank == k._passive_v.size:
            inverse = None
            if invert:
                try:
                    inverse = np.linalg.inv(jacobian)
                except np.linalg.LinAlgError:
                    inverse = None
            if inverse is None:
                return pivot_ratios(jacobian) > SINGULAR_TOLERANCE, None
            n = jacobian.shape[-1]
            with np.errstate(invalid="ignore", over="ignore"):
                # (einsum's row sums: numpy's sum over a last axis of a few entries is slower)
                least = 1.0 / (n * 2.0 ** (n - 1) * np.einsum("rij->ri", np.abs(inverse)).max(axis=1)
                               * np.abs(jacobian).max(axis=(1, 2)))
            regular = least > 2.0 * SINGULAR_TOLERANCE  # False where not finite
            doubtful = np.flatnonzero(~regular)
            if doubtful.size:
                regular[doubtful] = pivot_ratios(jacobian[doubtful]) > SINGULAR_TOLERANCE
            return regular, inverse
        if k._hold is not None:
            jacobian = np.concatenate([jacobian, np.broadcast_to(k._hold, (len(jacobian), *k._hold.shape))], axis=1)
            needed = k._passive_v.size
        else:
            needed = k._rank
        if needed == 0:
            return np.ones(len(jacobian), dtype=bool), None
        singular = np.linalg.svd(jacobian, compute_uv=False)
        return singular[:, needed - 1] > SINGULAR_TOLERANCE * singular[:, 0], None

    @staticmethod
    def _solve_rows(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``solve(a[r], b[r])`` for every row; a singular row gives zeros and False."""
        try:
            return np.linalg.solve(a, b), np.ones(len(a), dtype=bool)
        except np.linalg.LinAlgError:
            x, ok = np.zeros(b.shape), np.ones(len(a), dtype=bool)
            for r in range(len(a)):
                try:
                    x[r] = np.linalg.solve(a[r], b[r])
                except np.linalg.LinAlgError:
                    ok[r] = False
            return x, ok

    def _newton(self, k: ClosedChainKinematics, tree: TreeBatch, fids: tuple[int, ...], q: np.ndarray,
                usable: np.ndarray, tolerance: float | None,
                unconfirmed: bool = False) -> tuple[np.ndarray, tuple, np.ndarray]:
        """Newton on every usable row of ``q`` at once, as the kinematics' ``_newton`` does on one:
        within ``tolerance`` on every loop row, or by default positions within ``tolerance`` [m]
        and angles within ``angle_tolerance`` [rad].

        ``unconfirmed``: when every row still moving has converged quadratically so far and its
        next step's leftover, so predicted with a margin (:data:`UNCONFIRMED_MARGIN`), is within
        the tolerance, that step is taken without the pass that would confirm it, and the
        kinematics' ``took_unconfirmed_step`` is set. The last evaluation is then the one before
        the step (its loop errors the step's right-hand side), which the caller must read as such.

        Returns:
            The iterates, the last evaluation (:meth:`_evaluate`, at the iterates, or before their
            last unconfirmed step) and the rows that converged within ``tolerance`` [m].
        """
        passive, passive_q = k._passive_v, k._passive_q
        explicit = tolerance is not None
        tolerance = k.tolerance if tolerance is None else tolerance
        usable = usable.copy()
        done = np.zeros(len(q), dtype=bool)
        previous = np.full(len(q), math.inf)
        rotation_rows = k._rotation_rows
        for iteration in range(_BATCH_ITERATIONS + 1):
            evaluation = self._evaluate(k, tree, fids, q)
            error, loop_jacobian = evaluation[4], evaluation[5]
            magnitude = np.abs(error)
            norm = magnitude.max(axis=1) if error.shape[1] else np.zeros(len(q))
            if explicit or k._points_only:
                within = norm <= tolerance
            else:
                within = (magnitude[:, ~rotation_rows].max(axis=1) <= k.tolerance) & (
                    magnitude[:, rotation_rows].max(axis=1, initial=0.0) <= k.angle_tolerance)
            waiting = usable & ~done
            with np.errstate(invalid="ignore"):
                failing = waiting & (evaluation[6] | ~np.isfinite(norm) | ((norm > previous) & (norm > NEWTON_NOISE)))
            usable &= ~failing
            done |= waiting & ~failing & within
            moving = np.flatnonzero(usable & ~done)
            if not moving.size:
                break
            if iteration == _BATCH_ITERATIONS:
                usable[moving] = False
                break
            # e_next = K e^2 with K = e / e_before^2 from the last step, within the tolerance
            last = unconfirmed and iteration > 0 and bool(np.all(
                (norm[moving] <= UNCONFIRMED_ERROR)
                & (UNCONFIRMED_MARGIN * norm[moving] ** 3 <= tolerance * previous[moving] ** 2)))
            previous = norm
            step, ok = self._passive_steps(k, q[moving], loop_jacobian[moving][..., passive],
                                           error[moving][..., None])
            usable[moving[~ok]] = False
            q[moving[ok][:, None], passive_q] -= step[ok][..., 0]
            if last:
                done[moving[ok]] = True
                k.took_unconfirmed_step = True
                break
        return q, evaluation, usable & done

    def _sensitivity(self, k: ClosedChainKinematics, evaluation: tuple,
                     usable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dq_p/dq_a = -C_p^{-1} C_a`` per row at an evaluation (zero on unusable rows)."""
        loop_jacobian = evaluation[5]
        sensitivity = np.zeros((len(loop_jacobian), k._passive_v.size, k._act_v.size))
        rows = np.flatnonzero(usable)
        solved, ok = self._passive_steps(k, None, loop_jacobian[rows][..., k._passive_v],
                                         loop_jacobian[rows][..., k._act_v])
        sensitivity[rows] = -solved
        usable = usable.copy()
        usable[rows[~ok]] = False
        return sensitivity, usable

    # ----------------------------------------------------------------- a block of rows
    def _solve_block(self, k: ClosedChainKinematics, tree: TreeBatch, fids: tuple[int, ...], targets,
                     start: np.ndarray, readings: np.ndarray, derivatives: bool = True,
                     unconfirmed: bool = False) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Solve all rows at once and stack what the derivatives need (as the kinematics'
        ``_snapshot``).

        Every row starts from its row of ``start`` (a configuration closed at its own
        readings: the row's last solution, a nearby batch's, or home). The readings move to
        the targets in equal steps of at most ``CONTINUATION_STEP``, all rows together, each
        step predicted to first order by the passive sensitivity and corrected by Newton (as
        the kinematics' ``_continue`` does for one row), with the tree evaluated in numpy
        (:class:`TreeBatch`). A row that diverges, does not converge within
        ``_BATCH_ITERATIONS``, or ends where the passive loop Jacobian fails the kinematics'
        ``_regular`` test is solved again by its ``solve`` (which follows the assembly from
        home if it must, or raises).

        Returns:
            The solutions (R, nq) and the stacked snapshot arrays (only the frame points and
            the measured frame's rotation without ``derivatives``); with ``unconfirmed``, the
            snapshot may be the one before Newton's last step (:meth:`solve_together`).
        """
        q = np.array(start, dtype=float)
        if k.robot.free_flyer:
            q[:, :7] = k._base_q
        count = len(q)
        act_q = k._act_q
        usable = np.ones(count, dtype=bool)
        inverse = None
        if not k._loop_frames:
            q[:, act_q] = readings
            evaluation = self._evaluate(k, tree, fids, q)
        else:
            origin = q[:, act_q].copy()
            delta = readings - origin
            moving = delta[:, k._act_in_loops]
            span = float(np.abs(moving).max()) if moving.size else 0.0
            steps = max(1, math.ceil(span / CONTINUATION_STEP)) if span > 0.0 else 1
            sensitivity = None
            if span > 0.0:
                sensitivity, usable = self._sensitivity(k, self._evaluate(k, tree, fids, q), usable)
            for step in range(1, steps + 1):
                final = step == steps
                q[:, act_q] = readings if final else origin + delta * (step / steps)
                if sensitivity is not None:
                    q[:, k._passive_q] += (sensitivity @ (delta / steps)[..., None])[..., 0]
                q, evaluation, usable = self._newton(k, tree, fids, q, usable, None if final else PATH_TOLERANCE,
                                                     unconfirmed and final)
                if not final:
                    sensitivity, usable = self._sensitivity(k, evaluation, usable)
            # the regularity test of the kinematics' _regular, on Newton's last loop Jacobian (with
            # point loops the derivatives' too: its inverse serves them)
            regular, inverse = self._regular(k, evaluation[5], invert=derivatives and k._points_only)
            usable &= regular
        placements, points, axes, loop_jacobian = evaluation[:4]
        rotation = np.array(tree.frame_rotation(placements, fids[0]))
        if not derivatives:
            return self._fallback(k, fids, targets, start, readings, q, usable, (points, rotation))
        jacobian = tree.point_jacobians(axes, points[:, :1], fids[:1], angular=True)[:, 0]
        rotations, origins, _ = placements
        # placement-major underneath: each placement's rotations are one contiguous (R, 3, 3)
        # block, which the derivatives multiply as they are (no copy)
        by_target = np.empty((len(targets), count, 3, 3))
        at_target = np.empty((len(targets), count, 3))
        for t, (kind, _, _, b) in enumerate(targets):
            if kind == "base":
                by_target[t] = _EYE3
                at_target[t] = 0.0
            else:
                by_target[t] = rotations[b]
                at_target[t] = origins[b]
        parent_rotation = by_target.transpose(1, 0, 2, 3)
        parent_translation = at_target.transpose(1, 0, 2)
        stacked = (points, rotation, parent_rotation, parent_translation, jacobian, loop_jacobian, inverse)
        return self._fallback(k, fids, targets, start, readings, q, usable, stacked)

    @staticmethod
    def _fallback(k: ClosedChainKinematics, fids, targets, start, readings, q, usable,
                  stacked) -> tuple[np.ndarray, tuple]:
        """Rows the batch left: the kinematics' ``solve`` one by one, written into ``q`` and
        ``stacked`` (and a row's ``C_p^-1`` into the stacked inverse, when there is one; a row
        that cannot be inverted leaves none); the kinematics is left at the last row's solution."""
        for row in np.flatnonzero(~usable):
            k._last = start[row]
            try:
                q[row] = k.solve(readings[row])
            except (UnreachablePoseError, InvalidInputError, ConvergenceError) as err:
                raise RowError(int(row), err) from err
            snapshot = k._snapshot(fids, targets, fresh=True)
            for array, value in zip(stacked, snapshot):
                array[row] = value
            if len(stacked) > len(snapshot) and stacked[-1] is not None:
                try:
                    stacked[-1][row] = np.linalg.inv(snapshot[5][:, k._passive_v])
                except np.linalg.LinAlgError:
                    stacked = (*stacked[:-1], None)
        k._last = q[-1].copy()
        k._sensitivity_at = None
        k._fresh = False
        pin.computeJointJacobians(k.model, k.data, k._last)
        return q, stacked

    # ----------------------------------------------------------------- the entry points
    def solve_one_by_one(self, k: ClosedChainKinematics, readings: np.ndarray) -> Iterator[int]:
        """``k.solve`` each row (from its own last solution if this batch was solved before),
        yielding the row after each so that the caller reads ``k.data``.

        Raises:
            RowError: A row whose loops cannot be closed.
        """
        solutions, token, previous = self._solutions_of(readings)
        solved = np.empty((len(readings), k.model.nq))
        for row, reading in enumerate(readings):
            if previous is not None:
                k._last = previous[row]
            try:
                solved[row] = k.solve(reading)
            except (UnreachablePoseError, InvalidInputError, ConvergenceError) as err:
                raise RowError(row, err) from err
            yield row
        self._store(solutions, token, solved)

    def solve_together(self, k: ClosedChainKinematics, fids: tuple[int, ...], targets, readings: np.ndarray,
                       derivatives: bool, unconfirmed: bool = False) -> list[tuple[np.ndarray, ...]] | None:
        """Solve every row together (:meth:`_solve_block`), in blocks.

        Args:
            k: The kinematics, under its current parameters.
            fids: The measured frame's id, then the loop anchors' (as the kinematics' ``_checked``).
            targets: The placements the derivatives need (the kinematics' ``_affected``).
            readings: (P, n_act) actuated readings, SI.
            derivatives: Stack the whole snapshots (else the frame points and rotation only).
            unconfirmed: Newton's last step may go unconfirmed (:meth:`_newton`): the caller's
                derivatives take the loops' leftover at the snapshot as that step, to first order.

        Returns:
            The stacked snapshots of each block, or None when the robot or the batch does not
            suit the batch evaluator (the caller solves one by one).

        Raises:
            RowError: A row whose loops cannot be closed (carries the row index and the cause).
        """
        tree = self.tree()
        if tree is None or not len(readings):
            return None
        if not k._loop_frames:
            # a tree: nothing to solve, every row starts from home (its passive joints stay there)
            solutions, token, previous = None, None, np.broadcast_to(k._home, (len(readings), k.model.nq))
        else:
            solutions, token, previous = self._solutions_of(readings)
        if previous is None and k._loop_frames and len(readings) < _BATCH_ROWS:
            return None
        if readings.ndim != 2 or readings.shape[1] != k._act_q.size or not np.all(np.isfinite(readings)):
            bad = next((r for r, x in enumerate(np.atleast_2d(readings)) if x.size != k._act_q.size
                        or not np.all(np.isfinite(x))), 0) if readings.ndim == 2 else 0
            try:
                k.solve(np.atleast_2d(readings)[bad])
            except (InvalidInputError, UnreachablePoseError) as err:
                raise RowError(bad, err) from err
        if previous is not None:
            # the predictor with the derivatives only: they take the frame to where the loops close
            # exactly (the closed chain's _point_loop_derivatives), the placements alone do not
            start = self._predicted(k, token, previous) if k._loop_frames and derivatives else previous
        else:
            start = self._nearby_solutions(k, solutions, readings)
            if k._loop_frames and len(readings) >= _COARSE_ROWS and self._far(k, start, readings):
                # far from every known solution: the continuation takes several steps. Take
                # them on every _COARSE_STRIDE-th row only, and start all rows from the nearest
                # of those (most then need one step)
                try:
                    self.solve_together(k, fids, (), readings[::_COARSE_STRIDE], derivatives=False)
                except RowError:
                    pass  # the whole batch reports its own rows
                else:
                    start = self._nearby_solutions(k, solutions, readings)
        # blocks of rows small enough for the processor's cache: the cost stays linear
        solved, blocks = [], []
        for first in range(0, len(readings), _BATCH_BLOCK):
            block = slice(first, first + _BATCH_BLOCK)
            try:
                q, stacked = self._solve_block(k, tree, fids, targets, start[block], readings[block], derivatives,
                                               unconfirmed)
            except RowError as err:
                raise RowError(first + err.row, err.cause) from err.cause
            solved.append(q)
            blocks.append(stacked)
        if solutions is not None:
            self._store(solutions, token, np.concatenate(solved))
        return blocks
