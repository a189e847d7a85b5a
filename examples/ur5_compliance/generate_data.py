"""Simulated pose readings of a UR5 (example-robot-data) that sags under its own weight and two payloads.

Writes, beside this script: ``ur5_robot.urdf`` (a copy of example-robot-data's, BSD-3-Clause),
``truth.json`` (the joint offsets and stiffnesses put in) and two data files of a camera or
motion-capture system reading ``tool0``'s pose: ``light.csv`` (0.5 kg at the flange) and
``heavy.csv`` (3 kg, its centre of mass off the axis), 40 poses each. The readings are computed with
plain Pinocchio, not with delta-pin: the true joint angle is the reading plus its offset minus
its compliance times the gravity torque the joint holds at that pose (``computeGeneralizedGravity``
with the URDF's inertias and the payload added to the last link).

    python generate_data.py [--seed N]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
OFFSETS_DEG = (0.0, 0.2, -0.3, 0.25, -0.15, 0.1)
#: deg per N m: a heavy arm's harmonic drives (the shoulder pan holds no gravity torque)
K_DEG_PER_NM = (0.0, 0.0015, 0.0025, 0.004, 0.004, 0.0)
PAYLOADS = {"light": (0.5, (0.0, 0.0, 30.0)), "heavy": (3.0, (50.0, 30.0, 80.0))}  # kg, mm in tool0
NOISE_MM, NOISE_DEG = 0.02, 0.002
POSES = 40


def ur5_urdf() -> Path:
    relative = Path("cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")
    for folder in map(Path, sys.path):
        if (folder / relative).is_file():
            return folder / relative
    raise SystemExit("example-robot-data is not installed: pip install example-robot-data")


def tool_poses(urdf: Path, q: np.ndarray, mass: float, com_mm) -> list[pin.SE3]:
    """tool0 at ``q + offset - k g(q)``, g with the payload added to tool0's link."""
    model = pin.buildModelFromUrdf(str(urdf))
    tool = model.getFrameId("tool0")
    frame = model.frames[tool]
    model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + pin.Inertia(
        mass, frame.placement.act(np.asarray(com_mm) * 1e-3), np.zeros((3, 3)))
    data = model.createData()
    out = []
    for row in q:
        g = pin.computeGeneralizedGravity(model, data, row)
        true = row + np.radians(OFFSETS_DEG) - np.radians(K_DEG_PER_NM) * g
        pin.framesForwardKinematics(model, data, true)
        out.append(pin.SE3(data.oMf[tool]))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="seed of the poses and the noise (default %(default)s)")
    parser.add_argument("--out", default=str(HERE), help="folder to write (default: beside this script)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    urdf = ur5_urdf()
    shutil.copyfile(urdf, out / "ur5_robot.urdf")
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    q[:, 1] = rng.uniform(-math.pi, 0.0, POSES)  # the upper arm above the shoulder
    header = [f"{j}_deg" for j in JOINTS] + ["x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg"]
    for name, (mass, com) in PAYLOADS.items():
        lines = [",".join(header)]
        for row, pose in zip(q, tool_poses(urdf, q, mass, com)):
            position = pose.translation * 1e3 + rng.normal(0.0, NOISE_MM, 3)
            rotation = pose.rotation @ pin.exp3(rng.normal(0.0, math.radians(NOISE_DEG), 3))
            values = [*np.degrees(row), *position, *np.degrees(pin.rpy.matrixToRpy(rotation))]
            lines.append(",".join(repr(float(v)) for v in values))
        (out / f"{name}.csv").write_text("\n".join(lines) + "\n")
    truth = {f"{j}_off_deg": v for j, v in zip(JOINTS, OFFSETS_DEG)}
    truth.update({f"{j}_k_deg_per_Nm": v for j, v in zip(JOINTS, K_DEG_PER_NM)})
    (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    print(f"wrote ur5_robot.urdf, light.csv, heavy.csv, truth.json to {out}")


if __name__ == "__main__":
    main()
