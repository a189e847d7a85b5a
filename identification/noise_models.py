"""Noise added to simulated readings: the paper's uniform +-a, or Gaussian."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["NOISE_KINDS", "NoiseModel"]

NOISE_KINDS = ("gaussian", "uniform")


@dataclass(frozen=True)
class NoiseModel:
    """Zero-mean noise of one kind of reading.

    Attributes:
        amplitude: Half-width ``a`` of the uniform law, or the Gaussian's standard deviation,
            in SI units of the reading ([m] or [rad]).
        kind: "uniform" (the paper's +-a) or "gaussian".
    """

    amplitude: float = 0.0
    kind: str = "uniform"

    def __post_init__(self) -> None:
        if self.kind not in NOISE_KINDS:
            raise ValueError(f"noise kind {self.kind!r}; valid: {', '.join(NOISE_KINDS)}")
        if not (math.isfinite(self.amplitude) and self.amplitude >= 0.0):
            raise ValueError(f"noise amplitude must be finite and >= 0, got {self.amplitude}")

    @property
    def std(self) -> float:
        """Standard deviation of one sample: ``a / sqrt(3)`` for the uniform law."""
        return self.amplitude / math.sqrt(3.0) if self.kind == "uniform" else self.amplitude

    def sample(self, rng: np.random.Generator, shape) -> np.ndarray:
        """Draw noise of the given shape."""
        if self.amplitude == 0.0:
            return np.zeros(shape)
        if self.kind == "uniform":
            return rng.uniform(-self.amplitude, self.amplitude, shape)
        return rng.normal(0.0, self.amplitude, shape)
