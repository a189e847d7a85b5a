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
from identification.fit.large_jacobians import is_large, triangular_factor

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
    scaled = _scaled(jacobian, keys)
    known = None if walked is None else {keys.index(k) for k in walked}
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
    kept, _ = _walk(_scaled(jacobian, keys), keys, tolerance, combinations=False)
    return tuple(keys[k] for k in kept)


def _scaled(jacobian: np.ndarray, keys: tuple[str, ...]) -> np.ndarray:
    """The Jacobian's columns per unit of their keys; a large one through its triangular factor:
    the same norms, spans, coefficients and singular values, without a copy of it."""
    scales = np.array([unit_scale(k) for k in keys])
    jacobian = np.asarray(jacobian, dtype=float)
    return triangular_factor(jacobian, scales) if is_large(jacobian) else jacobian * scales


def _walk(scaled: np.ndarray, keys: tuple[str, ...], tolerance: float, combinations: bool,
          known: set[int] | None = None) -> tuple[list[int], list[Combination]]:
    """The kept columns' indices and the dropped keys, in key order (each dropped key's
    combination found by least squares on the columns kept before it when ``combinations``);
    ``known``: the kept columns of an earlier walk of the same columns, taken as they are."""
    norms = np.linalg.norm(scaled, axis=0)
    largest = float(norms.max()) if norms.size else 0.0
    # the orthonormal basis of the kept columns, one row each (filled as they are kept)
    rows = np.zeros((len(keys), scaled.shape[0]))
    kept: list[int] = []
    dropped: list[Combination] = []
    combined: list[tuple[int, int, int]] = []  # (place in dropped, column, columns kept before it)
    for k, key in enumerate(keys):
        column = scaled[:, k]
        if norms[k] <= tolerance * largest or norms[k] == 0.0:
            dropped.append(Combination(key))
            continue
        if known is not None:
            if k in known:
                kept.append(k)
                continue
            if combinations:
                combined.append((len(dropped), k, len(kept)))
            dropped.append(Combination(key))
            continue
        v = column / norms[k]
        basis = rows[:len(kept)]
        for _ in range(2):  # Gram-Schmidt twice: orthogonal to rounding
            v = v - (basis @ v) @ basis
        distance = float(np.linalg.norm(v))
        if distance <= tolerance:
            if combinations:
                combined.append((len(dropped), k, len(kept)))
            dropped.append(Combination(key))
            continue
        rows[len(kept)] = v / distance
        kept.append(k)
    if combined:
        # the least squares on the first m kept columns, for every dropped key at once: one QR of
        # the kept columns (in order, so its first m columns span the first m kept ones), then a
        # triangular solve each (a least squares each cost a third of a full analysis on a UR10)
        from scipy.linalg import solve_triangular

        q, r = np.linalg.qr(scaled[:, kept])
        projections = q.T @ scaled[:, [k for _, k, _ in combined]]
        for (place, k, m), projection in zip(combined, projections.T):
            # one right-hand side each: a solve of several would call a BLAS that may start threads
            coefficients = solve_triangular(r[:m, :m], projection[:m])
            threshold = 1e-6 * np.abs(coefficients).max()
            absorbed = {keys[j]: float(c) for j, c in zip(kept, coefficients) if abs(c) > threshold}
            dropped[place] = Combination(keys[k], absorbed)
    return kept, dropped
