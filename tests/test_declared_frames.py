"""Frames the URDF lacks (``[[frames]]``) and instruments that report in a frame (``observer``).

On example-robot-data's xArm 7 (seven revolute joints), against references written here:

- a declared frame's world placement under its own and its parent's placement errors equals plain
  Pinocchio on the URDF with the frame composed by hand, the errors in the parent's frame;
- the problem's Jacobian through declared frames and observers (a tracker fixed to the world, a
  camera on the flange, a camera on a link) equals central finite differences of its residuals;
- simulated with plain Pinocchio, noise-free or at a stated noise: a marker started 100 mm off is
  recovered; two trackers of unknown placement seeing the same poses are both placed with the
  joint offsets; the hand-eye case (a camera on the flange seeing a board fixed in the world,
  ``pose`` readings) gives both placements and the joint offsets; a camera on a link seeing a
  marker on the hand gives the marker, the camera and the offsets between them;
- bad declarations are one-line errors naming the key.

The first joint's offset and the last's are gauges of these set-ups (a world-fixed instrument
turned about the first axis, a flange-mounted one about the last, read the same): the tests hold
them known, and check that the fit says so when they are left free.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import robots_share_path

XARM = "example-robot-data/robots/xarm_description/urdf/xarm7.urdf"
JOINTS = tuple(f"joint{k}" for k in range(1, 8))
#: True joint offsets (deg) of the simulated arm; the first and last are the set-ups' gauges.
OFFSETS_DEG = {"joint1": 0.0, "joint2": 0.21, "joint3": -0.17, "joint4": 0.3, "joint5": -0.25,
               "joint6": 0.15, "joint7": 0.0}


@pytest.fixture(scope="module")
def xarm() -> Path:
    share = robots_share_path()
    if share is None or not (share / XARM).is_file():
        from conftest import missing

        missing(f"{XARM} not found under cmeel.prefix/share (pip install example-robot-data)")
    return share / XARM


def _rpy(r) -> np.ndarray:
    return pin.rpy.rpyToMatrix(*map(float, r))


def _placement(position_mm, rpy_deg) -> pin.SE3:
    return pin.SE3(_rpy(np.radians(rpy_deg)), np.array(position_mm, dtype=float) * 1e-3)


def _with_error(nominal: pin.SE3, d_mm, r_deg) -> pin.SE3:
    """A placement in its parent followed by an error in the parent's frame: a translation, then
    a rotation ``Rz Ry Rx`` about the parent's axes at the frame's origin (written out here)."""
    return pin.SE3(_rpy(np.radians(r_deg)) @ nominal.rotation, nominal.translation + np.array(d_mm) * 1e-3)


class PlainArm:
    """The xArm with frames composed by hand on plain Pinocchio: the simulator of these tests.

    Args:
        urdf: The xArm URDF.
        frames: ``{name: (parent, SE3 in parent)}``, parents before children (``world`` allowed).
        offsets_deg: True joint offsets (true = recorded + offset).
    """

    def __init__(self, urdf: Path, frames: dict, offsets_deg: dict) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.frames = frames
        self.offsets = np.radians([offsets_deg.get(j, 0.0) for j in JOINTS])

    def placements(self, q_recorded: np.ndarray) -> dict[str, pin.SE3]:
        q = np.asarray(q_recorded) + self.offsets
        pin.framesForwardKinematics(self.model, self.data, q)
        out = {"world": pin.SE3.Identity()}
        for name, (parent, placement) in self.frames.items():
            above = out[parent] if parent in out else self.data.oMf[self.model.getFrameId(parent)]
            out[name] = above * placement
        return out

    def point(self, q, frame: str, observer: str = "world") -> np.ndarray:
        p = self.placements(q)
        return p[observer].actInv(p[frame]).translation * 1e3

    def pose(self, q, frame: str, observer: str) -> np.ndarray:
        p = self.placements(q)
        relative = p[observer].actInv(p[frame])
        return np.concatenate([relative.translation * 1e3, np.degrees(pin.rpy.matrixToRpy(relative.rotation))])


def _poses(count: int, seed: int) -> np.ndarray:
    """Joint readings (rad) spread over the arm's workspace, away from its limits."""
    rng = np.random.default_rng(seed)
    low = np.array([-2.5, -1.5, -2.5, -0.2, -2.5, -1.4, -2.5])
    high = np.array([2.5, 1.5, 2.5, 3.0, 2.5, 2.2, 2.5])
    return rng.uniform(low, high, (count, 7))


def _frames_toml(frames: dict[str, tuple[str, tuple, tuple]]) -> str:
    out = []
    for name, (parent, position_mm, rpy_deg) in frames.items():
        out.append(f'[[frames]]\nname = "{name}"\nparent = "{parent}"\n'
                   f"position_mm = {list(map(float, position_mm))}\nrpy_deg = {list(map(float, rpy_deg))}\n")
    return "\n".join(out)


_COLUMNS = {"point": ("x_mm", "y_mm", "z_mm"),
            "pose": ("x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg")}


def _project(folder: Path, urdf: Path, frames: dict, measurements: list[dict], identify: list[str],
             known: dict | None = None, extra: str = "") -> Path:
    """A project of the xArm: ``measurements`` are dicts with name, type, frame, observer, rows
    (readings, rad), values (file units), noise_mm (and noise_deg)."""
    folder.mkdir(parents=True, exist_ok=True)
    text = [f'[robot]\nmodel = "{urdf}"\n', _frames_toml(frames)]
    known_text = ", ".join(f"{k} = {v!r}" for k, v in (known or {}).items())
    text.append(f"[parameters]\nidentify = {identify!r}\nknown = {{ {known_text} }}\n{extra}\n")
    for m in measurements:
        csv = folder / f"{m['name']}.csv"
        header = [f"{j}_deg" for j in JOINTS] + list(_COLUMNS[m["type"]])
        lines = [",".join(header)]
        for q, v in zip(m["rows"], m["values"]):
            lines.append(",".join(repr(float(x)) for x in (*np.degrees(q), *v)))
        csv.write_text("\n".join(lines) + "\n")
        noise = "".join(f"{k} = {m[k]!r}\n" for k in ("noise_mm", "noise_deg") if k in m)
        observer = f'observer = "{m["observer"]}"\n' if m.get("observer") else ""
        text.append(f'[[measurements]]\nname = "{m["name"]}"\ntype = "{m["type"]}"\nframe = "{m["frame"]}"\n'
                    f'{observer}data = "{csv.name}"\n{noise}')
    path = folder / "calibration.toml"
    path.write_text("\n".join(text))
    return path


def _truth_frames(nominal: dict, errors: dict) -> dict:
    """``{name: (parent, true SE3 in parent)}`` from nominal declarations and their errors
    ``{name: (d_mm, r_deg)}``."""
    out = {}
    for name, (parent, position_mm, rpy_deg) in nominal.items():
        d, r = errors.get(name, ((0, 0, 0), (0, 0, 0)))
        out[name] = (parent, _with_error(_placement(position_mm, rpy_deg), d, r))
    return out


def _keys(name: str, errors: tuple) -> dict[str, float]:
    d, r = errors
    return {**{f"{name}_p{a}_mm": v for a, v in zip("xyz", d)}, **{f"{name}_r{a}_deg": v for a, v in zip("xyz", r)}}


# ------------------------------------------------------------------ the model itself
def test_declared_frame_follows_its_parent_as_plain_pinocchio_says(xarm):
    from delta_pin import ClosedChainKinematics, load_robot_file, robot_parameters, to_si
    from delta_pin.declared_frames import DeclaredFrame, with_declared_frames

    declared = {
        "marker": ("link_eef", (30.0, -20.0, 45.0), (10.0, -35.0, 120.0)),
        "tip": ("marker", (0.0, 15.0, 5.0), (0.0, 90.0, 0.0)),
        "tracker": ("world", (1500.0, 300.0, 800.0), (0.0, 0.0, 170.0)),
    }
    robot = with_declared_frames(load_robot_file(xarm), [
        DeclaredFrame(n, p, tuple(np.array(x) * 1e-3), tuple(np.radians(r))) for n, (p, x, r) in declared.items()
    ])
    errors = {"marker": ((1.5, -2.0, 3.0), (2.0, -1.0, 4.0)), "tip": ((-0.5, 0.7, 0.2), (-3.0, 2.0, 1.0)),
              "tracker": ((10.0, -5.0, 3.0), (0.5, -0.8, 2.0))}
    values = {k: v for name, e in errors.items() for k, v in _keys(name, e).items()}
    values.update({"link_eef_px_mm": 2.0, "link_eef_rz_deg": 3.0, "joint4_off_deg": 0.4})
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, list(values)))
    kinematics.set_parameters(to_si(values))
    q = _poses(1, 3)[0]
    # plain Pinocchio: the URDF without our frames, link_eef's error and the offset by hand
    plain = PlainArm(xarm, {}, {"joint4": 0.4})
    placements = plain.placements(q)
    eef = plain.data.oMf[plain.model.getFrameId("link_eef")]
    joint = plain.data.oMi[plain.model.frames[plain.model.getFrameId("link_eef")].parentJoint]
    eef_nominal = joint.actInv(eef)
    eef_true = joint * _with_error(eef_nominal, (2.0, 0, 0), (0, 0, 3.0))
    marker = eef_true * _with_error(_placement(*declared["marker"][1:]), *errors["marker"])
    tip = marker * _with_error(_placement(*declared["tip"][1:]), *errors["tip"])
    tracker = _with_error(_placement(*declared["tracker"][1:]), *errors["tracker"])
    assert placements  # the reference ran
    kinematics.solve(q)
    for name, expected in (("marker", marker), ("tip", tip), ("tracker", tracker)):
        got = kinematics.frame_placement(name)
        np.testing.assert_allclose(got.translation, expected.translation, atol=1e-12)
        np.testing.assert_allclose(got.rotation, expected.rotation, atol=1e-12)
    # the base moves the robot's frames, not one fixed to the world
    base = ClosedChainKinematics(robot, robot_parameters(robot, ["d_x_mm", "delta_z_deg"]))
    base.set_parameters(to_si({"d_x_mm": 5.0, "delta_z_deg": 1.0}))
    base.solve(q)
    np.testing.assert_allclose(base.frame_placement("tracker").translation,
                               _placement(*declared["tracker"][1:]).translation, atol=1e-15)


def test_jacobian_through_frames_and_observers_equals_finite_differences(xarm, tmp_path):
    from delta_pin import unit_scale
    from identification.project import load_project

    declared = {
        "marker": ("link_eef", (30.0, -20.0, 45.0), (10.0, -35.0, 120.0)),
        "tracker": ("world", (1500.0, 300.0, 800.0), (0.0, 0.0, 170.0)),
        "camera": ("link_eef", (50.0, 0.0, 80.0), (180.0, 0.0, 90.0)),
        "board": ("world", (600.0, 200.0, 0.0), (0.0, 0.0, 30.0)),
        "head": ("link2", (0.0, 100.0, 50.0), (-90.0, 0.0, 0.0)),
    }
    rows = _poses(4, 1)
    point = np.zeros((4, 3))
    pose = np.tile([100.0, -50.0, 400.0, 1.0, 2.0, 3.0], (4, 1))
    measurements = [
        {"name": "world_marker", "type": "point", "frame": "marker", "rows": rows, "values": point, "noise_mm": 0.1},
        {"name": "tracked", "type": "point", "frame": "marker", "observer": "tracker", "rows": rows,
         "values": point, "noise_mm": 0.2},
        {"name": "hand_eye", "type": "pose", "frame": "board", "observer": "camera", "rows": rows,
         "values": pose, "noise_mm": 0.3, "noise_deg": 0.05},
        {"name": "head_cam", "type": "pose", "frame": "marker", "observer": "head", "rows": rows,
         "values": pose, "noise_mm": 0.3, "noise_deg": 0.05},
        {"name": "link_cam", "type": "point", "frame": "marker", "observer": "link3", "rows": rows,
         "values": point, "noise_mm": 0.3},
    ]
    project = load_project(_project(tmp_path, xarm, declared, measurements,
                                    ["base", "offsets", "frames", "link_eef_px_mm", "link_eef_ry_deg"]))
    problem = project.problem()
    rng = np.random.default_rng(5)
    x = np.array([rng.normal(0.0, 2.0) * unit_scale(k) for k in problem.keys])
    _, jacobian = problem.evaluate(x)
    steps = np.array([1e-7 if k.endswith("_mm") else 1e-6 for k in problem.keys])
    numeric = np.empty_like(jacobian)
    for k, h in enumerate(steps):
        up, down = x.copy(), x.copy()
        up[k] += h
        down[k] -= h
        numeric[:, k] = (problem.evaluate(up)[0] - problem.evaluate(down)[0]) / (2 * h)
    scale = np.abs(jacobian).max()
    np.testing.assert_allclose(jacobian, numeric, atol=2e-6 * scale, rtol=0)
    # a frame fixed to the world seen from the world does not move with the robot's joints
    assert np.all(jacobian[3:6, [problem.keys.index(f"{j}_off_deg") for j in JOINTS]] != 0.0)


# ------------------------------------------------------------------ recovery, simulated by plain Pinocchio
def _simulate(plain: PlainArm, rows, frame, observer, kind, noise_mm, noise_deg=0.0, seed=0):
    rng = np.random.default_rng(seed)
    values = []
    for q in rows:
        if kind == "point":
            values.append(plain.point(q, frame, observer) + rng.normal(0.0, noise_mm, 3))
        else:
            exact = plain.pose(q, frame, observer)
            noisy = _rpy(np.radians(exact[3:])) @ pin.exp3(rng.normal(0.0, math.radians(noise_deg), 3)) \
                if noise_deg else _rpy(np.radians(exact[3:]))
            values.append(np.concatenate([exact[:3] + rng.normal(0.0, noise_mm, 3),
                                          np.degrees(pin.rpy.matrixToRpy(noisy))]))
    return np.array(values)


def _calibrate(path: Path, *args: str) -> dict:
    import json

    from identification.cli import main

    out = path.parent / "result.json"
    assert main(["calibrate", str(path), "--quiet", "--json", str(out), *args]) == 0
    return json.loads(out.read_text())


def _check(result: dict, truth: dict[str, float], sigmas: float = 4.5) -> None:
    """Every true value within ``sigmas`` standard deviations of its estimate."""
    for key, value in truth.items():
        estimate, std = result["parameters"][key], result["std"][key]
        assert std is not None and abs(estimate - value) <= sigmas * std + 1e-9, (key, estimate, value, std)


def test_marker_started_100_mm_off_is_recovered_to_its_noise(xarm, tmp_path):
    nominal = {"marker": ("link_eef", (40.0, 20.0, 60.0), (0.0, 0.0, 0.0))}
    errors = {"marker": ((100.0, -60.0, 45.0), (0.0, 0.0, 0.0))}  # the true marker 129 mm away
    plain = PlainArm(xarm, _truth_frames(nominal, errors), OFFSETS_DEG)
    rows = _poses(60, 2)
    values = _simulate(plain, rows, "marker", "world", "point", 0.05, seed=1)
    path = _project(tmp_path, xarm, nominal, [
        {"name": "mocap", "type": "point", "frame": "marker", "rows": rows, "values": values, "noise_mm": 0.05},
    ], [*_arm_offsets(), "marker_px_mm", "marker_py_mm", "marker_pz_mm"],
        known={"joint1_off_deg": 0.0, "joint7_off_deg": 0.0})
    result = _calibrate(path)
    truth = {f"{j}_off_deg": v for j, v in OFFSETS_DEG.items() if j not in ("joint1", "joint7")}
    truth.update({"marker_px_mm": 100.0, "marker_py_mm": -60.0, "marker_pz_mm": 45.0})
    _check(result, truth)
    assert result["noise"]["mocap"]["estimated_mm"] == pytest.approx(0.05, rel=0.25)
    # the marker's orientation means nothing to a point, and a free last offset turns the marker about
    # the flange's axis: both said, at the solution, not crashed on
    free = _project(tmp_path / "free", xarm, nominal, [
        {"name": "mocap", "type": "point", "frame": "marker", "rows": rows, "values": values, "noise_mm": 0.05},
    ], [*_arm_offsets(exclude=("joint1",)), "frames"], known={"joint1_off_deg": 0.0})
    said = _calibrate(free, "--drop-unobservable")
    dropped = {d["key"] for d in said["dropped"]}
    assert {"marker_rx_deg", "marker_ry_deg", "marker_rz_deg"} <= dropped
    assert dropped & {"joint7_off_deg", "marker_px_mm", "marker_py_mm", "marker_pz_mm"}


def _arm_offsets(exclude=("joint1", "joint7")) -> list[str]:
    return [f"{j}_off_deg" for j in JOINTS if j not in exclude]


def test_two_trackers_of_unknown_placement_are_placed_with_the_offsets(xarm, tmp_path):
    nominal = {
        "marker": ("link_eef", (30.0, 0.0, 50.0), (0.0, 0.0, 0.0)),
        "tracker_a": ("world", (2000.0, 0.0, 500.0), (0.0, 0.0, 180.0)),
        "tracker_b": ("world", (0.0, 2000.0, 500.0), (0.0, 0.0, -90.0)),
    }
    errors = {"marker": ((1.0, -2.0, 1.5), (0, 0, 0)),
              "tracker_a": ((25.0, -15.0, 10.0), (0.8, -0.5, 2.0)),
              "tracker_b": ((-12.0, 30.0, -8.0), (-0.6, 0.9, -1.5))}
    plain = PlainArm(xarm, _truth_frames(nominal, errors), OFFSETS_DEG)
    rows = _poses(50, 4)  # the same poses, read by both
    measurements = [
        {"name": "tracker_a", "type": "point", "frame": "marker", "observer": "tracker_a", "rows": rows,
         "values": _simulate(plain, rows, "marker", "tracker_a", "point", 0.02, seed=2), "noise_mm": 0.02},
        {"name": "tracker_b", "type": "point", "frame": "marker", "observer": "tracker_b", "rows": rows,
         "values": _simulate(plain, rows, "marker", "tracker_b", "point", 0.08, seed=3), "noise_mm": 0.08},
    ]
    identify = [*_arm_offsets(), "tracker_a_px_mm", "tracker_a_py_mm", "tracker_a_pz_mm", "tracker_a_rx_deg",
                "tracker_a_ry_deg", "tracker_a_rz_deg", "tracker_b_px_mm", "tracker_b_py_mm", "tracker_b_pz_mm",
                "tracker_b_rx_deg", "tracker_b_ry_deg", "tracker_b_rz_deg", "marker_px_mm", "marker_py_mm",
                "marker_pz_mm"]
    path = _project(tmp_path, xarm, nominal, measurements, identify,
                    known={"joint1_off_deg": 0.0, "joint7_off_deg": 0.0})
    result = _calibrate(path)
    truth = {f"{j}_off_deg": v for j, v in OFFSETS_DEG.items() if j not in ("joint1", "joint7")}
    for name in ("tracker_a", "tracker_b"):
        truth.update(_keys(name, errors[name]))
    truth.update({k: v for k, v in _keys("marker", errors["marker"]).items() if "_p" in k})
    _check(result, truth)
    assert result["poses"] == 50 and result["rows"] == 100


def test_hand_eye_camera_on_the_flange_and_board_in_the_world_with_offsets(xarm, tmp_path):
    nominal = {
        "camera": ("link_eef", (60.0, 0.0, 40.0), (0.0, 0.0, 90.0)),
        "board": ("world", (500.0, 0.0, 0.0), (180.0, 0.0, 0.0)),
    }
    errors = {"camera": ((3.0, -4.0, 6.0), (1.5, -2.0, 3.0)), "board": ((20.0, -35.0, 8.0), (2.0, 1.0, -4.0))}
    plain = PlainArm(xarm, _truth_frames(nominal, errors), OFFSETS_DEG)
    # the camera looks down at the board: poses of the flange above it
    rng = np.random.default_rng(7)
    base = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.9, 0.0])
    rows = base + rng.normal(0.0, 0.35, (40, 7))
    values = _simulate(plain, rows, "board", "camera", "pose", 0.1, 0.05, seed=8)
    identify = [*_arm_offsets(), "frames"]
    path = _project(tmp_path, xarm, nominal, [
        {"name": "camera", "type": "pose", "frame": "board", "observer": "camera", "rows": rows, "values": values,
         "noise_mm": 0.1, "noise_deg": 0.05},
    ], identify, known={"joint1_off_deg": 0.0, "joint7_off_deg": 0.0})
    result = _calibrate(path)
    truth = {f"{j}_off_deg": v for j, v in OFFSETS_DEG.items() if j not in ("joint1", "joint7")}
    truth.update(_keys("camera", errors["camera"]))
    truth.update(_keys("board", errors["board"]))
    _check(result, truth)


def test_camera_on_a_link_sees_a_marker_on_the_hand(xarm, tmp_path):
    nominal = {
        "head_camera": ("link2", (0.0, -120.0, 80.0), (90.0, 0.0, 0.0)),
        "hand_marker": ("link_eef", (0.0, 40.0, 30.0), (0.0, 0.0, 0.0)),
    }
    errors = {"head_camera": ((2.0, 3.0, -4.0), (1.0, -1.5, 2.0)), "hand_marker": ((1.0, -1.5, 2.0), (2, -1, 3))}
    plain = PlainArm(xarm, _truth_frames(nominal, errors), OFFSETS_DEG)
    rows = _poses(50, 9)
    values = _simulate(plain, rows, "hand_marker", "head_camera", "pose", 0.1, 0.05, seed=10)
    # what lies between the camera and the marker: joints 4 to 6 (joint 3 turns everything the camera
    # sees about an axis fixed to the camera's link, and joint 7 the marker about the flange's axis:
    # gauges of the camera's and the marker's own placements)
    identify = ["joint4_off_deg", "joint5_off_deg", "joint6_off_deg", "frames"]
    path = _project(tmp_path, xarm, nominal, [
        {"name": "head", "type": "pose", "frame": "hand_marker", "observer": "head_camera", "rows": rows,
         "values": values, "noise_mm": 0.1, "noise_deg": 0.05},
    ], identify, known={"joint3_off_deg": OFFSETS_DEG["joint3"], "joint7_off_deg": 0.0})
    result = _calibrate(path)
    truth = {f"joint{k}_off_deg": OFFSETS_DEG[f"joint{k}"] for k in (4, 5, 6)}
    truth.update(_keys("head_camera", errors["head_camera"]))
    truth.update(_keys("hand_marker", errors["hand_marker"]))
    _check(result, truth)
    # joints 1 and 2 move camera and marker together: the data say nothing of them
    free = _project(tmp_path / "free", xarm, nominal, [
        {"name": "head", "type": "pose", "frame": "hand_marker", "observer": "head_camera", "rows": rows,
         "values": values, "noise_mm": 0.1, "noise_deg": 0.05},
    ], ["joint1_off_deg", "joint2_off_deg", *identify], known={"joint3_off_deg": OFFSETS_DEG["joint3"],
                                                                "joint7_off_deg": 0.0})
    said = _calibrate(free, "--drop-unobservable")
    assert {"joint1_off_deg", "joint2_off_deg"} <= {d["key"] for d in said["dropped"]}


# ------------------------------------------------------------------ bad declarations
@pytest.mark.parametrize("frames, observer, message", [
    ({"marker": ("no_such_link", (0, 0, 0), (0, 0, 0))}, None,
     r"frames\[0\]\.parent: 'no_such_link' is neither 'world', a frame of .* nor a declared frame; valid: world, "),
    ({"marker": ("link_eef", (0, 0, 0), (0, 0, 0))}, "marker",
     r"measurements\[0\]\.observer: is the measured frame 'marker' itself"),
    ({"marker": ("link_eef", (0, 0, 0), (0, 0, 0))}, "no_camera",
     r"measurements\[0\]\.observer: frame 'no_camera' is not in .*; valid: world, "),
    ({"marker": ("camera", (0, 0, 0), (0, 0, 0)), "camera": ("rig", (0, 0, 0), (0, 0, 0)),
      "rig": ("marker", (0, 0, 0), (0, 0, 0))}, None,
     r"frames: declared frames form a cycle: marker -> camera -> rig -> marker"),
    ({"link7": ("world", (0, 0, 0), (0, 0, 0))}, None,
     r"frames\[0\]\.name: 'link7' is already a frame of .*; choose another name"),
])
def test_bad_declarations_are_one_line_errors_naming_the_key(xarm, tmp_path, capsys, frames, observer, message):
    import re

    from identification.cli import main

    rows = _poses(3, 0)
    path = _project(tmp_path, xarm, frames, [
        {"name": "m", "type": "point", "frame": "marker" if "marker" in frames else "link7", "observer": observer,
         "rows": rows, "values": np.zeros((3, 3)), "noise_mm": 0.1},
    ], ["offsets"])
    assert main(["calibrate", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(message, err), err


def test_calibrated_urdf_holds_the_declared_frames_where_the_fit_put_them(xarm, tmp_path):
    from delta_pin import ClosedChainKinematics, load_robot_file, robot_parameters, to_si
    from delta_pin.calibrated_urdf import calibrated_urdf
    from delta_pin.declared_frames import DeclaredFrame, with_declared_frames

    declared = [DeclaredFrame("camera", "link_eef", (0.06, 0.0, 0.04), (0.0, 0.3, 1.5)),
                DeclaredFrame("lens", "camera", (0.0, 0.0, 0.02), (0.1, 0.0, 0.0)),
                DeclaredFrame("board", "world", (0.5, 0.1, 0.0), (3.1, 0.0, 0.2)),
                DeclaredFrame("on_joint", "joint4", (0.01, 0.02, 0.03), (0.0, 0.0, 0.0))]
    robot = with_declared_frames(load_robot_file(xarm), declared)
    values = {**_keys("camera", ((3.0, -4.0, 6.0), (1.5, -2.0, 3.0))), **_keys("board", ((20, -35, 8), (2, 1, -4))),
              "lens_pz_mm": 1.0, "on_joint_px_mm": 2.0, "d_z_mm": 4.0, "delta_z_deg": 2.0, "joint3_off_deg": 0.5}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, list(values)))
    kinematics.set_parameters(to_si(values))
    path = tmp_path / "calibrated.urdf"
    path.write_text(calibrated_urdf(kinematics))
    written = load_robot_file(path, free_flyer=False)
    data = written.model.createData()
    q = _poses(1, 11)[0]
    kinematics.solve(q)
    joints = [written.model.joints[written.model.getJointId(j)].idx_q for j in JOINTS]
    full = pin.neutral(written.model)
    full[joints] = q  # the offsets are in the joints' origins
    pin.framesForwardKinematics(written.model, data, full)
    for frame in declared:
        got = data.oMf[written.model.getFrameId(frame.name, pin.FrameType.BODY)]
        expected = kinematics.frame_placement(frame.name)
        np.testing.assert_allclose(got.translation, expected.translation, atol=1e-12)
        np.testing.assert_allclose(got.rotation, expected.rotation, atol=1e-12)
