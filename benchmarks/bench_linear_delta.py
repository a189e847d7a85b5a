"""Linear delta calibration from bed probes: the exact model against RepRapFirmware's method.

The baseline is written here from the public description of Escher3D's / RepRapFirmware's
least-squares delta calibration (D. Crocker): probe the height error at known XY points; for
each of the 3, 4, 6, 7 or 9 factors (endstop corrections, delta radius, two tower angles, rod
length, bed tilt in X and Y) take the numerical derivative of the expected height error by
bumping the factor up and down; solve the normal equations of the linear least squares; repeat,
since delta geometry is not linear. No firmware code is used.

Both methods see the same simulated probe data: the firmware, with its nominal geometry, moves
the nozzle to each XY point and lowers it until the true nozzle touches the bed; the recorded
carriage positions at the trigger are the data (a ``contact`` measurement for the exact model,
the firmware's believed height for the baseline). Each result is judged by commanding the
nozzle to a grid on the bed with the identified parameters and measuring how far the true
nozzle is from the bed.

Usage: ``python benchmarks/bench_linear_delta.py [--noise-mm 0.0]``. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from delta_pin import ClosedChainKinematics, robot_parameters
from delta_pin.inverse_kinematics import solve_inverse_kinematics
from delta_pin.robots import load_robot
from delta_pin.robots.linear_delta import LINEAR_DELTA_FACTOR_KEYS, LinearDeltaGeometry

GEOMETRY = LinearDeltaGeometry()
D0, L0 = GEOMETRY.delta_radius, GEOMETRY.rod_length
AZIMUTHS = np.array(GEOMETRY.tower_azimuths)
EXACT_KEYS = (
    "d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg",
    "carriage_1_off_mm", "carriage_2_off_mm", "carriage_3_off_mm",
    *(f"tower_{i}_{k}" for i in (1, 2, 3) for k in ("radius_mm", "angle_deg")),
    "rod_1_mm", "rod_2_mm", "rod_3_mm", "delta_radius_mm", "rod_mm",
)


# ------------------------------------------------------------------ the firmware's model
def firmware_ik(factors: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Carriage heights for nozzle ``p`` (m) under the 9 factors (SI): endstops e, radius D,
    angles a1 a2, rod L, tilts tx ty; the bed is ``z = tx x + ty y`` in printer coordinates."""
    e, d, a12, rod = factors[:3], D0 + factors[3], factors[4:6], L0 + factors[6]
    angles = AZIMUTHS + np.array([a12[0], a12[1], 0.0])
    feet = d * np.column_stack([np.cos(angles), np.sin(angles)])
    return p[2] + np.sqrt(rod**2 - np.sum((p[:2] - feet) ** 2, axis=1)) - e


def firmware_fk(factors: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Nozzle position (m) for carriage heights: the lower point common to three spheres."""
    e, d, a12, rod = factors[:3], D0 + factors[3], factors[4:6], L0 + factors[6]
    angles = AZIMUTHS + np.array([a12[0], a12[1], 0.0])
    centres = np.column_stack([d * np.cos(angles), d * np.sin(angles), heights + e])
    c1, c2, c3 = centres
    ex = (c2 - c1) / np.linalg.norm(c2 - c1)
    i = ex @ (c3 - c1)
    ey = c3 - c1 - i * ex
    ey /= np.linalg.norm(ey)
    ez = np.cross(ex, ey)
    span, j = np.linalg.norm(c2 - c1), ey @ (c3 - c1)
    x = span / 2.0
    y = (i * i + j * j - 2.0 * i * x) / (2.0 * j)
    z = math.sqrt(rod**2 - x * x - y * y)
    return c1 + x * ex + y * ey - z * np.sign(ez[2]) * ez


def bed_height_error(factors: np.ndarray, heights: np.ndarray) -> float:
    """Height of the nozzle above the firmware's bed plane at recorded carriage heights, m."""
    p = firmware_fk(factors, heights)
    return float(p[2] - (factors[7] * p[0] + factors[8] * p[1]))


def escher3d_calibration(heights: np.ndarray, n_factors: int = 9, iterations: int = 8,
                         bump: float = 1e-5) -> tuple[np.ndarray, int, list[float]]:
    """The linearised least squares of the module docstring on the first ``n_factors``.

    Returns:
        The 9 factors (SI; those not calibrated stay 0), the iterations used and the RMS
        height error before each iteration (m).
    """
    factors = np.zeros(9)
    active = np.arange(n_factors)
    history = []
    for iteration in range(1, iterations + 1):
        errors = np.array([bed_height_error(factors, h) for h in heights])
        history.append(float(np.sqrt(np.mean(errors**2))))
        derivative = np.empty((len(heights), n_factors))
        for col, k in enumerate(active):
            up, down = factors.copy(), factors.copy()
            up[k] += bump
            down[k] -= bump
            derivative[:, col] = [
                (bed_height_error(up, h) - bed_height_error(down, h)) / (2.0 * bump) for h in heights
            ]
        normal = derivative.T @ derivative
        step = np.linalg.solve(normal, -derivative.T @ errors)
        factors[active] += step
        if np.max(np.abs(step)) < 1e-12:
            return factors, iteration, history
    return factors, iterations, history


def factors_as_keys(factors: np.ndarray) -> dict[str, float]:
    """The firmware factors in the exact model's keys (mm, deg); the tilt turned into the base
    roll and pitch whose bed plane it is (exact: tx = tan(pitch)/cos(roll), ty = -tan(roll))."""
    roll = -math.atan(factors[8])
    pitch = math.atan(factors[7] * math.cos(roll))
    return {
        "carriage_1_off_mm": factors[0] * 1e3, "carriage_2_off_mm": factors[1] * 1e3,
        "carriage_3_off_mm": factors[2] * 1e3, "delta_radius_mm": factors[3] * 1e3,
        "tower_1_angle_deg": math.degrees(factors[4]), "tower_2_angle_deg": math.degrees(factors[5]),
        "rod_mm": factors[6] * 1e3, "delta_x_deg": math.degrees(roll), "delta_y_deg": math.degrees(pitch),
    }


# ------------------------------------------------------------------ simulated printers
def si(values: dict[str, float]) -> dict[str, float]:
    return {k: v * (1e-3 if k.endswith("_mm") else math.pi / 180.0) for k, v in values.items()}


def probe_rings() -> np.ndarray:
    """RepRapFirmware-style rings: the centre, 6 points at 45 mm, 12 at 85 mm."""
    points = [(0.0, 0.0)]
    for radius, count in ((0.045, 6), (0.085, 12)):
        points += [(radius * math.cos(a), radius * math.sin(a))
                   for a in np.arange(count) * 2.0 * math.pi / count + 0.1]
    return np.array(points)


def probe(truth: ClosedChainKinematics, points: np.ndarray, noise_mm: float, rng) -> np.ndarray:
    """Recorded carriage heights when the true nozzle touches the bed below each nominal XY.

    The firmware lowers its nominal nozzle along z; the trigger fires when the true nozzle is
    at the bed (plus the probe's trigger noise): a one-dimensional root in the nominal height.
    """
    readings = []
    for x, y in points:
        offset = rng.normal(0.0, noise_mm * 1e-3) if noise_mm else 0.0
        z = 0.0
        for _ in range(30):
            heights = firmware_ik(np.zeros(9), np.array([x, y, z]))
            gap = truth.frame_placement("effector", heights).translation[2] - offset
            slope = truth.frame_derivatives("effector", ()).d_position_d_actuated[2].sum()
            z -= gap / slope
            if abs(gap) < 1e-13:
                break
        readings.append(firmware_ik(np.zeros(9), np.array([x, y, z])))
    return np.array(readings)


def grid_deviation(truth: ClosedChainKinematics, command) -> tuple[float, float]:
    """RMS and largest true nozzle height (mm) when a grid of bed points is commanded."""
    heights = []
    for x in np.linspace(-0.08, 0.08, 9):
        for y in np.linspace(-0.08, 0.08, 9):
            if x * x + y * y <= 0.085**2:
                carriages = command(np.array([x, y]))
                heights.append(truth.frame_placement("effector", carriages).translation[2])
    heights = np.array(heights) * 1e3
    return float(np.sqrt(np.mean(heights**2))), float(np.max(np.abs(heights)))


def exact_calibration(readings: np.ndarray, identify: list[str], folder: Path, noise_mm: float):
    from identification.measurements import MEASUREMENT_TYPES
    from identification.project.measurement_files import render_measurement_csv
    from identification.project.project_file import load_project

    robot = load_robot("linear_delta")
    measurement = MEASUREMENT_TYPES["contact"]("bed", "effector")
    text = render_measurement_csv(robot, measurement, readings, np.zeros((len(readings), 0)))
    (folder / "bed.csv").write_text(text)
    keys = ", ".join(f'"{k}"' for k in identify)
    (folder / "calibration.toml").write_text(
        f'[robot]\nmodel = "linear_delta"\n\n[parameters]\nidentify = [{keys}]\n\n'
        '[[measurements]]\nname = "bed"\ntype = "contact"\nframe = "effector"\n'
        'point_mm = [0.0, 0.0, 0.0]\nplane_point_mm = [0.0, 0.0, 0.0]\nplane_normal = [0.0, 0.0, 1.0]\n'
        f'data = "bed.csv"\nnoise_mm = {max(noise_mm, 1e-3)}\n'
    )
    project = load_project(folder / "calibration.toml")
    solution = project.problem().solve(drop_unobservable=True)
    return solution, project


def factor_rows(points: np.ndarray) -> np.ndarray:
    """Per bed point: d(nozzle height)/d(factor) per unit of each key (mm or deg), at nominal."""
    robot = load_robot("linear_delta")
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, LINEAR_DELTA_FACTOR_KEYS))
    units = np.array([1e-3 if k.endswith("_mm") else math.pi / 180.0 for k in LINEAR_DELTA_FACTOR_KEYS])
    rows = []
    for x, y in points:
        kinematics.solve(firmware_ik(np.zeros(9), np.array([x, y, 0.0])))
        derivatives = kinematics.frame_derivatives("effector", LINEAR_DELTA_FACTOR_KEYS)
        rows.append(derivatives.d_position_d_parameters[2] * units * 1e3)  # mm per key unit
    return np.array(rows)


def worst_std(rows: np.ndarray, noise_mm: float) -> tuple[float, str]:
    """Largest Cramer-Rao std of the 9 factors (key units) and its key, for probe rows."""
    std = noise_mm * np.sqrt(np.diag(np.linalg.inv(rows.T @ rows)))
    k = int(np.argmax(std))
    return float(std[k]), LINEAR_DELTA_FACTOR_KEYS[k]


def planned_probes(count: int, step: float = 0.005, radius: float = 0.085) -> np.ndarray:
    """``count`` bed points among a grid inside ``radius`` chosen to lower the worst factor std:
    greedy (D-optimal start, then the smallest worst variance), then exchange passes."""
    axis = np.arange(-radius, radius + 1e-12, step)
    grid = np.array([(x, y) for x in axis for y in axis if x * x + y * y <= radius**2])
    rows = factor_rows(grid)
    ridge = 1e-9 * np.eye(rows.shape[1])

    def worst(chosen: list[int]) -> float:
        return float(np.max(np.diag(np.linalg.inv(rows[chosen].T @ rows[chosen] + ridge))))

    chosen: list[int] = []
    while len(chosen) < count:
        if len(chosen) < rows.shape[1]:  # until the information matrix is regular: D-optimal
            inverse = np.linalg.inv(rows[chosen].T @ rows[chosen] + ridge) if chosen else np.eye(rows.shape[1])
            gain = np.einsum("ij,jk,ik->i", rows, inverse, rows)
            gain[chosen] = -np.inf
            chosen.append(int(np.argmax(gain)))
        else:
            scores = [worst(chosen + [c]) if c not in chosen else np.inf for c in range(len(grid))]
            chosen.append(int(np.argmin(scores)))
    for _ in range(3):
        changed = False
        for position in range(count):
            rest = chosen[:position] + chosen[position + 1:]
            scores = [worst(rest + [c]) if c not in rest else np.inf for c in range(len(grid))]
            best = int(np.argmin(scores))
            if scores[best] < worst(chosen) * (1 - 1e-9):
                chosen[position] = best
                changed = True
        if not changed:
            break
    return grid[chosen]


SCENARIOS = {
    "9 factors, small": {
        "carriage_1_off_mm": 1.2, "carriage_2_off_mm": -0.7, "carriage_3_off_mm": 0.4,
        "delta_radius_mm": 0.8, "tower_1_angle_deg": 0.25, "tower_2_angle_deg": -0.15,
        "rod_mm": -0.6, "delta_x_deg": 0.12, "delta_y_deg": -0.08,
    },
    "9 factors, large, tilted bed": {
        "carriage_1_off_mm": 6.0, "carriage_2_off_mm": -4.0, "carriage_3_off_mm": 3.0,
        "delta_radius_mm": 4.0, "tower_1_angle_deg": 1.5, "tower_2_angle_deg": -1.0,
        "rod_mm": -3.0, "delta_x_deg": 1.5, "delta_y_deg": -1.2,
    },
    "per-tower rods and radii": {
        "carriage_1_off_mm": 1.2, "carriage_2_off_mm": -0.7, "carriage_3_off_mm": 0.4,
        "delta_radius_mm": 0.8, "tower_1_angle_deg": 0.25, "tower_2_angle_deg": -0.15,
        "rod_mm": -0.6, "delta_x_deg": 0.12, "delta_y_deg": -0.08,
        "rod_1_mm": 0.5, "rod_2_mm": -0.4, "tower_1_radius_mm": 0.6, "tower_3_radius_mm": -0.5,
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise-mm", type=float, default=0.0, help="probe trigger noise (std)")
    args = parser.parse_args()
    robot = load_robot("linear_delta")
    truth = ClosedChainKinematics(robot, robot_parameters(robot, EXACT_KEYS))
    rng = np.random.default_rng(1)
    points = probe_rings()
    print(f"linear delta R={GEOMETRY.carriage_radius * 1e3:.0f} e={GEOMETRY.effector_radius * 1e3:.0f} "
          f"L={GEOMETRY.rod_length * 1e3:.0f} mm; {len(points)} probes in rings; probe noise "
          f"{args.noise_mm} mm")
    noise = args.noise_mm or 0.01
    start = time.perf_counter()
    planned = planned_probes(len(points))
    rings_worst, planned_worst = worst_std(factor_rows(points), noise), worst_std(factor_rows(planned), noise)
    print(f"probe pattern, {len(points)} probes, {noise} mm trigger noise: worst factor std "
          f"rings {rings_worst[0]:.4f} ({rings_worst[1]}), planned {planned_worst[0]:.4f} "
          f"({planned_worst[1]}) [planning {time.perf_counter() - start:.1f} s; planned points mm: "
          f"{'; '.join(f'{x * 1e3:.0f},{y * 1e3:.0f}' for x, y in planned)}]")
    for name, values in SCENARIOS.items():
        truth.set_parameters(si(values))
        readings = probe(truth, points, args.noise_mm, rng)
        start = time.perf_counter()
        heights = np.array([firmware_fk(np.zeros(9), h)[2] for h in readings])
        factors, iterations, history = escher3d_calibration(readings)
        baseline_s = time.perf_counter() - start
        baseline = factors_as_keys(factors)
        with tempfile.TemporaryDirectory() as folder:
            identify = list(LINEAR_DELTA_FACTOR_KEYS) + (
                ["rod_1_mm", "rod_2_mm"] if "rod_1_mm" in values else []
            )
            start = time.perf_counter()
            solution, project = exact_calibration(readings, identify, Path(folder), args.noise_mm)
            exact_s = time.perf_counter() - start
            identified = project.kinematics()
            identified.set_parameters(si(solution.parameters))

        def command_exact(xy):
            start = firmware_ik(np.zeros(9), np.array([xy[0], xy[1], 0.0]))
            return solve_inverse_kinematics(identified, "effector", [xy[0], xy[1], 0.0], start)

        def command_baseline(xy):
            bed = factors[7] * xy[0] + factors[8] * xy[1]
            return firmware_ik(factors, np.array([xy[0], xy[1], bed]))

        before = grid_deviation(truth, lambda xy: firmware_ik(np.zeros(9), np.array([xy[0], xy[1], 0.0])))
        after_baseline = grid_deviation(truth, command_baseline)
        after_exact = grid_deviation(truth, command_exact)
        print(f"\n== {name}")
        print(f"  probed height error (firmware's belief) rms {np.sqrt(np.mean(heights**2)) * 1e3:.4f} mm")
        print(f"  {'key':22s} {'truth':>10s} {'exact model':>12s} {'RRF 9-factor':>13s}")
        for key in (*LINEAR_DELTA_FACTOR_KEYS, *(k for k in values if k not in LINEAR_DELTA_FACTOR_KEYS)):
            exact_value = solution.parameters.get(key, float("nan"))
            print(f"  {key:22s} {values.get(key, 0.0):10.5f} {exact_value:12.6f} "
                  f"{baseline.get(key, float('nan')):13.6f}")
        print(f"  nozzle height on a 9x9 bed grid, rms / max mm: before {before[0]:.4f} / {before[1]:.4f}, "
              f"RRF {after_baseline[0]:.2e} / {after_baseline[1]:.2e}, "
              f"exact {after_exact[0]:.2e} / {after_exact[1]:.2e}")
        print(f"  iterations: RRF {iterations} (rms before each: "
              f"{', '.join(f'{h * 1e3:.2e}' for h in history)} mm); exact fit {solution.fit.evaluations} "
              f"evaluations; time RRF {baseline_s * 1e3:.1f} ms, exact {exact_s * 1e3:.0f} ms")
        fewer = []
        for n in (3, 4, 6, 7):
            partial = escher3d_calibration(readings, n)[0]
            deviation = grid_deviation(truth, lambda xy, f=partial: firmware_ik(
                f, np.array([xy[0], xy[1], f[7] * xy[0] + f[8] * xy[1]])))
            fewer.append(f"{n}: {deviation[0]:.2e}")
        print(f"  RRF with fewer factors, grid rms mm: {'; '.join(fewer)}")
        if solution.dropped:
            print(f"  exact model dropped: {', '.join(c.key for c in solution.dropped)}")


if __name__ == "__main__":
    main()
