"""The firmware's own fit: the probes fitted again with only the keys one firmware can hold.

A calibration may identify more than a firmware can hold (the bed tilt in Klipper or Marlin,
unequal rods in the nine factors); leaving those values out of the export leaves the rest
fitted together with them, and the firmware then does worse than its own calibration from the
same probes. So the export refits the same data, with the same noise, freeing only the
firmware's own calibration set (:data:`FIRMWARE_CALIBRATION_KEYS`), exports that fit, and says
in mm what the firmware will still get wrong over the probed area compared with the full
calibration, and what would take it (a bed mesh).

Per-tower arm lengths, which every one of the three firmwares can hold, are freed beside that set
only where model selection over the probe points recommends them (cross-validation over the
probes and the one-standard-error rule, :func:`~identification.project.selection.select_model`):
on 7 to 40 points three more keys usually predict worse than the firmware's own set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from delta_pin import ClosedChainKinematics, robot_parameters, unit_scale
from identification.linear_delta.firmware_export import (
    _SILENT_BASE_KEYS,
    FIRMWARES,
    LINEAR_DELTA_KEYS,
    NEGLIGIBLE_MM,
    FirmwareExport,
    FirmwareExportError,
    NominalDelta,
    PrinterGeometry,
    export_firmware,
    printer_geometry,
)
from identification.project.poses import pose_index
from identification.project.problem import CalibrationProblem
from identification.project.project_file import CalibrationProject, ModelCandidate
from identification.project.selection import ModelSelection, select_model

if TYPE_CHECKING:
    from identification.project.problem import CalibrationSolution

__all__ = ["FIRMWARE_CALIBRATION_KEYS", "FIRMWARE_MESH", "PER_TOWER_RODS", "FirmwareRefit", "refit_for_firmware"]

_ENDSTOPS = ("carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm")
_TOWER_RODS = ("rod_1_mm", "rod_2_mm", "rod_3_mm")
#: The name of the firmware's set with per-tower arm lengths among the selection's candidates.
PER_TOWER_RODS = "per_tower_rods"
_SIX = (*_ENDSTOPS, "delta_radius_mm", "tower_1_angle_deg", "tower_2_angle_deg")

#: Each firmware's own calibration set, as candidate key sets tried in order (the first the
#: probes can separate is freed): Klipper's DELTA_CALIBRATE (three endstops, the delta radius,
#: the angles of towers A and B), Marlin's G33 (M666 X Y Z, M665 R and the X, Y angle trims; H
#: is the endstops' common part), RepRapFirmware's G32 with 9, 7 or 6 factors.
FIRMWARE_CALIBRATION_KEYS: Mapping[str, tuple[tuple[str, ...], ...]] = {
    "klipper": (_SIX,),
    "marlin": (_SIX,),
    "rrf": ((*_SIX, "rod_mm", "delta_x_deg", "delta_y_deg"), (*_SIX, "rod_mm"), _SIX),
}

#: What takes the height error a firmware's delta kinematics leave, in each firmware's words.
FIRMWARE_MESH: Mapping[str, str] = {
    "klipper": "Klipper's bed_mesh (BED_MESH_CALIBRATE)",
    "marlin": "Marlin's unified bed levelling (UBL, G29)",
    "rrf": "RepRapFirmware's mesh bed compensation (G29)",
}

#: Keys each firmware's export holds exactly (a known value of one of them is kept in the refit).
_HELD_BY = {
    "klipper": (*_ENDSTOPS, "delta_radius_mm", "tower_1_angle_deg", "tower_2_angle_deg", "tower_3_angle_deg",
                "rod_mm", "rod_1_mm", "rod_2_mm", "rod_3_mm", "d_z_mm", *_SILENT_BASE_KEYS),
}
_HELD_BY["marlin"] = _HELD_BY["klipper"]
_HELD_BY["rrf"] = (*_HELD_BY["klipper"], "delta_x_deg", "delta_y_deg")


@dataclass(frozen=True)
class FirmwareRefit:
    """The probes fitted with one firmware's own calibration set, and what that leaves.

    Attributes:
        firmware: ``klipper``, ``marlin`` or ``rrf``.
        keys: The keys freed in the refit.
        parameters: The refit's values (freed and held), in [mm, deg].
        export: The refit in the firmware's terms.
        fit_rms_mm: RMS probe residual of the refit [mm].
        full_rms_mm: RMS probe residual of the full calibration [mm].
        probed_radius_mm: Radius of the probed area about the firmware's centre [mm].
        remaining_max_mm: Largest height difference over the probed area between the nozzle
            the firmware places and where the full calibration puts it [mm].
        remaining_rms_mm: The same as an RMS over the probed area [mm].
        left_out: What the full calibration holds that the firmware does not, in words.
        warnings: What the firmware will still get wrong, and the export's own warnings.
        selection: The choice between the firmware's own set and the same with per-tower arm
            lengths (:class:`~identification.project.selection.ModelSelection`), or None when it
            was not weighed (the arm lengths held known, or too few probes).
    """

    firmware: str
    keys: tuple[str, ...]
    parameters: Mapping[str, float]
    export: FirmwareExport
    fit_rms_mm: float
    full_rms_mm: float
    probed_radius_mm: float
    remaining_max_mm: float
    remaining_rms_mm: float
    left_out: tuple[str, ...]
    warnings: tuple[str, ...]
    selection: ModelSelection | None = None

    def selection_line(self) -> str:
        """One line: whether per-tower arm lengths were freed, and what the probes said."""
        if self.selection is None:
            return ""
        own, rods = self.selection.candidates
        chosen = "freed" if self.selection.recommended == PER_TOWER_RODS else "not freed"
        return (
            f"per-tower arm lengths {chosen}: held out over {self.selection.folds} folds of the "
            f"{self.selection.poses} probes, the firmware's set predicts {own.cv_rms_mm:.4f} mm "
            f"(se {own.cv_se_mm:.4f}), with the arm lengths {rods.cv_rms_mm:.4f} mm (se {rods.cv_se_mm:.4f})"
        )


def _printer_keys(values: Mapping[str, float]) -> dict[str, float]:
    """The values the printer geometry reads (the measurements' own keys, a probe's bias, left out)."""
    valid = (*LINEAR_DELTA_KEYS, *_SILENT_BASE_KEYS)
    return {k: v for k, v in values.items() if k in valid}


def _refit(solution: CalibrationSolution, firmware: str) -> tuple[CalibrationProblem, ModelSelection | None]:
    """The same data and noise, with the first candidate set of the firmware the data separate, and
    per-tower arm lengths where selection over the probes recommends them."""
    problem = solution.problem
    own = problem.measurement_keys
    fitted = {k: v * unit_scale(k) for k, v in solution.fit.estimates.items()}
    # a probe's own offset belongs to the probe, not to the printer: held where the full fit put it
    held = {k: v for k, v in {**problem.known, **fitted}.items() if k in own}
    held.update({k: v for k, v in problem.known.items() if k in _HELD_BY[firmware]})
    robot = problem.kinematics.robot

    def build(candidate: tuple[str, ...]) -> CalibrationProblem:
        keys = tuple(k for k in candidate if k not in held)
        robot_keys = [k for k in (*keys, *held) if k not in own]
        kinematics = ClosedChainKinematics(
            robot, robot_parameters(robot, robot_keys), base_position=problem.kinematics.base_position
        )
        kinematics.set_parameters({k: v for k, v in held.items() if k not in own})
        return CalibrationProblem(kinematics, problem.data, keys, held, problem.prior, problem.bounds, problem.source)

    *larger, smallest = FIRMWARE_CALIBRATION_KEYS[firmware]
    separable = (p for p in map(build, larger) if p.observability().separable)
    chosen = next(separable, None) or build(smallest)
    if any(k in held for k in (*_TOWER_RODS, "rod_mm")):
        return chosen, None
    rods = (*(k for k in chosen.keys if k != "rod_mm"), *_TOWER_RODS)
    project = CalibrationProject(
        problem.source, robot, tuple(problem.kinematics.base_position), tuple(chosen.keys), held, {}, {},
        problem.data, candidates=(ModelCandidate(PER_TOWER_RODS, rods, rods),),
    )
    poses = len(pose_index(problem.data))
    if poses < 2 * len(rods):
        return chosen, None
    selection = select_model(project)
    return (build(rods) if selection.recommended == PER_TOWER_RODS else chosen), selection


def _rms_mm(solution: CalibrationSolution) -> float:
    every = np.concatenate([np.asarray(r).reshape(-1) for r in solution.after])
    return float(np.sqrt(np.mean(every**2))) * 1e3


def _disk(radius_mm: float, count: int = 400) -> np.ndarray:
    """About ``count`` points evenly over a disk of ``radius_mm`` (a square grid clipped), z = 0."""
    step = radius_mm * math.sqrt(math.pi / count)
    ticks = np.arange(-radius_mm, radius_mm + step / 2, step)
    x, y = np.meshgrid(ticks, ticks)
    inside = np.hypot(x, y) <= radius_mm
    return np.column_stack([x[inside], y[inside], np.zeros(int(inside.sum()))])


def _height_differences(firmware: PrinterGeometry, truth: PrinterGeometry, radius_mm: float) -> np.ndarray:
    """Nozzle height above the bed where ``firmware`` aims at the bed and ``truth`` is the printer [mm]."""
    points = _disk(radius_mm)
    travel = firmware.carriages_mm(points) - firmware.endstop_mm
    return truth.nozzle_mm(truth.endstop_mm + travel)[:, 2]


def _left_out(full: Mapping[str, float], refit: Mapping[str, float], nominal: NominalDelta) -> list[str]:
    """The full calibration's values the refit does not carry, in words."""
    words = []
    tilt = printer_geometry(full, nominal).tilt
    if math.hypot(*tilt) * nominal.print_radius_mm > NEGLIGIBLE_MM:
        words.append(f"bed tilt {math.degrees(math.atan(math.hypot(*tilt))):.3f} deg")
    for key in (*LINEAR_DELTA_KEYS, *_SILENT_BASE_KEYS):
        if key in ("delta_x_deg", "delta_y_deg"):
            continue
        # a degree turns a tower by its radius times the angle
        reach_mm = 1.0 if key.endswith("_mm") else math.radians(1.0) * nominal.delta_radius_mm
        if key not in refit and abs(full.get(key, 0.0)) * reach_mm > NEGLIGIBLE_MM:
            words.append(f"{key} {full[key]:+.4g}")
    return words


def refit_for_firmware(firmware: str, solution: CalibrationSolution, nominal: NominalDelta) -> FirmwareRefit:
    """Fit the solution's probes again with the firmware's own calibration set and export that.

    Args:
        firmware: ``klipper``, ``marlin`` or ``rrf``.
        solution: The full calibration of a linear delta from bed probes.
        nominal: The printer the readings were recorded with.

    Raises:
        FirmwareExportError: An unknown firmware, or values the firmware cannot be given.
        SolverError: The refit does not converge.
    """
    if firmware not in FIRMWARE_CALIBRATION_KEYS:
        raise FirmwareExportError(f"unknown firmware {firmware!r}; valid: {', '.join(FIRMWARES)}")
    problem, selection = _refit(solution, firmware)
    refit = problem.solve(drop_unobservable=True)
    parameters = _printer_keys(refit.parameters)
    export = export_firmware(firmware, parameters, nominal)
    full = _printer_keys(solution.parameters)
    truth = printer_geometry(full, nominal)
    # the probed area: where the firmware itself puts the probes (recorded reading - endstop = travel)
    readings = np.vstack([d.actuated for d in solution.problem.data]) * 1e3
    probes = export.geometry.nozzle_mm(export.geometry.endstop_mm + readings - nominal.homed_reading_mm)
    radius = float(np.max(np.hypot(probes[:, 0], probes[:, 1])))
    heights = _height_differences(export.geometry, truth, radius)
    worst, rms = float(np.max(np.abs(heights))), float(np.sqrt(np.mean(heights**2)))
    left_out = _left_out(full, parameters, nominal)
    warnings = []
    if worst > NEGLIGIBLE_MM:
        what = ", ".join(left_out) if left_out else "what the full calibration holds beyond it"
        warnings.append(
            f"left out of {firmware}'s calibration: {what}; {firmware} will still be off by up to {worst:.3f} mm in height "
            f"(rms {rms:.3f} mm) within the probed {radius:.0f} mm of the centre; {FIRMWARE_MESH[firmware]} "
            "can take it"
        )
    warnings += list(export.warnings)
    return FirmwareRefit(
        firmware, tuple(refit.problem.keys), parameters, export, _rms_mm(refit), _rms_mm(solution), radius,
        worst, rms, tuple(left_out), tuple(warnings), selection,
    )
