"""Resampling a calibration project over poses: the held-out check, cross-validation, the bootstrap.

The unit is the pose (:mod:`identification.project.poses`): the rows of every file read at one
configuration are held out, or drawn, together, so that no configuration sits in the fit and in
the held-out set at once. Every function takes a problem or a project and calls its ``solve``;
the problem does not know them.

:func:`fit_and_predict` is the step they share (and model selection's): fit a given key set on
given poses, predict the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from delta_pin import unit_scale
from identification.errors import SetupError, SolverError
from identification.fit.least_squares import fit
from identification.project.poses import PoseIndex, pose_index
from identification.project.problem import (
    CalibrationProblem,
    CalibrationSolution,
    EvaluationState,
    Validation,
    unit_rms,
)
from identification.project.project_file import CalibrationProject

__all__ = [
    "HeldOutPrediction",
    "bootstrap",
    "cross_validate",
    "fit_and_predict",
    "held_out_poses",
    "held_out_rows",
    "solve_with_validation",
]


def held_out_poses(poses: PoseIndex, fraction: float, seed: int = 0, where: str = "calibration.toml") -> tuple[np.ndarray, np.ndarray]:
    """Split the poses into fitted and held-out ones at random.

    Returns:
        ``(fitted poses, held-out poses)``, sorted pose numbers.

    Raises:
        SetupError: A fraction outside (0, 1), or fewer than two poses.
    """
    if not 0.0 < fraction < 1.0:
        raise SetupError(where, f"--validate {fraction:g}: the held-out fraction must be in (0, 1)")
    n = len(poses)
    if n < 2:
        raise SetupError(where, f"--validate: {n} pose cannot be split into fitted and held-out poses")
    held = min(max(int(round(fraction * n)), 1), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    return np.sort(order[held:]), np.sort(order[:held])


def held_out_rows(project: CalibrationProject, fraction: float, seed: int = 0) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Every file's rows split into fitted and held-out ones, whole poses at a time.

    Returns:
        ``{measurement index: (fitted rows, held-out rows)}``.
    """
    poses = pose_index(project.measurements)
    fitted, held = held_out_poses(poses, fraction, seed, project.path)
    rows_fitted, rows_held = poses.rows_of(fitted), poses.rows_of(held)
    return {i: (rows_fitted[i], rows_held[i]) for i in range(len(project.measurements))}


@dataclass(frozen=True)
class HeldOutPrediction:
    """A fit on some poses and its prediction of the others.

    Attributes:
        solution: The fit on the fitted poses.
        names: The entries predicted (those with held-out rows).
        nominal: Raw held-out residuals per entry under the nominal model, (N, rows) SI.
        calibrated: The same under the calibrated model.
        sigma: The noise in use of each held-out residual (the fit's), SI.
        lines: The held-out rows' file lines per entry.
        poses: Held-out poses.
    """

    solution: CalibrationSolution
    names: tuple[str, ...]
    data: tuple
    nominal: tuple[np.ndarray, ...]
    calibrated: tuple[np.ndarray, ...]
    sigma: tuple[np.ndarray, ...]
    poses: int

    @property
    def rows(self) -> int:
        """Held-out rows over every entry."""
        return int(sum(len(r) for r in self.calibrated))

    def cost(self, calibrated: bool = True) -> float:
        """Sum of squared held-out residuals in units of the noise in use."""
        residuals = self.calibrated if calibrated else self.nominal
        return float(sum(np.sum((r / s) ** 2) for r, s in zip(residuals, self.sigma)))

    @property
    def components(self) -> int:
        """Held-out residual components (the cost's count)."""
        return int(sum(r.size for r in self.calibrated))


def fit_and_predict(
    project: CalibrationProject,
    fitted_poses: Sequence[int],
    held_poses: Sequence[int],
    *,
    keys: Sequence[str] | None = None,
    poses: PoseIndex | None = None,
    drop_unobservable: bool = False,
    loss: str = "linear",
    callback: Callable[[EvaluationState], None] | None = None,
    restarts: int = 0,
    seed: int = 0,
    strict_noise: bool = False,
    start: Mapping[str, float] | None = None,
) -> HeldOutPrediction:
    """Fit ``keys`` (default: the project's) on some poses and predict the held-out ones.

    The held-out residuals are weighed by the noise the fit used (stated, or estimated on the
    fitted poses only), so the held-out figure is honest about noise too. ``start`` is the fit's
    start ``{key: value}`` in the keys' units (a warm start; default nominal).
    """
    poses = poses or pose_index(project.measurements)
    kinematics = project.kinematics()
    fitted_rows, held_rows = poses.rows_of(fitted_poses), poses.rows_of(held_poses)
    fitted = _problem(project, keys, fitted_rows, kinematics)
    solution = fitted.solve(
        drop_unobservable=drop_unobservable, loss=loss, callback=callback, restarts=restarts, seed=seed,
        strict_noise=strict_noise, start=start,
    )
    held = _problem(project, solution.problem.keys, held_rows, kinematics, solution.problem.noise_scale)
    held.known = dict(solution.problem.known)
    calibrated_x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in held.keys])
    nominal = held.raw_residuals(np.zeros(len(held.keys)))
    calibrated = held.raw_residuals(calibrated_x)
    kinematics.set_parameters(solution.problem._robot_values(
        np.array([solution.fit.estimates[k] * unit_scale(k) for k in solution.problem.keys])))
    return HeldOutPrediction(
        solution, tuple(d.measurement.name for d in held.data), held.data, tuple(nominal), tuple(calibrated),
        tuple(held._sigma), len(held_poses),
    )


def _problem(project, keys, rows, kinematics, noise_scale=None) -> CalibrationProblem:
    """The project's problem on some rows of every file; files left without rows are left out."""
    problem = project.problem(keys=keys, rows=rows, kinematics=kinematics)
    data = tuple(d for d in problem.data if len(d))
    return CalibrationProblem(
        kinematics, data, problem.keys, problem.known, problem.prior, problem.bounds, problem.source,
        noise_scale=noise_scale, max_evaluations=problem.max_evaluations, threads=problem.threads,
    )


def solve_with_validation(
    project: CalibrationProject,
    fraction: float,
    *,
    seed: int = 0,
    drop_unobservable: bool = False,
    loss: str = "linear",
    callback: Callable[[EvaluationState], None] | None = None,
    restarts: int = 0,
    strict_noise: bool = False,
) -> CalibrationSolution:
    """Fit on part of the poses and predict the rest (every file's rows at them) with the nominal
    and the calibrated models."""
    poses = pose_index(project.measurements)
    fitted, held = held_out_poses(poses, fraction, seed, project.path)
    prediction = fit_and_predict(
        project, fitted, held, poses=poses, drop_unobservable=drop_unobservable, loss=loss, callback=callback,
        restarts=restarts, seed=seed, strict_noise=strict_noise,
    )
    solution = prediction.solution
    stats = {
        label: {d.measurement.name: unit_rms(d, r) for d, r in zip(prediction.data, residuals)}
        for label, residuals in (("nominal", prediction.nominal), ("calibrated", prediction.calibrated))
    }
    validation = Validation(
        {d.measurement.name: len(d) for d in prediction.data}, stats["nominal"], stats["calibrated"],
        prediction.cost(False), prediction.cost(True), poses=len(held), fitted_poses=len(fitted),
    )
    warnings = list(solution.warnings)
    if not validation.improved:
        warnings.append(validation.verdict())
    return replace(solution, warnings=tuple(warnings), validation=validation)


def cross_validate(
    project: CalibrationProject,
    folds: int,
    *,
    seed: int = 0,
    keys: Sequence[str] | None = None,
    drop_unobservable: bool = False,
    loss: str = "linear",
) -> dict:
    """K-fold cross-validation over poses: every pose held out once, predicted by a fit on the others.

    ``folds`` equal to the number of poses is leave-one-out.

    Returns:
        ``{"folds", "poses", "rows", "rms": {entry: {rms_mm/rms_deg}}, "rms_noise_units",
        "fold_rms_noise_units": [...], "se_noise_units"}``: held-out rms per entry and unit over
        every fold, the held-out rms in units of the noise in use (1 when the model predicts
        as well as the noise allows) and its standard error over the folds.

    Raises:
        SetupError: Fewer than 2 folds, or more folds than poses.
    """
    poses = pose_index(project.measurements)
    if not 2 <= folds <= len(poses):
        raise SetupError(project.path, f"--folds {folds}: must be between 2 and the number of poses ({len(poses)})")
    order = np.random.default_rng(seed).permutation(len(poses))
    squares: dict[tuple[str, str], list[float]] = {}
    fold_rms, total_cost, total_count, rows = [], 0.0, 0, 0
    for k in range(folds):
        held = np.sort(order[k::folds])
        fitted = np.setdiff1d(np.arange(len(poses)), held)
        prediction = fit_and_predict(
            project, fitted, held, keys=keys, poses=poses, drop_unobservable=drop_unobservable, loss=loss, seed=seed,
        )
        cost = prediction.cost()
        fold_rms.append(math.sqrt(cost / max(prediction.components, 1)))
        total_cost += cost
        total_count += prediction.components
        rows += prediction.rows
        for d, r in zip(prediction.data, prediction.calibrated):
            units = np.array(d.measurement.units)
            for unit, scale in (("mm", 1e-3), ("deg", math.pi / 180.0)):
                if (units == unit).any():
                    squares.setdefault((d.measurement.name, unit), []).extend(((r[:, units == unit] / scale) ** 2).ravel())
    rms: dict[str, dict[str, float]] = {}
    for (name, unit), values in squares.items():
        rms.setdefault(name, {})[f"rms_{unit}"] = float(math.sqrt(np.mean(values)))
    return {
        "folds": folds, "poses": len(poses), "rows": rows, "rms": rms,
        "rms_noise_units": math.sqrt(total_cost / max(total_count, 1)),
        "fold_rms_noise_units": fold_rms,
        "se_noise_units": float(np.std(fold_rms, ddof=1) / math.sqrt(folds)) if folds > 1 else math.nan,
    }


def bootstrap(solution: CalibrationSolution, resamples: int, seed: int = 0) -> dict:
    """Bootstrap confidence intervals: refit on poses drawn with replacement.

    Each resample draws as many poses as there are, with replacement (a pose drawn twice brings
    its rows of every file twice), refits from the solution's estimates with the noise the
    solution used, and the 2.5 and 97.5 percentiles of the estimates give a 95 % interval beside
    the linearised std (a check of the linearisation and of the noise model).

    Returns:
        ``{"resamples", "failed", "poses", "rows", "std": {key: ...}, "interval_95": {key: [low,
        high]}}`` in the keys' units.
    """
    problem = solution.problem
    poses = problem.poses
    rng = np.random.default_rng(seed)
    start = np.array([solution.fit.estimates[k] * unit_scale(k) for k in problem.keys])
    samples, failed = [], 0
    for _ in range(resamples):
        rows = poses.rows_of(rng.integers(0, len(poses), len(poses)))
        data = [d.subset(rows[i]) for i, d in enumerate(problem.data) if len(rows[i])]
        resampled = CalibrationProblem(
            problem.kinematics, data, problem.keys, problem.known, problem.prior, problem.bounds, problem.source,
            noise_scale=problem.noise_scale, max_evaluations=problem.max_evaluations, threads=problem.threads,
        )
        try:
            result = fit(
                resampled.evaluate, problem.keys, start, noise_known=True, max_evaluations=problem.budget,
                threads=problem.threads,
            )
        except SolverError:
            failed += 1
            continue
        samples.append([result.estimates[k] for k in problem.keys])
    problem.kinematics.set_parameters(problem._robot_values(start))
    if not samples:
        raise SolverError(f"bootstrap: none of the {resamples} resampled fits converged")
    values = np.array(samples)
    low, high = np.percentile(values, [2.5, 97.5], axis=0)
    return {
        "resamples": len(samples), "failed": failed, "poses": len(poses), "rows": poses.rows,
        "std": {k: float(v) for k, v in zip(problem.keys, values.std(axis=0, ddof=1))} if len(samples) > 1 else {},
        "interval_95": {k: [float(a), float(b)] for k, a, b in zip(problem.keys, low, high)},
    }
