"""The problem a calibration project poses, and its solution.

Build, then solve: :class:`CalibrationProblem` holds the weighted residuals of every
measurement (and prior) and their exact Jacobian, and can be inspected (its residuals, Jacobian,
observability) before :meth:`CalibrationProblem.solve` returns a :class:`CalibrationSolution`
carrying what a report needs.

Every measurement of every file is one block of residuals divided by its standard deviation:
the stated ``noise_mm`` / ``noise_deg`` of its file, else one mm or one degree. With every file's
noise stated, the fit's covariance and chi-square come from that noise; else the variance is
estimated from the residuals. A prior ``[value, std]`` is one more residual ``(x - value) / std``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from delta_pin import ClosedChainKinematics, unit_scale
from delta_pin.closed_chain import RowError
from identification.errors import SolverError, UnobservableError
from identification.fit.least_squares import FitResult, fit
from identification.fit.observability import Combination, ObservabilityReport, analyse_observability
from identification.project.measurement_files import MeasurementData, joint_units

__all__ = [
    "OUTLIER_Z",
    "CalibrationProblem",
    "CalibrationSolution",
    "EvaluationState",
    "Validation",
]


@dataclass(frozen=True)
class EvaluationState:
    """What a progress callback receives at every residual evaluation.

    Attributes:
        evaluation: Evaluation count, from 1.
        x: Current estimate, SI.
        cost: Sum of squared weighted residuals.
    """

    evaluation: int
    x: np.ndarray
    cost: float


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
        # the weights are fixed at the start: the stated noise, or for edges the joint noise
        # carried through the nominal sensitivity
        self._sigma = [self._sigmas(d) for d in self.data]

    @property
    def n_measurements(self) -> int:
        """Number of measurement rows."""
        return sum(len(d) for d in self.data)

    def values(self, x: np.ndarray) -> dict[str, float]:
        """All parameter values (SI) for the identified values ``x`` (SI)."""
        return {**self.known, **dict(zip(self.keys, map(float, x)))}

    def _frames(self, data: MeasurementData, keys: Sequence[str]):
        """The measuring frame solved at every row of a file, with its derivatives."""
        try:
            return self.kinematics.frame_derivatives_many(data.measurement.frame, data.actuated, keys)
        except RowError as err:
            raise SolverError(f"{data.where(err.row)}: {err.cause}") from err

    def _sigmas(self, data: MeasurementData) -> np.ndarray:
        if not data.measurement.noise_on_joints:
            constant = data.measurement.sigma(None, self.joint_units)
            return np.broadcast_to(constant, (len(data), data.measurement.rows))
        self.kinematics.set_parameters(self._robot_values(np.zeros(len(self.keys))))
        residuals = data.measurement.residuals(self._frames(data, ()), data.observed)
        return np.array([data.measurement.sigma(residuals[row], self.joint_units) for row in range(len(data))])

    def raw_residuals(self, x: np.ndarray) -> list[np.ndarray]:
        """Unweighted residuals per measurement file, (N, rows) each, SI."""
        memo = self.__dict__.get("_memo")
        if memo is not None and np.array_equal(memo[0], x):
            return [block.copy() for block in memo[3]]
        self.kinematics.set_parameters(self._robot_values(x))
        values = self.values(x)
        return [
            d.measurement.residuals(self._frames(d, ()), d.observed).value + self._bias(d, values)
            for d in self.data
        ]

    def _robot_values(self, x: np.ndarray) -> dict[str, float]:
        """The values of the robot's parameters (the measurements' own keys left out)."""
        return {k: v for k, v in self.values(x).items() if k not in self.measurement_keys}

    def _bias(self, data: MeasurementData, values: Mapping[str, float]) -> float:
        key = data.measurement.bias_key
        return data.measurement.bias_sign * values.get(key, 0.0) if key else 0.0

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Weighted residuals and their Jacobian by ``keys`` (default: the identified ones)."""
        memo = self.__dict__.get("_memo")
        if keys is None and memo is not None and np.array_equal(memo[0], x):
            return memo[1].copy(), memo[2].copy()
        own = keys is None
        keys = self.keys if keys is None else tuple(keys)
        robot_keys = tuple(k for k in keys if k not in self.measurement_keys)
        columns = [keys.index(k) for k in robot_keys]
        self.kinematics.set_parameters(self._robot_values(x))
        all_values = self.values(x)
        blocks, jacobians, raw = [], [], []
        for data, sigma in zip(self.data, self._sigma):
            residual = data.measurement.residuals(self._frames(data, robot_keys), data.observed)
            value = residual.value + self._bias(data, all_values)
            jacobian = np.zeros((*value.shape, len(keys)))
            jacobian[..., columns] = residual.d_parameters
            bias = data.measurement.bias_key
            if bias in keys:
                jacobian[..., keys.index(bias)] = data.measurement.bias_sign
            raw.append(value)
            blocks.append((value / sigma).reshape(-1))
            jacobians.append((jacobian / sigma[:, :, None]).reshape(-1, len(keys)))
        values = dict(zip(self.keys, x))
        for key, (value, std) in self.prior.items():
            blocks.append(np.array([(values[key] - value) / std]))
            row = np.zeros((1, len(keys)))
            if key in keys:
                row[0, keys.index(key)] = 1.0 / std
            jacobians.append(row)
        r, j = np.concatenate(blocks), np.vstack(jacobians)
        if own:
            self._memo = (np.array(x, dtype=float), r, j, raw)
        return r.copy(), j.copy()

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
    ) -> CalibrationSolution:
        """Identify the keys.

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

        Raises:
            UnobservableError: The data cannot separate some keys (without
                ``drop_unobservable``); the message names every combination.
            SolverError: No convergence, a pose the loops cannot close (names file and row).
        """
        start = time.perf_counter()
        report = self.observability()
        dropped: tuple[Combination, ...] = ()
        problem = self
        if not report.separable:
            if not drop_unobservable:
                raise UnobservableError(f"{self.source}: {report.message()}", report)
            dropped = report.dropped
            held = {**self.known, **{c.key: 0.0 for c in dropped}}
            problem = CalibrationProblem(
                self.kinematics, self.data, report.kept, held, self.prior, self.bounds, self.source
            )
        before = problem.raw_residuals(np.zeros(len(problem.keys)))
        count = [0]

        def evaluate(x, keys=None):
            r, j = problem.evaluate(x, keys)
            if keys is None and callback is not None:
                count[0] += 1
                callback(EvaluationState(count[0], np.array(x), float(r @ r)))
            return r, j

        bounds = None
        if problem.bounds:
            bounds = (
                [problem.bounds.get(k, (-np.inf, np.inf))[0] for k in problem.keys],
                [problem.bounds.get(k, (-np.inf, np.inf))[1] for k in problem.keys],
            )
        try:
            result = fit(
                evaluate, problem.keys, None, noise_known=problem.noise_known, bounds=bounds, loss=loss,
            )
        except UnobservableError as err:
            raise UnobservableError(f"{self.source}: {err}", err.report) from err
        minima: list[dict] = []
        warnings: list[str] = []
        if restarts > 0:
            result, minima, note = problem._restart(result, restarts, seed, bounds, loss)
            if note:
                warnings.append(note)
        x = np.array([result.estimates[k] * unit_scale(k) for k in problem.keys])
        after = problem.raw_residuals(x)
        problem.kinematics.set_parameters(problem._robot_values(x))
        warnings = list(result.warnings) + warnings
        stated = [d.measurement.noise_stated for d in self.data]
        if any(stated) and not all(stated):
            warnings.append(
                "only some measurement files state their noise: the std come from the residuals, "
                "and no misfit test is made"
            )
        if self.prior and not problem.noise_known:
            warnings.append(
                "priors weigh against data whose noise is not stated (taken as 1 mm / 1 deg): "
                "state noise_mm / noise_deg for a meaningful balance"
            )
        solution = CalibrationSolution(
            problem=problem, fit=result, dropped=dropped, before=tuple(before), after=tuple(after),
            warnings=tuple(warnings), time_s=time.perf_counter() - start, minima=tuple(minima),
        )
        flagged = solution.outliers()
        if flagged:
            shown = ", ".join(f"{o['file']} row {o['row']} (z {o['z']:.1f})" for o in flagged[:5])
            more = f" and {len(flagged) - 5} more" if len(flagged) > 5 else ""
            solution = replace(solution, warnings=solution.warnings + (
                f"{len(flagged)} outlying measurement(s), more than {OUTLIER_Z:g} std from the model: "
                f"{shown}{more}; check them, or refit with --loss soft_l1",
            ))
        return solution

    def _restart(self, first: FitResult, restarts: int, seed: int, bounds, loss: str):
        """Fits from perturbed starts; the distinct minima found, the lowest as the result."""
        rng = np.random.default_rng(seed)
        scales = np.array([unit_scale(k) for k in self.keys])
        best = first
        estimate = np.array([first.estimates[k] for k in self.keys])
        std = np.array([first.std[k] for k in self.keys])
        found = [(first, 1)]
        for _ in range(restarts):
            start = []
            for k, key in enumerate(self.keys):
                if key in self.prior:
                    value, sigma = self.prior[key]
                    start.append(rng.normal(value, sigma))
                elif key in self.bounds:
                    start.append(rng.uniform(*self.bounds[key]))
                else:
                    spread = max(30.0 * std[k], 3.0 * abs(estimate[k]))
                    start.append((estimate[k] + rng.normal(0.0, spread)) * scales[k])
            try:
                result = fit(self.evaluate, self.keys, np.array(start), noise_known=self.noise_known, bounds=bounds, loss=loss)
            except SolverError:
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
        return best, minima, note


#: A measurement whose largest residual component is this many std from the model is flagged.
OUTLIER_Z = 4.0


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
    """

    rows: dict[str, int]
    nominal: dict[str, dict[str, float]]
    calibrated: dict[str, dict[str, float]]
    nominal_cost: float
    calibrated_cost: float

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
            f"measurements {word} than the nominal one (weighted rms ratio {ratio:.3g})"
        )

    def to_dict(self) -> dict:
        return {
            "rows": dict(self.rows), "nominal": self.nominal, "calibrated": self.calibrated,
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

    def outliers(self, threshold: float = OUTLIER_Z) -> list[dict]:
        """Measurements whose largest residual is more than ``threshold`` std from the model.

        With the noise stated, a residual component's z-score is ``r / sigma``; without, the
        std is estimated robustly from all components (1.4826 times their median absolute
        value), so one gross error does not hide itself by inflating the scale.
        """
        whitened = [r / s for r, s in zip(self.after, self.problem._sigma)]
        scale = 1.0
        if not self.fit.noise_known:
            every = np.concatenate([np.abs(w).reshape(-1) for w in whitened])
            scale = max(1.4826 * float(np.median(every)), 1e-300)
        out = []
        for data, w in zip(self.problem.data, whitened):
            z = np.max(np.abs(w), axis=1) / scale
            for row in np.flatnonzero(z > threshold):
                out.append({
                    "measurement": data.measurement.name, "file": data.source, "row": int(row) + 1,
                    "line": data.lines[row], "z": float(z[row]),
                })
        return sorted(out, key=lambda o: -o["z"])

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
        fit = self.fit.to_dict()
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
            "misfit": self.fit.misfit,
            "residuals": self.residual_table(),
            "validation": self.validation.to_dict() if self.validation else None,
            "outliers": self.outliers(),
            "minima": list(self.minima),
            "bootstrap": self.bootstrap,
            "warnings": list(self.warnings),
            "fit": {k: fit[k] for k in (
                "correlation", "condition_number", "singular_values", "n_observations", "evaluations",
                "success", "message", "optimality", "loss",
            )},
            "time_s": self.time_s,
        }


