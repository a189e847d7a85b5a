"""Simulated measurements of an xArm 7 (example-robot-data) with known errors, four instrument set-ups.

Writes, beside this script: ``xarm7.urdf`` (a copy of example-robot-data's, from UFACTORY's
xarm_ros2, BSD-3-Clause), ``truth.json`` (the errors put in) and one data file per instrument:

- ``mocap.csv``: a motion-capture marker glued somewhere on the flange, read in the
  motion-capture system's frame (``marker.toml``);
- ``tracker_a.csv``, ``tracker_b.csv``: two laser trackers of unknown placement reading one
  retro-reflector on the flange at the same poses (``two_trackers.toml``);
- ``hand_eye.csv``: a camera on the flange reading the pose of a board fixed in the cell
  (``hand_eye.toml``);
- ``head_camera.csv``: a camera on the upper arm (``link2``) reading the pose of a marker on the
  hand (``head_camera.toml``).

The readings are computed with plain Pinocchio, not with delta-pin: the true arm is the URDF with
its joint readings offset (``true = recorded + offset``), and every frame the URDF lacks is
composed by hand at its nominal placement followed by its error, a translation then a rotation
``Rz Ry Rx``, both in the parent's frame, as the parameter keys define them. The base keys are the
robot's base in the motion-capture system's frame: the marker is the only instrument read in the
world. The trackers and the board are placed relative to the robot's base, the world of the
projects that do not identify the base (with an instrument of unknown placement fixed to the
world, the base is a gauge). The gauges' offsets (the first and the last joint) are 0: any other
value would be absorbed into an instrument's placement. The cameras only read poses at which
they see their target: rows are drawn until the target is in the field of view, at a working
distance, and faces the camera.

    python generate_data.py [--seed N]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
URDF = Path("example-robot-data/robots/xarm_description/urdf/xarm7.urdf")
JOINTS = tuple(f"joint{k}" for k in range(1, 8))
#: True joint offsets [deg]; joints 1 and 7 are the gauges of these set-ups.
OFFSETS_DEG = {"joint1": 0.0, "joint2": 0.21, "joint3": -0.17, "joint4": 0.3, "joint5": -0.25,
               "joint6": 0.15, "joint7": 0.0}
#: The robot's base in the motion-capture system's frame: [mm] then [deg] (``Rz Ry Rx``).
BASE_ERROR = ((4.0, -3.0, 2.5), (0.4, -0.3, 0.8))
#: Frames the URDF lacks, as the projects declare them: ``name: (parent, position_mm, rpy_deg)``,
#: parents first.
FRAMES = {
    "marker": ("link_eef", (0.0, 0.0, 50.0), (0.0, 0.0, 0.0)),
    "smr": ("link_eef", (40.0, 0.0, 80.0), (0.0, 0.0, 0.0)),
    "tracker_a": ("world", (2000.0, 0.0, 500.0), (0.0, 0.0, 180.0)),
    "tracker_b": ("world", (0.0, 2000.0, 500.0), (0.0, 0.0, -90.0)),
    "camera": ("link_eef", (60.0, 0.0, 40.0), (0.0, 0.0, 90.0)),
    "board": ("world", (500.0, 0.0, 0.0), (180.0, 0.0, 0.0)),
    "head_camera": ("link2", (100.0, -100.0, 100.0), (105.0, 0.0, 0.0)),
    "hand_marker": ("link_eef", (0.0, 50.0, 30.0), (-90.0, 0.0, 0.0)),
}
#: Each frame's placement error in its parent: [mm] then [deg]. The marker sits 100 mm from where
#: its project says; the orientation of a frame only read as a point does not matter.
FRAME_ERRORS = {
    "marker": ((64.0, -48.0, 60.0), (0.0, 0.0, 0.0)),
    "smr": ((1.0, -2.0, 1.5), (0.0, 0.0, 0.0)),
    "tracker_a": ((25.0, -15.0, 10.0), (0.8, -0.5, 2.0)),
    "tracker_b": ((-12.0, 30.0, -8.0), (-0.6, 0.9, -1.5)),
    "camera": ((3.0, -4.0, 6.0), (1.5, -2.0, 3.0)),
    "board": ((20.0, -35.0, 8.0), (2.0, 1.0, -4.0)),
    "head_camera": ((2.0, 3.0, -4.0), (1.0, -1.5, 2.0)),
    "hand_marker": ((1.0, -1.5, 2.0), (2.0, -1.0, 3.0)),
}
#: Standard deviation of one reading: per coordinate [mm], per rotation component [deg].
NOISE = {"mocap_mm": 0.1, "tracker_a_mm": 0.02, "tracker_b_mm": 0.05, "hand_eye_mm": 0.2, "hand_eye_deg": 0.05,
         "head_camera_mm": 0.2, "head_camera_deg": 0.05}
#: Joint readings drawn for the arms moving freely [rad], inside the xArm's limits.
LOW = np.array([-2.5, -1.5, -2.5, -0.2, -2.5, -1.4, -2.5])
HIGH = np.array([2.5, 1.5, 2.5, 3.0, 2.5, 2.2, 2.5])
#: The hand-eye poses: around the flange 280 mm above the board, pointing down [rad].
HAND_EYE_CENTRE = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.9, 0.0])


def xarm_urdf() -> Path:
    """The xArm 7 URDF of the installed example-robot-data."""
    candidates = [Path(folder) / "cmeel.prefix" / "share" for folder in sys.path if folder]
    candidates.append(Path(pin.__file__).resolve().parents[4] / "share")
    for share in candidates:
        if (share / URDF).is_file():
            return share / URDF
    raise SystemExit("example-robot-data is not installed: pip install example-robot-data")


def rotation(rpy_deg) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` of angles in [deg]."""
    return pin.rpy.rpyToMatrix(*np.radians(np.asarray(rpy_deg, dtype=float)))


def with_error(position_mm, rpy_deg, d_mm, r_deg) -> pin.SE3:
    """A nominal placement in the parent followed by an error in the parent's frame: the origin
    moved by ``d``, the axes turned by ``Rz Ry Rx`` of ``r`` about the parent's axes."""
    return pin.SE3(rotation(r_deg) @ rotation(rpy_deg), (np.asarray(position_mm) + np.asarray(d_mm)) * 1e-3)


def error_keys(name: str, error) -> dict[str, float]:
    """The six placement keys ``<name>_px_mm`` ... ``<name>_rz_deg`` of an error."""
    d, r = error
    return {**{f"{name}_p{a}_mm": float(v) for a, v in zip("xyz", d)},
            **{f"{name}_r{a}_deg": float(v) for a, v in zip("xyz", r)}}


def truth() -> dict[str, float]:
    """Every error put in, by parameter key (mm, deg)."""
    out = {f"d_{a}_mm": v for a, v in zip("xyz", BASE_ERROR[0])}
    out.update({f"delta_{a}_deg": v for a, v in zip("xyz", BASE_ERROR[1])})
    out.update({f"{j}_off_deg": v for j, v in OFFSETS_DEG.items()})
    for name, error in FRAME_ERRORS.items():
        out.update(error_keys(name, error))
    return out


class TrueXArm:
    """The xArm with its true offsets and frames, in plain Pinocchio.

    Args:
        urdf: The xArm URDF.
        offsets_deg: True joint offsets [deg] (default: :data:`OFFSETS_DEG`).
        frame_errors: True frame errors (default: :data:`FRAME_ERRORS`).
    """

    def __init__(self, urdf: Path, offsets_deg: Mapping[str, float] | None = None,
                 frame_errors: Mapping[str, tuple] | None = None) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        offsets = OFFSETS_DEG if offsets_deg is None else offsets_deg
        self.offsets = np.radians([offsets.get(j, 0.0) for j in JOINTS])
        errors = FRAME_ERRORS if frame_errors is None else frame_errors
        self.frames = {name: (parent, with_error(position, rpy, *errors[name]))
                       for name, (parent, position, rpy) in FRAMES.items()}

    def placements(self, recorded: np.ndarray) -> dict[str, pin.SE3]:
        """Every frame's placement relative to the robot's base at joint readings [rad]."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(recorded) + self.offsets)
        out = {"world": pin.SE3.Identity()}
        for name, (parent, placement) in self.frames.items():
            above = out[parent] if parent in out else self.data.oMf[self.model.getFrameId(parent)]
            out[name] = above * placement
        return out

    def seen(self, recorded: np.ndarray, frame: str, observer: str) -> pin.SE3:
        """The placement of ``frame`` in ``observer``'s frame."""
        p = self.placements(recorded)
        return p[observer].actInv(p[frame])


def mocap_base() -> pin.SE3:
    """The robot's base in the motion-capture system's frame."""
    return with_error((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), *BASE_ERROR)


def noisy_point(point: np.ndarray, noise_mm: float, rng: np.random.Generator) -> np.ndarray:
    """A point [m] as an instrument reads it [mm]."""
    return point * 1e3 + rng.normal(0.0, noise_mm, 3)


def noisy_pose(placement: pin.SE3, noise_mm: float, noise_deg: float, rng: np.random.Generator) -> np.ndarray:
    """A placement as a camera reads it: ``x y z`` [mm], then roll, pitch, yaw [deg] of ``R exp3(w)``."""
    turned = placement.rotation @ pin.exp3(rng.normal(0.0, math.radians(noise_deg), 3))
    return np.concatenate([noisy_point(placement.translation, noise_mm, rng), np.degrees(pin.rpy.matrixToRpy(turned))])


def sees(view: pin.SE3, distance_m: tuple[float, float], cone_deg: float, facing_deg: float) -> bool:
    """Whether a camera sees a target at ``view`` (the target in the camera's frame, z the optical
    axis): within ``cone_deg`` of the axis, at a distance in ``distance_m``, its z axis within
    ``facing_deg`` of the line of sight (a board's z points away from the camera)."""
    position = view.translation
    distance = float(np.linalg.norm(position))
    if not distance_m[0] <= distance <= distance_m[1]:
        return False
    off_axis = math.degrees(math.acos(position[2] / distance))
    facing = math.degrees(math.acos(np.clip(view.rotation[:, 2] @ position / distance, -1.0, 1.0)))
    return off_axis <= cone_deg and facing <= facing_deg


def hand_eye_rows(arm: TrueXArm, count: int, rng: np.random.Generator) -> np.ndarray:
    """Joint readings [rad] at which the flange camera sees the board: 0.2-0.6 m away, within
    30 deg of the axis, the board at most 45 deg from facing the camera."""
    rows = []
    while len(rows) < count:
        q = HAND_EYE_CENTRE + rng.normal(0.0, 0.35, 7)
        if np.all((LOW <= q) & (q <= HIGH)) and sees(arm.seen(q, "board", "camera"), (0.2, 0.6), 30.0, 45.0):
            rows.append(q)
    return np.array(rows)


def head_camera_rows(arm: TrueXArm, count: int, rng: np.random.Generator) -> np.ndarray:
    """Joint readings [rad] at which the camera on ``link2`` sees the hand's marker: 0.15-0.8 m
    away, within 35 deg of the axis, the marker facing it within 60 deg (its z towards the camera)."""
    rows = []
    while len(rows) < count:
        q = rng.uniform(LOW, HIGH)
        view = arm.seen(q, "hand_marker", "head_camera")
        facing_camera = pin.SE3(view.rotation @ rotation((180.0, 0.0, 0.0)), view.translation)
        if sees(facing_camera, (0.15, 0.8), 35.0, 60.0):
            rows.append(q)
    return np.array(rows)


def write_csv(path: Path, header: list[str], rows: list) -> None:
    lines = [",".join(header)] + [",".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="seed of the poses and the noise (default %(default)s)")
    parser.add_argument("--out", default=str(HERE), help="folder to write (default: beside this script)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    urdf = xarm_urdf()
    shutil.copyfile(urdf, out / "xarm7.urdf")
    arm = TrueXArm(urdf)
    joints = [f"{j}_deg" for j in JOINTS]
    point_columns = [*joints, "x_mm", "y_mm", "z_mm"]
    pose_columns = [*point_columns, "roll_deg", "pitch_deg", "yaw_deg"]
    # one stream per file: changing one set-up leaves the others' data as they were
    rng = {name: np.random.default_rng([args.seed, k]) for k, name in enumerate(
        ("marker", "trackers", "hand_eye", "head_camera"))}

    base = mocap_base()
    rows = rng["marker"].uniform(LOW, HIGH, (60, 7))
    marker = [[*np.degrees(q), *noisy_point((base * arm.placements(q)["marker"]).translation, NOISE["mocap_mm"],
                                            rng["marker"])] for q in rows]
    write_csv(out / "mocap.csv", point_columns, marker)

    rows = rng["trackers"].uniform(LOW, HIGH, (50, 7))
    for tracker in ("tracker_a", "tracker_b"):
        readings = [[*np.degrees(q), *noisy_point(arm.seen(q, "smr", tracker).translation, NOISE[f"{tracker}_mm"],
                                                  rng["trackers"])] for q in rows]
        write_csv(out / f"{tracker}.csv", point_columns, readings)

    for name, frame, observer, draw, count in (("hand_eye", "board", "camera", hand_eye_rows, 30),
                                               ("head_camera", "hand_marker", "head_camera", head_camera_rows, 50)):
        readings = [[*np.degrees(q), *noisy_pose(arm.seen(q, frame, observer), NOISE[f"{name}_mm"],
                                                 NOISE[f"{name}_deg"], rng[name])]
                    for q in draw(arm, count, rng[name])]
        write_csv(out / f"{name}.csv", pose_columns, readings)

    (out / "truth.json").write_text(json.dumps(truth(), indent=2) + "\n")
    print(f"wrote xarm7.urdf, mocap.csv, tracker_a.csv, tracker_b.csv, hand_eye.csv, head_camera.csv, truth.json "
          f"to {out}")


if __name__ == "__main__":
    main()
