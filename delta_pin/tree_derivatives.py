"""A frame's pose and derivatives on a tree without loops (a serial arm), for many configurations at once.

On a tree, a calibration parameter's effect on a placement moves everything the placement
carries rigidly: in the frame of the placement's parent joint ``b`` (world rotation ``R_b``,
origin ``o_b``) it is a constant screw ``(s, g)`` (translation about ``o_b``, then rotation,
per SI unit of the key; the closed-chain kinematics computes them), so a carried point ``p``
moves by

    dp = R_b s + (R_b g) x (p - o_b) = R_b s - [p - o_b]x R_b g,    dw = R_b g.

An actuated joint ``a`` that carries the frame is the same with ``(s, g) = (0, u_a)`` for a
revolute axis ``u_a`` and ``(u_a, 0)`` for a prismatic one (its Jacobian column). So a row's six
derivative rows are, per joint, the motion matrix ``A_b = [[R_b, -[p - o_b]x R_b], [0, R_b]]``
times that joint's screws (6 x its columns), which change only with the parameter values.

:class:`TreeFrameDerivatives` walks the frame's chain (its ancestors only) for all rows at
once, rows last: each joint's world rotation is kept column by column as a (3, 3 R) array, so
a joint's placement is one BLAS product ``[M^T; m^T] [columns of R_parent]`` (its rotation's
columns and its origin's offset together) and its own rotation four products on contiguous
rows; then the motion matrices of every joint at once and one small product per joint. The
figures are those of Pinocchio's (``updateFramePlacement``, ``getFrameJacobian``) to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from .tree_batch import TreeBatch

__all__ = ["TreeFrameDerivatives"]

_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # (u x d)_i = u_j d_k - u_k d_j
_OTHERS = ((1, 2), (2, 0), (0, 1))  # the two other columns of a rotation about axis i, right-handed
_dot = np.dot
#: Columns of one product at most: the narrower the products, the more rows each block can hold
#: below BLAS's threading size.
_PRODUCT_COLUMNS = 3
#: Rows of a block at most (the walk's arrays: about 2.5 kB a row on a 6-axis arm).
_BLOCK_ROWS = 4096
_EYE_COLUMNS = np.eye(3)[..., None]  # the world's rotation, column by column, for every row


def _runs(columns: np.ndarray, longest: int) -> tuple[tuple[int, int, int], ...]:
    """The runs of consecutive values in increasing ``columns``, cut to at most ``longest``:
    (first, last, the first's value)."""
    breaks = [0, *(np.flatnonzero(np.diff(columns) != 1) + 1).tolist(), len(columns)]
    return tuple((start, min(start + longest, last), int(columns[start]))
                 for first, last in zip(breaks[:-1], breaks[1:]) for start in range(first, last, longest))


def _skew(u: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


class TreeFrameDerivatives:
    """One frame's world pose and its derivatives by parameter keys and actuated readings on a tree.

    Args:
        tree: The batch evaluator of the kinematics' model: its kinds of joints and its copies
            of the placements (kept up to date by the kinematics).
        frame: The frame's id.
        pair_parents: Per (effect, frame) pair that moves the frame, the joint its placement is
            expressed in (0 for the world), (P,).
        pair_columns: Per pair, its key's column, (P,).
        keys: How many key columns.
        actuated: The actuated joints' ids, in the readings' order.
    """

    def __init__(self, tree: TreeBatch, frame: int, pair_parents: np.ndarray, pair_columns: np.ndarray,
                 keys: int, actuated: Sequence[int]) -> None:
        model = tree.model
        self.tree = tree
        self.frame = frame
        self.keys = keys
        chain = []  # the frame's joint and its ancestors, the universe first
        joint = model.frames[frame].parentJoint
        while joint:
            chain.append(joint)
            joint = model.parents[joint]
        self._chain = (0, *reversed(chain))
        self._index = {j: i for i, j in enumerate(self._chain)}
        # per joint after the universe: its id, kind, axis index, unit axis, its parent's index in the chain
        # and its own among the revolute (or prismatic) joints
        self._steps = []
        revolute, prismatic = [], []
        for j in self._chain[1:]:
            kind, axis, unit = tree._kinds[j]
            if kind == "R":
                revolute.append(model.joints[j].idx_q)
            elif kind == "P":
                prismatic.append(model.joints[j].idx_q)
            self._steps.append((j, kind, axis, unit, self._index[int(model.parents[j])],
                                len(revolute) - 1 if kind == "R" else len(prismatic) - 1))
        self._joint_ids = self._chain[1:]
        self._placement_ids = (*(("joint", j) for j in self._joint_ids), ("frame", frame))
        self._root = next((j for j in self._joint_ids if tree._kinds[j][0] == "root"), None)
        self._revolute_q = np.array(revolute, dtype=int)
        self._prismatic_q = np.array(prismatic, dtype=int)
        carrying = set(chain)
        moving = [(keys + k, a) for k, a in enumerate(actuated) if a in carrying]
        columns = [(int(b), int(c)) for b, c in zip(pair_parents, pair_columns)] + [(a, c) for c, a in moving]
        # per chain joint, the distinct columns its motion matrix moves: the products come out
        # grouped by joint
        per_joint = [sorted({c for b, c in columns if b == joint}) for joint in self._chain]
        edges = np.cumsum([0] + [len(c) for c in per_joint]).tolist()
        self._groups = tuple((b, first, last) for b, (first, last) in enumerate(zip(edges[:-1], edges[1:]))
                             if last > first)
        grouped = [(self._chain[b], c) for b, cols in enumerate(per_joint) for c in cols]
        where = {entry: i for i, entry in enumerate(grouped)}
        width = keys + len(actuated)
        column_of = np.array([c for _, c in grouped], dtype=int)
        self._width = width
        if np.unique(column_of).size == column_of.size:
            # every column from one joint, or from none (zero): each joint's product is written
            # straight into its columns, a run of consecutive ones at a time
            self._runs = tuple(_runs(column_of[first:last], _PRODUCT_COLUMNS) for _, first, last in self._groups)
            self._unmoved = np.setdiff1d(np.arange(width), column_of)
            self._summed = None
            widest = max((last - first for runs in self._runs for first, last, _ in runs), default=1)
        else:
            # a key of several placements under different joints: their rows add
            self._runs, self._unmoved, self._summed = None, None, column_of
            widest = max((last - first for _, first, last in self._groups), default=1)
        # rows evaluated together at most: each product stays below the size from which BLAS
        # starts threads (65536 x 4 multiply-adds), whose start costs more than the product; the
        # fewer the blocks, the fewer the walk's numpy calls
        self._block = max(8, min(_BLOCK_ROWS, 200_000 // (36 * widest)))
        # where each pair's screw goes: its joint's six rows, its grouped column
        self._pair_rows = 6 * np.array([self._index[int(b)] for b in pair_parents], dtype=int)[:, None] + np.arange(6)
        self._pair_columns = np.array([where[(int(b), int(c))] for b, c in zip(pair_parents, pair_columns)],
                                      dtype=int)[:, None]
        # whether two pairs write the same entry (two placements of a combined key under one joint)
        entries = np.broadcast_arrays(self._pair_rows, self._pair_columns)
        flat = (entries[0] * len(grouped) + entries[1]).ravel()
        self._pairs_share = np.unique(flat).size != flat.size
        # the readings' columns do not depend on the parameters: a joint's axis in its own frame
        self._fixed = np.zeros((6 * len(self._chain), len(grouped)))
        for c, a in moving:
            kind, _, unit = tree._kinds[a]
            rows = 6 * self._index[a] + (3 if kind == "R" else 0)
            self._fixed[rows:rows + 3, where[(a, c)]] = unit

    def constants(self, shift: np.ndarray, turn: np.ndarray, base: np.ndarray | None) -> tuple:
        """What :meth:`evaluate` needs of the current parameter values: the chain's placements and,
        per joint, its screws (its columns x 6).

        Args:
            shift: Per pair, the translation about its joint's origin ``s`` (P, 3), in [m] per SI unit.
            turn: Per pair, the rotation ``g`` (P, 3), in [rad] per SI unit.
            base: The free-flyer root's configuration (7,) (position, quaternion), or None.
        """
        tree = self.tree
        stacked = self._fixed.copy()
        # add, not assign: two placements of a combined key may share a joint and a column
        # (np.add.at then, which adds each; else one fancy-indexed addition, the same sums)
        screws = np.concatenate([shift, turn], axis=1)
        if self._pairs_share:
            np.add.at(stacked, (self._pair_rows, self._pair_columns), screws)
        else:
            stacked[self._pair_rows, self._pair_columns] += screws
        # per joint its (columns, 6) block: slices of one transposed copy (BLAS reads them in place)
        stacked = stacked.T.copy()
        screws = tuple((b, stacked[first:last, 6 * b:6 * b + 6]) for b, first, last in self._groups)
        # each joint's placement in its parent as [M^T; m^T] (4, 3): one product gives the columns
        # of R_parent M and R_parent m
        placements = np.empty((len(self._steps) + 1, 4, 3))
        for i, (kind, index) in enumerate(self._placement_ids):
            rotation, translation = tree.placement_arrays(kind, index)
            placements[i, :3] = rotation.T
            placements[i, 3] = translation
        if self._root is not None:
            # the held base, the same for every row: its world placement (its parent is the world)
            world = tree._joints[self._root][0] * (pin.SE3.Identity() if base is None else pin.XYZQUATToSE3(base))
            placements[0, :3] = world.rotation.T
            placements[0, 3] = world.translation
        return screws, placements

    def evaluate(self, q: np.ndarray, constants: tuple,
                 derivatives: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The frame's world points, rotations and derivatives at configurations ``q`` (R, nq).

        Args:
            q: The configurations, the free-flyer root (if any) the same in every row.
            constants: :meth:`constants` under the current parameter values.
            derivatives: Whether to compute the derivatives (else None).

        Returns:
            Points (R, 3) in [m], rotations (R, 3, 3), and the derivatives (R, 6, keys + readings)
            (None without ``derivatives``): the position's rows, then the world angular
            displacement's (LOCAL_WORLD_ALIGNED), per SI unit.
        """
        block = self._block
        if len(q) <= block:
            return self._evaluate(q, constants, derivatives)
        parts = [self._evaluate(q[first:first + block], constants, derivatives) for first in range(0, len(q), block)]
        return (np.concatenate([part[0] for part in parts]), np.concatenate([part[1] for part in parts]),
                np.concatenate([part[2] for part in parts]) if derivatives else None)

    def _evaluate(self, q: np.ndarray, constants: tuple,
                  derivatives: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`evaluate` of one block of rows; the derivatives a view."""
        screws, placements = constants
        frame = placements[-1]
        rows = len(q)
        # per chain joint its motion matrix, rows last, as (column k, joint, row i, R): each joint's
        # (6, 6 R) block is one product's operand, and its top left block, the columns of the
        # joint's world rotation, what the walk down the chain computes
        if derivatives:
            motion = np.empty((6, len(self._chain), 6, rows))
            columns = motion[:3, :, :3]
        else:  # the rotations alone
            columns = np.empty((3, len(self._chain), 3, rows))
        origins = np.empty((len(self._chain), 3, rows))
        columns[:, 0] = _EYE_COLUMNS
        origins[0] = 0.0
        angles = q[:, self._revolute_q].T
        cosines, sines = np.cos(angles), np.sin(angles)
        shifts = q[:, self._prismatic_q].T
        scratch = np.empty((3, rows))
        for (j, kind, axis, unit, parent, index), placement in zip(self._steps, placements):
            at = self._index[j]
            out = columns[:, at]
            if kind == "root":
                out[:] = placement[:3, :, None]
                origins[at] = placement[3, :, None]
                continue
            # (4, 3, R): the columns of R_parent M, then R_parent m
            both = _dot(placement, columns[:, parent].reshape(3, -1)).reshape(4, 3, rows)
            np.add(origins[parent], both[3], out=origins[at])
            if kind == "R":
                c, s = cosines[index], sines[index]
                if axis is not None:
                    u, w = _OTHERS[axis]
                    out[axis] = both[axis]
                    # a_u c + a_w s and a_w c - a_u s, each product written where it goes
                    np.multiply(both[u], c, out=out[u])
                    out[u] += np.multiply(both[w], s, out=scratch)
                    np.multiply(both[w], c, out=out[w])
                    out[w] -= np.multiply(both[u], s, out=scratch)
                else:
                    # R Rot(u, q) = R (I + s K + (1 - c) K^2), column by column
                    k = _skew(unit)
                    turned = np.tensordot(k.T, both[:3], axes=1)
                    out[:] = both[:3] + s * turned + (1.0 - c) * np.tensordot(k.T, turned, axes=1)
            else:
                out[:] = both[:3]
                direction = both[axis] if axis is not None else np.tensordot(unit, both[:3], axes=1)
                origins[at] += direction * shifts[index]
        at = len(self._chain) - 1
        both = _dot(frame, columns[:, at].reshape(3, -1)).reshape(4, 3, rows)
        point = origins[at] + both[3]
        rotation = both[:3].transpose(2, 1, 0)
        if not derivatives:
            return point.T.copy(), np.ascontiguousarray(rotation), None
        arm = np.subtract(point, origins, out=origins)
        motion[3:, :, 3:] = columns
        motion[:3, :, 3:] = 0.0
        # -[d]x R: column k is R e_k x d, by rolled components (np.cross costs more)
        np.multiply(columns[:, :, _NEXT], arm[:, _AFTER], out=motion[3:, :, :3])
        motion[3:, :, :3] -= columns[:, :, _AFTER] * arm[:, _NEXT]
        # one small product per joint (its columns only), each below the size at which BLAS starts threads
        if self._summed is not None:
            parts = [_dot(block, motion[:, b].reshape(6, -1)) for b, block in screws]
            grouped = np.zeros((self._width, 6 * rows))
            np.add.at(grouped, self._summed, np.concatenate(parts))
        else:
            grouped = np.empty((self._width, 6 * rows))
            grouped[self._unmoved] = 0.0
            for (b, block), runs in zip(screws, self._runs):
                operand = motion[:, b].reshape(6, -1)
                for first, last, column in runs:
                    _dot(block[first:last], operand, out=grouped[column:column + last - first])
        derivatives = grouped.reshape(-1, 6, rows).transpose(2, 1, 0)
        return point.T.copy(), np.ascontiguousarray(rotation), derivatives
