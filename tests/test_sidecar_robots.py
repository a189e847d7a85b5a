"""Gepetto's example-parallel-robots through their own ``robot.yaml`` sidecars.

The loop residuals are checked with plain pinocchio (the original URDF's tree, its frames'
placements), not with the loop code under test; the offset calibration runs through
``calibration.toml`` on data simulated at known offsets.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from delta_pin import ClosedChainKinematics, ModelFileError, robot_parameters
from delta_pin.robots import load_robot

DATA = Path(__file__).parent / "data"
ROBOTS = ("5bar_linkage_iso3d", "robot_delta", "cassie_like", "digit_like_2legs")


def _load(name: str, sidecar: Path | None = None):
    return load_robot(DATA / name / "robot.urdf", loops=sidecar or DATA / name / "robot.yaml")


def _plain_residual(model: pin.Model, q: np.ndarray, pairs, kinds) -> float:
    """Largest loop error at q from plain pinocchio frame placements (m and rad)."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    worst = 0.0
    for (a, b), kind in zip(pairs, kinds):
        m1 = data.oMf[model.getFrameId(a)]
        m2 = data.oMf[model.getFrameId(b)]
        worst = max(worst, float(np.max(np.abs(m1.translation - m2.translation))))
        if kind.lower() == "6d":
            worst = max(worst, float(np.linalg.norm(pin.log3(m1.rotation.T @ m2.rotation))))
    return worst


@pytest.fixture(scope="module", params=ROBOTS)
def robot_case(request):
    name = request.param
    robot = _load(name)
    sidecar = yaml.safe_load((DATA / name / "robot.yaml").read_text())
    return name, robot, sidecar, ClosedChainKinematics(robot)


def test_sidecar_content_is_read(robot_case) -> None:
    _, robot, sidecar, _ = robot_case
    assert set(robot.actuated_joints) == set(sidecar["name_mot"])
    assert [loop.kind for loop in robot.loops] == [
        {"3d": "point", "6d": "frame"}[t.lower()] for t in sidecar["type"]
    ]


def test_loops_closed_at_home_and_after_solve(robot_case) -> None:
    name, robot, sidecar, kinematics = robot_case
    replaced = set(sidecar.get("joint_name", []))
    # loops open at the URDF's zero: the assembly had work to do
    neutral = pin.neutral(kinematics.model)
    pairs = [tuple(pair) for pair in sidecar["closed_loop"]]
    if replaced:
        # frames of replaced joints are their child links; plain pinocchio on the rewritten tree
        model = robot.model
        pairs = [(loop.frame1, loop.frame2) for loop in robot.loops]
    else:
        # the original URDF, read by plain pinocchio, with the same joint order
        model = pin.buildModelFromUrdf(str(DATA / name / "robot.urdf"), pin.JointModelFreeFlyer())
        assert tuple(model.names) == tuple(robot.model.names)
    assert _plain_residual(model, neutral, pairs, sidecar["type"]) > 1e-3
    assert _plain_residual(model, kinematics.home, pairs, sidecar["type"]) < 1e-11
    rng = np.random.default_rng(7)
    for _ in range(3):
        readings = kinematics.home_readings + rng.uniform(-0.15, 0.15, len(robot.actuated_joints))
        q = kinematics.solve(readings)
        assert _plain_residual(model, q, pairs, sidecar["type"]) < 1e-11
        assert np.allclose(q[[robot.model.joints[robot.joint_id(j)].idx_q for j in robot.actuated_joints]],
                           readings, atol=0)


def test_structure_reported(robot_case) -> None:
    name, robot, _, kinematics = robot_case
    system = kinematics.loop_system
    assert system.equations == sum(loop.size for loop in robot.loops)
    assert system.passive == robot.model.nv - 6 - len(robot.actuated_joints)
    if name == "robot_delta":
        # a planar linkage closed by three 6D loops: half the equations repeat
        assert system.redundant_equations == 9 and system.free_directions == 3


def test_joint_replacements_build_revolutes() -> None:
    robot = _load("digit_like_2legs")
    names = robot.joint_names
    assert "spherical_free_hip" not in names
    model = robot.model
    data = model.createData()
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    q[3:7] = [0, 0, 0, 1]
    pin.forwardKinematics(model, data, q)
    for joint, axes in (("spherical_free_hip", "XYZ"), ("spherical_free_knee", "XY")):
        ids = [model.getJointId(f"{joint}_{a}") for a in axes]
        assert all(model.joints[j].shortname() == f"JointModelR{a}" for j, a in zip(ids, axes))
        # one centre: the revolutes meet at the replaced joint's origin
        centres = np.array([data.oMi[j].translation for j in ids])
        assert np.allclose(centres, centres[0], atol=1e-14)


def test_fixed_replacement_and_either_order(tmp_path: Path) -> None:
    name = "cassie_like"
    sidecar = yaml.safe_load((DATA / name / "robot.yaml").read_text())
    reference = _load(name)
    passive = [n for n in reference.joint_names[1:] if n not in reference.actuated_joints]
    swapped = {
        **sidecar,
        "closed_loop": [list(reversed(pair)) for pair in sidecar["closed_loop"]],
        "type": [t.upper() for t in sidecar["type"]],
    }
    # block style this time; the original is flow style
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(swapped, default_flow_style=False))
    robot = load_robot(DATA / name / "robot.urdf", loops=path)
    readings = [0.05, -0.03, 0.1, -0.1, 0.02]
    a = ClosedChainKinematics(reference).frame_placement("foot", readings)
    b = ClosedChainKinematics(robot).frame_placement("foot", readings)
    assert np.allclose(a.homogeneous, b.homogeneous, atol=1e-10)
    # a joint held fixed disappears from the tree
    path.write_text(yaml.safe_dump({**sidecar, "joint_name": [passive[-1]], "joint_type": ["fixed"]}))
    fixed = load_robot(DATA / name / "robot.urdf", loops=path)
    assert passive[-1] not in fixed.joint_names and fixed.model.nv == reference.model.nv - 1


@pytest.mark.parametrize("change, message", [
    ({"closed_loop": [["closedloop1_B", "nowhere"]], "type": ["6d"]}, "nowhere"),
    ({"type": ["6d", "4d"]}, "type[1]"),
    ({"type": ["6d"]}, "one type per loop"),
    ({"name_mot": ["motor_hip1", "no_motor"]}, "no_motor"),
    ({"joint_name": ["motor_knee"], "joint_type": ["SPHERICAL"]}, "actuated"),
    ({"joint_name": ["motor_knee"], "joint_type": ["UJOINT_XX"]}, "UJOINT"),
    ({"extra": 1}, "extra"),
])
def test_bad_sidecar_named(tmp_path: Path, change: dict, message: str) -> None:
    sidecar = yaml.safe_load((DATA / "cassie_like" / "robot.yaml").read_text())
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump({**sidecar, **change}))
    with pytest.raises(ModelFileError, match="robot.yaml") as err:
        load_robot(DATA / "cassie_like" / "robot.urdf", loops=path)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def _write_project(folder: Path, name: str, kind: str, frame: str, robot, readings, observed) -> Path:
    from identification.measurements import MEASUREMENT_TYPES
    from identification.project.measurement_files import render_measurement_csv

    measurement = MEASUREMENT_TYPES[kind]("m", frame)
    (folder / "data.csv").write_text(render_measurement_csv(robot, measurement, readings, observed))
    for file in ("robot.urdf", "robot.yaml"):
        (folder / file).write_text((DATA / name / file).read_text())
    project = folder / "calibration.toml"
    project.write_text(
        '[robot]\nmodel = "robot.urdf"\nloops = "robot.yaml"\n\n[parameters]\n'
        'identify = ["offsets"]\n\n[[measurements]]\nname = "m"\n'
        f'type = "{kind}"\nframe = "{frame}"\ndata = "data.csv"\n'
    )
    return project


@pytest.mark.parametrize("name, kind, frame", [
    ("5bar_linkage_iso3d", "point", "effector"),
    ("cassie_like", "pose", "foot"),
])
def test_offset_calibration_noise_free(tmp_path: Path, name: str, kind: str, frame: str) -> None:
    from identification.project.project_file import load_project

    robot = _load(name)
    keys = [f"{j}_off_deg" for j in robot.actuated_joints]
    rng = np.random.default_rng(11)
    truth = {key: math.radians(rng.uniform(-0.8, 0.8)) for key in keys}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, keys))
    kinematics.set_parameters(truth)
    readings = kinematics.home_readings + rng.uniform(-0.3, 0.3, (25, len(keys)))
    observed = []
    for row in readings:
        placement = kinematics.frame_placement(frame, row)
        if kind == "point":
            observed.append(placement.translation)
        else:
            observed.append(np.concatenate([placement.translation, pin.rpy.matrixToRpy(placement.rotation)]))
    project = load_project(_write_project(tmp_path, name, kind, frame, robot, readings, np.array(observed)))
    solution = project.problem().solve()
    for key in keys:
        assert abs(math.radians(solution.parameters[key]) - truth[key]) < 1e-8, key


@pytest.mark.parametrize("name", ["cassie_like", "5bar_linkage_iso3d"])
def test_viewer_draws_a_link_where_plain_pinocchio_puts_it(name: str) -> None:
    from conftest import require

    require("meshcat")
    import viz
    from meshcat_html import parse_scene

    robot = _load(name)
    kinematics = ClosedChainKinematics(robot)
    q = kinematics.solve(kinematics.home_readings + 0.1)
    # plain pinocchio on the original URDF: a visual on the body that closes the first loop,
    # at oMi * placement
    model, _, visual = pin.buildModelsFromUrdf(str(DATA / name / "robot.urdf"), root_joint=pin.JointModelFreeFlyer())
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    joint = model.frames[model.getFrameId(robot.loops[0].frame1)].parentJoint
    geometry = next(g for g in visual.geometryObjects if g.parentJoint == joint)
    expected = (data.oMi[geometry.parentJoint] * geometry.placement).homogeneous
    viewer = viz.SceneViewer(server=False)
    try:
        viewer.add_robot(name, kinematics.model, robot.visual_model)
        viewer.display_robot(name, q)
        scene = parse_scene(viewer.static_html())
    finally:
        viewer.close()
    np.testing.assert_allclose(scene.world_transform(f"/meshcat/{name}/{geometry.name}"), expected, atol=1e-9)
