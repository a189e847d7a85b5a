"""Nonlinear least squares on named parameters, with the statistics a calibration needs.

``fit`` minimises ``sum r_i(x)^2`` with ``scipy.optimize.least_squares`` given the residuals
and their exact Jacobian, the parameters scaled by their units (``x_scale``: one mm against one
degree). The result carries the covariance ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (m - n)``
(``s = 1`` when the residuals are in noise units, which the chi-square misfit test then checks;
both from :mod:`identification.fit.statistics`), the correlations, the singular values and
condition number of the unit-scaled Jacobian, and the *alias matrix* of parameters left out of
the fit: how much of each would leak into the estimates, and whether the data can tell it apart
at all.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from delta_pin.calibration_parameters import unit_scale
from identification.errors import ModelDomainError, SolverError, UnobservableError
from identification.fit import LOSSES
from identification.fit.blas import blas_threads
from identification.fit.large_jacobians import gram_factor, is_large, is_small, triangular_factor
from identification.fit.observability import analyse_observability
from identification.fit.statistics import ChiSquareTest, chi_square_test, least_squares_covariance

__all__ = ["CRITERIA", "LOSSES", "FitProblem", "FitResult", "blas_threads", "fit", "fit_problem", "robust_rows"]

#: Above this condition number of the unit-scaled Jacobian, the fit is rank deficient.
RANK_DEFICIENT_CONDITION = 1e9
#: The solver's convergence criteria (scipy's names): relative change of the cost, of the step,
#: and the scaled gradient's largest component.
CRITERIA = {"ftol": 1e-10, "xtol": 1e-10, "gtol": 1e-12}
#: A fit some of whose trial steps left the model's domain (:class:`_Cached`) has stopped at that
#: domain's edge, not at a minimum, when a Gauss-Newton step from its solution would lower the cost
#: by more than this share and move a key by more than :data:`STALL_STEP` of its unit.
STALL_REDUCTION = 1e-6
#: See :data:`STALL_REDUCTION`: a step below it (1 nm, 1e-6 degree) is the rounding of exact data.
STALL_STEP = 1e-6
#: From this ``m n^2`` of an (m, n) Jacobian on, Levenberg-Marquardt works on its ``n + 1`` reduced rows:
#: the solver's own time an evaluation, all rows against reduced ones, was the same on 240 x 26 and
#: 1.5 and 3.5 times as much on 900 x 26 and 3000 x 26 (MINPACK's QR walks the rows every iteration).
REDUCED_ROWS_WORK = 400_000
#: Above this absolute correlation, two estimates are reported as poorly separated.
STRONG_CORRELATION = 0.95


@dataclass(frozen=True)
class FitResult:
    """Estimates and statistics of one least-squares identification.

    Attributes:
        keys: Identified parameter keys.
        estimates: Identified values in the keys' units (mm, deg).
        std: Standard deviations in the keys' units.
        covariance: Covariance in SI (m, rad).
        correlation: Correlation matrix of the estimates.
        singular_values: Singular values of the Jacobian with columns per unit (mm, deg).
        condition_number: Their ratio, largest over smallest.
        residuals: Final residuals, in the residuals' SI unit (weighted if weights were used).
        residual_rms: RMS of the residuals.
        jacobian: Final Jacobian (SI columns).
        n_observations: Number of residuals.
        evaluations: Residual evaluations used by the solver.
        time_s: Wall time of the solve, in [s].
        success: Whether the solver met a convergence criterion.
        message: The solver's message.
        optimality: First-order optimality (gradient norm) at the solution.
        warnings: What the data could not separate, in words.
        aliases: For each parameter left out: ``{estimated key: shift per unit}`` (key units).
        max_evaluations: The evaluation budget the solver had (:data:`CRITERIA` are its
            convergence criteria; ``message`` says which one was met).
        solution_si: The solution in SI (m, rad), in the keys' order, as the solver returned it
            (the estimates are these over their units; :meth:`x` gives it).
    """

    keys: tuple[str, ...]
    estimates: dict[str, float]
    std: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    condition_number: float
    residuals: np.ndarray
    residual_rms: float
    jacobian: np.ndarray
    n_observations: int
    evaluations: int
    time_s: float
    success: bool
    message: str
    optimality: float
    warnings: tuple[str, ...] = ()
    aliases: dict[str, dict[str, float]] = field(default_factory=dict)
    noise_known: bool = False
    chi_square: float = math.nan
    chi_square_dof: int = 0
    chi_square_p: float = math.nan
    on_bound: tuple[str, ...] = ()
    loss: str = "linear"
    max_evaluations: int = 200
    solution_si: np.ndarray | None = field(default=None, repr=False, compare=False)

    def x(self) -> np.ndarray:
        """The solution in SI (m, rad), in the keys' order: the solver's own values, so that the
        model evaluated there is the one the fit ended on, bit for bit (the estimates times their
        units may differ from it in the last bit)."""
        if self.solution_si is not None:
            return np.array(self.solution_si, dtype=float)
        return np.array([self.estimates[k] * unit_scale(k) for k in self.keys])

    @property
    def chi_square_test(self) -> ChiSquareTest | None:
        """The residuals against the stated noise, or None when the noise is not known."""
        return chi_square_test(self.chi_square, self.chi_square_dof) if self.noise_known else None

    @property
    def misfit(self) -> bool:
        """Whether the residuals do not fit the stated noise, on either tail (only with known noise)."""
        test = self.chi_square_test
        return test is not None and not test.passed

    def to_dict(self) -> dict:
        """A JSON-ready summary (units in the keys)."""
        return {
            "parameters": dict(self.estimates),
            "std": dict(self.std),
            "correlation": {
                "keys": list(self.keys),
                "matrix": np.round(self.correlation, 6).tolist(),
            },
            "condition_number": self.condition_number,
            "singular_values": self.singular_values.tolist(),
            "residual_rms": self.residual_rms,
            "n_observations": self.n_observations,
            "evaluations": self.evaluations,
            "time_s": self.time_s,
            "success": self.success,
            "message": self.message,
            "optimality": self.optimality,
            "warnings": list(self.warnings),
            "aliases": self.aliases,
            "noise_known": self.noise_known,
            "chi_square": self.chi_square,
            "chi_square_dof": self.chi_square_dof,
            "chi_square_p": self.chi_square_p,
            "on_bound": list(self.on_bound),
            "loss": self.loss,
        }


class _Cached:
    """Evaluates residuals and Jacobian once per x (the solver asks for them separately).

    It keeps the last evaluation and, while the Jacobian is small (:func:`is_small`), the one
    before: the solver comes back to its best point after a trial step it rejects.

    After the first evaluation, a point where the model cannot be evaluated
    (:class:`~identification.errors.ModelDomainError`) or whose residuals are not finite answers
    non-finite residuals, which the solver rejects as a step that does not lower the cost;
    ``failed`` counts those points and ``reason`` says what the last one was.
    """

    def __init__(self, evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> None:
        self._evaluate = evaluate
        self._x: bytes | None = None  # the points by their bits: equal bits, the same point
        self._value: tuple[np.ndarray, np.ndarray] | None = None
        self._before: tuple[bytes, tuple[np.ndarray, np.ndarray]] | None = None
        self._shape: tuple[int, int] | None = None
        self.failed = 0
        self.reason = ""

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.array(x, dtype=float)
        bits = x.tobytes()
        if bits == self._x:
            return self._value
        before = self._before
        if before is not None and bits == before[0]:
            self._before = None if self._x is None else (self._x, self._value)
            self._x, self._value = before
            return self._value
        # else the last Jacobian goes before the next is built: one fewer alive at once
        kept = self._x is not None and is_small(self._value[1])
        self._before = (self._x, self._value) if kept else None
        self._x = self._value = None
        self._value = self._checked(x)
        self._x = bits
        return self._value

    def _checked(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._shape is None:
            value = self._evaluate(x)
            self._shape = np.shape(value[1])
            return value
        try:
            value = self._evaluate(x)
        except ModelDomainError as err:
            self.reason = str(err)
        else:
            bad = np.flatnonzero(~np.isfinite(value[0]))
            if not bad.size:
                return value
            self.reason = f"residuals not finite at {bad.size} of {value[0].size} rows, the first row {bad[0]}"
        self.failed += 1
        return np.full(self._shape[0], np.nan), np.broadcast_to(np.nan, self._shape)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self(x)[0]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self(x)[1]


class _Reduced:
    """The fit's residuals and Jacobian as Levenberg-Marquardt sees them, on n + 1 rows.

    The residuals ``[Q^T r; |r - Q Q^T r|]`` and the Jacobian ``[R; 0]`` of ``J = Q R``. Their sum
    of squares, ``J^T r`` and ``J^T J`` are the full problem's, so the solver takes the same steps and
    stops by the same criteria (to rounding), and a Jacobian of hundreds of MB is never copied by it
    (:mod:`~identification.fit.large_jacobians`). ``R`` comes from the Cholesky factor of ``J^T J``
    (:func:`~identification.fit.large_jacobians.gram_factor`), then ``Q^T r = R^-T J^T r`` and the
    last residual completes the sum of squares to ``|r|^2``; from the QR of ``[J | r]`` when the
    columns are too close to dependent for that.
    """

    def __init__(self, cached: _Cached) -> None:
        self._cached = cached
        self._x: bytes | None = None  # the point by its bits
        self._value: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        bits = np.asarray(x, dtype=float).tobytes()
        if bits != self._x:
            r, j = self._cached(x)
            n = j.shape[1]
            if not np.all(np.isfinite(r)):  # a point the model cannot be evaluated at (_Cached)
                self._value = (np.full(n + 1, np.nan), np.zeros((n + 1, n)))
                self._x = bits
                return self._value
            factor = gram_factor(j)
            if factor is None:
                factor = triangular_factor(j, column=r)
                reduced = factor[:, n].copy()
            else:
                explained = scipy.linalg.solve_triangular(factor, j.T @ r, trans="T", check_finite=False)
                rest = float(r @ r - explained @ explained)
                reduced = np.append(explained, math.sqrt(rest) if rest > 0.0 else 0.0)
            self._value = (reduced, np.vstack([factor[:n, :n], np.zeros((1, n))]))
            self._x = bits
        return self._value

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return self(x)[0]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self(x)[1]


def _combination(vector: np.ndarray, keys: Sequence[str]) -> str:
    order = np.argsort(-np.abs(vector))
    terms = [f"{vector[k]:+.3f} {keys[k]}" for k in order if abs(vector[k]) > 0.05]
    return " ".join(terms)


def fit(
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    keys: Sequence[str],
    x0: Sequence[float] | None = None,
    *,
    alias_jacobian: Callable[[np.ndarray], np.ndarray] | None = None,
    alias_keys: Sequence[str] = (),
    max_evaluations: int = 200,
    noise_known: bool = False,
    bounds: tuple[Sequence[float], Sequence[float]] | None = None,
    loss: str = "linear",
    threads: int | None = 1,
    final: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray] | None] | None = None,
) -> FitResult:
    """Identify named parameters by least squares.

    Args:
        evaluate: ``x (SI) -> (residuals (m,), jacobian (m, n))``.
        keys: Parameter keys of the columns (their suffix gives the unit scale).
        x0: Start in SI (default: zeros).
        alias_jacobian: ``x -> (m, k)`` Jacobian by parameters left out of the fit, at the
            solution, to report how they would leak into the estimates.
        alias_keys: Keys of the columns of ``alias_jacobian``.
        max_evaluations: Residual evaluations allowed to the solver.
        noise_known: The residuals are already divided by their known noise: the covariance
            is ``(J^T J)^-1`` and ``chi^2 = |r|^2`` with ``m - n`` degrees of freedom tests the
            fit (:func:`~identification.fit.statistics.chi_square_test`: a warning when either
            tail is below :data:`~identification.fit.statistics.MISFIT_SIGNIFICANCE`). Else the
            variance is estimated from the residuals, ``s^2 = |r|^2 / (m - n)``.
        bounds: ``(lower, upper)`` in SI per key (``-inf``/``inf`` for none); the estimate stays
            inside, and a key that ends on a bound is reported.
        loss: "linear", or a robust loss ("soft_l1", "huber") on residuals in noise units.
        threads: BLAS threads of the fit's linear algebra (:func:`blas_threads`; None: as the
            caller set them).
        final: ``x -> (residuals, jacobian)`` at the solution for the statistics, when
            ``evaluate`` answered that point less exactly than it can; None there (or no
            ``final``): ``evaluate``'s answer is kept.

    Returns:
        The estimates and statistics.

    Raises:
        UnobservableError: A rank-deficient Jacobian, naming every inseparable combination.
        SolverError: Fewer residuals than parameters, or no convergence.
    """
    with blas_threads(threads):
        return _fit(evaluate, keys, x0, alias_jacobian, alias_keys, max_evaluations, noise_known, bounds, loss,
                    final)


def _fit(evaluate, keys, x0, alias_jacobian, alias_keys, max_evaluations, noise_known, bounds, loss,
         final=None) -> FitResult:
    keys = tuple(keys)
    n = len(keys)
    scales = np.array([unit_scale(k) for k in keys])
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    cached = _Cached(evaluate)
    start = time.perf_counter()
    m = _check_start(cached, x0, keys, scales, loss)
    solution = _solve(cached, x0, scales, bounds, loss, max_evaluations)
    closed = None
    if final is not None and solution.success and np.all(np.isfinite(solution.x)):
        closed = final(solution.x)
    residuals, jacobian = cached(solution.x) if closed is None else closed
    elapsed = time.perf_counter() - start
    if solution.status == 0:
        failed = (f" ({cached.failed} of them at points the model cannot be evaluated at, the last: {cached.reason})"
                  if cached.failed else "")
        raise SolverError(
            f"least squares on {', '.join(keys)} did not converge within its budget of {max_evaluations} "
            f"evaluations{failed}"
        )
    if not solution.success or not np.all(np.isfinite(solution.x)):
        raise SolverError(
            f"least squares on {', '.join(keys)} did not converge: {solution.message}"
        )
    if is_large(jacobian):
        singular = np.linalg.svd(triangular_factor(jacobian, scales), compute_uv=False)
    else:
        singular = np.linalg.svd(jacobian * scales, compute_uv=False)
    if singular[-1] <= singular[0] / RANK_DEFICIENT_CONDITION:
        _raise_rank_deficient(jacobian, keys)
    if cached.failed:
        _refuse_stall(cached, solution, residuals, jacobian, keys, scales, loss)
    covariance = _covariance(jacobian, residuals, noise_known, loss)
    std_si = np.sqrt(np.diag(covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(std_si, std_si)
    warnings = _correlation_warnings(correlation, keys)
    aliases: dict[str, dict[str, float]] = {}
    if alias_jacobian is not None and alias_keys:
        aliases = _aliases(jacobian, alias_jacobian(solution.x), keys, tuple(alias_keys), singular[0], warnings)
    chi_square = float(residuals @ residuals)
    test = chi_square_test(chi_square, m - n)
    if noise_known:
        warnings += _misfit_warnings(test, m)
    on_bound = _on_bound(solution.x, keys, scales, bounds, warnings)
    return FitResult(
        keys=keys,
        estimates={k: float(v / s) for k, v, s in zip(keys, solution.x, scales)},
        solution_si=np.array(solution.x, dtype=float),
        std={k: float(v / s) for k, v, s in zip(keys, std_si, scales)},
        covariance=covariance,
        correlation=correlation,
        singular_values=singular,
        condition_number=float(singular[0] / singular[-1]),
        residuals=residuals.copy(),
        residual_rms=float(math.sqrt(residuals @ residuals / m)),
        jacobian=jacobian.copy(),
        n_observations=m,
        evaluations=int(solution.nfev),
        time_s=elapsed,
        success=bool(solution.success),
        message=str(solution.message),
        optimality=float(solution.optimality),
        warnings=tuple(warnings),
        aliases=aliases,
        noise_known=noise_known,
        chi_square=chi_square,
        chi_square_dof=m - n,
        chi_square_p=test.p_value,
        on_bound=tuple(on_bound),
        loss=loss,
        max_evaluations=max_evaluations,
    )


def _check_start(cached: _Cached, x0: np.ndarray, keys: tuple[str, ...], scales: np.ndarray, loss: str) -> int:
    """Refuse what no solver can fix before it runs; the number of residuals."""
    r0, j0 = cached(x0)
    m, n = r0.size, len(keys)
    if m <= n:
        raise SolverError(
            f"{m} residuals cannot identify {n} parameters ({', '.join(keys)}): more "
            "observations are needed"
        )
    for name, value in (("residuals", r0), ("Jacobian", j0)):
        bad = np.flatnonzero(~np.all(np.isfinite(np.reshape(value, (m, -1))), axis=1))
        if bad.size:
            raise SolverError(
                f"least squares on {', '.join(keys)}: the {name} are not finite at the start, at {bad.size} "
                f"of {m} rows, the first row {bad[0]}"
            )
    factor = gram_factor(j0)  # well separated columns: their singular values from n x n, to 1e-6
    if factor is not None:
        singular0 = np.linalg.svd(factor * scales, compute_uv=False)
    else:
        singular0 = np.linalg.svd(triangular_factor(j0, scales) if is_large(j0) else j0 * scales, compute_uv=False)
    if singular0[-1] <= singular0[0] / RANK_DEFICIENT_CONDITION:
        _raise_rank_deficient(j0, keys)
    if loss not in LOSSES:
        raise SolverError(f"loss {loss!r}; valid: {', '.join(LOSSES)}")
    return m


def _refuse_stall(cached: _Cached, solution, residuals: np.ndarray, jacobian: np.ndarray,
                  keys: tuple[str, ...], scales: np.ndarray, loss: str) -> None:
    """Raise :class:`~identification.errors.ModelDomainError` when a fit whose trial steps left the
    model's domain stopped at its edge: when a Gauss-Newton step from the solution (the keys on a
    bound held, a robust loss's weights at the solution) would still lower the cost by more than
    :data:`STALL_REDUCTION` and move a key by more than :data:`STALL_STEP` of its unit. At a
    minimum the gradient, so that step, is nil."""
    free = np.flatnonzero(np.asarray(solution.active_mask) == 0)
    if not free.size:
        return
    weighted_residuals, weighted_jacobian = robust_rows(residuals, jacobian[:, free], loss)
    factor = triangular_factor(weighted_jacobian, scales[free], column=weighted_residuals)
    k = free.size
    explained = factor[:k, k]
    reduction = float(explained @ explained) / max(float(explained @ explained + factor[k, k] ** 2), 1e-300)
    step = -scipy.linalg.solve_triangular(factor[:k, :k], explained)  # regular: the rank is checked
    if reduction <= STALL_REDUCTION or not np.max(np.abs(step)) > STALL_STEP:
        return
    moved = ", ".join(f"{keys[free[i]]} by {step[i]:+.4g}" for i in np.argsort(-np.abs(step))[:3])
    raise ModelDomainError(
        f"least squares on {', '.join(keys)} stopped where the model cannot be evaluated, not at a minimum: "
        f"{cached.failed} of its {solution.nfev} evaluations failed (the last: {cached.reason}), and a "
        f"Gauss-Newton step from where it stopped would still lower the cost by {100.0 * reduction:.3g} % "
        f"({moved}); start nearer the solution or bound the keys"
    )


def _solve(cached: _Cached, x0: np.ndarray, scales: np.ndarray, bounds, loss: str, max_evaluations: int):
    """scipy's least squares: Levenberg-Marquardt, or the trust region with bounds or a robust loss."""
    n = x0.size
    options = {"method": "lm"}
    if bounds is not None or loss != "linear":
        lower = np.full(n, -np.inf) if bounds is None else np.asarray(bounds[0], dtype=float)
        upper = np.full(n, np.inf) if bounds is None else np.asarray(bounds[1], dtype=float)
        options = {"method": "trf", "bounds": (lower, upper), "loss": loss, "f_scale": 1.0}
        x0 = np.clip(x0, lower, upper)
    problem = cached
    if options["method"] == "lm" and _reduces(cached(x0)[1]):
        problem = _Reduced(cached)
    return least_squares(
        problem.residuals, x0, jac=problem.jacobian, x_scale=scales,
        max_nfev=max_evaluations, **CRITERIA, **options,
    )


def _reduces(jacobian: np.ndarray) -> bool:
    """Whether the solver sees the problem on n + 1 rows (:class:`_Reduced`): a large Jacobian, which
    it would copy, or one whose QR (MINPACK's, every iteration) costs more than ``J^T J`` does."""
    m, n = jacobian.shape
    return is_large(jacobian) or m * n * n >= REDUCED_ROWS_WORK


def robust_rows(residuals: np.ndarray, jacobian: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (m,) and Jacobian rows (m, n) weighed as a robust loss weighs them at a point,
    by ``sqrt rho'(r^2)`` (iteratively reweighted least squares); as they are for "linear"."""
    if loss == "linear":
        return residuals, jacobian
    z = residuals**2
    weight = np.sqrt(1.0 / np.sqrt(1.0 + z) if loss == "soft_l1" else np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(z)))
    return residuals * weight, jacobian * weight[:, None]


def _covariance(jacobian: np.ndarray, residuals: np.ndarray, noise_known: bool, loss: str) -> np.ndarray:
    """The estimates' covariance, SI; a robust loss weighs the rows as it did at the solution (the
    Gauss-Newton information with its weights, the variance from the weighted residuals)."""
    weighted_residuals, weighted_jacobian = robust_rows(residuals, jacobian, loss)
    return least_squares_covariance(
        weighted_jacobian, residuals=None if noise_known else weighted_residuals
    )


def _correlation_warnings(correlation: np.ndarray, keys: tuple[str, ...]) -> list[str]:
    # the pairs above the diagonal, row by row (a NaN correlation is not strong)
    strong = np.argwhere(np.triu(np.abs(correlation) > STRONG_CORRELATION, 1)).tolist()
    return [
        f"{keys[a]} and {keys[b]} are strongly correlated ({correlation[a, b]:+.3f}): "
        "the data barely separates them"
        for a, b in strong
    ]


def _aliases(jacobian: np.ndarray, ju: np.ndarray, keys: tuple[str, ...], alias_keys: tuple[str, ...],
             largest_singular: float, warnings: list[str]) -> dict[str, dict[str, float]]:
    """How each key left out would leak into the estimates; a warning for one that cannot be told apart."""
    aliases: dict[str, dict[str, float]] = {}
    leak, *_ = np.linalg.lstsq(jacobian, ju, rcond=None)
    unexplained = ju - jacobian @ leak
    for col, key in enumerate(alias_keys):
        shift = {
            k: float(leak[row, col] * unit_scale(key) / unit_scale(k))
            for row, k in enumerate(keys)
        }
        aliases[key] = {k: v for k, v in shift.items() if abs(v) > 1e-9}
        norm = float(np.linalg.norm(ju[:, col]))
        if norm * unit_scale(key) < 1e-9 * largest_singular:
            warnings.append(
                f"{key} has no first-order effect on these data (it cancels out); it is "
                "neither identified nor a bias here"
            )
        elif np.linalg.norm(unexplained[:, col]) < 1e-6 * norm:
            moved = ", ".join(f"{k} by {v:+.4g}" for k, v in aliases[key].items())
            warnings.append(
                f"{key} cannot be separated from the identified parameters: 1 unit of it "
                f"moves {moved or 'nothing'}"
            )
    return aliases


def _misfit_warnings(test, m: int) -> list[str]:
    """What the chi-square test of residuals in noise units says, in words."""
    if test.too_large:
        return [
            f"misfit: the residuals do not fit the stated noise (chi-square {test.statistic:.4g} for "
            f"{test.dof} degrees of freedom, p = {test.p_value:.2g}; rms {math.sqrt(test.statistic / m):.3g} "
            "times the noise): a wrong set-up value (frame, point, plane, target) or data that "
            "do not belong together"
        ]
    if test.too_small:
        return [
            f"the residuals are smaller than the stated noise (chi-square {test.statistic:.4g} for "
            f"{test.dof} degrees of freedom, p = {test.p_value:.4g}): the stated noise is too large, so the "
            "std are pessimistic"
        ]
    return []


def _on_bound(x: np.ndarray, keys: tuple[str, ...], scales: np.ndarray, bounds, warnings: list[str]) -> list[str]:
    """The keys whose estimate ends on a bound, each with a warning."""
    on_bound = []
    if bounds is not None:
        for k, key in enumerate(keys):
            for side, limit in (("lower", bounds[0][k]), ("upper", bounds[1][k])):
                if math.isfinite(limit) and abs(x[k] - limit) <= 1e-9 * max(1.0, abs(limit)) + 1e-12:
                    on_bound.append(key)
                    warnings.append(
                        f"{key} ends on its {side} bound {limit / scales[k]:.6g}: the data pull it "
                        "further; its std is not meaningful"
                    )
    return on_bound


def _raise_rank_deficient(jacobian: np.ndarray, keys: Sequence[str]) -> None:
    report = analyse_observability(jacobian, keys)
    if report.separable:
        # dependent to the condition limit but not to the column test: name the weakest direction
        scales = np.array([unit_scale(k) for k in keys])
        scaled = triangular_factor(jacobian, scales) if is_large(jacobian) else jacobian * scales
        _, singular, vt = np.linalg.svd(scaled, full_matrices=False)
        raise SolverError(
            "rank-deficient identification: the data cannot separate "
            f"{_combination(vt[-1], keys)} (condition number "
            f"{singular[0] / max(singular[-1], 1e-300):.3g})"
        )
    raise UnobservableError(f"rank-deficient identification: {report.message()}", report)


@runtime_checkable
class FitProblem(Protocol):
    """The stage protocol: what :func:`fit_problem` needs of a problem.

    A problem names the keys it identifies and evaluates its residuals and their Jacobian at
    the identified values ``x`` (SI), by its own keys or by other keys of its kinematics (for
    the alias analysis). The generic :class:`~identification.project.problem.CalibrationProblem`
    follows it, and so do the stages of the clients' procedures.

    Attributes:
        keys: The identified keys, in the order of ``x``.
        kinematics: The robot the residuals are computed on (its parameter set bounds the
            keys that ``evaluate`` accepts).
    """

    keys: tuple[str, ...]

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (m,) and their Jacobian (m, len(keys)) at ``x``; keys default to ``self.keys``."""
        ...


def fit_problem(
    problem: FitProblem,
    x0: Sequence[float] | None = None,
    alias_keys: Sequence[str] = (),
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> FitResult:
    """Fit a stage problem: an object with ``keys`` and ``evaluate(x, keys=None)``.

    Args:
        problem: The stage (:class:`PlaneStage`, :class:`EdgeStage`, ...).
        x0: Start in SI (default: zeros).
        alias_keys: Parameters left out whose leak into the estimates is reported; keys the
            problem identifies or its kinematics lacks are skipped.
        evaluate: Residual function to use instead of ``problem.evaluate`` (e.g. one that
            reports progress); the alias Jacobian still comes from ``problem.evaluate``.
    """
    kinematics = getattr(problem, "kinematics", None)
    parameters = kinematics.parameters if kinematics is not None else None
    alias_keys = tuple(
        k for k in alias_keys if k not in problem.keys and (parameters is None or k in parameters)
    )
    return fit(
        evaluate or problem.evaluate, problem.keys, x0,
        alias_jacobian=(lambda x: problem.evaluate(x, alias_keys)[1]) if alias_keys else None,
        alias_keys=alias_keys,
    )
