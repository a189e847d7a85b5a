"""Firmware export round trip: SPEC's linear-delta geometry, written here from its definition,
gives the carriage readings at bed-probe triggers; the exported text, read back through each
firmware's own kinematics (ported here from RepRapFirmware's LinearDeltaKinematics.cpp,
Klipper's kinematics/delta.py and mathutil.trilateration, Marlin's module/delta.cpp and its
delta homing), must reproduce them to 1e-6 mm for what the firmware can express, and warn
for what it cannot."""

from __future__ import annotations

import configparser
import math
import re

import numpy as np
import pytest

from identification.linear_delta.firmware_export import (
    FirmwareExportError,
    NominalDelta,
    export_firmware,
)

NOMINAL = NominalDelta(homed_height_mm=250.0)
AZIMUTHS = (210.0, 330.0, 90.0)
R_CARRIAGE, E_EFFECTOR, L_ROD = 140.0, 35.0, 215.0
TOL_MM = 1e-6


# ---- SPEC's geometry, from its definition ---------------------------------------------------


def _u(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def spec_probe(p: dict, xy_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nozzle (base frame) on the bed above base XY ``xy_base`` and the recorded readings.

    The base sits in the world by ``Rz(delta_z) Ry(delta_y) Rx(delta_x)`` and ``(d_x, d_y, d_z)``;
    the bed is the world plane z = 0; carriage i moves along the base-z line through
    ``e u(a_i) + (D + delta_radius + tower_i_radius) u(a_i + tower_i_angle)``; the effector's
    pivot is at ``p + e u(a_i)``; rods are ``L + rod + rod_i``; recorded = true - offset.
    """
    g = lambda k: p.get(k, 0.0)  # noqa: E731
    rot = _rot_z(math.radians(g("delta_z_deg"))) @ _rot_y(math.radians(g("delta_y_deg"))) @ _rot_x(
        math.radians(g("delta_x_deg")))
    t = np.array([g("d_x_mm"), g("d_y_mm"), g("d_z_mm")])
    # world z of base point (x, y, z): rot[2] . (x, y, z) + t_z = 0, solved for z
    z = -(rot[2, 0] * xy_base[0] + rot[2, 1] * xy_base[1] + t[2]) / rot[2, 2]
    nozzle = np.array([xy_base[0], xy_base[1], z])
    assert abs((rot @ nozzle + t)[2]) < 1e-12
    d = R_CARRIAGE - E_EFFECTOR
    readings = np.empty(3)
    for i in range(3):
        n = i + 1
        line_xy = E_EFFECTOR * _u(AZIMUTHS[i]) + (d + g("delta_radius_mm") + g(f"tower_{n}_radius_mm")) * _u(
            AZIMUTHS[i] + g(f"tower_{n}_angle_deg"))
        pivot_xy = nozzle[:2] + E_EFFECTOR * _u(AZIMUTHS[i])
        rod = L_ROD + g("rod_mm") + g(f"rod_{n}_mm")
        true = z + math.sqrt(rod**2 - np.sum((line_xy - pivot_xy) ** 2))
        readings[i] = true - g(f"carriage_{n}_off_mm")
    return nozzle, readings


#: The readings were recorded by the nominal firmware: the carriage reading at the endstop.
ENDSTOP_READING = 250.0 + math.sqrt(L_ROD**2 - (R_CARRIAGE - E_EFFECTOR) ** 2)


# ---- each firmware's own kinematics -----------------------------------------------------------


def _gcode(text: str, code: str) -> dict[str, str]:
    line = next(row for row in text.splitlines() if row.startswith(code + " "))
    return {word[0]: word[1:] for word in line.split()[1:]}


class RRF:
    """RepRapFirmware's LinearDeltaKinematics: Recalc, Transform, ForwardTransform."""

    def __init__(self, text: str) -> None:
        m665, m666 = _gcode(text, "M665"), _gcode(text, "M666")
        self.diagonals = [float(v) for v in m665["L"].split(":")]
        while len(self.diagonals) < 3:
            self.diagonals.append(self.diagonals[0])
        radius, self.homed_height = float(m665["R"]), float(m665["H"])
        cx, cy, cz = (float(m665[c]) for c in "XYZ")
        self.adjust = [float(m666[c]) for c in "XYZ"]
        self.x_tilt, self.y_tilt = float(m666["A"]) * 0.01, float(m666["B"]) * 0.01
        r = math.radians
        self.tx = [-(radius * math.cos(r(30 + cx))), +(radius * math.cos(r(30 - cy))), -(radius * math.sin(r(cz)))]
        self.ty = [-(radius * math.sin(r(30 + cx))), -(radius * math.sin(r(30 - cy))), +(radius * math.cos(r(cz)))]
        self.d2 = [d * d for d in self.diagonals]
        self.homed_carriage = [self.homed_height + math.sqrt(self.d2[i] - radius**2) + self.adjust[i] for i in range(3)]

    def transform(self, pos) -> list[float]:
        x, y, z = pos
        return [math.sqrt(self.d2[i] - (x - self.tx[i]) ** 2 - (y - self.ty[i]) ** 2)
                + z + x * self.x_tilt + y * self.y_tilt for i in range(3)]

    def forward(self, ha: float, hb: float, hc: float) -> tuple[float, float, float]:
        tx, ty, d2 = self.tx, self.ty, self.d2
        xbc, xca, xab = tx[2] - tx[1], tx[0] - tx[2], tx[1] - tx[0]
        ybc, yca, yab = ty[2] - ty[1], ty[0] - ty[2], ty[1] - ty[0]
        q = (xab * ty[2] + xca * ty[1] + xbc * ty[0]) * 2
        q2 = q * q
        fa, fb, fc = (tx[i] ** 2 + ty[i] ** 2 for i in range(3))
        core_ka = (d2[1] - d2[2]) + (fc - fb)
        core_kb = (d2[2] - d2[0]) + (fa - fc)
        core_kc = (d2[0] - d2[1]) + (fb - fa)
        rr = ((xbc * ha) + (xca * hb) + (xab * hc)) * 2
        u = ((ybc * ha) + (yca * hb) + (yab * hc)) * 2
        ka, kb, kc = core_ka + (hc * hc - hb * hb), core_kb + (ha * ha - hc * hc), core_kc + (hb * hb - ha * ha)
        s = ka * ty[0] + kb * ty[1] + kc * ty[2]
        t = ka * tx[0] + kb * tx[1] + kc * tx[2]
        a = u * u + rr * rr + q2
        minus_half_b = q2 * ha + q * (u * tx[0] - rr * ty[0]) - (rr * t + u * s)
        c = (tx[0] * q - s) ** 2 + (ty[0] * q + t) ** 2 + (ha * ha - d2[0]) * q2
        z = (minus_half_b - math.sqrt(minus_half_b**2 - a * c)) / a
        x = (u * z + s) / q
        y = -(rr * z + t) / q
        return x, y, z - (x * self.x_tilt + y * self.y_tilt)

    def travel(self, pos) -> np.ndarray:
        """Carriage travel from the endstops to reach ``pos`` (motor position minus homed)."""
        return np.subtract(self.transform(pos), self.homed_carriage)

    def position(self, travel) -> tuple[float, float, float]:
        return self.forward(*(np.add(self.homed_carriage, travel)))


def _klipper_trilateration(sphere_coords, radius2):
    s1, s2, s3 = (np.asarray(s, float) for s in sphere_coords)
    s21, s31 = s2 - s1, s3 - s1
    d = math.sqrt(s21 @ s21)
    ex = s21 / d
    i = ex @ s31
    vect_ey = s31 - ex * i
    ey = vect_ey / math.sqrt(vect_ey @ vect_ey)
    ez = np.cross(ex, ey)
    j = ey @ s31
    x = (radius2[0] - radius2[1] + d**2) / (2.0 * d)
    y = (radius2[0] - radius2[2] - x**2 + (x - i) ** 2 + j**2) / (2.0 * j)
    z = -math.sqrt(radius2[0] - x**2 - y**2)
    return s1 + ex * x + ey * y + ez * z


class Klipper:
    """Klipper's DeltaKinematics: towers, abs_endstops, delta_stepper position."""

    def __init__(self, text: str) -> None:
        cfg = configparser.ConfigParser()
        cfg.read_string(text)
        assert cfg.get("printer", "kinematics") == "delta"
        radius = cfg.getfloat("printer", "delta_radius")
        sections = [cfg["stepper_" + a] for a in "abc"]
        arm_a = sections[0].getfloat("arm_length")
        arms = [s.getfloat("arm_length", arm_a) for s in sections]
        self.arm2 = [a * a for a in arms]
        self.abs_endstops = [s.getfloat("position_endstop") + math.sqrt(a2 - radius**2)
                             for s, a2 in zip(sections, self.arm2)]
        angles = [s.getfloat("angle", default) for s, default in zip(sections, AZIMUTHS)]
        self.towers = [(math.cos(math.radians(a)) * radius, math.sin(math.radians(a)) * radius) for a in angles]

    def travel(self, pos) -> np.ndarray:
        x, y, z = pos
        stepper = [math.sqrt(a2 - (t[0] - x) ** 2 - (t[1] - y) ** 2) + z for a2, t in zip(self.arm2, self.towers)]
        return np.subtract(stepper, self.abs_endstops)

    def position(self, travel):
        spos = np.add(self.abs_endstops, travel)
        return tuple(_klipper_trilateration([(t[0], t[1], s) for t, s in zip(self.towers, spos)], self.arm2))


class Marlin:
    """Marlin's delta: recalc_delta_settings, DELTA_Z, forward_kinematics, home_delta."""

    def __init__(self, text: str) -> None:
        m665, m666 = _gcode(text, "M665"), _gcode(text, "M666")
        radius, rod, self.height = float(m665["R"]), float(m665["L"]), float(m665["H"])
        trims = [float(m665[c]) for c in "XYZ"]
        rod_trims = [float(m665.get(c, 0.0)) for c in "ABC"]
        self.adjust = [float(m666[c]) for c in "XYZ"]
        assert all(a <= 0 for a in self.adjust), "Marlin refuses M666 offsets > 0"
        self.tower = [(math.cos(math.radians(az + tr)) * radius, math.sin(math.radians(az + tr)) * radius)
                      for az, tr in zip(AZIMUTHS, trims)]
        self.rod2 = [(rod + t) ** 2 for t in rod_trims]
        # homing: each carriage backs off its endstop by -M666 and that spot is (0, 0, H)
        home = self.delta_z((0.0, 0.0, self.height))
        self.endstop = [home[i] - self.adjust[i] for i in range(3)]

    def delta_z(self, v) -> list[float]:
        return [v[2] + math.sqrt(self.rod2[t] - ((self.tower[t][0] - v[0]) ** 2 + (self.tower[t][1] - v[1]) ** 2))
                for t in range(3)]

    def forward(self, z1, z2, z3):
        ta, tb, tc = self.tower
        p12 = np.array([tb[0] - ta[0], tb[1] - ta[1], z2 - z1])
        d2 = p12 @ p12
        inv_d = 1 / math.sqrt(d2)
        ex = p12 * inv_d
        p13 = np.array([tc[0] - ta[0], tc[1] - ta[1], z3 - z1])
        i = ex @ p13
        ey = p13 - ex * i
        j2 = ey @ ey
        inv_j = 1 / math.sqrt(j2)
        ey = ey * inv_j
        ez = np.cross(ex, ey)
        xnew = (self.rod2[0] - self.rod2[1] + d2) * inv_d * 0.5
        ynew = ((self.rod2[0] - self.rod2[2] + i * i + j2) * 0.5 - i * xnew) * inv_j
        znew = math.sqrt(self.rod2[0] - (xnew**2 + ynew**2))
        return (ta[0] + ex[0] * xnew + ey[0] * ynew - ez[0] * znew,
                ta[1] + ex[1] * xnew + ey[1] * ynew - ez[1] * znew,
                z1 + ex[2] * xnew + ey[2] * ynew - ez[2] * znew)

    def travel(self, pos) -> np.ndarray:
        return np.subtract(self.delta_z(pos), self.endstop)

    def position(self, travel):
        return self.forward(*np.add(self.endstop, travel))


READERS = {"rrf": RRF, "klipper": Klipper, "marlin": Marlin}


# ---- parameters -------------------------------------------------------------------------------


def random_parameters(rng: np.random.Generator, *, tilt: bool, unequal_radii: bool = False,
                      unequal_rods: bool = True) -> dict[str, float]:
    p = {f"carriage_{i}_off_mm": rng.uniform(-2, 2) for i in (1, 2, 3)}
    p |= {f"tower_{i}_angle_deg": rng.uniform(-0.5, 0.5) for i in (1, 2, 3)}
    p |= {"delta_radius_mm": rng.uniform(-2, 2), "rod_mm": rng.uniform(-2, 2), "d_z_mm": rng.uniform(-1, 1)}
    if unequal_rods:
        p |= {f"rod_{i}_mm": rng.uniform(-0.5, 0.5) for i in (1, 2, 3)}
    if unequal_radii:
        p |= {f"tower_{i}_radius_mm": rng.uniform(-0.5, 0.5) for i in (1, 2, 3)}
    else:
        common = rng.uniform(-0.3, 0.3)
        p |= {f"tower_{i}_radius_mm": common for i in (1, 2, 3)}
    if tilt:
        p |= {"delta_x_deg": rng.uniform(-0.3, 0.3), "delta_y_deg": rng.uniform(-0.3, 0.3)}
    # these move the base in ways the printer cannot see; they must change nothing
    p |= {"d_x_mm": rng.uniform(-3, 3), "d_y_mm": rng.uniform(-3, 3), "delta_z_deg": rng.uniform(-1, 1)}
    return p


def probe_points(rng: np.random.Generator, n: int = 25, radius: float = 80.0) -> np.ndarray:
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    t = rng.uniform(0, 2 * math.pi, n)
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def round_trip_errors(firmware: str, p: dict, rng: np.random.Generator, origin=np.zeros(2), **kwargs):
    """Largest carriage-travel, probe-height and probe-XY mismatch over random probe points [mm]."""
    export = export_firmware(firmware, p, NOMINAL, decimals=10, **kwargs)
    reader = READERS[firmware](export.text)
    travel_error = height_error = xy_error = 0.0
    for xy in probe_points(rng):
        _, readings = spec_probe(p, xy)
        travel = readings - ENDSTOP_READING       # carriage travel from the endstops at trigger
        xy_fw = xy - origin
        travel_error = max(travel_error, np.max(np.abs(reader.travel((*xy_fw, 0.0)) - travel)))
        x, y, z = reader.position(travel)          # the firmware's own forward kinematics
        height_error = max(height_error, abs(z))
        xy_error = max(xy_error, math.hypot(x - xy_fw[0], y - xy_fw[1]))
    return export, travel_error, height_error, xy_error


# ---- tests ------------------------------------------------------------------------------------


def test_spec_probe_agrees_with_the_builtin_linear_delta():
    """The closed form above is the built-in model's: its readings put the effector on the bed."""
    from delta_pin import ClosedChainKinematics, robot_parameters
    from delta_pin.robots import load_robot

    rng = np.random.default_rng(2)
    p = random_parameters(rng, tilt=True, unequal_radii=True)
    robot = load_robot("linear_delta")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, tuple(p)))
    kinematics.set_parameters({k: v * 1e-3 if k.endswith("_mm") else math.radians(v) for k, v in p.items()})
    g = lambda k: math.radians(p[k])  # noqa: E731
    rot = _rot_z(g("delta_z_deg")) @ _rot_y(g("delta_y_deg")) @ _rot_x(g("delta_x_deg"))
    t = np.array([p["d_x_mm"], p["d_y_mm"], p["d_z_mm"]])
    for xy in probe_points(rng, n=5):
        nozzle, readings = spec_probe(p, xy)
        world_mm = kinematics.frame_placement("effector", readings * 1e-3).translation * 1e3
        np.testing.assert_allclose(world_mm, rot @ nozzle + t, atol=1e-6)
        assert abs(world_mm[2]) < 1e-6          # on the bed


@pytest.mark.parametrize("seed", range(6))
def test_rrf_round_trip_with_tilt_and_per_tower_rods(seed):
    rng = np.random.default_rng(seed)
    p = random_parameters(rng, tilt=True)
    export, *errors = round_trip_errors("rrf", p, rng)
    assert max(errors) < TOL_MM
    assert not [w for w in export.warnings if "cannot" in w or "differ" in w]
    assert ":" in _gcode(export.text, "M665")["L"]  # three rods, one per tower


@pytest.mark.parametrize("firmware", ["klipper", "marlin"])
@pytest.mark.parametrize("seed", range(4))
def test_klipper_marlin_round_trip_without_tilt(firmware, seed):
    rng = np.random.default_rng(100 + seed)
    p = random_parameters(rng, tilt=False)
    export, *errors = round_trip_errors(firmware, p, rng)
    assert max(errors) < TOL_MM
    assert not [w for w in export.warnings if "cannot" in w]


@pytest.mark.parametrize("firmware", ["rrf", "klipper", "marlin"])
def test_unequal_radii_exact_with_recentred_origin(firmware):
    rng = np.random.default_rng(7)
    p = random_parameters(rng, tilt=firmware == "rrf", unequal_radii=True)
    # the towers' circumcentre, from SPEC's tower lines: |c - P_i| equal for the three towers
    d = R_CARRIAGE - E_EFFECTOR
    towers = [(d + p["delta_radius_mm"] + p[f"tower_{i + 1}_radius_mm"])
              * _u(AZIMUTHS[i] + p[f"tower_{i + 1}_angle_deg"]) for i in range(3)]
    a = 2 * np.array([towers[1] - towers[0], towers[2] - towers[0]])
    b = np.array([towers[1] @ towers[1] - towers[0] @ towers[0], towers[2] @ towers[2] - towers[0] @ towers[0]])
    centre = np.linalg.solve(a, b)
    export, *errors = round_trip_errors(firmware, p, rng, origin=centre, recentre=True)
    assert max(errors) < TOL_MM
    np.testing.assert_allclose(export.geometry.origin_mm, centre, atol=1e-9)
    assert any("origin moved" in w for w in export.warnings)


@pytest.mark.parametrize("firmware", ["rrf", "klipper", "marlin"])
def test_unequal_radii_warn_and_do_not_round_trip(firmware):
    rng = np.random.default_rng(11)
    p = random_parameters(rng, tilt=False, unequal_radii=True)
    export, _, height_error, xy_error = round_trip_errors(firmware, p, rng)
    assert any("tower radii differ" in w for w in export.warnings)
    assert height_error > 1e-3            # the firmware really cannot hold them
    # the stated errors, on a grid over the same print area, match what the probes see
    assert height_error <= 1.05 * export.height_error_mm
    assert export.height_error_mm <= 2 * height_error
    assert xy_error <= 1.05 * export.horizontal_error_mm


@pytest.mark.parametrize("firmware", ["klipper", "marlin"])
def test_tilt_is_not_expressible_in_klipper_or_marlin(firmware):
    rng = np.random.default_rng(3)
    p = random_parameters(rng, tilt=True)
    export, _, height_error, _ = round_trip_errors(firmware, p, rng)
    assert any("bed tilt" in w and "cannot" in w for w in export.warnings)
    # the dropped plane: a height error of slope x radius at the edge of the print area
    slope = math.hypot(math.tan(math.radians(p["delta_x_deg"])), math.tan(math.radians(p["delta_y_deg"])))
    assert 0.1 * slope * 80.0 < height_error <= 1.01 * slope * 80.0
    assert export.height_error_mm == pytest.approx(slope * 80.0, rel=0.02)


def test_rrf_conventions():
    # an endstop found 0.1 mm higher than recorded: RRF's homed carriage height for that tower
    # rises, i.e. a positive M666 X (RRF keeps the adjustments' mean at zero, in H)
    export = export_firmware("rrf", {"carriage_1_off_mm": 0.3}, NOMINAL)
    m666, m665 = _gcode(export.text, "M666"), _gcode(export.text, "M665")
    assert float(m666["X"]) == pytest.approx(0.2)
    assert float(m666["Y"]) == float(m666["Z"]) == pytest.approx(-0.1)
    assert float(m665["H"]) == pytest.approx(250.1)
    assert m665["L"] == "215" and m665["R"] == "105"
    # bed tilt: delta_x turns the bed about x, so its height changes along y (B, percent)
    tilt = export_firmware("rrf", {"delta_x_deg": 0.5}, NOMINAL)
    assert float(_gcode(tilt.text, "M666")["B"]) == pytest.approx(-100 * math.tan(math.radians(0.5)), abs=1e-6)
    assert float(_gcode(tilt.text, "M666")["A"]) == 0.0


def test_marlin_endstop_adjustments_are_not_positive():
    export = export_firmware("marlin", {"carriage_1_off_mm": 0.3, "carriage_2_off_mm": -0.4}, NOMINAL)
    m666, m665 = _gcode(export.text, "M666"), _gcode(export.text, "M665")
    assert float(m666["Y"]) == 0.0 and float(m666["X"]) == pytest.approx(-0.7)
    assert float(m666["Z"]) == pytest.approx(-0.4)
    assert float(m665["H"]) == pytest.approx(250.0 - 0.4)


@pytest.mark.parametrize("firmware", ["rrf", "klipper", "marlin"])
def test_default_text_round_trips_to_a_micrometre_thousandth(firmware):
    rng = np.random.default_rng(21)
    p = random_parameters(rng, tilt=firmware == "rrf")
    reader = READERS[firmware](export_firmware(firmware, p, NOMINAL).text)
    for xy in probe_points(rng):
        _, readings = spec_probe(p, xy)
        assert np.max(np.abs(reader.travel((*xy, 0.0)) - (readings - ENDSTOP_READING))) < TOL_MM


def test_text_has_the_values_to_the_stated_decimals():
    rng = np.random.default_rng(5)
    p = random_parameters(rng, tilt=True)
    export = export_firmware("rrf", p, NOMINAL, decimals=4)
    m665 = _gcode(export.text, "M665")
    assert float(m665["H"]) == pytest.approx(export.values["M665 H"], abs=5e-5)
    assert re.fullmatch(r"-?\d+(\.\d{1,4})?", m665["H"])


@pytest.mark.parametrize(("firmware", "mark"), [("rrf", ";"), ("klipper", "#"), ("marlin", ";")])
def test_annotated_text_reads_back_the_same(firmware, mark):
    rng = np.random.default_rng(8)
    p = random_parameters(rng, tilt=True, unequal_radii=True)
    export = export_firmware(firmware, p, NOMINAL)
    annotated = export.annotated_text()
    comments = [line for line in annotated.splitlines() if line.startswith(mark)]
    assert len(comments) == 1 + len(export.warnings) >= 2
    reader, plain = READERS[firmware](annotated), READERS[firmware](export.text)
    np.testing.assert_array_equal(reader.travel((10.0, -20.0, 0.0)), plain.travel((10.0, -20.0, 0.0)))


def test_bad_input():
    with pytest.raises(FirmwareExportError, match="unknown linear delta key 'rod_4_mm'"):
        export_firmware("rrf", {"rod_4_mm": 1.0}, NOMINAL)
    with pytest.raises(FirmwareExportError, match="unknown firmware 'smoothie'; valid: klipper, marlin, rrf"):
        export_firmware("smoothie", {}, NOMINAL)
    with pytest.raises(FirmwareExportError, match="rod_mm must be a finite number"):
        export_firmware("rrf", {"rod_mm": float("nan")}, NOMINAL)
    with pytest.raises(FirmwareExportError, match="does not reach"):
        export_firmware("klipper", {"rod_mm": -120.0}, NOMINAL)


def test_the_true_printers_forward_kinematics_is_the_models_closed_form():
    """The nozzle the height errors are measured at is the built-in model's closed form, tilt removed."""
    from delta_pin.robots.linear_delta import linear_delta_closed_form_fk
    from identification.linear_delta.firmware_export import printer_geometry

    rng = np.random.default_rng(9)
    truth = printer_geometry(random_parameters(rng, tilt=True, unequal_radii=True), NOMINAL)
    points = np.column_stack([probe_points(rng, n=6), rng.uniform(-1.0, 5.0, 6)])
    carriages = truth.carriages_mm(points)
    np.testing.assert_allclose(truth.nozzle_mm(carriages), points, atol=1e-9)
    in_base = linear_delta_closed_form_fk(truth.towers_xy_mm, truth.rods_mm, carriages)
    np.testing.assert_array_equal(truth.nozzle_mm(carriages)[:, :2], in_base[:, :2])
    with pytest.raises(FirmwareExportError, match="carriage positions out of reach: the rods do not meet"):
        truth.nozzle_mm([[300.0, 300.0, 800.0]])
