"""A kinematic tree evaluated for many configurations at once, in numpy.

Pinocchio evaluates one configuration per call. A fit evaluates the same few hundred rows at
every iteration, and there the cost is not Pinocchio's arithmetic (a joint-Jacobian pass of the
Delta takes under a microsecond) but the Python around each call. :class:`TreeBatch` walks the
tree once per joint for all rows together: each joint's world rotation and origin as ``(R, 3, 3)``
and ``(R, 3)`` arrays, then the frames' points and their Jacobians (LOCAL_WORLD_ALIGNED, as
``pin.getFrameJacobian``), with the same joint and frame placements as the Pinocchio model at the
moment of the call, so calibration parameters apply as they do for Pinocchio.

Supported: a free-flyer root under the universe (one placement for all rows, the held base) and
one-degree-of-freedom revolute and prismatic joints, axis-aligned or not. :meth:`TreeBatch.build`
returns None for a model with any other joint, and the caller keeps Pinocchio.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
import scipy.linalg

__all__ = ["TreeBatch", "log3_many", "pivot_ratios", "stacked_product"]

_ALIGNED = {
    "JointModelRX": ("R", 0), "JointModelRY": ("R", 1), "JointModelRZ": ("R", 2),
    "JointModelPX": ("P", 0), "JointModelPY": ("P", 1), "JointModelPZ": ("P", 2),
}
_UNALIGNED = {"JointModelRevoluteUnaligned": "R", "JointModelPrismaticUnaligned": "P"}
# the two other columns of a rotation about axis i, in the right-handed order (j, k)
_OTHERS = ((1, 2), (2, 0), (0, 1))
_EYE = np.eye(3)
_EYE.flags.writeable = False
_EYE_BYTES = _EYE.tobytes()
_dot = np.dot
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
_SMALL_LU = 16  # up to this size the batched pivots are computed here, above by LAPACK


def stacked_product(stack: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``stack @ matrix`` for a stack of matrices ``(..., n, m)`` and one matrix ``(m, k)`` or vector
    ``(m,)``, as one BLAS product of the stacked rows: numpy's matmul calls BLAS once per matrix of
    the stack, which costs more than the arithmetic for 3 x 3 rotations."""
    if stack.ndim <= 2:
        return stack @ matrix
    # np.dot: the same BLAS call as matmul (the same bits) with less of numpy's dispatch around it
    product = _dot(stack.reshape(-1, stack.shape[-1]), matrix)
    return product.reshape(*stack.shape[:-1], *matrix.shape[1:])


def _skew(u: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


class TreeBatch:
    """Placements and point Jacobians of a Pinocchio tree for stacked configurations.

    Build it with :meth:`build`. It keeps the model's joint and frame placements as they were
    at the build; call :meth:`refresh` after changing them (``ClosedChainKinematics`` does,
    on every parameter change).
    """

    def __init__(self, model: pin.Model, kinds: list[tuple[str, int | None, np.ndarray | None]]) -> None:
        self.model = model
        self._kinds = kinds  # per joint: ("root" | "R" | "P", aligned axis index or None, unit axis)
        self._parents = [int(p) for p in model.parents]
        self._idx_q = [model.joints[j].idx_q for j in range(model.njoints)]
        self._idx_v = [model.joints[j].idx_v for j in range(model.njoints)]
        # joints with a coordinate of their own: the Jacobians' columns
        self._moving = [j for j in range(1, model.njoints) if kinds[j][0] in ("R", "P")]
        ancestors: list[list[int]] = [[] for _ in range(model.njoints)]
        for j in range(1, model.njoints):
            ancestors[j] = ancestors[self._parents[j]] + ([j] if kinds[j][0] in ("R", "P") else [])
        self._support = ancestors
        revolute = [j for j in range(1, model.njoints) if kinds[j][0] == "R"]
        self._revolute_q = np.array([self._idx_q[j] for j in revolute], dtype=int)
        self._revolute_column = {j: k for k, j in enumerate(revolute)}
        self._support_cache: dict[tuple[int, ...], tuple] = {}
        self.refresh()

    def refresh(self, joints: Sequence[int] | None = None, frames: Sequence[int] | None = None,
                given: dict[int, tuple[pin.SE3, np.ndarray, np.ndarray]] | None = None) -> None:
        """Read the model's joint and frame placements again (after they changed).

        Args:
            joints: The joints whose placements changed (default: every joint).
            frames: The frames whose placements changed (default: every frame).
            given: Per joint, its new placement as set in the model with its rotation and
                translation as arrays (not to be changed): not read back from the model.
        """
        model = self.model
        self._root = None
        if joints is None or frames is None:
            self._joints = [None] * model.njoints
            self._frames = [None] * model.nframes
            joints, frames = range(model.njoints), range(model.nframes)
        given = given or {}
        for j in joints:
            if j in given:
                placement, rotation, translation = given[j]
            else:
                placement = model.jointPlacements[j]
                rotation, translation = np.array(placement.rotation), np.array(placement.translation)
            self._joints[j] = (placement, rotation, translation, rotation.tobytes() == _EYE_BYTES)
        for f in frames:
            frame = model.frames[f]
            placement = frame.placement
            self._frames[f] = (frame.parentJoint, np.array(placement.rotation), np.array(placement.translation))

    def placement_arrays(self, kind: str, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The rotation and translation of joint (``kind`` "joint") or frame ``index``'s placement in
        its parent, as last read (:meth:`refresh`); not to be changed."""
        entry = self._joints[index] if kind == "joint" else self._frames[index]
        return entry[1], entry[2]

    @classmethod
    def build(cls, model: pin.Model) -> TreeBatch | None:
        """The batch evaluator of ``model``, or None when it has a joint this one cannot do."""
        kinds: list[tuple[str, int | None, np.ndarray | None]] = [("universe", None, None)]
        for j in range(1, model.njoints):
            joint = model.joints[j]
            name = joint.shortname()
            if name == "JointModelFreeFlyer" and model.parents[j] == 0:
                kinds.append(("root", None, None))
            elif name in _ALIGNED:
                kind, axis = _ALIGNED[name]
                kinds.append((kind, axis, np.eye(3)[axis]))
            elif name in _UNALIGNED:
                axis = np.asarray(joint.extract().axis, dtype=float).copy()
                kinds.append((_UNALIGNED[name], None, axis / np.linalg.norm(axis)))
            else:
                return None
        return cls(model, kinds)

    # ------------------------------------------------------------------ placements
    def forward(self, q: np.ndarray) -> tuple[list, list, int]:
        """World rotation and origin of every joint for each row of ``q`` (R, nq).

        The free-flyer root is read from the first row (it is held: the same in every row).

        Returns:
            Two lists indexed by joint: rotations, each ``(R, 3, 3)`` or one ``(3, 3)`` for a
            joint that no coordinate moves, and origins, ``(R, 3)`` or ``(3,)``; then ``R``.
        """
        rows = q.shape[0]
        rotations: list = [_EYE]
        origins: list = [_ZERO3]
        parents, joints, idx_q = self._parents, self._joints, self._idx_q
        # every revolute joint's cosine and sine in one call each (rows, joints, 1)
        angles = q[:, self._revolute_q]
        cosines, sines = np.cos(angles)[..., None], np.sin(angles)[..., None]
        scratch = None
        # the arithmetic is a few hundred flops a joint: what costs is each numpy call, so
        # there are as few as the formulas allow (the same operations in the same order as
        # Pinocchio's composition, so every bit is the same as before)
        for j, (kind, axis, unit) in enumerate(self._kinds):
            if j == 0:
                continue
            parent = parents[j]
            placement, local_r, local_t, identity = joints[j]
            if kind == "root":
                held = q[0, idx_q[j]:idx_q[j] + 7] if rows else None
                token = (j, None if held is None else held.tobytes())
                if self._root is None or self._root[0] != token:
                    # the held base is the same for every row and changes only with the base keys
                    base = pin.XYZQUATToSE3(held) if rows else pin.SE3.Identity()
                    world = pin.SE3(rotations[parent], origins[parent]) * placement * base
                    rotation, translation = world.rotation.copy(), world.translation.copy()
                    rotation.flags.writeable = translation.flags.writeable = False
                    self._root = (token, rotation, translation)
                rotations.append(self._root[1])
                origins.append(self._root[2])
                continue
            above_r, above_t = rotations[parent], origins[parent]
            stacked = above_r.ndim == 3
            if stacked:
                flat = above_r.reshape(-1, 3)  # the rotations built here are contiguous
                a = above_r if identity else _dot(flat, local_r).reshape(rows, 3, 3)
                t = above_t + _dot(flat, local_t).reshape(rows, 3)
            else:
                a = above_r if identity else above_r @ local_r
                t = above_t + above_r @ local_t
            if kind == "R":
                column = self._revolute_column[j]
                if axis is not None:
                    c, s = cosines[:, column], sines[:, column]
                    r = np.empty((rows, 3, 3))
                    u, w = _OTHERS[axis]
                    au, aw = a[..., :, u], a[..., :, w]
                    r[:, :, axis] = a[..., :, axis]
                    # a_u c + a_w s and a_w c - a_u s, each product written where it goes
                    if scratch is None:
                        scratch = np.empty((rows, 3))
                    column_u, column_w = r[:, :, u], r[:, :, w]
                    np.multiply(au, c, out=column_u)
                    column_u += np.multiply(aw, s, out=scratch)
                    np.multiply(aw, c, out=column_w)
                    column_w -= np.multiply(au, s, out=scratch)
                else:
                    c, s = cosines[:, column, 0], sines[:, column, 0]
                    k = _skew(unit)
                    ak = stacked_product(a, k)
                    r = a + s[:, None, None] * ak + (1.0 - c)[:, None, None] * stacked_product(ak, k)
                rotations.append(r)
                origins.append(t if stacked else np.broadcast_to(t, (rows, 3)))
            else:
                direction = a[..., :, axis] if axis is not None else stacked_product(a, unit)
                rotations.append(a if stacked else np.broadcast_to(a, (rows, 3, 3)))
                origins.append(t + direction * q[:, idx_q[j], None])
        return rotations, origins, rows

    def frame_points(self, placements: tuple[list, list, int], fids: Sequence[int]) -> np.ndarray:
        """World points (R, F, 3) of frames ``fids``."""
        rotations, origins, rows = placements
        out = np.empty((rows, len(fids), 3))
        for k, f in enumerate(fids):
            i, _, translation = self._frames[f]
            out[:, k] = origins[i] + stacked_product(rotations[i], translation)
        return out

    def frame_rotation(self, placements: tuple[list, list, int], fid: int) -> np.ndarray:
        """World rotation (R, 3, 3) of frame ``fid``."""
        rotations, _, rows = placements
        i, rotation, _ = self._frames[fid]
        return np.broadcast_to(stacked_product(rotations[i], rotation), (rows, 3, 3))

    def frame_rotations(self, placements: tuple[list, list, int], fids: Sequence[int]) -> np.ndarray:
        """World rotations (R, F, 3, 3) of frames ``fids``."""
        rotations, _, rows = placements
        out = np.empty((rows, len(fids), 3, 3))
        for k, f in enumerate(fids):
            i, rotation, _ = self._frames[f]
            out[:, k] = stacked_product(rotations[i], rotation)
        return out

    def _supports(self, fids: tuple[int, ...]) -> tuple:
        """Per frame: the joints that carry it, their velocity columns and which of them are prismatic."""
        entry = self._support_cache.get(fids)
        if entry is None:
            model = self.model
            entry = []
            for f in fids:
                joints = self._support[model.frames[f].parentJoint]
                prismatic = np.array([self._kinds[j][0] == "P" for j in joints], dtype=bool)
                entry.append((np.array(joints, dtype=int), np.array([self._idx_v[j] for j in joints], dtype=int),
                              prismatic if prismatic.any() else None))
            entry = self._support_cache[fids] = tuple(entry)
        return entry

    def joint_axes(self, placements: tuple[list, list, int]) -> tuple[np.ndarray, np.ndarray]:
        """World axes and origins of every joint, ``(3, njoints, R)`` each (zero where none).

        Component first and rows last: the Jacobians' products then run over contiguous rows
        (numpy is slow on a last axis of three)."""
        rotations, origins, rows = placements
        axes = np.zeros((3, self.model.njoints, rows))
        where = np.zeros((3, self.model.njoints, rows))
        for j in self._moving:
            _, axis, unit = self._kinds[j]
            r = rotations[j]
            axes[:, j] = (r[..., :, axis] if axis is not None else stacked_product(r, unit)).T
            where[:, j] = origins[j].T
        return axes, where

    def point_jacobians(
        self, axes: tuple[np.ndarray, np.ndarray], points: np.ndarray, fids: tuple[int, ...],
        angular: bool = False,
    ) -> np.ndarray:
        """Jacobians of frames' points (LOCAL_WORLD_ALIGNED), ``(R, F, 3 or 6, nv)``.

        Columns of joints that do not carry a frame, and of the free-flyer root, are zero.

        Args:
            axes: :meth:`joint_axes` of the same placements.
            points: The frames' world points (R, F, 3), from :meth:`frame_points`.
            fids: The frames, in the order of ``points``.
            angular: Add the three angular rows below the linear ones.
        """
        world_axes, world_origins = axes
        rows = points.shape[0]
        out = np.zeros((rows, len(fids), 6 if angular else 3, self.model.nv))
        for k, (joints, columns, prismatic) in enumerate(self._supports(fids)):
            if not joints.size:
                continue
            # np.take, not fancy indexing: numpy's indexing is several times slower off the last axis
            a = np.take(world_axes, joints, axis=1)  # (3, joints, R)
            d = points[:, k].T[:, None, :] - np.take(world_origins, joints, axis=1)
            linear = np.empty(a.shape)
            linear[0] = a[1] * d[2] - a[2] * d[1]
            linear[1] = a[2] * d[0] - a[0] * d[2]
            linear[2] = a[0] * d[1] - a[1] * d[0]
            if prismatic is not None:
                linear[:, prismatic] = a[:, prismatic]
            out[:, k, :3, columns] = linear.transpose(1, 2, 0)
            if angular:
                if prismatic is not None:
                    a = a.copy()
                    a[:, prismatic] = 0.0
                out[:, k, 3:, columns] = a.transpose(1, 2, 0)
        return out


def pivot_ratios(matrices: np.ndarray) -> np.ndarray:
    """Smallest over largest pivot magnitude of each matrix's LU factorisation with partial
    pivoting (the rows' maximum in each column, as LAPACK's ``getrf``), for ``(R, n, n)``;
    0 for a matrix with a zero or non-finite pivot."""
    u = np.array(matrices, dtype=float)
    count, n = u.shape[0], u.shape[-1]
    if n > _SMALL_LU and count:
        # larger systems (a hexapod's 36 passive joints): LAPACK's own getrf on each matrix
        # (scipy batches it), faster than the column loop below
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            factors, _ = scipy.linalg.lu_factor(u, check_finite=False)
        magnitude = np.abs(np.diagonal(factors, axis1=-2, axis2=-1))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = magnitude.min(axis=1) / magnitude.max(axis=1)
        return np.where(np.isfinite(ratio) & np.all(np.isfinite(magnitude), axis=1), ratio, 0.0)
    # rows last, (n, n, R): every step's products run over contiguous rows (numpy is slow on a
    # last axis of a few columns); the same operations on each element as row by row
    u = np.ascontiguousarray(np.moveaxis(u, 0, -1))
    pivots = np.empty((n, count))
    rows = np.arange(count)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(n):
            p = k + np.abs(u[k:, k]).argmax(axis=0)
            swap = p != k
            if swap.any():
                r = rows[swap]
                top = u[k][:, r]
                u[k][:, r] = u[p[swap], :, r].T
                u[p[swap], :, r] = top.T
            pivot = u[k, k]
            pivots[k] = pivot
            if k + 1 < n:
                factors = u[k + 1:, k] / pivot
                u[k + 1:, k + 1:] -= factors[:, None, :] * u[k, None, k + 1:]
        magnitude = np.abs(pivots)
        ratio = magnitude.min(axis=0) / magnitude.max(axis=0)
    return np.where(np.isfinite(ratio) & np.all(np.isfinite(pivots), axis=0), ratio, 0.0)


def log3_many(rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``pin.log3`` and ``pin.Jlog3`` of stacked rotations (R, 3, 3), and the rows near half a
    turn (angle above 3 rad), where both are left to Pinocchio.

    ``log3(E) = theta / (2 sin theta) vee(E - E^T)`` and
    ``Jlog3 = alpha I + beta w w^T + [w]x / 2`` with ``alpha = (theta / 2) / tan(theta / 2)`` and
    ``beta = (1 - alpha) / theta^2``, by their series below 1e-4 rad. (Pinocchio's own Jlog3 loses
    about 1e-9 between 1e-4 and 1e-3 rad to the cancellation in ``1 - cos theta``.)
    """
    e = np.asarray(rotations, dtype=float)
    cosine = np.clip((np.trace(e, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cosine)
    vee = np.stack([e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], axis=1)
    small = theta < 1e-4
    sine = np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * sine))
        w = factor[:, None] * vee
        t2 = theta**2
        # alpha = theta sin / (2 (1 - cos)) = (theta / 2) / tan(theta / 2), free of 1 - cos
        alpha = np.where(small, 1.0 - t2 / 12.0 - t2**2 / 720.0, 0.5 * theta / np.tan(0.5 * theta))
        beta = np.where(small, 1.0 / 12.0 + t2 / 720.0, (1.0 - alpha) / t2)
    skew = np.zeros(e.shape)
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    jacobian = alpha[:, None, None] * np.eye(3) + beta[:, None, None] * (w[:, :, None] * w[:, None, :]) + 0.5 * skew
    return w, jacobian, theta > 3.0
