"""The batched tree kinematics against plain Pinocchio, and the batched solve against one solve at a time.

``TreeBatch`` re-implements a tree's forward kinematics and point Jacobians in numpy for many
configurations at once; each figure is compared here with Pinocchio's own
(``computeJointJacobians``, ``updateFramePlacement``, ``getFrameJacobian``) row by row, on
models whose joint placements were moved at random. The batched Newton of
``frame_derivatives_many`` is compared with ``solve`` + ``frame_derivatives`` per row.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg.lapack import dgetrf

from delta_pin import ClosedChainKinematics, InvalidInputError, RowError, expand_keys, robot_parameters, to_si
from delta_pin.closed_chain import _rpy_jacobians
from delta_pin.robots import load_robot
from delta_pin.tree_batch import TreeBatch, log3_many, pivot_ratios


def _moved(model: pin.Model, rng) -> pin.Model:
    model = pin.Model(model)
    for j in range(1, model.njoints):
        model.jointPlacements[j] = model.jointPlacements[j] * pin.exp6(pin.Motion(rng.normal(size=6) * 0.05))
    for f in range(model.nframes):
        model.frames[f].placement = model.frames[f].placement * pin.exp6(pin.Motion(rng.normal(size=6) * 0.05))
    return model


def _unaligned_model() -> pin.Model:
    """A chain with unaligned revolute and prismatic axes, a free-flyer root and frames."""
    model = pin.Model()
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    a = model.addJoint(root, pin.JointModelRevoluteUnaligned(np.array([1.0, 2.0, -0.5]) / np.sqrt(5.25)),
                       pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.1), np.array([0.1, 0.0, 0.2])), "a")
    b = model.addJoint(a, pin.JointModelPrismaticUnaligned(np.array([0.0, -0.6, 0.8])),
                       pin.SE3(np.eye(3), np.array([0.0, 0.3, 0.0])), "b")
    c = model.addJoint(b, pin.JointModelRZ(), pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.5, 0.0), np.zeros(3)), "c")
    d = model.addJoint(a, pin.JointModelPY(), pin.SE3.Identity(), "d")
    for name, joint in (("tip_c", c), ("tip_d", d), ("on_a", a)):
        model.addFrame(pin.Frame(name, joint, pin.SE3(np.eye(3), np.array([0.05, -0.02, 0.1])), pin.FrameType.OP_FRAME))
    return model


def _models(ur5_urdf):
    yield "delta4", pin.Model(load_robot("delta4").model)
    yield "linear_delta", pin.Model(load_robot("linear_delta").model)
    yield "hexapod", pin.Model(load_robot("hexapod").model)
    yield "ur5", pin.buildModelFromUrdf(str(ur5_urdf), pin.JointModelFreeFlyer())
    yield "ur5 fixed base", pin.buildModelFromUrdf(str(ur5_urdf))
    yield "unaligned axes", _unaligned_model()


def test_tree_batch_equals_pinocchio_row_by_row(ur5_urdf):
    rng = np.random.default_rng(7)
    for label, nominal in _models(ur5_urdf):
        model = _moved(nominal, rng)
        tree = TreeBatch.build(model)
        assert tree is not None, label
        data = model.createData()
        q = np.array([pin.integrate(model, pin.neutral(model), rng.normal(size=model.nv)) for _ in range(5)])
        free_flyer = model.joints[1].shortname() == "JointModelFreeFlyer"
        if free_flyer:
            q[:, :7] = q[0, :7]  # the root is held: one placement for every row
        fids = tuple(range(model.nframes))
        placements = tree.forward(q)
        points = tree.frame_points(placements, fids)
        jacobians = tree.point_jacobians(tree.joint_axes(placements), points, fids, angular=True)
        columns = slice(6 if free_flyer else 0, model.nv)  # the held root's columns are zero
        for row in range(len(q)):
            pin.computeJointJacobians(model, data, q[row])
            for k, f in enumerate(fids):
                placement = pin.updateFramePlacement(model, data, f)
                expected = pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                assert np.allclose(points[row, k], placement.translation, atol=1e-12), (label, f)
                assert np.allclose(tree.frame_rotation(placements, f)[row], placement.rotation, atol=1e-12), (label, f)
                assert np.allclose(jacobians[row, k][:, columns], expected[:, columns], atol=1e-12), (label, f)
        assert not np.any(jacobians[..., :6]) or not free_flyer


def test_tree_batch_declines_joints_it_cannot_do():
    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    assert TreeBatch.build(model) is None


@pytest.mark.parametrize("size", [9, 36])
def test_pivot_ratios_match_lapack_getrf(size):
    rng = np.random.default_rng(2)
    matrices = rng.normal(size=(40, size, size))
    matrices[3, :, 4] = matrices[3, :, 1] * 2.0  # singular
    matrices[5] = 0.0
    matrices[7, 2] *= 1e-9  # badly scaled row
    got = pivot_ratios(matrices)
    for k, a in enumerate(matrices):
        lu, _, info = dgetrf(a)
        pivots = np.abs(np.diag(lu))
        expected = 0.0 if info != 0 or not pivots.max() else pivots.min() / pivots.max()
        assert got[k] == pytest.approx(expected, rel=1e-9, abs=1e-15), k


def _kinematics(name: str) -> tuple[ClosedChainKinematics, tuple[str, ...]]:
    robot = load_robot(name)
    extra = ("arm1_length_mm", "forearm2_length_mm", "forearm1_length_mm") if name == "delta4" else ()
    parameters = robot_parameters(robot, ("base", "offsets", "geometry", *extra))
    keys = tuple(parameters.keys)
    return ClosedChainKinematics(robot, parameters), keys


@pytest.mark.parametrize("name", ["delta4", "linear_delta", "hexapod"])
def test_batched_newton_equals_one_solve_at_a_time(name):
    """The second pass over the same readings runs the batched Newton from each row's last
    solution; it must give what solve + frame_derivatives give row by row."""
    kinematics, keys = _kinematics(name)
    rng = np.random.default_rng(11)
    home = kinematics.home_readings
    readings = home + rng.uniform(-0.05, 0.05, (25, home.size)) * (1.0 if name == "delta4" else 0.1)
    frame = {"delta4": "laser", "linear_delta": "effector", "hexapod": "platform"}[name]
    kinematics.frame_derivatives_many(frame, readings, keys)
    values = dict(zip(keys, rng.normal(size=len(keys)) * 1e-3))
    kinematics.set_parameters(values)
    assert kinematics._batch._tree is not None  # built by the first batch, refreshed since
    batch = kinematics.frame_derivatives_many(frame, readings, keys)
    reference, _ = _kinematics(name)
    reference.set_parameters(values)
    for row, reading in enumerate(readings):
        reference.solve(reading, warm_start=False)
        single = reference.frame_derivatives(frame, keys)
        got = batch[row]
        assert np.allclose(got.position, single.position, atol=1e-11), row
        assert np.allclose(got.rotation, single.rotation, atol=1e-11), row
        for field in ("d_position_d_parameters", "d_rotation_d_parameters", "d_position_d_actuated",
                      "d_rotation_d_actuated"):
            assert np.allclose(getattr(got, field), getattr(single, field), atol=1e-8), (row, field)


def test_batched_newton_falls_back_row_by_row_and_names_the_row():
    kinematics, keys = _kinematics("delta4")
    rng = np.random.default_rng(5)
    readings = np.column_stack([rng.uniform(-0.2, 0.5, (10, 3)), rng.uniform(-3.0, 3.0, 10)])
    first = kinematics.frame_derivatives_many("laser", readings, keys)
    # spoil one row's warm start: the batched Newton leaves it, solve() recovers it from home
    (stored,) = kinematics._batch.solutions.values()
    stored[4] = kinematics.home + 0.5
    solved_alone = []
    solve = kinematics.solve
    kinematics.solve = lambda reading: solved_alone.append(np.array(reading)) or solve(reading)
    again = kinematics.frame_derivatives_many("laser", readings, keys)
    del kinematics.solve
    assert len(solved_alone) == 1 and np.array_equal(solved_alone[0], readings[4])
    assert np.allclose(again.position, first.position, atol=1e-12)
    assert np.allclose(again.d_position_d_parameters, first.d_position_d_parameters, atol=1e-9)
    # the first arm 2 m longer: no row closes any more, and the first one is named
    kinematics.set_parameters(to_si({"arm1_length_mm": 2000.0}))
    with pytest.raises(RowError) as caught:
        kinematics.frame_derivatives_many("laser", readings, keys)
    assert caught.value.row == 0


def test_a_copied_kinematics_solves_its_batches_itself():
    """The batch is handed its kinematics at each call (it holds no reference back), so a deep
    copy has its own tree on its own model and gives the same numbers, and a shallow copy's
    batch leaves the original's last solution alone."""
    import copy

    kinematics, keys = _kinematics("delta4")
    readings = kinematics.home_readings + np.random.default_rng(3).uniform(-0.05, 0.05, (20, 4))
    kinematics.frame_derivatives_many("laser", readings, keys)
    twin = copy.deepcopy(kinematics)
    assert twin._batch._tree.model is twin.model and twin._batch._tree is not kinematics._batch._tree
    values = dict(zip(keys, np.random.default_rng(4).normal(size=len(keys)) * 1e-3))
    for k in (kinematics, twin):
        k.set_parameters(values)
    ours, theirs = (k.frame_derivatives_many("laser", readings, keys) for k in (kinematics, twin))
    assert np.array_equal(ours.position, theirs.position)
    assert np.array_equal(ours.d_position_d_parameters, theirs.d_position_d_parameters)
    shallow, last = copy.copy(kinematics), kinematics._last
    shallow.frame_placements_many("laser", readings + 1e-3)
    assert kinematics._last is last and shallow._last is not last


def test_derivatives_without_parameter_columns():
    """No key: only the readings' columns (a planner's or a simulator's question)."""
    kinematics, _ = _kinematics("delta4")
    readings = np.column_stack([np.linspace(0.1, 0.3, 10)[:, None].repeat(3, axis=1), np.zeros(10)])
    for batch in (kinematics.frame_derivatives_many("laser", readings, ()),
                  kinematics.frame_derivatives_many("laser", readings[:2], ())):
        assert batch.d_position_d_parameters.shape == (len(batch), 3, 0)
        kinematics.solve(readings[len(batch) - 1], warm_start=False)
        single = kinematics.frame_derivatives("laser", ())
        assert np.allclose(batch[len(batch) - 1].d_position_d_actuated, single.d_position_d_actuated, atol=1e-9)


def test_log3_many_equals_pinocchio():
    rng = np.random.default_rng(4)
    angles = [0.0, 1e-9, 3e-5, 2e-4, 0.3, 1.5, 2.9]
    axes = rng.normal(size=(len(angles), 3))
    rotations = np.array([pin.exp3(a * u / np.linalg.norm(u)) for a, u in zip(angles, axes)])
    w, jacobian, far = log3_many(rotations)
    assert not far.any()
    for k, r in enumerate(rotations):
        assert np.allclose(w[k], pin.log3(r), atol=1e-14), angles[k]
        # Pinocchio's Jlog3 itself is off by up to 2e-9 near 1e-4 rad (1 - cos cancels); the
        # series alpha = 1 - theta^2 / 12 is checked there instead
        assert np.allclose(jacobian[k], pin.Jlog3(r), atol=1e-12 if angles[k] >= 1e-2 or angles[k] < 1e-6 else 5e-9)
        theta = np.linalg.norm(w[k])
        series = (1 - theta**2 / 12) * np.eye(3) + np.outer(w[k], w[k]) / 12 + 0.5 * pin.skew(w[k])
        if theta < 1e-3:
            assert np.allclose(jacobian[k], series, atol=1e-13), angles[k]
    assert log3_many(pin.exp3(np.array([0.0, 0.0, 3.1]))[None])[2].all()


def test_the_speed_page_example_runs():
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "speed.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", page, re.S)
    scope: dict = {}
    exec(compile(code, "docs/speed.md", "exec"), scope)
    assert scope["positions"].shape == (50, 3) and scope["batch"].d_position_d_parameters.shape == (50, 3, 9)


@pytest.mark.parametrize("name", ["robot_delta", "cassie_like", "digit_like_2legs"])
def test_batched_newton_on_gepetto_robots_equals_one_solve_at_a_time(name):
    """Redundant loop equations (robot_delta: 18 for rank 9) and passive directions the loops
    leave free (cassie_like: held at home): the batch takes the same minimum-norm steps."""
    from pathlib import Path

    folder = Path(__file__).resolve().parent / "data" / name
    robot = load_robot(folder / "robot.urdf", loops=folder / "robot.yaml")
    parameters = robot_parameters(robot, ("offsets",))
    kinematics = ClosedChainKinematics(robot, parameters)
    assert kinematics._batch.tree() is not None
    frame = robot.model.frames[robot.model.nframes - 1].name
    readings = kinematics.home_readings + np.random.default_rng(0).uniform(-0.02, 0.02, (20, kinematics.home_readings.size))
    alone = []
    solve = kinematics.solve
    kinematics.solve = lambda reading, **options: alone.append(reading) or solve(reading, **options)
    kinematics.frame_derivatives_many(frame, readings)
    values = {parameters.keys[0]: 1e-3}
    kinematics.set_parameters(values)
    batch = kinematics.frame_derivatives_many(frame, readings)
    assert not alone, "every row was solved in the batch"
    reference = ClosedChainKinematics(robot, parameters)
    reference.set_parameters(values)
    for row, reading in enumerate(readings):
        q = reference.solve(reading, warm_start=False)
        single = reference.frame_derivatives(frame)
        assert np.allclose(batch.position[row], single.position, atol=1e-11), row
        assert np.allclose(batch.d_position_d_actuated[row], single.d_position_d_actuated, atol=1e-8), row
        assert np.allclose(batch.d_position_d_parameters[row], single.d_position_d_parameters, atol=1e-8), row
        assert np.abs(reference.loop_residual(q)).max() < 1e-9


@pytest.mark.parametrize("frame, keys", [
    ("tool0", None),  # every key moves the frame: each column is one (placement, key) pair
    ("upper_arm_link", None),  # the wrist's keys move nothing of it: their columns are zero
    ("shoulder_link", ("wrist_3_joint_px_mm", "wrist_3_joint_rz_deg")),  # no key moves it
])
def test_serial_derivatives_by_every_key_match_finite_differences(ur5_urdf, frame, keys):
    """A serial arm's frame derivatives by its full geometric model (no loops: the rows are
    written straight into the derivatives), against central differences of the placements."""
    robot = load_robot(ur5_urdf)
    every = expand_keys(robot, ("base", "offsets", "geometry"))
    keys = every if keys is None else keys
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, every))
    rng = np.random.default_rng(11)
    values = dict(zip(every, rng.normal(size=len(every)) * 1e-2))
    kinematics.set_parameters(values)
    readings = rng.uniform(-2.0, 2.0, size=(12, len(robot.actuated_joints)))
    batch = kinematics.frame_derivatives_many(frame, readings, keys)
    assert batch.d_position_d_parameters.shape == (12, 3, len(keys))
    step = 1e-6
    for column, key in enumerate(keys):
        moved = []
        for sign in (1.0, -1.0):
            kinematics.set_parameters({**values, key: values[key] + sign * step})
            moved.append(kinematics.frame_placements_many(frame, readings))
        kinematics.set_parameters(values)
        position = (moved[0][0] - moved[1][0]) / (2 * step)
        turn = np.array([pin.log3(up @ down.T) for up, down in zip(moved[0][1], moved[1][1])]) / (2 * step)
        assert np.allclose(batch.d_position_d_parameters[:, :, column], position, atol=1e-7), key
        assert np.allclose(batch.d_rotation_d_parameters[:, :, column], turn, atol=1e-7), key
    # the readings' columns against plain Pinocchio's frame Jacobian
    model, data = kinematics.model, kinematics.model.createData()
    fid = model.getFrameId(frame)
    for row, reading in enumerate(readings):
        kinematics.solve(reading)
        q = kinematics._last
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        jacobian = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, kinematics._act_v]
        assert np.allclose(batch.d_position_d_actuated[row], jacobian[:3], atol=1e-12)
        assert np.allclose(batch.d_rotation_d_actuated[row], jacobian[3:], atol=1e-12)


@pytest.mark.parametrize("name, frame", [("delta4", "laser"), ("linear_delta", "effector")])
def test_batched_point_loop_derivatives_match_finite_differences(name, frame):
    """Many rows through point loops (each pair's motion written straight into the loops'
    right-hand side), against central differences of the batched placements."""
    kinematics, keys = _kinematics(name)
    assert kinematics._points_only  # the point loops' path
    rng = np.random.default_rng(4)
    values = {key: rng.normal(0.0, 1e-3) for key in keys}
    kinematics.set_parameters(values)
    home = kinematics.home_readings
    readings = home + rng.uniform(-0.05, 0.05, size=(24, home.size))
    batch = kinematics.frame_derivatives_many(frame, readings, keys)
    step = 1e-6
    for column, key in enumerate(keys):
        moved = []
        for sign in (1.0, -1.0):
            kinematics.set_parameters({**values, key: values[key] + sign * step})
            moved.append(kinematics.frame_placements_many(frame, readings))
        kinematics.set_parameters(values)
        position = (moved[0][0] - moved[1][0]) / (2 * step)
        turn = np.array([pin.log3(up @ down.T) for up, down in zip(moved[0][1], moved[1][1])]) / (2 * step)
        assert np.allclose(batch.d_position_d_parameters[:, :, column], position, atol=1e-6), key
        assert np.allclose(batch.d_rotation_d_parameters[:, :, column], turn, atol=1e-6), key


def test_stacked_rpy_jacobians_equal_pinocchio_bit_for_bit():
    """The derivatives' rpy Jacobians of many placements at once against Pinocchio's, angle by angle."""
    rng = np.random.default_rng(8)
    angles = rng.normal(size=(500, 6)) * 10.0 ** rng.uniform(-9, 0.5, size=(500, 1))
    local, world = _rpy_jacobians(angles)
    for row, e in enumerate(angles):
        assert np.array_equal(local[row], pin.rpy.computeRpyJacobian(e[:3], pin.LOCAL))
        assert np.array_equal(world[row], pin.rpy.computeRpyJacobian(e[3:], pin.WORLD))


def test_warm_starts_from_another_kinematics_give_the_cold_solutions():
    """A kinematics of the same robot under another parameter set, started from the first one's
    batches, solves the same rows as one started from home; another robot is refused."""
    first, keys = _kinematics("delta4")
    readings = first.home_readings + np.linspace(-0.2, 0.2, 40)[:, None] * [1.0, -0.5, 0.3, 1.0]
    first.frame_derivatives_many("laser", readings, keys)
    robot = first.robot
    wider = ("base", "offsets")
    seeded = ClosedChainKinematics(robot, robot_parameters(robot, wider))
    cold = ClosedChainKinematics(robot, robot_parameters(robot, wider))
    seeded.warm_starts_from(first)
    values = {key: 1e-4 for key in seeded.parameters.keys}
    for kinematics in (seeded, cold):
        kinematics.set_parameters(values)
    warm = seeded.frame_derivatives_many("laser", readings)
    home = cold.frame_derivatives_many("laser", readings)
    assert np.allclose(warm.position, home.position, atol=1e-11)
    assert np.allclose(warm.d_position_d_parameters, home.d_position_d_parameters, atol=1e-9)
    other, _ = _kinematics("linear_delta")
    with pytest.raises(InvalidInputError, match="joints differ"):
        other.warm_starts_from(first)


def test_a_batch_longer_than_a_block_gives_each_row_and_names_a_bad_row_by_its_index():
    """Rows are solved in blocks of ``_BATCH_BLOCK``: a row of the second block is what one
    ``solve`` gives, and a row there that cannot close is named by its index in the whole batch."""
    from delta_pin.chain_batch import _BATCH_BLOCK

    kinematics, keys = _kinematics("delta4")
    rng = np.random.default_rng(11)
    readings = kinematics.home_readings + rng.uniform(-0.05, 0.05, (_BATCH_BLOCK + 76, 4))
    positions, _ = kinematics.frame_placements_many("laser", readings)
    for row in (0, _BATCH_BLOCK - 1, _BATCH_BLOCK, _BATCH_BLOCK + 75):
        alone = ClosedChainKinematics(kinematics.robot, kinematics.parameters)
        alone.solve(readings[row])
        assert np.allclose(positions[row], alone.frame_placement("laser").translation, atol=1e-11)
    bad = readings.copy()
    bad[_BATCH_BLOCK + 26] = (3.1, 0.0, 0.0, 0.0)  # beyond the reach of the first arm's loop
    with pytest.raises(RowError) as caught:
        kinematics.frame_placements_many("laser", bad)
    assert caught.value.row == _BATCH_BLOCK + 26


def _counting_passes(kinematics: ClosedChainKinematics) -> list[int]:
    """The rows of each tree pass the kinematics' batch makes from now on."""
    tree = kinematics._batch.tree()
    passes: list[int] = []
    forward = tree.forward

    def counted(q):
        passes.append(len(q))
        return forward(q)

    tree.forward = counted
    return passes


@pytest.mark.parametrize("name, frame", [("delta4", "laser"), ("linear_delta", "effector")])
def test_a_batch_under_moved_parameters_starts_from_its_predicted_solutions(name, frame):
    """After a batch's derivatives, the same rows under slightly moved parameters start from the
    first-order prediction ``dq_p = -C_p^-1 (dr/dpi) dpi``: one tree pass finds every loop closed,
    and the rows are those of a cold solve. A move the derivatives' keys do not span, or
    solutions stored since without derivatives, leave no predictor: Newton takes its steps."""
    kinematics, keys = _kinematics(name)
    rng = np.random.default_rng(3)
    home = kinematics.home_readings
    readings = home + rng.uniform(-0.05, 0.05, (30, home.size)) * (1.0 if name == "delta4" else 0.1)
    values = dict(zip(keys, rng.normal(size=len(keys)) * 1e-3))
    fitted = keys[6:15]  # the joint offsets and the first arm's placement: all move the loops
    kinematics.set_parameters(values)
    kinematics.frame_derivatives_many(frame, readings, fitted)
    passes = _counting_passes(kinematics)
    reference, _ = _kinematics(name)

    def solved_again(moved: dict[str, float]) -> tuple[np.ndarray, int]:
        kinematics.set_parameters(moved)
        passes.clear()
        batch = kinematics.frame_derivatives_many(frame, readings, fitted)
        reference.set_parameters(moved)
        for row, reading in enumerate(readings):
            reference.solve(reading, warm_start=False)
            single = reference.frame_derivatives(frame, fitted)
            assert np.allclose(batch[row].position, single.position, atol=1e-11), row
            assert np.allclose(batch[row].d_position_d_parameters, single.d_position_d_parameters, atol=1e-8), row
        return len(passes)

    values = {**values, **{key: values[key] + 1e-8 * (k + 1) for k, key in enumerate(fitted)}}
    assert solved_again(values) == 1
    values = {**values, fitted[0]: values[fitted[0]] - 2e-8}
    assert solved_again(values) == 1  # predicted from the last derivatives, not the first
    values = {**values, keys[-1]: values[keys[-1]] + 1e-8}  # not a derivatives' key: not predicted
    assert solved_again(values) >= 2
    values = {**values, fitted[1]: values[fitted[1]] + 1e-8}
    kinematics.set_parameters(values)
    kinematics.frame_placements_many(frame, readings)  # new solutions, no derivatives: no predictor
    values = {**values, fitted[1]: values[fitted[1]] + 1e-8}
    assert solved_again(values) >= 2
    assert solved_again({**values, fitted[2]: values[fitted[2]] + 1e-8}) == 1


@pytest.mark.parametrize("frame", ["laser", "forearm_1"])  # the platform, and a link the passive joints turn
def test_a_frame_whose_loops_closed_within_the_tolerance_is_where_they_close_exactly(frame):
    """Rows the predictor puts within the tolerance take no Newton step: their loops are left open
    by up to 1e-12 m. Their frame comes where the last step would put it (``-J_p C_p^-1 r``), the
    placement of a solve converged to 1e-15, so the residuals carry no leftover of the loops."""
    kinematics, readings, values, fitted = _delta4_derivatives_once(5, 20, frame)
    passes = _counting_passes(kinematics)
    values = {**values, **{key: values[key] + 1e-7 * (k + 1) for k, key in enumerate(fitted)}}
    kinematics.set_parameters(values)
    batch = kinematics.frame_derivatives_many(frame, readings, fitted)
    assert len(passes) == 1
    solved = next(reversed(kinematics._batch.solutions.values()))
    leftover = max(np.abs(kinematics.loop_residual(q)).max() for q in solved)
    assert 1e-14 < leftover <= kinematics.tolerance  # open by more than the check below allows
    exact, _ = _kinematics("delta4")
    exact.tolerance = 1e-15
    exact.set_parameters(values)
    for row, reading in enumerate(readings):
        exact.solve(reading, warm_start=False)
        placement = exact.frame_placement(frame)
        assert np.abs(batch.position[row] - placement.translation).max() < 5e-15, row
        assert np.abs(batch.rotation[row] - placement.rotation).max() < 5e-15, row


def test_a_predictor_is_kept_up_to_its_size_limit(monkeypatch):
    """A batch's predictor (its passive joints' sensitivities to the keys) is kept while it takes at most
    ``_PREDICTOR_BYTES``; one byte less and the next batch starts from its last solutions."""
    import delta_pin.chain_batch as chain_batch

    kinematics, keys = _kinematics("delta4")
    readings = kinematics.home_readings + np.random.default_rng(2).uniform(-0.05, 0.05, (12, 4))
    fitted = keys[6:15]
    kinematics.frame_derivatives_many("laser", readings, fitted)
    (_, _, sensitivity), = kinematics._batch._predictors.values()
    size = sensitivity.nbytes
    passes = _counting_passes(kinematics)
    for limit, expected in ((size, 1), (size - 1, 2)):
        monkeypatch.setattr(chain_batch, "_PREDICTOR_BYTES", limit)
        kinematics.set_parameters({key: 1e-8 * (k + 1) + limit * 1e-20 for k, key in enumerate(fitted)})
        kinematics.frame_derivatives_many("laser", readings, fitted)  # keeps its predictor, or not
        kinematics.set_parameters({key: 2e-8 * (k + 1) + limit * 1e-20 for k, key in enumerate(fitted)})
        passes.clear()
        kinematics.frame_derivatives_many("laser", readings, fitted)
        assert len(passes) == expected, limit


def test_stacked_rpy_matrices_equal_pinocchio():
    """The placements' rotations of many rpy angles at once against Pinocchio's ``rpyToMatrix``
    (to rounding: its quaternion products round differently), and the identity exactly at zero."""
    from delta_pin.closed_chain import _rpy_matrices

    rng = np.random.default_rng(9)
    angles = rng.normal(size=(500, 3)) * 10.0 ** rng.uniform(-9, 0.5, size=(500, 1))
    stacked = _rpy_matrices(angles)
    for row, (r, p, y) in enumerate(angles):
        assert np.abs(stacked[row] - pin.rpy.rpyToMatrix(r, p, y)).max() <= 1e-15, row
    assert np.array_equal(_rpy_matrices(np.zeros((2, 3))), np.broadcast_to(np.eye(3), (2, 3, 3)))


def _delta4_derivatives_once(seed: int, rows: int, frame: str):
    """The Delta 4 under random parameter values (1e-3 SI), its ``frame``'s derivatives by the
    joint offsets and the first arm's placement computed once on ``rows`` random readings (so the
    batch keeps its solutions and predictor). Returns the kinematics, the readings, the values and
    the fitted keys."""
    kinematics, keys = _kinematics("delta4")
    rng = np.random.default_rng(seed)
    readings = kinematics.home_readings + rng.uniform(-0.05, 0.05, (rows, 4))
    values = dict(zip(keys, rng.normal(size=len(keys)) * 1e-3))
    fitted = keys[6:15]
    kinematics.set_parameters(values)
    kinematics.frame_derivatives_many(frame, readings, fitted)
    return kinematics, readings, values, fitted


def _unconfirmed_case(allow: bool):
    """The Delta 4's derivatives on 30 rows, then again after a parameter step large enough that
    the predictor leaves loop errors of about 1e-4 m (Newton's steps: 1e-4, 1e-8, 1e-16 m), the
    last solve with ``allow_unconfirmed_step`` as given. Returns the kinematics, the rows' readings,
    the moved values, the fitted keys, the last batch and its tree passes."""
    kinematics, readings, values, fitted = _delta4_derivatives_once(21, 30, "laser")
    moved = {**values, **{key: values[key] + 2e-3 * (-1) ** k for k, key in enumerate(fitted)}}
    kinematics.set_parameters(moved)
    passes = _counting_passes(kinematics)
    kinematics.allow_unconfirmed_step = allow
    batch = kinematics.frame_derivatives_many("laser", readings, fitted)
    kinematics.allow_unconfirmed_step = False
    return kinematics, readings, moved, fitted, batch, passes


def test_an_unconfirmed_last_step_saves_a_pass_and_leaves_the_frame_where_the_loops_close():
    """A fit's trial point: Newton's last step, predicted within the tolerance by the quadratic
    convergence of the step before, is taken without the pass that confirms it. The frame is then
    where the closed loops put it to 1e-12 m (a solve to 1e-15, row by row), the derivatives those
    of the configuration before the step (within 1e-6 of the largest), the stored solutions closed
    within the tolerance; without leave, the same rows take the confirming pass and are exact."""
    confirmed, readings, values, fitted, exact_batch, exact_passes = _unconfirmed_case(False)
    kinematics, _, _, _, batch, passes = _unconfirmed_case(True)
    assert len(exact_passes) == 3 and not confirmed.took_unconfirmed_step
    assert len(passes) == 2 and kinematics.took_unconfirmed_step
    reference, _ = _kinematics("delta4")
    reference.tolerance = 1e-15
    reference.set_parameters(values)
    for row, reading in enumerate(readings):
        reference.solve(reading, warm_start=False)
        single = reference.frame_derivatives("laser", fitted)
        assert np.abs(exact_batch.position[row] - single.position).max() < 5e-15, row
        assert np.abs(batch.position[row] - single.position).max() < 1e-12, row
        assert np.abs(batch.rotation[row] - single.rotation).max() < 1e-12, row
        for name in ("d_position_d_parameters", "d_rotation_d_parameters", "d_position_d_actuated"):
            want, got = getattr(single, name), getattr(batch[row], name)
            assert np.abs(getattr(exact_batch[row], name) - want).max() <= 1e-8 * np.abs(want).max(), (row, name)
            assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max(), (row, name)
    solved = next(reversed(kinematics._batch.solutions.values()))
    assert max(np.abs(kinematics.loop_residual(q)).max() for q in solved) <= kinematics.tolerance


def test_an_unconfirmed_step_is_taken_only_within_its_margin_and_its_largest_error(monkeypatch):
    """The last step goes unconfirmed only when every row still moving passes both limits:
    ``UNCONFIRMED_MARGIN e^3 / e_before^2`` within the tolerance and ``e`` at most
    ``UNCONFIRMED_ERROR``; each limit just on either side of the rows' worst value."""
    import delta_pin.chain_batch as chain_batch

    norms: list[np.ndarray] = []
    evaluate = chain_batch.ChainBatch._evaluate

    def recorded(k, tree, fids, q):
        out = evaluate(k, tree, fids, q)
        norms.append(np.abs(out[4]).max(axis=1))
        return out

    monkeypatch.setattr(chain_batch.ChainBatch, "_evaluate", staticmethod(recorded))
    kinematics, *_ = _unconfirmed_case(False)
    before, last = norms[-3], norms[-2]  # the passes before the last step, of the confirmed solve
    moving = last > kinematics.tolerance
    assert moving.any() and np.all(before[moving] > kinematics.tolerance)
    margin = kinematics.tolerance * float(np.min(before[moving] ** 2 / last[moving] ** 3))
    largest = float(last[moving].max())
    cases = (  # (the limit tested, its worst value, the other limit held where it passes)
        ("UNCONFIRMED_MARGIN", margin, ("UNCONFIRMED_ERROR", 2.0 * largest)),
        ("UNCONFIRMED_ERROR", largest, ("UNCONFIRMED_MARGIN", 0.0)),
    )
    for name, worst, (other, passing) in cases:
        monkeypatch.setattr(chain_batch, other, passing)
        # the margin passes at or below its worst value, the largest error at or above its own
        for value, taken in ((worst * (1.0 - 1e-9), name == "UNCONFIRMED_MARGIN"),
                             (worst * (1.0 + 1e-9), name == "UNCONFIRMED_ERROR")):
            monkeypatch.setattr(chain_batch, name, value)
            kinematics, *_, passes = _unconfirmed_case(True)
            assert kinematics.took_unconfirmed_step is taken, (name, value)
            assert len(passes) == (2 if taken else 3), (name, value)


def _passive_systems(kinematics: ClosedChainKinematics, matrices: np.ndarray) -> np.ndarray:
    """Loop Jacobians (R, loop rows, nv) whose passive columns are ``matrices`` (R, n, n)."""
    jacobian = np.zeros((len(matrices), matrices.shape[1], kinematics.model.nv))
    jacobian[..., kinematics._passive_v] = matrices
    return jacobian


def test_the_regularity_test_through_the_inverse_gives_the_pivots_verdict_on_every_row():
    """With the inverse at hand the pivots are bounded without the LU; the rows the bound cannot
    clear take the LU. Rows from well conditioned to singular (smallest singular value 1 to
    1e-9), the pivot ratio on both sides of the limit: the verdicts equal the pivots' on each row,
    the bound never exceeds the ratio, and the inverse is LAPACK's; an exactly singular row leaves
    no inverse and the pivots judge every row."""
    from delta_pin.chain_batch import ChainBatch
    from delta_pin.loop_assembly import SINGULAR_TOLERANCE

    kinematics, _ = _kinematics("delta4")
    n = kinematics._passive_v.size
    rng = np.random.default_rng(8)
    smallest = 10.0 ** rng.uniform(-9, 0, 400)
    u = np.linalg.qr(rng.normal(size=(400, n, n)))[0]
    v = np.linalg.qr(rng.normal(size=(400, n, n)))[0]
    values = np.concatenate([np.ones((400, n - 1)), smallest[:, None]], axis=1)
    matrices = (u * values[:, None, :]) @ v.transpose(0, 2, 1)
    ratios = pivot_ratios(matrices)
    assert (ratios > SINGULAR_TOLERANCE).any() and (ratios <= SINGULAR_TOLERANCE).any()
    regular, inverse = ChainBatch._regular(kinematics, _passive_systems(kinematics, matrices), invert=True)
    assert np.array_equal(regular, ratios > SINGULAR_TOLERANCE)
    assert np.array_equal(inverse, np.linalg.inv(matrices))
    least = 1.0 / (n * 2.0 ** (n - 1) * np.abs(inverse).sum(axis=2).max(axis=1) * np.abs(matrices).max(axis=(1, 2)))
    assert np.all(least <= ratios) and (least > 2 * SINGULAR_TOLERANCE).any()
    matrices[7, :, 0] = 0.0
    regular, inverse = ChainBatch._regular(kinematics, _passive_systems(kinematics, matrices), invert=True)
    assert inverse is None and np.array_equal(regular, pivot_ratios(matrices) > SINGULAR_TOLERANCE)
    assert not regular[7]
    regular, inverse = ChainBatch._regular(kinematics, _passive_systems(kinematics, matrices[:7]))
    assert inverse is None and np.array_equal(regular, ratios[:7] > SINGULAR_TOLERANCE)


def test_a_row_the_batch_leaves_gets_its_own_inverse_for_its_derivatives(monkeypatch):
    """A row the batch hands to ``solve`` (here: judged singular, its inverse spoiled) is written
    back with its own ``C_p^-1``: its derivatives are those of one solve at a time."""
    from delta_pin.chain_batch import ChainBatch

    regular = ChainBatch._regular

    def spoiled(k, newton_jacobian, invert=False):
        verdict, inverse = regular(k, newton_jacobian, invert)
        verdict = verdict.copy()
        verdict[3] = False
        if inverse is not None:
            inverse[3] = 0.0
        return verdict, inverse

    kinematics, keys = _kinematics("delta4")
    rng = np.random.default_rng(12)
    readings = kinematics.home_readings + rng.uniform(-0.05, 0.05, (12, 4))
    fitted = keys[6:15]
    kinematics.frame_derivatives_many("laser", readings, fitted)
    monkeypatch.setattr(ChainBatch, "_regular", staticmethod(spoiled))
    values = {key: 1e-4 * (k + 1) for k, key in enumerate(fitted)}
    kinematics.set_parameters(values)
    batch = kinematics.frame_derivatives_many("laser", readings, fitted)
    reference, _ = _kinematics("delta4")
    reference.set_parameters(values)
    reference.solve(readings[3], warm_start=False)
    single = reference.frame_derivatives("laser", fitted)
    assert np.abs(batch[3].position - single.position).max() < 1e-12
    for name in ("d_position_d_parameters", "d_rotation_d_parameters", "d_position_d_actuated"):
        want = getattr(single, name)
        assert np.abs(getattr(batch[3], name) - want).max() <= 1e-9 * np.abs(want).max(), name
