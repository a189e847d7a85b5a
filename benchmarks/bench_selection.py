"""Model selection's cost: ``select`` with two candidates and 5 folds against six single fits.

A simulated UR5 (one tracker marker 50 mm off the tool axis, 0.5 mm noise, 50 poses) whose true
errors are the offsets and a 1 mm / 0.1 deg placement error of every joint; the candidates are
the project's ``identify = ["base", "offsets"]`` and ``full = ["base", "offsets", "geometry"]``.
``select`` fits each on all poses and then 5 times on 4/5 of them, warm-started from its
full-data solution (12 fits); the reference is six cold fits on all poses, three of each
candidate, in the same run. It prints the times and their ratio; it asserts nothing (goal: at
most 1.5x).

    python benchmarks/bench_selection.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from delta_pin import ClosedChainKinematics, robot_parameters, to_si
from delta_pin.calibration_parameters import expand_keys
from delta_pin.robots import load_robot
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.project_file import CalibrationProject, ModelCandidate
from identification.project.selection import select_model

POSES = 50
NOISE_MM = 0.5


def _project(robot) -> CalibrationProject:
    rng = np.random.default_rng(3)
    truth = {"d_z_mm": 0.5, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3}
    truth.update({k: (1.0 if k.endswith("_mm") else 0.1) * rng.choice([-1.0, 1.0])
                  for k in expand_keys(robot, ["geometry"])})
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    marker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=NOISE_MM)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, tuple(truth)))
    kinematics.set_parameters(to_si(truth))
    clean = []
    for row in q:
        kinematics.solve(row)
        clean.append(marker.reading(kinematics, np.zeros(3)))
    observed = np.array(clean) + rng.normal(0.0, NOISE_MM * 1e-3, (POSES, 3))
    data = MeasurementData(marker, q, observed, "tracker.csv", tuple(range(2, 2 + POSES)), None)
    full = ("base", "offsets", "geometry")
    return CalibrationProject(
        "calibration.toml", robot, (0.0, 0.0, 0.0), expand_keys(robot, ["base", "offsets"]), {}, {}, {}, (data,),
        candidates=(ModelCandidate("full", full, expand_keys(robot, full)),), identify_items=("base", "offsets"),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import ur5_urdf_path

    robot = load_robot(ur5_urdf_path())
    project = _project(robot)
    variants = [replace(project, identify=c.keys) for c in (project.own_candidate(), *project.candidates)]
    singles, selects = [], []
    for _ in range(args.repeat):
        began = time.perf_counter()
        for variant in variants * 3:
            variant.problem().solve(drop_unobservable=True)
        singles.append(time.perf_counter() - began)
        began = time.perf_counter()
        selection = select_model(project, 5)
        selects.append(time.perf_counter() - began)
    single, select = statistics.median(singles), statistics.median(selects)
    print(f"UR5, {POSES} poses, candidates identify (base, offsets) and full (base, offsets, geometry); "
          f"recommended: {selection.recommended}")
    print(f"six single fits (three of each candidate): {single:.3f} s (median of {args.repeat})")
    print(f"select, two candidates, 5 folds (12 fits): {select:.3f} s")
    print(f"ratio: {select / single:.2f}x (goal: at most 1.5x)")


if __name__ == "__main__":
    main()
