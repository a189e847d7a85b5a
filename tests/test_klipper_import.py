"""``delta-calib import klipper``: a printer.cfg written the way Klipper's SAVE_CONFIG writes it,
from a printer of known geometry, imports, calibrates back to that geometry, and exports lines
that Klipper's own kinematics (transcribed in test_firmware_export) drive like the true printer.

The simulator below is written from Klipper's sources, not from the importer: DELTA_CALIBRATE's
default probe points (klippy/extras/delta_calibrate.py), each tower's carriage from the closed-form
inverse kinematics of the *true* printer, and the stable position Klipper saves, the steps taken
down from the true endstop (``heightN_pos``), with ``heightN`` the probe's z_offset.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field

import numpy as np
import pytest
from test_firmware_export import Klipper

from identification.cli import main

STEP_MM = 40.0 / (200 * 16)     # rotation_distance 40, full_steps_per_rotation 200, microsteps 16


@dataclass
class TruePrinter:
    """A linear delta's true geometry: virtual tower radius, azimuths, rods, carriage height at each endstop."""

    radius_mm: float = 140.3
    angles_deg: tuple = (209.6, 330.45, 90.0)
    arms_mm: tuple = (250.0, 250.0, 250.0)
    endstops_mm: tuple = (502.3, 501.6, 502.9)      # carriage pivot height above the bed at the endstop
    steps_mm: tuple = (STEP_MM, STEP_MM, STEP_MM)

    def carriages_mm(self, nozzle: np.ndarray) -> np.ndarray:
        """Closed-form inverse kinematics: each carriage pivot's height for the nozzle at (x, y, z)."""
        out = []
        for angle, arm in zip(self.angles_deg, self.arms_mm):
            tower = self.radius_mm * np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
            out.append(nozzle[2] + math.sqrt(arm**2 - float(np.sum((nozzle[:2] - tower) ** 2))))
        return np.array(out)

    def stable_position(self, nozzle: np.ndarray) -> np.ndarray:
        """The steps each stepper took down from its endstop to put the nozzle there (Klipper's stable position)."""
        return (np.array(self.endstops_mm) - self.carriages_mm(nozzle)) / np.array(self.steps_mm)


@dataclass
class SavedConfig:
    """What the printer.cfg says: the geometry Klipper was running with, and its probe's z_offset."""

    radius_mm: float = 140.0
    angles_deg: tuple = (210.0, 330.0, 90.0)
    arms_mm: tuple = (250.0, 250.0, 250.0)
    endstops_mm: tuple = (295.0, 295.0, 295.0)
    z_offset_mm: float = 1.35
    probe_radius_mm: float = 90.0
    manual: list = field(default_factory=list)       # (height, nozzle xyz) of DELTA_ANALYZE MANUAL_HEIGHT


def delta_calibrate_points(radius: float) -> np.ndarray:
    """DELTA_CALIBRATE's default probe points for ``[delta_calibrate] radius``."""
    points = [(0.0, 0.0)]
    for i, scatter in enumerate((0.95, 0.90, 0.85, 0.70, 0.75, 0.80)):
        a = math.radians(90.0 + 60.0 * i)
        points.append((math.cos(a) * radius * scatter, math.sin(a) * radius * scatter))
    return np.array(points)


def klipper_printer_cfg(truth: TruePrinter, saved: SavedConfig, *, points=None, decimals: int = 3,
                        autosave: bool = True) -> str:
    """A printer.cfg as a user has it after DELTA_CALIBRATE and SAVE_CONFIG.

    The regular part holds the hand-written sections (an older geometry, which the block
    overrides); below Klipper's header each line is prefixed ``#*# `` and values are written
    ``key = value`` with Klipper's formats (``%.6f`` geometry, ``%.3f`` stable positions).
    """
    points = delta_calibrate_points(saved.probe_radius_mm) if points is None else points
    probes = [(saved.z_offset_mm, truth.stable_position(np.array([x, y, saved.z_offset_mm]))) for x, y in points]
    manual = [(h, truth.stable_position(np.asarray(p, float))) for h, p in saved.manual]
    regular = [
        "# my delta", "[printer]", "kinematics: delta", "max_velocity: 300", "max_accel: 3000",
        "delta_radius: 139.0  # measured by hand", "", "[probe]", "pin: PC4", f"z_offset: {saved.z_offset_mm}", "",
    ]
    for name in "abc":
        regular += [f"[stepper_{name}]", "step_pin: PF0", "dir_pin: PF1", "rotation_distance: 40", "microsteps: 16",
                    "endstop_pin: ^PE5", "homing_speed: 50"]
        if name == "a":
            regular += ["position_endstop: 290", "arm_length: 249.0"]
        regular.append("")
    regular += ["[delta_calibrate]", f"radius: {saved.probe_radius_mm}", "horizontal_move_z: 10", ""]
    block = ["[printer]", f"delta_radius = {saved.radius_mm:.6f}", ""]
    for i, name in enumerate("abc"):
        block += [f"[stepper_{name}]", f"angle = {saved.angles_deg[i]:.6f}", f"arm_length = {saved.arms_mm[i]:.6f}",
                  f"position_endstop = {saved.endstops_mm[i]:.6f}", ""]
    block.append("[delta_calibrate]")
    for i, (height, steps) in enumerate(probes):
        block += [f"height{i} = {height}", f"height{i}_pos = " + ",".join(f"{s:.{decimals}f}" for s in steps)]
    for i, (height, steps) in enumerate(manual):
        block += [f"manual_height{i} = {height}", f"manual_height{i}_pos = " + ",".join(f"{s:.{decimals}f}" for s in steps)]
    if not autosave:
        return "\n".join(regular + block) + "\n"
    header = ["#*# <---------------------- SAVE_CONFIG ---------------------->",
              "#*# DO NOT EDIT THIS BLOCK OR BELOW. The contents are auto-generated.", "#*#"]
    return "\n".join(regular + header + [("#*# " + line).strip() for line in block]) + "\n"


def truth_in_project_keys(truth: TruePrinter, saved: SavedConfig, factors: int = 6) -> dict[str, float]:
    """The true printer in the keys of the imported project (nominal: the saved geometry, H = stepper_a's endstop)."""
    homed = saved.endstops_mm[0] + math.sqrt(saved.arms_mm[0] ** 2 - saved.radius_mm**2)
    values = {f"carriage_{i + 1}_off_mm": truth.endstops_mm[i] - homed for i in range(3)}
    values["delta_radius_mm"] = truth.radius_mm - saved.radius_mm
    for i in range(2):
        values[f"tower_{i + 1}_angle_deg"] = truth.angles_deg[i] - saved.angles_deg[i]
    if factors >= 7:
        values["rod_mm"] = truth.arms_mm[0] - saved.arms_mm[0]
    return values


def import_and_calibrate(tmp_path, text: str, *extra: str) -> tuple[dict, str]:
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(text)
    assert main(["import", "klipper", str(cfg), "--out", str(tmp_path / "project"), *extra]) == 0
    project = tmp_path / "project" / "calibration.toml"
    homed = project.read_text().split("--homed-height-mm ")[1].split()[0]
    assert main(["calibrate", str(project), "--json", str(tmp_path / "result.json"), "--quiet",
                 "--export", "klipper", "--export-out", str(tmp_path / "calibrated.cfg"), "--homed-height-mm", homed]) == 0
    return json.loads((tmp_path / "result.json").read_text()), (tmp_path / "calibrated.cfg").read_text()


def held_out_travel_error_mm(truth: TruePrinter, exported: str) -> float:
    """Largest difference, over a held-out grid, between the travel Klipper (configured by ``exported``)
    commands for a nozzle position and the travel the true printer needs for it."""
    klipper = Klipper(exported)
    worst = 0.0
    for x in np.linspace(-100.0, 100.0, 9):
        for y in np.linspace(-100.0, 100.0, 9):
            if x * x + y * y > 100.0**2:
                continue
            for z in (0.0, 0.2, 30.0):
                nozzle = np.array([x, y, z])
                true_travel = truth.carriages_mm(nozzle) - np.array(truth.endstops_mm)
                worst = max(worst, float(np.max(np.abs(klipper.travel(nozzle) - true_travel))))
    return worst


def test_klipper_save_config_round_trip_is_exact(tmp_path):
    truth, saved = TruePrinter(), SavedConfig()
    result, exported = import_and_calibrate(tmp_path, klipper_printer_cfg(truth, saved, decimals=9))
    expected = truth_in_project_keys(truth, saved)
    for key, value in expected.items():
        assert result["parameters"][key] == pytest.approx(value, abs=1e-6), key
    assert held_out_travel_error_mm(truth, exported) < 1e-6


def test_unequal_arms_and_manual_heights(tmp_path):
    """Per-tower arm lengths are held as known rods; manual heights (nozzle touches) join the probes."""
    truth = TruePrinter(arms_mm=(250.0, 250.6, 249.7))
    saved = SavedConfig(arms_mm=truth.arms_mm, manual=[(0.0, (20.0, -30.0, 0.0)), (0.1, (-40.0, 10.0, 0.1))])
    result, exported = import_and_calibrate(tmp_path, klipper_printer_cfg(truth, saved, decimals=9))
    known = tomllib.loads((tmp_path / "project" / "calibration.toml").read_text())["parameters"]["known"]
    assert known == pytest.approx({"d_z_mm": 0.0, "rod_2_mm": 0.6, "rod_3_mm": -0.3}, abs=1e-12)
    assert len((tmp_path / "project" / "probe_points.csv").read_text().splitlines()) == 1 + 7 + 2
    expected = truth_in_project_keys(truth, saved)
    for key, value in expected.items():
        assert result["parameters"][key] == pytest.approx(value, abs=1e-6), key
    assert held_out_travel_error_mm(truth, exported) < 1e-6


def test_klippers_own_rounding_with_more_points_and_seven_factors(tmp_path):
    """Klipper's %.3f stable positions (a thousandth of a 0.0125 mm step) on 25 points, the rod
    freed too: the truth within a few std, and the export within 0.05 micrometre of it."""
    truth = TruePrinter()
    saved = SavedConfig()
    rings = [(0.0, 0.0)] + [(r * math.cos(a), r * math.sin(a)) for r in (45.0, 90.0)
                            for a in np.radians(np.arange(0.0, 360.0, 30.0))]
    result, exported = import_and_calibrate(tmp_path, klipper_printer_cfg(truth, saved, points=np.array(rings)),
                                            "--factors", "7")
    expected = truth_in_project_keys(truth, saved, factors=7)
    for key, value in expected.items():
        assert abs(result["parameters"][key] - value) < 4.0 * result["std"][key] + 1e-6, key
    assert held_out_travel_error_mm(truth, exported) < 5e-5


def test_plain_sections_without_the_save_config_block(tmp_path, capsys):
    truth, saved = TruePrinter(), SavedConfig()
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(klipper_printer_cfg(truth, saved, decimals=9, autosave=False))
    assert main(["import", "klipper", str(cfg), "--out", str(tmp_path / "p")]) == 0
    assert "7 probe points" in capsys.readouterr().out
    again = tmp_path / "autosaved.cfg"
    again.write_text(klipper_printer_cfg(truth, saved, decimals=9))
    assert main(["import", "klipper", str(again), "--out", str(tmp_path / "q")]) == 0
    for name in ("probe_points.csv",):
        assert (tmp_path / "p" / name).read_text() == (tmp_path / "q" / name).read_text()


# ---- bad input: one line naming the section and key, exit 2 -----------------------------------


def _bad(tmp_path, capsys, text: str, *extra: str) -> str:
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(text)
    capsys.readouterr()
    assert main(["import", "klipper", str(cfg), "--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
    return err


def _good() -> str:
    return klipper_printer_cfg(TruePrinter(), SavedConfig())


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.replace("kinematics: delta", "kinematics: cartesian"), "[printer] kinematics: 'cartesian' is not a delta"),
    (lambda t: t.replace("kinematics: delta\n", ""), "[printer] kinematics: missing"),
    (lambda t: t.replace("[printer]", "[printerx]"), "[printer]: no [printer] section"),
    (lambda t: t.replace("#*# [stepper_b]", "#*# [stepper_x]").replace("[stepper_b]", "[stepper_y]"),
     "[stepper_b]: no [stepper_b] section"),
    (lambda t: t.replace("[printer]", "[include printer_base.cfg]\n[printerx]", 1).replace("#*# [printer]", "#*# [printerx]"),
     "no [printer] section; a delta printer.cfg has [printer], [stepper_a], [stepper_b], [stepper_c] and "
     "[delta_calibrate]; its [include] files are not read"),
    (lambda t: t.replace("rotation_distance: 40\nmicrosteps: 16\nendstop_pin: ^PE5\nhoming_speed: 50\n"
                         "position_endstop", "microsteps: 16\nposition_endstop"), "[stepper_a] rotation_distance: missing"),
    (lambda t: "\n".join(line for line in t.splitlines() if "height" not in line), "[delta_calibrate] height0: no probe"),
    (lambda t: t.replace("#*# height3_pos = ", "#*# height3_pos = 1,"), "[delta_calibrate] height3_pos: "),
    (lambda t: t.replace("arm_length = 250.000000", "arm_length = long", 1), "[stepper_a] arm_length: 'long' is not"),
])
def test_bad_printer_cfg(tmp_path, capsys, edit, message):
    assert message in _bad(tmp_path, capsys, edit(_good()))


def test_fewer_probes_than_factors(tmp_path, capsys):
    text = klipper_printer_cfg(TruePrinter(), SavedConfig(), points=delta_calibrate_points(80.0)[:5])
    err = _bad(tmp_path, capsys, text)
    assert "[delta_calibrate] height0: 5 probe points (height0, height1, height2, height3, height4), fewer than " \
           "the 6 factors asked" in err


def test_an_edited_save_config_block_is_refused(tmp_path, capsys):
    err = _bad(tmp_path, capsys, _good().replace("#*# [printer]", "[printer]"))
    assert "lacks Klipper's '#*# ' prefix" in err


def test_outputs_are_checked_and_never_replace_the_printer_cfg(tmp_path, capsys):
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(_good())
    out = tmp_path / "project"
    assert main(["import", "klipper", str(cfg), "--out", str(out)]) == 0
    first = (out / "calibration.toml").read_text()
    capsys.readouterr()
    assert main(["import", "klipper", str(cfg), "--out", str(out)]) == 2
    assert "give --force" in capsys.readouterr().err
    assert main(["import", "klipper", str(cfg), "--out", str(out), "--force", "--factors", "7"]) == 0
    assert (out / "calibration.toml").read_text() != first
    # the printer.cfg itself under a name the project writes: refused, even with --force
    inside = out / "calibration.toml"
    inside.write_text(_good())
    capsys.readouterr()
    assert main(["import", "klipper", str(inside), "--out", str(out), "--force"]) == 2
    assert "--out" in capsys.readouterr().err
    assert inside.read_text() == _good()
    assert main(["import", "klipper", str(cfg), "--out", str(cfg)]) == 2
    assert cfg.read_text() == _good()
