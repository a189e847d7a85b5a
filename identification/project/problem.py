"""The problem a calibration project poses, and its solution.

Build, then solve: :class:`CalibrationProblem` holds the weighted residuals of every
measurement (and prior) and their exact Jacobian, and can be inspected (its residuals, Jacobian,
observability) before :meth:`CalibrationProblem.solve` returns a :class:`CalibrationSolution`
carrying what a report needs.

Every measurement of every file is one block of residuals divided by its standard deviation, the
noise *in use* of its entry and unit (:mod:`identification.project.noise`): the stated
``noise_mm`` / ``noise_deg`` when the residuals accept it, else the estimate, found by alternating
the weighted fit with the variance components ``sigma_k^2 = r_k^T r_k / (n_k - p_k)``
(:mod:`identification.fit.variance_components`) until every sigma moves less than
:data:`NOISE_TOLERANCE`. The covariance is then ``(J^T J)^-1`` of the Jacobian weighted by the
noise in use. A prior ``[value, std]`` is one more residual ``(x - value) / std``.

A joint compliance key ``<joint>_k_deg_per_Nm`` / ``<joint>_k_mm_per_N`` (:mod:`delta_pin.joint_compliance`)
is not a placement of the kinematics: the problem hands it the readings ``q_read - k g(q_read)``,
``g`` the generalized gravity under each file's payload, evaluated once per file at the recorded
readings with the nominal model (the sag is small, so its own change of ``g`` is second order),
and the Jacobian column of ``k_j`` is ``dr/dq_j (-g_j)``.

Which keys the data cannot separate is decided at the solution: the keys the start can separate
are fitted, the whole set is analysed again at their solution, and a key dropped at the start that
the solution separates is brought back and fitted (:meth:`CalibrationProblem.solve`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from scipy.special import chdtr, chdtrc, chdtri

from delta_pin import ClosedChainKinematics, unit_scale
from delta_pin.closed_chain import FrameDerivativesBatch, RowError
from delta_pin.joint_compliance import compliance_joint, generalized_gravity, is_compliance_key
from identification.errors import ModelDomainError, SolverError, UnobservableError
from identification.fit.large_jacobians import LARGE_JACOBIAN_BYTES, is_large, is_small
from identification.fit.least_squares import CRITERIA, FitResult, blas_threads, fit, robust_rows
from identification.fit.observability import Combination, ObservabilityReport, analyse_observability, separable_keys
from identification.fit.variance_components import block_variances
from identification.project.absorption import absorbed_setup_values
from identification.project.measurement_files import MeasurementData, joint_units
from identification.project.noise import NoiseEstimate, noise_components
from identification.project.poses import PoseIndex, pose_index

__all__ = [
    "NOISE_TOLERANCE",
    "OUTLIER_PROBABILITY",
    "CalibrationProblem",
    "CalibrationSolution",
    "EvaluationState",
    "Validation",
    "default_max_evaluations",
]

#: The variance components are refitted until every sigma moves less than this, relative.
NOISE_TOLERANCE = 0.01
#: Rows of a file evaluated together when its Jacobian is large (and the robot has no loops).
_PART_ROWS = 4096
#: Refits of the variance components at most (they settle in 2 to 5 on real data).
_NOISE_ITERATIONS = 30
#: Refits at most while bringing back keys the solution separates but the start did not.
_OBSERVABILITY_ROUNDS = 4
#: A round after the kept set moved first fits from the absorbed values on this many times the last
#: fit's evaluations, and at least this many (:meth:`CalibrationProblem._absorbed_round`).
_ABSORBED_BUDGET = 10
_ABSORBED_LEAST = 20
#: A restart's start is drawn with its spread times each of these in turn, until the model can be
#: evaluated there (:meth:`CalibrationProblem._restart`).
_RESTART_SHRINK = (1.0, 0.5, 0.25, 0.125, 0.0625)
#: A row is an outlier when its squared residual in noise units exceeds the chi-square quantile
#: ``1 - OUTLIER_PROBABILITY`` of its dimension (300 rows of pure noise: 0.03 false flags).
OUTLIER_PROBABILITY = 1e-4


def default_max_evaluations(n_keys: int) -> int:
    """The solver's default evaluation budget: 50 per identified key, at least 200."""
    return max(200, 50 * int(n_keys))


@dataclass(frozen=True)
class EvaluationState:
    """What a progress callback receives at every residual evaluation.

    Attributes:
        evaluation: Evaluation count, from 1.
        x: Current estimate, SI.
        cost: Sum of squared weighted residuals.
        keys: The keys of ``x``, in order (the keys fitted: those dropped as unobservable are
            held at 0).
    """

    evaluation: int
    x: np.ndarray
    cost: float
    keys: tuple[str, ...] = ()


class CalibrationProblem:
    """Weighted residuals of every measurement (and prior) and their exact Jacobian.

    Args:
        kinematics: The robot with every identified and known parameter.
        data: The measurement files.
        keys: The keys to identify.
        known: Values held (SI).
        prior: ``{key: (value, std)}`` pseudo-measurements (SI).
        bounds: ``{key: (low, high)}`` (SI).
        source: The project file, for messages.
        noise_scale: ``{(entry name, unit): factor}``: the noise in use over the stated one (or
            over 1 mm / 1 deg when none is stated); 1 for every noise not given.
        max_evaluations: The solver's budget (default :func:`default_max_evaluations`).
        threads: BLAS threads of the whole solve: the observability analyses, every fit and the
            variance components (default 1: the matrices are small, more threads only add overhead;
            None: as the caller set them; :func:`~identification.fit.least_squares.blas_threads`).
        base_sigma: Per file, the noise before its scale (:meth:`_sigmas`), when a problem on the
            same data, robot and held values already has it: not computed again (for edges it
            takes a solve at the nominal values).
    """

    def __init__(
        self,
        kinematics: ClosedChainKinematics,
        data: Sequence[MeasurementData],
        keys: Sequence[str],
        known: Mapping[str, float],
        prior: Mapping[str, tuple[float, float]],
        bounds: Mapping[str, tuple[float, float]],
        source: str = "calibration.toml",
        noise_scale: Mapping[tuple[str, str], float] | None = None,
        max_evaluations: int | None = None,
        threads: int | None = 1,
        base_sigma: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.kinematics = kinematics
        self.data = tuple(data)
        self.keys = tuple(keys)
        self.known = dict(known)
        self.prior = {k: v for k, v in prior.items() if k in self.keys}
        self.bounds = {k: v for k, v in bounds.items() if k in self.keys}
        self.source = source
        self.joint_units = joint_units(kinematics.robot)
        self.noise_known = all(d.measurement.noise_stated for d in self.data)
        #: the measurements' own keys (a probe's trigger height), not the robot's
        self.measurement_keys = {d.measurement.bias_key for d in self.data if d.measurement.bias_key}
        self.compliance_keys  # a compliance key the robot cannot take fails here
        self.max_evaluations = max_evaluations
        self.threads = threads
        #: every noise of every entry (:func:`~identification.project.noise.noise_components`)
        self.components = noise_components(self.data, self.joint_units)
        # the stated noise, or 1 mm / 1 deg, and for edges the joint noise carried through the
        # nominal sensitivity; the noise in use is this times its scale
        self._base_sigma = [self._sigmas(d) for d in self.data] if base_sigma is None else list(base_sigma)
        self.noise_scale: dict[tuple[str, str], float] = {c.key: 1.0 for c in self.components}
        self.set_noise_scale(noise_scale or {})
        # every solve starts from this noise, not from where the last one (another loss, say) left it
        self._given_noise_scale = dict(self.noise_scale)
        # the points of the current fit whose trial evaluation took a loop step unconfirmed
        self._unconfirmed: list[np.ndarray] = []

    @property
    def budget(self) -> int:
        """The solver's evaluation budget: ``max_evaluations``, else the default for the keys."""
        return self.max_evaluations or default_max_evaluations(len(self.keys))

    @property
    def compliance_keys(self) -> dict[str, int]:
        """The joints' compliance keys identified or held, by the index of their joint among the actuated ones."""
        # read at every evaluation: kept until the keys or the held keys change
        token = (self.keys, tuple(self.known))
        cached = self.__dict__.get("_compliance_cache")
        if cached is None or cached[0] != token:
            cached = self._compliance_cache = (token, {
                k: self.kinematics.actuated_joints.index(compliance_joint(self.kinematics.robot, k))
                for k in (*self.keys, *self.known) if is_compliance_key(k)
            })
        return dict(cached[1])

    def _gravity(self, index: int) -> np.ndarray:
        """The generalized gravity at file ``index``'s readings under its payload, (N, n_act) SI, computed once."""
        cache = self.__dict__.setdefault("_gravity_cache", {})
        if index not in cache:
            data = self.data[index]
            cache[index] = generalized_gravity(self.kinematics.robot, data.actuated, data.payload)
        return cache[index]

    @property
    def poses(self) -> PoseIndex:
        """The poses the rows were read at (:func:`~identification.project.poses.pose_index`)."""
        if "_poses" not in self.__dict__:
            self._poses = pose_index(self.data)
        return self._poses

    def set_noise_scale(self, scale: Mapping[tuple[str, str], float]) -> None:
        """Weigh by the noise in use ``base x scale`` (keys ``(entry name, unit)``; others kept)."""
        self.noise_scale.update({k: float(v) for k, v in scale.items() if k in self.noise_scale})
        sigma = [np.array(b, dtype=float) for b in self._base_sigma]
        for c in self.components:
            sigma[c.entry][:, list(c.columns)] *= self.noise_scale[c.key]
        previous = self.__dict__.get("_sigma")
        if previous is not None and all(np.array_equal(a, b) for a, b in zip(previous, sigma)):
            return  # the same weights: the evaluations kept still hold
        self._sigma = sigma
        self.__dict__.pop("_memo", None)
        self.__dict__.pop("_memo_before", None)

    @property
    def sigma(self) -> tuple[np.ndarray, ...]:
        """The noise in use of every residual component, SI: one (N, rows) array per file (copies)."""
        return tuple(np.array(s) for s in self._sigma)

    def used_noise(self, component) -> float:
        """The noise in use of a component, in its unit (mm or deg)."""
        return (1.0 if component.stated is None else component.stated) * self.noise_scale[component.key]

    def component_rows(self) -> list[np.ndarray]:
        """Each noise component's rows in the weighted residual vector of :meth:`evaluate`."""
        offsets = np.cumsum([0] + [len(d) * d.measurement.rows for d in self.data])
        out = []
        for c in self.components:
            width = self.data[c.entry].measurement.rows
            grid = np.arange(len(self.data[c.entry]))[:, None] * width + np.array(c.columns)[None, :]
            out.append(offsets[c.entry] + grid.reshape(-1))
        return out

    @property
    def n_measurements(self) -> int:
        """Number of measurement rows."""
        return sum(len(d) for d in self.data)

    def values(self, x: np.ndarray) -> dict[str, float]:
        """All parameter values (SI) for the identified values ``x`` (SI)."""
        values = dict(self.known)
        values.update(zip(self.keys, np.asarray(x, dtype=float).tolist()))
        return values

    def _frames(self, data: MeasurementData, keys: Sequence[str]):
        """The measuring frame solved at every row of a file, with its derivatives."""
        try:
            return data.measurement.frames_at(self.kinematics, data.actuated, keys)
        except RowError as err:
            raise ModelDomainError(f"{data.where(err.row)}: {err.cause}") from err

    def _placements(self, data: MeasurementData):
        """The measuring frame solved at every row of a file, without derivatives (for residual values)."""
        try:
            return data.measurement.placements_at(self.kinematics, data.actuated)
        except RowError as err:
            raise ModelDomainError(f"{data.where(err.row)}: {err.cause}") from err

    def _together(self, files: Sequence[MeasurementData], keys: Sequence[str] | None) -> dict[int, FrameDerivativesBatch]:
        """The measuring frames of the files that share one (the same frame seen by the same
        observer), solved in one batch per frame: ``{file index: its rows of the batch}``.

        A closed chain's batch costs a fixed part whatever its rows (the Newton passes, the
        regularity test, the derivatives through the loops): the Delta 4's 32 rim crossings no
        longer pay for one of their own beside its 600 plane distances. Robots without loops
        evaluate each file as before (a tree's batch has no fixed part worth sharing, and a large
        file goes in blocks of rows). ``keys`` None: the placements alone (``placements_at``).
        """
        if not self.kinematics.robot.loops:
            return {}
        groups: dict[tuple, list[int]] = {}
        for index, data in enumerate(files):
            m = data.measurement
            groups.setdefault((m.frame, m.observer, type(m).frames_at, type(m).placements_at), []).append(index)
        out: dict[int, FrameDerivativesBatch] = {}
        for indices in groups.values():
            if len(indices) < 2:
                continue
            readings = np.concatenate([files[i].actuated for i in indices])
            measurement = files[indices[0]].measurement
            try:
                if keys is None:
                    frames = measurement.placements_at(self.kinematics, readings)
                else:
                    frames = measurement.frames_at(self.kinematics, readings, keys)
            except RowError as err:
                row = err.row
                for i in indices:
                    if row < len(files[i]):
                        raise ModelDomainError(f"{files[i].where(row)}: {err.cause}") from err
                    row -= len(files[i])
                raise
            at = 0
            for i in indices:
                out[i] = _rows_of(frames, slice(at, at + len(files[i])))
                at += len(files[i])
        return out

    def _residual_parts(self, data: MeasurementData, keys: Sequence[str], columns: int,
                        frames: FrameDerivativesBatch | None = None):
        """``(rows, residual)`` of a file: the whole file at once (from ``frames`` when its frames were
        solved with another file's, :meth:`_together`), or, when its Jacobian would be large
        and the robot has no loops (nothing to warm-start row by row), blocks of rows, so that the
        frames' derivatives of one block only are alive beside the stacked Jacobian."""
        if frames is not None:
            yield slice(0, len(data)), data.measurement.residuals(frames, data.observed)
            return
        step = _PART_ROWS
        if self.kinematics.robot.loops or len(data) * data.measurement.rows * columns * 8 <= LARGE_JACOBIAN_BYTES:
            step = max(len(data), 1)
        for first in range(0, len(data), step):
            part = slice(first, first + step)
            readings = data.actuated[part]
            try:
                frames = data.measurement.frames_at(self.kinematics, readings, keys)
            except RowError as err:
                raise ModelDomainError(f"{data.where(first + err.row)}: {err.cause}") from err
            residual = data.measurement.residuals(frames, data.observed[part])
            del frames
            yield part, residual

    def _sigmas(self, data: MeasurementData) -> np.ndarray:
        if not data.measurement.noise_on_joints:
            constant = data.measurement.sigma(None, self.joint_units)
            return np.broadcast_to(constant, (len(data), data.measurement.rows))
        self.kinematics.set_parameters(self._robot_values(np.zeros(len(self.keys))))
        residuals = data.measurement.residuals(self._frames(data, ()), data.observed)
        return np.array([data.measurement.sigma(residuals[row], self.joint_units) for row in range(len(data))])

    def raw_residuals(self, x: np.ndarray) -> list[np.ndarray]:
        """Unweighted residuals per measurement file, (N, rows) each, SI."""
        memo = self._remembered(x)
        if memo is not None:
            return [block.copy() for block in memo[3]]
        self.kinematics.set_parameters(self._robot_values(x))
        values = self.values(x)
        sagged = [self._sagged(i, values) for i in range(len(self.data))]
        together = self._together(sagged, None)
        return [
            d.measurement.residuals(together[i] if i in together else self._placements(sagged[i]), d.observed).value
            + self._bias(d, values)
            for i, d in enumerate(self.data)
        ]

    def _robot_values(self, x: np.ndarray) -> dict[str, float]:
        """The values of the robot's parameters (the measurements' own keys and the compliances left out)."""
        compliance = self.compliance_keys
        values = self.values(x)
        if not self.measurement_keys and not compliance:
            return values
        return {k: v for k, v in values.items() if k not in self.measurement_keys and k not in compliance}

    def _sagged(self, index: int, values: Mapping[str, float]) -> MeasurementData:
        """File ``index`` with the readings the kinematics takes: ``q_read - k g(q_read)``."""
        data = self.data[index]
        compliance = self.compliance_keys
        if not compliance:
            return data
        k = np.zeros(data.actuated.shape[1])
        for key, joint in compliance.items():
            k[joint] = values.get(key, 0.0)
        return replace(data, actuated=data.actuated - k * self._gravity(index))

    def _bias(self, data: MeasurementData, values: Mapping[str, float]) -> float:
        key = data.measurement.bias_key
        return data.measurement.bias_sign * values.get(key, 0.0) if key else 0.0

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None,
                 trial: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Weighted residuals and their Jacobian by ``keys`` (default: the identified ones).

        ``trial``: a fit's trial point, where a closed chain's loops may take Newton's last step
        unconfirmed (the kinematics' ``allow_unconfirmed_step``): the residuals are then those
        of the closed loops to second order in that step (about 1e-13 m), the Jacobian that of
        the configuration before it (about 1e-6 relative), and the evaluation is not kept for
        the next call (:meth:`evaluate` at the solution computes it again, closed).
        """
        memo = self._remembered(x) if keys is None else None
        if memo is not None and memo[2] is not None:
            return memo[1].copy(), memo[2].copy()
        kinematics = self.kinematics
        kinematics.took_unconfirmed_step = False
        kinematics.allow_unconfirmed_step = trial
        try:
            r, j, raw = self._evaluated(x, keys)
        finally:
            kinematics.allow_unconfirmed_step = False
        if keys is not None:
            return r, j
        if kinematics.took_unconfirmed_step:
            self._unconfirmed.append(np.array(x, dtype=float))
            return r, j
        # the evaluation before is kept too when its Jacobian is small (the solver comes back
        # to its best point after a trial step it rejects)
        before = self.__dict__.get("_memo")
        self._memo_before = before if before is not None and before[2] is not None and is_small(before[2]) \
            else None
        if is_large(j):
            # not kept: a second copy of a large Jacobian costs more memory than its evaluation
            self._memo = (np.array(x, dtype=float), r.copy(), None, raw)
            return r, j
        self._memo = (np.array(x, dtype=float), r, j, raw)
        return r.copy(), j.copy()

    def _evaluated(self, x: np.ndarray, keys: Sequence[str] | None) -> tuple[np.ndarray, np.ndarray, list]:
        """:meth:`evaluate`'s residuals, Jacobian and raw residuals per file, computed."""
        keys = self.keys if keys is None else tuple(keys)
        compliance = self.compliance_keys
        robot_keys, columns, every_column = self._robot_columns(keys, compliance)
        self.kinematics.set_parameters(self._robot_values(x))
        all_values = self.values(x)
        # every block written straight into the stacked residuals and Jacobian: no copies of the
        # Jacobian beyond the one kept (the memo) and the one returned
        sizes = [len(d) * d.measurement.rows for d in self.data]
        r = np.empty(sum(sizes) + len(self.prior))
        j = np.empty((r.size, len(keys)))
        raw, at = [], 0
        sagged_files = [self._sagged(index, all_values) for index in range(len(self.data))]
        together = self._together(sagged_files, robot_keys)
        for index, (data, sigma) in enumerate(zip(self.data, self._sigma)):
            shape = (len(data), data.measurement.rows)
            rows = slice(at, at + sizes[index])
            at += sizes[index]
            weighted, target = r[rows].reshape(shape), j[rows].reshape(*shape, len(keys))
            value = np.empty(shape)
            sagged = sagged_files[index]
            for part, residual in self._residual_parts(sagged, robot_keys, len(keys), together.pop(index, None)):
                value[part] = residual.value + self._bias(data, all_values)
                np.divide(value[part], sigma[part], out=weighted[part])
                if every_column:
                    np.divide(residual.d_parameters, sigma[part, :, None], out=target[part])
                    continue
                jacobian = np.zeros((*residual.value.shape, len(keys)))
                jacobian[..., columns] = residual.d_parameters
                bias = data.measurement.bias_key
                if bias in keys:
                    jacobian[..., keys.index(bias)] = data.measurement.bias_sign
                for key, joint in compliance.items():
                    if key in keys:
                        jacobian[..., keys.index(key)] = (residual.d_actuated[..., joint]
                                                          * -self._gravity(index)[part, None, joint])
                np.divide(jacobian, sigma[part, :, None], out=target[part])
                del jacobian
            raw.append(value)
        values = dict(zip(self.keys, x))
        for row, (key, (value, std)) in enumerate(self.prior.items(), start=at):
            r[row] = (values[key] - value) / std
            j[row] = 0.0
            if key in keys:
                j[row, keys.index(key)] = 1.0 / std
        return r, j, raw

    def _remembered(self, x: np.ndarray) -> tuple | None:
        """The last or the one-before-last evaluation of :meth:`evaluate` when it was at ``x``
        (``(x, weighted residuals, Jacobian or None, raw residuals)``), else None."""
        for name in ("_memo", "_memo_before"):
            memo = self.__dict__.get(name)
            if memo is not None and np.array_equal(memo[0], x):
                return memo
        return None

    def _robot_columns(self, keys: tuple[str, ...], compliance: dict[str, int]) -> tuple[tuple[str, ...], list[int], bool]:
        """The robot's keys among ``keys`` (the measurements' own and the compliances left out),
        their columns, and whether they are every column (kept per keys: read at every evaluation)."""
        token = (keys, tuple(self.measurement_keys), tuple(compliance))
        cached = self.__dict__.get("_robot_columns_cache")
        if cached is None or cached[0] != token:
            robot_keys = tuple(k for k in keys if k not in self.measurement_keys and k not in compliance)
            columns = [keys.index(k) for k in robot_keys]
            cached = self._robot_columns_cache = (token, robot_keys, columns, columns == list(range(len(keys))))
        return cached[1], list(cached[2]), cached[3]

    def observability(self, x: np.ndarray | None = None) -> ObservabilityReport:
        """What the data can separate at ``x`` (default: the nominal start)."""
        x = np.zeros(len(self.keys)) if x is None else np.asarray(x, dtype=float)
        _, jacobian = self.evaluate(x)
        return analyse_observability(jacobian, self.keys)

    def solve(
        self,
        *,
        drop_unobservable: bool = False,
        loss: str = "linear",
        callback: Callable[[EvaluationState], None] | None = None,
        restarts: int = 0,
        seed: int = 0,
        start: Mapping[str, float] | None = None,
        strict_noise: bool = False,
    ) -> CalibrationSolution:
        """Identify the keys, with the noise of every entry tested or estimated.

        Args:
            drop_unobservable: Identify the largest separable set instead of refusing.
            loss: "linear", "soft_l1" or "huber" (robust, on residuals in noise units).
            callback: Called at every residual evaluation.
            restarts: Further fits from perturbed starts (a local-minimum check): a key with a
                prior starts from a draw of the prior, one with bounds from a uniform draw
                inside them, any other from the estimate plus a normal draw of 30 std or three
                times the estimate, whichever is larger. Distinct minima are reported, and the
                lowest is the solution.
            seed: Seed of the restarts' draws.
            start: Start values ``{key: value}`` in the keys' units (mm, deg); others start at
                their nominal 0.
            strict_noise: A stated noise the residuals reject raises instead of being replaced.

        Raises:
            UnobservableError: The data cannot separate some keys at the solution (without
                ``drop_unobservable``); the message names every combination.
            SolverError: No convergence within the budget (names ``[fit] max_evaluations``), a
                pose the loops cannot close (names file and row), or with ``strict_noise`` a
                stated noise the residuals reject.
        """
        with blas_threads(self.threads):
            return self._solve(drop_unobservable, loss, callback, restarts, seed, start, strict_noise)

    def _solve(self, drop_unobservable, loss, callback, restarts, seed, start, strict_noise) -> CalibrationSolution:
        began = time.perf_counter()
        self.set_noise_scale(self._given_noise_scale)
        x_start = np.array([(start or {}).get(k, 0.0) * unit_scale(k) for k in self.keys])
        report = self.observability(x_start)
        # from the nominal start that evaluation is the nominal model's: the residuals "before" (a
        # closed chain's loops closed there from home, within the same tolerance as from any other start)
        reuse = not np.any(x_start)
        nominal = [block.copy() for block in self._memo[3]] if reuse else None
        count = [0]
        problem, result, estimates, noise_notes = self, None, (), []
        absorbed = None
        for _ in range(_OBSERVABILITY_ROUNDS):
            fitted = None if absorbed is None else self._absorbed_round(report, absorbed, result, loss, callback, count)
            if fitted is None:
                problem = self._kept(report)
                x0 = np.array([x_start[self.keys.index(k)] for k in problem.keys])
                fitted = problem, problem._fit_noise(x0, loss, callback, count)
            problem, (result, estimates, noise_notes) = fitted
            x_start = self._full_x(problem, result)
            self.set_noise_scale(problem.noise_scale)
            # whether the kept set moved needs the walk alone; the combinations only when it did
            _, jacobian = self.evaluate(x_start)
            walked = separable_keys(jacobian, self.keys)
            moved = walked != report.kept
            if moved:
                report = analyse_observability(jacobian, self.keys, walked=walked)
                absorbed = self._absorbed_start(report, x_start)
                if np.array_equal(absorbed, x_start):
                    absorbed = None  # nothing the new set drops had moved: the plain start is the same
            del jacobian  # not held through the rest of the solve
            if not moved:
                break
        if not report.separable and not drop_unobservable:
            raise UnobservableError(f"{self.source}: {report.message()}", report)
        minima: list[dict] = []
        restarted = ""
        if restarts > 0:
            best, minima, restarted = problem._restart(result, restarts, seed, problem._bounds(), loss)
            if best is not result:
                # the noise in use was estimated at the first fit's minimum: again at the lowest
                problem.set_noise_scale(self._given_noise_scale)
                result, estimates, noise_notes = problem._fit_noise(best.x(), loss, callback, count)
                self.set_noise_scale(problem.noise_scale)
        rejected = [e for e in estimates if e.rejected]
        if rejected and strict_noise:
            raise SolverError(f"{self.source}: --strict: {rejected[0].message()}")
        warnings: list[str] = [*noise_notes]
        if restarted:
            warnings.append(restarted)
        before = nominal if nominal is not None else problem.raw_residuals(np.zeros(len(problem.keys)))
        x = result.x()
        after = problem.raw_residuals(x)
        problem.kinematics.set_parameters(problem._robot_values(x))
        warnings = list(result.warnings) + warnings
        tested = self.noise_known and not rejected
        result = replace(result, noise_known=tested)
        solution = CalibrationSolution(
            problem=problem, fit=result, dropped=report.dropped, before=tuple(before), after=tuple(after),
            warnings=tuple(warnings), time_s=time.perf_counter() - began, minima=tuple(minima),
            noise=tuple(estimates),
        )
        flagged = solution.outliers()
        if flagged:
            shown = ", ".join(f"{o['file']} line {o['line']}" for o in flagged[:5])
            more = f" and {len(flagged) - 5} more" if len(flagged) > 5 else ""
            solution = replace(solution, warnings=solution.warnings + (
                f"{len(flagged)} outlying measurement(s), beyond the chi-square quantile 1 - "
                f"{OUTLIER_PROBABILITY:g} of the noise in use: {shown}{more}; check them, or refit with --loss soft_l1",
            ))
        absorbed = absorbed_setup_values(solution)
        if absorbed:
            solution = replace(solution, absorbed=absorbed,
                               warnings=solution.warnings + tuple(a.message() for a in absorbed))
        return solution

    def _kept(self, report: ObservabilityReport) -> CalibrationProblem:
        """The problem on the keys a report keeps, the others held at their nominal 0 (a start
        value would make the answer depend on the start)."""
        if report.separable:
            return self
        held = {**self.known, **{c.key: 0.0 for c in report.dropped}}
        kept = CalibrationProblem(
            self.kinematics, self.data, report.kept, held, self.prior, self.bounds, self.source,
            noise_scale=self.noise_scale, max_evaluations=self.max_evaluations, threads=self.threads,
            base_sigma=self._base_sigma,
        )
        # this problem's last evaluation, where it holds the dropped keys at 0, is the kept
        # problem's at the same point, its columns those of the kept keys (the first fit's start
        # from the nominal values is the point the observability was analysed at)
        memo = self.__dict__.get("_memo")
        if memo is not None and memo[2] is not None \
                and all(memo[0][self.keys.index(c.key)] == 0.0 for c in report.dropped):
            columns = [self.keys.index(k) for k in kept.keys]
            kept._memo = (memo[0][columns], memo[1].copy(), memo[2][:, columns], [b.copy() for b in memo[3]])
        return kept

    def _absorbed_round(self, report: ObservabilityReport, x: np.ndarray, last: FitResult, loss: str, callback,
                        count: list[int]):
        """The next round's fit started from :meth:`_absorbed_start` ``x``, on a budget of
        :data:`_ABSORBED_BUDGET` times the last fit's evaluations (at least
        :data:`_ABSORBED_LEAST`): ``(problem, _fit_noise's result)``, or None when it does not
        converge within that (the round then starts from the keys' nominal values, as without it).

        On a UR10 whose kept set moved at the solution, the second fit reaches the same minimum in
        6 evaluations instead of 28; on a UR5's full model from 30 poses of 0.5 mm, in 5 to 11
        instead of 110 to 990 in 8 seeds of 10. Near-degenerate combinations have large
        coefficients, though, which can throw the start where the fit crawls: hence the budget.
        """
        trial = self._kept(report)
        trial.max_evaluations = min(trial.budget, max(_ABSORBED_LEAST, _ABSORBED_BUDGET * int(last.evaluations)))
        x0 = np.array([x[self.keys.index(k)] for k in trial.keys])
        try:
            fitted = trial._fit_noise(x0, loss, callback, count)
        except SolverError:
            return None
        trial.max_evaluations = self.max_evaluations
        return trial, fitted

    def _absorbed_start(self, report: ObservabilityReport, x: np.ndarray) -> np.ndarray:
        """``x`` (SI) with each dropped key's value moved onto the kept keys that absorb it: to first
        order the same model."""
        x = np.array(x, dtype=float)
        for combination in report.dropped:
            value = x[self.keys.index(combination.key)] / unit_scale(combination.key)
            for key, units in combination.absorbed_by.items():
                x[self.keys.index(key)] += units * value * unit_scale(key)
        return x

    def _full_x(self, problem: CalibrationProblem, result: FitResult) -> np.ndarray:
        """Every key's value (SI) from a fit of some of them, the rest as ``problem`` holds them."""
        values = {**problem.known, **dict(zip(problem.keys, result.x().tolist()))}
        return np.array([values[k] for k in self.keys])

    def _bounds(self):
        if not self.bounds:
            return None
        return (
            [self.bounds.get(k, (-np.inf, np.inf))[0] for k in self.keys],
            [self.bounds.get(k, (-np.inf, np.inf))[1] for k in self.keys],
        )

    def _fit(self, x0: np.ndarray, loss: str, evaluate=None) -> FitResult:
        """One weighted fit from ``x0`` (SI) with the noise in use; the budget named when it runs out."""
        try:
            self._unconfirmed = []
            return fit(
                evaluate or partial(self.evaluate, trial=True), self.keys, x0, noise_known=True,
                bounds=self._bounds(), loss=loss, max_evaluations=self.budget, threads=self.threads,
                final=self._closed,
            )
        except UnobservableError as err:
            raise UnobservableError(f"{self.source}: {err}", err.report) from err
        except SolverError as err:
            if "budget" in str(err):
                raise SolverError(
                    f"{self.source}: {err}; raise [fit] max_evaluations (now {self.budget}) in the project file"
                ) from err
            raise

    def _closed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The fit's solution evaluated again with every loop step confirmed, when its trial
        evaluation there took one unconfirmed (:meth:`evaluate`); else None: that one is exact."""
        if any(np.array_equal(x, point) for point in self._unconfirmed):
            return self.evaluate(x)
        return None

    def _fit_noise(self, x0: np.ndarray, loss: str, callback, count: list[int]):
        """Alternate the weighted fit and the variance components until every sigma settles.

        A stated noise the residuals reject (chi-square, 1 % on both tails) joins the estimated
        ones. Returns the last fit, one :class:`NoiseEstimate` per component and the warnings.
        """
        def evaluate(x, keys=None):
            r, j = self.evaluate(x, keys, trial=True)
            if keys is None and callback is not None:
                count[0] += 1
                callback(EvaluationState(count[0], np.array(x), float(r @ r), self.keys))
            return r, j

        blocks = self.component_rows()
        estimated = {i for i, c in enumerate(self.components) if c.stated is None}
        rejected: set[int] = set()
        x = np.asarray(x0, dtype=float)
        notes: list[str] = []
        settled = False
        for _ in range(_NOISE_ITERATIONS):
            result = self._fit(x, loss, evaluate)
            x = result.x()
            variances = block_variances(*robust_rows(result.residuals, result.jacobian, loss), blocks)
            for i, (c, v) in enumerate(zip(self.components, variances)):
                if c.stated is not None and i not in rejected and v.rejected:
                    rejected.add(i)
            active = estimated | rejected
            scale = {
                self.components[i].key: self.noise_scale[self.components[i].key] * variances[i].factor
                for i in active if math.isfinite(variances[i].factor) and variances[i].factor > 0.0
            }
            moved = [abs(v / self.noise_scale[k] - 1.0) for k, v in scale.items()]
            if not moved or max(moved) < NOISE_TOLERANCE:
                settled = True
                break
            self.set_noise_scale(scale)
        if not settled:
            notes.append(f"the noise estimates did not settle to {NOISE_TOLERANCE:.0%} in {_NOISE_ITERATIONS} refits")
        estimates = []
        for i, (c, v) in enumerate(zip(self.components, variances)):
            used = self.used_noise(c)
            p_above = p_below = math.nan
            if c.stated is not None and v.dof > 0.0:
                # the test of the stated noise itself, whatever the fit weighed by in the end
                statistic = v.statistic * (used / c.stated) ** 2
                p_above, p_below = float(chdtrc(v.dof, statistic)), float(chdtr(v.dof, statistic))
            estimates.append(NoiseEstimate(c, float(used * v.factor), used, v.dof, v.rows, i in rejected, p_above, p_below))
        for e in estimates:
            if e.rejected:
                side = ("larger" if e.estimated > e.component.stated else "smaller")
                notes.insert(0, (
                    ("misfit: " if side == "larger" else "") + f"{e.message()}: the residuals are {side} than "
                    "the stated noise (chi-square at 1 %), so every std, bound and outlier test uses the estimate"
                    + ("; likelier causes, in order: a model too poor for the data (see the held-out figures), a "
                       "wrong set-up value (frame, point, plane, target), data that do not belong together, a "
                       "local minimum (calibrate --restarts N fits from other starts)"
                       if side == "larger" else "; the readings may be averaged, or the noise overstated")
                ))
        return result, tuple(estimates), notes

    def _restart(self, first: FitResult, restarts: int, seed: int, bounds, loss: str):
        """Fits from perturbed starts; the distinct minima found, the lowest as the result.

        A start is drawn about the first fit's estimate (from the priors, in the bounds); where
        the model cannot be evaluated at it (a pose out of reach), it is drawn again nearer, the
        spread halved (:data:`_RESTART_SHRINK`). A restart that finds no minimum is said in the note.
        """
        rng = np.random.default_rng(seed)
        scales = np.array([unit_scale(k) for k in self.keys])
        best = first
        estimate = np.array([first.estimates[k] for k in self.keys])
        std = np.array([first.std[k] for k in self.keys])
        found = [(first, 1)]
        lost: list[str] = []
        for _ in range(restarts):
            for shrink in _RESTART_SHRINK:
                start = []
                for k, key in enumerate(self.keys):
                    if key in self.prior:
                        value, sigma = self.prior[key]
                        start.append(rng.normal(value, shrink * sigma))
                    elif key in self.bounds:
                        start.append(rng.uniform(*self.bounds[key]))
                    else:
                        spread = shrink * max(30.0 * std[k], 3.0 * abs(estimate[k]))
                        start.append((estimate[k] + rng.normal(0.0, spread)) * scales[k])
                try:
                    self.evaluate(np.array(start))
                except ModelDomainError as err:
                    reason = f"no start the model can be evaluated at in {len(_RESTART_SHRINK)} draws ({err})"
                    continue
                try:
                    result = self._fit(np.array(start), loss)
                except SolverError as err:
                    reason = str(err)
                    break
                reason = None
                break
            if reason is not None:
                lost.append(reason)
                continue
            values = np.array([result.estimates[k] for k in self.keys])
            for index, (other, count) in enumerate(found):
                known = np.array([other.estimates[k] for k in self.keys])
                if np.all(np.abs(values - known) <= 3.0 * np.maximum(std, 1e-12)):
                    found[index] = (other, count + 1)
                    break
            else:
                found.append((result, 1))
            if result.chi_square < best.chi_square * (1.0 - 1e-9):
                best = result
        minima = [
            {"parameters": dict(r.estimates), "cost": r.chi_square, "starts": n, "chosen": r is best}
            for r, n in found
        ]
        note = ""
        if len(found) > 1:
            note = (
                f"the {restarts} restarts found {len(found)} distinct minima (costs "
                + ", ".join(f"{m['cost']:.6g}" for m in minima)
                + "): the lowest is reported; see 'minima' in the result"
            )
            if best is not first:
                note += "; the first fit had stopped in a local minimum"
        if lost:
            note += ("; " if note else "") + (
                f"{len(lost)} of the {restarts} restarts found no minimum, so they tested nothing "
                f"(the first: {lost[0]})"
            )
        return best, minima, note



def _rows_of(frames: FrameDerivativesBatch, part: slice) -> FrameDerivativesBatch:
    """Some rows of a batch of frames (views of its arrays)."""
    return FrameDerivativesBatch(
        frames.position[part], frames.rotation[part], frames.d_position_d_parameters[part],
        frames.d_rotation_d_parameters[part], frames.d_position_d_actuated[part], frames.d_rotation_d_actuated[part],
        frames.keys,
    )


def unit_rms(data: MeasurementData, residuals: np.ndarray) -> dict[str, float]:
    """RMS of a file's residual components grouped by unit, in mm and deg."""
    out = {}
    units = np.array(data.measurement.units)
    for unit in ("mm", "deg"):
        columns = units == unit
        if columns.any():
            values = residuals[:, columns] / (1e-3 if unit == "mm" else math.pi / 180.0)
            out[f"rms_{unit}"] = float(np.sqrt(np.mean(values**2)))
            out[f"max_{unit}"] = float(np.max(np.abs(values)))
    return out


@dataclass(frozen=True)
class Validation:
    """Prediction of held-out measurements by the nominal and the calibrated model.

    Attributes:
        rows: ``{measurement name: number of held-out rows}``.
        nominal: ``{measurement name: {rms_mm/rms_deg...}}`` under the nominal model.
        calibrated: The same under the calibrated model.
        nominal_cost: Sum of squared weighted held-out residuals, nominal.
        calibrated_cost: The same, calibrated.
        poses: Number of held-out poses (each with its rows in every file).
        fitted_poses: Number of poses fitted.
    """

    rows: dict[str, int]
    nominal: dict[str, dict[str, float]]
    calibrated: dict[str, dict[str, float]]
    nominal_cost: float
    calibrated_cost: float
    poses: int = 0
    fitted_poses: int = 0

    @property
    def improved(self) -> bool:
        """Whether the calibrated model predicts the held-out data better than the nominal."""
        return self.calibrated_cost < self.nominal_cost

    def verdict(self) -> str:
        """One line: better or worse, and by how much."""
        ratio = math.sqrt(self.calibrated_cost / self.nominal_cost) if self.nominal_cost > 0 else math.nan
        word = "better" if self.improved else "WORSE"
        return (
            f"held-out check: the calibrated model predicts {sum(self.rows.values())} held-out "
            f"rows at {self.poses} held-out poses {word} than the nominal one (weighted rms ratio {ratio:.3g})"
        )

    def to_dict(self) -> dict:
        return {
            "rows": dict(self.rows), "poses": self.poses, "fitted_poses": self.fitted_poses,
            "nominal": self.nominal, "calibrated": self.calibrated,
            "nominal_cost": self.nominal_cost, "calibrated_cost": self.calibrated_cost,
            "improved": self.improved, "verdict": self.verdict(),
        }


@dataclass(frozen=True)
class CalibrationSolution:
    """The identified parameters and everything a report needs.

    Attributes:
        problem: The problem solved (after dropping what could not be separated).
        fit: The least-squares result.
        dropped: The keys left out and what absorbed each.
        before: Unweighted residuals per file at the start (nominal), SI.
        after: The same at the solution.
        warnings: What looks wrong or could not be separated, in words.
        time_s: Wall time, in [s].
        validation: The held-out check, when asked for.
        minima: The distinct minima the restarts found.
        bootstrap: The pose bootstrap, when asked for.
        noise: What the residuals say about every noise, and the noise in use.
        cross_validation: The K-fold cross-validation over poses, when asked for.
        absorbed: The set-up values the identified keys absorb
            (:func:`~identification.project.absorption.absorbed_setup_values`).
        swapped_columns: The files whose joint columns fit as well swapped, in words
            (:func:`~identification.project.absorption.swapped_columns`; ``calibrate`` asks).
    """

    problem: CalibrationProblem
    fit: FitResult
    dropped: tuple[Combination, ...]
    before: tuple[np.ndarray, ...]
    after: tuple[np.ndarray, ...]
    warnings: tuple[str, ...]
    time_s: float
    validation: Validation | None = None
    minima: tuple[dict, ...] = ()
    bootstrap: dict | None = None
    noise: tuple[NoiseEstimate, ...] = ()
    cross_validation: dict | None = None
    absorbed: tuple = ()
    swapped_columns: tuple[str, ...] = ()

    @property
    def misfit(self) -> bool:
        """Whether the residuals reject a stated noise (or, all stated, the fit's chi-square test)."""
        return any(e.rejected for e in self.noise) or self.fit.misfit

    def outliers(self, probability: float = OUTLIER_PROBABILITY) -> list[dict]:
        """Rows whose squared residual in units of the noise in use is improbably large.

        A row of dimension d (3 for a point, 6 for a pose) is flagged when
        ``sum_i (r_i / sigma_i)^2`` exceeds the chi-square(d) quantile ``1 - probability``; each is
        named by its file and the line of that file (the header is line 1).
        """
        out = []
        for data, r, sigma in zip(self.problem.data, self.after, self.problem._sigma):
            statistic = np.sum((r / sigma) ** 2, axis=1)
            threshold = float(chdtri(data.measurement.rows, probability))
            for row in np.flatnonzero(statistic > threshold):
                out.append({
                    "measurement": data.measurement.name, "file": data.source, "line": data.lines[row],
                    "chi_square": float(statistic[row]), "threshold": threshold,
                    "p_value": float(chdtrc(data.measurement.rows, statistic[row])),
                })
        return sorted(out, key=lambda o: o["p_value"])

    def noise_json(self) -> dict[str, dict]:
        """``{entry: {stated_mm, estimated_mm, used_mm, dof_mm, (the same in _deg), dof}}``."""
        out: dict[str, dict] = {}
        for e in self.noise:
            entry = out.setdefault(e.component.name, {})
            entry.update(e.to_json())
            entry["dof"] = entry.get("dof", 0.0) + e.dof
        return out

    @property
    def parameters(self) -> dict[str, float]:
        """Identified and held values, in the keys' units (mm, deg); dropped keys are 0."""
        out = {k: v / unit_scale(k) for k, v in self.problem.known.items()}
        out.update(self.fit.estimates)
        return out

    @property
    def std(self) -> dict[str, float | None]:
        """Standard deviations of the identified keys (held keys: None)."""
        out: dict[str, float | None] = {k: None for k in self.problem.known}
        out.update(self.fit.std)
        return out

    def residual_table(self) -> list[dict]:
        """Per measurement file: type, rows, rms and max before and after, mm/deg."""
        table = []
        for data, before, after in zip(self.problem.data, self.before, self.after):
            table.append({
                "name": data.measurement.name, "type": data.measurement.kind, "file": data.source,
                "rows": len(data),
                "before": unit_rms(data, before), "after": unit_rms(data, after),
            })
        return table

    def to_json(self) -> dict:
        """``result.json``: ``parameters`` and ``std`` (mm, deg), then the rest."""
        fit = {**self.fit.to_dict(), "max_evaluations": self.fit.max_evaluations,
               "criteria": {**CRITERIA, "met": self.fit.message}}
        return {
            "parameters": self.parameters,
            "std": self.std,
            "identified": list(self.fit.keys),
            "known": [k for k in self.problem.known if k not in {c.key for c in self.dropped}],
            "dropped": [
                {"key": c.key, "absorbed_by": c.absorbed_by, "description": c.describe()} for c in self.dropped
            ],
            "priors": {
                k: {"value": v / unit_scale(k), "std": s / unit_scale(k), "estimate": self.fit.estimates[k]}
                for k, (v, s) in self.problem.prior.items()
            },
            "bounds": {k: [lo / unit_scale(k), hi / unit_scale(k)] for k, (lo, hi) in self.problem.bounds.items()},
            "on_bound": list(self.fit.on_bound),
            "noise_known": self.fit.noise_known,
            "chi_square": self.fit.chi_square if self.fit.noise_known else None,
            "chi_square_dof": self.fit.chi_square_dof,
            "chi_square_p": self.fit.chi_square_p if self.fit.noise_known else None,
            "misfit": self.misfit,
            "noise": self.noise_json(),
            "poses": len(self.problem.poses),
            "rows": self.problem.n_measurements,
            "residuals": self.residual_table(),
            "validation": self.validation.to_dict() if self.validation else None,
            "outliers": self.outliers(),
            "minima": list(self.minima),
            "bootstrap": self.bootstrap,
            "cross_validation": self.cross_validation,
            "absorbed": [a.to_json() for a in self.absorbed],
            "swapped_columns": list(self.swapped_columns),
            "warnings": list(self.warnings),
            "fit": {k: fit[k] for k in (
                "correlation", "condition_number", "singular_values", "n_observations", "evaluations",
                "success", "message", "optimality", "loss", "max_evaluations", "criteria",
            )},
            "time_s": self.time_s,
        }


