"""Noise added to simulated readings: the paper's uniform +-a or Gaussian, and the sensor as
specified (Keyence LB-12: linearity 0.5 %, resolution 2 um) on a plane of imperfect surface.

A distance reading of the true distance ``t`` at the spot ``s`` (on the plane) is

    reading = Q((1 + g) t + h(s) + e)

* ``e``, the zero-mean noise of each reading (``amplitude``, ``kind``): std ``a / sqrt(3)``
  (uniform +-a) or ``a`` (Gaussian);
* ``g``, the sensor's gain error, drawn once per sensor (per campaign) uniformly in
  ``+-linearity``: the error ``g t`` stays within the specified percentage of the reading at
  every reading, and it is a bias of the whole campaign, not noise (std of ``g``:
  ``linearity / sqrt(3)``);
* ``h(s)``, the surface state of the plane: a random height field drawn once per campaign,
  zero mean, std ``surface``, Gaussian correlation ``exp(-|r|^2 / (2 l^2))`` at lag ``r``
  (``l = surface_length``), so the readings of one visit share it and do not average it out;
* ``Q(x) = q round(x / q)``, the resolution ``q``: readings are multiples of ``q``; with noise
  well above ``q`` the rounding adds an error of std ``q / sqrt(12)``.

With ``linearity``, ``resolution`` and ``surface`` at 0 (the defaults) a reading is ``t + e``,
and no random number is drawn for the other terms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from identification.errors import InvalidValueError

__all__ = [
    "LB12_LINEARITY",
    "LB12_RESOLUTION",
    "NOISE_KINDS",
    "NoiseModel",
    "SensorState",
    "SurfaceState",
]

NOISE_KINDS = ("gaussian", "uniform")
#: The Keyence LB-12's linearity, a fraction of the reading (the paper's section 7a).
LB12_LINEARITY = 0.005
#: The Keyence LB-12's resolution, in [m].
LB12_RESOLUTION = 2e-6
#: Cosine modes of a drawn surface state: enough for its correlation to follow the Gaussian law.
SURFACE_MODES = 64


def _check(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise InvalidValueError(name, value, "must be finite and >= 0")
    return value


@dataclass(frozen=True)
class SurfaceState:
    """One drawn height field of the plane: ``h(s) = sum_j c_j cos(k_j . s + phi_j)``.

    Attributes:
        amplitudes: ``c_j``, in [m] (all equal to ``std sqrt(2 / n)``).
        wave_vectors: ``k_j``, (n, 2) in [rad/m], drawn from ``N(0, I / l^2)``.
        phases: ``phi_j``, in [rad], uniform.
    """

    amplitudes: np.ndarray
    wave_vectors: np.ndarray
    phases: np.ndarray

    def height(self, spot_xy: Sequence[float]) -> float:
        """Height of the surface above the nominal plane at a point ``(x, y)`` [m], in [m]."""
        return float(self.amplitudes @ np.cos(self.wave_vectors @ np.asarray(spot_xy, dtype=float) + self.phases))


@dataclass(frozen=True)
class SensorState:
    """The systematic terms drawn for one campaign: the sensor's gain error and the surface.

    Attributes:
        noise: The model the state was drawn from (its random and rounding terms).
        gain: Gain error ``g`` of this sensor (dimensionless).
        surface: The plane's surface state, or None for a perfect plane.
    """

    noise: NoiseModel
    gain: float = 0.0
    surface: SurfaceState | None = None

    def read(
        self, rng: np.random.Generator, distance: float, count: int, spot_xy: Sequence[float] | None = None
    ) -> np.ndarray:
        """``count`` readings of the true distance [m] with the spot at ``spot_xy`` [m], in [m].

        Raises:
            InvalidValueError: A surface state and no spot.
        """
        value = distance * (1.0 + self.gain) if self.gain != 0.0 else distance
        if self.surface is not None:
            if spot_xy is None:
                raise InvalidValueError("spot_xy", None, "a plane with a surface state needs the spot")
            value = value + self.surface.height(spot_xy)
        readings = value + self.noise.sample(rng, count)
        step = self.noise.resolution
        return step * np.round(readings / step) if step > 0.0 else readings


@dataclass(frozen=True)
class NoiseModel:
    """Noise of one kind of reading, and for distances the sensor's systematic terms.

    Attributes:
        amplitude: Half-width ``a`` of the uniform law, or the Gaussian's standard deviation,
            in SI units of the reading ([m] or [rad]).
        kind: "uniform" (the paper's +-a) or "gaussian".
        linearity: Bound of the sensor's gain error, a fraction of the reading (0.005 for the
            LB-12); distances only.
        resolution: Quantisation step of the readings, in [m] (2e-6 for the LB-12).
        surface: Standard deviation of the plane's surface-state height, in [m].
        surface_length: Correlation length of the surface state, in [m].

    Raises:
        InvalidValueError: An unknown kind, or a value negative or not finite.
    """

    amplitude: float = 0.0
    kind: str = "uniform"
    linearity: float = 0.0
    resolution: float = 0.0
    surface: float = 0.0
    surface_length: float = 5e-3

    def __post_init__(self) -> None:
        if self.kind not in NOISE_KINDS:
            raise InvalidValueError("kind", self.kind, f"valid: {', '.join(NOISE_KINDS)}")
        for name in ("amplitude", "linearity", "resolution", "surface", "surface_length"):
            object.__setattr__(self, name, _check(name, getattr(self, name)))
        if self.surface > 0.0 and self.surface_length == 0.0:
            raise InvalidValueError("surface_length", 0.0, "must be > 0 with a surface state")

    @classmethod
    def lb12(cls, amplitude: float = 0.0, kind: str = "uniform", surface: float = 0.0,
             surface_length: float = 5e-3) -> NoiseModel:
        """The Keyence LB-12 as specified (linearity 0.5 %, resolution 2 um), with a noise
        ``amplitude`` [m] and a surface state of std ``surface`` [m]."""
        return cls(amplitude, kind, LB12_LINEARITY, LB12_RESOLUTION, surface, surface_length)

    @property
    def std(self) -> float:
        """Standard deviation of the noise ``e`` of one reading: ``a / sqrt(3)`` for the uniform
        law, ``a`` for the Gaussian."""
        return self.amplitude / math.sqrt(3.0) if self.kind == "uniform" else self.amplitude

    @property
    def reading_std(self) -> float:
        """Scatter of repeated readings of one point: ``sqrt(std^2 + q^2 / 12)`` (the rounding as
        a uniform error, valid when the noise is well above the step ``q``)."""
        return math.sqrt(self.std**2 + self.resolution**2 / 12.0)

    @property
    def gain_std(self) -> float:
        """Standard deviation of the gain error over sensors: ``linearity / sqrt(3)``."""
        return self.linearity / math.sqrt(3.0)

    @property
    def systematic(self) -> bool:
        """Whether a campaign carries drawn systematic terms (gain error, surface state)."""
        return self.linearity > 0.0 or self.surface > 0.0

    def sample(self, rng: np.random.Generator, shape) -> np.ndarray:
        """Draw the noise ``e`` of the given shape (no systematic term, no rounding)."""
        if self.amplitude == 0.0:
            return np.zeros(shape)
        if self.kind == "uniform":
            return rng.uniform(-self.amplitude, self.amplitude, shape)
        return rng.normal(0.0, self.amplitude, shape)

    def realise(self, rng: np.random.Generator) -> SensorState:
        """Draw one campaign's gain error and surface state (nothing is drawn for a term at 0)."""
        gain = float(rng.uniform(-self.linearity, self.linearity)) if self.linearity > 0.0 else 0.0
        surface = None
        if self.surface > 0.0:
            surface = SurfaceState(
                amplitudes=np.full(SURFACE_MODES, self.surface * math.sqrt(2.0 / SURFACE_MODES)),
                wave_vectors=rng.normal(0.0, 1.0 / self.surface_length, (SURFACE_MODES, 2)),
                phases=rng.uniform(0.0, 2.0 * math.pi, SURFACE_MODES),
            )
        return SensorState(self, gain, surface)
