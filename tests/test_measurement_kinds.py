"""Every measurement kind of ``MEASUREMENT_TYPES`` against the contract of its base class.

For each kind, on a robot (the UR5 of example-robot-data, or the built-in linear delta for the
bed probe, through its loops) at a non-nominal parameter point:

- its Jacobians by the calibration parameters and by the joint readings equal central finite
  differences of its residual, and its reading offset (``<name>_bias_mm``) enters the problem's
  Jacobian as a finite difference of the problem's residual says;
- the ``[[measurements]]`` table it writes (:meth:`Measurement.to_table`), every key of its own
  set, is read back by ``load_project`` into the same kind (same table, same residuals), with its
  data file written by ``render_measurement_csv`` and read back to the same values;
- an unknown key in its table is refused naming every valid key, a missing required key is named.

The tests run over ``MEASUREMENT_TYPES``: a new kind without an entry in ``CASES`` fails them.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from delta_pin import ClosedChainKinematics, RobotModel, robot_parameters, to_si
from delta_pin.robots import load_robot
from identification.errors import InputFileError, SetupError
from identification.measurements import (
    MEASUREMENT_TYPES,
    ContactMeasurement,
    DistanceMeasurement,
    EdgeMeasurement,
    Measurement,
    PointMeasurement,
    PoseMeasurement,
    RimTarget,
)
from identification.measurements.measurement import COMMON_KEYS
from identification.project import load_project
from identification.project.measurement_files import MeasurementData, read_measurement_csv, render_measurement_csv
from identification.project.problem import CalibrationProblem

#: Per robot: the parameters (mm, deg) the Jacobians are checked by, at these non-nominal values.
PARAMETERS = {
    "ur5": {
        "d_x_mm": 1.2, "d_y_mm": -0.8, "d_z_mm": 0.5, "delta_x_deg": 0.15, "delta_y_deg": -0.1,
        "delta_z_deg": 0.3, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3,
        "wrist_1_joint_off_deg": 0.25, "elbow_joint_pz_mm": 0.6, "wrist_2_joint_rx_deg": 0.5,
        "tool0_py_mm": 2.0, "tool0_rz_deg": -1.0,
    },
    "linear_delta": {
        "d_x_mm": 0.7, "d_z_mm": -0.4, "delta_x_deg": 0.2, "delta_y_deg": -0.15,
        "carriage_1_off_mm": 0.3, "carriage_2_off_mm": -0.5, "tower_1_angle_deg": 0.2,
        "tower_3_radius_mm": 0.8, "rod_2_mm": -0.6, "delta_radius_mm": 0.4, "rod_mm": 0.9,
    },
}
#: Per robot: joint readings (P, n_act), SI. The UR5's have its tool's ray well across the laser's
#: plane and within 0.3 m of both cylinders' rims; the printer's are carriage heights of bed probes.
READINGS = {
    "ur5": np.array([
        [-2.12, 2.35, -0.47, -3.02, -1.45, -0.73], [0.78, 0.55, 3.08, 0.71, -2.1, 2.72],
        [1.4, 1.18, -3.1, 3.03, -1.19, 1.52],
    ]),
    "linear_delta": np.array([[0.1874, 0.1882, 0.1877], [0.1695, 0.1999, 0.1852], [0.1695, 0.1856, 0.1995]]),
}


@dataclass(frozen=True)
class KindCase:
    """A measurement kind set up on a robot, to check it against its contract.

    Attributes:
        robot: ``"ur5"`` (example-robot-data) or a built-in robot's name (a key of ``PARAMETERS``).
        measurement: The kind, with every key of its table (own and noise) set to a value that
            is not its default.
        observed: The rows' own values (P, k), SI, from what an exact sensor reads at the
            parameter point (P, rows); an offset from it keeps the residual away from zero.
        refused: Own values (file units) of one row the kind refuses in a data file, and a part
            of the message; None for kinds that accept any finite number.
    """

    robot: str
    measurement: Measurement
    observed: Callable[[np.ndarray], np.ndarray]
    refused: tuple[tuple[float, ...], str] | None = None


CASES = {
    "point": KindCase("ur5", PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.10), noise_mm=0.02, noise_deg=0.1),
                      lambda exact: exact + 0.003),
    "pose": KindCase("ur5", PoseMeasurement("camera", "tool0", noise_mm=0.05, noise_deg=0.02),
                     lambda exact: exact + 0.01),
    "distance": KindCase(
        "ur5", DistanceMeasurement("laser", "tool0", (0.1, -0.2, -0.3), (0.2, 0.1, 1.0), noise_mm=0.01, noise_deg=1.0),
        lambda exact: exact - 0.002,
    ),
    "contact": KindCase(
        "linear_delta",
        ContactMeasurement("bed", "effector", (0.01, -0.02, -0.03), (0.0, 0.0, 0.02), (0.05, -0.02, 1.0), noise_mm=0.01,
                           noise_deg=0.5),
        lambda exact: np.zeros((len(exact), 0)),
    ),
    "edge": KindCase(
        "ur5",
        EdgeMeasurement("edges", "tool0", [
            RimTarget((0.3, 0.2, -0.3), 0.02, (0.1, -0.2, 1.0)), RimTarget((-0.25, 0.1, 0.05), 0.015, (0.0, 0.3, 1.0)),
        ], noise_deg=0.01, noise_mm=0.02),
        lambda exact: np.array([[0.0], [1.0], [1.0]]),
        refused=((2.0,), "target 2 is not a cylinder index of the set-up (0 to 1)"),
    ),
}


def test_every_kind_has_a_case():
    assert sorted(CASES) == sorted(MEASUREMENT_TYPES), "add a KindCase to CASES for every measurement kind"
    for name, cls in MEASUREMENT_TYPES.items():
        assert cls.kind == name
        assert type(CASES[name].measurement) is cls, name


def _case(kind: str) -> KindCase:
    if kind not in CASES:
        pytest.fail(f"measurement kind {kind!r} has no KindCase in CASES of {Path(__file__).name}")
    return CASES[kind]


@pytest.fixture
def robot_of(request) -> Callable[[str], tuple[RobotModel, str]]:
    """The robot of a case, and its ``model`` entry in ``calibration.toml``."""
    def load(name: str) -> tuple[RobotModel, str]:
        if name == "ur5":
            urdf = request.getfixturevalue("ur5_urdf")
            return _ur5(urdf), str(urdf)
        return load_robot(name), name
    return load


_ROBOTS: dict[Path, RobotModel] = {}


def _ur5(urdf: Path) -> RobotModel:
    if urdf not in _ROBOTS:
        _ROBOTS[urdf] = load_robot(urdf)
    return _ROBOTS[urdf]


def _set_up(case: KindCase, robot: RobotModel):
    """The kinematics at the case's parameter point, its readings and its rows' own values."""
    values = to_si(PARAMETERS[case.robot])
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, values))
    kinematics.set_parameters(values)
    readings = READINGS[case.robot]
    exact = []
    for q in readings:
        kinematics.solve(q)
        exact.append(case.measurement.reading(kinematics))
    observed = np.asarray(case.observed(np.array(exact)), dtype=float).reshape(len(readings), -1)
    return kinematics, values, readings, observed


def _values(measurement, kinematics, readings, observed, parameters) -> np.ndarray:
    kinematics.set_parameters(parameters)
    return measurement.residuals(kinematics.frame_derivatives_many(measurement.frame, readings, ()), observed).value


@pytest.mark.parametrize("kind", sorted(MEASUREMENT_TYPES))
def test_jacobians_match_central_differences(kind, robot_of):
    case = _case(kind)
    measurement = case.measurement
    kinematics, values, readings, observed = _set_up(case, robot_of(case.robot)[0])
    keys = tuple(values)
    exact = measurement.residuals(kinematics.frame_derivatives_many(measurement.frame, readings, keys), observed)
    assert exact.value.shape == (len(readings), measurement.rows)
    assert np.all(np.abs(exact.value) < 0.5)  # m, rad: the rows are usable (no ray along its plane)
    # 1e-5 (m, rad): the loops close to ~1e-12 m, which a smaller step would amplify
    h = 1e-5
    for column, key in enumerate(keys):
        plus = _values(measurement, kinematics, readings, observed, {**values, key: values[key] + h})
        minus = _values(measurement, kinematics, readings, observed, {**values, key: values[key] - h})
        np.testing.assert_allclose(exact.d_parameters[..., column], (plus - minus) / (2 * h), atol=1e-7, err_msg=key)
    assert np.max(np.abs(exact.d_parameters)) > 0.1  # something was compared
    for joint in range(readings.shape[1]):
        step = np.zeros(readings.shape[1])
        step[joint] = h
        plus = _values(measurement, kinematics, readings + step, observed, values)
        minus = _values(measurement, kinematics, readings - step, observed, values)
        np.testing.assert_allclose(exact.d_actuated[..., joint], (plus - minus) / (2 * h), atol=1e-7,
                                   err_msg=f"joint {joint}")


@pytest.mark.parametrize("kind", sorted(MEASUREMENT_TYPES))
def test_reading_offset_matches_central_differences(kind, robot_of):
    case = _case(kind)
    measurement = case.measurement
    if not measurement.bias_sign:
        assert measurement.bias_key is None
        return
    kinematics, values, readings, observed = _set_up(case, robot_of(case.robot)[0])
    data = MeasurementData(measurement, readings, observed, "data.csv", tuple(range(2, 2 + len(readings))))
    keys = (*values, measurement.bias_key)
    problem = CalibrationProblem(kinematics, [data], keys, {}, {}, {})
    x = np.array([*values.values(), 0.4e-3])
    _, jacobian = problem.evaluate(x)
    h = 1e-6
    step = np.zeros(len(x))
    step[-1] = h
    numeric = (problem.evaluate(x + step)[0] - problem.evaluate(x - step)[0]) / (2 * h)
    np.testing.assert_allclose(jacobian[:, -1], numeric, rtol=1e-7)
    assert np.all(np.abs(numeric) > 0.0)


# ------------------------------------------------------------------ the project file's table
def _toml(value: Any) -> str:
    """A value as TOML (strings, numbers, lists, inline tables)."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(float(value))


def _write_project(folder: Path, model: str, table: dict[str, Any]) -> Path:
    lines = ["[robot]", f"model = {_toml(model)}", "", "[parameters]", 'identify = ["d_x_mm"]', "",
             "[[measurements]]", *(f"{key} = {_toml(value)}" for key, value in table.items()), 'data = "data.csv"']
    path = folder / "calibration.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _assert_same_table(got: Any, expected: Any, where: str = "") -> None:
    if isinstance(expected, dict):
        assert isinstance(got, dict) and list(got) == list(expected), where
        for key in expected:
            _assert_same_table(got[key], expected[key], f"{where}.{key}")
    elif isinstance(expected, list):
        assert isinstance(got, list) and len(got) == len(expected), where
        for k, (a, b) in enumerate(zip(got, expected)):
            _assert_same_table(a, b, f"{where}[{k}]")
    elif isinstance(expected, str):
        assert got == expected, where
    else:
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12), where


@pytest.mark.parametrize("kind", sorted(MEASUREMENT_TYPES))
def test_table_and_data_file_read_back_into_the_same_kind(kind, robot_of, tmp_path):
    case = _case(kind)
    measurement = case.measurement
    robot, model = robot_of(case.robot)
    table = measurement.to_table()
    own = set(table) - set(COMMON_KEYS)
    assert set(measurement.required_keys) <= own <= set(measurement.table_keys()), sorted(own)
    assert own == {*measurement.required_keys, *measurement.optional_keys}, "the case leaves a key of the kind unset"
    assert {"noise_mm", "noise_deg"} <= set(table), "the case leaves a noise unset"
    kinematics, _, readings, observed = _set_up(case, robot)
    (tmp_path / "data.csv").write_text(render_measurement_csv(robot, measurement, readings, observed))
    data = load_project(_write_project(tmp_path, model, table)).measurements[0]
    read = data.measurement
    assert type(read) is type(measurement)
    _assert_same_table(read.to_table(), table)
    np.testing.assert_allclose(data.actuated, readings, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(data.observed, observed, rtol=1e-15, atol=1e-15)
    frames = kinematics.frame_derivatives_many(measurement.frame, readings, ())
    np.testing.assert_allclose(read.residuals(frames, observed).value, measurement.residuals(frames, observed).value,
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kind", sorted(MEASUREMENT_TYPES))
def test_unknown_and_missing_keys_are_refused_naming_the_valid_ones(kind, robot_of, tmp_path):
    case = _case(kind)
    measurement = case.measurement
    model = robot_of(case.robot)[1]
    table = measurement.to_table()
    # the tables are read before the data files: none is needed
    with pytest.raises(SetupError) as caught:
        load_project(_write_project(tmp_path, model, {**table, "colour": "red"}))
    valid = ", ".join(sorted({*COMMON_KEYS, *measurement.required_keys, *measurement.optional_keys}))
    assert str(caught.value).endswith(f"calibration.toml: measurements[0].colour: unknown key 'colour'; valid: {valid}")
    for key in measurement.required_keys:
        with pytest.raises(SetupError, match=rf"measurements\[0\]\.{key}: missing key$"):
            load_project(_write_project(tmp_path, model, {k: v for k, v in table.items() if k != key}))


@pytest.mark.parametrize("kind", sorted(MEASUREMENT_TYPES))
def test_a_value_the_kind_refuses_names_the_file_row_and_column(kind, robot_of, tmp_path):
    case = _case(kind)
    if case.refused is None:
        return
    robot, _ = robot_of(case.robot)
    measurement = case.measurement
    readings = READINGS[case.robot][:2]
    good = measurement.from_file_units(np.zeros(len(measurement.columns)))
    bad = measurement.from_file_units(case.refused[0])
    path = tmp_path / "data.csv"
    path.write_text(render_measurement_csv(robot, measurement, readings, np.array([good, bad])))
    with pytest.raises(InputFileError) as caught:
        read_measurement_csv(path, robot, measurement)
    assert str(caught.value) == f"{path} row 2 (line 3): {case.refused[1]}"
    assert caught.value.key == measurement.columns[0]


def test_the_guide_quotes_the_code_as_it_is():
    """``docs/adding_a_measurement_kind.md`` walks through real code: each line it quotes is a
    line of the kinds it names or of this file."""
    root = Path(__file__).resolve().parents[1]
    guide = (root / "docs" / "adding_a_measurement_kind.md").read_text()
    sources = [root / "identification" / "measurements" / name for name in ("contact.py", "edge.py")]
    lines = {line.strip() for path in (*sources, Path(__file__)) for line in path.read_text().splitlines()}
    blocks = re.findall(r"```python\n(.*?)```", guide, flags=re.S)
    assert len(blocks) >= 5
    for block in blocks:
        for line in block.splitlines():
            assert not line.strip() or line.strip() in lines, line
