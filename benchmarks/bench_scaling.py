"""How the cost grows: a 7-axis arm against its poses, a stage against its visits, a study against
its workers (prints only).

The arm: the xArm 7 of example-robot-data, full geometric model (``base``, ``offsets``,
``geometry``: 55 keys, the separable ones identified as ``--drop-unobservable`` keeps them), seen
by three laser trackers at the same poses (three files, each a retro-reflector of its own on the
flange, 0.01 mm noise), from 100 to 100,000 poses. Each size runs in a fresh process: the
``CalibrationProblem.solve`` time, its evaluations, the peak memory the solve allocates
(tracemalloc, against the size of one Jacobian of the identified keys) and the process's peak
resident memory (``getrusage``); then the log-log slopes of time and memory against the poses (1:
linear).

Stage 1 on grids of 25, 100, 400 and 1600 visits (n x n knots at one theta4, the paper's noise):
one residual + Jacobian evaluation and the whole solve, per visit and against the 25-visit
cost per visit measured in the same run (a flat column is linear growth). Then the noise study
on 1 and 2 worker processes and on a dask.distributed LocalCluster of 2 workers (if installed),
in trials per second against the 1-worker rate of the same run.

Usage: ``python benchmarks/bench_scaling.py [--poses 100 1000 10000 100000] [--visits 25 100 400 1600]
[--trials N] [--no-arm] [--no-stage] [--no-study]``.
Check ``uptime`` first: on a shared machine only the ratios are worth reading.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from delta_pin import to_si
from identification.delta4.commands import DEMO_TRUTH
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_plane
from identification.delta4.studies.runner import dask_executor, run_study


def _best(fun, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - start)
    return best


def stage_scaling(visit_counts, repeat: int) -> None:
    base = paper_setup()
    robot = campaign_robot(base)
    truth = to_si(DEMO_TRUTH)
    print("stage 1 against its visits (one theta4, 30 readings a visit; best of", repeat, "for one evaluation)")
    print(f"{'visits':>7}{'one eval s':>12}{'us/visit':>10}{'x 25':>7}{'solve s':>10}{'evals':>7}{'us/visit/eval':>15}{'x 25':>7}")
    reference = {}
    for visits in visit_counts:
        side = int(round(math.sqrt(visits)))
        setup = dataclasses.replace(base, grid=dataclasses.replace(
            base.grid, knots=(side, side), theta4=(0.0,), samples=30))
        true = calibration_kinematics(robot, setup)
        true.set_parameters(truth)
        plane = simulate_plane(true, setup, campaign_planner(setup, robot), np.random.default_rng(1), NoiseModel(1e-4))
        grouped = group_plane_readings(plane.knot, plane.joints, plane.distance)
        kinematics = calibration_kinematics(robot, setup)
        stage = PlaneStage(kinematics, grouped, setup.plane_height, PLANE_KEYS, {},
                           LaserSensor(range=tuple(setup.sensor_range)), "paper")
        x0 = np.zeros(len(PLANE_KEYS))
        one = _best(lambda: stage.evaluate(x0), repeat)
        start = time.perf_counter()
        fit = stage.solve()
        solve = time.perf_counter() - start
        per_visit = one / len(grouped)
        per_eval = solve / len(grouped) / fit.evaluations
        reference.setdefault("eval", per_visit)
        reference.setdefault("solve", per_eval)
        print(f"{len(grouped):>7d}{one:>12.4f}{per_visit * 1e6:>10.1f}{per_visit / reference['eval']:>7.2f}"
              f"{solve:>10.3f}{fit.evaluations:>7d}{per_eval * 1e6:>15.1f}{per_eval / reference['solve']:>7.2f}")


XARM7 = Path("cmeel.prefix/share/example-robot-data/robots/xarm_description/urdf/xarm7.urdf")
#: The three trackers' retro-reflectors on the flange (link_eef), in [m].
REFLECTORS = ((0.04, 0.0, 0.08), (-0.03, 0.05, 0.06), (0.0, -0.05, 0.10))
TRACKER_NOISE = 1e-5  # [m]


def xarm7_urdf() -> Path:
    for folder in map(Path, sys.path):
        if (folder / XARM7).is_file():
            return folder / XARM7
    raise SystemExit("example-robot-data is not installed (pip install example-robot-data)")


def arm_problem(poses: int, seed: int = 0):
    """The xArm 7's full geometric model seen by three trackers at ``poses`` shared poses."""
    from delta_pin import ClosedChainKinematics, expand_keys, robot_parameters, unit_scale
    from delta_pin.robots import load_robot
    from identification.measurements import PointMeasurement
    from identification.project.measurement_files import MeasurementData
    from identification.project.problem import CalibrationProblem

    robot = load_robot(xarm7_urdf())
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.5, 2.5, (poses, len(robot.actuated_joints)))
    q.setflags(write=False)
    lines = tuple(range(2, poses + 2))
    measurements = [PointMeasurement(f"tracker_{k}", "link_eef", point, noise_mm=TRACKER_NOISE * 1e3)
                    for k, point in enumerate(REFLECTORS)]
    zero = np.zeros((poses, 3))
    clean = [MeasurementData(m, q, zero, f"tracker_{k}.csv", lines) for k, m in enumerate(measurements)]
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    truth = {k: rng.normal(0.0, 0.3) * unit_scale(k) for k in keys}
    exact = CalibrationProblem(kinematics, clean, keys, {}, {}, {}).raw_residuals(np.array([truth[k] for k in keys]))
    data = [MeasurementData(m, q, points + rng.normal(0.0, TRACKER_NOISE, points.shape), f"tracker_{k}.csv", lines)
            for k, (m, points) in enumerate(zip(measurements, exact))]
    del exact, clean
    return CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, keys, {}, {}, {})


def _arm_child(poses: int) -> None:
    """One size, in this process: print its figures as JSON."""
    problem = arm_problem(poses)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    tracemalloc.start()
    start = time.perf_counter()
    solution = problem.solve(drop_unobservable=True)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rows, identified = solution.fit.jacobian.shape
    print(json.dumps({
        "poses": poses, "rows": rows, "keys": len(problem.keys), "identified": identified, "solve_s": elapsed,
        "evaluations": solution.fit.evaluations, "traced_peak": peak, "jacobian_bytes": rows * identified * 8,
        "maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "base_rss": base,
    }))


def arm_scaling(sizes) -> None:
    print("xArm 7, full geometric model, three trackers on shared poses: one fresh process per size")
    print(f"{'poses':>8}{'rows':>9}{'keys':>9}{'solve s':>9}{'evals':>7}{'ms/pose':>9}{'solve peak MB':>15}"
          f"{'x J':>6}{'process MB':>12}")
    figures = []
    for poses in sizes:
        done = subprocess.run([sys.executable, __file__, "--arm-child", str(poses)], capture_output=True, text=True,
                              check=False)
        if done.returncode != 0:
            print(f"{poses:>8}  failed: {done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}")
            continue
        f = json.loads(done.stdout.strip().splitlines()[-1])
        figures.append(f)
        print(f"{f['poses']:>8d}{f['rows']:>9d}{f['identified']:>5d}/{f['keys']:<3d}{f['solve_s']:>9.2f}"
              f"{f['evaluations']:>7d}{f['solve_s'] / f['poses'] * 1e3:>9.3f}{f['traced_peak'] / 2**20:>15.1f}"
              f"{f['traced_peak'] / f['jacobian_bytes']:>6.2f}{f['maxrss'] / 2**20:>12.0f}")
    if len(figures) >= 2:
        poses = np.log([f["poses"] for f in figures])
        per_evaluation = np.log([f["solve_s"] / f["evaluations"] for f in figures])
        peak = np.log([f["traced_peak"] for f in figures])
        large = [f for f in figures if f["poses"] >= 1000] or figures
        print(f"log-log slope against the poses: time per evaluation {np.polyfit(poses, per_evaluation, 1)[0]:.2f}, "
              f"solve peak memory {np.polyfit(poses, peak, 1)[0]:.2f} (1: linear); from 1000 poses on: time "
              f"{_slope(large, 'solve_s'):.2f}, memory {_slope(large, 'traced_peak'):.2f}")
        biggest = figures[-1]
        verdict = "under" if biggest["maxrss"] < 2**30 else "OVER"
        print(f"{biggest['poses']} poses: the process peaks at {biggest['maxrss'] / 2**20:.0f} MB, {verdict} 1 GiB; "
              f"the solve allocates at most {biggest['traced_peak'] / biggest['jacobian_bytes']:.2f} Jacobians "
              f"({biggest['jacobian_bytes'] / 2**20:.0f} MB each)")


def _slope(figures, key: str) -> float:
    if len(figures) < 2:
        return math.nan
    per = [f[key] / (f["evaluations"] if key == "solve_s" else 1) for f in figures]
    return float(np.polyfit(np.log([f["poses"] for f in figures]), np.log(per), 1)[0])


def study_scaling(trials: int) -> None:
    setup = paper_setup()
    points = 12
    print(f"noise study ({points} points x {trials} trials) against its workers")
    rates = {}

    def run(label: str, **options) -> None:
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            run_study("noise", setup, folder, trials=trials, **options)
            elapsed = time.perf_counter() - start
        rates[label] = points * trials / elapsed
        first = next(iter(rates.values()))
        print(f"  {label:<34}{elapsed:>8.2f} s{rates[label]:>8.2f} trials/s{rates[label] / first:>7.2f} x 1 worker")

    run("1 worker process", workers=1)
    run("2 worker processes", workers=2)
    try:
        start = time.perf_counter()
        with dask_executor(workers=2) as executor:
            started = time.perf_counter() - start
            run("dask LocalCluster, 2 workers", executor=executor)
        print(f"  (the LocalCluster took {started:.2f} s to start, not counted)")
    except Exception as err:  # dask not installed: say so, keep the rest
        print(f"  dask LocalCluster: not run ({err})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, nargs="+", default=[100, 1000, 10000, 100000])
    parser.add_argument("--visits", type=int, nargs="+", default=[25, 100, 400, 1600])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--trials", type=int, default=8, help="trials per study point")
    parser.add_argument("--no-arm", action="store_true", help="no 7-axis arm")
    parser.add_argument("--no-stage", action="store_true", help="no plane stage")
    parser.add_argument("--no-study", action="store_true", help="no study")
    parser.add_argument("--arm-child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.arm_child:
        _arm_child(args.arm_child)
        return
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if not args.no_arm:
        arm_scaling(args.poses)
    if not args.no_stage:
        stage_scaling(args.visits, args.repeat)
    if not args.no_study:
        study_scaling(args.trials)


if __name__ == "__main__":
    main()
