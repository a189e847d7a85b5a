"""The least-squares fit, its statistics and the observability analysis: what every problem is solved by."""

import sys

from delta_pin._moved import export_lazily

#: Robust losses the solver offers (scipy's names); "linear" is plain least squares. Here, not in
#: :mod:`~identification.fit.least_squares`, so that the command line offers them without SciPy.
LOSSES = ("linear", "soft_l1", "huber")

#: Module -> the public names it gives this package, each imported when first used (a command's
#: ``--help`` loads neither Pinocchio nor SciPy).
_EXPORTS = {
    "identification.fit.least_squares": ("FitProblem", "FitResult", "fit", "fit_problem"),
    "identification.fit.observability": ("Combination", "ObservabilityReport", "analyse_observability", "separable_keys"),
    "identification.fit.statistics": (
        "MISFIT_SIGNIFICANCE", "ChiSquareTest", "block_diagonal", "chi_square_test", "least_squares_covariance",
    ),
}

export_lazily(__name__, _EXPORTS)


class _CallablePackage(type(sys.modules[__name__])):
    """This package, callable as the function :func:`~identification.fit.least_squares.fit`.

    ``identification.fit`` is both this package and, from the package above, the fit itself:
    one object, so that ``import identification.fit.observability`` and ``identification.fit(...)``
    both work whatever was imported first.
    """

    def __call__(self, *args, **kwargs):
        return self.fit(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage

__all__ = sorted({name for names in _EXPORTS.values() for name in names} | {"LOSSES"})
