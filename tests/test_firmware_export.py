"""Firmware export round trip: the linear-delta geometry of docs/parameters.md and
docs/firmware_export.md, written here from its definition,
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


# ---- the geometry, from its definition ------------------------------------------------------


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

    def __init__(self, text: str, min_backoff_mm: float = 6.0 / 80.0) -> None:
        m665, m666 = _gcode(text, "M665"), _gcode(text, "M666")
        radius, rod, self.height = float(m665["R"]), float(m665["L"]), float(m665["H"])
        trims = [float(m665[c]) for c in "XYZ"]
        rod_trims = [float(m665.get(c, 0.0)) for c in "ABC"]
        self.adjust = [float(m666[c]) for c in "XYZ"]
        assert all(a <= 0 for a in self.adjust), "Marlin refuses M666 offsets > 0"
        self.tower = [(math.cos(math.radians(az + tr)) * radius, math.sin(math.radians(az + tr)) * radius)
                      for az, tr in zip(AZIMUTHS, trims)]
        self.rod2 = [(rod + t) ** 2 for t in rod_trims]
        # homing: each carriage backs off its endstop by -M666 and that spot is (0, 0, H);
        # homeaxis() skips a back-off of MIN_STEPS_PER_SEGMENT steps or less
        home = self.delta_z((0.0, 0.0, self.height))
        backoff = [a if abs(a) > min_backoff_mm else 0.0 for a in self.adjust]
        self.endstop = [home[i] - backoff[i] for i in range(3)]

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
    # the towers' circumcentre, from the tower lines: |c - P_i| equal for the three towers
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


# ---- the firmware's own calibration from the same probes --------------------------------------
#
# Klipper's DELTA_CALIBRATE (klippy/extras/delta_calibrate.py, klippy/mathutil.py), written here
# from its algorithm: the probes are kept as stepper positions counted from the endstops; the
# six parameters radius, angle_a, angle_b, endstop_a..c are moved by coordinate descent (each
# tried up and down by its step, a success grows the step by 1.1, a failure shrinks it by 0.9,
# until the steps sum below 1e-5) to minimise the sum of squared probe heights given by the
# delta's forward kinematics. RepRapFirmware's G32 and Marlin's G33 are least squares over
# their factors (G32 solves the normal equations of the factors' height derivatives; G33
# iterates towards the same minimum): here a least-squares fit of the factors through each
# firmware's own forward kinematics above.


def _klipper_heights(params: dict, steps_from_endstop: np.ndarray, step_mm: float) -> np.ndarray:
    """Probe heights: Klipper's get_position_from_stable (towers, abs_endstops, trilateration), vectorised."""
    towers = np.array([[math.cos(math.radians(params[f"angle_{a}"])) * params["radius"],
                        math.sin(math.radians(params[f"angle_{a}"])) * params["radius"]] for a in "abc"])
    arm2 = np.array([params[f"arm_{a}"] ** 2 for a in "abc"])
    abs_endstops = np.array([params[f"endstop_{a}"] for a in "abc"]) + np.sqrt(arm2 - params["radius"] ** 2)
    z = abs_endstops[None, :] - steps_from_endstop * step_mm
    s1 = np.column_stack([np.full(len(z), towers[0, 0]), np.full(len(z), towers[0, 1]), z[:, 0]])
    s21 = np.column_stack([np.full(len(z), towers[1, 0] - towers[0, 0]), np.full(len(z), towers[1, 1] - towers[0, 1]),
                           z[:, 1] - z[:, 0]])
    s31 = np.column_stack([np.full(len(z), towers[2, 0] - towers[0, 0]), np.full(len(z), towers[2, 1] - towers[0, 1]),
                           z[:, 2] - z[:, 0]])
    d = np.sqrt(np.sum(s21**2, axis=1))
    ex = s21 / d[:, None]
    i = np.sum(ex * s31, axis=1)
    vect_ey = s31 - ex * i[:, None]
    ey = vect_ey / np.sqrt(np.sum(vect_ey**2, axis=1))[:, None]
    ez = np.cross(ex, ey)
    j = np.sum(ey * s31, axis=1)
    x = (arm2[0] - arm2[1] + d**2) / (2.0 * d)
    y = (arm2[0] - arm2[2] - x**2 + (x - i) ** 2 + j**2) / (2.0 * j)
    zz = -np.sqrt(arm2[0] - x**2 - y**2)
    return (s1 + ex * x[:, None] + ey * y[:, None] + ez * zz[:, None])[:, 2]


def klipper_delta_calibrate(readings: np.ndarray, step_mm: float = 0.0125) -> str:
    """DELTA_CALIBRATE from the nominal printer.cfg: the printer.cfg lines it saves."""
    params = {"radius": 105.0, "angle_a": 210.0, "angle_b": 330.0, "angle_c": 90.0}
    params |= {f"arm_{a}": L_ROD for a in "abc"} | {f"endstop_{a}": 250.0 for a in "abc"}
    steps = (ENDSTOP_READING - readings) / step_mm        # the saved heightN_pos

    def error(values: dict) -> float:
        with np.errstate(invalid="ignore"):
            heights = _klipper_heights(values, steps, step_mm)
        return float(np.sum(heights**2)) if np.all(np.isfinite(heights)) else 9999999999999.9

    adjust = ("radius", "angle_a", "angle_b", "endstop_a", "endstop_b", "endstop_c")
    step = dict.fromkeys(adjust, 1.0)
    best, rounds = error(params), 0
    while sum(step.values()) > 0.00001 and rounds < 10000:
        rounds += 1
        for name in adjust:
            original = params[name]
            for trial in (original + step[name], original - step[name]):
                params[name] = trial
                value = error(params)
                if value < best:
                    best = value
                    step[name] *= 1.1
                    break
            else:
                params[name] = original
                step[name] *= 0.9
    lines = ["[printer]", "kinematics: delta", f"delta_radius: {params['radius']:.17g}"]
    for a in "abc":
        lines += [f"[stepper_{a}]", f"position_endstop: {params[f'endstop_{a}']:.17g}",
                  f"angle: {params[f'angle_{a}']:.17g}", f"arm_length: {params[f'arm_{a}']:.17g}"]
    return "\n".join(lines) + "\n"


def _rrf_text(v) -> str:
    x, y, z, radius, ax, ay, rod, tilt_a, tilt_b = v
    return (f"M665 L{rod:.17g} R{radius:.17g} H250 X{ax:.17g} Y{ay:.17g} Z0\n"
            f"M666 X{x:.17g} Y{y:.17g} Z{z:.17g} A{tilt_a:.17g} B{tilt_b:.17g}\n")


def _marlin_text(v) -> str:
    e, radius, ax, ay = np.asarray(v[:3]), v[3], v[4], v[5]
    adjust = -5.0 - e  # M666 <= 0: H 5 mm below the nominal keeps every endstop above it
    return (f"M665 L{L_ROD:.17g} R{radius:.17g} H245 X{ax:.17g} Y{ay:.17g} Z0\n"
            f"M666 X{adjust[0]:.17g} Y{adjust[1]:.17g} Z{adjust[2]:.17g}\n")


#: G32's nine factors and G33's M666 X Y Z, R and two angle trims, from the nominal printer.
OWN_LEAST_SQUARES = {
    "rrf": (_rrf_text, [0.0, 0.0, 0.0, 105.0, 0.0, 0.0, L_ROD, 0.0, 0.0]),
    "marlin": (_marlin_text, [0.0, 0.0, 0.0, 105.0, 0.0, 0.0]),
}


def firmware_own_calibration(firmware: str, readings: np.ndarray) -> str:
    """The firmware's own calibration from the probe readings: its configuration text."""
    if firmware == "klipper":
        return klipper_delta_calibrate(readings)
    from scipy.optimize import least_squares

    text, start = OWN_LEAST_SQUARES[firmware]
    reader = {"rrf": RRF, "marlin": lambda t: Marlin(t, min_backoff_mm=0.0)}[firmware]

    def heights(v):
        firmware_reader = reader(text(v))
        return np.array([firmware_reader.position(r - ENDSTOP_READING)[2] for r in readings])

    return text(least_squares(heights, start, x_scale=1.0, diff_step=1e-7).x)


def spec_readings(p: dict, nozzle: np.ndarray) -> np.ndarray:
    """The recorded readings for the nozzle at a base-frame point (as ``spec_probe``, off the bed too)."""
    g = lambda k: p.get(k, 0.0)  # noqa: E731
    d = R_CARRIAGE - E_EFFECTOR
    out = np.empty(3)
    for i in range(3):
        n = i + 1
        line_xy = E_EFFECTOR * _u(AZIMUTHS[i]) + (d + g("delta_radius_mm") + g(f"tower_{n}_radius_mm")) * _u(
            AZIMUTHS[i] + g(f"tower_{n}_angle_deg"))
        rod = L_ROD + g("rod_mm") + g(f"rod_{n}_mm")
        offset = line_xy - nozzle[:2] - E_EFFECTOR * _u(AZIMUTHS[i])
        out[i] = nozzle[2] + math.sqrt(rod**2 - offset @ offset) - g(f"carriage_{n}_off_mm")
    return out


def spec_nozzle_height(p: dict, readings: np.ndarray, guess: np.ndarray) -> float:
    """The true nozzle's height above the bed (world z) at recorded readings: ``spec_readings`` inverted."""
    g = lambda k: math.radians(p.get(k, 0.0))  # noqa: E731
    rot = _rot_z(g("delta_z_deg")) @ _rot_y(g("delta_y_deg")) @ _rot_x(g("delta_x_deg"))
    nozzle = np.array(guess, dtype=float)
    for _ in range(20):
        residual = spec_readings(p, nozzle) - readings
        jacobian = np.column_stack([(spec_readings(p, nozzle + 1e-6 * e) - spec_readings(p, nozzle - 1e-6 * e)) / 2e-6
                                    for e in np.eye(3)])
        nozzle = nozzle - np.linalg.solve(jacobian, residual)
        if np.max(np.abs(residual)) < 1e-12:
            break
    return float((rot @ nozzle)[2] + p.get("d_z_mm", 0.0))


def held_out_rms_mm(firmware: str, text: str, p: dict, grid: np.ndarray) -> float:
    """RMS true nozzle height where the firmware, configured by ``text``, aims at the bed's grid points."""
    reader = READERS[firmware](text)
    heights = [spec_nozzle_height(p, ENDSTOP_READING + reader.travel((x, y, 0.0)), np.array([x, y, 0.0]))
               for x, y in grid]
    return float(np.sqrt(np.mean(np.square(heights))))


def probe_rings() -> np.ndarray:
    """37 probe points: the centre and rings of 6, 12 and 18 at 27, 54 and 80 mm."""
    points = [(0.0, 0.0)]
    for radius, count in ((27.0, 6), (54.0, 12), (80.0, 18)):
        points += [(radius * math.cos(a), radius * math.sin(a)) for a in np.arange(count) * 2 * math.pi / count + 0.2]
    return np.array(points)


def held_out_grid() -> np.ndarray:
    """Points the fit does not see: a 10 mm square grid, offset from the rings, within 75 mm."""
    ticks = np.arange(-75.0, 76.0, 10.0) + 3.0
    x, y = np.meshgrid(ticks, ticks)
    inside = np.hypot(x, y) <= 75.0
    return np.column_stack([x[inside], y[inside]])


NEARLY_TRIMMED = {
    "carriage_1_off_mm": 0.3, "carriage_2_off_mm": -0.2, "carriage_3_off_mm": 0.1, "delta_radius_mm": 0.4,
    "tower_1_angle_deg": 0.1, "tower_2_angle_deg": -0.08, "rod_mm": 0.3,
}
PRINTERS = {
    "tilted bed 0.3 deg": NEARLY_TRIMMED | {"delta_x_deg": 0.3 * math.cos(1.0), "delta_y_deg": 0.3 * math.sin(1.0)},
    "probe noise 0.01 mm": dict(NEARLY_TRIMMED),
    "rods 0.5 mm unequal": NEARLY_TRIMMED | {"rod_1_mm": 0.25, "rod_2_mm": -0.25},
    "rods 1.5 mm unequal": NEARLY_TRIMMED | {"rod_1_mm": 0.75, "rod_2_mm": -0.75},
}


def calibrated_printer(tmp_path, p: dict, seed: int = 0):
    """The nine-factor calibration of the printer ``p`` from 37 probes with 0.01 mm trigger noise."""
    from identification.project.project_file import load_project

    rng = np.random.default_rng(seed)
    # a trigger noise dz lifts the nozzle, hence all three carriages, by dz
    readings = np.array([spec_probe(p, xy)[1] + rng.normal(0.0, 0.01) for xy in probe_rings()])
    (tmp_path / "probe.csv").write_text(
        "carriage_1_mm,carriage_2_mm,carriage_3_mm\n" + "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in readings))
    factors = ["carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm", "delta_radius_mm",
               "tower_1_angle_deg", "tower_2_angle_deg", "rod_mm", "delta_x_deg", "delta_y_deg"]
    (tmp_path / "calibration.toml").write_text(
        f'[robot]\nmodel = "linear_delta"\n\n[parameters]\nidentify = {factors!r}\nknown = {{ d_z_mm = 0.0 }}\n\n'
        .replace("'", '"')
        + '[[measurements]]\nname = "bed"\ntype = "contact"\nframe = "effector"\npoint_mm = [0.0, 0.0, 0.0]\n'
        'plane_point_mm = [0.0, 0.0, 0.0]\nplane_normal = [0.0, 0.0, 1.0]\ndata = "probe.csv"\nnoise_mm = 0.01\n'
    )
    return load_project(tmp_path / "calibration.toml").problem().solve(), readings


@pytest.mark.parametrize("firmware", ["klipper", "marlin", "rrf"])
@pytest.mark.parametrize("printer", list(PRINTERS))
def test_export_is_never_worse_than_the_firmwares_own_calibration(tmp_path, firmware, printer):
    from identification.linear_delta.firmware_refit import refit_for_firmware

    p = PRINTERS[printer]
    solution, readings = calibrated_printer(tmp_path, p)
    refit = refit_for_firmware(firmware, solution, NOMINAL)
    grid = held_out_grid()
    ours = held_out_rms_mm(firmware, refit.export.text, p, grid)
    own = held_out_rms_mm(firmware, firmware_own_calibration(firmware, readings), p, grid)
    # the same least squares, ours solved exactly and written to 7 decimals: equal within 1 %
    assert ours <= 1.01 * own + 1e-4, (ours, own)
    # and the plain export of the nine factors, the tilt dropped, is what the refit repairs
    if firmware != "rrf" and printer == "tilted bed 0.3 deg":
        plain = held_out_rms_mm(firmware, export_firmware(firmware, solution.parameters, NOMINAL).text, p, grid)
        assert plain > 4.0 * ours


def test_warnings_are_judged_on_values_not_on_printed_text():
    # a tilt and radii that round to nothing change the nozzle by far less than a micrometre
    p = {"delta_x_deg": 1e-9, "delta_y_deg": -2e-9, "tower_1_radius_mm": 1e-8}
    for firmware in ("klipper", "marlin", "rrf"):
        export = export_firmware(firmware, p, NOMINAL)
        assert export.warnings == (), (firmware, export.warnings)
        assert "-0.0000" not in export.annotated_text()
    tilted = export_firmware("klipper", {"delta_x_deg": 0.2}, NOMINAL)
    assert any("bed tilt 0.2 deg" in w for w in tilted.warnings)
    assert not any("-0.0000" in w or "+0.0000" in w for w in tilted.warnings)


@pytest.mark.parametrize("small", [0.02, 0.07])
def test_marlin_moves_every_endstop_correction_past_the_homing_back_off(small):
    """A correction within MIN_STEPS_PER_SEGMENT steps is skipped by Marlin's homing: the export shifts them all."""
    # the classic normalisation (lowest endstop base at 0) would leave tower Y at -small
    p = {"carriage_1_off_mm": -0.3, "carriage_2_off_mm": -0.3 + small, "carriage_3_off_mm": 0.4}
    export = export_firmware("marlin", p, NOMINAL)
    m666 = [float(v) for v in _gcode(export.text, "M666").values()]
    assert all(v < -NOMINAL.marlin_min_backoff_mm for v in m666), m666
    reader = Marlin(export.text)                   # homing as Marlin does it, back-offs skipped
    rng = np.random.default_rng(1)
    for xy in probe_points(rng, n=5):
        _, readings = spec_probe(p, xy)
        assert np.max(np.abs(reader.travel((*xy, 0.0)) - (readings - ENDSTOP_READING))) < TOL_MM
    assert not [w for w in export.warnings if "skips" in w]



def test_marlin_shift_is_judged_on_values_and_survives_few_decimals():
    # 0.04 mm rounds to 0 at one decimal: the shift is decided on the value, and clears the back-off written
    export = export_firmware("marlin", {"carriage_1_off_mm": 0.04, "carriage_3_off_mm": 0.5}, NOMINAL, decimals=1)
    m666 = [float(v) for v in _gcode(export.text, "M666").values()]
    assert all(v < -NOMINAL.marlin_min_backoff_mm for v in m666), m666
    assert not [w for w in export.warnings if "skips" in w]


@pytest.mark.parametrize("printer, freed", [("probe noise 0.01 mm", False), ("rods 1.5 mm unequal", True)])
def test_per_tower_arm_lengths_only_where_selection_over_the_probes_recommends_them(tmp_path, printer, freed):
    """Klipper holds an arm length per tower but DELTA_CALIBRATE does not fit them: the export frees them
    when cross-validation over the 37 probes says they predict better, and then beats Klipper's own
    calibration on points neither fit saw; on equal rods it keeps Klipper's six."""
    from identification.linear_delta.firmware_refit import PER_TOWER_RODS, refit_for_firmware

    p = PRINTERS[printer]
    solution, readings = calibrated_printer(tmp_path, p)
    refit = refit_for_firmware("klipper", solution, NOMINAL)
    assert refit.selection is not None and refit.selection.poses == 37
    assert (refit.selection.recommended == PER_TOWER_RODS) is freed
    assert ({"rod_1_mm", "rod_2_mm", "rod_3_mm"} <= set(refit.keys)) is freed
    assert ("per-tower arm lengths freed" if freed else "per-tower arm lengths not freed") in refit.selection_line()
    grid = held_out_grid()
    ours = held_out_rms_mm("klipper", refit.export.text, p, grid)
    own = held_out_rms_mm("klipper", firmware_own_calibration("klipper", readings), p, grid)
    if freed:
        assert ours < 0.7 * own, (ours, own)
        arms = [float(line.split(":")[1]) for line in refit.export.text.splitlines() if line.startswith("arm_length")]
        assert np.ptp(arms) > 1.0  # the rods' spread (1.5 mm) is exported, not averaged away
    else:
        assert ours <= 1.01 * own + 1e-4
