"""How the cost grows: a stage against its visits, a study against its workers (prints only).

Stage 1 on grids of 25, 100, 400 and 1600 visits (n x n knots at one theta4, the paper's noise):
one residual + Jacobian evaluation and the whole solve, per visit and against the 25-visit
cost per visit measured in the same run (a flat column is linear growth). Then the noise study
on 1 and 2 worker processes and on a dask.distributed LocalCluster of 2 workers (if installed),
in trials per second against the 1-worker rate of the same run.

Usage: ``python benchmarks/bench_scaling.py [--visits 25 100 400 1600] [--trials N] [--no-study]``.
Check ``uptime`` first: on a shared machine only the ratios are worth reading.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import tempfile
import time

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
    parser.add_argument("--visits", type=int, nargs="+", default=[25, 100, 400, 1600])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--trials", type=int, default=8, help="trials per study point")
    parser.add_argument("--no-study", action="store_true", help="the stage only")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    stage_scaling(args.visits, args.repeat)
    if not args.no_study:
        study_scaling(args.trials)


if __name__ == "__main__":
    main()
