"""Firmware export for the linear delta: identified factors in RepRapFirmware's, Klipper's and
Marlin's own terms (docs/parameters.md, the linear delta; docs/firmware_export.md).

Every firmware here drives the carriages with the same kinematic model, written in the
firmware's coordinates (x, y in the base frame, z the nozzle's height above the bed measured
along the towers)::

    carriage_i = z + tilt_x x + tilt_y y + sqrt(rod_i^2 - |(x, y) - tower_i|^2)

and counts carriage travel from the endstop, where carriage_i = endstop_i. The identified
parameters are first turned into that neutral form (:func:`printer_geometry`), then into each
firmware's words (:func:`export_firmware`). What a firmware cannot hold (a bed tilt in Klipper
or Marlin, unequal tower radii) is left out, and the export says so, with the nozzle height
error that leaving it out causes over the print area.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from delta_pin.errors import InvalidInputError, UnreachablePoseError
from delta_pin.robots.linear_delta import LinearDeltaGeometry, linear_delta_closed_form_fk
from identification.errors import IdentificationError

__all__ = [
    "FIRMWARES",
    "LINEAR_DELTA_KEYS",
    "NEGLIGIBLE_MM",
    "FirmwareExport",
    "FirmwareExportError",
    "NominalDelta",
    "PrinterGeometry",
    "export_firmware",
    "nozzle_errors_mm",
    "printer_geometry",
]

FIRMWARES = ("klipper", "marlin", "rrf")

#: The linear delta's parameter keys (docs/parameters.md), in mm and degrees.
LINEAR_DELTA_KEYS = (
    "carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm",
    "delta_radius_mm", "tower_1_radius_mm", "tower_2_radius_mm", "tower_3_radius_mm",
    "tower_1_angle_deg", "tower_2_angle_deg", "tower_3_angle_deg",
    "rod_mm", "rod_1_mm", "rod_2_mm", "rod_3_mm",
    "delta_x_deg", "delta_y_deg", "d_z_mm",
)
#: Base keys accepted but without effect on the bed seen from the printer: a horizontal shift
#: slides the bed plane along itself, and the yaw is applied last (the base keys' Rz Ry Rx).
_SILENT_BASE_KEYS = ("d_x_mm", "d_y_mm", "delta_z_deg")

#: Each firmware's nominal tower azimuths, deg (towers X/Y/Z = A/B/C = 1/2/3).
_NOMINAL_AZIMUTHS_DEG = (210.0, 330.0, 90.0)
_EQUAL_TOL_MM = 1e-9
#: What the export leaves out is warned about when it moves the nozzle by more than this over
#: the print area [mm]: judged on the values, so round-off never warns about ``-0.0000``.
NEGLIGIBLE_MM = 1e-4


class FirmwareExportError(IdentificationError):
    """Parameters that cannot be exported: an unknown key, a non-finite value, a bad geometry."""


@dataclass(frozen=True)
class NominalDelta:
    """The nominal printer the readings were recorded with (docs/parameters.md's linear delta).

    Attributes:
        homed_height_mm: Firmware's homed height H the readings were recorded under [mm]: the
            recorded carriage reading at the endstop is ``H + sqrt(L^2 - D^2)``, the nominal
            firmware's homed carriage height (zero endstop adjustments).
        tower_azimuths_deg: Towers 1, 2, 3 (firmware X, Y, Z / A, B, C) [deg].
        carriage_radius_mm: R, centre to each tower's carriage pivots [mm].
        effector_radius_mm: e, effector centre to its pivots [mm].
        rod_mm: L, the diagonal rod length [mm].
        print_radius_mm: Radius of the bed area over which height errors are reported [mm].
        marlin_min_backoff_mm: Marlin's homing skips an M666 back-off of this length or less
            (``MIN_STEPS_PER_SEGMENT`` steps, 6 at 80 steps/mm by default) [mm].
    """

    homed_height_mm: float
    tower_azimuths_deg: tuple[float, float, float] = _NOMINAL_AZIMUTHS_DEG
    carriage_radius_mm: float = 140.0
    effector_radius_mm: float = 35.0
    rod_mm: float = 215.0
    print_radius_mm: float = 80.0
    marlin_min_backoff_mm: float = 6.0 / 80.0

    @classmethod
    def from_geometry(cls, geometry: LinearDeltaGeometry, homed_height_mm: float, **more: float) -> NominalDelta:
        """The nominal printer of a linear delta model's geometry record (lengths in [m], angles in [rad]).

        Args:
            geometry: The model's nominal dimensions (:func:`delta_pin.robots.linear_delta.linear_delta_geometry`).
            homed_height_mm: The firmware's homed height H the readings were recorded under [mm].
            more: Any other field (``print_radius_mm``).
        """
        return cls(
            homed_height_mm=homed_height_mm,
            tower_azimuths_deg=tuple(round(math.degrees(a), 9) for a in geometry.tower_azimuths),
            carriage_radius_mm=round(geometry.carriage_radius * 1e3, 9),
            effector_radius_mm=round(geometry.effector_radius * 1e3, 9),
            rod_mm=round(geometry.rod_length * 1e3, 9),
            **more,
        )

    @property
    def delta_radius_mm(self) -> float:
        """D = R - e, the radius of the virtual towers [mm]."""
        return self.carriage_radius_mm - self.effector_radius_mm

    @property
    def homed_reading_mm(self) -> float:
        """The recorded carriage reading at the endstop, ``H + sqrt(L^2 - D^2)`` [mm]."""
        return self.homed_height_mm + math.sqrt(self.rod_mm**2 - self.delta_radius_mm**2)


@dataclass(frozen=True)
class PrinterGeometry:
    """The identified printer in the firmwares' shared kinematic model (module docstring).

    Attributes:
        towers_xy_mm: (3, 2) virtual tower positions in firmware XY [mm].
        rods_mm: (3,) rod pair lengths [mm].
        endstop_mm: (3,) carriage coordinate at each endstop trigger [mm].
        tilt: (tilt_x, tilt_y), the bed's height gain per mm of firmware x and y (slopes).
        origin_mm: Firmware XY origin in the base frame [mm]; (0, 0) unless recentred.
    """

    towers_xy_mm: np.ndarray
    rods_mm: np.ndarray
    endstop_mm: np.ndarray
    tilt: tuple[float, float]
    origin_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name, shape in (("towers_xy_mm", (3, 2)), ("rods_mm", (3,)), ("endstop_mm", (3,))):
            array = np.array(getattr(self, name), dtype=float)
            if array.shape != shape:
                raise FirmwareExportError(f"{name} must have shape {shape}, got {array.shape}")
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def tower_radii_mm(self) -> np.ndarray:
        """Each tower's distance from the firmware origin [mm]."""
        return np.hypot(self.towers_xy_mm[:, 0], self.towers_xy_mm[:, 1])

    @property
    def tower_azimuths_deg(self) -> np.ndarray:
        """Each tower's azimuth about the firmware origin, in [0, 360) deg."""
        return np.degrees(np.arctan2(self.towers_xy_mm[:, 1], self.towers_xy_mm[:, 0])) % 360.0

    def carriages_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Carriage coordinates for nozzle positions (firmware x, y, z), (n, 3) -> (n, 3) [mm]."""
        p = np.atleast_2d(np.asarray(points_mm, dtype=float))
        dx = p[:, None, 0] - self.towers_xy_mm[None, :, 0]
        dy = p[:, None, 1] - self.towers_xy_mm[None, :, 1]
        lift = p[:, 2] + self.tilt[0] * p[:, 0] + self.tilt[1] * p[:, 1]
        return lift[:, None] + np.sqrt(self.rods_mm[None, :] ** 2 - dx**2 - dy**2)

    def nozzle_mm(self, carriages_mm: np.ndarray) -> np.ndarray:
        """Nozzle positions (firmware x, y, z) for carriage coordinates, (n, 3) -> (n, 3) [mm].

        The built-in model's forward kinematics (the three rod spheres' lower intersection,
        :func:`delta_pin.robots.linear_delta.linear_delta_closed_form_fk`), then the tilt removed.

        Raises:
            FirmwareExportError: Carriage coordinates at which the rods do not meet.
        """
        try:
            nozzle = linear_delta_closed_form_fk(self.towers_xy_mm, self.rods_mm, carriages_mm)
        except UnreachablePoseError as err:
            raise FirmwareExportError("carriage positions out of reach: the rods do not meet") from err
        except InvalidInputError as err:
            raise FirmwareExportError(str(err)) from err
        x, y = nozzle[:, 0], nozzle[:, 1]
        return np.column_stack([x, y, nozzle[:, 2] - self.tilt[0] * x - self.tilt[1] * y])


def _check_parameters(parameters: Mapping[str, float]) -> dict[str, float]:
    valid = (*LINEAR_DELTA_KEYS, *_SILENT_BASE_KEYS)
    values = {}
    for key, value in parameters.items():
        if key not in valid:
            raise FirmwareExportError(
                f"unknown linear delta key {key!r}; valid: {', '.join(valid)}"
            )
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise FirmwareExportError(f"{key} must be a finite number, got {value!r}")
        values[key] = float(value)
    return values


def printer_geometry(
    parameters: Mapping[str, float], nominal: NominalDelta, *, recentre: bool = False
) -> PrinterGeometry:
    """The identified printer in the firmwares' shared kinematic model.

    Tower i's virtual tower sits at ``(D + delta_radius + tower_i_radius) u(a_i + tower_i_angle)``
    with rods ``L + rod + rod_i`` (docs/parameters.md). The bed, the world plane z = 0 seen from the base
    placed by ``Rz Ry Rx`` and ``d_z``, is in the base frame the graph
    ``z = c + tilt_x x + tilt_y y`` with ``tilt_x = tan(delta_y) / cos(delta_x)``,
    ``tilt_y = -tan(delta_x)``, ``c = -d_z / (cos delta_x cos delta_y)``. Carriage i triggers its
    endstop at the true height ``homed_reading + carriage_i_off`` in the base frame, hence at the
    coordinate ``homed_reading + carriage_i_off - c`` above the bed.

    Args:
        parameters: Identified values by parameter key [mm, deg]; a missing key is 0.
        nominal: The printer the readings were recorded with.
        recentre: Move the firmware XY origin to the towers' circumcentre, so that three unequal
            tower radii become one radius and three angles (exact, but the print moves on the
            bed by ``origin_mm``).

    Raises:
        FirmwareExportError: An unknown key, a non-finite value, or a rod shorter than its
            tower's radius.
    """
    values = _check_parameters(parameters)
    get = values.get
    towers = np.empty((3, 2))
    rods = np.empty(3)
    endstops = np.empty(3)
    for i in range(3):
        n = i + 1
        radius = nominal.delta_radius_mm + get("delta_radius_mm", 0.0) + get(f"tower_{n}_radius_mm", 0.0)
        azimuth = math.radians(nominal.tower_azimuths_deg[i] + get(f"tower_{n}_angle_deg", 0.0))
        towers[i] = radius * math.cos(azimuth), radius * math.sin(azimuth)
        rods[i] = nominal.rod_mm + get("rod_mm", 0.0) + get(f"rod_{n}_mm", 0.0)
        endstops[i] = nominal.homed_reading_mm + get(f"carriage_{n}_off_mm", 0.0)
    a, b = math.radians(get("delta_x_deg", 0.0)), math.radians(get("delta_y_deg", 0.0))
    tilt = (math.tan(b) / math.cos(a), -math.tan(a))
    bed_at_origin = -get("d_z_mm", 0.0) / (math.cos(a) * math.cos(b))
    origin = np.zeros(2)
    if recentre:
        origin = _circumcentre(towers)
        towers = towers - origin
        bed_at_origin += tilt[0] * origin[0] + tilt[1] * origin[1]
    geometry = PrinterGeometry(towers, rods, endstops - bed_at_origin, tilt, (float(origin[0]), float(origin[1])))
    short = [i + 1 for i in range(3) if rods[i] <= geometry.tower_radii_mm[i]]
    if short:
        raise FirmwareExportError(
            f"rod {short[0]} ({rods[short[0] - 1]:.3f} mm) does not reach past its tower's radius"
        )
    return geometry


def _circumcentre(points: np.ndarray) -> np.ndarray:
    (ax, ay), (bx, by), (cx, cy) = points
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
    return np.array([
        (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d,
        (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d,
    ])


def _wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def nozzle_errors_mm(
    firmware: PrinterGeometry, truth: PrinterGeometry, print_radius_mm: float
) -> tuple[float, float]:
    """Largest nozzle errors over the print area when ``firmware`` drives ``truth`` [mm].

    For firmware targets (x, y, 0) on a polar grid within ``print_radius_mm``, the firmware
    moves each carriage ``firmware.carriages - firmware.endstop`` from its endstop; the truth's
    forward kinematics of those carriages gives where the nozzle really goes.

    Returns:
        The largest height error above the bed and the largest horizontal error [mm].
    """
    radii = np.linspace(0.0, print_radius_mm, 5)
    points = np.array([(0.0, 0.0, 0.0)] + [
        (r * math.cos(t), r * math.sin(t), 0.0)
        for r in radii[1:] for t in np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
    ])
    travel = firmware.carriages_mm(points) - firmware.endstop_mm
    nozzle = truth.nozzle_mm(truth.endstop_mm + travel)
    horizontal = np.hypot(nozzle[:, 0] - points[:, 0], nozzle[:, 1] - points[:, 1])
    return float(np.max(np.abs(nozzle[:, 2]))), float(np.max(horizontal))


@dataclass(frozen=True)
class FirmwareExport:
    """The identified factors in one firmware's terms.

    Attributes:
        firmware: ``rrf``, ``klipper`` or ``marlin``.
        text: The lines to put in the firmware's configuration (G-code or ``printer.cfg``).
        values: Every number written, full precision, by the firmware's own name
            (``M665 L``, ``stepper_a.position_endstop``) [mm, deg, % for RRF's tilt].
        geometry: What the exported values make the firmware believe (its kinematic model).
        warnings: What the firmware cannot express and the height error that leaves [mm].
        height_error_mm: Largest nozzle height error over the print area when the exported
            firmware drives the identified printer; round-off only when nothing was left out.
        horizontal_error_mm: The same for the nozzle's horizontal position [mm].
    """

    firmware: str
    text: str
    values: Mapping[str, float]
    geometry: PrinterGeometry
    warnings: tuple[str, ...] = field(default_factory=tuple)
    height_error_mm: float = 0.0
    horizontal_error_mm: float = 0.0

    def annotated_text(self) -> str:
        """``text`` after comment lines (``;`` in G-code, ``#`` in ``printer.cfg``) that name
        its origin and carry the warnings."""
        mark = "#" if self.firmware == "klipper" else ";"
        head = [f"{mark} linear delta calibration exported by delta-calib for {self.firmware}"]
        head += [f"{mark} warning: {text}" for text in self.warnings]
        return "\n".join(head) + "\n" + self.text


def _fmt(value: float, decimals: int) -> str:
    text = f"{value:.{decimals}f}"
    return "0" if float(text) == 0.0 else text.rstrip("0").rstrip(".") if "." in text else text


def export_firmware(
    firmware: str,
    parameters: Mapping[str, float],
    nominal: NominalDelta,
    *,
    recentre: bool = False,
    decimals: int = 7,
) -> FirmwareExport:
    """Export identified linear-delta parameters for one firmware.

    Args:
        firmware: ``rrf`` (RepRapFirmware M665/M666), ``klipper`` (``printer.cfg``) or
            ``marlin`` (M665/M666).
        parameters: Identified values by parameter key [mm, deg]; a missing key is 0.
        nominal: The printer the readings were recorded with.
        recentre: Express unequal tower radii exactly by moving the firmware's XY origin to the
            towers' circumcentre (see :func:`printer_geometry`); otherwise their mean is used.
        decimals: Decimals written in ``text`` (``values`` keep full precision); 7 keeps the
            written factors' round-off below 1e-6 mm of carriage travel.

    Raises:
        FirmwareExportError: An unknown firmware or key, a non-finite value, a bad geometry.
    """
    if firmware not in FIRMWARES:
        raise FirmwareExportError(f"unknown firmware {firmware!r}; valid: {', '.join(FIRMWARES)}")
    values = _check_parameters(parameters)
    truth = printer_geometry(values, nominal, recentre=recentre)
    warnings: list[str] = []
    ignored = [k for k in _SILENT_BASE_KEYS if values.get(k, 0.0) != 0.0]
    if ignored:
        warnings.append(
            f"{', '.join(ignored)} do not change the bed as the printer sees it and are not exported"
        )
    if recentre and any(truth.origin_mm):
        warnings.append(
            "firmware XY origin moved to the towers' circumcentre, "
            f"({truth.origin_mm[0]:+.4f}, {truth.origin_mm[1]:+.4f}) mm from the calibrated model's "
            "centre: prints land there on the bed"
        )
    radii = truth.tower_radii_mm
    radius = float(np.mean(radii))
    if np.ptp(radii) > NEGLIGIBLE_MM:
        hint = (" (Marlin: DELTA_RADIUS_TRIM_TOWER in Configuration.h, at compile time)"
                if firmware == "marlin" else "")
        warnings.append(
            f"tower radii differ ({', '.join(f'{r:.4f}' for r in radii)} mm): {firmware} has one "
            f"delta radius; exported their mean{hint}; use recentre to express them exactly"
        )
    builder = {"rrf": _rrf, "klipper": _klipper, "marlin": _marlin}[firmware]
    text, numbers, geometry, more = builder(truth, radius, decimals, nominal)
    warnings.extend(more)
    height, horizontal = nozzle_errors_mm(geometry, truth, nominal.print_radius_mm)
    if max(height, horizontal) > NEGLIGIBLE_MM:
        warnings.append(
            f"what {firmware} cannot hold leaves nozzle errors of up to {height:.4f} mm in height "
            f"and {horizontal:.4f} mm across within {nominal.print_radius_mm:g} mm of the centre"
        )
    return FirmwareExport(firmware, text, numbers, geometry, tuple(warnings), height, horizontal)


def _towers_at(radius: float, azimuths_deg: np.ndarray) -> np.ndarray:
    angles = np.radians(azimuths_deg)
    return radius * np.column_stack([np.cos(angles), np.sin(angles)])


def _rrf(truth: PrinterGeometry, radius: float, decimals: int, nominal: NominalDelta):
    """RepRapFirmware: LinearDeltaKinematics.cpp's Recalc, Transform, NormaliseEndstopAdjustments."""
    corrections = [_wrap_deg(az - nom) for az, nom in zip(truth.tower_azimuths_deg, _NOMINAL_AZIMUTHS_DEG)]
    rods = truth.rods_mm
    # homedCarriageHeights[i] = H + sqrt(L_i^2 - R^2) + endstopAdjustments[i]; RRF keeps the
    # adjustments' mean at zero (NormaliseEndstopAdjustments) and moves it into H.
    base = truth.endstop_mm - np.sqrt(rods**2 - radius**2)
    height = float(np.mean(base))
    adjust = base - height
    tilt_pct = (100.0 * truth.tilt[0], 100.0 * truth.tilt[1])
    numbers = {"M665 R": radius, "M665 H": height}
    numbers.update({f"M665 L{i + 1}": float(rods[i]) for i in range(3)})
    numbers.update({f"M665 {c}": corrections[i] for i, c in enumerate("XYZ")})
    numbers.update({f"M666 {c}": float(adjust[i]) for i, c in enumerate("XYZ")})
    numbers.update({"M666 A": tilt_pct[0], "M666 B": tilt_pct[1]})
    f = lambda v: _fmt(v, decimals)  # noqa: E731
    diag = f(rods[0]) if np.ptp(rods) <= _EQUAL_TOL_MM else ":".join(f(r) for r in rods)
    text = (
        f"M665 L{diag} R{f(radius)} H{f(height)} X{f(corrections[0])} Y{f(corrections[1])} "
        f"Z{f(corrections[2])}\n"
        f"M666 X{f(adjust[0])} Y{f(adjust[1])} Z{f(adjust[2])} A{f(tilt_pct[0])} B{f(tilt_pct[1])}\n"
    )
    towers = _towers_at(radius, np.add(_NOMINAL_AZIMUTHS_DEG, corrections))
    endstops = height + np.sqrt(rods**2 - radius**2) + adjust
    geometry = PrinterGeometry(towers, rods, endstops, truth.tilt, truth.origin_mm)
    return text, numbers, geometry, []


def _klipper(truth: PrinterGeometry, radius: float, decimals: int, nominal: NominalDelta):
    """Klipper: klippy/kinematics/delta.py (abs_endstops, towers, arm2)."""
    angles = truth.tower_azimuths_deg
    rods = truth.rods_mm
    # abs_endstop_i = position_endstop_i + sqrt(arm_length_i^2 - delta_radius^2)
    endstops = truth.endstop_mm - np.sqrt(rods**2 - radius**2)
    f = lambda v: _fmt(v, decimals)  # noqa: E731
    numbers = {"printer.delta_radius": radius}
    lines = ["[printer]", "kinematics: delta", f"delta_radius: {f(radius)}", ""]
    for i, name in enumerate("abc"):
        section = f"stepper_{name}"
        numbers.update({
            f"{section}.position_endstop": float(endstops[i]),
            f"{section}.angle": float(angles[i]),
            f"{section}.arm_length": float(rods[i]),
        })
        lines += [
            f"[{section}]", f"position_endstop: {f(endstops[i])}", f"angle: {f(angles[i])}",
            f"arm_length: {f(rods[i])}", "",
        ]
    warnings = []
    if _tilt_matters(truth.tilt, nominal):
        warnings.append(_tilt_warning("klipper", truth.tilt))
    towers = _towers_at(radius, angles)
    geometry = PrinterGeometry(towers, rods, endstops + np.sqrt(rods**2 - radius**2), (0.0, 0.0), truth.origin_mm)
    return "\n".join(lines), numbers, geometry, warnings


def _marlin(truth: PrinterGeometry, radius: float, decimals: int, nominal: NominalDelta):
    """Marlin: module/delta.cpp (recalc_delta_settings, DELTA_Z) and homeaxis/home_delta."""
    trims = [_wrap_deg(az - nom) for az, nom in zip(truth.tower_azimuths_deg, _NOMINAL_AZIMUTHS_DEG)]
    rods = truth.rods_mm
    diagonal = float(np.mean(rods))
    rod_trims = rods - diagonal
    # Homing backs carriage i off its endstop by -M666_i >= 0 and calls that (0, 0, H): the
    # endstop is at H + sqrt(L_i^2 - R^2) - M666_i. M666 must be <= 0, so H is the lowest.
    base = truth.endstop_mm - np.sqrt(rods**2 - radius**2)
    height = float(np.min(base))
    adjust = height - base
    f = lambda v: _fmt(v, decimals)  # noqa: E731
    # homeaxis() skips a back-off of minDistance or less: a tower corrected by less would keep
    # its endstop error. A common shift of every correction, taken by H, moves them all past it.
    backoff = nominal.marlin_min_backoff_mm
    if np.any((adjust < -NEGLIGIBLE_MM) & (adjust >= -backoff)):
        shift = backoff + max(1e-3, 10.0**-decimals)
        adjust, height = adjust - shift, height - shift
    # only the text's round-off can still put a correction inside the back-off
    written = np.array([float(f(a)) for a in adjust])
    numbers = {"M665 L": diagonal, "M665 R": radius, "M665 H": height}
    numbers.update({f"M665 {c}": trims[i] for i, c in enumerate("XYZ")})
    numbers.update({f"M666 {c}": float(adjust[i]) for i, c in enumerate("XYZ")})
    rod_text = ""
    if any(f(t) != "0" for t in rod_trims):
        numbers.update({f"M665 {c}": float(rod_trims[i]) for i, c in enumerate("ABC")})
        rod_text = f" A{f(rod_trims[0])} B{f(rod_trims[1])} C{f(rod_trims[2])}"
    text = (
        f"M665 L{f(diagonal)} R{f(radius)} H{f(height)} X{f(trims[0])} Y{f(trims[1])} "
        f"Z{f(trims[2])}{rod_text}\n"
        f"M666 X{f(adjust[0])} Y{f(adjust[1])} Z{f(adjust[2])}\n"
    )
    warnings = [
        f"M666 {c}{f(adjust[i])}: Marlin's homing skips a back-off of {backoff:g} mm or less, so tower {c} "
        "keeps that endstop error (write more decimals)"
        for i, c in enumerate("XYZ") if -backoff <= written[i] < 0.0
    ]
    if rod_text:
        warnings.append(
            "rods differ: written as M665 A B C diagonal rod trims, which only recent Marlin 2.x "
            "reads; older Marlin needs DELTA_DIAGONAL_ROD_TRIM_TOWER at compile time"
        )
    if _tilt_matters(truth.tilt, nominal):
        warnings.append(_tilt_warning("marlin", truth.tilt))
    towers = _towers_at(radius, np.add(_NOMINAL_AZIMUTHS_DEG, trims))
    endstops = height + np.sqrt(rods**2 - radius**2) - adjust
    geometry = PrinterGeometry(towers, diagonal + rod_trims, endstops, (0.0, 0.0), truth.origin_mm)
    return text, numbers, geometry, warnings


def _tilt_matters(tilt: tuple[float, float], nominal: NominalDelta) -> bool:
    """The tilt moves the nozzle by more than :data:`NEGLIGIBLE_MM` at the print area's edge."""
    return math.hypot(*tilt) * nominal.print_radius_mm > NEGLIGIBLE_MM


def _tilt_warning(firmware: str, tilt: tuple[float, float]) -> str:
    slope = math.hypot(*tilt)
    return (
        f"bed tilt {math.degrees(math.atan(slope)):.4g} deg ({100 * tilt[0]:+.4g} % in x, {100 * tilt[1]:+.4g} % "
        f"in y) cannot be held by {firmware}'s delta kinematics: not exported (level the bed, or use a bed mesh)"
    )
