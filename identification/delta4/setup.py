"""The fixed facts of one calibration campaign, read from and written to ``setup.toml``.

The file holds mm and deg (docs/file_formats.md); :class:`CampaignSetup` holds SI (m, rad). Numbers are
converted through their decimal text, so a setup written by :func:`write_setup` reads back equal,
to the last bit, and ``-650.0`` mm is the same float as ``-0.65`` m.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from decimal import Context, Decimal
from os import PathLike
from pathlib import Path
from typing import Any

from delta_pin.robots import BUILTIN_ROBOTS
from identification.errors import IdentificationError
from identification.outputs.text_files import write_text_atomic
from identification.outputs.toml_files import TomlReader, describe_toml

__all__ = [
    "CampaignSetup",
    "Cylinder",
    "GridPlan",
    "SweepPlan",
    "load_setup",
    "paper_setup",
    "render_setup",
    "section6_setup",
    "write_setup",
]

DEFAULT_SAMPLES = 30
#: Largest size of a number in the file (mm or deg): beyond, no campaign is meant.
MAX_MAGNITUDE = 1e9
#: Smallest non-zero value once in SI: below, the float would be subnormal or 0.
MIN_MAGNITUDE_SI = 1e-300
#: Most knots along one side of the grid, and most readings per knot and theta4.
MAX_KNOTS = 1000
MAX_SAMPLES = 100_000
DEFAULT_THETA4 = (0.0, math.pi)

# ---- value types ----------------------------------------------------------------------------


def _floats(owner: object, name: str, length: int | None) -> None:
    values = tuple(float(v) for v in getattr(owner, name))
    if length is not None and len(values) != length:
        raise IdentificationError(
            f"{type(owner).__name__}.{name} needs {length} numbers, got {len(values)}"
        )
    object.__setattr__(owner, name, values)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylindrical target.

    Attributes:
        center: ``(x, y)`` of its axis in the world frame in [m].
        radius: Radius of its top rim in [m].
        top: Height ``z`` of its top face in the world frame in [m].
    """

    center: tuple[float, float]
    radius: float
    top: float

    def __post_init__(self) -> None:
        _floats(self, "center", 2)
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "top", float(self.top))


@dataclass(frozen=True)
class GridPlan:
    """The plane stage's grid of knots for the plate centre.

    Attributes:
        height: Altitude ``h_u`` of the plate centre at the knots, world frame, in [m].
        size: ``(x, y)`` extent of the grid, centred on the world origin, in [m].
        knots: Number of knots along x and y.
        samples: Readings per knot and per theta4.
        theta4: Values of the 4th axis at each knot in [rad].
        targets: Explicit plate-centre targets ``(x, y, z)`` in the world, in [m], instead of
            the regular grid (``[grid] knots_mm``); then ``knots`` is ``(len(targets), 1)`` and
            ``size`` their extent.
    """

    height: float
    size: tuple[float, float]
    knots: tuple[int, int]
    samples: int = DEFAULT_SAMPLES
    theta4: tuple[float, ...] = DEFAULT_THETA4
    targets: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "height", float(self.height))
        _floats(self, "size", 2)
        knots = tuple(int(k) for k in self.knots)
        if len(knots) != 2:
            raise IdentificationError(f"GridPlan.knots needs 2 integers, got {len(knots)}")
        object.__setattr__(self, "knots", knots)
        object.__setattr__(self, "samples", int(self.samples))
        _floats(self, "theta4", None)
        targets = tuple(tuple(float(v) for v in t) for t in self.targets)
        if any(len(t) != 3 for t in targets):
            raise IdentificationError("GridPlan.targets needs (x, y, z) triples")
        if targets and knots != (len(targets), 1):
            raise IdentificationError(
                f"GridPlan.knots must be ({len(targets)}, 1) for {len(targets)} explicit targets, got {knots}"
            )
        object.__setattr__(self, "targets", targets)


@dataclass(frozen=True)
class SweepPlan:
    """The edge stage's circular sweep of the plate centre over the cylinders.

    Attributes:
        radius: Radius of the circle ``C_k`` described by the plate centre in [m].
        height: Altitude of the circle, world frame, in [m].
        theta4: Values of the 4th axis, one sweep each, in [rad].
    """

    radius: float
    height: float
    theta4: tuple[float, ...] = DEFAULT_THETA4

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "height", float(self.height))
        _floats(self, "theta4", None)


@dataclass(frozen=True)
class CampaignSetup:
    """The contents of ``setup.toml``, in SI.

    Attributes:
        robot: ``"delta4"`` or the path of a URDF file (made absolute by :func:`load_setup`).
        base_position: Nominal base position ``[X0, Y0, Z0]`` in the world frame in [m].
        sensor_offset: Nominal sensor origin in the end-effector frame in [m].
        sensor_range: ``(min, max)`` measuring range of the laser in [m].
        plane_height: Height ``h_P`` of the reference plane, world frame, in [m].
        cylinders: The targets; a row of ``edges.csv`` names one by its index here.
        grid: The plane stage's plan, or None.
        sweep: The edge stage's plan, or None.
        sensor_noise: Stated standard deviation of one distance reading in [m]
            (``[sensor] noise_mm``), or None: the plane stage's misfit test uses it.
        edge_noise: Stated standard deviation of each motor angle logged at an edge in [rad]
            (``[sensor] edge_noise_deg``), or None: the edge stage's misfit test uses it.
        source: The file read, for messages; not compared.
    """

    robot: str
    base_position: tuple[float, float, float]
    sensor_offset: tuple[float, float, float]
    sensor_range: tuple[float, float]
    plane_height: float
    cylinders: tuple[Cylinder, ...] = ()
    grid: GridPlan | None = None
    sweep: SweepPlan | None = None
    sensor_noise: float | None = None
    edge_noise: float | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", str(self.robot))
        _floats(self, "base_position", 3)
        _floats(self, "sensor_offset", 3)
        _floats(self, "sensor_range", 2)
        object.__setattr__(self, "plane_height", float(self.plane_height))
        object.__setattr__(self, "cylinders", tuple(self.cylinders))


def paper_setup() -> CampaignSetup:
    """The seed paper's set-up at mid-range stand-offs (the demo's campaign, docs/file_formats.md).

    Eight cylinders of radius 15 mm, top at -610 mm, on a 200 mm circle at azimuths 0, 45, ...,
    315 deg; the plane at -650 mm; a 10 x 10 grid over 200 x 200 mm at -520 mm and a 200 mm sweep
    at -480 mm, both giving a 40 mm stand-off with the sensor 90 mm below the plate.
    """
    ring = 0.2
    # Rounding to 1e-12 m (1e-9 mm) drops the round-off of cos/sin (6e-17 at 90 deg), so the
    # file reads 0.0 and the same digits for every cylinder.
    cylinders = tuple(
        Cylinder(
            center=(
                round(ring * math.cos(math.radians(a)), 12) + 0.0,
                round(ring * math.sin(math.radians(a)), 12) + 0.0,
            ),
            radius=0.015,
            top=-0.61,
        )
        for a in range(0, 360, 45)
    )
    return CampaignSetup(
        robot="delta4",
        base_position=(0.0, 0.0, 0.0),
        sensor_offset=(0.0, 0.0, -0.09),
        sensor_range=(0.03, 0.05),
        plane_height=-0.65,
        cylinders=cylinders,
        grid=GridPlan(height=-0.52, size=(0.2, 0.2), knots=(10, 10)),
        sweep=SweepPlan(radius=0.2, height=-0.48),
        source="paper_setup()",
    )


def section6_setup() -> CampaignSetup:
    """The set-up of the paper's section 6 as it gives it: the grid at ``h_u = -530`` mm.

    With the sensor 90 mm below the plate and the plane at -650 mm that is a 30 mm stand-off,
    the near end of the LB-12's 30-50 mm range: the section-6 tilts (1 and -1.5 deg over the
    200 mm grid) bring part of the grid to 26.5 mm, so the sensor's range is lifted (0-200 mm),
    as a simulation without a range has it. :func:`paper_setup` keeps the experiment's 40 mm
    stand-off (section 7b), ``h_u = -520`` mm.
    """
    setup = paper_setup()
    return dataclasses.replace(
        setup, sensor_range=(0.0, 0.2), grid=dataclasses.replace(setup.grid, height=-0.53), source="section6_setup()"
    )


# ---- units through decimal text -------------------------------------------------------------

_PI = Decimal("3.14159265358979323846264338327950288419716939937510582097494459230781640628")
_WIDE = Context(prec=60)


def _mm_to_m(value: Decimal) -> float:
    return float(value.scaleb(-3, _WIDE))


def _deg_to_rad(value: Decimal) -> float:
    return float(_WIDE.divide(_WIDE.multiply(value, _PI), 180))


def _decimal_text(value: Decimal) -> str:
    text = format(value, "f")
    return text if "." in text else text + ".0"


def _m_to_mm_text(value: float) -> str:
    return _decimal_text(Decimal(repr(value)).scaleb(3, _WIDE))


def _rad_to_deg_text(value: float) -> str:
    shortest = repr(math.degrees(value))
    if _deg_to_rad(Decimal(shortest)) == value:
        return shortest
    exact = _WIDE.divide(_WIDE.multiply(Decimal(value), 180), _PI)
    for digits in range(17, 40):
        text = _decimal_text(Context(prec=digits).plus(exact))
        if _deg_to_rad(Decimal(text)) == value:
            return text
    return _decimal_text(exact)


# ---- reading --------------------------------------------------------------------------------


def _robot(check: TomlReader, value: Any, folder: Path) -> tuple[str, tuple[float, ...]]:
    robot = check.table(value, "robot", ("model", "base_position_mm"), ("model", "base_position_mm"))
    model = check.string(robot["model"], "robot.model")
    if model not in BUILTIN_ROBOTS:
        urdf = Path(model).expanduser()
        urdf = Path(os.path.abspath(urdf if urdf.is_absolute() else folder / urdf))
        if not urdf.is_file():
            raise check.error(
                f"{model!r} is neither a built-in robot "
                f"({', '.join(BUILTIN_ROBOTS)}) nor a file (looked for {urdf})",
                "robot.model",
            )
        model = str(urdf)
    position = check.numbers(robot["base_position_mm"], "robot.base_position_mm", 3)
    return model, tuple(_mm_to_m(v) for v in position)


def _sensor(check: TomlReader, value: Any) -> tuple[tuple[float, ...], tuple[float, float]]:
    sensor = check.table(
        value, "sensor", ("offset_mm", "range_mm", "noise_mm", "edge_noise_deg"), ("offset_mm", "range_mm")
    )
    offset = check.numbers(sensor["offset_mm"], "sensor.offset_mm", 3)
    low, high = check.numbers(sensor["range_mm"], "sensor.range_mm", 2)
    if low < 0:
        raise check.error(f"minimum {low} is negative", "sensor.range_mm")
    if low >= high:
        raise check.error(
            f"[{low}, {high}]: the minimum must be below the maximum",
            "sensor.range_mm",
        )
    return tuple(_mm_to_m(v) for v in offset), (_mm_to_m(low), _mm_to_m(high))


def _stated_noise(check: TomlReader, sensor: dict[str, Any]) -> tuple[float | None, float | None]:
    noise = edge = None
    if "noise_mm" in sensor:
        noise = _mm_to_m(check.number(sensor["noise_mm"], "sensor.noise_mm", positive=True))
    if "edge_noise_deg" in sensor:
        edge = _deg_to_rad(check.number(sensor["edge_noise_deg"], "sensor.edge_noise_deg", positive=True))
    return noise, edge


def _cylinders(check: TomlReader, value: Any) -> tuple[Cylinder, ...]:
    if not isinstance(value, list):
        raise check.error(
            f"must be an array of tables ([[cylinders]]), got {describe_toml(value)}",
            "cylinders",
        )
    cylinders = []
    for i, item in enumerate(value):
        where = f"cylinders[{i}]"
        table = check.table(item, where, ("center_mm", "radius_mm", "top_mm"), ("center_mm", "radius_mm", "top_mm"))
        center = check.numbers(table["center_mm"], f"{where}.center_mm", 2)
        radius = check.number(table["radius_mm"], f"{where}.radius_mm", positive=True)
        top = check.number(table["top_mm"], f"{where}.top_mm")
        cylinders.append(
            Cylinder(center=tuple(_mm_to_m(v) for v in center), radius=_mm_to_m(radius),
                     top=_mm_to_m(top))
        )
    return tuple(cylinders)


def _theta4(check: TomlReader, table: dict[str, Any], where: str) -> tuple[float, ...]:
    if "theta4_deg" not in table:
        return DEFAULT_THETA4
    return tuple(_deg_to_rad(v) for v in check.numbers(table["theta4_deg"], f"{where}.theta4_deg"))


def _explicit_grid(check: TomlReader, value: Any) -> GridPlan:
    grid = check.table(value, "grid", ("height_mm", "knots_mm", "samples", "theta4_deg"), ("height_mm", "knots_mm"))
    height = _mm_to_m(check.number(grid["height_mm"], "grid.height_mm"))
    rows = grid["knots_mm"]
    if not isinstance(rows, list) or not rows:
        raise check.error(
            f"must be a non-empty list of [x, y] or [x, y, z] lists, got {describe_toml(rows)}",
            "grid.knots_mm",
        )
    targets = []
    for i, row in enumerate(rows):
        key = f"grid.knots_mm[{i}]"
        if not isinstance(row, list) or len(row) not in (2, 3):
            count = len(row) if isinstance(row, list) else describe_toml(row)
            raise check.error(f"must be a list of 2 or 3 numbers (x, y[, z]), got {count}", key)
        xyz = [_mm_to_m(v) for v in check.numbers(row, key)]
        targets.append((xyz[0], xyz[1], xyz[2] if len(xyz) == 3 else height))
    xs, ys = [t[0] for t in targets], [t[1] for t in targets]
    return GridPlan(
        height=height,
        size=(max(xs) - min(xs), max(ys) - min(ys)),
        knots=(len(targets), 1),
        samples=check.integer(grid.get("samples", DEFAULT_SAMPLES), "grid.samples", 1),
        theta4=_theta4(check, grid, "grid"),
        targets=tuple(targets),
    )


def _grid(check: TomlReader, value: Any) -> GridPlan:
    if isinstance(value, dict) and "knots_mm" in value:
        return _explicit_grid(check, value)
    grid = check.table(
        value, "grid", ("height_mm", "size_mm", "knots", "samples", "theta4_deg", "knots_mm"), ("height_mm", "size_mm", "knots")
    )
    height = check.number(grid["height_mm"], "grid.height_mm")
    size = [
        check.number(v, f"grid.size_mm[{i}]", positive=True)
        for i, v in enumerate(check.numbers(grid["size_mm"], "grid.size_mm", 2))
    ]
    knots = grid["knots"]
    if not isinstance(knots, list) or len(knots) != 2:
        count = len(knots) if isinstance(knots, list) else describe_toml(knots)
        raise check.error(f"must be a list of 2 integers, got {count}", "grid.knots")
    return GridPlan(
        height=_mm_to_m(height),
        size=tuple(_mm_to_m(v) for v in size),
        knots=tuple(check.integer(k, f"grid.knots[{i}]", 1, MAX_KNOTS) for i, k in enumerate(knots)),
        samples=check.integer(grid.get("samples", DEFAULT_SAMPLES), "grid.samples", 1, MAX_SAMPLES),
        theta4=_theta4(check, grid, "grid"),
    )


def _sweep(check: TomlReader, value: Any) -> SweepPlan:
    sweep = check.table(value, "sweep", ("radius_mm", "height_mm", "theta4_deg"), ("radius_mm", "height_mm"))
    radius = check.number(sweep["radius_mm"], "sweep.radius_mm", positive=True)
    return SweepPlan(
        radius=_mm_to_m(radius),
        height=_mm_to_m(check.number(sweep["height_mm"], "sweep.height_mm")),
        theta4=_theta4(check, sweep, "sweep"),
    )


def load_setup(path: str | PathLike[str]) -> CampaignSetup:
    """Read ``setup.toml`` (docs/file_formats.md) into SI.

    Args:
        path: The file. A relative URDF path in ``robot.model`` is taken from its folder.

    Returns:
        The setup, lengths in [m] and angles in [rad].

    Raises:
        SetupError: Missing file, invalid TOML, an unknown or missing key, a value of the wrong
            type or length, a non-finite number, a radius or size not positive, a sensor range
            whose minimum is not below its maximum, fewer than 1 knot or sample.
    """
    check = TomlReader(path, exact=True, largest=MAX_MAGNITUDE, smallest=MIN_MAGNITUDE_SI * 1000)
    data = check.load()
    top = check.table(data, "", ("robot", "sensor", "plane", "cylinders", "grid", "sweep"), ("robot", "sensor", "plane"))
    robot, base_position = _robot(check, top["robot"], Path(path).parent)
    sensor_offset, sensor_range = _sensor(check, top["sensor"])
    sensor_noise, edge_noise = _stated_noise(check, top["sensor"])
    plane = check.table(top["plane"], "plane", ("height_mm",), ("height_mm",))
    return CampaignSetup(
        robot=robot,
        base_position=base_position,
        sensor_offset=sensor_offset,
        sensor_range=sensor_range,
        sensor_noise=sensor_noise,
        edge_noise=edge_noise,
        plane_height=_mm_to_m(check.number(plane["height_mm"], "plane.height_mm")),
        cylinders=_cylinders(check, top.get("cylinders", [])),
        grid=_grid(check, top["grid"]) if "grid" in top else None,
        sweep=_sweep(check, top["sweep"]) if "sweep" in top else None,
        source=str(path),
    )


# ---- writing --------------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    out = []
    for char in text:
        if char in '"\\':
            out.append("\\" + char)
        elif (ord(char) < 0x20 and char != "\t") or ord(char) == 0x7F:
            out.append(f"\\u{ord(char):04X}")
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


class _Writer:
    """Renders values in the file's units, refusing numbers TOML could not read back as set."""

    def __init__(self, path: str | PathLike[str]) -> None:
        self.path = path
        self.lines: list[str] = []

    def _finite(self, value: float, key: str) -> float:
        if not math.isfinite(value):
            raise IdentificationError(
                f"cannot write {self.path}: {key} is {value}; numbers must be finite"
            )
        return value

    def mm(self, key: str, value: float | tuple[float, ...]) -> None:
        if isinstance(value, tuple):
            items = [_m_to_mm_text(self._finite(v, key)) for v in value]
            self.lines.append(f"{key} = [{', '.join(items)}]")
        else:
            self.lines.append(f"{key} = {_m_to_mm_text(self._finite(value, key))}")

    def deg(self, key: str, values: tuple[float, ...]) -> None:
        items = [_rad_to_deg_text(self._finite(v, key)) for v in values]
        self.lines.append(f"{key} = [{', '.join(items)}]")

    def raw(self, line: str) -> None:
        self.lines.append(line)


def write_setup(setup: CampaignSetup, path: str | PathLike[str]) -> None:
    """Write ``setup.toml`` so that :func:`load_setup` reads back an equal setup, atomically.

    Args:
        setup: The setup (SI); written in mm and deg.
        path: The file to write; a URDF ``robot`` path is written as stored.

    Raises:
        IdentificationError: A number is not finite, or the file cannot be written.
    """
    write_text_atomic(path, render_setup(setup, path))


def render_setup(setup: CampaignSetup, path: str | PathLike[str] = "setup.toml") -> str:
    """The text of ``setup.toml`` for ``setup`` (what :func:`write_setup` writes).

    Raises:
        IdentificationError: A number is not finite (``path`` names the file in the message).
    """
    out = _Writer(path)
    out.raw("# Calibration campaign set-up (docs/file_formats.md): lengths in mm, angles in deg.")
    out.raw("[robot]")
    out.raw(f"model = {_toml_string(setup.robot)}")
    out.mm("base_position_mm", setup.base_position)
    out.raw("")
    out.raw("[sensor]")
    out.mm("offset_mm", setup.sensor_offset)
    out.mm("range_mm", setup.sensor_range)
    if setup.sensor_noise is not None:
        out.mm("noise_mm", setup.sensor_noise)
    if setup.edge_noise is not None:
        out.raw(f"edge_noise_deg = {_rad_to_deg_text(out._finite(setup.edge_noise, 'edge_noise_deg'))}")
    out.raw("")
    out.raw("[plane]")
    out.mm("height_mm", setup.plane_height)
    for cylinder in setup.cylinders:
        out.raw("")
        out.raw("[[cylinders]]")
        out.mm("center_mm", cylinder.center)
        out.mm("radius_mm", cylinder.radius)
        out.mm("top_mm", cylinder.top)
    if setup.grid is not None:
        out.raw("")
        out.raw("[grid]")
        out.mm("height_mm", setup.grid.height)
        if setup.grid.targets:
            out.raw("knots_mm = [")
            for target in setup.grid.targets:
                out.raw("    [" + ", ".join(_m_to_mm_text(out._finite(v, "grid.knots_mm")) for v in target) + "],")
            out.raw("]")
        else:
            out.mm("size_mm", setup.grid.size)
            out.raw(f"knots = [{setup.grid.knots[0]}, {setup.grid.knots[1]}]")
        out.raw(f"samples = {setup.grid.samples}")
        out.deg("theta4_deg", setup.grid.theta4)
    if setup.sweep is not None:
        out.raw("")
        out.raw("[sweep]")
        out.mm("radius_mm", setup.sweep.radius)
        out.mm("height_mm", setup.sweep.height)
        out.deg("theta4_deg", setup.sweep.theta4)
    return "\n".join(out.lines) + "\n"
