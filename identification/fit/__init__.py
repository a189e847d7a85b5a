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

__all__ = [
    "Combination",
    "FitProblem",
    "FitResult",
    "LOSSES",
    "ObservabilityReport",
    "analyse_observability",
    "fit",
    "fit_problem",
]
