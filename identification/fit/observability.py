"""What the data can separate: every unobservable combination at once, and the keys to drop.

The Jacobian's columns are scaled to one unit of their keys (one mm, one degree). Walking the
keys in the order they were listed, a key is *dropped* when its column lies in the span of the
columns kept before it (relative distance below ``tolerance``): the data cannot tell it from a
combination of those keys. That is a column-pivoted QR with the pivots fixed by the user's order,
as base-parameter methods do; each dropped key gives one direction of the null space,

    e_k - sum_j a_kj e_j,

in words: "1 unit of k moves the kept keys j by a_kj units", which is also where an error of k
goes when k is not identified (absorbed by the kept keys).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from delta_pin.calibration_parameters import unit_scale
from identification.fit.blas import blas_threads
from identification.fit.large_jacobians import triangular_factor

__all__ = ["Combination", "ObservabilityReport", "analyse_observability", "separable_keys"]

#: Relative distance of a column to the span of the earlier ones below which it is dependent.
DEPENDENCE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Combination:
    """A key the data cannot separate from keys listed before it.

    Attributes:
        key: The dropped key.
        absorbed_by: ``{kept key: units of it that one unit of key is equivalent to}``;
            empty when the key has no effect on the data at all.
    """

    key: str
    absorbed_by: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        """The combination in words."""
        if not self.absorbed_by:
            return f"{self.key} has no effect on these data"
        terms = " ".join(
            f"{value:+.4g} {key}"
            for key, value in sorted(self.absorbed_by.items(), key=lambda kv: -abs(kv[1]))
        )
        return f"{self.key} cannot be separated from {terms}"

    def absorbed_text(self) -> str:
        """``key absorbed by k1, k2`` (or ``key has no effect``)."""
        if not self.absorbed_by:
            return f"{self.key} (no effect on these data)"
        return f"{self.key} absorbed by {', '.join(self.absorbed_by)}"


@dataclass(frozen=True)
class ObservabilityReport:
    """The separable keys of a Jacobian and the combinations it cannot see.

    Attributes:
        keys: All keys, in the order given.
        kept: The largest separable set, in that order.
        dropped: One :class:`Combination` per null direction.
        singular_values: Singular values of the unit-scaled Jacobian.
        condition_number: Largest over smallest singular value (inf when rank deficient).
    """

    keys: tuple[str, ...]
    kept: tuple[str, ...]
    dropped: tuple[Combination, ...]
    singular_values: np.ndarray
    condition_number: float

    @property
    def separable(self) -> bool:
        """Whether every key can be identified."""
        return not self.dropped

    @property
    def null_space(self) -> np.ndarray:
        """(n, k) null directions in key units, one column per dropped key."""
        out = np.zeros((len(self.keys), len(self.dropped)))
        for col, combination in enumerate(self.dropped):
            out[self.keys.index(combination.key), col] = 1.0
            for key, value in combination.absorbed_by.items():
                out[self.keys.index(key), col] = -value
        return out

    def message(self) -> str:
        """One line naming every unobservable combination and the keys to drop."""
        combos = "; ".join(c.describe() for c in self.dropped)
        return (
            f"the data cannot separate {len(self.dropped)} combination(s): {combos}; "
            f"drop {', '.join(c.key for c in self.dropped)} (or use --drop-unobservable)"
        )


def analyse_observability(
    jacobian: np.ndarray, keys: Sequence[str], tolerance: float = DEPENDENCE_TOLERANCE,
    walked: Sequence[str] | None = None,
) -> ObservabilityReport:
    """Separate the keys of a Jacobian (SI columns) into kept and dropped, in key order.

    Args:
        jacobian: (m, n) derivatives of the weighted residuals by the keys, SI.
        keys: The keys of the columns (their suffix gives the unit).
        tolerance: Relative distance below which a column counts as dependent.
        walked: The keys :func:`separable_keys` kept on this Jacobian with this tolerance, when
            already known: the walk is not repeated.
    """
    keys = tuple(keys)
    known = None if walked is None else {keys.index(k) for k in walked}
    with blas_threads(1):  # small factorisations: threads cost more than they save
        scaled = _scaled(jacobian, keys)
        kept, dropped = _walk(scaled, keys, tolerance, combinations=True, known=known)
        singular = np.linalg.svd(scaled, compute_uv=False) if scaled.size else np.zeros(0)
    condition = float(singular[0] / singular[-1]) if singular.size and singular[-1] > 0 else float("inf")
    return ObservabilityReport(
        keys=keys,
        kept=tuple(keys[k] for k in kept),
        dropped=tuple(dropped),
        singular_values=singular,
        condition_number=condition if not dropped else float("inf"),
    )


def separable_keys(jacobian: np.ndarray, keys: Sequence[str], tolerance: float = DEPENDENCE_TOLERANCE) -> tuple[str, ...]:
    """The keys :func:`analyse_observability` keeps, without the combinations or the singular values
    (a check whether the kept set moved costs the walk alone).

    Args:
        jacobian: (m, n) derivatives of the weighted residuals by the keys, SI.
        keys: The keys of the columns (their suffix gives the unit).
        tolerance: Relative distance below which a column counts as dependent.
    """
    keys = tuple(keys)
    with blas_threads(1):
        kept, _ = _walk(_scaled(jacobian, keys), keys, tolerance, combinations=False)
    return tuple(keys[k] for k in kept)


def _scaled(jacobian: np.ndarray, keys: tuple[str, ...]) -> np.ndarray:
    """The Jacobian's columns per unit of their keys, through its triangular factor when it has more
    rows than columns: the same norms, spans, coefficients and singular values, on n rows (the walk,
    its QR and the singular values then cost one QR of the Jacobian, with no copy of a large one)."""
    scales = np.array([unit_scale(k) for k in keys])
    jacobian = np.asarray(jacobian, dtype=float)
    return triangular_factor(jacobian, scales) if jacobian.shape[0] > jacobian.shape[1] else jacobian * scales


def _walk(scaled: np.ndarray, keys: tuple[str, ...], tolerance: float, combinations: bool,
          known: set[int] | None = None) -> tuple[list[int], list[Combination]]:
    """The kept columns' indices and the dropped keys, in key order (each dropped key's
    combination found by least squares on the columns kept before it when ``combinations``);
    ``known``: the kept columns of an earlier walk of the same columns, taken as they are."""
    norms = np.linalg.norm(scaled, axis=0)
    largest = float(norms.max()) if norms.size else 0.0
    live = [k for k in range(len(keys)) if not (norms[k] <= tolerance * largest or norms[k] == 0.0)]
    factor = None
    if known is not None:
        kept = [k for k in live if k in known]
    else:
        found = _kept_by_one_factorisation(scaled, norms, live, tolerance)
        if found is None:
            kept = _kept_one_by_one(scaled, norms, live, tolerance)
        else:
            kept, factor = found
    chosen = set(kept)
    dependent = [k for k in live if k not in chosen]
    dropped = {k: Combination(keys[k]) for k in range(len(keys)) if k not in chosen}
    if combinations and dependent:
        # the least squares on the first m kept columns, for every dropped key at once: one QR of
        # the kept columns (in order, so its first m columns span the first m kept ones), then
        # one triangular solve of all the right-hand sides, each cut to its first m rows (the
        # rows below are zero, so are their unknowns: the upper m x m block solves alone)
        from scipy.linalg import solve_triangular

        q, r, projections, before = factor if factor is not None else _projections(scaled, kept, dependent)
        coefficients = solve_triangular(r, projections)
        for k, m, column in zip(dependent, before, coefficients.T):
            column = column[:m]
            threshold = 1e-6 * np.abs(column).max()
            dropped[k] = Combination(keys[k], {keys[j]: float(c) for j, c in zip(kept, column) if abs(c) > threshold})
    return kept, [dropped[k] for k in sorted(dropped)]


def _projections(scaled: np.ndarray, kept: list[int], dependent: list[int]) -> tuple[np.ndarray, ...]:
    """The reduced QR of the kept columns, the dependent columns' components on its basis cut to
    the kept columns before each (zero below), and how many those are."""
    q, r = np.linalg.qr(scaled[:, kept])
    before = np.searchsorted(kept, dependent)
    projections = q.T @ scaled[:, dependent]
    projections[np.arange(len(kept))[:, None] >= before] = 0.0
    return q, r, projections, before


def _kept_by_one_factorisation(scaled: np.ndarray, norms: np.ndarray, live: list[int],
                               tolerance: float) -> tuple[list[int], tuple[np.ndarray, ...] | None] | None:
    """The walk's kept columns from QR factorisations, or None when they cannot tell.

    A column's distance to the span of every column before it (the diagonal of R, of the columns
    in order) is at most its distance to the span of the kept ones before it, so a column above
    the tolerance there is kept by the walk, and the walk drops only columns at or below it. Those
    candidates are then measured against the kept columns before each, on the QR of the kept
    columns (the factor the combinations need): if every one lies within the tolerance, the walk,
    dropping each in turn, keeps exactly the others; if one does not (a dropped column's own
    direction had hidden a later one), None, and the walk runs column by column.
    """
    if not live:
        return [], None
    columns = scaled[:, live]
    diagonal = np.zeros(len(live))
    r = np.linalg.qr(columns, mode="r")
    square = min(r.shape)
    diagonal[:square] = np.abs(np.diagonal(r))
    candidate = diagonal <= tolerance * norms[live]
    kept = [k for k, c in zip(live, candidate) if not c]
    dependent = [k for k, c in zip(live, candidate) if c]
    if not dependent:
        return kept, None
    q, r, projections, before = factor = _projections(scaled, kept, dependent)
    distance = np.linalg.norm(scaled[:, dependent] - q @ projections, axis=0) / norms[dependent]
    if not (distance <= tolerance).all():
        return None
    return kept, factor


def _kept_one_by_one(scaled: np.ndarray, norms: np.ndarray, live: list[int], tolerance: float) -> list[int]:
    """The walk itself: each column against the orthonormal basis of the columns kept before it
    (Gram-Schmidt twice: orthogonal to rounding)."""
    rows = np.zeros((len(live), scaled.shape[0]))
    kept: list[int] = []
    for k in live:
        v = scaled[:, k] / norms[k]
        basis = rows[:len(kept)]
        for _ in range(2):
            v = v - (basis @ v) @ basis
        distance = float(np.linalg.norm(v))
        if distance > tolerance:
            rows[len(kept)] = v / distance
            kept.append(k)
    return kept
