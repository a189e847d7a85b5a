"""Joint compliance: the generalized gravity, the compliance keys' Jacobian, their recovery.

The references are independent of the code under test: the gravity torque of a two-link planar
arm and the force on a lift written out by hand, central finite differences of the problem's
residuals, and readings simulated with plain Pinocchio at ``q_read + offset - k g(q_read)``
(its own ``computeGeneralizedGravity`` on a model the test loads the payload into).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import unit_scale
from delta_pin.errors import InvalidInputError, UnknownNameError
from delta_pin.joint_compliance import Payload, compliance_joint, compliance_key, generalized_gravity
from delta_pin.robots import load_robot
from identification.errors import UnobservableError
from identification.project.project_file import load_project

G = 9.81
#: the two-link arm: link lengths, masses and centres of mass (x along the link, z across it), SI
L1, L2 = 0.4, 0.3
M1, A1, B1 = 2.0, 0.2, 0.01
M2, A2, B2 = 1.5, 0.15, -0.02


def _link(name: str, mass: float, com: tuple[float, float, float]) -> str:
    return (f'<link name="{name}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}" rpy="0 0 0"/>'
            f'<mass value="{mass}"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/>'
            "</inertial></link>")


def _two_link_urdf(finger: bool = False) -> str:
    """Two links turning about y; a frame ``tool`` at the end of link 2, turned by 90 deg about y.

    With ``finger``, a prismatic joint on the tool that is not actuated (``<actuated_joint>``
    names the two arm joints only).
    """
    extra = ""
    if finger:
        extra = (_link("finger", 0.05, (0.0, 0.0, 0.0))
                 + '<joint name="finger" type="prismatic"><parent link="tool"/><child link="finger"/>'
                 '<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="0" upper="0.04" effort="10" '
                 'velocity="1"/></joint><actuated_joint name="joint1"/><actuated_joint name="joint2"/>')
    return f"""<robot name="two_link">
  <link name="base"/>
  {_link("link1", M1, (A1, 0.0, B1))}
  {_link("link2", M2, (A2, 0.0, B2))}
  <link name="tool"/>
  <joint name="joint1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="{L1} 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="link2"/><child link="tool"/>
    <origin xyz="{L2} 0 0" rpy="0 {math.pi / 2} 0"/></joint>
  {extra}
</robot>
"""


@pytest.mark.parametrize("free_flyer", [True, False])
def test_gravity_of_a_two_link_arm_matches_the_closed_form(tmp_path, free_flyer):
    path = tmp_path / "two_link.urdf"
    path.write_text(_two_link_urdf())
    robot = load_robot(path, free_flyer=free_flyer)
    mass, d, e = 2.5, 0.05, 0.03
    # the payload at (e, 0, d) in the tool frame, turned by Ry(90 deg): (d, 0, -e) from the tool's
    # origin in link 2
    payload = Payload("tool", mass, (e, 0.0, d))
    px, pz = L2 + d, -e
    rng = np.random.default_rng(0)
    q = rng.uniform(-math.pi, math.pi, (20, 2))
    q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
    # height of a point (x, z) of link 2: z0 - L1 sin q1 - x sin(q1 + q2) + z cos(q1 + q2); the
    # torque a motor holds is g times the mass times the height's derivative by its angle
    def tau2(m, x, z):
        return G * m * (-x * np.cos(q12) - z * np.sin(q12))

    def tau1(m, x, z):
        return G * m * (-L1 * np.cos(q1)) + tau2(m, x, z)

    arm1 = G * M1 * (-A1 * np.cos(q1) - B1 * np.sin(q1)) + tau1(M2, A2, B2)
    arm2 = tau2(M2, A2, B2)
    np.testing.assert_allclose(generalized_gravity(robot, q), np.column_stack([arm1, arm2]), atol=1e-12)
    loaded = generalized_gravity(robot, q, payload)
    expected = np.column_stack([arm1 + tau1(mass, px, pz), arm2 + tau2(mass, px, pz)])
    np.testing.assert_allclose(loaded, expected, atol=1e-12)
    assert compliance_key(robot, "joint1") == "joint1_k_deg_per_Nm"
    assert unit_scale("joint1_k_deg_per_Nm") == pytest.approx(math.pi / 180.0)


def test_a_lift_holds_the_weight_of_all_it_carries(tmp_path):
    urdf = f"""<robot name="lift">
  <link name="base"/>
  {_link("carriage", 3.0, (0.1, 0.0, 0.0))}
  {_link("arm", 1.2, (0.3, 0.0, 0.0))}
  <joint name="lift" type="prismatic"><parent link="base"/><child link="carriage"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="0" upper="1" effort="100" velocity="1"/></joint>
  <joint name="arm_joint" type="revolute"><parent link="carriage"/><child link="arm"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
</robot>"""
    path = tmp_path / "lift.urdf"
    path.write_text(urdf)
    robot = load_robot(path)
    q = np.array([[0.1, 0.3], [0.7, -1.2]])
    g = generalized_gravity(robot, q, Payload("arm", 0.5, (0.4, 0.0, 0.0)))
    # the lift holds every mass above it whatever the pose; the arm's joint g m x cos(q) for each
    np.testing.assert_allclose(g[:, 0], G * (3.0 + 1.2 + 0.5), rtol=1e-12)
    np.testing.assert_allclose(g[:, 1], -G * (1.2 * 0.3 + 0.5 * 0.4) * np.cos(q[:, 1]), atol=1e-12)
    assert compliance_key(robot, "lift") == "lift_k_mm_per_N"
    assert unit_scale("lift_k_mm_per_N") == 1e-3


def test_compliance_keys_refuse_what_they_cannot_be(tmp_path, ur5_urdf):
    path = tmp_path / "two_link.urdf"
    path.write_text(_two_link_urdf(finger=True))
    robot = load_robot(path)
    assert robot.actuated_joints == ("joint1", "joint2")
    with pytest.raises(InvalidInputError, match="key finger_k_mm_per_N: joint 'finger' is not actuated.*joint1, joint2"):
        compliance_joint(robot, "finger_k_mm_per_N")
    with pytest.raises(InvalidInputError, match="joint 'joint1' takes joint1_k_deg_per_Nm"):
        compliance_joint(robot, "joint1_k_mm_per_N")
    with pytest.raises(UnknownNameError, match="unknown joint 'joint3'"):
        compliance_joint(robot, "joint3_k_deg_per_Nm")
    with pytest.raises(UnknownNameError, match="unknown frame 'gripper'"):
        generalized_gravity(robot, np.zeros((1, 2)), Payload("gripper", 1.0))
    with pytest.raises(InvalidInputError, match="readings must be"):
        generalized_gravity(robot, np.zeros((1, 3)))
    with pytest.raises(InvalidInputError, match="needs an open chain"):
        compliance_joint(load_robot("linear_delta"), "carriage_1_k_mm_per_N")


# ---- a UR5 campaign, simulated with plain Pinocchio -----------------------------------------

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint")
OFFSETS_DEG = (0.1, -0.2, 0.15, 0.3, -0.1, 0.2)
#: harmonic-drive-like compliances, deg per N m (the shoulder pan's axis is vertical: it holds nothing)
K_DEG_PER_NM = (0.0, 0.006, 0.008, 0.02, 0.02, 0.02)
#: (name, mass kg, centre of mass in tool0 mm): a light tool, then a heavy one off the flange axis
PAYLOADS = (("light", 0.5, (20.0, 0.0, 40.0)), ("heavy", 3.0, (50.0, 30.0, 80.0)))
POSES = 50
NOISE_MM, NOISE_DEG = 0.05, 0.003


def _pinocchio_poses(urdf: Path, q: np.ndarray, mass: float, com_mm, offsets_deg, k_deg_per_nm):
    """tool0's placements at ``q + offset - k g(q)``, ``g`` from Pinocchio with the payload added."""
    model = pin.buildModelFromUrdf(str(urdf))
    tool = model.getFrameId("tool0")
    frame = model.frames[tool]
    model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + pin.Inertia(
        mass, frame.placement.act(np.asarray(com_mm) * 1e-3), np.zeros((3, 3)))
    data = model.createData()
    out = []
    for row in q:
        g = pin.computeGeneralizedGravity(model, data, row)
        true = row + np.radians(offsets_deg) - np.radians(k_deg_per_nm) * g
        pin.framesForwardKinematics(model, data, true)
        out.append(data.oMf[tool].copy())
    return out


def _campaign(folder: Path, urdf: Path, q: np.ndarray, identify: str, payloads=PAYLOADS, noise=True, seed=1) -> Path:
    """Pose files of tool0, one per payload, and their project (the first payload in [robot])."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    header = ",".join([f"{j}_deg" for j in JOINTS] + ["x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg"])
    tables = []
    for index, (name, mass, com) in enumerate(payloads):
        lines = [header]
        for row, placement in zip(q, _pinocchio_poses(urdf, q, mass, com, OFFSETS_DEG, K_DEG_PER_NM)):
            position = placement.translation * 1e3
            rotation = placement.rotation
            if noise:
                position = position + rng.normal(0.0, NOISE_MM, 3)
                rotation = rotation @ pin.exp3(rng.normal(0.0, math.radians(NOISE_DEG), 3))
            values = [*np.degrees(row), *position, *np.degrees(pin.rpy.matrixToRpy(rotation))]
            lines.append(",".join(repr(float(v)) for v in values))
        (folder / f"{name}.csv").write_text("\n".join(lines) + "\n")
        own = "" if index == 0 else f"payload = {{ frame = \"tool0\", mass_kg = {mass}, com_mm = {list(com)} }}\n"
        tables.append(f'[[measurements]]\nname = "{name}"\ntype = "pose"\nframe = "tool0"\ndata = "{name}.csv"\n'
                      f"noise_mm = {NOISE_MM}\nnoise_deg = {NOISE_DEG}\n{own}")
    name, mass, com = payloads[0]
    project = folder / "calibration.toml"
    project.write_text(
        f'[robot]\nmodel = "{urdf}"\npayload = {{ frame = "tool0", mass_kg = {mass}, com_mm = {list(com)} }}\n\n'
        f"[parameters]\nidentify = {identify}\n\n" + "\n".join(tables)
    )
    return project


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    rng = np.random.default_rng(2025)
    q = rng.uniform(-math.pi, math.pi, (POSES, 6))
    q[:, 1] = rng.uniform(-math.pi, 0.0, POSES)  # the upper arm above the shoulder
    return q


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, ur5_urdf, poses) -> Path:
    folder = tmp_path_factory.mktemp("compliance")
    return _campaign(folder, ur5_urdf, poses, '["offsets", "compliance"]\ncandidates = { rigid = ["offsets"] }')


def test_stiffnesses_and_offsets_recovered_from_two_payloads(campaign):
    project = load_project(campaign)
    assert [m.payload.mass for m in project.measurements] == [0.5, 3.0]
    assert project.measurements[1].payload.com == pytest.approx((0.05, 0.03, 0.08))
    assert project.identify[6:] == tuple(f"{j}_k_deg_per_Nm" for j in JOINTS)
    assert project.candidates[0].keys == tuple(f"{j}_off_deg" for j in JOINTS)
    solution = project.problem().solve(drop_unobservable=True)
    # the shoulder pan turns about the vertical: its motor holds no torque, its compliance does nothing
    assert [(c.key, c.absorbed_by) for c in solution.dropped] == [("shoulder_pan_joint_k_deg_per_Nm", {})]
    values, std = solution.parameters, solution.std
    for joint, k in zip(JOINTS[1:], K_DEG_PER_NM[1:]):
        key = f"{joint}_k_deg_per_Nm"
        assert values[key] == pytest.approx(k, rel=0.10), key
        assert abs(values[key] - k) < 4.0 * std[key], key
    for joint, offset in zip(JOINTS, OFFSETS_DEG):
        key = f"{joint}_off_deg"
        assert abs(values[key] - offset) < max(4.0 * std[key], 1e-3), key
    # the residuals are the noise: what the sag explained is gone
    after = solution.residual_table()
    assert all(r["after"]["rms_mm"] < 1.5 * NOISE_MM for r in after)
    assert all(r["before"]["rms_mm"] > 20 * NOISE_MM for r in after)


def test_rigid_joints_leave_the_sag_in_the_residuals(campaign):
    project = load_project(campaign)
    rigid = project.problem(keys=project.candidates[0].keys).solve()
    assert all(r["after"]["rms_mm"] > 10 * NOISE_MM for r in rigid.residual_table())


def test_residuals_and_jacobian_of_the_compliance_keys(tmp_path, ur5_urdf, poses):
    keys = ('["shoulder_lift_joint_off_deg", "elbow_joint_off_deg", "shoulder_lift_joint_k_deg_per_Nm", '
            '"elbow_joint_k_deg_per_Nm", "wrist_1_joint_k_deg_per_Nm", "wrist_2_joint_k_deg_per_Nm", '
            '"elbow_joint_pz_mm"]')
    path = _campaign(tmp_path, ur5_urdf, poses[:12], keys, noise=False)
    text = path.read_text().replace("[[measurements]]",
                                    "known = { wrist_3_joint_k_deg_per_Nm = 0.02, shoulder_pan_joint_off_deg = 0.1, "
                                    "wrist_1_joint_off_deg = 0.3, wrist_2_joint_off_deg = -0.1, "
                                    "wrist_3_joint_off_deg = 0.2 }\n\n[[measurements]]", 1)
    path.write_text(text)
    problem = load_project(path).problem()
    truth = {"shoulder_lift_joint_off_deg": -0.2, "elbow_joint_off_deg": 0.15, "elbow_joint_pz_mm": 0.0,
             **{f"{j}_k_deg_per_Nm": k for j, k in zip(JOINTS, K_DEG_PER_NM)}}
    x = np.array([truth[k] * unit_scale(k) for k in problem.keys])
    # noise-free data of plain Pinocchio: the model meets them exactly at the truth
    for residual in problem.raw_residuals(x):
        assert np.abs(residual).max() < 1e-9
    x = x + np.array([0.01, -0.02, 0.001, -0.002, 0.003, 0.001, 0.2]) * np.array([unit_scale(k) for k in problem.keys])
    _, jacobian = problem.evaluate(x)
    numeric = np.empty_like(jacobian)
    for col, key in enumerate(problem.keys):
        step = np.zeros_like(x)
        step[col] = 1e-5 * unit_scale(key)
        numeric[:, col] = (problem.evaluate(x + step)[0] - problem.evaluate(x - step)[0]) / (2.0 * step[col])
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-5, atol=1e-6 * np.abs(jacobian).max())


def test_a_compliance_the_data_cannot_see_is_reported(tmp_path, ur5_urdf, poses, capsys):
    from identification.cli import main

    project = _campaign(tmp_path / "pan", ur5_urdf, poses, '["offsets", "shoulder_pan_joint_k_deg_per_Nm"]')
    assert main(["calibrate", str(project), "--quiet"]) == 3
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and err.count("\n") == 0
    assert "shoulder_pan_joint_k_deg_per_Nm has no effect on these data" in err
    # one payload on the flange's axis and poses that move only the shoulder pan and the flange: the
    # elbow holds the same torque throughout, and its compliance is its offset scaled
    rng = np.random.default_rng(5)
    still = np.tile(poses[0], (30, 1))
    still[:, 0] = rng.uniform(-math.pi, math.pi, 30)
    still[:, 5] = rng.uniform(-math.pi, math.pi, 30)
    identify = '["shoulder_pan_joint_off_deg", "elbow_joint_off_deg", "elbow_joint_k_deg_per_Nm"]'
    project = _campaign(tmp_path / "still", ur5_urdf, still, identify, payloads=(("tool", 2.0, (0.0, 0.0, 50.0)),))
    with pytest.raises(UnobservableError) as caught:
        load_project(project).problem().solve()
    [combination] = caught.value.report.dropped
    assert combination.key == "elbow_joint_k_deg_per_Nm"
    assert set(combination.absorbed_by) == {"elbow_joint_off_deg"}
    assert main(["calibrate", str(project), "--quiet"]) == 3
    assert "elbow_joint_k_deg_per_Nm cannot be separated from" in capsys.readouterr().err


BAD_PAYLOADS = [
    ('{ frame = "tool9", mass_kg = 2.0 }', "robot.payload.frame: frame 'tool9' is not in .*valid: .*tool0"),
    ('{ frame = "tool0", mass_kg = 0.0 }', "robot.payload.mass_kg: must be positive, got 0.0"),
    ('{ frame = "tool0", mass_kg = "heavy" }', "robot.payload.mass_kg: must be a number, got 'heavy'"),
    ('{ frame = "tool0", mass_kg = 2.0, com_mm = [0.0, 50.0] }', "robot.payload.com_mm: must be a list of 3 numbers"),
    ('{ frame = "tool0" }', "robot.payload.mass_kg: missing key"),
    ('{ frame = "tool0", mass_kg = 2.0, inertia = 1.0 }', "robot.payload.inertia: unknown key 'inertia'; valid: frame"),
    ('2.0', "robot.payload: must be a table, got 2.0"),
]


@pytest.mark.parametrize("payload, message", BAD_PAYLOADS)
def test_a_bad_payload_is_one_line(campaign, tmp_path, capsys, payload, message):
    import re

    from identification.cli import main

    text = campaign.read_text()
    start = text.index("payload = ")
    end = text.index("\n", start)
    project = tmp_path / "bad.toml"
    project.write_text(text[:start] + f"payload = {payload}" + text[end:])
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert re.search(message, err), err


def test_a_bad_measurement_payload_names_its_table(campaign, tmp_path, capsys):
    from identification.cli import main

    project = tmp_path / "bad.toml"
    project.write_text(campaign.read_text().replace('mass_kg = 3.0', 'mass_kg = -3.0'))
    assert main(["calibrate", str(project), "--quiet"]) == 2
    assert capsys.readouterr().err.strip().endswith("measurements[1].payload.mass_kg: must be positive, got -3.0")


@pytest.mark.parametrize("identify, message", [
    ('["offsets", "elbow_joint_k_mm_per_N"]', "key elbow_joint_k_mm_per_N: joint 'elbow_joint' takes elbow_joint_k_deg_per_Nm"),
    ('["offsets", "elbo_joint_k_deg_per_Nm"]', "unknown joint 'elbo_joint' in key elbo_joint_k_deg_per_Nm; valid: shoulder_pan"),
    ('["offsets", "root_joint_k_deg_per_Nm"]', "key root_joint_k_deg_per_Nm: joint 'root_joint' is not actuated"),
])
def test_a_bad_compliance_key_is_one_line(campaign, tmp_path, capsys, identify, message):
    from identification.cli import main

    project = tmp_path / "bad.toml"
    project.write_text(campaign.read_text().replace('["offsets", "compliance"]', identify))
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert f"parameters.identify: {message}" in err, err


def test_a_compliance_of_a_joint_not_read_is_one_line(tmp_path, capsys):
    from identification.cli import main

    (tmp_path / "two_link.urdf").write_text(_two_link_urdf(finger=True))
    project = tmp_path / "calibration.toml"
    project.write_text('[robot]\nmodel = "two_link.urdf"\n\n[parameters]\nidentify = ["offsets"]\n'
                       "known = { finger_k_mm_per_N = 0.01 }\n\n"
                       '[[measurements]]\nname = "tracker"\ntype = "point"\nframe = "tool"\n'
                       'point_mm = [0.0, 0.0, 0.0]\ndata = "tracker.csv"\n')
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "parameters.known.finger_k_mm_per_N: key finger_k_mm_per_N: joint 'finger' is not actuated" in err


def test_a_compliance_on_a_closed_chain_is_one_line(tmp_path, capsys):
    from identification.cli import main

    project = tmp_path / "calibration.toml"
    project.write_text('[robot]\nmodel = "linear_delta"\n\n[parameters]\nidentify = ["compliance"]\n\n'
                       '[[measurements]]\nname = "probe"\ntype = "contact"\nframe = "effector"\n'
                       'point_mm = [0.0, 0.0, 0.0]\nplane_point_mm = [0.0, 0.0, 0.0]\nplane_normal = [0.0, 0.0, 1.0]\n'
                       'data = "probe.csv"\n')
    assert main(["calibrate", str(project), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "needs an open chain" in err and "carriage_1_k_mm_per_N" in err
