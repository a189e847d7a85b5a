"""Cramer-Rao bounds and observability indices of the two identification stages.

For readings ``y = f(p) + e`` with independent zero-mean errors of standard deviations
``sigma_i``, the covariance of any unbiased estimator is bounded below by

    C = (J^T W J)^-1,    W = diag(1 / sigma_i^2),    J = df/dp at the true parameters,

the Cramer-Rao bound for Gaussian errors, and the covariance of the best linear unbiased
(weighted least-squares) estimator for any law with these variances: it is what the stages'
least-squares fits reach to first order. ``J`` is the exact Jacobian of the *unweighted*
modelled readings, in SI; bounds are reported in the keys' units (mm, deg).

The observability indices (Nahvi and Hollerbach) are computed on the unit-scaled Jacobian
(columns per mm and per deg, rows unweighted): condition number ``s_max / s_min``, smallest
singular value, the product of the singular values (as its log and its n-th root) and the
noise amplification index ``s_min^2 / s_max`` (O5).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from delta_pin import ClosedChainKinematics, from_si, unit_scale
from identification.delta4.edge_stage import EDGE_KEYS
from identification.delta4.laser import LaserSensor, edge_residuals, plane_distances, rim_targets
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, PlaneVisitData
from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
from identification.delta4.protocols import DeltaCommandPlanner, plane_visits
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_edges
from identification.errors import IdentificationError
from identification.fit.statistics import least_squares_covariance

__all__ = [
    "Observability",
    "compensating_planner",
    "edge_stage_bound",
    "edge_stage_design",
    "observability",
    "plane_stage_bound",
    "plane_stage_design",
]


@dataclass(frozen=True)
class Observability:
    """Cramer-Rao bound and observability indices of one design.

    Attributes:
        keys: Parameter keys, in the Jacobian's column order.
        std: Bound on each parameter's standard deviation, in the key's unit (mm, deg).
        covariance: Bound on the covariance, SI (m, rad).
        correlation: Correlations implied by the bound.
        singular_values: Singular values of the unit-scaled Jacobian, largest first.
        condition_number: ``s_max / s_min`` (inf when rank deficient).
        smallest_singular_value: ``s_min`` (per mm or per deg).
        log_product: ``sum log s_i`` (O1 as a log).
        product_root: ``(prod s_i)^(1/n)``.
        noise_amplification: ``s_min^2 / s_max`` (O5).
        n_observations: Number of readings (rows of the Jacobian).
    """

    keys: tuple[str, ...]
    std: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    condition_number: float
    smallest_singular_value: float
    log_product: float
    product_root: float
    noise_amplification: float
    n_observations: int

    @property
    def worst(self) -> tuple[str, float]:
        """The key with the largest bound and that bound (key units)."""
        key = max(self.keys, key=lambda k: self.std[k])
        return key, self.std[key]

    def criterion(self, kind: str = "D") -> float:
        """Design criterion to minimise: "D" ``log det C``, "A" ``trace C`` (key units^2)."""
        scales = np.array([unit_scale(k) for k in self.keys])
        scaled = self.covariance / np.outer(scales, scales)
        if kind == "D":
            sign, logdet = np.linalg.slogdet(scaled)
            return float(logdet) if sign > 0 else math.inf
        if kind == "A":
            return float(np.trace(scaled))
        raise IdentificationError(f"design criterion {kind!r}; valid: A, D")


def observability(
    jacobian_si: np.ndarray, keys: Sequence[str], noise_std: float | np.ndarray
) -> Observability:
    """Bound and indices of a design from its reading Jacobian.

    Args:
        jacobian_si: (m, n) derivatives of the unweighted readings by the parameters, SI.
        keys: The n parameter keys.
        noise_std: Standard deviation of each reading's error, a scalar or (m,), in the
            readings' SI unit.

    Raises:
        IdentificationError: Shapes that do not match.
    """
    jacobian = np.asarray(jacobian_si, dtype=float)
    keys = tuple(keys)
    if jacobian.ndim != 2 or jacobian.shape[1] != len(keys):
        raise IdentificationError(
            f"jacobian must be (m, {len(keys)}) for keys {keys}, got shape {jacobian.shape}"
        )
    sigma = np.broadcast_to(np.asarray(noise_std, dtype=float), (jacobian.shape[0],))
    scales = np.array([unit_scale(k) for k in keys])
    scaled = jacobian * scales
    singular = np.linalg.svd(scaled, compute_uv=False)
    n = len(keys)
    # full column rank: fewer readings than keys is rank deficient whatever its singular values
    positive = bool(n) and jacobian.shape[0] >= n and singular[-1] > 1e-12 * singular[0]
    # Rows with zero error are weighted by a tiny sigma relative to the largest so that
    # a noise-free design gives a zero bound rather than a division by zero.
    top = float(sigma.max()) if sigma.size else 0.0
    if top == 0.0:
        covariance = np.zeros((n, n))
    elif positive:
        whitened = jacobian / np.maximum(sigma / top, 1e-12)[:, None]
        covariance = top**2 * least_squares_covariance(whitened)
    else:
        covariance = np.full((n, n), np.inf)
    std_si = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(std_si, std_si)
    correlation = np.where(np.isfinite(correlation), correlation, 0.0)
    np.fill_diagonal(correlation, 1.0)
    smin = float(singular[-1]) if n else 0.0
    smax = float(singular[0]) if n else 0.0
    log_product = float(np.sum(np.log(singular))) if positive else -math.inf
    return Observability(
        keys=keys,
        std={k: float(v / s) for k, v, s in zip(keys, std_si, scales)},
        covariance=covariance,
        correlation=correlation,
        singular_values=singular,
        condition_number=smax / smin if smin > 0.0 else math.inf,
        smallest_singular_value=smin,
        log_product=log_product,
        product_root=math.exp(log_product / n) if positive else 0.0,
        noise_amplification=smin**2 / smax if smax > 0.0 else 0.0,
        n_observations=int(jacobian.shape[0]),
    )


# ---- the robot models, one per thread (kinematics objects are stateful) -------------------

_LOCAL = threading.local()


def model_kinematics(setup: CampaignSetup) -> ClosedChainKinematics:
    """This thread's kinematics of the setup's robot with every calibration parameter.

    Built exactly as the fit builds it (:func:`campaign_robot`, so the laser frame sits at the
    set-up's ``sensor.offset_mm``, then :func:`calibration_kinematics`), so the bound and the plan
    describe the robot the fit identifies. The object is cached per thread and per (robot, base
    position, sensor offset): callers must set every parameter they rely on
    (:meth:`ClosedChainKinematics.set_parameters` zeroes the rest).
    """
    cache = getattr(_LOCAL, "kinematics", None)
    if cache is None:
        cache = _LOCAL.kinematics = {}
    key = (setup.robot, tuple(setup.base_position), tuple(setup.sensor_offset))
    if key not in cache:
        cache[key] = calibration_kinematics(campaign_robot(setup), setup)
    return cache[key]


def compensating_planner(setup: CampaignSetup, values_si: Mapping[str, float]) -> DeltaCommandPlanner:
    """The controller after stage 1: compensates the tilt, height and offsets of ``values_si``.

    Stage 2's sweep must be commanded this way, otherwise the spot misses the cylinders.
    """
    stage1 = {k: values_si.get(k, 0.0) for k in PLANE_KEYS}
    return campaign_planner(setup, None, from_si(stage1))


def nominal_planner(setup: CampaignSetup) -> DeltaCommandPlanner:
    """The nominal controller, which knows none of the errors."""
    return campaign_planner(setup, None)


# ---- stage 1 -------------------------------------------------------------------------------


def plane_stage_design(
    setup: CampaignSetup,
    truth_si: Mapping[str, float],
    noise_std: float,
    combine: str = "paper",
    knots: np.ndarray | None = None,
    keys: Sequence[str] = PLANE_KEYS,
    kinematics: ClosedChainKinematics | None = None,
    planner: DeltaCommandPlanner | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian (SI) of stage 1's combined knot readings and each row's error std [m].

    The readings of a visit average ``samples`` values of std ``noise_std``; a knot's visits
    are combined with the stage's weights (equal here, all visits having the same std), so
    the row ``i`` is ``sum_k w_ik dt_ik/dp`` with variance ``sum_k w_ik^2 noise_std^2 / K``.

    Args:
        kinematics: The robot with every calibration parameter, and ``planner`` its nominal
            controller, for a robot other than the set-up's (default: the set-up's).
    """
    if setup.grid is None:
        raise IdentificationError(f"{setup.source}: no [grid] section to plan stage 1")
    kinematics = model_kinematics(setup) if kinematics is None else kinematics
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    truth = {k: v for k, v in truth_si.items() if k in kinematics.parameters}
    kinematics.set_parameters(truth)
    samples = setup.grid.samples
    planned = plane_visits(setup.grid, nominal_planner(setup) if planner is None else planner,
                           setup.base_position[:2], knots)
    commands = np.array([visit.commands for visit in planned], dtype=float).reshape(len(planned), -1)
    distances = plane_distances(kinematics, sensor, setup.plane_height, commands, ())[0]
    visits = [PlaneVisitData(visit.knot, visit.commands, float(distance), 1.0, samples)
              for visit, distance in zip(planned, distances)]
    stage = PlaneStage(
        kinematics, visits, setup.plane_height, keys,
        {k: v for k, v in truth.items() if k not in keys}, sensor, combine,
    )
    _, jacobian = stage.evaluate(np.array([truth.get(k, 0.0) for k in keys]))
    sigma = np.array([
        math.sqrt(float(np.sum(weights**2))) * noise_std / math.sqrt(samples)
        for _, weights in stage.groups
    ])
    return jacobian, sigma


def plane_stage_bound(
    setup: CampaignSetup,
    truth_si: Mapping[str, float],
    noise: NoiseModel,
    combine: str = "paper",
    knots: np.ndarray | None = None,
) -> Observability:
    """Cramer-Rao bound of stage 1 (the six ``PLANE_KEYS``) for a grid or explicit knots.

    Args:
        setup: The campaign (plane, grid plan: samples and theta4).
        truth_si: The true parameters (SI); the bound is evaluated there.
        noise: Noise of one distance sample ([m]).
        combine: How a knot's theta4 visits are combined (:class:`PlaneStage`).
        knots: Explicit plate-centre targets (M, 3) in [m] instead of the grid.
    """
    jacobian, sigma = plane_stage_design(setup, truth_si, noise.std, combine, knots)
    return observability(jacobian, PLANE_KEYS, sigma)


# ---- stage 2 -------------------------------------------------------------------------------


def edge_stage_design(
    setup: CampaignSetup,
    truth_si: Mapping[str, float],
    keys: Sequence[str] = EDGE_KEYS,
    detections: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian (SI) of stage 2's rim residuals and each residual's sensitivity to the joints.

    The detections are simulated without noise under ``truth_si`` with the sweep commanded by
    the controller compensating the true stage-1 values; the residual ``j``'s error is
    ``dr_j/dtheta_{1..3} . e_theta``, so its std is ``|dr_j/dtheta_{1..3}|`` times the joint std.

    Args:
        detections: What the stage is fed of the detections: ``(cylinder index, joints)`` to
            ``(cylinder index, joints)`` (for example their averages), or None for all of them.
    """
    kinematics = model_kinematics(setup)
    truth = {k: v for k, v in truth_si.items() if k in kinematics.parameters}
    kinematics.set_parameters(truth)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    edges = simulate_edges(
        kinematics, setup, compensating_planner(setup, truth), np.random.default_rng(0), NoiseModel(), sensor
    )
    cylinder, joints = (edges.cylinder, edges.joints) if detections is None else detections(edges.cylinder, edges.joints)
    kinematics.set_parameters(truth)
    residual = edge_residuals(kinematics, sensor, rim_targets(setup.cylinders), cylinder, joints, keys)
    rows = residual.d_parameters.reshape(len(joints), -1)
    sensitivity = np.linalg.norm(residual.d_actuated.reshape(len(joints), -1)[:, :3], axis=1)
    return rows, sensitivity


def edge_stage_bound(
    setup: CampaignSetup, truth_si: Mapping[str, float], joint_noise: NoiseModel
) -> Observability:
    """Cramer-Rao bound of stage 2 (``d_x, d_y, delta_z``), stage 1's values known exactly.

    Args:
        setup: The campaign (cylinders, sweep plan).
        truth_si: The true parameters (SI).
        joint_noise: Noise on each of theta1..theta3 at a detection ([rad]).
    """
    jacobian, sensitivity = edge_stage_design(setup, truth_si)
    return observability(jacobian, EDGE_KEYS, sensitivity * joint_noise.std)


def with_grid(setup: CampaignSetup, **changes) -> CampaignSetup:
    """The setup with its grid plan changed (``knots``, ``size``, ``height``, ``theta4``, ...)."""
    if setup.grid is None:
        raise IdentificationError(f"{setup.source}: no [grid] section to change")
    return dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, **changes))
