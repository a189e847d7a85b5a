"""Closed-chain kinematics: loops assembled by Newton on the passive joints, and derivatives.

The state of a robot is its full configuration ``q``: the free-flyer root (set from the base
parameters), the actuated joints (given) and the passive joints, solved so that every loop
closure holds. With ``c(q) = 0`` the stacked constraint errors of Pinocchio's constraint models,
Newton's step on the passive velocity components is ``dq_p = -C_p^{-1} c`` with
``C_p = dc/dq_p`` from ``pin.getConstraintsJacobian``.

Derivatives through the loop follow from the implicit function theorem. With ``r(q, pi)`` the
world-frame loop residual (``p1 - p2`` per point loop) and ``pi`` the parameters (or the actuated
readings), ``dq_p/dpi = -(dr/dq_p)^{-1} dr/dpi`` and a frame's position moves by
``dp/dpi = (dp/dpi)_direct + J_p dq_p/dpi``. A parameter that perturbs a placement moves every
point downstream of it rigidly: by ``v + w x (p - c)`` for its world screw ``(v, w)`` about
the placement origin ``c``.

Many rows of readings are solved together by :class:`~delta_pin.chain_batch.ChainBatch`, which
each kinematics owns (:meth:`ClosedChainKinematics.frame_placements_many`,
:meth:`~ClosedChainKinematics.frame_derivatives_many`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv as _gesv
from scipy.linalg.lapack import dgetrf as _getrf

from .calibration_parameters import CalibrationParameter, ParameterSet, base_parameters
from .chain_batch import ChainBatch
from .errors import ConvergenceError, InvalidInputError, RowError, UnreachablePoseError
from .loop_assembly import (
    CONTINUATION_STEP,
    NEWTON_NOISE,
    PATH_TOLERANCE,
    SINGULAR_TOLERANCE,
    LoopSystem,
    chordal_loop_errors,
    damped_least_squares,
    loop_errors,
    min_norm_solve,
    system_rank,
)
from .robot_model import RobotModel
from .tree_derivatives import TreeFrameDerivatives

__all__ = ["ClosedChainKinematics", "FrameDerivatives", "FrameDerivativesBatch", "RowError"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_XYZ = np.arange(3)
_EYE3 = np.eye(3)
_dot = np.dot  # the BLAS product of matmul (the same bits) with less dispatch around it
_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # (w x d)_i = w_j d_k - w_k d_j
_SMALLEST_STEP = 1.0 / 4096.0  # of the whole path: below, the loops cannot follow
_ZERO9 = np.zeros(9)
_ZERO9.flags.writeable = False


@dataclass(frozen=True)
class FrameDerivatives:
    """A frame's world pose and its derivatives at a solved configuration.

    Attributes:
        position: Frame origin in the world, in [m].
        rotation: Frame orientation in the world (3x3).
        d_position_d_parameters: (3, n) derivative of ``position`` by the parameters, in SI.
        d_rotation_d_parameters: (3, n) world angular displacement per parameter unit.
        d_position_d_actuated: (3, n_act) derivative of ``position`` by the actuated readings.
        d_rotation_d_actuated: (3, n_act) world angular displacement per reading unit.
        keys: Parameter keys of the columns.
    """

    position: np.ndarray
    rotation: np.ndarray
    d_position_d_parameters: np.ndarray
    d_rotation_d_parameters: np.ndarray
    d_position_d_actuated: np.ndarray
    d_rotation_d_actuated: np.ndarray
    keys: tuple[str, ...]


@dataclass(frozen=True)
class FrameDerivativesBatch:
    """:class:`FrameDerivatives` of one frame at several solves, stacked on a first axis.

    Attributes:
        position: (P, 3) frame origins in the world, in [m].
        rotation: (P, 3, 3) frame orientations in the world.
        d_position_d_parameters: (P, 3, n) derivatives of ``position`` by the parameters, SI.
        d_rotation_d_parameters: (P, 3, n) world angular displacements per parameter unit.
        d_position_d_actuated: (P, 3, n_act) derivatives of ``position`` by the readings.
        d_rotation_d_actuated: (P, 3, n_act) world angular displacements per reading unit.
        keys: Parameter keys of the columns.
    """

    position: np.ndarray
    rotation: np.ndarray
    d_position_d_parameters: np.ndarray
    d_rotation_d_parameters: np.ndarray
    d_position_d_actuated: np.ndarray
    d_rotation_d_actuated: np.ndarray
    keys: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.position.shape[0])

    def seen_from(self, observer: FrameDerivativesBatch) -> FrameDerivativesBatch:
        """This frame's placement in an observer's frame at the same solves, and its derivatives.

        With ``(o, R_o)`` the observer's world pose, ``p' = R_o^T (p - o)`` and ``R' = R_o^T R``; a
        world motion ``(dp, dw)`` of the frame and ``(do, dw_o)`` of the observer move them by
        ``dp' = R_o^T (dp - do - dw_o x (p - o))`` and, as an angular displacement in the
        observer's frame, ``dw' = R_o^T (dw - dw_o)``.

        Args:
            observer: The observer frame's batch, at the same rows and keys.
        """
        if observer.keys != self.keys or len(observer) != len(self):
            raise InvalidInputError("an observer's frames must be solved at the same rows and keys")
        back = observer.rotation.transpose(0, 2, 1)
        arm = self.position - observer.position

        def moved(dp, dw, dpo, dwo):
            swept = np.cross(dwo.transpose(0, 2, 1), arm[:, None, :]).transpose(0, 2, 1)
            return back @ (dp - dpo - swept), back @ (dw - dwo)

        dp_par, dw_par = moved(self.d_position_d_parameters, self.d_rotation_d_parameters,
                               observer.d_position_d_parameters, observer.d_rotation_d_parameters)
        dp_act, dw_act = moved(self.d_position_d_actuated, self.d_rotation_d_actuated,
                               observer.d_position_d_actuated, observer.d_rotation_d_actuated)
        return FrameDerivativesBatch(
            (back @ arm[:, :, None])[..., 0], back @ self.rotation, dp_par, dw_par, dp_act, dw_act, self.keys,
        )

    def __getitem__(self, index: int) -> FrameDerivatives:
        return FrameDerivatives(
            self.position[index].copy(), self.rotation[index].copy(),
            self.d_position_d_parameters[index].copy(), self.d_rotation_d_parameters[index].copy(),
            self.d_position_d_actuated[index].copy(), self.d_rotation_d_actuated[index].copy(),
            self.keys,
        )


_RPY_USED = np.array([0, 1, 4, 5])  # of own-frame (roll, pitch, yaw) then parent-axis angles, those the Jacobians use


def _rpy_jacobians(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``pin.rpy.computeRpyJacobian`` of stacked own-frame angles ``angles[:, :3]`` in LOCAL and
    parent-axis angles ``angles[:, 3:]`` in WORLD, (T, 3, 3) each, in one pass: the same
    products of the same sines and cosines as Pinocchio's, so the same bits.

    ``J_local = [[1, 0, -sp], [0, cr, sr cp], [0, -sr, cr cp]]`` and
    ``J_world = [[cp cy, -sy, 0], [cp sy, cy, 0], [-sp, 0, 1]]``.
    """
    count = len(angles)
    # the four angles' sines and cosines in one call each: (T, 4) of roll, pitch, pitch, yaw
    used = angles[:, _RPY_USED]
    sines, cosines = np.sin(used), np.cos(used)
    sr, cr = sines[:, 0], cosines[:, 0]
    sp, cp = sines[:, 1], cosines[:, 1]
    local = np.zeros((count, 3, 3))
    local[:, 0, 0] = 1.0
    local[:, 0, 2] = -sp
    local[:, 1, 1] = cr
    local[:, 1, 2] = sr * cp
    local[:, 2, 1] = -sr
    local[:, 2, 2] = cr * cp
    sp, cp = sines[:, 2], cosines[:, 2]
    sy, cy = sines[:, 3], cosines[:, 3]
    world = np.zeros((count, 3, 3))
    world[:, 0, 0] = cp * cy
    world[:, 0, 1] = -sy
    world[:, 1, 0] = cp * sy
    world[:, 1, 1] = cy
    world[:, 2, 0] = -sp
    world[:, 2, 2] = 1.0
    return local, world


def _turned_by(rotations: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """``exp([w]x) R`` for stacked rotations (R, 3, 3) and world rotation vectors ``w`` (R, 3) of
    about 1e-12 rad, to first order: ``R + w x R`` column by column (the next order is 1e-24)."""
    w = turns[:, :, None]
    out = rotations.copy()
    out[:, 0] += w[:, 1] * rotations[:, 2] - w[:, 2] * rotations[:, 1]
    out[:, 1] += w[:, 2] * rotations[:, 0] - w[:, 0] * rotations[:, 2]
    out[:, 2] += w[:, 0] * rotations[:, 1] - w[:, 1] * rotations[:, 0]
    return out


def _perturbed(nominal: pin.SE3, e: np.ndarray) -> pin.SE3:
    """``SE3(Rpy(e[6:9]) R0 Rpy(e[3:6]), t0 + e[:3])``: see :class:`CalibrationParameter`."""
    return _perturbed_arrays(nominal.rotation, nominal.translation, e)


def _perturbed_arrays(rotation0: np.ndarray, translation0: np.ndarray, e: np.ndarray) -> pin.SE3:
    """:func:`_perturbed` of a nominal placement given as its rotation and translation."""
    return pin.SE3(*_perturbed_parts(rotation0, translation0, e))


def _rpy_matrices(angles: np.ndarray) -> np.ndarray:
    """``Rz(y) Ry(p) Rx(r)`` of stacked ``(roll, pitch, yaw)`` angles (T, 3): (T, 3, 3), in closed
    form (Pinocchio's ``rpyToMatrix`` to rounding; exactly the identity for zero angles)."""
    sines, cosines = np.sin(angles), np.cos(angles)
    sr, sp, sy = sines.T
    cr, cp, cy = cosines.T
    out = np.empty((len(angles), 3, 3))
    out[:, 0, 0] = cy * cp
    out[:, 0, 1] = cy * sp * sr - sy * cr
    out[:, 0, 2] = cy * sp * cr + sy * sr
    out[:, 1, 0] = sy * cp
    out[:, 1, 1] = sy * sp * sr + cy * cr
    out[:, 1, 2] = sy * sp * cr - cy * sr
    out[:, 2, 0] = -sp
    out[:, 2, 1] = cp * sr
    out[:, 2, 2] = cp * cr
    return out


def _perturbed_many(rotation0: np.ndarray, translation0: np.ndarray,
                    errors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_perturbed_parts` of stacked nominal placements (T, 3, 3), (T, 3) and errors (T, 9)."""
    turns = _rpy_matrices(errors[:, 3:9].reshape(-1, 3))  # each one's own, then its parent's, in one call
    rotation = turns[1::2] @ (rotation0 @ turns[0::2])
    return rotation, translation0 + errors[:, :3]


def _perturbed_parts(rotation0: np.ndarray, translation0: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation and translation of :func:`_perturbed_arrays`, as arrays."""
    if not e.any():  # the nominal placement, exactly what the products would give
        return np.array(rotation0, dtype=float), np.array(translation0, dtype=float)
    rotation, translation = _perturbed_many(rotation0[None], translation0[None], e[None])
    return rotation[0], translation[0]


class ClosedChainKinematics:
    """Direct kinematics of a closed chain under calibration parameters.

    Args:
        robot: The robot, with its loops and actuated joints.
        parameters: The parameters that may be set (default: the base placement only).
        base_position: Nominal base origin in the world ``[X0, Y0, Z0]``, in [m].
        tolerance: Largest loop position error accepted at convergence, in [m].
        max_iterations: Newton iterations per start before giving up.
        angle_tolerance: Largest loop orientation error accepted at convergence, in [rad]
            (default: ``tolerance``'s value).
        home: Where the assembly starts: joint values by name (SI; others at neutral) or a
            full configuration; default the robot's own ``home``, else neutral. The loops are
            closed from there by damped least squares, then Newton; if they cannot close with
            the actuated joints held, the actuated joints move too and the home readings are
            those of the assembly found.

    Attributes:
        loop_system: The loop equations' structure at home (rank, redundant equations, free
            passive directions), a :class:`~delta_pin.loop_assembly.LoopSystem`.
    """

    def __init__(
        self,
        robot: RobotModel,
        parameters: ParameterSet | Sequence[CalibrationParameter] | None = None,
        *,
        base_position: Sequence[float] = (0.0, 0.0, 0.0),
        tolerance: float = 1e-12,
        max_iterations: int = 30,
        angle_tolerance: float | None = None,
        home: Mapping[str, float] | Sequence[float] | None = None,
    ) -> None:
        self.robot = robot
        if parameters is None:
            parameters = base_parameters() if robot.free_flyer else ()
        self.parameters = parameters if isinstance(parameters, ParameterSet) else ParameterSet(parameters)
        self.tolerance = tolerance
        self.angle_tolerance = tolerance if angle_tolerance is None else angle_tolerance
        self.max_iterations = max_iterations
        self.model = pin.Model(robot.model)
        self.data = self.model.createData()
        model = self.model
        for p in self.parameters:
            for kind, name in p.targets:
                if kind == "base" and not robot.free_flyer:
                    raise InvalidInputError(f"parameter {p.key!r} needs a free-flyer root")
                if kind == "joint":
                    robot.joint_id(name)
                elif kind == "frame":
                    robot.frame_id(name)
        self._nominal_joint = {j: pin.SE3(model.jointPlacements[j]) for j in range(model.njoints)}
        self._nominal_frame = {f: pin.SE3(model.frames[f].placement) for f in range(model.nframes)}
        # declared frames follow their parent frame: (frame, parent frame or None for the world,
        # nominal placement in the parent), each after its parent
        self._declared = tuple(
            (model.getFrameId(d.name), None if d.parent == "world" else model.getFrameId(d.parent), d.placement)
            for d in robot.declared_frames
        )
        self._declared_parent = {f: parent for f, parent, _ in self._declared}
        followers: dict[int, set[int]] = {}
        for f, parent, _ in reversed(self._declared):
            if parent is not None:
                followers.setdefault(parent, set()).update({f, *followers.get(f, ())})
        self._followers = {f: frozenset(v) for f, v in followers.items()}
        self._base_nominal = np.asarray(base_position, dtype=float).reshape(3).copy()
        self._values: dict[str, float] = {}
        self._errors: dict[tuple[str, str], np.ndarray] = {}
        # set_parameters' plans per key tuple, and the last errors it summed, stacked
        self._error_plans: dict[tuple[str, ...], tuple] = {}
        self._error_targets: tuple = ()
        self._summed_errors = np.zeros((0, 9))
        self._base_cache: tuple[np.ndarray, pin.SE3] | None = None
        # the last set_parameters' placements, stacked: each one's index, rotations, translations, errors
        self._placed: tuple[dict, np.ndarray, np.ndarray, np.ndarray] = ({}, np.zeros((0, 3, 3)), np.zeros((0, 3)),
                                                                          np.zeros((0, 9)))
        self._joint_ids: dict[str, int] = {}
        self._identity_axes: dict[int, tuple[np.ndarray, bool]] = {}
        self._base_q = pin.SE3ToXYZQUAT(self.base_placement())
        # whether Newton's buffers hold the loop Jacobian of the configuration in self.data
        self._fresh = False

        self.actuated_joint_ids = tuple(robot.joint_id(name) for name in robot.actuated_joints)
        for jid in self.actuated_joint_ids:
            if model.joints[jid].nq != 1 or model.joints[jid].nv != 1:
                raise InvalidInputError(
                    f"actuated joint {model.names[jid]!r} must have one degree of freedom"
                )
        self._act_q = np.array([model.joints[j].idx_q for j in self.actuated_joint_ids], dtype=int)
        self._act_v = np.array([model.joints[j].idx_v for j in self.actuated_joint_ids], dtype=int)
        held = set(self._act_v.tolist())
        if robot.free_flyer:
            held |= set(range(6))
        self._passive_v = np.array([k for k in range(model.nv) if k not in held], dtype=int)
        self._loop_frames = [
            (model.getFrameId(loop.frame1), model.getFrameId(loop.frame2), loop.size)
            for loop in robot.loops
        ]
        self._anchor_list = tuple(f for pair in self._loop_frames for f in pair[:2])
        self._anchor_frames = set(self._anchor_list)
        anchor_joints = {model.frames[f].parentJoint for f in self._anchor_list}
        self._act_in_loops = np.array(
            [bool(anchor_joints & set(model.subtrees[j])) for j in self.actuated_joint_ids], dtype=bool
        )
        self._loop_rows = sum(size for _, _, size in self._loop_frames)
        self._points_only = all(size == 3 for _, _, size in self._loop_frames)
        self._point_loops = tuple(
            (3 * k, f1, f2) for k, (f1, f2, _) in enumerate(self._loop_frames)
        )
        self._error_buffer = np.zeros(self._loop_rows)
        self._jacobian_buffer = np.zeros((self._loop_rows, model.nv))
        self._rhs_buffer = np.zeros((self._loop_rows, 1 + self._act_v.size))
        self._square = self._loop_rows == self._passive_v.size
        self._rotation_rows = np.zeros(self._loop_rows, dtype=bool)
        row = 0
        for _, _, size in self._loop_frames:
            self._rotation_rows[row + 3:row + size] = True
            row += size
        self._position_rows = ~self._rotation_rows
        self._rank = self._passive_v.size
        self._hold: np.ndarray | None = None
        one_dof = {
            model.joints[j].idx_v: model.joints[j].idx_q
            for j in range(1, model.njoints)
            if model.joints[j].nq == 1 and model.joints[j].nv == 1
        }
        self._passive_q = (
            np.array([one_dof[k] for k in self._passive_v], dtype=int)
            if all(k in one_dof for k in self._passive_v) else None
        )
        self._sensitivity: np.ndarray | None = None
        self._sensitivity_at: np.ndarray | None = None
        # what the derivatives keep between calls, per frame and keys (or rpy angles); the
        # constants depend on the parameter values and go when they change, the others do not
        self._checked_cache: dict[tuple, tuple[tuple[int, ...], tuple[str, ...]]] = {}
        self._affected_cache: dict[tuple, tuple] = {}
        self._target_constants_cache: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._pair_constants_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._screw_groups: dict[bytes, list[tuple[int, np.ndarray]]] = {}
        self._loop_plan_cache: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._tree_plans: dict[tuple, TreeFrameDerivatives] = {}  # a tree's frames, per frame and keys
        # a fit's trial points (set by its caller): the batch may take Newton's last step without
        # the pass that confirms it (ChainBatch._newton), and then says so here
        self.allow_unconfirmed_step = False
        self.took_unconfirmed_step = False
        # the passive joints' sensitivity to the keys of the last derivatives' solve, handed to
        # the batch as its predictor (ChainBatch.keep_predictor)
        self._predictor_source: tuple[np.ndarray] | None = None
        # many rows solved together: the tree evaluator and the latest batches' solutions
        self._batch = ChainBatch(model, self._passive_q is not None)
        self._build_constraints()  # sets _cmodels, _cdatas
        # sets loop_system, _rank and, when the loops leave passive directions free, _hold
        self._home = self._assemble_home(home if home is not None else dict(robot.home))
        self._last = self._home.copy()

    # ----------------------------------------------------------------- parameters
    @property
    def actuated_joints(self) -> tuple[str, ...]:
        """Names of the actuated joints, in the order readings are given."""
        return self.robot.actuated_joints

    @property
    def base_position(self) -> np.ndarray:
        """Nominal base origin in the world, in [m] (a copy)."""
        return self._base_nominal.copy()

    @property
    def values(self) -> dict[str, float]:
        """Current parameter values, SI (a copy; missing keys are 0)."""
        return dict(self._values)

    def set_parameters(self, values: Mapping[str, float]) -> None:
        """Apply parameter values (SI: m, rad) to the model; keys not given are 0.

        Raises:
            UnknownNameError: A key the parameter set lacks (lists the valid ones).
            InvalidInputError: A value that is not finite.
        """
        checked = self.parameters.check(values)
        if checked == self._values:
            return
        targets, key_of_effect, coefficients, starts, rotation0, translation0, index = self._error_plan(tuple(checked))
        values_si = np.fromiter(checked.values(), dtype=float, count=len(checked))
        # each placement's error: its effects' value x coefficients summed in the keys' order
        summed = np.add.reduceat(values_si[key_of_effect][:, None] * coefficients, starts, axis=0) if starts.size \
            else np.zeros((0, 9))
        errors = dict(zip(targets, summed))
        # every moved placement at once, Rpy(e[6:9]) R0 Rpy(e[3:6]) and t0 + e[:3] (_perturbed)
        rotations, translations = _perturbed_many(rotation0, translation0, summed)
        model = self.model
        zero = _ZERO9
        # only the placements whose error changed are rebuilt (and read again by the batch evaluator)
        previous = self._errors
        if self._error_targets == targets:
            moved = np.flatnonzero(np.any(summed != self._summed_errors, axis=1))
            changed = [targets[i] for i in moved]
        else:
            changed = [t for t in set(previous) | set(errors)
                       if not np.array_equal(errors.get(t, zero), previous.get(t, zero))]
        self._error_targets, self._summed_errors = targets, summed
        anchors_moved = False
        joints, frames = [], []
        given = {}
        for kind, name in changed:
            at = index.get((kind, name))
            if kind == "joint":
                jid = self._joint_ids.get(name)
                if jid is None:
                    jid = self._joint_ids[name] = model.getJointId(name)
                if at is not None:
                    rotation, translation = rotations[at], translations[at]
                else:  # no longer moved: back to nominal
                    rotation, translation = self._nominal_of(kind, name)
                placement = model.jointPlacements[jid] = pin.SE3(rotation, translation)
                given[jid] = (placement, rotation, translation)
                joints.append(jid)
            elif kind == "frame":
                fid = model.getFrameId(name)
                if fid not in self._declared_parent:
                    model.frames[fid].placement = (pin.SE3(rotations[at], translations[at]) if at is not None
                                                   else pin.SE3(self._nominal_frame[fid]))
                    anchors_moved |= fid in self._anchor_frames
                    frames.append(fid)
            elif at is not None:
                self._base_cache = (summed[at].copy(), pin.SE3(rotations[at], translations[at]))
        for fid, parent, nominal in self._declared:
            at = index.get(("frame", model.frames[fid].name))
            above = pin.SE3.Identity() if parent is None else model.frames[parent].placement
            own = pin.SE3(nominal) if at is None else pin.SE3(rotations[at], translations[at])
            model.frames[fid].placement = above * own
            frames.append(fid)
        self._values = checked
        self._errors = errors
        self._placed = (index, rotations, translations, summed)
        self._fresh = False
        self._target_constants_cache = {}
        self._pair_constants_cache = {}
        self._batch.refresh(joints, frames, given)
        if ("base", "") in changed and self.robot.free_flyer:
            # the free-flyer root's held configuration (a fixed base reads the placement itself)
            self._base_q = pin.SE3ToXYZQUAT(self._base_placement())
        if anchors_moved:
            self._build_constraints()

    def _nominal_of(self, kind: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        """A placement's nominal rotation and translation (a declared frame's in its parent frame)."""
        if kind == "base":
            return np.eye(3), self._base_nominal
        if kind == "joint":
            nominal = self._nominal_joint[self.model.getJointId(name)]
        else:
            fid = self.model.getFrameId(name)
            declared = {f: placement for f, _, placement in self._declared}
            nominal = declared.get(fid, self._nominal_frame[fid])
        return np.array(nominal.rotation), np.array(nominal.translation)

    def _error_plan(self, keys: tuple[str, ...]) -> tuple:
        """How :meth:`set_parameters` sums the effects of ``keys`` (cached per key tuple).

        Returns:
            The placements moved, in order; per effect (sorted by placement, then key order) the
            index of its key in ``keys`` and its nine coefficients; where each placement's effects
            start; the placements' nominal rotations (T, 3, 3) and translations (T, 3) (a declared
            frame's in its parent frame); each placement's index.
        """
        plan = self._error_plans.get(keys)
        if plan is None:
            effects = [((kind, name), k, c) for k, key in enumerate(keys)
                       for kind, name, c in self.parameters[key].effects]
            targets = tuple(dict.fromkeys(target for target, _, _ in effects))
            index = {t: i for i, t in enumerate(targets)}
            effects.sort(key=lambda effect: index[effect[0]])  # stable: the keys' order within a placement
            order = [index[t] for t, _, _ in effects]
            starts = np.flatnonzero(np.diff([-1, *order]) != 0)
            nominal = [self._nominal_of(kind, name) for kind, name in targets]
            plan = (targets, np.array([k for _, k, _ in effects], dtype=int),
                    np.array([c for _, _, c in effects]).reshape(-1, 9), starts,
                    np.array([r for r, _ in nominal]).reshape(-1, 3, 3), np.array([t for _, t in nominal]).reshape(-1, 3),
                    index)
            if len(self._error_plans) > 16:
                self._error_plans.clear()
            self._error_plans[keys] = plan
        return plan

    def base_placement(self) -> pin.SE3:
        """World placement of the base under the current parameters (a copy)."""
        return pin.SE3(self._base_placement())

    def _base_placement(self) -> pin.SE3:
        """The base placement, computed once per value of the base's error (not to be changed)."""
        e = self._errors.get(("base", ""), _ZERO9)
        cached = self._base_cache
        if cached is None or not np.array_equal(cached[0], e):
            cached = self._base_cache = (e.copy(), _perturbed(pin.SE3(np.eye(3), self._base_nominal), e))
        return cached[1]

    def _build_constraints(self) -> None:
        models = [pin.ConstraintModel(loop.constraint_model(self.model)) for loop in self.robot.loops]
        self._cmodels = pin.StdVec_ConstraintModel(models)
        self._cdatas = pin.StdVec_ConstraintData([cm.createData() for cm in models])

    # ----------------------------------------------------------------- solving
    def _constraint_error(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio's constraint errors and Jacobian at ``q`` (joint Jacobians refreshed)."""
        self._fresh = False
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        if not self._loop_frames:
            return np.zeros(0), np.zeros((0, model.nv))
        for cm, cd in zip(self._cmodels, self._cdatas):
            cm.calc(model, data, cd)
        jacobian = pin.getConstraintsJacobian(model, data, self._cmodels, self._cdatas)
        error = np.concatenate([cd.extract().constraint_position_error for cd in self._cdatas])
        return error, jacobian

    def _loop_error(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Loop errors and their Jacobian at ``q``, for Newton (joint Jacobians refreshed).

        With point loops only, the world-frame ``p1 - p2`` and ``J1 - J2`` (LOCAL_WORLD_ALIGNED)
        straight from the frame Jacobians: the same zero set as Pinocchio's constraint errors,
        which differ by a rotation, at a fraction of the cost.
        """
        self._fresh = False
        if not self._points_only:
            pin.computeJointJacobians(self.model, self.data, q)
            loop_errors(self.model, self.data, self._loop_frames, self._error_buffer,
                        self._jacobian_buffer)
            return self._error_buffer, self._jacobian_buffer
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        error = self._error_buffer
        jacobian = self._jacobian_buffer
        update, get = pin.updateFramePlacement, pin.getFrameJacobian
        for row, f1, f2 in self._point_loops:
            p1 = update(model, data, f1).translation
            p2 = update(model, data, f2).translation
            error[row:row + 3] = p1 - p2
            jacobian[row:row + 3] = get(model, data, f1, _LWA)[:3] - get(model, data, f2, _LWA)[:3]
        return error, jacobian

    def _set_held(self, q: np.ndarray, actuated: np.ndarray) -> None:
        if self.robot.free_flyer:
            q[:7] = self._base_q
        q[self._act_q] = actuated

    def _step_passive(self, q: np.ndarray, step: np.ndarray) -> np.ndarray:
        if self._passive_q is not None:
            q = q.copy()
            q[self._passive_q] += step
            return q
        v = np.zeros(self.model.nv)
        v[self._passive_v] = step
        return pin.integrate(self.model, q, v)

    def _within(self, error: np.ndarray, tolerance: float | None = None) -> bool:
        """Whether loop errors pass: positions within ``tolerance`` [m], angles within
        ``angle_tolerance`` [rad]; a given ``tolerance`` applies to both."""
        if not error.size:
            return True
        if tolerance is not None or self._points_only:
            return float(np.max(np.abs(error))) <= (self.tolerance if tolerance is None else tolerance)
        return (
            float(np.max(np.abs(error[self._position_rows]))) <= self.tolerance
            and float(np.max(np.abs(error[self._rotation_rows]), initial=0.0)) <= self.angle_tolerance
        )

    def _newton(
        self, q: np.ndarray, damping: float = 0.0, tolerance: float | None = None
    ) -> tuple[np.ndarray, float, int, bool]:
        """Newton on the passive joints from ``q``; stops early when the error grows.

        A redundant or under-determined system takes the minimum-norm least-squares step
        (:func:`~delta_pin.loop_assembly.min_norm_solve`) on its loop equations plus, when
        the loops leave passive directions free, the equations ``N0^T (q_p - q_p,home) = 0``
        that hold those directions (``N0``: the passive Jacobian's null space at home), so a
        solution depends on the readings only, not on the path to them.

        Returns:
            The last iterate, its largest loop error (m or rad; inf on divergence), the
            iteration count and whether it converged (positions within ``tolerance``, angles
            within ``angle_tolerance``, or both within a given ``tolerance``).
        """
        passive, act = self._passive_v, self._act_v
        previous = math.inf
        for iteration in range(self.max_iterations + 1):
            error, jacobian = self._loop_error(q)
            norm = float(np.max(np.abs(error))) if error.size else 0.0
            if (norm <= (self.tolerance if tolerance is None else tolerance)
                    if self._points_only or tolerance is not None else self._within(error)):
                return q, norm, iteration, True
            if not math.isfinite(norm) or (norm > previous and norm > NEWTON_NOISE):
                return q, math.inf, iteration, False
            if iteration == self.max_iterations:
                break
            previous = norm
            jp = jacobian[:, passive]
            if damping > 0.0:
                step = -np.linalg.solve(jp.T @ jp + damping * np.eye(passive.size), jp.T @ error)
            else:
                rhs = self._rhs_buffer
                rhs[:, 0] = error
                rhs[:, 1:] = jacobian[:, act]
                try:
                    if self._square and self._rank == passive.size:
                        solution = np.linalg.solve(jp, rhs)
                    elif self._hold is not None:
                        held = np.zeros((self._hold.shape[0], rhs.shape[1]))
                        held[:, 0] = self._hold @ self._passive_offset(q)
                        solution = min_norm_solve(
                            np.vstack([jp, self._hold]), np.vstack([rhs, held]), passive.size
                        )[0]
                    else:
                        solution = min_norm_solve(jp, rhs, self._rank)[0]
                except np.linalg.LinAlgError:
                    return q, math.inf, iteration, False
                step = -solution[:, 0]
                self._sensitivity = -solution[:, 1:]
            q = self._step_passive(q, step)
        return q, norm, self.max_iterations, False

    def _start(self, home: Mapping[str, float] | Sequence[float]) -> np.ndarray:
        """The assembly's start: neutral with the named joint values, or a configuration."""
        q = pin.neutral(self.model)
        if isinstance(home, Mapping):
            for name, value in home.items():
                joint = self.model.joints[self.robot.joint_id(name)]
                if joint.nq != 1:
                    raise InvalidInputError(f"home value for {name!r}: a one-coordinate joint needed")
                q[joint.idx_q] = float(value)
        else:
            given = np.asarray(home, dtype=float).reshape(-1)
            if given.size != self.model.nq or not np.all(np.isfinite(given)):
                raise InvalidInputError(
                    f"home must be {self.model.nq} finite numbers (a configuration), got {given.size}"
                )
            q = given.copy()
        if not np.all(np.isfinite(q)):
            raise InvalidInputError("home values must be finite")
        return q

    def _assemble(self, q: np.ndarray, moving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Damped least squares on the ``moving`` velocity components from ``q``, on the
        chordal loop errors (:func:`~delta_pin.loop_assembly.chordal_loop_errors`)."""
        model = self.model

        def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            if self._points_only:
                error, jacobian = self._loop_error(x)
                return error.copy(), jacobian[:, moving].copy()
            pin.computeJointJacobians(model, self.data, x)
            error, jacobian = chordal_loop_errors(model, self.data, self._loop_frames)
            return error, jacobian[:, moving]

        def converged(error: np.ndarray) -> bool:
            # chordal errors: close enough for the Newton polish that follows
            return self._within(error) if self._points_only else float(np.max(np.abs(error))) <= 1e-10

        def step(x: np.ndarray, h: np.ndarray) -> np.ndarray:
            v = np.zeros(model.nv)
            v[moving] = h
            return pin.integrate(model, x, v)

        return damped_least_squares(residual, step, q, converged)

    def _assemble_home(self, home: Mapping[str, float] | Sequence[float]) -> np.ndarray:
        """Close the loops from the start: damped least squares, then Newton (see ``home``)."""
        start = self._start(home)
        self._set_held(start, start[self._act_q])
        passive = self._passive_v
        if not self._loop_frames:
            self.loop_system = LoopSystem(0, int(passive.size), 0, 0.0)
            return start
        norm = math.inf
        for moving in (passive, np.sort(np.concatenate([passive, self._act_v]))):
            q, error = self._assemble(start, moving)
            if float(np.max(np.abs(error))) > 1e-6:
                norm = min(norm, float(np.max(np.abs(error))))
                continue
            jp = self._loop_error(q)[1][:, passive]
            self._rank, singular = system_rank(jp)
            if self._rank < passive.size:
                self._hold = np.linalg.svd(jp)[2][self._rank:].copy()
                self._home = q.copy()
            saved = self.max_iterations
            self.max_iterations = 50
            try:
                q, norm, _, _ = self._newton(q)
            finally:
                self.max_iterations = saved
            if math.isfinite(norm) and self._within(self._loop_error(q)[0]):
                break
        else:
            where = "the neutral configuration" if not home else "the given home"
            raise ConvergenceError(
                f"{self.robot.source}: cannot assemble the loops from {where}: the least-squares "
                f"loop error stays at {norm:.3e} (m or rad); give a home closer to an assembly",
                norm,
            )
        self.loop_system = LoopSystem(
            equations=self._loop_rows,
            passive=int(passive.size),
            rank=self._rank,
            smallest_singular_value=float(singular[self._rank - 1]) if self._rank else 0.0,
        )
        self._sensitivity = None
        return q

    def _passive_offset(self, q: np.ndarray) -> np.ndarray:
        """Passive coordinates of ``q`` less the home's (velocity components)."""
        if self._passive_q is not None:
            return q[self._passive_q] - self._home[self._passive_q]
        return pin.difference(self.model, self._home, q)[self._passive_v]

    def _regular(self) -> bool:
        """Whether the last loop Jacobian evaluated keeps the system's generic rank."""
        jp = self._jacobian_buffer[:, self._passive_v]
        if self._square and self._rank == self._passive_v.size:
            lu, _, info = _getrf(jp)
            pivots = np.abs(np.diag(lu))
            return info == 0 and float(pivots.min()) > SINGULAR_TOLERANCE * float(pivots.max())
        if self._hold is not None:
            jp = np.vstack([jp, self._hold])
            return system_rank(jp, SINGULAR_TOLERANCE)[0] >= self._passive_v.size
        return system_rank(jp, SINGULAR_TOLERANCE)[0] >= self._rank

    @property
    def home(self) -> np.ndarray:
        """The assembled home configuration (a copy)."""
        return self._home.copy()

    @property
    def home_readings(self) -> np.ndarray:
        """The actuated readings at the assembled home, in [rad] or [m]."""
        return self._home[self._act_q].copy()

    def _continue(self, start: np.ndarray, readings: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Follow the assembly from ``start`` to ``readings`` by predictor-corrector steps.

        Newton alone, from a start far from the readings, may jump to another assembly mode
        (the effector above the base, a link folded) or diverge; moving the readings in steps
        of at most ``CONTINUATION_STEP``, each predicted to first order by the passive
        sensitivity ``dq_p/dq_a = -C_p^{-1} C_a`` and corrected by Newton, stays on the
        start's branch. A step whose Newton fails is halved.

        Returns:
            The configuration (None if the path cannot be followed) and the last error.
        """
        q = start.copy()
        self._set_held(q, q[self._act_q])
        origin = q[self._act_q].copy()
        delta = readings - origin
        # joints outside the loops (the Delta's fourth axis) move no loop: they set no step
        moving = delta[self._act_in_loops]
        span = float(np.max(np.abs(moving))) if moving.size else 0.0
        if not self._loop_frames:
            self._set_held(q, readings)
            return self._newton(q)[:2]
        sensitivity = self._sensitivity if self._sensitivity_at is start else None
        s, h = 0.0, min(1.0, CONTINUATION_STEP / span) if span > 0.0 else 1.0
        norm = math.inf
        while s < 1.0:
            h = min(h, 1.0 - s)
            target = 1.0 if s + h >= 1.0 - 1e-12 else s + h
            trial = q.copy()
            self._set_held(trial, origin + target * delta)
            if sensitivity is not None:
                trial = self._step_passive(trial, sensitivity @ ((target - s) * delta))
            final = target == 1.0
            trial, norm, _, converged = self._newton(
                trial, tolerance=None if final else PATH_TOLERANCE
            )
            if converged:
                q, s = trial, target
                sensitivity = self._sensitivity
                h *= 2.0
                continue
            h *= 0.5
            if h < _SMALLEST_STEP or span == 0.0:
                return None, norm
        return q, norm

    def forget_solutions(self) -> None:
        """Drop the warm starts (the last solution, each batch row's): the next solve starts
        from the assembled home, so its result does not depend on the calls before."""
        self._last = self._home
        self._sensitivity_at = None
        self._batch.forget()

    def warm_starts_from(self, other: ClosedChainKinematics) -> None:
        """Start the next batches from ``other``'s latest solutions (the same robot under other
        parameter sets, on the same readings: each row then takes a Newton step or two instead of
        following the assembly from home).

        Raises:
            InvalidInputError: ``other`` is not a kinematics of a robot of the same joints.
        """
        if other.model.nq != self.model.nq or other.model.names.tolist() != self.model.names.tolist():
            raise InvalidInputError(
                f"warm starts from {other.robot.name} cannot start {self.robot.name}: the joints differ"
            )
        self._batch.start_from(other._batch.solutions)

    def solve(self, actuated: Sequence[float], *, warm_start: bool = True) -> np.ndarray:
        """Solve the passive joints for actuated readings under the current parameters.

        The assembly is followed continuously from the previous solution when the readings
        are within ``CONTINUATION_STEP`` of it, else from the assembled home, so the chain
        stays in the home's assembly mode and far readings do not depend on the call before.

        Args:
            actuated: One reading per actuated joint (``actuated_joints`` order), in [rad]
                or [m].
            warm_start: Start from the previous solution (else from the assembled home).

        Returns:
            The full configuration ``q`` (a copy). ``self.data`` holds its kinematics and
            joint Jacobians.

        Raises:
            InvalidInputError: Wrong count or a non-finite reading.
            UnreachablePoseError: The loops cannot be closed at these readings, or close at a
                singular configuration (the passive loop Jacobian below its generic rank).
        """
        readings = np.asarray(actuated, dtype=float).reshape(-1)
        if readings.size != self._act_q.size:
            raise InvalidInputError(
                f"expected {self._act_q.size} readings for {', '.join(self.actuated_joints)}, "
                f"got {readings.size}"
            )
        if not np.all(np.isfinite(readings)):
            bad = [n for n, x in zip(self.actuated_joints, readings) if not math.isfinite(x)]
            raise InvalidInputError(f"joint reading is not finite for {', '.join(bad)}")
        # a far reading starts from home: the branch a long path reaches may depend on the
        # path (round a singular locus), so the answer would depend on the previous call;
        # joints outside the loops (a wrist, the Delta's fourth axis) do not count
        change = (readings - self._last[self._act_q])[self._act_in_loops]
        near = not change.size or max(float(change.max()), -float(change.min())) <= CONTINUATION_STEP
        starts = [self._last, self._home] if warm_start and near else [self._home]
        best = math.inf
        for start in starts:
            q, norm = self._continue(start, readings)
            if q is not None and self._loop_frames and not self._regular():
                shown = ", ".join(f"{n}={x:.6g}" for n, x in zip(self.actuated_joints, readings))
                raise UnreachablePoseError(
                    f"singular configuration of {self.robot.name} at {shown} (SI): the passive "
                    f"loop Jacobian loses rank (generic rank {self._rank})"
                )
            if q is not None:
                self._last = q
                self._sensitivity_at = q
                self._fresh = True  # Newton's buffers hold this solution's loop Jacobian
                return q.copy()
            best = min(best, norm)
        self._last = self._home
        self._sensitivity_at = None
        shown = ", ".join(f"{n}={x:.6g}" for n, x in zip(self.actuated_joints, readings))
        raise UnreachablePoseError(
            f"loops do not close at {shown} (SI): constraint error {best:.3e} m after "
            f"{self.max_iterations} Newton iterations"
        )

    def loop_residual(self, q: np.ndarray) -> np.ndarray:
        """Stacked constraint errors of the loops at ``q``, in [m] (a copy)."""
        return self._constraint_error(np.asarray(q, dtype=float))[0].copy()

    # ----------------------------------------------------------------- frames
    def frame_placement(self, frame: str, actuated: Sequence[float] | None = None) -> pin.SE3:
        """World placement of a frame, after solving at ``actuated`` if given."""
        fid = self.robot.frame_id(frame)
        if actuated is not None:
            self.solve(actuated)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, fid))

    def _affected(self, fids: tuple[int, ...], keys: tuple[str, ...]):
        """The effects of the keys on the frames ``fids``, as arrays (cached per frames and keys).

        Returns:
            ``(targets, target_of_effect (E,), coefficients (E, 9), pairs)`` with one effect per
            (key, placement) pair; ``pairs`` lists the (frame, effect) pairs in which the effect's
            placement carries the frame, and where each pair's motion goes: its column
            ``f * n + key`` when no two pairs share one, else a (pairs, F * n) matrix that adds
            the motions of a combined key's placements; then, when the pairs fill each of the
            ``n`` columns once (one frame), the pair of each column (else None).
        """
        cache = self._affected_cache
        entry = cache.get((fids, keys))
        if entry is None:
            model = self.model
            targets: list[tuple[str, str, int, int]] = []
            index: dict[tuple[str, str], int] = {}
            effect_target, effect_column, effect_coefficients = [], [], []
            for col, key in enumerate(keys):
                for kind, name, coefficients in self.parameters[key].effects:
                    if (kind, name) not in index:
                        if kind == "base":
                            ids = (1, 0)
                        elif kind == "joint":
                            jid = model.getJointId(name)
                            ids = (jid, model.parents[jid])
                        else:
                            fid = model.getFrameId(name)
                            ids = (fid, model.frames[fid].parentJoint)
                        index[(kind, name)] = len(targets)
                        targets.append((kind, name, *ids))
                    effect_target.append(index[(kind, name)])
                    effect_column.append(col)
                    effect_coefficients.append(coefficients)
            moved = np.zeros((len(fids), len(effect_target)))
            for e, t in enumerate(effect_target):
                kind, _, a, _ = targets[t]
                if kind == "base":
                    # the base moves both ends of every loop alike: r = p1 - p2 is unchanged;
                    # a frame fixed to the world it does not move
                    moved[0, e] = float(model.frames[fids[0]].parentJoint != 0)
                elif kind == "frame":
                    carried = self._followers.get(a, frozenset()) | {a}
                    moved[[k for k, f in enumerate(fids) if f in carried], e] = 1.0
                else:
                    subtree = set(model.subtrees[a])
                    moved[[k for k, f in enumerate(fids) if model.frames[f].parentJoint in subtree], e] = 1.0
            # the (frame, effect) pairs that move, and where each adds: column f * n + key
            pair_frame, pair_effect = np.nonzero(moved)
            columns = pair_frame * len(keys) + np.array(effect_column, dtype=int)[pair_effect]
            if np.unique(columns).size == columns.size:
                gather = columns  # one pair per column: the motions are written in place
            else:
                gather = np.zeros((pair_frame.size, len(fids) * len(keys)))
                gather[np.arange(pair_frame.size), columns] = 1.0
            entry = (
                tuple(targets), np.array(effect_target, dtype=int),
                np.array(effect_coefficients).reshape(-1, 9),
                (pair_frame, pair_effect, gather, self._columns_of_pairs(gather, len(keys))),
            )
            cache[(fids, keys)] = entry
        return entry

    def _target_constants(self, targets) -> tuple[np.ndarray, ...]:
        """Per placement: its rotation and translation in its parent, and its rpy Jacobians.

        They change only with the parameter values, so they are kept until the next
        :meth:`set_parameters` that changes a value.
        """
        cache = self._target_constants_cache
        entry = cache.get(targets)
        if entry is None and not self._declared_parent:
            # every placement among the last set_parameters' (the usual case): their stacked arrays
            index, rotations, translations, summed = self._placed
            rows = [index.get((kind, name)) for kind, name, _, _ in targets]
            if None not in rows:
                axes, _ = self._target_axes(targets)
                local, world = _rpy_jacobians(summed[rows, 3:])
                entry = cache[targets] = (rotations[rows], translations[rows], local, world, axes)
        if entry is None:
            model = self.model
            count = len(targets)
            rotation = np.empty((count, 3, 3))
            translation = np.empty((count, 3))
            axes, declared = self._target_axes(targets)
            tree = self._batch._tree  # its copies of the placements, read at every change (or None)
            angles = np.zeros((count, 6))
            moved = np.zeros(count, dtype=bool)
            errors = self._errors
            for t, (kind, name, a, _) in enumerate(targets):
                if kind == "base":
                    placement = self._base_placement()
                    rotation[t] = placement.rotation
                    translation[t] = placement.translation
                elif tree is not None:
                    rotation[t], translation[t] = tree.placement_arrays(kind, a)
                else:
                    placement = model.jointPlacements[a] if kind == "joint" else model.frames[a].placement
                    rotation[t] = placement.rotation
                    translation[t] = placement.translation
                e = errors.get((kind, name))
                if e is not None:
                    angles[t] = e[3:]
                    moved[t] = True
            local = np.empty((count, 3, 3))
            world = np.empty((count, 3, 3))
            local[:] = _EYE3
            world[:] = _EYE3
            if moved.all():
                local, world = _rpy_jacobians(angles)
            elif moved.any():
                local[moved], world[moved] = _rpy_jacobians(angles[moved])
            entry = cache[targets] = (rotation, translation, local, axes @ world if declared else world, axes)
        return entry

    def _target_axes(self, targets) -> tuple[np.ndarray, bool]:
        """Per placement, the axes its errors are in, in its parent joint's frame: the joint's own
        (the identity), or a declared frame's parent frame; and whether any is not the identity
        (read again at every change of the parameters: a declared frame's parent may move)."""
        if not self._declared_parent:
            entry = self._identity_axes.get(len(targets))
            if entry is None:
                axes = np.empty((len(targets), 3, 3))
                axes[:] = _EYE3
                axes.flags.writeable = False
                entry = self._identity_axes[len(targets)] = (axes, False)
            return entry
        axes = np.empty((len(targets), 3, 3))
        axes[:] = _EYE3
        declared = False
        for t, (kind, _, a, _) in enumerate(targets):
            parent = self._declared_parent.get(a) if kind == "frame" else None
            if parent is not None:
                axes[t] = self.model.frames[parent].placement.rotation
                declared = True
        return axes, declared

    def _pair_constants(self, fids, keys, affected) -> tuple[list[tuple[int, np.ndarray]], np.ndarray, np.ndarray]:
        """Per placement carrying moving (frame, effect) pairs, the (3, 2 x its pairs) block of the
        pairs' matrices ``[c_d - g x t_rel | g]`` with ``g = R_rel J_local c_own + J_world c_parent``,
        which the parent's world rotation ``R`` turns into each effect's motion about the parent's
        origin ``o``: a point ``p`` moves by ``R (c_d - g x t_rel) + (R g) x (p - o)``, the same as
        ``R c_d + (R g) x (p - c)`` about the placement's origin ``c = o + R t_rel``; the order
        that puts the products of the blocks, side by side, back in the pairs' order; and each
        pair's placement (kept until the parameters change)."""
        cache = self._pair_constants_cache
        entry = cache.get((fids, keys))
        if entry is None:
            _, target_of, _, (_, pair_effect, _, _) = affected
            per_effect = np.stack(self._effect_screws(affected), axis=2)
            groups, order, back = self._screw_plan(target_of[pair_effect])
            # (3, pairs, 2), the pairs of one placement side by side
            by_target = per_effect[pair_effect][order].transpose(1, 0, 2)
            blocks = [(target, by_target[:, first:last].reshape(3, 2 * (last - first)))
                      for target, first, last in groups]
            entry = cache[(fids, keys)] = (blocks, back, target_of[pair_effect])
        return entry

    def _effect_screws(self, affected) -> tuple[np.ndarray, np.ndarray]:
        """Per effect, the matrix ``[c_d - g x t_rel | g]`` of :meth:`_pair_constants`, as its two
        columns (E, 3) each: the effect's motion about its parent joint's origin, in that joint's frame."""
        targets, target_of, c, _ = affected
        relative_rotation, relative_translation, local_jacobian, world_jacobian, axes = self._target_constants(targets)
        turn = ((relative_rotation @ local_jacobian)[target_of] @ c[:, 3:6, None]
                + world_jacobian[target_of] @ c[:, 6:9, None])[..., 0]
        t = relative_translation[target_of]
        # g x t by rolled components, as np.cross computes them, without its overhead
        moved = c[:, :3] if not self._declared_parent else (axes[target_of] @ c[:, :3, None])[..., 0]
        shift = moved - (turn[:, _NEXT] * t[:, _AFTER] - turn[:, _AFTER] * t[:, _NEXT])
        return shift, turn

    def _screw_plan(self, pair_target: np.ndarray) -> tuple[list[tuple[int, int, int]], np.ndarray, np.ndarray]:
        """The pairs grouped by placement: ``(placement, first, last)`` in the order ``order`` (stable),
        and the order back."""
        plan = self._screw_groups.get(pair_target.tobytes())
        if plan is None:
            order = np.argsort(pair_target, kind="stable")
            ordered = pair_target[order]
            bounds = np.flatnonzero(np.diff(ordered)) + 1
            edges = [0, *bounds.tolist(), len(ordered)]
            groups = [(int(ordered[first]), first, last) for first, last in zip(edges[:-1], edges[1:]) if last > first]
            if len(self._screw_groups) > 64:
                self._screw_groups.clear()
            plan = self._screw_groups[pair_target.tobytes()] = (groups, order, np.argsort(order))
        return plan

    def _snapshot(self, fids: tuple[int, ...], targets, fresh: bool = False) -> tuple[np.ndarray, ...]:
        """What the derivatives need from the current solve, as arrays.

        ``fresh``: :meth:`solve` has just returned, so Newton's last loop Jacobian is the
        solution's.

        Returns:
            Frame points (F, 3), the measured frame's rotation (3, 3), each placement's parent
            rotation (T, 3, 3) and translation (T, 3), the measured frame's Jacobian (6, nv)
            and the loops' Jacobian (rows, nv), all in the world (LOCAL_WORLD_ALIGNED).
        """
        model, data = self.model, self.data
        update = pin.updateFramePlacement
        points = np.empty((len(fids), 3))
        measured = update(model, data, fids[0])
        rotation = np.array(measured.rotation)
        points[0] = measured.translation
        for k in range(1, len(fids)):
            points[k] = update(model, data, fids[k]).translation
        parent_rotation = np.empty((len(targets), 3, 3))
        parent_translation = np.empty((len(targets), 3))
        seen: dict[int, int] = {}
        for t, (kind, _, _, b) in enumerate(targets):
            if kind == "base":
                parent_rotation[t] = _EYE3
                parent_translation[t] = 0.0
            elif b in seen:  # placements under one joint: read its placement once
                parent_rotation[t] = parent_rotation[seen[b]]
                parent_translation[t] = parent_translation[seen[b]]
            else:
                above = data.oMi[b]
                parent_rotation[t] = above.rotation
                parent_translation[t] = above.translation
                seen[b] = t
        get = pin.getFrameJacobian
        jacobian = get(model, data, fids[0], _LWA)
        if fresh and self._points_only and self._loop_frames:
            # Newton's last iterate is the solution: its loop Jacobian (J1 - J2, world) is ours
            loops = self._jacobian_buffer.copy()
        else:
            loops = np.empty((self._loop_rows, model.nv))
            row = 0
            for f1, f2, size in self._loop_frames:
                loops[row:row + size] = (get(model, data, f1, _LWA) - get(model, data, f2, _LWA))[:size]
                row += size
        return points, rotation, parent_rotation, parent_translation, jacobian, loops

    def _derivatives(self, snapshots: list[tuple[np.ndarray, ...]], fids, keys, affected) -> FrameDerivativesBatch:
        """:meth:`_stacked_derivatives` of a list of :meth:`_snapshot` results."""
        return self._stacked_derivatives(
            tuple(np.array([s[k] for s in snapshots]) for k in range(6)), fids, keys, affected)

    @staticmethod
    def _screws(parent_rotation: np.ndarray, blocks: list[tuple[int, np.ndarray]], back: np.ndarray) -> np.ndarray:
        """``parent_rotation[:, pair's placement] @ pair's matrix`` with the pairs' axis after the rows,
        (P, 3, pairs, 2): one BLAS product per placement for the pairs it carries, not one per row
        and pair (:meth:`_pair_constants`'s blocks, ``back`` their pairs' order)."""
        size = parent_rotation.shape[0]
        if not blocks:  # no pair: nothing the keys move carries the frames
            return np.empty((size, 3, 0, 2))
        parts = [_dot(parent_rotation[:, target].reshape(-1, 3), block).reshape(size, 3, -1, 2)
                 for target, block in blocks]
        # np.take, not fancy indexing: numpy's indexing is several times slower off the last axis
        return np.take(np.concatenate(parts, axis=2) if len(parts) > 1 else parts[0], back, axis=2)

    @staticmethod
    def _columns_of_pairs(gather: np.ndarray, n: int) -> np.ndarray | None:
        """For pairs that fill every one of ``n`` columns once, the pair of each column (else None)."""
        if gather.ndim != 1 or gather.size != n:
            return None
        columns = np.argsort(gather)
        return columns if np.array_equal(gather[columns], np.arange(n)) else None

    def _loop_plan(self, fids, keys, affected) -> tuple[np.ndarray, ...] | None:
        """Where each moving (frame, effect) pair goes when the loops are point loops and no two
        pairs share a column (cached per frames and keys): the measured frame's pairs and their
        columns, then the pairs of each loop's first and of its second anchor with the loop rows
        (3, pairs) and the columns they move (None for a tree: nothing to plan)."""
        if not self._loop_frames:
            return None
        cache = self._loop_plan_cache
        plan = cache.get((fids, keys))
        if plan is None:
            _, _, _, (pair_frame, _, gather, _) = affected
            n = len(keys)
            column = gather - pair_frame * n
            loop, second = np.divmod(pair_frame - 1, 2)
            plan = [np.flatnonzero(pair_frame == 0)]
            plan.append(column[plan[0]])
            for end in (0, 1):
                pairs = np.flatnonzero((pair_frame > 0) & (second == end))
                plan += [pairs, 3 * loop[pairs][None, :] + np.arange(3)[:, None], column[pairs]]
            plan = cache[(fids, keys)] = tuple(plan)
        return plan

    def _point_loop_derivatives(self, stacked, keys, moves: np.ndarray, w: np.ndarray, plan,
                                batch: bool = False) -> FrameDerivativesBatch:
        """:meth:`_stacked_derivatives` through point loops from the pairs' motions (rows, 3, pairs)
        and turns, each written where it goes (:meth:`_loop_plan`): the loops' right-hand side
        ``dr/dpi = dp1/dpi - dp2/dpi`` without the anchors' full (rows, frames, 3, keys) arrays."""
        points, rotation, _, _, jacobian, loops = stacked[:6]
        inverse = stacked[6] if len(stacked) > 6 else None
        n, size = len(keys), len(points)
        measured, measured_columns, first, first_rows, first_columns, second, second_rows, second_columns = plan
        passive, act = self._passive_v, self._act_v
        by_parameters = np.zeros((size, 6, n))
        by_parameters[:, :3, measured_columns] = moves[:, :, measured]
        by_parameters[:, 3:, measured_columns] = w[:, :, measured]
        by_readings = jacobian[..., act]
        # the columns: the keys, the readings and, for a batch, the loops' leftover
        rhs = np.empty((size, self._loop_rows, n + act.size + batch))
        rhs[..., :n] = 0.0
        # p1 - p2: the first anchors' motions, less the second's (each (row, key) once per end)
        rhs[:, first_rows, first_columns] += moves[:, :, first]
        rhs[:, second_rows, second_columns] -= moves[:, :, second]
        cp = loops[..., passive]
        rhs[..., n:n + act.size] = loops[..., act]
        if batch:
            # a batch's rows closed within the tolerance, some without a Newton step (the
            # predictor put them there, or the step went unconfirmed): the frame goes where that
            # step puts it, J_p dq_p = -(J_p C_p^-1) r to first order (r below 1e-12 m: exact to
            # rounding; after an unconfirmed step, r is that step's), so the residuals carry no
            # leftover of the loops from one evaluation to the next (a fit on exact data would
            # read it as noise in its cost)
            rhs[..., -1] = (points[:, 1::2] - points[:, 2::2]).reshape(size, self._loop_rows)
        moved, solved = self._through_loops(cp, jacobian[..., passive], rhs, inverse)
        by_parameters += moved[..., :n]
        by_readings += moved[..., n:n + act.size]
        position = points[:, 0].copy()
        if batch:
            position += moved[:, :3, -1]
            rotation = _turned_by(rotation, moved[:, 3:, -1])
            if solved is not None:
                self._predictor_source = (solved[..., :n],)  # the next batch's predictor
        return FrameDerivativesBatch(
            position=position, rotation=rotation, d_position_d_parameters=by_parameters[:, :3],
            d_rotation_d_parameters=by_parameters[:, 3:], d_position_d_actuated=by_readings[:, :3],
            d_rotation_d_actuated=by_readings[:, 3:], keys=keys,
        )

    def _through_loops(self, cp: np.ndarray, jp: np.ndarray, rhs: np.ndarray,
                       inverse: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The measured frame's motion through the loops, ``J_p dq_p = -J_p C_p^-1 rhs``, for the
        loops' right-hand sides ``rhs`` (rows, loop rows, m).

        Args:
            cp: The loops' Jacobian by the passive joints, per row.
            jp: The measured frame's Jacobian by the passive joints, per row (6 rows).
            rhs: The right-hand sides.
            inverse: ``C_p^-1`` per row, when the batch has it already.

        Returns:
            ``-J_p C_p^-1 rhs`` (rows, 6, m) and, for square loop Jacobians of several rows,
            ``C_p^-1 rhs`` (one inversion per row; the next batch's predictor is a part of it),
            else None.

        Raises:
            ConvergenceError: The loop Jacobian is singular.
        """
        size = len(cp)
        if inverse is None and cp.shape[1] == cp.shape[2] and size > 1:
            try:
                inverse = np.linalg.inv(cp)
            except np.linalg.LinAlgError:
                inverse = None
        solved = None
        if inverse is not None:
            solved = inverse @ rhs
            moved = -(jp @ solved)
        else:
            through = None
            if cp.shape[1] == cp.shape[2] and size == 1:
                # one solve: LAPACK's gesv straight, without numpy's batch checks
                _, _, solution, info = _gesv(cp[0].T, jp[0].T)
                through = None if info != 0 else solution.T[None]
            if through is None:
                # redundant loops: the minimum-norm motion of the passive joints
                through = jp @ np.linalg.pinv(cp, rcond=1e-10)
            moved = -(through @ rhs)
        if not math.isfinite(float(moved.sum())):  # a NaN or an infinity anywhere
            raise ConvergenceError(f"loop Jacobian is singular at this configuration of {self.robot.name}", 0.0)
        return moved, solved

    def _stacked_derivatives(self, stacked: tuple[np.ndarray, ...], fids, keys, affected,
                             batch: bool = False) -> FrameDerivativesBatch:
        """Derivatives of the measured frame for stacked snapshots (one per solve), at once.

        Each placement error component moves everything its placement carries by a world screw
        about the placement's origin ``c``: a translation ``R_parent e_k`` for ``d``, a rotation
        ``w = R J_local`` for the own-frame angles and ``w = R_parent J_world`` for the
        parent-axis angles, so a carried point ``p`` moves by ``v + w x (p - c)`` (the rigid,
        loop-open derivative). The loops then add ``J_p dq_p/dpi`` with
        ``dq_p/dpi = -C_p^+ (dr/dpi)`` (implicit function theorem). ``batch``: the snapshots are a
        batch solve's (through point loops, each frame then goes where its loops close exactly and
        the batch keeps its predictor: :meth:`_point_loop_derivatives`).
        """
        targets, target_of, coefficients, (pair_frame, pair_effect, gather, columns) = affected
        points, rotation, parent_rotation, parent_translation, jacobian, loops = stacked[:6]
        n, size = len(keys), len(points)
        if targets:
            blocks, back, pair_target = self._pair_constants(fids, keys, affected)
            # per moving (frame, effect) pair, the motion about the parent joint's origin o:
            # v + w x (p - o), with [v | w] = R_parent [c_d - g x t_rel | g] (_pair_constants)
            # (rows, 3, pairs): the components before the pairs, as the columns they go to
            screws = self._screws(parent_rotation, blocks, back)
            w = screws[..., 1]
            d = (np.take(points, pair_frame, axis=1) - np.take(parent_translation, pair_target, axis=1)).transpose(0, 2, 1)
            # w x d by rolled components (one product each way; np.cross costs more)
            moves = screws[..., 0] + np.take(w, _NEXT, axis=1) * np.take(d, _AFTER, axis=1) \
                - np.take(w, _AFTER, axis=1) * np.take(d, _NEXT, axis=1)
            frames = len(fids)
            if frames == 1 and gather.ndim == 1 and not self._loop_frames:
                # a tree's measured frame: its six rows written straight where they go
                by_parameters = np.empty((size, 6, n))
                if columns is None:
                    by_parameters[:] = 0.0
                    by_parameters[:, :3, gather] = moves
                    by_parameters[:, 3:, gather] = w
                else:
                    by_parameters[:, :3] = np.take(moves, columns, axis=2)
                    by_parameters[:, 3:] = np.take(w, columns, axis=2)
                return FrameDerivativesBatch(
                    position=points[:, 0].copy(), rotation=rotation, d_position_d_parameters=by_parameters[:, :3],
                    d_rotation_d_parameters=by_parameters[:, 3:], d_position_d_actuated=jacobian[:, :3, self._act_v],
                    d_rotation_d_actuated=jacobian[:, 3:, self._act_v], keys=keys,
                )
            plan = self._loop_plan(fids, keys, affected) if self._points_only and gather.ndim == 1 else None
            if plan is not None:
                return self._point_loop_derivatives(stacked, keys, moves, w, plan, batch)
            if gather.ndim == 1:
                dps = np.zeros((size, 3, frames * n))
                dws = np.zeros((size, 3, frames * n))
                dps[..., gather] = moves
                dws[..., gather] = w
            else:
                # several placements carry one key (a combined key): their effects add
                dps = moves @ gather
                dws = w @ gather
            dps = dps.reshape(size, 3, frames, n).transpose(0, 2, 1, 3)
            dws = dws.reshape(size, 3, frames, n).transpose(0, 2, 1, 3)
        else:
            dps = np.zeros((size, len(fids), 3, n))
            dws = np.zeros((size, len(fids), 3, n))
        passive, act = self._passive_v, self._act_v
        # the measured frame's six rows: by the parameters, then by the readings
        by_parameters = np.concatenate([dps[:, 0], dws[:, 0]], axis=1)
        by_readings = jacobian[..., act]
        if self._loop_frames:
            rhs = np.empty((size, self._loop_rows, n + act.size))
            if self._points_only:
                rhs[..., :n] = (dps[:, 1::2] - dps[:, 2::2]).reshape(size, self._loop_rows, n)
            else:
                row = 0
                for k, (_, _, rows) in enumerate(self._loop_frames):
                    rhs[:, row:row + 3, :n] = dps[:, 1 + 2 * k] - dps[:, 2 + 2 * k]
                    if rows == 6:
                        rhs[:, row + 3:row + 6, :n] = dws[:, 1 + 2 * k] - dws[:, 2 + 2 * k]
                    row += rows
            cp = loops[..., passive]
            rhs[..., n:] = loops[..., act]
            jp = jacobian[..., passive]
            moved, _ = self._through_loops(cp, jp, rhs, stacked[6] if len(stacked) > 6 else None)
            by_parameters += moved[..., :n]
            by_readings += moved[..., n:]
        return FrameDerivativesBatch(
            position=points[:, 0].copy(), rotation=rotation, d_position_d_parameters=by_parameters[:, :3],
            d_rotation_d_parameters=by_parameters[:, 3:], d_position_d_actuated=by_readings[:, :3],
            d_rotation_d_actuated=by_readings[:, 3:], keys=keys,
        )

    def _checked(self, frame: str, keys: Sequence[str] | None) -> tuple[tuple[int, ...], tuple[str, ...]]:
        keys = tuple(self.parameters.keys if keys is None else keys)
        cache = self._checked_cache
        entry = cache.get((frame, keys))
        if entry is None:
            for key in keys:
                self.parameters[key]
            if len(cache) > 64:
                cache.clear()
            entry = cache[(frame, keys)] = ((self.robot.frame_id(frame), *self._anchor_list), keys)
        return entry

    def frame_derivatives(
        self, frame: str, keys: Sequence[str] | None = None
    ) -> FrameDerivatives:
        """Pose of a frame and its derivatives through the closed loop, at the last solve.

        Call :meth:`solve` first. Derivatives by the parameters are per SI unit.

        Args:
            frame: Frame name.
            keys: Parameter keys of the columns (default: all).

        Raises:
            UnknownNameError: Unknown frame or parameter key.
            ConvergenceError: The loop Jacobian is singular (the chain is at a singularity).
        """
        fids, keys = self._checked(frame, keys)
        affected = self._affected(fids, keys)
        # right after solve(), Newton's last loop Jacobian is the solution's
        snapshot = self._snapshot(fids, affected[0], fresh=self._fresh)
        one = self._stacked_derivatives(tuple(x[None] for x in snapshot), fids, keys, affected)
        return FrameDerivatives(one.position[0], one.rotation[0], one.d_position_d_parameters[0],
                                one.d_rotation_d_parameters[0], one.d_position_d_actuated[0],
                                one.d_rotation_d_actuated[0], keys)

    def frame_placements_many(self, frame: str, readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Solve at each row of readings; the frame's world positions and rotations.

        The same as :meth:`solve` then :meth:`frame_placement` per row, with the rows solved
        together when the robot suits it (as :meth:`frame_derivatives_many`).

        Args:
            frame: Frame name.
            readings: (P, n_act) actuated readings, SI.

        Returns:
            Positions (P, 3) in [m] and rotations (P, 3, 3).

        Raises:
            RowError: A row whose loops cannot be closed (carries the row index and the cause).
        """
        fids = (self.robot.frame_id(frame), *self._anchor_list)
        readings = np.asarray(readings, dtype=float)
        on_tree = self._on_tree(fids, (), self._affected(fids, ()), readings, derivatives=False)
        if on_tree is not None:
            return on_tree[:2]
        blocks = self._batch.solve_together(self, fids, (), readings, derivatives=False)
        if blocks is not None:
            return (np.concatenate([b[0][:, 0] for b in blocks]),
                    np.concatenate([np.broadcast_to(b[1], (len(b[0]), 3, 3)) for b in blocks]))
        positions = np.empty((len(readings), 3))
        rotations = np.empty((len(readings), 3, 3))
        for row in self._batch.solve_one_by_one(self, readings):
            placement = pin.updateFramePlacement(self.model, self.data, fids[0])
            positions[row] = placement.translation
            rotations[row] = placement.rotation
        return positions, rotations

    def _on_tree(self, fids, keys, affected, readings: np.ndarray,
                 derivatives: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
        """The measured frame of a tree without loops at every row, in one walk down its chain
        (:class:`~delta_pin.tree_derivatives.TreeFrameDerivatives`): points, rotations and, with
        ``derivatives``, the (R, 6, keys + readings) derivatives; None where the general path must
        run: loops, a joint the batch evaluator cannot do, no rows, readings it must report."""
        if self._loop_frames or not len(readings) or readings.ndim != 2 or readings.shape[1] != self._act_q.size \
                or not np.isfinite(readings).all():
            return None
        tree = self._batch.tree()
        if tree is None:
            return None
        # kept with the pairs' constants: until the parameter values change
        cache = self._pair_constants_cache
        entry = cache.get(("tree", fids, keys))
        if entry is None:
            plan = self._tree_plans.get((fids, keys))
            targets, target_of, _, (_, pair_effect, gather, _) = affected
            if plan is None:
                if len(self._tree_plans) > 64:
                    self._tree_plans.clear()
                columns = gather if gather.ndim == 1 else np.argmax(gather, axis=1)
                parents = np.array([targets[t][3] for t in target_of[pair_effect]], dtype=int)
                plan = self._tree_plans[(fids, keys)] = TreeFrameDerivatives(
                    tree, fids[0], parents, columns, len(keys), self.actuated_joint_ids)
            shift, turn = self._effect_screws(affected)
            base = self._base_q if self.robot.free_flyer else None
            entry = cache[("tree", fids, keys)] = (plan, plan.constants(shift[pair_effect], turn[pair_effect], base))
        plan, constants = entry
        q = np.empty((len(readings), self.model.nq))
        q[:] = self._home
        if self.robot.free_flyer:
            q[:, :7] = self._base_q
        q[:, self._act_q] = readings
        out = plan.evaluate(q, constants, derivatives)
        # the kinematics is left at the last row, as after the general path
        self._last = q[-1].copy()
        self._sensitivity_at = None
        self._fresh = False
        pin.computeJointJacobians(self.model, self.data, self._last)
        return out

    def frame_derivatives_many(
        self, frame: str, readings: np.ndarray, keys: Sequence[str] | None = None
    ) -> FrameDerivativesBatch:
        """Solve at each row of readings and return the frame's derivatives for all rows at once.

        The same as :meth:`solve` then :meth:`frame_derivatives` per row, with the
        derivatives computed in one vectorised pass.

        Args:
            frame: Frame name.
            readings: (P, n_act) actuated readings, SI.
            keys: Parameter keys of the columns (default: all).

        Raises:
            RowError: A row whose loops cannot be closed (carries the row index and the cause).
        """
        fids, keys = self._checked(frame, keys)
        affected = self._affected(fids, keys)
        readings = np.asarray(readings, dtype=float)
        on_tree = self._on_tree(fids, keys, affected, readings)
        if on_tree is not None:
            point, rotation, derivatives = on_tree
            n = len(keys)
            return FrameDerivativesBatch(
                position=point, rotation=rotation, d_position_d_parameters=derivatives[:, :3, :n],
                d_rotation_d_parameters=derivatives[:, 3:, :n], d_position_d_actuated=derivatives[:, :3, n:],
                d_rotation_d_actuated=derivatives[:, 3:, n:], keys=keys,
            )
        # Newton's last step unconfirmed only where the derivatives take the loops' leftover as that
        # step (_point_loop_derivatives)
        unconfirmed = (self.allow_unconfirmed_step and self._points_only and self._square
                       and self._rank == self._passive_v.size and bool(affected[0]) and affected[3][2].ndim == 1)
        blocks = self._batch.solve_together(self, fids, affected[0], readings, derivatives=True,
                                            unconfirmed=unconfirmed)
        if blocks is not None:
            if len(blocks) == 1:
                self._predictor_source = None
                out = self._stacked_derivatives(blocks[0], fids, keys, affected, batch=True)
                if self._predictor_source is not None:
                    self._batch.keep_predictor(readings, self._values, keys, *self._predictor_source)
                    self._predictor_source = None
                return out
            # block by block into the stacked arrays: one block's derivatives alive besides them
            names = [f.name for f in dataclasses.fields(FrameDerivativesBatch) if f.name != "keys"]
            out: dict[str, np.ndarray] = {}
            at = 0
            for index in range(len(blocks)):
                part = self._stacked_derivatives(blocks[index], fids, keys, affected, batch=True)
                blocks[index] = None
                self._predictor_source = None  # a batch of several blocks keeps no predictor
                for name in names:
                    value = getattr(part, name)
                    if name not in out:
                        out[name] = np.empty((len(readings), *value.shape[1:]))
                    out[name][at:at + len(part)] = value
                at += len(part)
                del part
            return FrameDerivativesBatch(**out, keys=keys)
        snapshots = [self._snapshot(fids, affected[0], fresh=True)
                     for _ in self._batch.solve_one_by_one(self, readings)]
        if not snapshots:
            n = len(keys)
            empty = np.zeros((0, 3, n))
            act = np.zeros((0, 3, self._act_v.size))
            return FrameDerivativesBatch(np.zeros((0, 3)), np.zeros((0, 3, 3)), empty, empty, act, act, keys)
        return self._derivatives(snapshots, fids, keys, affected)
