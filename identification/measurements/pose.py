"""``pose``: a frame's placement measured in the world (camera, motion capture marker).

    r = [ o - o_measured ;  log3(R_measured^T R) ]        (3 rows m, 3 rows rad)

with the measured rotation ``R_measured = Rz(yaw) Ry(pitch) Rx(roll)``. A world rotation
``dw`` of the frame changes the orientation residual by ``Jlog3(E) R^T dw``, ``E = R_m^T R``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin

from identification.measurements.measurement import Measurement, Residual, RowDrawing

__all__ = ["PoseMeasurement"]


class PoseMeasurement(Measurement):
    """A camera or marker reading of a frame's position and orientation.

    Args:
        name: The measurement set's name.
        frame: The measured frame.
        noise_mm: Known std of each position coordinate, in mm, or None.
        noise_deg: Known std of each orientation component, in deg, or None.
    """

    kind = "pose"
    columns = ("x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg")
    units = ("mm", "mm", "mm", "deg", "deg", "deg")

    def residuals(self, frames, observed) -> Residual:
        size = len(frames)
        angle = np.empty((size, 3))
        jlog = np.empty((size, 3, 3))
        for k in range(size):
            measured = pin.rpy.rpyToMatrix(*map(float, observed[k, 3:6]))
            error = measured.T @ frames.rotation[k]
            angle[k] = pin.log3(error)
            jlog[k] = pin.Jlog3(error) @ frames.rotation[k].T
        value = np.concatenate([frames.position - observed[:, :3], angle], axis=1)
        dp = np.concatenate([frames.d_position_d_parameters, jlog @ frames.d_rotation_d_parameters], axis=1)
        da = np.concatenate([frames.d_position_d_actuated, jlog @ frames.d_rotation_d_actuated], axis=1)
        return Residual(value, dp, da, frames.position.copy(), frames.position.copy())

    def drawing(self, frames, observed, offset: float = 0.0) -> RowDrawing:
        """The position as for every kind, with the modelled and the read orientations."""
        drawn = super().drawing(frames, observed, offset)
        measured = np.array([pin.rpy.rpyToMatrix(*map(float, rpy)) for rpy in observed[:, 3:6]]).reshape(-1, 3, 3)
        return replace(drawn, predicted_rotation=frames.rotation.copy(), measured_rotation=measured)

    def reading(self, kinematics, observed=None) -> np.ndarray:
        frame = self.frame_at_last_solve(kinematics, ())
        return np.concatenate([frame.position[0], pin.rpy.matrixToRpy(frame.rotation[0])])

    def exact_values(self, frames) -> np.ndarray:
        """The position and the rpy angles of the frame at each row (the file's columns), SI."""
        return np.array([[*p, *pin.rpy.matrixToRpy(r)] for p, r in zip(frames.position, frames.rotation)])

    def with_noise(self, exact: np.ndarray, unit_noise: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """The angles as rpy of the noisy rotation ``R exp3(w)``: the residual is ``log3(R_m^T R)``."""
        noise = unit_noise * sigma
        observed = exact + noise
        for k in range(len(observed)):
            rotation = pin.rpy.rpyToMatrix(*exact[k, 3:6]) @ pin.exp3(noise[k, 3:6])
            observed[k, 3:6] = pin.rpy.matrixToRpy(rotation)
        return observed
