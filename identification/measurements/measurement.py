"""What every measurement kind provides: its residual and exact Jacobian at a solved chain.

A measurement is one row of a data file: the recorded readings of the actuated joints and the
kind's own values. The robot is solved at the readings first (the loops closed); the kind then
compares what it observed with what the model predicts, in SI (m for lengths, rad for angles),
with derivatives by the calibration parameters and by the actuated readings, both through the
loops (:meth:`delta_pin.ClosedChainKinematics.frame_derivatives`).

A kind also states each residual component's unit (``mm`` or ``deg``) and its known noise, so
that the fit can weigh rows of different files and test the misfit against the stated noise, and
it owns its files: the keys of its ``[[measurements]]`` table in ``calibration.toml``
(:meth:`Measurement.from_table`, :meth:`Measurement.to_table`) and its own CSV columns
(:attr:`Measurement.columns`, :meth:`Measurement.check_observed`,
:meth:`Measurement.format_observed`). The project reader and the data files name no kind.
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from delta_pin import ClosedChainKinematics, RobotModel
from delta_pin.closed_chain import FrameDerivatives, FrameDerivativesBatch
from delta_pin.tree_batch import stacked_product

__all__ = [
    "COMMON_KEYS",
    "NOISE_ESTIMATE",
    "Measurement",
    "Residual",
    "RowDrawing",
    "SetupValue",
    "TargetShape",
    "TableReader",
    "cross_rows",
    "one",
    "point_on_frame",
    "skew",
    "turned",
]

#: Weight of a residual component when no noise is stated: one mm, one degree.
DEFAULT_SCALE = {"mm": 1e-3, "deg": math.pi / 180.0}
#: The value of ``noise_mm`` / ``noise_deg`` that asks the fit to estimate the noise (as when absent).
NOISE_ESTIMATE = "estimate"
#: Keys every ``[[measurements]]`` table of ``calibration.toml`` may hold, whatever its kind
#: (``payload``, the mass the robot carried for this file, is the project's to read).
COMMON_KEYS = ("name", "type", "frame", "observer", "data", "noise_mm", "noise_deg", "payload")
#: The observer of an instrument that reports in the world (the default).
WORLD = "world"


class TableReader(Protocol):
    """What a kind reads its ``[[measurements]]`` table with: the project reader's checks, whose
    errors (:class:`~identification.errors.SetupError`) name the project file and the key.

    ``key`` is the full key for messages (``measurements[2].plane_normal``).
    """

    def error(self, reason: str, key: str | None = None) -> Exception:
        """The error to raise for a value of ``key``."""

    def table(self, value: Any, key: str, allowed: set[str]) -> dict:
        """``value`` if it is a table whose keys are all in ``allowed``."""

    def number(self, value: Any, key: str, positive: bool = False) -> float:
        """``value`` if it is a finite number (and positive if asked)."""

    def vector(self, value: Any, key: str, length: int) -> np.ndarray:
        """``value`` if it is a list of ``length`` numbers."""

    def string(self, value: Any, key: str) -> str:
        """``value`` if it is a non-empty string."""

    def direction(self, value: Any, key: str) -> np.ndarray:
        """``value`` as a unit vector, if it is a list of 3 numbers not all zero."""


@dataclass(frozen=True)
class SetupValue:
    """One value of a measurement's set-up the fit holds as stated (a plane's height, a tip's offset).

    Attributes:
        label: What it is, as the project file names it (``plane_point_mm along the normal``).
        unit: ``mm`` or ``deg``: the unit the value is judged in.
        moved: ``amount (SI) -> the measurement with that value moved by amount``.
    """

    label: str
    unit: str
    moved: Callable[[float], Measurement]


def plane_setup(measurement: Measurement) -> tuple[SetupValue, ...]:
    """A plane's set-up values (``plane_point``, ``plane_normal`` attributes): its offset along the
    normal and its tilts about the two in-plane axes nearest the world's."""
    normal = measurement.plane_normal
    axes = []
    for name, axis in zip("xyz", np.eye(3)):
        in_plane = axis - (axis @ normal) * normal
        if np.linalg.norm(in_plane) > 0.5:
            axes.append((name, in_plane / np.linalg.norm(in_plane)))
    axes = axes[:2]
    if len(axes) == 2:  # made orthogonal, the first kept
        second = axes[1][1] - (axes[1][1] @ axes[0][1]) * axes[0][1]
        axes[1] = (axes[1][0], second / np.linalg.norm(second))

    def shifted(amount: float) -> Measurement:
        return measurement.copy_with(plane_point=measurement.plane_point + amount * normal)

    def tilted(axis: np.ndarray) -> Callable[[float], Measurement]:
        def turn(amount: float) -> Measurement:
            return measurement.copy_with(plane_normal=normal * math.cos(amount) + np.cross(axis, normal) * math.sin(amount))
        return turn

    return (SetupValue("plane_point_mm along the normal", "mm", shifted),
            *(SetupValue(f"plane_normal tilted about {name}", "deg", tilted(axis)) for name, axis in axes))


def point_setup(measurement: Measurement) -> tuple[SetupValue, ...]:
    """The three coordinates of a point on the frame (a ``point`` attribute, ``point_mm``)."""
    def moved(k: int) -> Callable[[float], Measurement]:
        return lambda amount: measurement.copy_with(point=measurement.point + amount * np.eye(3)[k])
    return tuple(SetupValue(f"point_mm {axis}", "mm", moved(k)) for k, axis in enumerate("xyz"))


@dataclass(frozen=True)
class Residual:
    """Residuals (model minus observation) of measurements and their derivatives, SI.

    One measurement has arrays of the shapes below; a batch of P measurements adds a first
    axis of length P (see :meth:`Measurement.residuals`).

    Attributes:
        value: (rows,) residual components, in [m] or [rad] (see ``Measurement.units``).
        d_parameters: (rows, n) derivative by the parameters of the requested keys.
        d_actuated: (rows, n_act) derivative by the actuated readings.
        origin: A point of the measuring frame in the world [m], for drawing.
        hit: Where the measurement lands in the world [m] (spot, touch point), for drawing.
    """

    value: np.ndarray
    d_parameters: np.ndarray
    d_actuated: np.ndarray
    origin: np.ndarray
    hit: np.ndarray

    def __getitem__(self, index: int) -> Residual:
        return Residual(
            self.value[index], self.d_parameters[index], self.d_actuated[index],
            self.origin[index], self.hit[index],
        )


@dataclass(frozen=True)
class RowDrawing:
    """Where the model and the readings put a batch of rows, for a viewer, in the observer's frame.

    The error a row shows is ``measured - predicted``: a reading exactly as the model predicts it
    has ``measured == predicted``.

    Attributes:
        residual: (P, rows) model minus observation, SI, the reading offset included.
        origin: (P, 3) the measuring frame's origin [m] (where a laser ray starts).
        predicted: (P, 3) the modelled point [m]: the target, the frame's origin, the laser spot,
            the probe tip.
        measured: (P, 3) where the reading puts that point [m].
        predicted_rotation: (P, 3, 3) the modelled orientation, for kinds that read one, else None.
        measured_rotation: (P, 3, 3) the orientation read, else None.
    """

    residual: np.ndarray
    origin: np.ndarray
    predicted: np.ndarray
    measured: np.ndarray
    predicted_rotation: np.ndarray | None = None
    measured_rotation: np.ndarray | None = None


@dataclass(frozen=True)
class TargetShape:
    """A fixed target a kind measures against, in the observer's frame, for a viewer.

    Attributes:
        point: A point of the plane, or the centre of a cylinder's top face [m] (3,).
        normal: The plane's unit normal, or the cylinder's unit axis (3,).
        radius: The cylinder's radius [m], or None for a plane.
    """

    point: np.ndarray
    normal: np.ndarray
    radius: float | None = None


def skew(u: np.ndarray) -> np.ndarray:
    """The matrix of ``x -> u x x``."""
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # (a x b)_i = a_j b_k - a_k b_j


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` row by row, for (P, 3) ``a`` and (P, 3) or (3,) ``b`` (by rolled components:
    ``np.cross`` costs several times more on these small arrays)."""
    return a[:, _NEXT] * b[..., _AFTER] - a[:, _AFTER] * b[..., _NEXT]


def turned(rotations: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``dw x v`` for every column of ``rotations`` (P, 3, n) and vector ``v`` (P, 3): (P, 3, n)."""
    v = vectors[:, :, None]
    out = np.empty(rotations.shape)
    out[:, 0] = rotations[:, 1] * v[:, 2] - rotations[:, 2] * v[:, 1]
    out[:, 1] = rotations[:, 2] * v[:, 0] - rotations[:, 0] * v[:, 2]
    out[:, 2] = rotations[:, 0] * v[:, 1] - rotations[:, 1] * v[:, 0]
    return out


def point_on_frame(
    frames: FrameDerivativesBatch, point_in_frame: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World position of a point fixed on a frame and its derivatives, for a batch of solves.

    ``p = o + R p_f``; a rotation ``dw`` moves it by ``dw x (R p_f)``.

    Returns:
        ``p`` (P, 3), ``dp/dparameters`` (P, 3, n), ``dp/dactuated`` (P, 3, n_act).
    """
    arm = stacked_product(frames.rotation, point_in_frame)
    p = frames.position + arm
    # summed into the turned parts, not into new arrays: one fewer Jacobian-sized array
    dp = turned(frames.d_rotation_d_parameters, arm)
    dp += frames.d_position_d_parameters
    da = turned(frames.d_rotation_d_actuated, arm)
    da += frames.d_position_d_actuated
    return p, dp, da


def one(frame: FrameDerivatives) -> FrameDerivativesBatch:
    """A batch of one."""
    return FrameDerivativesBatch(
        frame.position[None], frame.rotation[None], frame.d_position_d_parameters[None],
        frame.d_rotation_d_parameters[None], frame.d_position_d_actuated[None],
        frame.d_rotation_d_actuated[None], frame.keys,
    )


class Measurement(ABC):
    """A kind of measurement, configured once per data file.

    Subclasses set ``kind``, ``columns`` (their own CSV columns, unit in the name) and
    ``units`` (the unit of each residual component) and implement :meth:`residuals`. A kind
    whose ``[[measurements]]`` table has keys of its own lists them in ``required_keys`` and
    ``optional_keys`` and turns them into its constructor's arguments in
    :meth:`options_from_table` (and back in :meth:`options_to_table`); a kind whose CSV values
    need more than a finite-number check or are not written as floats overrides
    :meth:`check_observed` and :meth:`format_observed`.

    Args:
        name: The measurement set's name (for messages).
        frame: The robot frame the sensor, target or probe is fixed on.
        noise_mm: Stated standard deviation of one length reading, in mm, or None (the fit
            estimates it: ``noise_mm = "estimate"`` or no key in the table).
        noise_deg: Stated standard deviation of one angle reading (or of a revolute joint
            reading, for kinds whose noise is on the joints), in deg, or None (estimated).
        observer: The frame the instrument reports in: ``"world"`` (default), a declared frame
            fixed to the world (a tracker of unknown placement), or a frame on the robot (a camera
            on its head or its gripper); the kind's residual then compares readings in that frame.
    """

    kind: ClassVar[str]
    columns: ClassVar[tuple[str, ...]]
    units: ClassVar[tuple[str, ...]]
    #: Whether the noise is on the joint readings (edges) rather than on the values.
    noise_on_joints: ClassVar[bool] = False
    #: For kinds with a reading offset of their own (a probe's trigger height, a sensor's zero):
    #: how the offset enters the residual (+1: added to the modelled reading; -1: subtracted
    #: from the modelled gap); 0 for kinds without one.
    bias_sign: ClassVar[float] = 0.0
    #: Whether the kind reads a point of its own on the frame (``point_mm``), whose set-up values
    #: then stand for the frame's placement (:mod:`identification.project.absorption`).
    reads_point: ClassVar[bool] = False
    #: The keys the kind's ``[[measurements]]`` table must hold, beyond :data:`COMMON_KEYS`.
    required_keys: ClassVar[tuple[str, ...]] = ()
    #: The keys the kind's table may hold, beyond :data:`COMMON_KEYS` and ``required_keys``.
    optional_keys: ClassVar[tuple[str, ...]] = ()
    #: Whether a row records the readings at an event the robot searched for (a probe's contact,
    #: an edge crossing) rather than values read at a commanded pose: such rows can be neither
    #: planned at chosen poses nor simulated by adding noise to exact values.
    records_events: ClassVar[bool] = False

    @property
    def bias_key(self) -> str | None:
        """The key of this file's reading offset, ``<name>_bias_mm``, or None for kinds without."""
        return f"{self.name}_bias_mm" if self.bias_sign else None

    def __init__(
        self,
        name: str,
        frame: str,
        *,
        noise_mm: float | None = None,
        noise_deg: float | None = None,
        observer: str = WORLD,
    ) -> None:
        self.name = name
        self.frame = frame
        self.noise_mm = noise_mm
        self.noise_deg = noise_deg
        self.observer = observer

    def frames_at(
        self, kinematics: ClosedChainKinematics, readings: np.ndarray, keys: Sequence[str] | None = None
    ) -> FrameDerivativesBatch:
        """The measured frame solved at every row of readings, as the observer sees it.

        Args:
            kinematics: The robot under the current parameters.
            readings: (P, n_act) actuated readings, SI.
            keys: Parameter keys of the derivatives' columns (default: all).

        Raises:
            RowError: A row the loops cannot be closed at.
        """
        frames = kinematics.frame_derivatives_many(self.frame, readings, keys)
        if self.observer == WORLD:
            return frames
        return frames.seen_from(kinematics.frame_derivatives_many(self.observer, readings, frames.keys))

    def placements_at(self, kinematics: ClosedChainKinematics, readings: np.ndarray) -> FrameDerivativesBatch:
        """The measured frame solved at every row, as the observer sees it, without derivatives: what
        a residual's value needs (its derivative arrays have no parameter columns and zero readings'
        derivatives), at the cost of the placements alone.

        Raises:
            RowError: A row the loops cannot be closed at.
        """
        def placements(frame: str) -> FrameDerivativesBatch:
            positions, rotations = kinematics.frame_placements_many(frame, readings)
            none = np.zeros((len(positions), 3, 0))
            still = np.zeros((len(positions), 3, len(kinematics.actuated_joints)))
            return FrameDerivativesBatch(positions, rotations, none, none, still, still, ())

        frames = placements(self.frame)
        return frames if self.observer == WORLD else frames.seen_from(placements(self.observer))

    def frame_at_last_solve(self, kinematics: ClosedChainKinematics, keys: Sequence[str]) -> FrameDerivativesBatch:
        """The measured frame at the kinematics' last solve, as the observer sees it (a batch of one)."""
        frames = one(kinematics.frame_derivatives(self.frame, keys))
        if self.observer == WORLD:
            return frames
        return frames.seen_from(one(kinematics.frame_derivatives(self.observer, frames.keys)))

    # ---------------------------------------------------------------- the model
    @property
    def rows(self) -> int:
        """Residual components per measurement."""
        return len(self.units)

    @property
    def noise_stated(self) -> bool:
        """Whether every residual component has a known noise."""
        if self.noise_on_joints:
            return self.noise_deg is not None or self.noise_mm is not None
        return all(
            (self.noise_mm if unit == "mm" else self.noise_deg) is not None for unit in self.units
        )

    def sigma(self, residual: Residual | None, joint_units: Sequence[str]) -> np.ndarray:
        """Standard deviation of each residual component, SI (the stated noise, else 1 mm/deg).

        For kinds whose noise is on the joint readings, the reading noise propagates through
        ``d_actuated``: ``sigma^2 = sum_j (dr/dq_j sigma_j)^2``.

        Args:
            residual: The measurement's residual (its ``d_actuated`` is used; None for kinds
                whose noise is on the values).
            joint_units: ``"deg"`` or ``"mm"`` per actuated joint.
        """
        if self.noise_on_joints:
            per_joint = np.array([
                (self.noise_deg if unit == "deg" else self.noise_mm) for unit in joint_units
            ], dtype=object)
            sigmas = np.array([
                DEFAULT_SCALE[unit] if value is None else value * DEFAULT_SCALE[unit]
                for value, unit in zip(per_joint, joint_units)
            ], dtype=float)
            spread = np.sqrt((residual.d_actuated * sigmas) ** 2 @ np.ones(len(joint_units)))
            return np.where(spread > 0.0, spread, DEFAULT_SCALE["mm"])
        out = []
        for unit in self.units:
            stated = self.noise_mm if unit == "mm" else self.noise_deg
            out.append(DEFAULT_SCALE[unit] * (1.0 if stated is None else stated))
        return np.array(out)

    @abstractmethod
    def residuals(self, frames: FrameDerivativesBatch, observed: np.ndarray) -> Residual:
        """Model minus observation for a batch of solves of the measuring frame.

        Args:
            frames: The frame's poses and derivatives at each measurement's readings (see
                :meth:`delta_pin.ClosedChainKinematics.frame_derivatives_many`).
            observed: (P, k) the kind's own values of the rows, SI (see
                :meth:`from_file_units`).

        Returns:
            A :class:`Residual` whose arrays have a first axis of length P.
        """

    def residual(
        self, kinematics: ClosedChainKinematics, observed: np.ndarray, keys: Sequence[str]
    ) -> Residual:
        """Model minus observation at the last solve of ``kinematics`` (one measurement).

        Args:
            kinematics: Solved at the measurement's recorded readings.
            observed: The kind's own values of the row, SI.
            keys: Parameter keys of the Jacobian's columns.
        """
        frames = self.frame_at_last_solve(kinematics, keys)
        return self.residuals(frames, np.asarray(observed, dtype=float).reshape(1, -1))[0]

    def reading(self, kinematics: ClosedChainKinematics, observed: np.ndarray | None = None) -> np.ndarray:
        """What an exact sensor would read at the last solve, SI (for simulation).

        Kinds that record the readings at an event (contact, edge) have no value of their
        own: for them it is the residual of ``observed`` (the target of an edge), zero exactly
        at the event, which a simulator drives to zero.
        """
        own = np.zeros(len(self.columns)) if observed is None else np.asarray(observed, dtype=float)
        return self.residual(kinematics, own, ()).value + self._reading_offset(own)

    def exact_values(self, frames: FrameDerivativesBatch) -> np.ndarray:
        """What an exact sensor reads at each solved row, in the kind's own columns, SI.

        For kinds that read values (``records_events`` false): the residual of zero readings is
        the modelled reading itself. Kinds whose columns are not a plain difference override it.
        """
        return self.residuals(frames, np.zeros((len(frames), len(self.columns)))).value

    def with_noise(self, exact: np.ndarray, unit_noise: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Readings of an instrument of std ``sigma`` (per residual component, SI) at ``exact``.

        Args:
            exact: (rows, columns) exact readings (:meth:`exact_values`).
            unit_noise: Standard normal draws of the same shape.
            sigma: Std of each residual component, broadcast on the rows.
        """
        return exact + unit_noise * sigma

    def _reading_offset(self, observed: np.ndarray) -> np.ndarray:
        """What turns a residual of ``observed`` into a reading: the observation itself."""
        return np.zeros(self.rows) if not len(self.columns) else np.asarray(observed, dtype=float)

    def setup_values(self) -> tuple[SetupValue, ...]:
        """The values of the set-up this kind holds as stated (none by default): a fit that absorbs
        one of them cannot see it wrong (:mod:`identification.project.absorption`)."""
        return ()

    def copy_with(self, **attributes: Any) -> Measurement:
        """A shallow copy with some attributes replaced (a set-up value moved)."""
        out = copy.copy(self)
        for name, value in attributes.items():
            setattr(out, name, value)
        return out

    # ---------------------------------------------------------------- drawing
    def drawing(self, frames: FrameDerivativesBatch, observed: np.ndarray, offset: float = 0.0) -> RowDrawing:
        """Where the model and the readings put each row, for a viewer (in the observer's frame).

        The modelled point is the residual's ``hit``. A kind whose first three residual
        components are a position in mm (``point``, ``pose``) puts the reading at ``hit - r[:3]``;
        a one-row kind at ``hit - r d``, with ``d`` the direction in which its modelled point
        moves the residual up (:meth:`error_directions`).

        Args:
            frames: The measured frame solved at each row (:meth:`frames_at`).
            observed: (P, k) the rows' own values, SI.
            offset: What the kind's reading offset adds to every residual (its ``bias_key``), SI.
        """
        residual = self.residuals(frames, observed)
        value = residual.value + offset
        if self.rows >= 3 and tuple(self.units[:3]) == ("mm", "mm", "mm"):
            shift = value[:, :3]
        else:
            shift = value[:, :1] * self.error_directions(frames, observed, residual)
        return RowDrawing(value, residual.origin, residual.hit, residual.hit - shift)

    def error_directions(self, frames: FrameDerivativesBatch, observed: np.ndarray, residual: Residual) -> np.ndarray:
        """(P, 3) unit vectors along which a one-row kind's residual grows with its modelled
        point; zero where there is none (the reading is then drawn on the modelled point)."""
        return np.zeros_like(residual.hit)

    def target_shapes(self) -> tuple[TargetShape, ...]:
        """The fixed targets the kind measures against (planes, cylinders), for a viewer."""
        return ()

    # ---------------------------------------------------------------- the project file's table
    @classmethod
    def table_keys(cls) -> tuple[str, ...]:
        """Every key the kind's ``[[measurements]]`` table may hold, sorted."""
        return tuple(sorted({*COMMON_KEYS, *cls.required_keys, *cls.optional_keys}))

    @classmethod
    def from_table(cls, table: Any, reader: TableReader, where: str, robot: RobotModel) -> Measurement:
        """The kind as a ``[[measurements]]`` table of ``calibration.toml`` configures it.

        The common keys are read here (``data`` is only checked to be there: the file is the
        project's), the kind's own by :meth:`options_from_table`.

        Args:
            table: The table as TOML parsed it (lengths in mm, angles in deg).
            reader: The project reader's checks; its errors name the file and the key.
            where: The table's key in messages (``measurements[2]``).
            robot: The robot whose frame the table names.

        Raises:
            SetupError: Not a table, an unknown key (the message lists the valid ones), a missing
                key, a bad value, or a frame the robot lacks (the message lists its frames).
        """
        reader.table(table, where, set(cls.table_keys()))
        for key in ("name", "frame", "data", *cls.required_keys):
            if key not in table:
                raise reader.error("missing key", f"{where}.{key}")
        name = reader.string(table["name"], f"{where}.name")
        frame = reader.string(table["frame"], f"{where}.frame")
        if not robot.model.existFrame(frame):
            raise reader.error(
                f"frame {frame!r} is not in {robot.name}; valid: {', '.join(robot.frame_names)}", f"{where}.frame"
            )
        observer = reader.string(table.get("observer", WORLD), f"{where}.observer")
        if observer != WORLD and not robot.model.existFrame(observer):
            raise reader.error(
                f"frame {observer!r} is not in {robot.name}; valid: {WORLD}, {', '.join(robot.frame_names)}",
                f"{where}.observer",
            )
        if observer == frame:
            raise reader.error(f"is the measured frame {frame!r} itself; an instrument cannot see itself",
                               f"{where}.observer")
        noise = {}
        for key in ("noise_mm", "noise_deg"):
            value = table.get(key, NOISE_ESTIMATE)
            if isinstance(value, str) and value != NOISE_ESTIMATE:
                raise reader.error(f"must be a positive number or {NOISE_ESTIMATE!r}, got {value!r}", f"{where}.{key}")
            if value != NOISE_ESTIMATE:
                noise[key] = reader.number(value, f"{where}.{key}", positive=True)
        return cls(name, frame, **cls.options_from_table(table, reader, where), **noise, observer=observer)

    @classmethod
    def options_from_table(cls, table: Mapping[str, Any], reader: TableReader, where: str) -> dict[str, Any]:
        """The constructor's own arguments (SI) from the kind's keys of its table.

        The keys are known to be valid and the required ones present; the values are checked
        here, through ``reader``, with the key ``f"{where}.{key}"`` in messages.
        """
        return {}

    def to_table(self) -> dict[str, Any]:
        """The ``[[measurements]]`` table that configures this measurement (mm, deg), without
        ``data`` (the file is the project's): :meth:`from_table` reads it back."""
        table: dict[str, Any] = {"name": self.name, "type": self.kind, "frame": self.frame}
        if self.observer != WORLD:
            table["observer"] = self.observer
        for key, value in (("noise_mm", self.noise_mm), ("noise_deg", self.noise_deg)):
            if value is not None:
                table[key] = float(value)
        return {**table, **self.options_to_table()}

    def options_to_table(self) -> dict[str, Any]:
        """The kind's own keys of its table, in file units (the inverse of
        :meth:`options_from_table`)."""
        return {}

    # ---------------------------------------------------------------- the data file's columns
    def check_observed(self, observed: np.ndarray, source: str, lines: Sequence[int]) -> None:
        """Refuse own values of a data file the kind cannot use (each is already a finite number).

        Args:
            observed: (N, k) the rows' own values, SI (see :meth:`from_file_units`).
            source: The file, as named in messages.
            lines: The 1-based line of each row in the file.

        Raises:
            InputFileError: Naming the file, the row, its line and the column.
        """

    def format_observed(self, values: np.ndarray) -> list[str]:
        """The CSV cells of one row's own values (SI in, file units out, full precision)."""
        return [repr(float(v)) for v in self.to_file_units(values)]

    def from_file_units(self, values: Sequence[float]) -> np.ndarray:
        """The row's own columns (file units, mm/deg) in SI."""
        scale = np.array([DEFAULT_SCALE["mm" if c.endswith("_mm") else "deg"] for c in self.columns])
        return np.asarray(values, dtype=float) * scale if len(self.columns) else np.zeros(0)

    def to_file_units(self, values: Sequence[float]) -> np.ndarray:
        """SI values of the own columns in the file's units."""
        scale = np.array([DEFAULT_SCALE["mm" if c.endswith("_mm") else "deg"] for c in self.columns])
        return np.asarray(values, dtype=float) / scale if len(self.columns) else np.zeros(0)

    def describe(self) -> str:
        """One line for listings."""
        seen = f" seen from {self.observer}" if self.observer != WORLD else ""
        return f"{self.name} ({self.kind} of frame {self.frame}{seen})"
