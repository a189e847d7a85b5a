"""Stage 2: base x, y and yaw (optionally the offsets again) from cylinder edges.

Each detection ``j`` logs the joint angles at the instant the laser spot crossed the rim of
cylinder ``c_j`` (centre ``x_c``, radius ``rho``, top ``z_top``). Under the right parameters the
modelled spot ``s`` on the cylinder's top plane is on the rim, so the residual is

    r_j(p) = (|s_xy(theta_j; p) - x_c| - rho) / sigma_j

with the exact spot ``s = o + (z_top - o_z) / u_z u``. The noise is on the joint angles, so each
residual is scaled by ``sigma_j = |dr_j / dtheta|`` (the spot's sensitivity to the readings at the
nominal parameters), which makes the estimator efficient; the scale is relative (unit joint
noise) and the reported variance comes from the residuals.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from delta_pin.closed_chain import ClosedChainKinematics, RowError
from identification.delta4.laser import LaserSensor, edge_residuals, rim_targets
from identification.delta4.setup import Cylinder
from identification.errors import InputFileError, SolverError
from identification.fit.least_squares import FitResult, fit_problem

__all__ = ["EDGE_KEYS", "EDGE_KEYS_WITH_OFFSETS", "EdgeStage"]

EDGE_KEYS = ("d_x_mm", "d_y_mm", "delta_z_deg")
EDGE_KEYS_WITH_OFFSETS = (*EDGE_KEYS, "theta1_off_deg", "theta2_off_deg", "theta3_off_deg")


class EdgeStage:
    """The stage-2 problem: inspect it, then :meth:`solve` it.

    Args:
        kinematics: The robot; its parameter set must hold ``keys`` and ``fixed``.
        cylinder_index: (N,) cylinder of each detection.
        joints: (N, n_act) recorded joint angles at the detections, SI.
        cylinders: The cylinders of the set-up.
        keys: Parameters to identify (default: the paper's ``p2``).
        fixed: Known values of the other parameters (SI), e.g. stage 1's estimates.
        sensor: The sensor.
        noisy_joints: How many leading actuated readings carry the detection noise
            (the three motors); the residual scale uses them.
        source: The readings' file, named with the row when the robot cannot reach one.
    """

    def __init__(
        self,
        kinematics: ClosedChainKinematics,
        cylinder_index: Sequence[int],
        joints: np.ndarray,
        cylinders: Sequence[Cylinder],
        keys: Sequence[str] = EDGE_KEYS,
        fixed: Mapping[str, float] | None = None,
        sensor: LaserSensor = LaserSensor(),
        noisy_joints: int = 3,
        source: str = "",
    ) -> None:
        self.kinematics = kinematics
        self.cylinder_index = np.asarray(cylinder_index, dtype=int)
        self.joints = np.asarray(joints, dtype=float)
        self.cylinders = tuple(cylinders)
        self.keys = tuple(keys)
        self.fixed = dict(fixed or {})
        self.sensor = sensor
        self.noisy_joints = noisy_joints
        self.source = source
        for key in (*self.keys, *self.fixed):
            kinematics.parameters[key]
        if self.cylinder_index.size and (
            self.cylinder_index.min() < 0 or self.cylinder_index.max() >= len(self.cylinders)
        ):
            raise SolverError(
                f"edge readings name cylinder {int(self.cylinder_index.max())}; the set-up has "
                f"{len(self.cylinders)}"
            )
        self.scale = np.ones(self.cylinder_index.size)
        _, _, sensitivity = self._raw(np.zeros(len(self.keys)))
        norms = np.linalg.norm(sensitivity[:, :noisy_joints], axis=1)
        self.scale = np.where(norms > 0.0, norms, 1.0)

    def values(self, x: np.ndarray) -> dict[str, float]:
        """All parameter values (SI) for the identified values ``x`` (SI)."""
        return {**self.fixed, **dict(zip(self.keys, map(float, x)))}

    def _raw(self, x: np.ndarray, keys: Sequence[str] | None = None):
        keys = self.keys if keys is None else tuple(keys)
        self.kinematics.set_parameters(self.values(x))
        residual = self._residuals(keys)
        return residual.value[:, 0], residual.d_parameters[:, 0], residual.d_actuated[:, 0]

    def spots(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Laser origins and spots on the cylinder tops (N, 3) [m] under ``x``."""
        self.kinematics.set_parameters(self.values(x))
        residual = self._residuals(())
        return residual.origin, residual.hit

    def _residuals(self, keys: Sequence[str]):
        targets = rim_targets(self.cylinders)
        try:
            return edge_residuals(self.kinematics, self.sensor, targets, self.cylinder_index, self.joints, keys)
        except RowError as err:
            k = err.row
            raise InputFileError(
                self.source or "edge readings",
                f"cylinder {int(self.cylinder_index[k])}: the robot cannot take the recorded joint angles "
                f"({', '.join(f'{v:.6g}' for v in np.degrees(self.joints[k]))} deg): {err.cause}",
                row=k + 1,
            ) from err

    def evaluate(self, x: np.ndarray, keys: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scaled rim residuals and their Jacobian by ``keys`` (default: the fit's)."""
        r, jp, _ = self._raw(x, keys)
        return r / self.scale, jp / self.scale[:, None]

    def solve(self, x0: Sequence[float] | None = None, alias_keys: Sequence[str] = ()) -> FitResult:
        """Identify ``keys``; report how ``alias_keys`` (left out) would leak into them.

        Raises:
            SolverError: Too few detections, rank deficiency or no convergence.
        """
        return fit_problem(self, x0, alias_keys)
