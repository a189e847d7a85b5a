"""Resampling a calibration project: the held-out check and the bootstrap.

Both take a problem or a project and call its ``solve``; the problem does not know them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from delta_pin import unit_scale
from identification.errors import InputFileError, SetupError, SolverError
from identification.fit.least_squares import fit
from identification.project.problem import (
    CalibrationProblem,
    CalibrationSolution,
    EvaluationState,
    Validation,
    unit_rms,
)
from identification.project.project_file import CalibrationProject

__all__ = ["bootstrap", "held_out_rows", "solve_with_validation"]


def held_out_rows(project: CalibrationProject, fraction: float, seed: int = 0) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Split every file's rows into fitted and held-out, at random.

    Returns:
        ``{measurement index: (fitted rows, held-out rows)}``.

    Raises:
        SetupError: A fraction outside (0, 1), or a file too small to split.
    """
    if not 0.0 < fraction < 1.0:
        raise SetupError(project.path, f"--validate {fraction:g}: the held-out fraction must be in (0, 1)")
    rng = np.random.default_rng(seed)
    out = {}
    for index, data in enumerate(project.measurements):
        n = len(data)
        held = int(round(fraction * n))
        held = min(max(held, 1), n - 1)
        if n < 2:
            raise InputFileError(data.source, "one row cannot be split into fitted and held-out rows")
        order = rng.permutation(n)
        out[index] = (np.sort(order[held:]), np.sort(order[:held]))
    return out


def solve_with_validation(
    project: CalibrationProject,
    fraction: float,
    *,
    seed: int = 0,
    drop_unobservable: bool = False,
    loss: str = "linear",
    callback: Callable[[EvaluationState], None] | None = None,
    restarts: int = 0,
) -> CalibrationSolution:
    """Fit on part of every file and predict the rest with the nominal and calibrated models."""
    split = held_out_rows(project, fraction, seed)
    kinematics = project.kinematics()
    fitted = project.problem(rows={i: rows for i, (rows, _) in split.items()}, kinematics=kinematics)
    solution = fitted.solve(drop_unobservable=drop_unobservable, loss=loss, callback=callback, restarts=restarts, seed=seed)
    held = project.problem(
        keys=solution.problem.keys, rows={i: rows for i, (_, rows) in split.items()}, kinematics=kinematics,
    )
    held.known = dict(solution.problem.known)
    nominal_x = np.zeros(len(held.keys))
    calibrated_x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in held.keys])
    stats = {}
    costs = {}
    for label, x in (("nominal", nominal_x), ("calibrated", calibrated_x)):
        residuals = held.raw_residuals(x)
        stats[label] = {d.measurement.name: unit_rms(d, r) for d, r in zip(held.data, residuals)}
        costs[label] = float(sum(np.sum((r / s) ** 2) for r, s in zip(residuals, held._sigma)))
    kinematics.set_parameters(solution.problem.values(calibrated_x))
    validation = Validation(
        {d.measurement.name: len(d) for d in held.data}, stats["nominal"], stats["calibrated"],
        costs["nominal"], costs["calibrated"],
    )
    warnings = list(solution.warnings)
    if not validation.improved:
        warnings.append(validation.verdict())
    return replace(solution, warnings=tuple(warnings), validation=validation)


def bootstrap(solution: CalibrationSolution, resamples: int, seed: int = 0) -> dict:
    """Bootstrap confidence intervals: refit on rows drawn with replacement, file by file.

    Each resample draws every file's rows with replacement (same count), refits from the
    solution's estimates, and the 2.5 and 97.5 percentiles of the estimates give a 95 %
    interval beside the linearised std (a check of the linearisation and of the noise model).

    Returns:
        ``{"resamples", "failed", "std": {key: ...}, "interval_95": {key: [low, high]}}`` in the
        keys' units.
    """
    problem = solution.problem
    rng = np.random.default_rng(seed)
    start = np.array([solution.fit.estimates[k] * unit_scale(k) for k in problem.keys])
    samples, failed = [], 0
    for _ in range(resamples):
        data = [d.subset(rng.integers(0, len(d), len(d))) for d in problem.data]
        resampled = CalibrationProblem(problem.kinematics, data, problem.keys, problem.known, problem.prior, problem.bounds, problem.source)
        try:
            result = fit(resampled.evaluate, problem.keys, start, noise_known=problem.noise_known)
        except SolverError:
            failed += 1
            continue
        samples.append([result.estimates[k] for k in problem.keys])
    problem.kinematics.set_parameters(problem.values(start))
    if not samples:
        raise SolverError(f"bootstrap: none of the {resamples} resampled fits converged")
    values = np.array(samples)
    low, high = np.percentile(values, [2.5, 97.5], axis=0)
    return {
        "resamples": len(samples), "failed": failed,
        "std": {k: float(v) for k, v in zip(problem.keys, values.std(axis=0, ddof=1))} if len(samples) > 1 else {},
        "interval_95": {k: [float(a), float(b)] for k, a, b in zip(problem.keys, low, high)},
    }
