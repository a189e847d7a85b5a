"""Poses: the configurations of the robot at which the instruments read.

A pose is the unit of every hold-out, cross-validation and bootstrap: the rows of all files read
at one configuration share its errors (the joints' own, the model's), so they are held out or
drawn together. Rows carrying the same ``pose`` column text are one pose; a row without one is
the pose of any other row (of any file) whose joint readings equal its own to
:data:`SAME_READING` relative (``|a - b| <= 1e-9 max(|a|, |b|)`` per joint, SI), else a pose of
its own.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from identification.project.measurement_files import MeasurementData

__all__ = ["SAME_READING", "PoseIndex", "pose_index"]

#: Relative difference of two joint readings below which they are the same reading.
SAME_READING = 1e-9
#: Absolute floor of the comparison, SI (a reading of exactly 0 against one of 1e-15).
_FLOOR = 1e-12


@dataclass(frozen=True)
class PoseIndex:
    """Which pose every row of every file was read at.

    Attributes:
        names: One name per pose: its ``pose`` text, or ``"<file> line L"`` of its first row.
        of_rows: Per file, the pose number (index into ``names``) of each row, read-only.
    """

    names: tuple[str, ...]
    of_rows: tuple[np.ndarray, ...]

    def __len__(self) -> int:
        return len(self.names)

    @property
    def rows(self) -> int:
        """Number of rows over every file."""
        return int(sum(len(p) for p in self.of_rows))

    def rows_of(self, poses: Iterable[int]) -> dict[int, np.ndarray]:
        """Per file, the rows read at ``poses``; a pose given twice gives its rows twice (bootstrap).

        Returns:
            ``{file index: row indices}`` for every file, possibly empty arrays.
        """
        drawn = np.bincount(np.asarray(list(poses), dtype=int), minlength=len(self.names))
        out = {}
        for index, of_rows in enumerate(self.of_rows):
            counts = drawn[of_rows]
            out[index] = np.repeat(np.arange(len(of_rows)), counts)
        return out


def pose_index(data: Sequence[MeasurementData]) -> PoseIndex:
    """Group the rows of every file into poses (see the module's rule)."""
    names: list[str] = []
    by_label: dict[str, int] = {}
    readings: list[np.ndarray] = []  # a representative reading per pose found by its joints
    reading_pose: list[int] = []
    of_rows = []
    for data in data:
        poses = np.empty(len(data), dtype=int)
        for row in range(len(data)):
            label = data.poses[row] if data.poses is not None else ""
            if label:
                if label not in by_label:
                    by_label[label] = len(names)
                    names.append(label)
                poses[row] = by_label[label]
                continue
            q = data.actuated[row]
            found = _matching(readings, q)
            if found is None:
                readings.append(np.array(q))
                reading_pose.append(len(names))
                names.append(f"{data.source} line {data.lines[row]}")
                poses[row] = reading_pose[-1]
            else:
                poses[row] = reading_pose[found]
        poses.setflags(write=False)
        of_rows.append(poses)
    return PoseIndex(tuple(names), tuple(of_rows))


def _matching(readings: list[np.ndarray], q: np.ndarray) -> int | None:
    """The index of a reading equal to ``q`` to :data:`SAME_READING` relative, or None."""
    if not readings:
        return None
    known = np.asarray(readings)
    close = np.abs(known - q) <= SAME_READING * np.maximum(np.abs(known), np.abs(q)) + _FLOOR
    hits = np.flatnonzero(np.all(close, axis=1))
    return int(hits[0]) if hits.size else None
