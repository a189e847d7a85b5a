"""The UR5 laser-tracker problem (50 poses, base + joint offsets): delta-pin against FIGAROH.

Both solve the same data, generated here with plain Pinocchio (a retro-reflector 50 mm off the
tool axis, 0.01 mm tracker noise), for the same parameters: the six base keys and the offsets of
the five joints after the shoulder pan (the pan's offset and the base yaw are one direction; the
data cannot separate them). delta-pin solves with its exact Jacobian (``CalibrationProblem``);
FIGAROH 1.0.2 with its own forward model ``calc_updated_fkm`` and ``scipy.optimize.least_squares``
(``method="lm"``, finite differences), as ``BaseCalibration.solve_optimisation`` does. FIGAROH is
a benchmark-only comparison: install it beside delta-pin (``pip install figaroh==1.0.2``); without
it the script prints delta-pin's figures alone.

    python benchmarks/bench_generic.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from delta_pin import ClosedChainKinematics, robot_parameters, unit_scale
from delta_pin.robots import load_robot
from identification.measurements import PointMeasurement
from identification.project.measurement_files import MeasurementData
from identification.project.problem import CalibrationProblem

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
KEYS = (
    "d_x_mm", "d_y_mm", "d_z_mm", "delta_x_deg", "delta_y_deg", "delta_z_deg",
    *(f"{j}_off_deg" for j in JOINTS[1:]),
)
TRUTH = dict(zip(KEYS, (1.2, -0.8, 0.5, 0.15, -0.1, 0.3, 0.2, -0.3, 0.25, -0.15, 0.4)))
MARKER = np.array([0.05, 0.0, 0.10])  # [m] in tool0
NOISE = 1e-5  # [m]


def ur5_urdf() -> Path:
    relative = Path("cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")
    for folder in map(Path, sys.path):
        if (folder / relative).is_file():
            return folder / relative
    raise SystemExit("example-robot-data is not installed")


def simulate(urdf: Path, poses: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Recorded joint readings (N, 6) and tracker points (N, 3) of the true UR5, plain Pinocchio."""
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    data = model.createData()
    base = pin.SE3(
        pin.rpy.rpyToMatrix(*(math.radians(TRUTH[f"delta_{a}_deg"]) for a in "xyz")),
        1e-3 * np.array([TRUTH[f"d_{a}_mm"] for a in "xyz"]),
    )
    offsets = np.radians([0.0, *(TRUTH[f"{j}_off_deg"] for j in JOINTS[1:])])
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (poses, 6))
    tool = model.getFrameId("tool0")
    points = []
    for row in q:
        pin.framesForwardKinematics(model, data, np.concatenate([pin.SE3ToXYZQUAT(base), row + offsets]))
        points.append(data.oMf[tool].act(MARKER))
    return q, np.array(points) + rng.normal(0.0, NOISE, (poses, 3))


def ours(urdf: Path, q: np.ndarray, points: np.ndarray):
    robot = load_robot(urdf)
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, KEYS))
    data = [MeasurementData(PointMeasurement("tracker", "tool0", MARKER, noise_mm=NOISE * 1e3), q, points, "tracker", tuple(range(len(q))))]
    problem = CalibrationProblem(kinematics, data, KEYS, {}, {}, {})
    start = time.perf_counter()
    solution = problem.solve()
    solve_time = time.perf_counter() - start
    start = time.perf_counter()
    for k in range(5):
        problem.evaluate(np.full(len(KEYS), 1e-6 * (k + 1)))  # new values: nothing cached
    evaluation = (time.perf_counter() - start) / 5
    return solution.parameters, solve_time, evaluation, solution.fit.evaluations


def solve_figaroh(urdf: Path, q: np.ndarray, points: np.ndarray):
    from figaroh.calibration.calibration_tools import calc_updated_fkm

    model = pin.buildModelFromUrdf(str(urdf))
    tool = model.getFrameId("tool0")
    model.addFrame(pin.Frame("marker", model.frames[tool].parentJoint, tool,
                             model.frames[tool].placement * pin.SE3(np.eye(3), MARKER), pin.FrameType.OP_FRAME))
    data = model.createData()
    axes = {"shoulder_lift_joint": "RY", "elbow_joint": "RY", "wrist_1_joint": "RY", "wrist_2_joint": "RZ", "wrist_3_joint": "RY"}
    names = ["base_px", "base_py", "base_pz", "base_phix", "base_phiy", "base_phiz"]
    names += [f"offset{axes[j]}_{j}" for j in JOINTS[1:]]
    config = {
        "calib_model": "joint_offset", "param_name": names, "start_frame": "universe", "end_frame": "marker",
        "NbMarkers": 1, "actJoint_idx": [model.getJointId(j) for j in JOINTS],
        "measurability": [True, True, True, False, False, False], "calibration_index": 3,
        "NbSample": len(q), "non_geom": False,
    }
    measured = points.T.flatten("C")

    calls = [0]

    def residuals(var):
        calls[0] += 1
        return calc_updated_fkm(model, data, var, q, config) - measured

    start = time.perf_counter()
    result = least_squares(residuals, np.zeros(len(names)), method="lm", max_nfev=1000)
    solve_calls = calls[0]
    solve_time = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(5):
        residuals(np.zeros(len(names)))
    evaluation = (time.perf_counter() - start) / 5
    values = {k: float(v) / unit_scale(k) for k, v in zip(KEYS, result.x)}
    return values, solve_time, evaluation, solve_calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="solves timed per solver (default %(default)s)")
    parser.add_argument("--poses", type=int, default=50, help="tracker poses (default %(default)s)")
    args = parser.parse_args()
    urdf = ur5_urdf()
    q, points = simulate(urdf, args.poses, seed=0)
    runs = [ours(urdf, q, points) for _ in range(args.repeat)]
    mine = runs[0][0]
    my_solve = statistics.median(r[1] for r in runs)
    my_eval = statistics.median(r[2] for r in runs)
    print(f"UR5 tracker problem: {args.poses} poses, {len(KEYS)} parameters (base + 5 offsets), noise {NOISE * 1e3} mm")
    print(f"delta-pin: solve {my_solve * 1e3:.1f} ms (median of {args.repeat}), {runs[0][3]} evaluations; "
          f"one residual+Jacobian evaluation {my_eval * 1e3:.2f} ms (solve / evaluation {my_solve / my_eval:.1f})")
    try:
        import figaroh  # noqa: F401
    except ImportError:
        print("FIGAROH not installed (pip install figaroh==1.0.2): no comparison")
        return
    runs = [solve_figaroh(urdf, q, points) for _ in range(args.repeat)]
    theirs = runs[0][0]
    their_solve = statistics.median(r[1] for r in runs)
    their_eval = statistics.median(r[2] for r in runs)
    print(f"FIGAROH 1.0.2: solve {their_solve * 1e3:.1f} ms (median of {args.repeat}), {runs[0][3]} residual evaluations "
          f"(the Jacobian by finite differences); one residual evaluation {their_eval * 1e3:.2f} ms")
    print(f"speed-up: FIGAROH solve / delta-pin solve = {their_solve / my_solve:.2f}x")
    difference = max(abs(mine[k] - theirs[k]) for k in KEYS)
    error = max(abs(mine[k] - TRUTH[k]) for k in KEYS)
    print(f"largest difference between the two estimates: {difference:.3g} (mm or deg); "
          f"largest error of delta-pin against the truth: {error:.3g} (mm or deg)")
    for key in KEYS:
        print(f"  {key:<30} truth {TRUTH[key]:+.4f}  delta-pin {mine[key]:+.6f}  FIGAROH {theirs[key]:+.6f}")


if __name__ == "__main__":
    main()
