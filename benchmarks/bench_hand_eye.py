"""The hand-eye problem on an xArm 7: delta-pin against OpenCV's ``cv2.calibrateHandEye``.

A camera on the flange reads the pose of a board lying in the cell (eye-in-hand), at poses drawn
by ``examples/xarm7/generate_data.py`` (plain Pinocchio: the camera sees the board, 0.2-0.6 m
away), with its noise (0.2 mm per coordinate, 0.05 deg per rotation component). Two arms: one
whose joints 2 to 6 are offset by 0.15-0.3 deg, one without offsets.

OpenCV takes the flange poses as given: here from the nominal forward kinematics at the recorded
joint readings, all it can know about the arm. ``calibrateHandEye(R_gripper2base, t_gripper2base,
R_target2cam, t_target2cam, method)`` returns ``R_cam2gripper, t_cam2gripper``, the camera's
placement in the flange frame; every method is run (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS).
delta-pin fits the readings themselves (``pose`` readings of the frame ``board`` with
``observer = "camera"``), the camera's and the board's placements with the offsets of joints 2 to
6 (joints 1 and 7 are gauges of this set-up: held at 0, their true value here), and, beside it,
the placements alone (OpenCV's model). Printed: each method's camera position error [mm] and
rotation error [deg] against the true camera, and delta-pin's largest offset error [deg].
OpenCV is a benchmark-only comparison (``pip install opencv-python-headless``, or the ``bench``
extra); it is never imported by delta-pin itself.

    python benchmarks/bench_hand_eye.py [--seed 1] [--poses 30]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import pinocchio as pin

from delta_pin import to_si
from identification.project import load_project

ROOT = Path(__file__).resolve().parents[1]
GENERATOR = ROOT / "examples" / "xarm7" / "generate_data.py"
METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
FREE_JOINTS = tuple(f"joint{k}" for k in range(2, 7))


def opencv() -> ModuleType:
    """OpenCV, imported on demand."""
    try:
        import cv2
    except ImportError as err:
        raise SystemExit("this benchmark compares with OpenCV: pip install opencv-python-headless "
                         "(or pip install \".[bench]\")") from err
    return cv2


def generator() -> ModuleType:
    """The examples' simulator (``examples/xarm7/generate_data.py``)."""
    spec = importlib.util.spec_from_file_location("xarm7_generate_data", GENERATOR)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def placement_error(estimate: pin.SE3, truth: pin.SE3) -> tuple[float, float]:
    """Position error [mm] and rotation angle [deg] of an estimate."""
    return (float(np.linalg.norm(estimate.translation - truth.translation)) * 1e3,
            math.degrees(float(np.linalg.norm(pin.log3(estimate.rotation.T @ truth.rotation)))))


def solve_opencv(cv2: ModuleType, urdf: Path, rows: np.ndarray,
                 readings: np.ndarray) -> dict[str, tuple[pin.SE3, float]]:
    """Every OpenCV method's camera placement in the flange frame, and its time [s]; the flange
    poses from the nominal model at the recorded readings."""
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    gripper_r, gripper_t, target_r, target_t = [], [], [], []
    for q, reading in zip(rows, readings):
        pin.framesForwardKinematics(model, data, q)
        flange = data.oMf[model.getFrameId("link_eef")]
        gripper_r.append(flange.rotation.copy())
        gripper_t.append(flange.translation.reshape(3, 1).copy())
        target_r.append(pin.rpy.rpyToMatrix(*np.radians(reading[3:])))
        target_t.append((reading[:3] * 1e-3).reshape(3, 1))
    out = {}
    for method in METHODS:
        start = time.perf_counter()
        rotation, translation = cv2.calibrateHandEye(gripper_r, gripper_t, target_r, target_t,
                                                     method=getattr(cv2, f"CALIB_HAND_EYE_{method}"))
        out[f"OpenCV {method}"] = (pin.SE3(np.asarray(rotation), np.asarray(translation).reshape(3)),
                                   time.perf_counter() - start)
    return out


def project_text(gen: ModuleType, urdf: Path, identify: list[str], known: dict[str, float]) -> str:
    """The hand-eye project (as ``examples/xarm7/hand_eye.toml``), with its own keys."""
    frames = []
    for name in ("camera", "board"):
        parent, position, rpy = gen.FRAMES[name]
        frames.append(f'[[frames]]\nname = "{name}"\nparent = "{parent}"\nposition_mm = {list(position)}\n'
                      f"rpy_deg = {list(rpy)}\n")
    held = ", ".join(f"{k} = {v!r}" for k, v in known.items())
    return (f'[robot]\nmodel = "{urdf}"\n\n' + "\n".join(frames)
            + f"\n[parameters]\nidentify = {identify!r}\nknown = {{ {held} }}\n\n"
            + '[[measurements]]\nname = "hand_eye"\ntype = "pose"\nframe = "board"\nobserver = "camera"\n'
            + f'data = "hand_eye.csv"\nnoise_mm = {gen.NOISE["hand_eye_mm"]}\n'
            + f'noise_deg = {gen.NOISE["hand_eye_deg"]}\n')


def solve_delta_pin(gen: ModuleType, urdf: Path, rows: np.ndarray, readings: np.ndarray,
                    folder: Path) -> dict[str, tuple[pin.SE3, dict[str, float], float]]:
    """delta-pin's camera placement in the flange frame, its offsets [deg] and its time [s]:
    with the offsets of joints 2 to 6, and the placements alone."""
    columns = [f"{j}_deg" for j in gen.JOINTS] + ["x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg"]
    gen.write_csv(folder / "hand_eye.csv", columns, [[*np.degrees(q), *r] for q, r in zip(rows, readings)])
    runs = {
        "delta-pin, offsets + placements": ([*(f"{j}_off_deg" for j in FREE_JOINTS), "frames"],
                                            {"joint1_off_deg": 0.0, "joint7_off_deg": 0.0}),
        "delta-pin, placements only": (["frames"], {f"{j}_off_deg": 0.0 for j in gen.JOINTS}),
    }
    out = {}
    for label, (identify, known) in runs.items():
        path = folder / "hand_eye.toml"
        path.write_text(project_text(gen, urdf, identify, known))
        project = load_project(path)
        start = time.perf_counter()
        solution = project.problem().solve()
        elapsed = time.perf_counter() - start
        kinematics = project.kinematics()
        kinematics.set_parameters(to_si(solution.parameters))
        kinematics.solve(rows[0])
        camera = kinematics.frame_placement("link_eef").actInv(kinematics.frame_placement("camera"))
        offsets = {j: solution.parameters.get(f"{j}_off_deg", 0.0) for j in FREE_JOINTS}
        out[label] = (camera, offsets, elapsed)
    return out


def trial(cv2: ModuleType, gen: ModuleType, urdf: Path, offsets_deg: dict[str, float], poses: int,
          seed: int) -> dict[str, tuple[float, float, float | None, float]]:
    """One draw of poses and noise: ``{method: (position error mm, rotation error deg, largest
    offset error deg or None, time s)}``."""
    arm = gen.TrueXArm(urdf, offsets_deg=offsets_deg)
    rng = np.random.default_rng([seed, 2])  # the stream generate_data.py draws hand_eye.csv from
    rows = gen.hand_eye_rows(arm, poses, rng)
    readings = np.array([gen.noisy_pose(arm.seen(q, "board", "camera"), gen.NOISE["hand_eye_mm"],
                                        gen.NOISE["hand_eye_deg"], rng) for q in rows])
    truth = arm.frames["camera"][1]
    out = {}
    for label, (camera, elapsed) in solve_opencv(cv2, urdf, rows, readings).items():
        out[label] = (*placement_error(camera, truth), None, elapsed)
    with tempfile.TemporaryDirectory() as folder:
        ours = solve_delta_pin(gen, urdf, rows, readings, Path(folder))
    for label, (camera, offsets, elapsed) in ours.items():
        offset_error = max(abs(offsets[j] - offsets_deg.get(j, 0.0)) for j in FREE_JOINTS)
        out[label] = (*placement_error(camera, truth), offset_error, elapsed)
    return out


def run(cv2: ModuleType, gen: ModuleType, urdf: Path, offsets_deg: dict[str, float], poses: int, seed: int,
        trials: int) -> bool:
    """One arm over ``trials`` draws: print the table of rms errors; whether delta-pin's camera
    errors (with the offsets) are at most the best OpenCV method's."""
    results = [trial(cv2, gen, urdf, offsets_deg, poses, seed + k) for k in range(trials)]
    labels = list(results[0])
    rms = {label: [math.sqrt(statistics.fmean(r[label][i] ** 2 for r in results)) for i in (0, 1)]
           for label in labels}
    described = ", ".join(f"{j} {offsets_deg.get(j, 0.0):+.2f}" for j in FREE_JOINTS)
    draws = f"seed {seed}" if trials == 1 else f"rms over {trials} draws, seeds {seed}-{seed + trials - 1}"
    print(f"\n{poses} poses, {draws}, camera noise {gen.NOISE['hand_eye_mm']} mm / {gen.NOISE['hand_eye_deg']} deg; "
          f"true offsets (deg): {described}")
    print(f"{'method':<34}{'camera position mm':>20}{'camera rotation deg':>21}{'offsets max error deg':>23}"
          f"{'time ms':>10}")
    for label in labels:
        offsets = [r[label][2] for r in results]
        held = "(held 0)" if "placements only" in label else ""
        shown = "-" if offsets[0] is None else f"{math.sqrt(statistics.fmean(e ** 2 for e in offsets)):.4f} {held}"
        elapsed = statistics.median(r[label][3] for r in results)
        print(f"{label:<34}{rms[label][0]:>20.4f}{rms[label][1]:>21.4f}{shown.strip():>23}{elapsed * 1e3:>10.1f}")
    theirs = [label for label in labels if label.startswith("OpenCV")]
    best_position = min(theirs, key=lambda k: rms[k][0])
    best_rotation = min(theirs, key=lambda k: rms[k][1])
    verdicts = {}
    for label in ("delta-pin, offsets + placements", "delta-pin, placements only"):
        mine = rms[label]
        verdicts[label] = mine[0] <= rms[best_position][0] and mine[1] <= rms[best_rotation][1]
        print(f"{label}: camera error at most the best OpenCV method's: {'yes' if verdicts[label] else 'no'} "
              f"(position {mine[0]:.4f} vs {rms[best_position][0]:.4f} mm, {best_position}; "
              f"rotation {mine[1]:.4f} vs {rms[best_rotation][1]:.4f} deg, {best_rotation})")
    return verdicts["delta-pin, offsets + placements"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="seed of the poses and the noise (default %(default)s)")
    parser.add_argument("--poses", type=int, default=30, help="camera poses (default %(default)s)")
    parser.add_argument("--trials", type=int, default=20,
                        help="draws of poses and noise, seeds SEED, SEED+1, ... (default %(default)s)")
    args = parser.parse_args()
    cv2 = opencv()
    gen = generator()
    urdf = gen.xarm_urdf()
    print(f"hand-eye on the xArm 7: OpenCV {cv2.__version__} (flange poses from the nominal model) against delta-pin")
    with_offsets = run(cv2, gen, urdf, gen.OFFSETS_DEG, args.poses, args.seed, args.trials)
    run(cv2, gen, urdf, {}, args.poses, args.seed, args.trials)
    return 0 if with_offsets else 1


if __name__ == "__main__":
    raise SystemExit(main())
