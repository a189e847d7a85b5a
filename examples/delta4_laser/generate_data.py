"""Simulated laser readings of the Delta 4 with known errors: one plane, eight cylinders.

The paper's campaign (Maurine and Dombre) recorded on the built-in ``delta4`` by the project's
simulator: distances to the plane z = -650 mm over a 10 x 10 grid at theta4 and theta4 + 180 deg
(``distance.csv``), and the joint readings at which the laser spot crosses the rims of eight
cylinders on a 200 mm circle (``edges.csv``), with the paper's noise (+-0.1 mm uniform on a
distance, +-0.05 deg uniform on each joint at a detection). Both files are fitted together by
``delta-calib calibrate calibration.toml``, each with its own noise as weight: all nine base and
offset parameters in one solve, instead of the paper's two stages.

    python generate_data.py [--seed N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from delta_pin import to_si
from identification.delta4.noise_models import NoiseModel
from identification.delta4.procedure import calibration_kinematics, campaign_planner, campaign_robot
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_edges, simulate_plane

HERE = Path(__file__).resolve().parent
TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
COLUMNS = ("motor_1_deg", "motor_2_deg", "motor_3_deg", "axis4_deg")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="seed of the noise (default %(default)s)")
    parser.add_argument("--samples", type=int, default=3, help="readings per knot and theta4 (default %(default)s)")
    parser.add_argument("--out", default=str(HERE), help="folder to write (default: beside this script)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    setup = paper_setup()
    setup = replace(setup, grid=replace(setup.grid, samples=args.samples))
    robot = campaign_robot(setup)
    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(TRUTH))
    rng = np.random.default_rng(args.seed)
    plane = simulate_plane(true, setup, campaign_planner(setup, robot), rng, NoiseModel(0.1e-3))
    stage1 = {k: TRUTH[k] for k in ("delta_x_deg", "delta_y_deg", "d_z_mm", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg")}
    edges = simulate_edges(true, setup, campaign_planner(setup, robot, stage1), rng, NoiseModel(math.radians(0.05)))
    lines = [",".join((*COLUMNS, "distance_mm"))]
    lines += [",".join(repr(float(v)) for v in (*np.degrees(q), d * 1e3)) for q, d in zip(plane.joints, plane.distance)]
    (out / "distance.csv").write_text("\n".join(lines) + "\n")
    lines = [",".join((*COLUMNS, "target"))]
    lines += [",".join([*(repr(float(v)) for v in np.degrees(q)), str(int(c))]) for q, c in zip(edges.joints, edges.cylinder)]
    (out / "edges.csv").write_text("\n".join(lines) + "\n")
    (out / "truth.json").write_text(json.dumps(TRUTH, indent=2) + "\n")
    print(f"wrote distance.csv ({len(plane)} rows), edges.csv ({len(edges)} rows), truth.json to {out}")


if __name__ == "__main__":
    main()
