"""A Klipper printer.cfg as saved by ``SAVE_CONFIG``, read into a calibration project (docs/printers.md).

Klipper keeps ``DELTA_CALIBRATE``'s probes in ``[delta_calibrate]`` as *stable positions*:
``heightN_pos = s_a, s_b, s_c``, each stepper's steps counted down from its endstop, with
``heightN`` the nozzle's height above the bed there (the probe's ``z_offset``; a manual probe's 0).
Klipper's own model (klippy/kinematics/delta.py) puts tower i's carriage, in its stepper
coordinate, at ``abs_endstop_i - s_i * step_distance_i`` with ``abs_endstop_i = position_endstop_i
+ sqrt(arm_length_i^2 - delta_radius^2)``; so the carriage height in the endstops' own terms is
``position_endstop_i - s_i * step_distance_i``.

The built-in ``linear_delta``'s readings are carriage pivot heights counted from one homed height
``H`` for every tower (what ``--export --homed-height-mm H`` converts back): a reading is
``H + sqrt(L^2 - D^2) - s_i * step_distance_i``, ``L`` and ``D`` the project's nominal rod and
delta radius. Here ``H`` is stepper_a's ``position_endstop``, ``L`` its ``arm_length``, ``D`` the
``delta_radius``; the towers' own endstops and arm lengths then differ from the nominal by the
endstop corrections ``carriage_i_off_mm`` the fit finds, and by the rods held as known. Each
probe's reading is lowered by its height: the carriages at which the nozzle itself would touch
the bed (all three carriages moving together translate the effector along the towers, as Klipper's
``z_offset`` is counted), so every probe is one ``contact`` row on the bed z = 0.
"""

from __future__ import annotations

import configparser
import math
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from identification.errors import InputFileError
from identification.outputs.text_files import read_text

__all__ = [
    "KLIPPER_FACTOR_SETS",
    "KlipperConfigError",
    "KlipperDelta",
    "KlipperProbe",
    "KlipperStepper",
    "klipper_project_files",
    "read_klipper_config",
]

#: Klipper's SAVE_CONFIG header (klippy/configfile.py): below it every line starts with ``#*#``.
_AUTOSAVE_HEADER = "#*# <---------------------- SAVE_CONFIG ---------------------->"
_AUTOSAVE_NOTICE = "#*# DO NOT EDIT THIS BLOCK OR BELOW."

#: Klipper's tower angles when ``angle`` is not given: stepper_a, b, c [deg].
KLIPPER_DEFAULT_ANGLES_DEG = (210.0, 330.0, 90.0)

_DELTA_CALIBRATE = ("carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm", "delta_radius_mm",
                    "tower_1_angle_deg", "tower_2_angle_deg")

#: The factor sets ``--factors`` offers, by count: Klipper's DELTA_CALIBRATE six, with the rod
#: length (seven), with the bed tilt (RepRapFirmware's nine).
KLIPPER_FACTOR_SETS: dict[int, tuple[str, ...]] = {
    6: _DELTA_CALIBRATE,
    7: (*_DELTA_CALIBRATE, "rod_mm"),
    9: (*_DELTA_CALIBRATE, "rod_mm", "delta_x_deg", "delta_y_deg"),
}

#: The project's file names in the ``--out`` folder.
PROJECT_FILE = "calibration.toml"
PROBE_FILE = "probe_points.csv"
PROJECT_FILES = (PROJECT_FILE, PROBE_FILE)


class KlipperConfigError(InputFileError):
    """A printer.cfg that is not a delta's, or lacks what the calibration needs; names section and key."""

    def __init__(self, path: str | PathLike[str], section: str, key: str | None, reason: str) -> None:
        where = f"[{section}]" + (f" {key}" if key else "")
        super().__init__(path, f"{where}: {reason}", key=key)
        self.section = section


@dataclass(frozen=True)
class KlipperStepper:
    """One tower's ``[stepper_a|b|c]``, as Klipper reads it.

    Attributes:
        name: ``stepper_a``, ``stepper_b`` or ``stepper_c``.
        arm_length_mm: Diagonal rod length [mm] (stepper_a's when not given).
        angle_deg: Tower azimuth, counter-clockwise from +x [deg] (Klipper's 210, 330, 90 by default).
        position_endstop_mm: Nozzle height at the bed's centre with this carriage at its endstop [mm]
            (stepper_a's when not given).
        step_distance_mm: Carriage travel of one step, ``rotation_distance / (full_steps_per_rotation *
            microsteps * gear_ratio)`` [mm].
    """

    name: str
    arm_length_mm: float
    angle_deg: float
    position_endstop_mm: float
    step_distance_mm: float


@dataclass(frozen=True)
class KlipperProbe:
    """One saved probe: ``[delta_calibrate] heightN`` and ``heightN_pos`` (or ``manual_heightN``).

    Attributes:
        key: The option it came from (``height3``, ``manual_height0``).
        height_mm: The nozzle's height above the bed at that position [mm].
        steps: Each stepper's steps down from its endstop (a, b, c).
    """

    key: str
    height_mm: float
    steps: tuple[float, float, float]


@dataclass(frozen=True)
class KlipperDelta:
    """A delta printer's configuration and its saved probes.

    Attributes:
        path: The printer.cfg it was read from.
        delta_radius_mm: ``[printer] delta_radius``, the virtual tower radius D [mm].
        steppers: ``stepper_a``, ``stepper_b``, ``stepper_c``.
        probes: ``manual_heightN`` then ``heightN``, in Klipper's order (delta_calibrate.py fits them so).
    """

    path: str
    delta_radius_mm: float
    steppers: tuple[KlipperStepper, KlipperStepper, KlipperStepper]
    probes: tuple[KlipperProbe, ...]

    @property
    def homed_height_mm(self) -> float:
        """The one homed height H the project's readings count from: stepper_a's ``position_endstop`` [mm]."""
        return self.steppers[0].position_endstop_mm

    @property
    def rod_mm(self) -> float:
        """The project's nominal rod L: stepper_a's ``arm_length`` [mm]."""
        return self.steppers[0].arm_length_mm

    def carriage_readings_mm(self) -> np.ndarray:
        """The model's readings of every probe, (n, 3) [mm]: ``H + sqrt(L^2 - D^2) - steps * step_distance - height``."""
        homed = self.homed_height_mm + math.sqrt(self.rod_mm**2 - self.delta_radius_mm**2)
        steps = np.array([probe.steps for probe in self.probes], dtype=float).reshape(-1, 3)
        step_mm = np.array([stepper.step_distance_mm for stepper in self.steppers])
        heights = np.array([probe.height_mm for probe in self.probes], dtype=float)
        return homed - steps * step_mm[None, :] - heights[:, None]

    def known_rods_mm(self) -> dict[str, float]:
        """``rod_2_mm``, ``rod_3_mm``: stepper_b's and c's arm lengths beyond stepper_a's, where they differ [mm]."""
        return {f"rod_{i + 1}_mm": stepper.arm_length_mm - self.rod_mm
                for i, stepper in enumerate(self.steppers) if i and stepper.arm_length_mm != self.rod_mm}

    def endstop_corrections_mm(self) -> np.ndarray:
        """The ``carriage_i_off_mm`` that the configuration as it stands amounts to [mm].

        ``position_endstop_i + sqrt(arm_length_i^2 - D^2) - H - sqrt(L^2 - D^2)``: where each
        tower's endstop sits against the one homed height the readings count from.
        """
        d2 = self.delta_radius_mm**2
        homed = self.homed_height_mm + math.sqrt(self.rod_mm**2 - d2)
        return np.array([s.position_endstop_mm + math.sqrt(s.arm_length_mm**2 - d2) - homed for s in self.steppers])


def _split_autosave(path: str, text: str) -> tuple[str, str]:
    """The regular part and the SAVE_CONFIG block (its ``#*# `` prefixes removed), as Klipper splits them."""
    lines = text.split("\n")
    start = next((n for n, line in enumerate(lines) if line.rstrip() == _AUTOSAVE_HEADER), None)
    if start is None:
        return text, ""
    block = []
    for n, line in enumerate(lines[start + 1:], start=start + 2):
        stripped = line.rstrip("\r")
        if not stripped.strip() or (n == start + 2 and stripped.startswith(_AUTOSAVE_NOTICE)):
            continue
        if stripped != "#*#" and not stripped.startswith("#*# "):
            raise InputFileError(path, "a line below the SAVE_CONFIG header lacks Klipper's '#*# ' prefix "
                                 "(the auto-generated block was edited)", line=n)
        block.append(stripped[4:])
    return "\n".join(lines[:start]), "\n".join(block) + "\n"


def _parse(path: str, text: str) -> configparser.RawConfigParser:
    regular, autosave = _split_autosave(path, text)
    # Klipper's reader (klippy/configfile.py): repeated sections merge, a later option wins, and the
    # SAVE_CONFIG block is read last, so it overrides the file above it
    config = configparser.RawConfigParser(strict=False, inline_comment_prefixes=(";", "#"))
    for part, where in ((regular, "the configuration"), (autosave, "the SAVE_CONFIG block")):
        try:
            config.read_string(part, source=where)
        except configparser.Error as err:
            reason = " ".join(str(err).split())
            raise InputFileError(path, f"{where} does not parse as a Klipper configuration: {reason}") from err
    return config


class _Section:
    """Typed option look-ups of one section, each error naming the section and key."""

    def __init__(self, path: str, config: configparser.RawConfigParser, name: str) -> None:
        if not config.has_section(name):
            included = any(other.startswith("include ") for other in config.sections())
            raise KlipperConfigError(path, name, None, f"no [{name}] section; a delta printer.cfg has "
                                     "[printer], [stepper_a], [stepper_b], [stepper_c] and [delta_calibrate]"
                                     + ("; its [include] files are not read" if included else ""))
        self.path, self.name, self.options = path, name, config[name]

    def error(self, key: str, reason: str) -> KlipperConfigError:
        return KlipperConfigError(self.path, self.name, key, reason)

    def text(self, key: str) -> str | None:
        return self.options.get(key)

    def number(self, key: str, default: float | None = None, *, above: float | None = None) -> float:
        raw = self.options.get(key)
        if raw is None:
            if default is None:
                raise self.error(key, "missing")
            return default
        try:
            value = float(raw)
        except ValueError:
            raise self.error(key, f"{raw!r} is not a number") from None
        if not math.isfinite(value):
            raise self.error(key, f"{raw!r} is not a finite number")
        if above is not None and value <= above:
            raise self.error(key, f"{value:g} must be above {above:g}")
        return value

    def whole(self, key: str, default: int | None = None) -> int:
        raw = self.options.get(key)
        if raw is None:
            if default is None:
                raise self.error(key, "missing")
            return default
        try:
            value = int(raw)
        except ValueError:
            raise self.error(key, f"{raw!r} is not a whole number") from None
        if value < 1:
            raise self.error(key, f"{value} must be at least 1")
        return value

    def triple(self, key: str) -> tuple[float, float, float]:
        raw = self.options.get(key)
        if raw is None:
            raise self.error(key, "missing")
        try:
            values = tuple(float(part) for part in raw.split(","))
        except ValueError:
            raise self.error(key, f"{raw!r} is not three numbers separated by commas") from None
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise self.error(key, f"{raw!r} is not three finite numbers separated by commas")
        return values  # type: ignore[return-value]


def _gear_ratio(section: _Section) -> float:
    """``gear_ratio: 57:11, 2:1`` as one factor (klippy/stepper.py: the product of each a/b)."""
    raw = section.text("gear_ratio")
    factor = 1.0
    for pair in (raw or "").split(","):
        if not pair.strip():
            continue
        parts = pair.split(":")
        try:
            a, b = (float(p) for p in parts)
        except ValueError:
            raise section.error("gear_ratio", f"{raw!r} is not pairs a:b separated by commas") from None
        if not (a > 0.0 and b > 0.0 and math.isfinite(a) and math.isfinite(b)):
            raise section.error("gear_ratio", f"{raw!r}: each ratio's terms must be positive")
        factor *= a / b
    return factor


def _stepper(path, config, name, angle_deg, arm_default, endstop_default, radius) -> KlipperStepper:
    section = _Section(path, config, name)
    arm = section.number("arm_length", arm_default)
    if arm <= radius:
        raise section.error("arm_length", f"{arm:g} must be above [printer] delta_radius {radius:g}")
    full_steps = section.whole("full_steps_per_rotation", 200)
    if full_steps % 4:
        raise section.error("full_steps_per_rotation", f"{full_steps} is not a multiple of 4 (Klipper refuses it)")
    rotation = section.number("rotation_distance", above=0.0)
    microsteps = section.whole("microsteps")
    return KlipperStepper(
        name=name, arm_length_mm=arm, angle_deg=section.number("angle", angle_deg),
        position_endstop_mm=section.number("position_endstop", endstop_default),
        step_distance_mm=rotation / (full_steps * microsteps * _gear_ratio(section)),
    )


def _probes(path: str, config: configparser.RawConfigParser) -> tuple[KlipperProbe, ...]:
    section = _Section(path, config, "delta_calibrate")
    probes = {"manual_height": [], "height": []}
    for prefix, found in probes.items():
        n = 0
        while section.text(f"{prefix}{n}") is not None:
            key = f"{prefix}{n}"
            found.append(KlipperProbe(key, section.number(key), section.triple(f"{key}_pos")))
            n += 1
    every = (*probes["manual_height"], *probes["height"])
    if not every:
        raise section.error("height0", "no probe points saved; run DELTA_CALIBRATE (METHOD=manual without a "
                            "probe), then SAVE_CONFIG")
    return every


def read_klipper_config(path: str | PathLike[str]) -> KlipperDelta:
    """Read a delta printer's geometry and saved probe points from a Klipper configuration.

    Args:
        path: A printer.cfg as Klipper's SAVE_CONFIG leaves it (the ``#*#`` block read last).

    Raises:
        InputFileError: The file cannot be read or parsed.
        KlipperConfigError: Not a delta (``[printer] kinematics``), a missing or bad option of
            ``[printer]``, ``[stepper_a|b|c]`` or ``[delta_calibrate]``, or no probe points.
    """
    path = str(path)
    config = _parse(path, read_text(path))
    printer = _Section(path, config, "printer")
    kinematics = (printer.text("kinematics") or "").strip()
    if kinematics != "delta":
        raise printer.error("kinematics", f"{kinematics!r} is not a delta ('delta' is the only kinematics "
                            "delta_calibrate takes)" if kinematics else "missing ('delta' for a delta printer)")
    radius = printer.number("delta_radius", above=0.0)
    first = _stepper(path, config, "stepper_a", KLIPPER_DEFAULT_ANGLES_DEG[0], None, None, radius)
    steppers = (first, *(
        _stepper(path, config, name, angle, first.arm_length_mm, first.position_endstop_mm, radius)
        for name, angle in zip(("stepper_b", "stepper_c"), KLIPPER_DEFAULT_ANGLES_DEG[1:])
    ))
    return KlipperDelta(path=path, delta_radius_mm=radius, steppers=steppers, probes=_probes(path, config))


def _number(value: float) -> str:
    """A float as TOML and CSV read it back exactly."""
    return repr(float(value))


def _toml_table(values: dict[str, float]) -> str:
    return "{ " + ", ".join(f"{key} = {_number(value)}" for key, value in values.items()) + " }"


def klipper_project_files(delta: KlipperDelta, factors: int = 6) -> dict[str, str]:
    """The calibration project of a Klipper printer: ``calibration.toml`` and its probe CSV, by file name.

    Args:
        delta: What :func:`read_klipper_config` read.
        factors: How many factors to identify, a key of :data:`KLIPPER_FACTOR_SETS`.

    Raises:
        KlipperConfigError: Fewer probe points than factors.
        ValueError: ``factors`` is not one of the sets offered.
    """
    if factors not in KLIPPER_FACTOR_SETS:
        raise ValueError(f"factors {factors}: valid: {', '.join(map(str, KLIPPER_FACTOR_SETS))}")
    if len(delta.probes) < factors:
        keys = ", ".join(probe.key for probe in delta.probes)
        raise KlipperConfigError(delta.path, "delta_calibrate", "height0",
                                 f"{len(delta.probes)} probe points ({keys}), fewer than the {factors} factors "
                                 "asked; probe more points or ask fewer factors")
    identify = KLIPPER_FACTOR_SETS[factors]
    angles = [stepper.angle_deg for stepper in delta.steppers]
    geometry = {"delta_radius_mm": delta.delta_radius_mm, "rod_mm": delta.rod_mm}
    known = {"d_z_mm": 0.0, **delta.known_rods_mm()}
    corrections = ", ".join(f"{c:+.4f}" for c in delta.endstop_corrections_mm())
    source = "".join(c if c.isprintable() else "?" for c in Path(delta.path).name)  # a comment stays one line
    lines = [
        f"# A Klipper delta printer, imported from {source} by `delta-calib import klipper`: its",
        f"# geometry and the {len(delta.probes)} probe points SAVE_CONFIG kept in [delta_calibrate]. "
        "Readings count from one",
        f"# homed height H = {_number(delta.homed_height_mm)} mm (stepper_a's position_endstop); "
        f"the configuration as it stands is the",
        f"# endstop corrections {corrections} mm. The bed height is held: the three corrections "
        "moving together are it.",
        "# Formats: docs/file_formats.md. Run:",
        f"#   delta-calib calibrate {PROJECT_FILE} --export klipper --export-out printer_calibrated.cfg "
        f"--homed-height-mm {_number(delta.homed_height_mm)}",
        "",
        "[robot]",
        'model = "linear_delta"',
        "geometry = " + _toml_table(geometry)[:-2] + f", tower_azimuth_deg = [{', '.join(map(_number, angles))}] }}",
        "",
        "[parameters]",
        "identify = [" + ", ".join(f'"{key}"' for key in identify) + "]",
        "known = " + _toml_table(known),
        "",
        "[[measurements]]",
        'name = "probe"',
        'type = "contact"',
        'frame = "effector"',
        "point_mm = [0.0, 0.0, 0.0]",
        "plane_point_mm = [0.0, 0.0, 0.0]",
        "plane_normal = [0.0, 0.0, 1.0]",
        f'data = "{PROBE_FILE}"',
        "",
    ]
    return {PROJECT_FILE: "\n".join(lines), PROBE_FILE: _readings_csv(delta.carriage_readings_mm())}


def _readings_csv(readings: Sequence[Sequence[float]]) -> str:
    rows = ["carriage_1_mm,carriage_2_mm,carriage_3_mm"]
    rows += [",".join(_number(value) for value in row) for row in readings]
    return "\n".join(rows) + "\n"
