"""Colour scale mapping scalar values to RGB colours."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from viz.errors import ArrayShapeError, VizError

__all__ = ["colormap"]

# Piecewise-linear ramp: blue at vmin, green at the midpoint, red at vmax.
_RAMP_POSITIONS = np.array([0.0, 0.5, 1.0])
_RAMP_COLORS = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
_NAN_COLOR = np.array([0.5, 0.5, 0.5])


def colormap(values: ArrayLike, vmin: float, vmax: float) -> NDArray[np.float64]:
    """Map scalar values to RGB colours on a blue-green-red ramp.

    With ``t = clip((v - vmin) / (vmax - vmin), 0, 1)`` the colour is linear between
    blue ``(0, 0, 1)`` at ``t = 0``, green ``(0, 1, 0)`` at ``t = 0.5`` and red
    ``(1, 0, 0)`` at ``t = 1``. NaN values are grey ``(0.5, 0.5, 0.5)``.

    Args:
        values: Scalars of shape (N,), in any unit shared with ``vmin`` and ``vmax``.
        vmin: Value drawn blue.
        vmax: Value drawn red; must be greater than ``vmin``.

    Returns:
        Colours of shape (N, 3), floats in [0, 1].
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 1:
        raise ArrayShapeError("values", "(N,)", v.shape)
    if not (np.isfinite(vmin) and np.isfinite(vmax) and vmax > vmin):
        raise VizError(f"colormap needs finite vmin < vmax, got vmin={vmin}, vmax={vmax}")
    t = np.clip((v - vmin) / (vmax - vmin), 0.0, 1.0)
    rgb = np.column_stack([np.interp(t, _RAMP_POSITIONS, _RAMP_COLORS[:, k]) for k in range(3)])
    rgb[np.isnan(v)] = _NAN_COLOR
    return rgb
