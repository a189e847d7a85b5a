"""Time the two identification stages on the paper's campaign (prints; asserts nothing).

Stage 1: 11 x 11 knots, theta4 and theta4 + 180 deg, 30 readings each, +-0.1 mm noise; stage 2:
the 8 cylinders, +-0.05 deg on the joints. For each stage: the wall time of the solve, the
solver's residual evaluations, one residual + Jacobian evaluation timed in the same run, and
the solve's time in evaluations. Target: below 0.5 s per stage.

Then the rest of issue 10's table, each against one stage-1 evaluation of the same run: stage 1
on ``--large`` distinct visits (default 6000: a 55 x 55 grid at two theta4, 5 readings each), the
simulation of the paper's campaign (10 x 10 knots and the 8 cylinders), and ``plan`` on the
paper's set-up (``propose_plan``).

Usage: ``python benchmarks/bench_identification.py [--repeat N] [--seed N] [--large N]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time

import numpy as np

from delta_pin import to_si
from delta_pin.robots import SENSOR_KEYS
from identification.delta4.commands import DEMO_TRUTH
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_edges, simulate_plane

TARGET_S = 0.5


def _best(fun, repeat: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fun()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each timing; the best is kept")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--large", type=int, default=6000, help="distinct visits of the large stage-1 run")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    setup = paper_setup()
    setup = dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=(11, 11), samples=30))
    robot = campaign_robot(setup)
    truth = DEMO_TRUTH
    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(truth))
    rng = np.random.default_rng(args.seed)
    plane = simulate_plane(true, setup, campaign_planner(setup, robot), rng, NoiseModel(1e-4))
    stage1_truth = {k: truth.get(k, 0.0) for k in PLANE_KEYS}
    edges = simulate_edges(true, setup, campaign_planner(setup, robot, stage1_truth), rng,
                           NoiseModel(math.radians(0.05)))
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    kinematics = calibration_kinematics(robot, setup)
    aliases = SENSOR_KEYS

    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage1 = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor, "paper")
    x1 = np.zeros(len(PLANE_KEYS))
    eval1, _ = _best(lambda: stage1.evaluate(x1), args.repeat)
    solve1, fit1 = _best(lambda: stage1.solve(alias_keys=aliases), args.repeat)

    fixed = to_si(fit1.estimates)
    stage2 = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, fixed, sensor)
    x2 = np.zeros(len(EDGE_KEYS))
    eval2, _ = _best(lambda: stage2.evaluate(x2), args.repeat)
    solve2, fit2 = _best(lambda: stage2.solve(alias_keys=aliases), args.repeat)

    print(f"stage 1 (plane): {len(plane)} readings, {len(visits)} visits, {fit1.n_observations} knots")
    print(f"stage 2 (edges): {len(edges)} detections on {len(setup.cylinders)} cylinders")
    print(f"{'stage':<8}{'solve s':>10}{'evaluations':>13}{'one eval s':>12}{'solve/eval':>12}{'target':>9}")
    for name, solve, fit, one in (("plane", solve1, fit1, eval1), ("edges", solve2, fit2, eval2)):
        verdict = "ok" if solve < TARGET_S else "SLOW"
        print(f"{name:<8}{solve:>10.4f}{fit.evaluations:>13d}{one:>12.5f}{solve / one:>12.1f}{verdict:>9}")
    print("(solve includes the start-point rank check, the final statistics and the sensor alias "
          "Jacobian; best of", args.repeat, "runs)")
    print(f"stage 1, 121 knots x 2 x 30 readings: {solve1:.3f} s, {fit1.evaluations} evaluations, one "
          f"{eval1:.4f} s ({eval1 / len(visits) * 1e3:.3f} ms per visit); target <= 0.15 s")

    # the rest of the table, against one stage-1 evaluation (242 visits) of this run
    side = max(2, int(round(math.sqrt(args.large / 2))))
    large_setup = dataclasses.replace(paper_setup(), grid=dataclasses.replace(
        paper_setup().grid, knots=(side, side), samples=5))
    large_true = calibration_kinematics(robot, large_setup)
    large_true.set_parameters(to_si(truth))
    large = simulate_plane(large_true, large_setup, campaign_planner(large_setup, robot),
                           np.random.default_rng(args.seed), NoiseModel(1e-4))
    large_visits = group_plane_readings(large.knot, large.joints, large.distance)
    large_stage = PlaneStage(calibration_kinematics(robot, large_setup), large_visits, large_setup.plane_height,
                             PLANE_KEYS, {}, sensor, "paper")
    large_solve, large_fit = _best(lambda: large_stage.solve(alias_keys=aliases), 1)
    per_visit = large_solve / len(large_visits) / large_fit.evaluations
    small_per_visit = solve1 / len(visits) / fit1.evaluations
    paper = paper_setup()
    paper_robot = campaign_robot(paper)

    def simulate_paper():
        true_paper = calibration_kinematics(paper_robot, paper)
        true_paper.set_parameters(to_si(truth))
        simulate_plane(true_paper, paper, campaign_planner(paper, paper_robot), np.random.default_rng(args.seed),
                       NoiseModel(1e-4))
        simulate_edges(true_paper, paper, campaign_planner(paper, paper_robot, stage1_truth),
                       np.random.default_rng(args.seed), NoiseModel(math.radians(0.05)))

    simulate_s, _ = _best(simulate_paper, min(args.repeat, 3))
    from identification.delta4.planner import propose_plan

    plan_s, _ = _best(lambda: propose_plan(paper), 1)
    print(f"{'what':<44}{'s':>9}{'x one stage-1 eval':>20}{'target s':>10}")
    rows = (
        (f"stage 1, {len(large_visits)} distinct visits ({large_fit.evaluations} evals)", large_solve, 3.0),
        ("simulate, paper campaign (plane + edges)", simulate_s, 0.3),
        ("plan, paper set-up", plan_s, 3.0),
    )
    for name, value, target in rows:
        print(f"{name:<44}{value:>9.3f}{value / eval1:>20.1f}{target:>10.2f}")
    print(f"stage 1 solve per visit and evaluation: {small_per_visit * 1e6:.0f} us at {len(visits)} visits, "
          f"{per_visit * 1e6:.0f} us at {len(large_visits)} ({per_visit / small_per_visit:.2f} x: 1 is linear)")


if __name__ == "__main__":
    main()
