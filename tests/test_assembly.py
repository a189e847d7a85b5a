"""Assembly from open loops, redundant loops, singular configurations, pose IK on any robot.

Loop errors are checked with plain pinocchio frame placements; the parallelogram's branch and
singular point are known in closed form.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_pin import ClosedChainKinematics, ConvergenceError, UnreachablePoseError
from delta_pin.inverse_kinematics import solve_pose_inverse_kinematics
from delta_pin.loop_assembly import min_norm_solve, system_rank
from delta_pin.robots import load_robot

DATA = Path(__file__).parent / "data"


def _plain_loop_error(kinematics: ClosedChainKinematics, q: np.ndarray) -> tuple[float, float]:
    """Largest position [m] and angle [rad] loop error at q, from plain pinocchio."""
    model = kinematics.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    position = angle = 0.0
    for loop in kinematics.robot.loops:
        m1 = data.oMf[model.getFrameId(loop.frame1)]
        m2 = data.oMf[model.getFrameId(loop.frame2)]
        position = max(position, float(np.max(np.abs(m1.translation - m2.translation))))
        if loop.kind == "frame":
            angle = max(angle, float(np.linalg.norm(pin.log3(m1.rotation.T @ m2.rotation))))
    return position, angle


# A parallelogram four-bar in the x-z plane: ground O1 O2 of length A, crank and rocker of
# length B about y. On its parallelogram branch coupler = -crank and rocker = crank; at crank 0
# every bar lies on the ground line and the passive Jacobian loses rank.
A, B = 0.3, 0.1
FOUR_BAR = f"""<?xml version="1.0"?>
<robot name="four_bar">
  <link name="ground"/>
  <link name="crank_link"/><link name="coupler_link"/><link name="rocker_link"/>
  <link name="coupler_end"/><link name="rocker_end"/>
  <joint name="crank" type="revolute"><parent link="ground"/><child link="crank_link"/>
    <axis xyz="0 1 0"/><limit effort="1" velocity="1"/></joint>
  <joint name="coupler" type="revolute"><origin xyz="{B} 0 0"/><parent link="crank_link"/>
    <child link="coupler_link"/><axis xyz="0 1 0"/><limit effort="1" velocity="1"/></joint>
  <joint name="coupler_end_mount" type="fixed"><origin xyz="{A} 0 0"/>
    <parent link="coupler_link"/><child link="coupler_end"/></joint>
  <joint name="rocker" type="revolute"><origin xyz="{A} 0 0"/><parent link="ground"/>
    <child link="rocker_link"/><axis xyz="0 1 0"/><limit effort="1" velocity="1"/></joint>
  <joint name="rocker_end_mount" type="fixed"><origin xyz="{B} 0 0"/>
    <parent link="rocker_link"/><child link="rocker_end"/></joint>
  <loop_closure name="pin" type="point" frame1="coupler_end" frame2="rocker_end"/>
  <actuated_joint name="crank"/>
</robot>
"""


@pytest.fixture(scope="module")
def four_bar(tmp_path_factory) -> ClosedChainKinematics:
    path = tmp_path_factory.mktemp("four_bar") / "four_bar.urdf"
    path.write_text(FOUR_BAR)
    robot = load_robot(path, free_flyer=False)
    return ClosedChainKinematics(robot, home={"crank": 1.0, "coupler": -0.9, "rocker": 1.1})


def test_four_bar_redundant_row_and_branch(four_bar: ClosedChainKinematics) -> None:
    system = four_bar.loop_system
    # three point equations, the y row always zero: rank 2 on two passive joints
    assert (system.equations, system.passive, system.rank) == (3, 2, 2)
    assert system.redundant_equations == 1 and system.free_directions == 0
    assert np.allclose(four_bar.home, [1.0, -1.0, 1.0], atol=1e-12)  # assembled from the guess
    q = four_bar.solve([0.4])
    assert np.allclose(q, [0.4, -0.4, 0.4], atol=1e-12)


def test_singular_configuration_reported(four_bar: ClosedChainKinematics) -> None:
    with pytest.raises(UnreachablePoseError, match="singular configuration"):
        four_bar.solve([0.0])
    q = four_bar.solve([0.3])  # and it recovers on the branch
    assert np.allclose(q, [0.3, -0.3, 0.3], atol=1e-12)


def test_min_norm_solve_holds_the_free_directions() -> None:
    rng = np.random.default_rng(0)
    left, right = rng.normal(size=(6, 3)), rng.normal(size=(3, 5))
    jacobian = left @ right  # 6 x 5 of rank 3
    rhs = jacobian @ rng.normal(size=5)
    rank, _ = system_rank(jacobian)
    solution, regular = min_norm_solve(jacobian, rhs, rank)
    assert rank == 3 and regular
    assert np.allclose(jacobian @ solution, rhs, atol=1e-12)
    assert np.allclose(solution, np.linalg.pinv(jacobian) @ rhs, atol=1e-12)  # no null component
    _, singular = min_norm_solve(jacobian, rhs, 4)
    assert not singular


@pytest.mark.parametrize("name", ["robot_delta", "cassie_like"])
def test_free_passive_directions_do_not_drift(name: str) -> None:
    robot = load_robot(DATA / name / "robot.urdf", loops=DATA / name / "robot.yaml")
    kinematics = ClosedChainKinematics(robot)
    assert kinematics.loop_system.free_directions > 0
    home = kinematics.home
    rng = np.random.default_rng(3)
    readings = kinematics.home_readings
    for _ in range(20):  # a random walk of small steps, then back home
        readings = readings + rng.uniform(-0.02, 0.02, readings.size)
        kinematics.solve(readings)
    q = kinematics.solve(kinematics.home_readings)
    # the loops leave these directions free; they are held, so the solution depends on the
    # readings only (a bare minimum-norm step drifts by a second-order amount per step)
    assert np.max(np.abs(pin.difference(kinematics.model, home, q))) < 1e-10
    assert max(_plain_loop_error(kinematics, q)) < 1e-11


def test_hexapod_assembles_from_neutral_without_its_home() -> None:
    robot = load_robot("hexapod")
    with_home = ClosedChainKinematics(robot)
    # legs of zero length cannot reach the platform: the legs move too
    from_neutral = ClosedChainKinematics(robot, home={})
    position, angle = _plain_loop_error(from_neutral, from_neutral.home)
    assert position < 1e-11 and angle < 1e-11
    assert np.all(from_neutral.home_readings > 0.1)
    # a full configuration as home: the assembly stays there
    given = ClosedChainKinematics(robot, home=with_home.home)
    assert np.allclose(given.home, with_home.home, atol=1e-12)


def test_assembly_failure_is_named(four_bar: ClosedChainKinematics) -> None:
    path = Path(four_bar.robot.source)
    far = path.with_name("four_bar_far.urdf")
    # a ground longer than coupler + rocker + crank: no assembly exists
    far.write_text(FOUR_BAR.replace(f'<origin xyz="{A} 0 0"/><parent link="ground"/>',
                                    '<origin xyz="2.0 0 0"/><parent link="ground"/>'))
    with pytest.raises(ConvergenceError, match="cannot assemble"):
        ClosedChainKinematics(load_robot(far, free_flyer=False))


def test_separate_tolerances_hold() -> None:
    name = "cassie_like"
    robot = load_robot(DATA / name / "robot.urdf", loops=DATA / name / "robot.yaml")
    kinematics = ClosedChainKinematics(robot, tolerance=1e-9, angle_tolerance=1e-12)
    q = kinematics.solve(kinematics.home_readings + 0.1)
    position, angle = _plain_loop_error(kinematics, q)
    assert position <= 1e-9 and angle <= 1e-12 * 1.01


def test_pose_ik_on_a_legged_robot() -> None:
    name = "cassie_like"
    robot = load_robot(DATA / name / "robot.urdf", loops=DATA / name / "robot.yaml")
    kinematics = ClosedChainKinematics(robot)
    truth = kinematics.home_readings + np.array([0.1, -0.05, 0.15, -0.2, 0.1])
    target = pin.SE3(kinematics.frame_placement("foot", truth))
    start = truth + np.array([0.03, 0.02, -0.03, 0.02, -0.02])
    readings = solve_pose_inverse_kinematics(kinematics, "foot", target, start)
    reached = kinematics.frame_placement("foot")
    assert np.linalg.norm(reached.translation - target.translation) < 1e-10
    assert np.linalg.norm(pin.log3(target.rotation.T @ reached.rotation)) < 1e-10
    assert np.allclose(readings, truth, atol=1e-8)
    # a pose five motors cannot reach: turned about the foot's own axis by 20 degrees
    turned = target * pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.radians(20.0)), np.zeros(3))
    with pytest.raises(UnreachablePoseError, match="out of reach|no convergence"):
        solve_pose_inverse_kinematics(kinematics, "foot", turned, truth)


@pytest.mark.parametrize("chordal", [False, True])
def test_loop_error_jacobians_against_finite_differences(chordal: bool) -> None:
    from delta_pin.loop_assembly import chordal_loop_errors, loop_errors

    name = "cassie_like"
    robot = load_robot(DATA / name / "robot.urdf", loops=DATA / name / "robot.yaml")
    model = robot.model
    data = model.createData()
    loops = [(model.getFrameId(loop.frame1), model.getFrameId(loop.frame2), loop.size)
             for loop in robot.loops]
    rows = sum(size for _, _, size in loops)

    def errors(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin.computeJointJacobians(model, data, q)
        if chordal:
            return chordal_loop_errors(model, data, loops)
        error, jacobian = np.zeros(rows), np.zeros((rows, model.nv))
        loop_errors(model, data, loops, error, jacobian)
        return error, jacobian

    rng = np.random.default_rng(5)
    q = pin.neutral(model)
    q[7:] = rng.uniform(-1.0, 1.0, model.nq - 7)  # loops open: far from any solution
    _, exact = errors(q)
    h = 1e-6
    for k in range(model.nv):
        v = np.zeros(model.nv)
        v[k] = h
        numeric = (errors(pin.integrate(model, q, v))[0] - errors(pin.integrate(model, q, -v))[0]) / (2 * h)
        assert np.allclose(exact[:, k], numeric, atol=1e-7), k


def test_far_readings_do_not_depend_on_the_call_before() -> None:
    name = "robot_delta"
    robot = load_robot(DATA / name / "robot.urdf", loops=DATA / name / "robot.yaml")
    kinematics = ClosedChainKinematics(robot)
    home = kinematics.home_readings
    target = home + np.array([-0.024, 0.115])
    results = []
    for before in (home + np.array([-0.204, 0.298]), home + np.array([0.25, -0.28]), home):
        kinematics.solve(home)
        kinematics.solve(before)
        kinematics.solve(target)
        results.append(kinematics.frame_placement("effector").homogeneous)
    # the measured frame is where it is whatever came before: readings more than one
    # continuation step from the last solve start from home. (Smaller moves still continue
    # from the last solve; on this linkage a sequence of them can reach another branch.)
    for other in results[1:]:
        assert np.allclose(other, results[0], atol=1e-10)
