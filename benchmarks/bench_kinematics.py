"""Time the Delta's closed-chain kinematics against its closed form (prints; asserts nothing).

Usage: ``python benchmarks/bench_kinematics.py [--poses N]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from delta_pin import ClosedChainKinematics
from delta_pin.robots import (
    DELTA_CALIBRATION_KEYS,
    DeltaGeometry,
    delta_closed_form_ik,
    delta_parameters,
    load_robot,
)


def closed_form_fk(geometry: DeltaGeometry, theta: np.ndarray) -> np.ndarray:
    """Plate centre in the base frame, in [m]: the lower point of the three spheres."""
    centres = []
    for t, phi in zip(theta, geometry.motor_azimuths):
        radial = np.array([math.cos(phi), math.sin(phi), 0.0])
        reach = geometry.base_radius - geometry.plate_radius + geometry.arm_length * math.cos(t)
        centres.append(reach * radial + np.array([0.0, 0.0, -geometry.arm_length * math.sin(t)]))
    c1, c2, c3 = centres
    ex = (c2 - c1) / np.linalg.norm(c2 - c1)
    i = ex @ (c3 - c1)
    ey = c3 - c1 - i * ex
    ey /= np.linalg.norm(ey)
    d, j = np.linalg.norm(c2 - c1), ey @ (c3 - c1)
    x = d / 2.0
    y = (i * i + j * j) / (2.0 * j) - i * x / j
    z = math.sqrt(geometry.forearm_length**2 - x * x - y * y)
    return c1 + x * ex + y * ey - z * np.cross(ex, ey)


def median_us(function, items) -> float:
    times = []
    for item in items:
        start = time.perf_counter()
        function(item)
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=500)
    args = parser.parse_args()
    geometry = DeltaGeometry()
    robot = load_robot("delta4")
    kinematics = ClosedChainKinematics(robot, delta_parameters(robot))
    rng = np.random.default_rng(0)

    scattered = np.column_stack([
        rng.uniform(-0.2, 0.2, args.poses), rng.uniform(-0.2, 0.2, args.poses),
        rng.uniform(-0.8, -0.55, args.poses),
    ])
    # a trajectory of 1 mm steps through the workspace
    directions = rng.normal(size=(args.poses, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    path = np.array([0.0, 0.0, -0.65]) + np.cumsum(1e-3 * directions, axis=0)
    path[:, :2] = np.clip(path[:, :2], -0.2, 0.2)
    path[:, 2] = np.clip(path[:, 2], -0.8, -0.55)
    cold_readings = [np.append(delta_closed_form_ik(geometry, p), 0.3) for p in scattered]
    warm_readings = [np.append(delta_closed_form_ik(geometry, p), 0.3) for p in path]

    def fk_jacobian(readings):
        kinematics.solve(readings)
        kinematics.frame_derivatives("laser", DELTA_CALIBRATION_KEYS)

    kinematics.solve(warm_readings[0])
    batch = np.array(warm_readings)

    def per_row(function, shift):
        # warm: the same rows were solved just before, 1e-6 rad away (best of 5)
        function(batch + shift - 1e-6)
        best = math.inf
        for k in range(5):
            start = time.perf_counter()
            function(batch + shift + 1e-6 * k)
            best = min(best, time.perf_counter() - start)
        return best / len(batch) * 1e6

    batched_fk = per_row(lambda r: kinematics.frame_placements_many("laser", r), 0.0)
    batched = per_row(lambda r: kinematics.frame_derivatives_many("laser", r, DELTA_CALIBRATION_KEYS), 1e-4)
    kinematics.solve(warm_readings[0])
    figures = {
        "closed-chain FK, cold start": median_us(
            lambda r: kinematics.solve(r, warm_start=False), cold_readings),
        "closed-chain FK, warm start (1 mm steps)": median_us(kinematics.solve, warm_readings),
        "closed-chain FK + 9-parameter Jacobian (warm)": median_us(fk_jacobian, warm_readings),
        "closed-form FK (three spheres)": median_us(
            lambda r: closed_form_fk(geometry, r[:3]), warm_readings),
        "closed-form IK (delta_closed_form_ik)": median_us(
            lambda p: delta_closed_form_ik(geometry, p), path),
    }
    figures["FK, batched (frame_placements_many)"] = batched_fk
    figures["FK + Jacobian, batched (frame_derivatives_many)"] = batched
    reference = figures["closed-form FK (three spheres)"]
    warm = figures["closed-chain FK, warm start (1 mm steps)"]
    print(f"median time per pose over {args.poses} poses (batched: mean per row of all {args.poses} rows solved "
          "together, each warm from its own last solution 1e-6 rad away)")
    for name, value in figures.items():
        print(f"  {name:<48s} {value:9.1f} us  {value / reference:6.1f} x closed-form FK  {value / warm:6.2f} x warm FK")
    single = figures["closed-chain FK + 9-parameter Jacobian (warm)"] / warm
    print(f"FK + Jacobian: {single:.2f} x the FK one pose at a time, {batched / batched_fk:.2f} x the FK batched, "
          f"{batched / warm:.2f} x the one-pose FK")
    print("targets (issue 10): warm FK kept near the closed form; FK + Jacobian <= 2 x warm FK")


if __name__ == "__main__":
    main()
