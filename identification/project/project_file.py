"""A calibration project of any robot: the ``calibration.toml`` file and what it names.

:func:`load_project` reads the project file (the robot and its loops, the parameters to
identify, known values, priors and bounds, and one table per measurement file) into a
:class:`CalibrationProject`; :meth:`CalibrationProject.problem` builds its
:class:`~identification.project.problem.CalibrationProblem`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from delta_pin import ClosedChainKinematics, DeltaPinError, RobotModel, robot_parameters, unit_scale
from delta_pin.calibration_parameters import GROUPS, expand_keys, group_keys, offset_key
from delta_pin.errors import JointRoleError
from delta_pin.joint_compliance import Payload, compliance_joint, is_compliance_key
from delta_pin.joint_roles import select_joints
from delta_pin.robots import load_robot
from identification.errors import SetupError
from identification.measurements import MEASUREMENT_TYPES, Measurement
from identification.outputs.toml_files import TomlReader
from identification.project.measurement_files import MeasurementData, read_measurement_csv
from identification.project.problem import CalibrationProblem

__all__ = ["OWN_CANDIDATE", "CalibrationProject", "ModelCandidate", "load_project"]

_TOP_KEYS = {"robot", "frames", "parameters", "measurements", "fit"}
_FRAME_KEYS = {"name", "parent", "position_mm", "rpy_deg"}
_ROBOT_KEYS = {"model", "loops", "base_position_mm", "geometry", "payload", "actuated", "hold"}
#: Keys of a payload table (``[robot] payload``, a measurement's ``payload``); the first two required.
_PAYLOAD_KEYS = ("frame", "mass_kg", "com_mm")
_PARAMETER_KEYS = {"identify", "known", "prior", "bounds", "candidates"}
#: The name model selection gives the project's own ``identify`` among the candidates.
OWN_CANDIDATE = "identify"
_FIT_KEYS = {"max_evaluations", "threads"}
#: Largest magnitude accepted for a length in the project file, in mm.
_LARGEST_MM = 1e6


# ------------------------------------------------------------------ reading the project file
@dataclass(frozen=True)
class ModelCandidate:
    """One parameter set model selection weighs (``[parameters] candidates``, or ``identify``).

    Attributes:
        name: The candidate's name (:data:`OWN_CANDIDATE` for the project's own ``identify``).
        items: Its keys and groups as written.
        keys: The keys, groups expanded, in order (the order decides which are dropped).
    """

    name: str
    items: tuple[str, ...]
    keys: tuple[str, ...]


@dataclass(frozen=True)
class CalibrationProject:
    """What ``calibration.toml`` states, read and checked.

    Attributes:
        path: The project file.
        robot: The robot (built-in or URDF, loops from the URDF or the sidecar).
        base_position: Nominal base origin in the world, in [m].
        identify: The keys to identify, groups expanded, in order.
        known: Values held during the fit, SI.
        prior: ``{key: (value, std)}`` measured values of identified keys, SI.
        bounds: ``{key: (low, high)}`` the estimates must stay inside, SI.
        measurements: One :class:`MeasurementData` per measurement table, in file order.
        max_evaluations: ``[fit] max_evaluations``: the solver's budget, or None for the default
            (:func:`~identification.project.problem.default_max_evaluations`).
        threads: ``[fit] threads``: BLAS threads of the fit's linear algebra (default 1).
        candidates: ``[parameters] candidates``, in file order (model selection weighs them
            beside ``identify``).
        identify_items: ``identify`` as written, groups unexpanded (empty: as ``identify``).
    """

    path: str
    robot: RobotModel
    base_position: tuple[float, float, float]
    identify: tuple[str, ...]
    known: dict[str, float]
    prior: dict[str, tuple[float, float]]
    bounds: dict[str, tuple[float, float]]
    measurements: tuple[MeasurementData, ...]
    max_evaluations: int | None = None
    threads: int = 1
    candidates: tuple[ModelCandidate, ...] = ()
    identify_items: tuple[str, ...] = ()

    def own_candidate(self) -> ModelCandidate:
        """The project's own ``identify`` as a candidate named :data:`OWN_CANDIDATE`."""
        return ModelCandidate(OWN_CANDIDATE, self.identify_items or self.identify, self.identify)

    def kinematics(self) -> ClosedChainKinematics:
        """Kinematics with every identified and known parameter, at the known values."""
        own = {m.measurement.bias_key for m in self.measurements if m.measurement.bias_key}
        keys = tuple(k for k in (*self.identify, *self.known) if k not in own and not is_compliance_key(k))
        kinematics = ClosedChainKinematics(
            self.robot, robot_parameters(self.robot, dict.fromkeys(keys)), base_position=self.base_position
        )
        kinematics.set_parameters({k: v for k, v in self.known.items() if k in keys})
        return kinematics

    def problem(
        self,
        keys: Sequence[str] | None = None,
        rows: Mapping[int, Sequence[int]] | None = None,
        kinematics: ClosedChainKinematics | None = None,
    ) -> CalibrationProblem:
        """The least-squares problem on some keys (default: ``identify``) and rows.

        Args:
            keys: The keys to identify (a subset of ``identify``).
            rows: ``{measurement index: row indices}`` to use (default: every row).
            kinematics: Reuse a kinematics object made by :meth:`kinematics`.
        """
        data = tuple(
            m.subset(rows[i]) if rows is not None and i in rows else m
            for i, m in enumerate(self.measurements)
        )
        return CalibrationProblem(
            kinematics or self.kinematics(), data, tuple(keys or self.identify), self.known,
            self.prior, self.bounds, self.path, max_evaluations=self.max_evaluations, threads=self.threads,
        )


def load_project(path: str | PathLike[str]) -> CalibrationProject:
    """Read and check a ``calibration.toml``.

    Raises:
        SetupError: Malformed TOML, an unknown or missing key, a bad value (names the key).
        InputFileError: A data file that cannot be used (names the file, row and column).
    """
    path = Path(path)
    reader = TomlReader(path, largest=_LARGEST_MM * 1e3)
    document = reader.load()
    reader.table(document, "", _TOP_KEYS)
    for required in ("robot", "parameters", "measurements"):
        if required not in document:
            raise reader.error(f"missing [{required}]")
    folder = path.parent
    robot, base_position = _read_robot(reader, document["robot"], folder)
    robot = _read_frames(reader, document.get("frames", []), robot)
    tables = document["measurements"]
    if not isinstance(tables, list) or not tables:
        raise reader.error("must hold at least one [[measurements]] table", "measurements")
    configured = []
    names: set[str] = set()
    payload = _read_payload(reader, document["robot"].get("payload"), "robot.payload", robot)
    payloads = []
    for index, table in enumerate(tables):
        measurement, data_path = _read_measurement(reader, table, index, robot)
        payloads.append(_read_payload(reader, table.get("payload"), f"measurements[{index}].payload", robot) or payload)
        if measurement.name in names:
            raise reader.error(f"name {measurement.name!r} repeats", f"measurements[{index}].name")
        names.add(measurement.name)
        configured.append((measurement, data_path))
    own_keys = {m.bias_key for m, _ in configured if m.bias_key}
    identify, known, prior, bounds, candidates = _read_parameters(reader, document["parameters"], robot, own_keys)
    max_evaluations, threads = _read_fit(reader, document.get("fit", {}))
    measurements = [read_measurement_csv(folder / data_path, robot, m) for m, data_path in configured]
    measurements = [replace(m, payload=p) for m, p in zip(measurements, payloads)]
    return CalibrationProject(
        str(path), robot, tuple(base_position), identify, known, prior, bounds, tuple(measurements),
        max_evaluations, threads, candidates, tuple(document["parameters"]["identify"]),
    )


def _read_fit(reader: TomlReader, table: Any) -> tuple[int | None, int]:
    """``[fit]``: ``max_evaluations``, a whole number of residual evaluations (at least 1, default
    None: the default budget), and ``threads``, the BLAS threads of the fit (at least 1, default 1)."""
    reader.table(table, "fit", _FIT_KEYS)
    max_evaluations = None
    if "max_evaluations" in table:
        max_evaluations = table["max_evaluations"]
        if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
            raise reader.error(
                f"must be a whole number of evaluations, at least 1, got {max_evaluations!r}", "fit.max_evaluations"
            )
    threads = table.get("threads", 1)
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise reader.error(f"must be a whole number of threads, at least 1, got {threads!r}", "fit.threads")
    return max_evaluations, threads


def _read_robot(reader: TomlReader, table: Any, folder: Path) -> tuple[RobotModel, np.ndarray]:
    from delta_pin.robots.registry import BUILTIN_ROBOTS, builtin_robot

    reader.table(table, "robot", _ROBOT_KEYS)
    if "model" not in table:
        raise reader.error("missing key", "robot.model")
    model = reader.string(table["model"], "robot.model")
    base = reader.vector(table.get("base_position_mm", [0.0, 0.0, 0.0]), "robot.base_position_mm", 3) * 1e-3
    loops = table.get("loops")
    geometry = None
    if "geometry" in table:
        geometry = _read_geometry(reader, table["geometry"], model, BUILTIN_ROBOTS, builtin_robot)
    try:
        if model in BUILTIN_ROBOTS:
            if loops is not None:
                raise reader.error(f"a built-in robot ({model}) has its loops already", "robot.loops")
            robot = load_robot(model, geometry=geometry)
        else:
            urdf = folder / model
            if not urdf.is_file():
                raise reader.error(
                    f"{model!r} is neither a built-in robot ({', '.join(BUILTIN_ROBOTS)}) nor a file "
                    f"(looked for {urdf})", "robot.model",
                )
            if loops is not None:
                sidecar = folder / reader.string(loops, "robot.loops")
                if not sidecar.is_file():
                    raise reader.error(f"no such file {sidecar}", "robot.loops")
                robot = load_robot(urdf, loops=sidecar)
            else:
                robot = load_robot(urdf)
    except DeltaPinError as err:
        raise SetupError(reader.path, f"robot.model: {err}", key="robot.model") from err
    if "actuated" in table or "hold" in table:
        robot = _read_joint_roles(reader, table, robot)
    return robot, base


def _read_frames(reader: TomlReader, tables: Any, robot: RobotModel) -> RobotModel:
    """``[[frames]]``: frames the URDF lacks (a marker, a tracker, a camera), added to the robot."""
    from delta_pin.declared_frames import WORLD, DeclaredFrame, with_declared_frames

    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise reader.error("must be [[frames]] tables", "frames")
    names = [t.get("name") for t in tables]
    frames = []
    for index, table in enumerate(tables):
        where = f"frames[{index}]"
        reader.table(table, where, _FRAME_KEYS)
        for key in ("name", "parent"):
            if key not in table:
                raise reader.error("missing key", f"{where}.{key}")
        name = reader.string(table["name"], f"{where}.name")
        if name == WORLD or robot.model.existFrame(name):
            raise reader.error(f"{name!r} is already a frame of {robot.name}; choose another name", f"{where}.name")
        if names.count(name) > 1:
            raise reader.error(f"name {name!r} repeats", f"{where}.name")
        parent = reader.string(table["parent"], f"{where}.parent")
        if parent == name:
            raise reader.error(f"frame {name!r} cannot be its own parent", f"{where}.parent")
        if parent != WORLD and not robot.model.existFrame(parent) and parent not in names:
            declared = [n for n in names if isinstance(n, str)]
            raise reader.error(
                f"{parent!r} is neither {WORLD!r}, a frame of {robot.name} nor a declared frame; valid: "
                f"{', '.join((WORLD, *robot.frame_names, *declared))}", f"{where}.parent",
            )
        position = reader.vector(table.get("position_mm", [0.0, 0.0, 0.0]), f"{where}.position_mm", 3) * 1e-3
        rpy = reader.vector(table.get("rpy_deg", [0.0, 0.0, 0.0]), f"{where}.rpy_deg", 3) * (math.pi / 180.0)
        frames.append(DeclaredFrame(name, parent, tuple(map(float, position)), tuple(map(float, rpy))))
    try:
        return with_declared_frames(robot, frames)
    except DeltaPinError as err:
        raise reader.error(str(err), "frames") from err


def _read_joint_roles(reader: TomlReader, table: Any, robot: RobotModel) -> RobotModel:
    """``[robot] actuated`` (the joints the files read) and ``hold = { joint = value }`` (deg for a
    revolute or continuous joint, mm for a prismatic one): the other joints held out of the model."""
    actuated = None
    if "actuated" in table:
        actuated = table["actuated"]
        if not isinstance(actuated, list) or not actuated or not all(isinstance(j, str) for j in actuated):
            raise reader.error("must be a non-empty list of joint names", "robot.actuated")
    given = table.get("hold", {})
    values = reader.table(given, "robot.hold", set(given) if isinstance(given, dict) else set())
    hold = {}
    for joint, value in values.items():
        number = float(reader.number(value, f"robot.hold.{joint}"))
        # a name that is no joint keeps its number: select_joints names the valid ones
        hold[joint] = number * unit_scale(offset_key(robot, joint)) if joint in robot.joint_names else number
    try:
        return select_joints(robot, actuated, hold)
    except JointRoleError as err:
        key = f"robot.hold.{err.joint}" if err.key == "hold" else "robot.actuated"
        raise reader.error(err.reason, key) from err


def _read_geometry(reader: TomlReader, table: Any, model: str, names: Sequence[str], builtin: Callable) -> Any:
    """``[robot] geometry``: a built-in robot's own nominal dimensions, the keys it declares."""
    takes = [name for name in names if builtin(name).geometry_from is not None]
    if model not in takes:
        raise reader.error(f"only for a built-in robot that takes one ({', '.join(takes)}), not {model!r}",
                           "robot.geometry")
    robot = builtin(model)
    reader.table(table, "robot.geometry", robot.geometry_keys)
    values = {
        key: reader.numbers(value, f"robot.geometry.{key}") if isinstance(value, list)
        else reader.number(value, f"robot.geometry.{key}", positive=key.endswith("_mm"))
        for key, value in table.items()
    }
    try:
        return robot.geometry_from(values)
    except DeltaPinError as err:
        raise reader.error(str(err), "robot.geometry") from err


def _read_parameters(reader: TomlReader, table: Any, robot: RobotModel, own_keys: set[str]):
    reader.table(table, "parameters", _PARAMETER_KEYS)
    items = table.get("identify")
    if not isinstance(items, list) or not items or not all(isinstance(i, str) for i in items):
        raise reader.error("must be a non-empty list of keys and groups", "parameters.identify")
    try:
        identify = expand_keys(robot, items)
        robot_parameters(robot, _placement_keys(robot, identify, own_keys))
    except DeltaPinError as err:
        raise SetupError(reader.path, f"parameters.identify: {err}", key="parameters.identify") from err
    known_table = reader.table(table.get("known", {}), "parameters.known", set(table.get("known", {})))
    known = {}
    for key, value in known_table.items():
        where = f"parameters.known.{key}"
        if key in GROUPS:
            raise reader.error("a group cannot be held at one value; list its keys", where)
        try:
            robot_parameters(robot, _placement_keys(robot, [key], own_keys))
        except DeltaPinError as err:
            raise SetupError(reader.path, f"{where}: {err}", key=where) from err
        if key in identify:
            raise reader.error("is also in identify: a key is either identified or known", where)
        known[key] = reader.number(value, where) * unit_scale(key)
    prior = {}
    for key, value in reader.table(table.get("prior", {}), "parameters.prior", set(table.get("prior", {}))).items():
        where = f"parameters.prior.{key}"
        if key not in identify:
            raise reader.error("a prior needs the key in identify", where)
        pair = reader.vector(value, where, 2)
        if pair[1] <= 0.0:
            raise reader.error(f"the std must be positive, got {pair[1]:g}", where)
        prior[key] = (pair[0] * unit_scale(key), pair[1] * unit_scale(key))
    bounds = {}
    for key, value in reader.table(table.get("bounds", {}), "parameters.bounds", set(table.get("bounds", {}))).items():
        where = f"parameters.bounds.{key}"
        if key not in identify:
            raise reader.error("a bound needs the key in identify", where)
        pair = reader.vector(value, where, 2)
        if not pair[0] < pair[1]:
            raise reader.error(f"needs low < high, got {pair[0]:g}, {pair[1]:g}", where)
        if not pair[0] <= 0.0 <= pair[1]:
            raise reader.error("must contain 0, the nominal value the fit starts from", where)
        bounds[key] = (pair[0] * unit_scale(key), pair[1] * unit_scale(key))
    candidates = _read_candidates(reader, table.get("candidates", {}), robot, own_keys, known)
    return identify, known, prior, bounds, candidates


def _placement_keys(robot: RobotModel, keys: Sequence[str], own_keys: set[str]) -> list[str]:
    """The keys the kinematics places: the measurements' own keys and the joints' compliances
    (checked here: an actuated joint of an open chain) left out.

    Raises:
        DeltaPinError: A compliance key the robot cannot take (names the key).
    """
    for key in keys:
        if is_compliance_key(key):
            compliance_joint(robot, key)
    return [k for k in keys if k not in own_keys and not is_compliance_key(k)]


def _read_payload(reader: TomlReader, table: Any, where: str, robot: RobotModel) -> Payload | None:
    """A payload table ``{ frame, mass_kg, com_mm = [x, y, z] }`` (``com_mm`` in that frame, default
    its origin), or None when absent."""
    if table is None:
        return None
    reader.table(table, where, _PAYLOAD_KEYS, required=_PAYLOAD_KEYS[:2])
    frame = reader.string(table["frame"], f"{where}.frame")
    if not robot.model.existFrame(frame):
        raise reader.error(f"frame {frame!r} is not in {robot.name}; valid: {', '.join(robot.frame_names)}",
                           f"{where}.frame")
    mass = reader.number(table["mass_kg"], f"{where}.mass_kg", positive=True)
    com = reader.vector(table.get("com_mm", [0.0, 0.0, 0.0]), f"{where}.com_mm", 3) * 1e-3
    return Payload(frame, float(mass), tuple(float(c) for c in com))


def _read_candidates(
    reader: TomlReader, table: Any, robot: RobotModel, own_keys: set[str], known: Mapping[str, float],
) -> tuple[ModelCandidate, ...]:
    """``[parameters] candidates = { name = [keys and groups], ... }``, each expanded as ``identify`` is."""
    names = set(table) if isinstance(table, dict) else set()
    out = []
    for name, items in reader.table(table, "parameters.candidates", names).items():
        where = f"parameters.candidates.{name}"
        if name == OWN_CANDIDATE:
            raise reader.error(f"the name {OWN_CANDIDATE!r} is the project's own identify among the candidates; "
                               "choose another", where)
        if not isinstance(items, list) or not items or not all(isinstance(i, str) for i in items):
            raise reader.error("must be a non-empty list of keys and groups", where)
        for item in items:
            if "_" not in item and item not in GROUPS and item not in dict(robot.groups):
                # a group name this robot has none of: no key of any robot is a bare word
                raise reader.error(
                    f"{item!r} is not a parameter group of robot {robot.name} (groups: "
                    f"{', '.join((*GROUPS, *dict(robot.groups)))}); list its keys instead", where)
            if item in GROUPS and not group_keys(robot, item):
                raise reader.error(f"group {item!r} has no keys on robot {robot.name}", where)
        try:
            keys = expand_keys(robot, items)
            robot_parameters(robot, _placement_keys(robot, keys, own_keys))
        except DeltaPinError as err:
            raise SetupError(reader.path, f"{where}: {err}", key=where) from err
        held = [k for k in keys if k in known]
        if held:
            raise reader.error(f"{held[0]} is in parameters.known: a key is either identified or known", where)
        out.append(ModelCandidate(name, tuple(items), keys))
    return tuple(out)


def _read_measurement(reader: TomlReader, table: Any, index: int, robot: RobotModel) -> tuple[Measurement, str]:
    """A ``[[measurements]]`` table: its kind builds itself from it; the data file is the project's."""
    where = f"measurements[{index}]"
    if not isinstance(table, dict):
        raise reader.error("must be a table", where)
    kind = table.get("type")
    if kind not in MEASUREMENT_TYPES:
        raise reader.error(f"type {kind!r}; valid: {', '.join(MEASUREMENT_TYPES)}", f"{where}.type")
    measurement = MEASUREMENT_TYPES[kind].from_table(table, reader, where, robot)
    return measurement, reader.string(table["data"], f"{where}.data")
