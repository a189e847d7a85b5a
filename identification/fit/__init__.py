"""The least-squares fit, its statistics and the observability analysis: what every problem is solved by."""

from identification.fit.least_squares import (
    LOSSES,
    FitProblem,
    FitResult,
    fit,
    fit_problem,
)
from identification.fit.observability import (
    Combination,
    ObservabilityReport,
    analyse_observability,
)
from identification.fit.statistics import (
    MISFIT_SIGNIFICANCE,
    ChiSquareTest,
    block_diagonal,
    chi_square_test,
    least_squares_covariance,
)

__all__ = [
    "ChiSquareTest",
    "Combination",
    "FitProblem",
    "FitResult",
    "LOSSES",
    "MISFIT_SIGNIFICANCE",
    "ObservabilityReport",
    "analyse_observability",
    "block_diagonal",
    "chi_square_test",
    "fit",
    "fit_problem",
    "least_squares_covariance",
]
