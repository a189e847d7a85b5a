"""The campaign file layer: setup.toml, plane.csv, edges.csv and parameter JSON.

Round trips are checked against the written values; every bad input must give one
InputFileError whose one-line message names the file, the row and the column or key.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from delta_pin import BASE_KEYS
from delta_pin.robots import OFFSET_KEYS, SENSOR_KEYS
from identification.delta4.files import (
    EdgeReadings,
    PlaneReadings,
    read_edges_csv,
    read_plane_csv,
    write_edges_csv,
    write_plane_csv,
)
from identification.delta4.setup import (
    CampaignSetup,
    Cylinder,
    GridPlan,
    SweepPlan,
    load_setup,
    paper_setup,
    write_setup,
)
from identification.errors import IdentificationError, InputFileError, SetupError
from identification.outputs.text_files import read_parameters_json, write_json

RANGE_M = (0.030, 0.050)
PARAMETER_KEYS = (*BASE_KEYS, *OFFSET_KEYS, *SENSOR_KEYS)

#: The setup.toml example of docs/file_formats.md, without its optional noise.
DOCUMENTED_SETUP = """\
[robot]
model = "delta4"                 # built-in name, or a path to a URDF with loop closures
base_position_mm = [0.0, 0.0, 0.0]

[sensor]
offset_mm = [0.0, 0.0, -90.0]
range_mm = [30.0, 50.0]

[plane]
height_mm = -650.0

[[cylinders]]                    # one table per cylinder; index = order in the file, from 0
center_mm = [200.0, 0.0]
radius_mm = 15.0
top_mm = -610.0

[grid]
height_mm = -520.0
size_mm = [200.0, 200.0]
knots = [10, 10]
samples = 30
theta4_deg = [0.0, 180.0]

[sweep]
radius_mm = 200.0                # circle C_k described by the plate centre
height_mm = -480.0
theta4_deg = [0.0, 180.0]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def expect_error(call, *parts: str, error: type[InputFileError] = InputFileError) -> InputFileError:
    """Run ``call``; it must raise ``error`` with a one-line message holding every part."""
    with pytest.raises(error) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    for part in parts:
        assert part in message, f"{part!r} not in {message!r}"
    return info.value


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ---- setup.toml -----------------------------------------------------------------------------


def test_the_documented_example_reads_in_si(tmp_path: Path) -> None:
    setup = load_setup(write(tmp_path / "setup.toml", DOCUMENTED_SETUP))
    assert setup.robot == "delta4"
    assert setup.sensor_offset == (0.0, 0.0, -0.09)
    assert setup.sensor_range == (0.03, 0.05)
    assert setup.plane_height == -0.65
    assert setup.cylinders == (Cylinder(center=(0.2, 0.0), radius=0.015, top=-0.61),)
    assert setup.grid == GridPlan(height=-0.52, size=(0.2, 0.2), knots=(10, 10), samples=30,
                                  theta4=(0.0, math.pi))
    assert setup.sweep == SweepPlan(radius=0.2, height=-0.48, theta4=(0.0, math.pi))
    assert setup.source == str(tmp_path / "setup.toml")


def test_paper_setup_stand_offs() -> None:
    setup = paper_setup()
    assert len(setup.cylinders) == 8
    for k, cylinder in enumerate(setup.cylinders):
        azimuth = math.radians(45 * k)
        assert cylinder.center == pytest.approx(
            (0.2 * math.cos(azimuth), 0.2 * math.sin(azimuth)), abs=1e-12
        )
    low, high = setup.sensor_range
    mid = (low + high) / 2
    sensor_z = setup.sensor_offset[2]
    assert setup.grid.height + sensor_z - setup.plane_height == pytest.approx(mid)
    assert setup.sweep.height + sensor_z - setup.cylinders[0].top == pytest.approx(mid)


def test_setup_round_trip_is_exact(tmp_path: Path) -> None:
    setup = paper_setup()
    write_setup(setup, tmp_path / "setup.toml")
    assert load_setup(tmp_path / "setup.toml") == setup
    odd = CampaignSetup(
        robot="delta4",
        base_position=(0.1234567890123, -1e-9, 2.0 / 3.0),
        sensor_offset=(1e-7, -0.0, -0.0912345),
        sensor_range=(0.0301, 0.0499),
        plane_height=-0.6499999,
        cylinders=(Cylinder((0.1 / 3, math.sqrt(2) / 7), 0.0151, -0.6123),),
        grid=GridPlan(-0.5, (0.3, 0.1), (3, 1), 1, (0.1, 1.0, -2.5)),
        sweep=None,
    )
    write_setup(odd, tmp_path / "odd.toml")
    assert load_setup(tmp_path / "odd.toml") == odd
    assert listing(tmp_path) == ["odd.toml", "setup.toml"]


def test_setup_defaults_and_optional_sections(tmp_path: Path) -> None:
    text = DOCUMENTED_SETUP.replace("samples = 30\n", "").replace("theta4_deg = [0.0, 180.0]\n", "")
    setup = load_setup(write(tmp_path / "setup.toml", text))
    assert setup.grid.samples == 30
    assert setup.grid.theta4 == (0.0, math.pi)
    assert setup.sweep.theta4 == (0.0, math.pi)
    bare = DOCUMENTED_SETUP.split("[grid]")[0]
    setup = load_setup(write(tmp_path / "bare.toml", bare))
    assert setup.grid is None and setup.sweep is None


def test_setup_urdf_path_relative_to_its_folder(tmp_path: Path) -> None:
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "mine.urdf").write_text("<robot name='x'/>")
    text = DOCUMENTED_SETUP.replace('model = "delta4"', 'model = "robots/mine.urdf"')
    setup = load_setup(write(tmp_path / "setup.toml", text))
    assert setup.robot == str(tmp_path / "robots" / "mine.urdf")
    write_setup(setup, tmp_path / "copy.toml")
    assert load_setup(tmp_path / "copy.toml") == setup
    missing = text.replace("mine.urdf", "theirs.urdf")
    expect_error(lambda: load_setup(write(tmp_path / "s2.toml", missing)),
                 "s2.toml", "robot.model", "theirs.urdf", "delta4", error=SetupError)


@pytest.mark.parametrize(
    ("old", "new", "parts"),
    [
        ("[plane]", "[planes]", ["unknown key 'planes'", "valid: robot, sensor, plane"]),
        ("height_mm = -650.0", "heigth_mm = -650.0",
         ["plane.heigth_mm: unknown key 'heigth_mm'", "valid: height_mm"]),
        ("top_mm = -610.0", "top_mm = -610.0\ncolour = 'red'",
         ["cylinders[0].colour: unknown key 'colour'", "center_mm, radius_mm, top_mm"]),
        ("samples = 30", "samples = 30\nspacing_mm = 3.0", ["grid.spacing_mm: unknown key 'spacing_mm'"]),
        ("range_mm = [30.0, 50.0]\n", "", ["sensor.range_mm: missing key"]),
        ("[sensor]", "[sensorx]", ["unknown key 'sensorx'"]),
        ("radius_mm = 15.0", "radius_mm = -15.0", ["cylinders[0].radius_mm", "-15.0", "positive"]),
        ("range_mm = [30.0, 50.0]", "range_mm = [50.0, 30.0]", ["sensor.range_mm", "minimum"]),
        ("range_mm = [30.0, 50.0]", "range_mm = [30.0]", ["sensor.range_mm", "2 numbers, got 1"]),
        ("offset_mm = [0.0, 0.0, -90.0]", "offset_mm = [0.0, 0.0, nan]",
         ["sensor.offset_mm[2]", "finite"]),
        ("height_mm = -650.0", "height_mm = inf", ["plane.height_mm", "finite"]),
        ("height_mm = -650.0", "height_mm = '-650'", ["plane.height_mm", "must be a number"]),
        ("knots = [10, 10]", "knots = [10, 0]", ["grid.knots[1]", "at least 1"]),
        ("knots = [10, 10]", "knots = [10, 2.5]", ["grid.knots[1]", "integer"]),
        ("samples = 30", "samples = true", ["grid.samples", "integer"]),
        ("size_mm = [200.0, 200.0]\n", "", ["grid.size_mm: missing key"]),
        ('model = "delta4"', "model = 4", ["robot.model", "string"]),
        ("[[cylinders]]", "[cylinders]", ["cylinders", "array of tables"]),
        ("height_mm = -650.0", "height_mm = = -650", ["not valid TOML", "line"]),
    ],
)
def test_setup_bad_input(tmp_path: Path, old: str, new: str, parts: list[str]) -> None:
    assert old in DOCUMENTED_SETUP
    path = write(tmp_path / "setup.toml", DOCUMENTED_SETUP.replace(old, new, 1))
    error = expect_error(lambda: load_setup(path), "setup.toml: ", *parts, error=SetupError)
    assert error.row is None


def test_setup_error_carries_key(tmp_path: Path) -> None:
    path = write(tmp_path / "setup.toml", DOCUMENTED_SETUP.replace("height_mm = -650.0",
                                                             "heigth_mm = -650.0"))
    error = expect_error(lambda: load_setup(path), error=SetupError)
    assert error.key == "plane.heigth_mm"
    assert error.path == str(path)


def test_setup_missing_file(tmp_path: Path) -> None:
    expect_error(lambda: load_setup(tmp_path / "none.toml"), "none.toml", "no such file",
                 error=SetupError)


def test_write_setup_refuses_nan_and_leaves_no_file(tmp_path: Path) -> None:
    setup = paper_setup()
    bad = CampaignSetup(setup.robot, setup.base_position, setup.sensor_offset,
                        setup.sensor_range, float("nan"))
    with pytest.raises(IdentificationError, match="height_mm is nan"):
        write_setup(bad, tmp_path / "setup.toml")
    assert listing(tmp_path) == []


# ---- plane.csv and edges.csv ----------------------------------------------------------------


def random_plane(rng: np.random.Generator, n: int = 50) -> PlaneReadings:
    return PlaneReadings(
        knot=rng.integers(0, 100, n),
        joints=rng.uniform(-math.pi, math.pi, (n, 4)),
        distance=rng.uniform(*RANGE_M, n),
    )


def test_plane_round_trip(tmp_path: Path) -> None:
    readings = random_plane(np.random.default_rng(1))
    path = tmp_path / "plane.csv"
    write_plane_csv(readings, path)
    back = read_plane_csv(path, RANGE_M)
    assert len(back) == len(readings) == 50
    np.testing.assert_array_equal(back.knot, readings.knot)
    np.testing.assert_allclose(np.rad2deg(back.joints), np.rad2deg(readings.joints),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.distance * 1e3, readings.distance * 1e3, rtol=0, atol=1e-9)
    assert back.source == str(path)
    assert listing(tmp_path) == ["plane.csv"]


def test_micrometre_steps_survive(tmp_path: Path) -> None:
    distance = 0.04 + np.array([0.0, 1e-9, 2e-9, 1e-12])  # 1e-6 mm steps and below
    readings = PlaneReadings(np.zeros(4, int), np.zeros((4, 4)), distance)
    write_plane_csv(readings, tmp_path / "plane.csv")
    back = read_plane_csv(tmp_path / "plane.csv")
    np.testing.assert_allclose(np.diff(back.distance * 1e3), [1e-6, 1e-6, -2e-6 + 1e-9],
                               rtol=0, atol=1e-11)


def test_edges_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    readings = EdgeReadings(cylinder=rng.integers(0, 8, 40), joints=rng.normal(0, 1, (40, 4)))
    write_edges_csv(readings, tmp_path / "edges.csv")
    back = read_edges_csv(tmp_path / "edges.csv", n_cylinders=8)
    np.testing.assert_array_equal(back.cylinder, readings.cylinder)
    np.testing.assert_allclose(back.joints, readings.joints, rtol=0, atol=1e-14)


def test_columns_in_any_order(tmp_path: Path) -> None:
    path = write(
        tmp_path / "plane.csv",
        "distance_mm, theta4_deg,knot,theta3_deg,theta2_deg,theta1_deg\n"
        "40.5,180,3,-10.25,20,30\n"
        "\n"
        "35,0,7,1,2,3\n",
    )
    readings = read_plane_csv(path, RANGE_M)
    np.testing.assert_array_equal(readings.knot, [3, 7])
    np.testing.assert_allclose(np.rad2deg(readings.joints), [[30, 20, -10.25, 180], [3, 2, 1, 0]])
    np.testing.assert_allclose(readings.distance, [0.0405, 0.035])
    edges = read_edges_csv(
        write(tmp_path / "edges.csv", "theta4_deg,theta3_deg,theta2_deg,theta1_deg,cylinder\n"
                                      "90,3,2,1,5\n"),
        n_cylinders=8,
    )
    np.testing.assert_array_equal(edges.cylinder, [5])
    np.testing.assert_allclose(np.rad2deg(edges.joints), [[1, 2, 3, 90]])


def test_readings_are_read_only(tmp_path: Path) -> None:
    knot = np.array([1, 2])
    readings = PlaneReadings(knot, np.zeros((2, 4)), np.full(2, 0.04))
    knot[0] = 9
    assert readings.knot[0] == 1
    with pytest.raises(ValueError):
        readings.distance[0] = 1.0
    with pytest.raises(IdentificationError, match=r"joints must have shape \(2, 4\), got \(2, 3\)"):
        PlaneReadings(knot, np.zeros((2, 3)), np.zeros(2))


HEADER = "knot,theta1_deg,theta2_deg,theta3_deg,theta4_deg,distance_mm\n"
GOOD = "0,1,2,3,0,40\n"


@pytest.mark.parametrize(
    ("body", "parts"),
    [
        (GOOD + "1,1,2,3,0,55.2\n",
         ["row 2 (line 3)", "distance_mm 55.2 is outside the sensor range [30, 50] mm"]),
        (GOOD + "1,1,2,3,0,29.999\n", ["row 2", "distance_mm 29.999", "outside"]),
        (GOOD + GOOD + "1,1,nan,3,0,40\n", ["row 3 (line 4)", "theta2_deg nan is not finite"]),
        (GOOD + "1,1,2,inf,0,40\n", ["row 2", "theta3_deg inf is not finite"]),
        (GOOD + "1,1,2,x3,0,40\n", ["row 2", "theta3_deg 'x3' is not a number"]),
        (GOOD + "-1,1,2,3,0,40\n", ["row 2", "knot -1 is negative"]),
        (GOOD + "1.5,1,2,3,0,40\n", ["row 2", "knot '1.5' is not an integer"]),
        (GOOD + "1,1,2,3,0\n", ["row 2", "5 fields, the header has 6"]),
        (GOOD + "1,1,2,3,0,40,7\n", ["row 2", "7 fields"]),
        ("\n" + GOOD + "1,1,2,3,0,\n", ["row 2 (line 4)", "distance_mm '' is not a number"]),
    ],
)
def test_plane_bad_rows(tmp_path: Path, body: str, parts: list[str]) -> None:
    path = write(tmp_path / "plane.csv", HEADER + body)
    error = expect_error(lambda: read_plane_csv(path, RANGE_M), "plane.csv row ", *parts)
    assert error.row is not None and error.line is not None


def test_plane_bad_row_attributes(tmp_path: Path) -> None:
    path = write(tmp_path / "plane.csv", HEADER + GOOD * 11 + "1,1,2,3,0,55.2\n")
    error = expect_error(lambda: read_plane_csv(path, RANGE_M),
                         "plane.csv row 12 (line 13): distance_mm 55.2")
    assert (error.path, error.row, error.line, error.key) == (str(path), 12, 13, "distance_mm")


def test_negative_distance_without_range(tmp_path: Path) -> None:
    path = write(tmp_path / "plane.csv", HEADER + "0,1,2,3,0,-1\n")
    expect_error(lambda: read_plane_csv(path), "plane.csv row 1", "distance_mm -1 is negative")
    assert len(read_plane_csv(write(tmp_path / "far.csv", HEADER + "0,1,2,3,0,99\n"))) == 1


@pytest.mark.parametrize(
    ("text", "parts"),
    [
        ("knot,theta1_deg,theta2_deg,theta4_deg,distance_mm\n0,1,2,0,40\n",
         ["missing column 'theta3_deg'", "knot, theta1_deg"]),
        (HEADER.strip() + ",temperature_c\n0,1,2,3,0,40,20\n",
         ["unknown column 'temperature_c'", "valid: knot, theta1_deg, theta2_deg, theta3_deg, "
                                            "theta4_deg, distance_mm"]),
        ("knot,knot,theta1_deg,theta2_deg,theta3_deg,theta4_deg,distance_mm\n",
         ["column 'knot' appears twice"]),
        ("", ["empty file", "knot,theta1_deg"]),
        ("\n\n", ["empty file"]),
        (HEADER, ["no data rows"]),
        (HEADER + '0,1,2,3,0,"40\n', ["malformed CSV"]),
    ],
)
def test_plane_bad_files(tmp_path: Path, text: str, parts: list[str]) -> None:
    path = write(tmp_path / "plane.csv", text)
    expect_error(lambda: read_plane_csv(path, RANGE_M), "plane.csv", *parts)


def test_missing_file(tmp_path: Path) -> None:
    expect_error(lambda: read_plane_csv(tmp_path / "plane.csv"), "plane.csv: no such file")
    expect_error(lambda: read_edges_csv(tmp_path), "is a folder")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00knot")
    expect_error(lambda: read_edges_csv(tmp_path / "bin.csv"), "bin.csv", "UTF-8")


def test_edges_cylinder_index(tmp_path: Path) -> None:
    header = "cylinder,theta1_deg,theta2_deg,theta3_deg,theta4_deg\n"
    path = write(tmp_path / "edges.csv", header + "0,1,2,3,0\n9,1,2,3,0\n")
    error = expect_error(lambda: read_edges_csv(path, n_cylinders=8),
                         "edges.csv row 2 (line 3): unknown cylinder index 9 "
                         "(the setup has 8: 0..7)")
    assert error.key == "cylinder"
    assert len(read_edges_csv(path)) == 2
    expect_error(lambda: read_edges_csv(path, n_cylinders=0), "row 1", "the setup has none")
    bad = write(tmp_path / "e2.csv", header + "x,1,2,3,0\n")
    expect_error(lambda: read_edges_csv(bad), "e2.csv row 1", "cylinder 'x' is not an integer")
    extra = write(tmp_path / "e3.csv", header.strip() + ",distance_mm\n0,1,2,3,0,40\n")
    expect_error(lambda: read_edges_csv(extra), "e3.csv", "unknown column 'distance_mm'")


def test_csv_writers_refuse_nan_and_keep_old_file(tmp_path: Path) -> None:
    path = write(tmp_path / "plane.csv", "old\n")
    joints = np.zeros((3, 4))
    joints[1, 2] = np.nan
    with pytest.raises(IdentificationError, match="row 2 holds NaN"):
        write_plane_csv(PlaneReadings([0, 1, 2], joints, np.full(3, 0.04)), path)
    with pytest.raises(IdentificationError, match="row 2 holds NaN"):
        write_edges_csv(EdgeReadings([0, 1, 2], joints), tmp_path / "edges.csv")
    assert path.read_text() == "old\n"
    assert listing(tmp_path) == ["plane.csv"]


def test_write_into_missing_folder(tmp_path: Path) -> None:
    readings = EdgeReadings([0], np.zeros((1, 4)))
    with pytest.raises(IdentificationError, match="cannot write"):
        write_edges_csv(readings, tmp_path / "nowhere" / "edges.csv")


# ---- parameter JSON -------------------------------------------------------------------------


def test_parameters_truth_and_result(tmp_path: Path) -> None:
    truth = {"d_x_mm": 1.5, "theta2_off_deg": -0.25, "sensor_delta_z_deg": 3}
    write_json(truth, tmp_path / "truth.json")
    assert read_parameters_json(tmp_path / "truth.json", PARAMETER_KEYS) == truth
    result = {"parameters": truth, "std": {"d_x_mm": np.float64(0.01)},
              "residuals_mm": np.array([1e-3, -2e-3]), "stages": ["plane"], "n": np.int64(3)}
    write_json(result, tmp_path / "result.json")
    assert read_parameters_json(tmp_path / "result.json", PARAMETER_KEYS) == truth
    text = (tmp_path / "result.json").read_text()
    assert json.loads(text)["residuals_mm"] == [1e-3, -2e-3]
    assert text.startswith('{\n  "parameters": {\n    "d_x_mm": 1.5')


@pytest.mark.parametrize(
    ("text", "parts"),
    [
        ('{"d_w_mm": 1}', ["unknown key 'd_w_mm'", "valid: d_x_mm, d_y_mm"]),
        ('{"parameters": {"d_w_mm": 1}}', ["unknown key 'parameters.d_w_mm'"]),
        ('{"d_x_mm": NaN}', ["d_x_mm is nan", "finite"]),
        ('{"d_x_mm": -Infinity}', ["d_x_mm is -inf"]),
        ('{"d_x_mm": "1.0"}', ["d_x_mm must be a number", '"1.0"']),
        ('{"parameters": {"d_x_mm": true}}', ["parameters.d_x_mm must be a number"]),
        ('{"d_x_mm": 1, "d_x_mm": 2}', ["'d_x_mm' appears twice"]),
        ("[1, 2]", ["JSON object", "a list"]),
        ('{"parameters": 3}', ["parameters must be a JSON object", "3"]),
        ('{"d_x_mm": 1,\n}', ["not valid JSON", "line 2"]),
    ],
)
def test_parameters_bad_input(tmp_path: Path, text: str, parts: list[str]) -> None:
    path = write(tmp_path / "truth.json", text)
    expect_error(lambda: read_parameters_json(path, PARAMETER_KEYS), "truth.json", *parts)


def test_parameters_key_attribute(tmp_path: Path) -> None:
    path = write(tmp_path / "result.json", '{"parameters": {"d_x_mm": NaN}}')
    error = expect_error(lambda: read_parameters_json(path, BASE_KEYS))
    assert error.key == "parameters.d_x_mm" and error.row is None


def test_write_json_refuses_nan_and_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    with pytest.raises(IdentificationError, match=r"parameters\.d_y_mm is nan"):
        write_json({"parameters": {"d_x_mm": 1.0, "d_y_mm": float("nan")}}, path)
    with pytest.raises(IdentificationError, match=r"residuals\[1\] is inf"):
        write_json({"residuals": np.array([0.0, np.inf])}, path)
    with pytest.raises(IdentificationError, match="is a set"):
        write_json({"x": {1, 2}}, path)
    assert listing(tmp_path) == []


def test_write_replaces_atomically(tmp_path: Path) -> None:
    path = tmp_path / "truth.json"
    write_json({"d_x_mm": 1.0}, path)
    path.chmod(0o640)
    write_json({"d_x_mm": 2.0}, path)
    assert read_parameters_json(path, BASE_KEYS) == {"d_x_mm": 2.0}
    assert path.stat().st_mode & 0o777 == 0o640
    assert listing(tmp_path) == ["truth.json"]
