"""Stage 1: base tilt, base height and joint offsets from laser distances to the plane.

Each knot ``i`` is visited at several theta4 (the paper: theta4 and theta4 + pi), ``K`` readings
per visit with mean ``m_ik`` and standard deviation ``s_ik``. The visits of a knot are combined
with weights ``w_ik`` summing to one, by the paper's formula
``d_i = s_i1 s_i2 / (s_i1 + s_i2) (m_i1 / s_i1 + m_i2 / s_i2)`` (``w ~ 1/s``), by inverse variance
(``w ~ 1/s^2``), or not at all (each visit its own residual). The model combines the exact
predicted distances the same way, so the residual of knot ``i`` is

    r_i(p) = sum_k w_ik (t(theta_ik; p) - m_ik),    t = (h_P - o_z) / u_z

with ``o`` and ``u`` the laser origin and ray under the parameters ``p`` (exact, no first-order
shortcut). Sensor mounting errors are not identified: with both theta4 they cancel to first order.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from delta_pin.closed_chain import ClosedChainKinematics, RowError
from identification.delta4.laser import LaserSensor, plane_distances
from identification.errors import IdentificationError, InputFileError
from identification.fit.least_squares import FitResult, fit_problem

__all__ = [
    "COMBINE_MODES",
    "PLANE_KEYS",
    "PlaneStage",
    "PlaneVisitData",
    "check_plane_visits",
    "group_plane_readings",
]

PLANE_KEYS = ("delta_x_deg", "delta_y_deg", "d_z_mm", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg")
COMBINE_MODES = ("inverse-variance", "paper", "separate")


@dataclass(frozen=True)
class PlaneVisitData:
    """The readings of one knot at one theta4.

    Attributes:
        knot: Knot index.
        joints: Recorded joint angles of the visit (actuated readings, SI).
        mean: Mean distance, in [m].
        std: Sample standard deviation of the distances, in [m] (0 for one reading).
        count: Number of readings.
        row: 1-based data row of its first reading (``plane.csv`` row), for messages; 0 if
            unknown.
    """

    knot: int
    joints: np.ndarray
    mean: float
    std: float
    count: int
    row: int = 0


def group_plane_readings(knot: np.ndarray, joints: np.ndarray, distance: np.ndarray) -> list[PlaneVisitData]:
    """Group raw readings into visits: same knot and same recorded joint angles.

    Args:
        knot: (N,) knot index of each reading.
        joints: (N, n_act) recorded joint angles, SI.
        distance: (N,) distances, in [m].
    """
    knot = np.asarray(knot).reshape(-1)
    joints = np.asarray(joints, dtype=float).reshape(len(knot), -1)
    distance = np.asarray(distance, dtype=float).reshape(-1)
    if not len(knot):
        return []
    # one key per reading: the knot and the joints rounded to 1e-12 rad (+ 0.0 makes -0.0 equal 0.0)
    keys = np.column_stack([knot.astype(float), np.round(joints, 12) + 0.0])
    _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    # visits in knot order, then in the order their first reading appears
    order = np.lexsort((first, knot[first]))
    count = np.bincount(group, minlength=len(first))
    mean = np.bincount(group, weights=distance, minlength=len(first)) / count
    squares = np.bincount(group, weights=(distance - mean[group]) ** 2, minlength=len(first))
    with np.errstate(invalid="ignore", divide="ignore"):
        std = np.where(count > 1, np.sqrt(squares / (count - 1)), 0.0)
    return [
        PlaneVisitData(
            knot=int(knot[first[g]]),
            joints=joints[first[g]].copy(),
            mean=float(mean[g]),
            std=float(std[g]),
            count=int(count[g]),
            row=int(first[g]) + 1,
        )
        for g in order
    ]


def _weights(stds: np.ndarray, mode: str) -> np.ndarray:
    # below a nanometre a spread is round-off of identical readings, not a measured noise
    if mode == "separate" or stds.size == 1 or np.any(stds < 1e-9):
        return np.full(stds.size, 1.0 / stds.size)
    raw = 1.0 / stds if mode == "paper" else 1.0 / stds**2
    return raw / raw.sum()


class PlaneStage:
    """The stage-1 problem: inspect it, then :meth:`solve` it.

    Args:
        kinematics: The robot; its parameter set must hold ``keys`` and ``fixed``.
        visits: The grouped readings.
        plane_height: Height ``h_P`` of the plane in the world, in [m].
        keys: Parameters to identify (default: the paper's ``p1``).
        fixed: Known values of other parameters (SI), held during the fit.
        sensor: The sensor.
        combine: How the visits of a knot are combined: "paper", "inverse-variance" or
            "separate".
        source: The readings' file, named with the row when the robot cannot reach one.

    Raises:
        IdentificationError: An unknown combine mode (an input error, not a numerical one).
    """

    def __init__(
        self,
        kinematics: ClosedChainKinematics,
        visits: Sequence[PlaneVisitData],
        plane_height: float,
        keys: Sequence[str] = PLANE_KEYS,
        fixed: Mapping[str, float] | None = None,
        sensor: LaserSensor = LaserSensor(),
        combine: str = "paper",
        source: str = "",
    ) -> None:
        if combine not in COMBINE_MODES:
            raise IdentificationError(f"unknown combine mode {combine!r}; valid: {', '.join(COMBINE_MODES)}")
        self.kinematics = kinematics
        self.visits = tuple(visits)
        self.plane_height = float(plane_height)
        self.keys = tuple(keys)
        self.fixed = dict(fixed or {})
        self.sensor = sensor
        self.combine = combine
        self.source = source
        for key in (*self.keys, *self.fixed):
            kinematics.parameters[key]
        self.groups: list[tuple[np.ndarray, np.ndarray]] = []
        if combine == "separate":
            self.groups = [(np.array([i]), np.ones(1)) for i in range(len(self.visits))]
        else:
            by_knot: dict[int, list[int]] = {}
            for i, visit in enumerate(self.visits):
                by_knot.setdefault(visit.knot, []).append(i)
            for rows in by_knot.values():
                stds = np.array([self.visits[i].std for i in rows])
                self.groups.append((np.array(rows), _weights(stds, combine)))
        self.observed = np.array([
            sum(w * self.visits[i].mean for i, w in zip(rows, weights)) for rows, weights in self.groups
        ])

    @property
    def n_knots(self) -> int:
        """Number of distinct knots."""
        return len({visit.knot for visit in self.visits})

    def values(self, x: np.ndarray) -> dict[str, float]:
        """All parameter values (SI) for the identified values ``x`` (SI)."""
        return {**self.fixed, **dict(zip(self.keys, map(float, x)))}

    def predictions(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Modelled distance of every visit and its Jacobian by ``keys`` (default: the fit's)."""
        keys = self.keys if keys is None else tuple(keys)
        self.kinematics.set_parameters(self.values(x))
        values, jacobian, _, _, _ = self._readings(keys)
        return values, jacobian

    def rays(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Laser origins, hit points on the plane (V, 3) [m] and modelled distances (V,) [m]."""
        self.kinematics.set_parameters(self.values(x))
        values, _, _, origins, hits = self._readings(())
        return origins, hits, values

    def _readings(self, keys: Sequence[str]):
        joints = np.array([visit.joints for visit in self.visits]).reshape(len(self.visits), -1)
        try:
            return plane_distances(self.kinematics, self.sensor, self.plane_height, joints, keys)
        except RowError as err:
            visit = self.visits[err.row]
            raise InputFileError(
                self.source or "plane readings",
                f"knot {visit.knot}: the robot cannot take the recorded joint angles "
                f"({', '.join(f'{v:.6g}' for v in np.degrees(visit.joints))} deg): {err.cause}",
                row=visit.row or None,
            ) from err

    def noise_std(self, noise: float) -> np.ndarray:
        """Standard deviation of each residual ``r_i`` [m] for a stated reading noise [m].

        ``var r_i = noise^2 sum_k w_ik^2 / K_ik``: the weighted mean of the visits' means.
        """
        return np.array([
            noise * np.sqrt(sum(w**2 / self.visits[i].count for i, w in zip(rows, weights)))
            for rows, weights in self.groups
        ])

    def spread_chi_square(self, noise: float) -> tuple[float, int]:
        """The visits' spreads against a stated reading noise [m]: ``sum (K - 1) s^2 / noise^2``.

        Returns:
            The statistic and its degrees of freedom ``sum (K - 1)`` (chi-square distributed
            when the readings' noise is the stated one).
        """
        dof = sum(v.count - 1 for v in self.visits)
        return float(sum((v.count - 1) * v.std**2 for v in self.visits) / noise**2), int(dof)

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Residuals ``r_i`` (m) of the combined knots and their Jacobian."""
        values, jacobian = self.predictions(x, keys)
        r = np.array([weights @ values[rows] for rows, weights in self.groups]) - self.observed
        j = np.array([weights @ jacobian[rows] for rows, weights in self.groups])
        return r, j

    def solve(self, x0: Sequence[float] | None = None, alias_keys: Sequence[str] = ()) -> FitResult:
        """Identify ``keys``; report how ``alias_keys`` (left out) would leak into them.

        Raises:
            SolverError: Too few knots, rank deficiency or no convergence.
        """
        return fit_problem(self, x0, alias_keys)


def check_plane_visits(visits: Sequence[PlaneVisitData], n_parameters: int, source: str) -> None:
    """Refuse readings with too few knots to identify ``n_parameters``."""
    knots = len({v.knot for v in visits})
    if knots <= n_parameters:
        raise InputFileError(
            source,
            f"{knots} knots cannot identify {n_parameters} parameters "
            f"(at least {n_parameters + 1} needed)",
        )
