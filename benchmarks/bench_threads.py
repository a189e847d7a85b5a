"""The fit's BLAS threads: the environment's default against 1 and 2 threads (prints only).

A UR10 (example-robot-data) carrying a marker, its full geometric model identified (base,
offsets, every joint placement; the largest set the data can separate, as ``--drop-unobservable``
keeps it):
80 marker poses, then 10,000. Each solve runs ``CalibrationProblem.solve`` with ``threads`` None
(the BLAS as the environment sets it: what a user who never sets ``OPENBLAS_NUM_THREADS`` got
before the fit chose its own), 1 (the default) and 2; one thin SVD of the solution's Jacobian is
timed the same way. Medians of ``--repeat`` runs, and every figure against the one-thread figure
of the same run: on a shared machine only the ratios are worth reading.

    python benchmarks/bench_threads.py [--repeat 5] [--large 10000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from delta_pin import ClosedChainKinematics, expand_keys, robot_parameters, unit_scale
from delta_pin.robots import load_robot
from identification.fit.least_squares import blas_threads
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

MARKER = np.array([0.05, 0.02, 0.10])  # [m] in tool0
NOISE = 1e-5  # [m]
#: None: the BLAS as the environment sets it.
SETTINGS = (None, 1, 2)


def ur10_urdf() -> Path:
    relative = Path("cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur10_robot.urdf")
    for folder in map(Path, sys.path):
        if (folder / relative).is_file():
            return folder / relative
    raise SystemExit("example-robot-data is not installed (pip install example-robot-data)")


def build(poses: int, seed: int = 0) -> CalibrationProblem:
    """The full geometric model's problem on ``poses`` marker points of a perturbed UR10."""
    robot = load_robot(ur10_urdf())
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (poses, len(robot.actuated_joints)))
    measurement = PointMeasurement("tracker", "tool0", MARKER, noise_mm=NOISE * 1e3)
    clean = MeasurementData(measurement, q, np.zeros((poses, 3)), "tracker", tuple(range(poses)))
    # errors only on what the data can separate: the others are held at 0 by the fit
    kept = CalibrationProblem(
        ClosedChainKinematics(robot, robot_parameters(robot, keys)), [clean], keys, {}, {}, {}
    ).observability().kept
    truth = np.array([rng.normal(0.0, 0.3) * unit_scale(k) for k in kept])
    # the marker where the true robot puts it: the residual against a zero reading is the point
    true = CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, kept)), [clean], kept, {}, {}, {})
    points = true.raw_residuals(truth)[0] + rng.normal(0.0, NOISE, (poses, 3))
    data = MeasurementData(measurement, q, points, "tracker", tuple(range(poses)))
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, kept))
    return CalibrationProblem(kinematics, [data], kept, {}, {}, {}, threads=None)


def time_solves(problem: CalibrationProblem, repeat: int) -> dict:
    """Median solve and SVD times per thread setting, interleaved so that load hits them alike."""
    solves = {s: [] for s in SETTINGS}
    svds = {s: [] for s in SETTINGS}
    jacobian = None
    for _ in range(repeat):
        for setting in SETTINGS:
            problem.threads = setting
            start = time.perf_counter()
            solution = problem.solve()
            solves[setting].append(time.perf_counter() - start)
            jacobian = solution.fit.jacobian if jacobian is None else jacobian
            with blas_threads(setting):
                start = time.perf_counter()
                np.linalg.svd(jacobian, full_matrices=False)
                svds[setting].append(time.perf_counter() - start)
    return {
        "solve": {s: statistics.median(v) for s, v in solves.items()},
        "svd": {s: statistics.median(v) for s, v in svds.items()},
        "shape": jacobian.shape,
        "evaluations": solution.fit.evaluations,
    }


def _name(setting: int | None) -> str:
    return "default" if setting is None else f"{setting} thread" + ("s" if setting > 1 else "")


def report(title: str, figures: dict) -> None:
    rows, cols = figures["shape"]
    print(f"{title}: Jacobian {rows} x {cols}, {figures['evaluations']} evaluations a solve")
    for what in ("solve", "svd"):
        one = figures[what][1]
        cells = ", ".join(
            f"{_name(s)} {figures[what][s] * 1e3:.2f} ms ({figures[what][s] / one:.2f}x)" for s in SETTINGS
        )
        print(f"  {what:5s} {cells}  [x: against 1 thread]")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per setting, median reported (default %(default)s)")
    parser.add_argument("--poses", type=int, default=80, help="poses of the small case (default %(default)s)")
    parser.add_argument("--large", type=int, default=10000, help="poses of the large case, 0: none (default %(default)s)")
    args = parser.parse_args()
    blas = os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS") or "unset"
    print(f"{os.cpu_count()} CPUs, OPENBLAS_NUM_THREADS/OMP_NUM_THREADS {blas}; load {os.getloadavg()[0]:.2f}")
    report(f"UR10 full geometric model, {args.poses} poses", time_solves(build(args.poses), args.repeat))
    if args.large:
        report(f"UR10 full geometric model, {args.large} poses",
               time_solves(build(args.large), max(1, args.repeat // 2)))


if __name__ == "__main__":
    main()
