"""Key-framed animations of robots and of the visibility of scene objects."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from viz.errors import VizError

__all__ = ["Animation", "AnimationFrame"]


@dataclass(frozen=True)
class AnimationFrame:
    """What one frame shows.

    Attributes:
        robot_q: Configuration of each robot, by robot name (read-only arrays).
        visible: Visibility of scene paths, e.g. the rays measured in this frame.
        placements: 4x4 transforms of scene paths (a frame drawn as axes), read-only arrays.
    """

    robot_q: Mapping[str, NDArray[np.float64]]
    visible: Mapping[str, bool]
    placements: Mapping[str, NDArray[np.float64]] = field(default_factory=lambda: MappingProxyType({}))


class Animation:
    """Builder of an animation played at a fixed frame rate.

    Example:
        >>> anim = Animation(fps=10.0)
        >>> anim.add_frame(robot_q={"delta": q0}, visible={"rays/0": True})  # doctest: +SKIP
    """

    def __init__(self, fps: float = 30.0) -> None:
        """Start an empty animation.

        Args:
            fps: Frame rate in [1/s].
        """
        if not (np.isfinite(fps) and fps > 0.0):
            raise VizError(f"fps must be a positive frame rate in [1/s], got {fps}")
        self._fps = float(fps)
        self._frames: list[AnimationFrame] = []

    @property
    def fps(self) -> float:
        """Frame rate in [1/s]."""
        return self._fps

    @property
    def frames(self) -> tuple[AnimationFrame, ...]:
        """Frames in playing order."""
        return tuple(self._frames)

    @property
    def duration_s(self) -> float:
        """Playing time in [s]."""
        return len(self._frames) / self._fps

    def add_frame(
        self,
        *,
        robot_q: Mapping[str, ArrayLike] | None = None,
        visible: Mapping[str, bool] | None = None,
        placements: Mapping[str, ArrayLike] | None = None,
    ) -> Animation:
        """Append a frame.

        Args:
            robot_q: Configuration of robots by name; robots not listed keep their pose.
            visible: Visibility of scene paths (as given to SceneViewer methods); paths not
                listed keep their visibility.
            placements: 4x4 transforms of scene paths (relative to their parents); paths not
                listed keep theirs.

        Returns:
            This animation, to chain calls.
        """
        qs = {}
        for name, q in (robot_q or {}).items():
            arr = np.array(q, dtype=float)
            arr.flags.writeable = False
            qs[str(name)] = arr
        flags = {str(path): bool(v) for path, v in (visible or {}).items()}
        moves = {}
        for path, T in (placements or {}).items():
            arr = np.array(T, dtype=float)
            if arr.shape != (4, 4):
                raise VizError(f"placement of {path!r} must be a 4x4 transform, got shape {arr.shape}")
            arr.flags.writeable = False
            moves[str(path)] = arr
        self._frames.append(AnimationFrame(MappingProxyType(qs), MappingProxyType(flags), MappingProxyType(moves)))
        return self
