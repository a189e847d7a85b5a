"""What a calibration looks like: every measurement row as the model predicts it and as it was read.

:func:`calibration_scene` evaluates a :class:`~identification.project.problem.CalibrationProblem`
under one or more sets of parameter values (the nominal robot, the calibrated one, the current
estimate of a fit) and returns plain arrays in the world frame, which :mod:`identification.view.drawing`
draws and a test can check:

* per model and measurement file, each row's modelled point (the target, the frame's origin, the
  laser spot, the probe tip), where its reading puts that point, the measuring frame's origin,
  for a ``pose`` both orientations, the row's residual in units of the noise in use
  ``z = sqrt(mean_i (r_i / sigma_i)^2)`` and whether it is an outlier;
* per model, the robot's configuration at every pose and the world placement of every declared
  frame (``[[frames]]``) and instrument (a measurement's ``observer``) there;
* the fixed targets (planes, cylinders) the kinds measure against.

A reading seen from an observer frame (a tracker, a camera on the robot) is put in the world
through that frame's placement at the same row under the same model. The kinds say where their
points are (:meth:`~identification.measurements.Measurement.drawing`); nothing here names a kind.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from delta_pin import ClosedChainKinematics
from delta_pin.closed_chain import RowError
from identification.errors import SolverError
from identification.measurements.measurement import WORLD, TargetShape
from identification.project.problem import CalibrationProblem, CalibrationSolution

__all__ = [
    "NOISE_RED",
    "CalibrationScene",
    "MeasurementLayer",
    "ModelScene",
    "ModelState",
    "calibration_scene",
    "magnification_for",
    "model_kinematics",
    "nominal_values",
    "result_models",
    "solution_models",
]

#: Residual drawn red, in units of the noise in use (blue 0, green half of it).
NOISE_RED = 3.0
#: An error segment of the 90th-percentile row is drawn about this fraction of the scene's size.
_ERROR_FRACTION = 0.05


@dataclass(frozen=True)
class ModelState:
    """One model the scene shows.

    Attributes:
        name: Its scene path (``nominal``, ``calibrated``).
        label: Its name on the page.
        values: Parameter values, SI: the robot's keys and the measurements' own (a probe's
            trigger height); keys absent are 0.
        outliers: ``(file index, row)`` of the rows flagged as outliers under this model.
        magnification: How many times the errors are drawn longer; None: chosen from the errors
            (:func:`magnification_for`).
    """

    name: str
    label: str
    values: Mapping[str, float]
    outliers: frozenset[tuple[int, int]] = frozenset()
    magnification: float | None = None


@dataclass(frozen=True)
class MeasurementLayer:
    """One measurement file's rows under one model, in the world frame.

    Attributes:
        name: The measurement's name (its ``[[measurements]]`` table).
        kind: Its kind.
        source: Its data file.
        lines: The file's line of each row.
        pose: (N,) the pose of each row (index into the scene's poses).
        origin: (N, 3) the measuring frame's origin [m].
        predicted: (N, 3) the modelled point [m].
        measured: (N, 3) where the reading puts it [m].
        predicted_rotation: (N, 3, 3) the modelled orientation of a ``pose``, else None.
        measured_rotation: (N, 3, 3) the orientation read, else None.
        residual: (N, rows) model minus observation, SI.
        noise_units: (N,) ``sqrt(mean_i (r_i / sigma_i)^2)`` with the noise in use.
        outlier: (N,) whether each row is an outlier.
    """

    name: str
    kind: str
    source: str
    lines: tuple[int, ...]
    pose: np.ndarray
    origin: np.ndarray
    predicted: np.ndarray
    measured: np.ndarray
    predicted_rotation: np.ndarray | None
    measured_rotation: np.ndarray | None
    residual: np.ndarray
    noise_units: np.ndarray
    outlier: np.ndarray

    def __len__(self) -> int:
        return len(self.predicted)

    @property
    def error_m(self) -> np.ndarray:
        """(N,) length of each row's error ``|measured - predicted|`` [m]."""
        return np.linalg.norm(self.measured - self.predicted, axis=1)


@dataclass(frozen=True)
class ModelScene:
    """Everything one model puts in the scene.

    Attributes:
        state: The model.
        model: Its Pinocchio model with the parameters written in (what the robot is drawn with).
        q: (K, nq) the robot's configuration at each pose.
        layers: One per measurement file, in the problem's order.
        frames: ``{frame: (K, 4, 4)}`` world placement of each declared frame and observer at
            each pose.
        magnification: How many times the errors are drawn longer.
    """

    state: ModelState
    model: pin.Model
    q: np.ndarray
    layers: tuple[MeasurementLayer, ...]
    frames: Mapping[str, np.ndarray]
    magnification: float

    @property
    def rows(self) -> int:
        """Rows over every file."""
        return sum(len(layer) for layer in self.layers)


@dataclass(frozen=True)
class CalibrationScene:
    """A calibration problem as the viewer shows it.

    Attributes:
        title: One line naming the project and the robot.
        poses: The poses' names (the rows of all files read at one configuration).
        models: One per model shown, in order (the first is drawn solid, the others toggled).
        targets: ``(measurement name, shape in the world)`` of the fixed targets.
        extent_m: Size of the scene: the diagonal of the box holding every modelled point, the
            robot's base and its joints at the first pose [m].
        centre: (3,) the centre of that box [m].
    """

    title: str
    poses: tuple[str, ...]
    models: tuple[ModelScene, ...]
    targets: tuple[tuple[str, TargetShape], ...] = ()
    extent_m: float = 1.0
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def model(self, name: str) -> ModelScene:
        """The model named ``name``; KeyError lists the names."""
        for m in self.models:
            if m.state.name == name:
                return m
        raise KeyError(f"no model {name!r} in the scene; valid: {[m.state.name for m in self.models]}")


def model_kinematics(problem: CalibrationProblem) -> ClosedChainKinematics:
    """A kinematics of the problem's robot and parameters of its own, to evaluate models on
    without touching the problem's (a solver may be using it)."""
    kin = problem.kinematics
    return ClosedChainKinematics(kin.robot, kin.parameters, base_position=kin.base_position)


def magnification_for(errors_m: np.ndarray, extent_m: float) -> float:
    """A round factor (1, 2 or 5 times a power of ten, at least 1) that draws the 90th-percentile
    error about 5 % of the scene's size; 1 when there is no error."""
    errors = np.asarray(errors_m, dtype=float)
    errors = errors[np.isfinite(errors)]
    typical = float(np.percentile(errors, 90)) if errors.size else 0.0
    if not typical > 0.0:
        return 1.0
    wanted = _ERROR_FRACTION * extent_m / typical
    if wanted <= 1.0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(wanted))
    return max(step * power for step in (1.0, 2.0, 5.0) if step * power <= wanted)


def _pose_rows(problem: CalibrationProblem) -> list[tuple[int, int]]:
    """``(file, row)`` of the first row read at each pose."""
    first: dict[int, tuple[int, int]] = {}
    for index, of_rows in enumerate(problem.poses.of_rows):
        for row, pose in enumerate(of_rows):
            first.setdefault(int(pose), (index, row))
    return [first[k] for k in range(len(problem.poses))]


def _observers(problem: CalibrationProblem) -> tuple[str, ...]:
    """The declared frames and every measurement's observer, in order, once each."""
    robot = problem.kinematics.robot
    names = [f.name for f in robot.declared_frames]
    names += [d.measurement.observer for d in problem.data if d.measurement.observer != WORLD]
    return tuple(dict.fromkeys(names))


def _joint_origins(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """(njoints - 1, 3) world origins of the joints at ``q`` [m]: what the robot spans."""
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    return np.array([data.oMi[j].translation for j in range(1, model.njoints)]).reshape(-1, 3)


def _to_world(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) given in frames of world placements T (N, 4, 4), in the world."""
    return np.einsum("nij,nj->ni", T[:, :3, :3], points) + T[:, :3, 3]


def _placements(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(positions), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rotations, positions
    return T


def _model_scene(
    problem: CalibrationProblem, state: ModelState, kinematics: ClosedChainKinematics,
    pose_rows: Sequence[tuple[int, int]], observers: Sequence[str],
) -> tuple[ModelScene, list[tuple[str, TargetShape]]]:
    """One model's scene, its magnification not chosen yet (NaN), and its targets in the world."""
    own = problem.measurement_keys
    kinematics.set_parameters({k: v for k, v in state.values.items() if k not in own})
    sigma = problem.sigma
    layers, targets = [], []
    for index, data in enumerate(problem.data):
        m = data.measurement
        try:
            frames = m.frames_at(kinematics, data.actuated, ())
        except RowError as err:
            raise SolverError(f"{data.where(err.row)}: {err.cause} (model {state.label})") from err
        offset = m.bias_sign * state.values.get(m.bias_key, 0.0) if m.bias_key else 0.0
        drawn = m.drawing(frames, data.observed, offset)
        if m.observer == WORLD:
            T = np.tile(np.eye(4), (len(data), 1, 1))
        else:
            T = _placements(*kinematics.frame_placements_many(m.observer, data.actuated))
        turn = None if drawn.predicted_rotation is None else T[:, :3, :3]
        z = np.sqrt(np.mean((drawn.residual / sigma[index]) ** 2, axis=1))
        flagged = np.array([(index, row) in state.outliers for row in range(len(data))], dtype=bool)
        layers.append(MeasurementLayer(
            m.name, m.kind, data.source, tuple(data.lines), np.asarray(problem.poses.of_rows[index]).copy(),
            _to_world(T, drawn.origin), _to_world(T, drawn.predicted), _to_world(T, drawn.measured),
            None if turn is None else turn @ drawn.predicted_rotation,
            None if turn is None else turn @ drawn.measured_rotation,
            np.array(drawn.residual), z, flagged,
        ))
        for shape in m.target_shapes():
            # the observer's placement at the first row: a target is fixed in the world
            R, o = T[0, :3, :3], T[0, :3, 3]
            targets.append((m.name, TargetShape(R @ shape.point + o, R @ shape.normal, shape.radius)))
    q = np.array([kinematics.solve(problem.data[f].actuated[r]) for f, r in pose_rows]).reshape(len(pose_rows), -1)
    frames_at = {name: np.empty((len(q), 4, 4)) for name in observers}
    data = kinematics.model.createData()
    for k, qk in enumerate(q):
        pin.forwardKinematics(kinematics.model, data, qk)
        for name in observers:
            frames_at[name][k] = pin.updateFramePlacement(kinematics.model, data, kinematics.model.getFrameId(name)).homogeneous
    return ModelScene(state, pin.Model(kinematics.model), q, tuple(layers), frames_at, math.nan), targets


def calibration_scene(
    problem: CalibrationProblem,
    states: Sequence[ModelState],
    *,
    title: str = "",
    kinematics: Mapping[str, ClosedChainKinematics] | None = None,
) -> CalibrationScene:
    """Evaluate every row of a problem under each model.

    Args:
        problem: The calibration problem (its rows, its noise in use); its own kinematics is
            not touched.
        states: The models, the first drawn solid.
        title: The scene's title (default: the problem's source and robot).
        kinematics: A kinematics per model name to evaluate it with (a live view keeps one);
            default: a new one each (:func:`model_kinematics`).

    Raises:
        SolverError: A row whose loops cannot be closed under a model (names file and row).
    """
    if not states:
        raise ValueError("a scene needs at least one model")
    pose_rows = _pose_rows(problem)
    observers = _observers(problem)
    scenes, targets = [], []
    for state in states:
        kin = (kinematics or {}).get(state.name) or model_kinematics(problem)
        scene, shapes = _model_scene(problem, state, kin, pose_rows, observers)
        scenes.append(scene)
        targets = targets or shapes
    points = [layer.predicted for s in scenes for layer in s.layers]
    points.append(problem.kinematics.base_position[None])
    points += [_joint_origins(s.model, s.q[0]) for s in scenes if len(s.q)]
    stacked = np.concatenate(points)
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    extent = max(float(np.linalg.norm(high - low)), 0.2)
    final = []
    for scene in scenes:
        factor = scene.state.magnification
        if factor is None:
            errors = np.concatenate([layer.error_m for layer in scene.layers]) if scene.layers else np.zeros(0)
            factor = magnification_for(errors, extent)
        final.append(ModelScene(scene.state, scene.model, scene.q, scene.layers, scene.frames, float(factor)))
    robot = problem.kinematics.robot
    return CalibrationScene(
        title or f"{problem.source}: {robot.name}", tuple(problem.poses.names), tuple(final), tuple(targets),
        extent, 0.5 * (low + high),
    )


# ---------------------------------------------------------------- the models of a solution or a result
def nominal_values(problem: CalibrationProblem) -> dict[str, float]:
    """The nominal model's values, SI: every identified key at 0, the known ones as held."""
    return {**dict.fromkeys(problem.keys, 0.0), **problem.known}


def solution_models(solution: CalibrationSolution) -> tuple[ModelState, ModelState]:
    """The calibrated model of a :class:`~identification.project.problem.CalibrationSolution` (its
    outliers marked) and the nominal one, in that order."""
    from delta_pin import unit_scale

    problem = solution.problem
    values = {**problem.known, **{k: v * unit_scale(k) for k, v in solution.fit.estimates.items()}}
    rows = {(d.measurement.name, line): (i, r) for i, d in enumerate(problem.data) for r, line in enumerate(d.lines)}
    flagged = frozenset(rows[(o["measurement"], o["line"])] for o in solution.outliers())
    return (ModelState("calibrated", "calibrated", values, flagged),
            ModelState("nominal", "nominal", nominal_values(problem)))


def result_models(
    problem: CalibrationProblem,
    parameters_mm_deg: Mapping[str, float],
    noise: Mapping[str, Mapping[str, float | None]] | None = None,
    outliers: Sequence[Mapping] = (),
    source: str = "result.json",
) -> tuple[ModelState, ModelState]:
    """The calibrated model of a ``result.json`` and the nominal one, in that order.

    The problem is weighed by the result's noise in use (its ``noise`` section's ``used_mm`` and
    ``used_deg``), so the colours are those of the fit that wrote it.

    Args:
        problem: The project's problem.
        parameters_mm_deg: The result's ``parameters`` (mm, deg); keys absent are 0.
        noise: The result's ``noise``: ``{entry: {used_mm, used_deg, ...}}``.
        outliers: The result's ``outliers``: ``{measurement, line, ...}`` each.
        source: The result file, for messages.

    Raises:
        InputFileError: An outlier naming a measurement or a line the project does not hold.
    """
    from delta_pin import to_si
    from identification.errors import InputFileError

    scale = {}
    for c in problem.components:
        used = (noise or {}).get(c.name, {}).get(f"used_{c.unit}")
        if isinstance(used, (int, float)) and math.isfinite(used) and used > 0.0:
            scale[c.key] = float(used) / (1.0 if c.stated is None else c.stated)
    problem.set_noise_scale(scale)
    rows = {(d.measurement.name, line): (i, r) for i, d in enumerate(problem.data) for r, line in enumerate(d.lines)}
    flagged = set()
    for k, o in enumerate(outliers):
        where = (o.get("measurement"), o.get("line")) if isinstance(o, Mapping) else (None, None)
        if where not in rows:
            raise InputFileError(source, f"outlier {where[0]!r} line {where[1]!r} is not a row of the project; "
                                 "was this result written from another project?", key=f"outliers[{k}]")
        flagged.add(rows[where])
    values = {**problem.known, **to_si(dict(parameters_mm_deg))}
    return (ModelState("calibrated", "calibrated", values, frozenset(flagged)),
            ModelState("nominal", "nominal", nominal_values(problem)))
