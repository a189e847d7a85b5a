"""delta-pin and FIGAROH side by side on the same problems, in one run (prints; asserts nothing).

Two problems, their data simulated here:

* **UR5, offsets and base from a tracker**: 50 poses, a retro-reflector 50 mm off the tool axis,
  0.01 mm noise, the six base keys and the offsets of the five joints after the shoulder pan
  (``bench_generic.py``'s problem). The two tools' estimates are the same keys: their largest
  difference is printed.
* **UR10, full geometric model**: 80 marker poses of a UR10 whose every joint placement is off
  (``bench_threads.py``'s data). delta-pin identifies ``base``, ``offsets`` and ``geometry`` (48
  keys) with ``--drop-unobservable``; FIGAROH its ``full_params`` model with the base (42
  parameters), the identifiable ones chosen by its own ``select_identifiable_parameters``. The two
  parametrisations differ (FIGAROH perturbs a joint placement in the joint's frame with a rotation
  vector, delta-pin in the parent's axes with roll-pitch-yaw), so the estimates are compared where
  both models say the same thing: the marker positions each fitted model predicts, at the 80 poses
  and at 500 others.

For each: the in-process solve (median of ``--repeat``, the two tools' solves interleaved;
delta-pin's ``CalibrationProblem.solve``, which also runs the observability analysis at the start
and at the solution and the absorption analysis; FIGAROH's
``scipy.optimize.least_squares(method="lm")`` on ``calc_updated_fkm`` with finite differences, as
its ``BaseCalibration.solve_optimisation`` does, the parameter selection timed apart), and the whole
process's CPU time (user + system, ``getrusage`` of the children;
median of ``--processes`` fresh processes each): ``delta-calib calibrate`` on a project written
here, against a script that imports FIGAROH, reads the same CSV, selects (UR10) and solves. The
processes run in the default environment: no ``OPENBLAS_NUM_THREADS`` or the like is set. Both
tools run from compiled bytecode, as a user's installed packages do (pip compiles them; a first run
writes it otherwise): the bytecode goes to a temporary ``PYTHONPYCACHEPREFIX``, written by one
untimed process of each command, and ``PYTHONDONTWRITEBYTECODE`` is cleared for the processes.

FIGAROH is a benchmark-only comparison, the ``bench`` extra (``pip install figaroh==1.0.2``);
without it the script prints delta-pin's figures alone.

    python benchmarks/bench_figaroh.py [--repeat 5] [--processes 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_generic import JOINTS, KEYS, MARKER, NOISE, ours, simulate, solve_figaroh, ur5_urdf  # noqa: E402
from bench_threads import MARKER as UR10_MARKER  # noqa: E402
from bench_threads import build, ur10_urdf  # noqa: E402

from delta_pin import ClosedChainKinematics, expand_keys, robot_parameters, unit_scale  # noqa: E402
from delta_pin.robots import load_robot  # noqa: E402
from identification.project.problem import CalibrationProblem  # noqa: E402

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def figaroh_available() -> bool:
    try:
        import figaroh  # noqa: F401
    except ImportError:
        return False
    return True


def default_environment(bytecode: str | None = None) -> dict[str, str]:
    """The environment without any BLAS thread variable: what a user who never set one has; with
    ``bytecode``, the processes' compiled modules go to that folder (and are written there)."""
    environment = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    if bytecode is not None:
        environment.pop("PYTHONDONTWRITEBYTECODE", None)
        environment["PYTHONPYCACHEPREFIX"] = bytecode
    return environment


# ----------------------------------------------------------------- UR10, full geometric model
def ur10_data(poses: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint readings (N, 6) and marker points (N, 3) of the perturbed UR10."""
    data = build(poses).data[0]
    return np.array(data.actuated), np.array(data.observed)


def ours_ur10(q: np.ndarray, points: np.ndarray):
    from identification.measurements import PointMeasurement
    from identification.project.measurement_files import MeasurementData

    robot = load_robot(ur10_urdf())
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    measurement = PointMeasurement("tracker", "tool0", UR10_MARKER, noise_mm=NOISE * 1e3)
    data = [MeasurementData(measurement, q, points, "tracker", tuple(range(len(q))))]
    problem = CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, keys, {}, {}, {})
    start = time.perf_counter()
    solution = problem.solve(drop_unobservable=True)
    return solution, time.perf_counter() - start


def predicted_ours(solution, q: np.ndarray) -> np.ndarray:
    """The marker where delta-pin's fitted UR10 puts it at readings ``q``, in [m]."""
    problem = solution.problem
    x = np.array([solution.fit.estimates[k] * unit_scale(k) for k in problem.keys])
    problem.kinematics.set_parameters(problem._robot_values(x))
    positions, rotations = problem.kinematics.frame_placements_many("tool0", q)
    return positions + rotations @ UR10_MARKER


def figaroh_ur10_model():
    model = pin.buildModelFromUrdf(str(ur10_urdf()))
    tool = model.getFrameId("tool0")
    model.addFrame(pin.Frame("marker", model.frames[tool].parentJoint, tool,
                             model.frames[tool].placement * pin.SE3(np.eye(3), UR10_MARKER), pin.FrameType.OP_FRAME))
    return model


def figaroh_ur10_config(model, names, samples: int) -> dict:
    return {
        "calib_model": "full_params", "param_name": list(names), "start_frame": "universe", "end_frame": "marker",
        "NbMarkers": 1, "actJoint_idx": [model.getJointId(j) for j in model.names[1:]],
        "measurability": [True, True, True, False, False, False], "calibration_index": 3, "NbSample": samples,
        "non_geom": False, "free_flyer": False,
    }


def solve_figaroh_ur10(q: np.ndarray, points: np.ndarray):
    """FIGAROH's full_params model with the base: its own selection, then Levenberg-Marquardt."""
    from figaroh.calibration.calibration_tools import (
        calc_updated_fkm,
        measurement_jacobian,
        select_identifiable_parameters,
    )
    from figaroh.calibration.parameter import BASE_TPL, FULL_PARAMTPL
    from scipy.optimize import least_squares

    model = figaroh_ur10_model()
    data = model.createData()
    names = [*BASE_TPL, *(f"{p}_{j}" for j in model.names[1:] for p in FULL_PARAMTPL)]
    start = time.perf_counter()
    config = figaroh_ur10_config(model, names, len(q))
    jacobian = measurement_jacobian(model, data, np.zeros(len(names)), q, config)
    kept, _ = select_identifiable_parameters(jacobian, names)
    selection = time.perf_counter() - start
    config = figaroh_ur10_config(model, kept, len(q))
    measured = points.T.flatten("C")
    start = time.perf_counter()
    result = least_squares(lambda var: calc_updated_fkm(model, data, var, q, config) - measured,
                           np.zeros(len(kept)), method="lm", max_nfev=2000)
    return (model, config, result.x), time.perf_counter() - start, selection, len(kept), int(result.nfev)


def predicted_figaroh(fitted, q: np.ndarray) -> np.ndarray:
    from figaroh.calibration.calibration_tools import calc_updated_fkm

    model, config, x = fitted
    flat = calc_updated_fkm(model, model.createData(), x, q, dict(config, NbSample=len(q)))
    return flat.reshape(3, len(q)).T


# ----------------------------------------------------------------- whole processes
def _csv(path: Path, joints, q: np.ndarray, points: np.ndarray) -> None:
    lines = [",".join([*(f"{j}_deg" for j in joints), "x_mm", "y_mm", "z_mm"])]
    lines += [",".join(repr(float(v)) for v in (*np.degrees(row), *(p * 1e3))) for row, p in zip(q, points)]
    path.write_text("\n".join(lines) + "\n")


def write_cases(folder: Path, ur5: tuple, ur10: tuple) -> dict[str, tuple[list[str], list[str]]]:
    """The two problems as a delta-pin project and as a FIGAROH script each; the command lines."""
    out = {}
    for name, urdf, marker, identify, (q, points), script in (
        ("UR5", ur5_urdf(), MARKER, json.dumps(list(KEYS)), ur5, _FIGAROH_UR5),
        ("UR10", ur10_urdf(), UR10_MARKER, '["base", "offsets", "geometry"]', ur10, _FIGAROH_UR10),
    ):
        case = folder / name
        case.mkdir()
        _csv(case / "tracker.csv", JOINTS, q, points)
        (case / "calibration.toml").write_text(textwrap.dedent(f"""\
            [robot]
            model = "{urdf}"

            [parameters]
            identify = {identify}

            [[measurements]]
            name = "tracker"
            type = "point"
            frame = "tool0"
            point_mm = {json.dumps([float(v) * 1e3 for v in marker])}
            data = "tracker.csv"
            noise_mm = {NOISE * 1e3}
            """))
        (case / "figaroh_fit.py").write_text(script.format(urdf=urdf, marker=list(map(float, marker)),
                                                           joints=list(JOINTS)))
        ours_command = [sys.executable, "-m", "identification.cli", "calibrate", str(case / "calibration.toml"),
                        "--drop-unobservable", "--quiet", "--json", str(case / "result.json")]
        theirs_command = [sys.executable, "-W", "ignore", str(case / "figaroh_fit.py"), str(case / "tracker.csv"),
                          str(case / "figaroh.json")]
        out[name] = (ours_command, theirs_command)
    return out


_FIGAROH_HEAD = '''import json, sys
import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares
from figaroh.calibration.calibration_tools import calc_updated_fkm, measurement_jacobian, select_identifiable_parameters
from figaroh.calibration.parameter import BASE_TPL, FULL_PARAMTPL

table = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)
q, measured = np.radians(table[:, :6]), table[:, 6:] * 1e-3
model = pin.buildModelFromUrdf("{urdf}")
tool = model.getFrameId("tool0")
model.addFrame(pin.Frame("marker", model.frames[tool].parentJoint, tool,
                         model.frames[tool].placement * pin.SE3(np.eye(3), np.array({marker})), pin.FrameType.OP_FRAME))
data = model.createData()
'''
_FIGAROH_TAIL = '''config = {{"calib_model": model_kind, "param_name": names, "start_frame": "universe", "end_frame": "marker",
          "NbMarkers": 1, "actJoint_idx": joints, "measurability": [True, True, True, False, False, False],
          "calibration_index": 3, "NbSample": len(q), "non_geom": False, "free_flyer": False}}
if select:
    kept, _ = select_identifiable_parameters(measurement_jacobian(model, data, np.zeros(len(names)), q, config), names)
    config["param_name"] = names = kept
target = measured.T.flatten("C")
result = least_squares(lambda var: calc_updated_fkm(model, data, var, q, config) - target, np.zeros(len(names)),
                       method="lm", max_nfev=2000)
json.dump(dict(zip(names, result.x.tolist())), open(sys.argv[2], "w"))
'''
_FIGAROH_UR5 = _FIGAROH_HEAD + '''axes = {{"shoulder_lift_joint": "RY", "elbow_joint": "RY", "wrist_1_joint": "RY", "wrist_2_joint": "RZ",
         "wrist_3_joint": "RY"}}
names = ["base_px", "base_py", "base_pz", "base_phix", "base_phiy", "base_phiz"]
names += [f"offset{{axes[j]}}_{{j}}" for j in {joints}[1:]]
joints, model_kind, select = [model.getJointId(j) for j in {joints}], "joint_offset", False
''' + _FIGAROH_TAIL
_FIGAROH_UR10 = _FIGAROH_HEAD + '''names = [*BASE_TPL, *(f"{{p}}_{{j}}" for j in model.names[1:] for p in FULL_PARAMTPL)]
joints, model_kind, select = [model.getJointId(j) for j in model.names[1:]], "full_params", True
''' + _FIGAROH_TAIL


def process_cpu(command: list[str], environment: dict[str, str]) -> float:
    """User + system CPU time of one fresh process running ``command``, in [s]."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(command, capture_output=True, text=True, env=environment, check=False)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command[:4])} failed: {done.stderr.strip()[-400:]}")
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


# ----------------------------------------------------------------- the run
def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} CPUs ({model}), {platform.python_implementation()} {platform.python_version()}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="in-process solves per tool, median (default %(default)s)")
    parser.add_argument("--processes", type=int, default=3, help="fresh processes per tool, median (default %(default)s)")
    args = parser.parse_args()
    threads = {k: os.environ[k] for k in THREAD_VARIABLES if k in os.environ}
    print(f"{machine()}; load average {os.getloadavg()[0]:.2f}; {time.strftime('%Y-%m-%d')}; "
          f"BLAS thread variables in the processes: none (here: {threads or 'none'})")
    have = figaroh_available()
    if not have:
        print("FIGAROH not installed (pip install figaroh==1.0.2, or the bench extra): delta-pin's figures alone")

    q5, p5 = simulate(ur5_urdf(), 50, seed=0)
    q10, p10 = ur10_data(80)
    ratios = {}

    # UR5: the same keys on both sides; the two tools' solves interleaved, so that the machine's
    # load hits both alike
    mine, theirs = [], []
    for _ in range(args.repeat):
        mine.append(ours(ur5_urdf(), q5, p5))
        if have:
            theirs.append(solve_figaroh(ur5_urdf(), q5, p5))
    my_solve = statistics.median(r[1] for r in mine)
    print(f"UR5, base + 5 offsets, 50 poses: delta-pin solve {my_solve * 1e3:.1f} ms ({mine[0][3]} evaluations)")
    if have:
        their_solve = statistics.median(r[1] for r in theirs)
        difference = max(abs(mine[0][0][k] - theirs[0][0][k]) for k in KEYS)
        print(f"  FIGAROH solve {their_solve * 1e3:.1f} ms ({theirs[0][3]} residual evaluations): "
              f"in-process ratio {their_solve / my_solve:.1f}x; estimates differ by at most {difference:.2g} (mm or deg)")
        ratios["UR5"] = {"solve": their_solve / my_solve}

    # UR10: the full geometric models, compared by their predictions
    fresh = np.random.default_rng(11).uniform(-np.pi, np.pi, (500, 6))
    mine10, theirs10 = [], []
    for _ in range(args.repeat):
        mine10.append(ours_ur10(q10, p10))
        if have:
            theirs10.append(solve_figaroh_ur10(q10, p10))
    my_solve10 = statistics.median(r[1] for r in mine10)
    solution = mine10[0][0]
    print(f"UR10, full geometric model, 80 poses: delta-pin solve {my_solve10 * 1e3:.1f} ms "
          f"({len(solution.problem.keys)} of {len(solution.problem.keys) + len(solution.dropped)} keys, "
          f"{solution.fit.evaluations} evaluations)")
    if have:
        their_solve10 = statistics.median(r[1] for r in theirs10)
        selection = statistics.median(r[2] for r in theirs10)
        fitted = theirs10[0][0]
        at_data = np.abs(predicted_ours(solution, q10) - predicted_figaroh(fitted, q10)).max() * 1e3
        elsewhere = np.abs(predicted_ours(solution, fresh) - predicted_figaroh(fitted, fresh)).max() * 1e3
        print(f"  FIGAROH solve {their_solve10 * 1e3:.1f} ms ({theirs10[0][3]} of 42 parameters, "
              f"{theirs10[0][4]} residual evaluations; its selection {selection * 1e3:.1f} ms more): in-process ratio "
              f"{their_solve10 / my_solve10:.1f}x ({(their_solve10 + selection) / my_solve10:.1f}x with the selection)")
        print(f"  predicted marker positions differ by at most {at_data:.2g} mm at the 80 poses, {elsewhere:.2g} mm at "
              f"500 others (noise {NOISE * 1e3} mm)")
        ratios["UR10"] = {"solve": their_solve10 / my_solve10}

    # whole processes, interleaved
    with tempfile.TemporaryDirectory() as folder:
        commands = write_cases(Path(folder), (q5, p5), (q10, p10))
        environment = default_environment(bytecode=str(Path(folder) / "bytecode"))
        for ours_command, theirs_command in commands.values():  # untimed: writes both tools' bytecode
            process_cpu(ours_command, environment)
            if have:
                process_cpu(theirs_command, environment)
        for name, (ours_command, theirs_command) in commands.items():
            cpu_ours, cpu_theirs = [], []
            for _ in range(args.processes):
                cpu_ours.append(process_cpu(ours_command, environment))
                if have:
                    cpu_theirs.append(process_cpu(theirs_command, environment))
            line = f"{name} whole process: delta-calib calibrate {statistics.median(cpu_ours):.2f} s CPU"
            if have:
                share = statistics.median(cpu_ours) / statistics.median(cpu_theirs)
                line += (f", the FIGAROH script {statistics.median(cpu_theirs):.2f} s: delta-pin takes {share:.2f} of "
                         f"FIGAROH's CPU")
                ratios[name]["cpu"] = share
            print(line)
    for name, figures in ratios.items():
        verdict = "ok" if figures["solve"] >= 10 and figures.get("cpu", math.inf) <= 1 / 3 else "short of the goal"
        print(f"{name}: in-process {figures['solve']:.1f}x (goal >= 10x), whole-process CPU share "
              f"{figures.get('cpu', math.nan):.2f} (goal <= 0.33): {verdict}")


if __name__ == "__main__":
    main()
