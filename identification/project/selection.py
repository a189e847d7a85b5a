"""Model selection: which parameter set the data support, judged on poses the fit did not see.

A richer model always fits better; whether it predicts better is what cross-validation over
poses says (:func:`~identification.project.resampling.fit_and_predict`). :func:`select_model`
fits the project's own ``identify`` (named :data:`~identification.project.project_file.OWN_CANDIDATE`)
and every ``[parameters] candidates`` entry, each with the unobservable keys dropped, on all
the data and then K times on all poses but one fold (the same folds for every candidate, so the
comparison is paired), each fold fit started from that candidate's full-data solution. Each is
scored by its held-out rms

    ``cv = sqrt(sum_folds sum_rows (r / sigma)^2 / n)``, ``se = std_k(cv_k) / sqrt(K)``

in units of one common noise (the noise in use of the project's own ``identify`` on all the
data, the same for every candidate: a candidate's own estimate of the noise would grow with its
misfit and hide it) and in mm over the mm components. The recommendation is the one-standard-
error rule on the noise-unit figures (:func:`one_standard_error`): the candidate with the fewest
parameters whose held-out rms is within one standard error of the best one's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from identification.errors import SetupError, SolverError
from identification.project.measurement_files import MeasurementData, joint_units
from identification.project.noise import noise_components
from identification.project.poses import pose_index
from identification.project.project_file import CalibrationProject, ModelCandidate
from identification.project.resampling import fit_and_predict

if TYPE_CHECKING:
    from identification.project.problem import CalibrationSolution

__all__ = ["LEAVE_ONE_OUT_BELOW", "CandidateScore", "ModelSelection", "default_folds", "one_standard_error",
           "select_model"]

#: Folds by default; below :data:`LEAVE_ONE_OUT_BELOW` poses, one per pose (leave-one-out).
DEFAULT_FOLDS = 5
#: Fewer poses than this are cross-validated leave-one-out by default.
LEAVE_ONE_OUT_BELOW = 20


def default_folds(poses: int) -> int:
    """K by default: 5, or leave-one-out (one fold per pose) below 20 poses."""
    return poses if poses < LEAVE_ONE_OUT_BELOW else DEFAULT_FOLDS


@dataclass(frozen=True)
class CandidateScore:
    """One candidate's fit and held-out prediction.

    Attributes:
        name: The candidate's name.
        items: Its keys and groups as written.
        identified: The keys fitted on all the data (the unobservable ones dropped).
        fit_rms_mm: RMS of the full-data fit's mm residual components, in [mm].
        cv_rms_mm: Held-out rms of the mm components over every fold, in [mm].
        cv_se_mm: Its standard error over the folds, in [mm].
        cv_rms_noise: Held-out rms in units of the common noise (1: predicts as well as the noise allows).
        cv_se_noise: Its standard error over the folds.
        fold_rms_noise: Held-out rms of each fold, in units of the common noise.
        solution: The full-data solution (:class:`~identification.project.problem.CalibrationSolution`),
            or None when that fit failed.
        failed: Why the full-data fit or a fold's fit failed ("" when none did): such a candidate has no
            held-out figures and is never recommended.
    """

    name: str
    items: tuple[str, ...]
    identified: tuple[str, ...]
    fit_rms_mm: float
    cv_rms_mm: float
    cv_se_mm: float
    cv_rms_noise: float
    cv_se_noise: float
    fold_rms_noise: tuple[float, ...]
    solution: CalibrationSolution | None
    failed: str = ""

    @property
    def n_parameters(self) -> int:
        """Parameters identified on all the data."""
        return len(self.identified)

    def to_dict(self) -> dict:
        return {
            "name": self.name, "identify": list(self.items), "n_parameters": self.n_parameters,
            "fit_rms_mm": _finite(self.fit_rms_mm), "cv_rms_mm": _finite(self.cv_rms_mm),
            "cv_se_mm": _finite(self.cv_se_mm), "cv_rms_noise_units": _finite(self.cv_rms_noise),
            "cv_se_noise_units": _finite(self.cv_se_noise), **({"failed": self.failed} if self.failed else {}),
        }


@dataclass(frozen=True)
class ModelSelection:
    """Every candidate's score and the one the one-standard-error rule recommends.

    Attributes:
        folds: K, the folds over poses.
        poses: Poses in the project.
        candidates: The scores, the project's own ``identify`` first, then in file order.
        recommended: The recommended candidate's name.
    """

    folds: int
    poses: int
    candidates: tuple[CandidateScore, ...]
    recommended: str

    @property
    def best(self) -> CandidateScore:
        """The recommended candidate's score."""
        return next(c for c in self.candidates if c.name == self.recommended)

    def to_dict(self) -> dict:
        """``result.json``'s ``selection``."""
        return {"folds": self.folds, "poses": self.poses, "candidates": [c.to_dict() for c in self.candidates],
                "recommended": self.recommended}


def one_standard_error(n_parameters: Sequence[int], rms: Sequence[float], se: Sequence[float]) -> int:
    """The one-standard-error rule: the index of the candidate with the fewest parameters whose
    held-out rms is at most the best rms plus the best one's standard error (ties: the lower rms).

    A candidate whose rms is not finite (every fold failed) is never chosen unless all are.
    """
    values = np.asarray(rms, dtype=float)
    if not np.isfinite(values).any():
        return 0
    best = int(np.nanargmin(np.where(np.isfinite(values), values, np.nan)))
    spread = float(se[best]) if math.isfinite(float(se[best])) else 0.0
    within = [i for i in range(len(values)) if math.isfinite(values[i]) and values[i] <= values[best] + spread]
    return min(within, key=lambda i: (n_parameters[i], values[i]))


def select_model(
    project: CalibrationProject,
    folds: int | None = None,
    *,
    seed: int = 0,
    loss: str = "linear",
    progress: Callable[[str, int, int], None] | None = None,
) -> ModelSelection:
    """Fit the project's ``identify`` and every candidate, cross-validate each over poses, recommend one.

    A candidate whose full-data fit fails (no convergence within the budget) is listed with the
    reason and never recommended; a fold fit that fails loses its candidate's held-out figures.

    Args:
        project: The project; its ``candidates`` are weighed beside its ``identify``.
        folds: K (2 to the number of poses); None: :func:`default_folds`.
        seed: Seed of the folds' draw (one draw for every candidate).
        loss: The fits' loss ("linear", "soft_l1", "huber").
        progress: Called as ``progress(candidate name, fit done, fits in all)`` after every fit.

    Raises:
        SetupError: No candidates, or K outside 2 to the number of poses.
        SolverError: The project's own ``identify`` cannot be fitted (it gives the common noise).
    """
    if not project.candidates:
        raise SetupError(project.path, "parameters.candidates: none declared; model selection weighs "
                         "candidates = { name = [keys and groups], ... } beside identify", key="parameters.candidates")
    poses = pose_index(project.measurements)
    k = default_folds(len(poses)) if folds is None else folds
    if not 2 <= k <= len(poses):
        raise SetupError(project.path, f"--folds {k}: must be between 2 and the number of poses ({len(poses)})")
    order = np.random.default_rng(seed).permutation(len(poses))
    held_out = [np.sort(order[i::k]) for i in range(k)]
    candidates = (project.own_candidate(), *project.candidates)
    units = joint_units(project.robot)
    done, steps = [0], len({c.keys for c in candidates}) * (k + 1)

    def step(name: str) -> None:
        done[0] += 1
        if progress is not None:
            progress(name, done[0], steps)

    common: Mapping[tuple[str, str], float] | None = None
    scores: list[CandidateScore] = []
    by_keys: dict[tuple[str, ...], CandidateScore] = {}
    for candidate in candidates:
        if candidate.keys in by_keys:
            scores.append(replace(by_keys[candidate.keys], name=candidate.name, items=candidate.items))
            continue
        variant = replace(project, identify=candidate.keys)
        try:
            solution = variant.problem().solve(drop_unobservable=True, loss=loss)
        except SolverError as err:
            if common is None:
                raise  # the project's own identify: its noise is every candidate's yardstick
            for _ in range(k + 1):
                step(candidate.name)
            nan = math.nan
            score = CandidateScore(candidate.name, candidate.items, candidate.keys, nan, nan, nan, nan, nan, (), None,
                                   str(err))
            by_keys[candidate.keys] = score
            scores.append(score)
            continue
        step(candidate.name)
        if common is None:
            common = dict(solution.problem.noise_scale)
        score = _score(variant, candidate, solution, held_out, poses, common, units, loss, seed, step)
        by_keys[candidate.keys] = score
        scores.append(score)
    chosen = one_standard_error([s.n_parameters for s in scores], [s.cv_rms_noise for s in scores],
                                [s.cv_se_noise for s in scores])
    return ModelSelection(k, len(poses), tuple(scores), scores[chosen].name)


def _score(project, candidate: ModelCandidate, solution, held_out, poses, common, units, loss, seed, step):
    """A candidate's full-data fit and its K fold predictions, in common noise units and in mm."""
    kept = tuple(solution.fit.keys)
    start = dict(solution.fit.estimates)
    fit_mm = _squares_mm(solution.problem.data, solution.after)
    fold_rms, fold_mm = [], []
    failed = ""
    cost = count = square_mm = count_mm = 0.0
    everything = np.arange(len(poses))
    for held in held_out:
        try:
            prediction = fit_and_predict(
                project, np.setdiff1d(everything, held), held, keys=kept, poses=poses, drop_unobservable=True,
                loss=loss, seed=seed, start=start,
            )
        except SolverError as err:
            failed = failed or f"fold {len(fold_rms) + 1} of {len(held_out)}: {err}"
            fold_rms.append(math.nan)
            fold_mm.append(math.nan)
            step(candidate.name)
            continue
        step(candidate.name)
        sigma = _common_sigma(prediction.data, prediction.sigma, prediction.solution.problem.noise_scale, common,
                              units)
        c = float(sum(np.sum((r / s) ** 2) for r, s in zip(prediction.calibrated, sigma)))
        n = float(sum(r.size for r in prediction.calibrated))
        s_mm, n_mm = _squares_mm(prediction.data, prediction.calibrated)
        fold_rms.append(math.sqrt(c / n) if n else math.nan)
        fold_mm.append(math.sqrt(s_mm / n_mm) if n_mm else math.nan)
        cost, count, square_mm, count_mm = cost + c, count + n, square_mm + s_mm, count_mm + n_mm
    lost = any(math.isnan(v) for v in fold_rms)
    return CandidateScore(
        candidate.name, candidate.items, kept,
        math.sqrt(fit_mm[0] / fit_mm[1]) if fit_mm[1] else math.nan,
        math.nan if lost or not count_mm else math.sqrt(square_mm / count_mm), _se(fold_mm),
        math.nan if lost or not count else math.sqrt(cost / count), _se(fold_rms),
        tuple(fold_rms), solution, failed,
    )


def _se(values: Sequence[float]) -> float:
    """Standard error of the mean of the fold figures (NaN when any fold was lost)."""
    array = np.asarray(values, dtype=float)
    if len(array) < 2 or not np.isfinite(array).all():
        return math.nan
    return float(np.std(array, ddof=1) / math.sqrt(len(array)))


def _squares_mm(data: Sequence[MeasurementData], residuals: Sequence[np.ndarray]) -> tuple[float, float]:
    """Sum of squares of the mm residual components in [mm^2], and their count."""
    total = count = 0.0
    for d, r in zip(data, residuals):
        columns = np.array(d.measurement.units) == "mm"
        if columns.any():
            values = np.asarray(r)[:, columns] / 1e-3
            total += float(np.sum(values**2))
            count += values.size
    return total, count


def _common_sigma(data, sigma, used: Mapping[tuple[str, str], float], common: Mapping[tuple[str, str], float],
                  units: Sequence[str]) -> list[np.ndarray]:
    """Each entry's residual std under the common noise instead of the fit's own (same base, other scale)."""
    out = [np.array(s, dtype=float) for s in sigma]
    for c in noise_components(data, units):
        factor = common.get(c.key, 1.0) / used.get(c.key, 1.0)
        out[c.entry][:, list(c.columns)] *= factor
    return out


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
