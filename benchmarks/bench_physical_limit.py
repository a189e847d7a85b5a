"""The fit against the physical limit: its time per iteration over the model evaluations it cannot avoid.

Every iteration of a fit must evaluate the model at every pose: for a tree (a serial arm), one
forward kinematics with the measured frame's placement and Jacobian per pose; for a closed chain,
the same plus the loop solve (the loop anchors' points and Jacobians and one Newton step of the
passive joints, from the last solution). That cost, measured in the same run, is the bound; the
script prints, against it:

* one residual + Jacobian evaluation of ``CalibrationProblem.evaluate`` (new parameter values
  each time, so nothing is cached);
* one iteration of the fit: the last fit's own time (its start check and the solver, as
  ``FitResult.time_s`` reports it) over its evaluations;
* the whole ``CalibrationProblem.solve`` (observability at the start and at the solution, the
  fit, the statistics, the outlier test and the absorption analysis) divided by the solver's
  evaluations, and by all the evaluations the solve makes.

The bound is the faster of two ways of doing the unavoidable work: a plain Python loop over the
poses calling Pinocchio (``computeJointJacobians``, ``updateFramePlacement``, ``getFrameJacobian``:
``forwardKinematics`` alone leaves the joint Jacobians stale), and delta-pin's batched numpy tree
evaluator (:class:`delta_pin.tree_batch.TreeBatch`) over all poses at once. The script says which.

Cases: the UR10 of example-robot-data, full geometric model (``base``, ``offsets``, ``geometry``:
48 keys, of which the 26 the data separate are identified, as ``--drop-unobservable`` keeps them)
on 80 marker poses, then 1000 (``--poses``: what a fixed cost per evaluation weighs as the poses
grow); and the Delta 4 of the example ``examples/delta4_laser`` (600 plane distances and 32 rim
crossings, base and offsets).
Medians of ``--repeat`` runs; on a shared machine only the ratios are worth reading.
``--profile`` adds where a solve's time goes (cProfile, by own time). With several ``--poses``, the
UR10's fit iteration is also split into a fixed part and a part per pose (a line through the
sizes), and the script says from how many poses the iteration can be within 3x the bound.

    python benchmarks/bench_physical_limit.py [--repeat 15] [--poses 80 1000] [--profile] [--no-delta | --no-ur10]
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import os
import pstats
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "examples" / "delta4_laser"))

from bench_threads import build, ur10_urdf  # noqa: E402

from delta_pin import ClosedChainKinematics, expand_keys, robot_parameters, unit_scale  # noqa: E402
from delta_pin.robots import load_robot  # noqa: E402
from identification.project.problem import CalibrationProblem  # noqa: E402

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def configurations(problem: CalibrationProblem) -> list[tuple[str, np.ndarray]]:
    """Per measured frame, the full configurations (P, nq) of the rows of every file that measures
    it (one batch: the fastest way to do the work), solved by the problem's kinematics at the
    nominal parameters (closed loops included)."""
    kinematics = problem.kinematics
    kinematics.set_parameters(problem._robot_values(np.zeros(len(problem.keys))))
    out = []
    for data in problem.data:
        if kinematics._loop_frames:
            kinematics.frame_placements_many(data.measurement.frame, data.actuated)
            solved = kinematics._batch.solutions[kinematics._batch._solutions_of(data.actuated)[1]]
        else:
            solved = np.array(np.broadcast_to(kinematics.home, (len(data), kinematics.model.nq)))
            if kinematics.robot.free_flyer:
                solved[:, :7] = pin.SE3ToXYZQUAT(kinematics.base_placement())
            solved[:, kinematics._act_q] = data.actuated
        out.append((data.measurement.frame, solved))
    frames = dict.fromkeys(frame for frame, _ in out)
    return [(frame, np.concatenate([q for f, q in out if f == frame])) for frame in frames]


def pinocchio_loop(problem: CalibrationProblem, cases: list[tuple[str, np.ndarray]]) -> Callable[[int], None]:
    """The unavoidable work, pose by pose in Pinocchio: the joint Jacobians, the measured frame's
    placement and Jacobian and, with loops, each anchor's, and one Newton step of the passive joints."""
    kinematics = problem.kinematics
    model, data = kinematics.model, kinematics.model.createData()
    loops = kinematics._loop_frames
    passive = kinematics._passive_v
    rows = sum(size for _, _, size in loops)
    prepared = [(model.getFrameId(frame), q) for frame, q in cases]

    def run(_: int) -> None:
        for fid, configurations in prepared:
            for q in configurations:
                pin.computeJointJacobians(model, data, q)
                pin.updateFramePlacement(model, data, fid)
                pin.getFrameJacobian(model, data, fid, _LWA)
                if not loops:
                    continue
                error = np.empty(rows)
                jacobian = np.empty((rows, model.nv))
                row = 0
                for f1, f2, size in loops:
                    p1 = pin.updateFramePlacement(model, data, f1).translation
                    p2 = pin.updateFramePlacement(model, data, f2).translation
                    error[row:row + 3] = p1 - p2
                    jacobian[row:row + size] = (pin.getFrameJacobian(model, data, f1, _LWA)
                                                - pin.getFrameJacobian(model, data, f2, _LWA))[:size]
                    row += size
                np.linalg.solve(jacobian[:, passive], error)

    return run


def batched_tree(problem: CalibrationProblem, cases: list[tuple[str, np.ndarray]]) -> Callable[[int], None]:
    """The same work for all poses at once with the batched numpy tree evaluator."""
    kinematics = problem.kinematics
    tree = kinematics._batch.tree()
    loops = kinematics._loop_frames
    passive = kinematics._passive_v
    prepared = [((kinematics.robot.frame_id(frame), *kinematics._anchor_list), q) for frame, q in cases]

    def run(_: int) -> None:
        for fids, q in prepared:
            placements = tree.forward(q)
            points = tree.frame_points(placements, fids)
            axes = tree.joint_axes(placements)
            tree.frame_rotation(placements, fids[0])
            tree.point_jacobians(axes, points[:, :1], fids[:1], angular=True)
            if loops:
                ends = tree.point_jacobians(axes, points[:, 1:], fids[1:])
                jacobian = (ends[:, 0::2] - ends[:, 1::2]).reshape(len(q), -1, kinematics.model.nv)
                error = (points[:, 1::2] - points[:, 2::2]).reshape(len(q), -1)
                np.linalg.solve(jacobian[..., passive], error[..., None])

    return run


def ur10_problem(poses: int) -> CalibrationProblem:
    """The UR10's full geometric model (base, offsets, geometry: every key) on ``poses`` marker points."""
    data = build(poses).data
    robot = load_robot(ur10_urdf())
    keys = expand_keys(robot, ("base", "offsets", "geometry"))
    return CalibrationProblem(ClosedChainKinematics(robot, robot_parameters(robot, keys)), data, keys, {}, {}, {})


def delta4_problem(folder: Path) -> CalibrationProblem:
    """The example ``delta4_laser`` project, its data simulated into ``folder``."""
    import generate_data

    from identification.project.project_file import load_project

    shutil.copy(HERE.parent / "examples" / "delta4_laser" / "calibration.toml", folder / "calibration.toml")
    with contextlib.redirect_stdout(io.StringIO()):
        generate_data.main(["--out", str(folder)])
    return load_project(folder / "calibration.toml").problem()


def _per_call(fun: Callable[[int], object], calls: int) -> float:
    """Wall time of one call of ``fun``, from ``calls`` calls in a row, in [s]."""
    start = time.perf_counter()
    for i in range(calls):
        fun(i)
    return (time.perf_counter() - start) / calls


def _evaluations_of_a_solve(problem: CalibrationProblem) -> int:
    """How many times a solve evaluates residuals and Jacobian (the fits, the observability
    analyses, the absorption analysis), counted on every problem the solve builds; an evaluation
    the problem kept (the same point asked again) does not count."""
    count = [0]
    evaluate = CalibrationProblem.evaluate

    def counted(self, x, keys=None, **options):
        remembered = getattr(self, "_remembered", None)  # (the code before c66a635: the last one only)
        if remembered is None:
            memo = self.__dict__.get("_memo")
            kept = memo if memo is not None and np.array_equal(memo[0], x) else None
        else:
            kept = remembered(x)
        count[0] += keys is not None or kept is None or kept[2] is None
        return evaluate(self, x, keys, **options)

    CalibrationProblem.evaluate = counted
    try:
        problem.solve(drop_unobservable=True)
    finally:
        CalibrationProblem.evaluate = evaluate
    return count[0]


def measure(name: str, problem: CalibrationProblem, repeat: int, profile: bool) -> dict[str, float]:
    """Print the bound, one evaluation and the solve per evaluation, each against the bound."""
    cases = configurations(problem)
    poses = sum(len(q) for _, q in cases)
    bounds = {"Pinocchio loop": pinocchio_loop(problem, cases), "batched tree": batched_tree(problem, cases)}
    solution = problem.solve(drop_unobservable=True)
    fitted = solution.problem
    x_fit = np.array([solution.fit.estimates[k] * unit_scale(k) for k in fitted.keys])
    calls = max(1, int(round(2000 / poses)))  # a few ms of work per figure and round
    # interleaved rounds, so that the machine's load hits every figure alike; medians over rounds
    figures: dict[str, list[float]] = {key: [] for key in (*bounds, "evaluate", "iteration", "solve")}
    for i in range(repeat):
        for label, run in bounds.items():
            figures[label].append(_per_call(run, calls))
        figures["evaluate"].append(_per_call(lambda k: fitted.evaluate(x_fit * (1.0 + 1e-9 * (i * calls + k + 1))),
                                             calls))
        start = time.perf_counter()
        fit = problem.solve(drop_unobservable=True).fit
        figures["solve"].append(time.perf_counter() - start)
        figures["iteration"].append(fit.time_s / fit.evaluations)
    med = {key: statistics.median(values) for key, values in figures.items()}
    label = min(bounds, key=med.get)
    bound = med[label]
    evaluations = solution.fit.evaluations
    every = _evaluations_of_a_solve(problem)
    print(f"{name}: {poses} poses, {len(problem.keys)} keys ({len(fitted.keys)} identified); a solve makes "
          f"{every} evaluations, {evaluations} of them the last fit's solver")
    for key in bounds:
        print(f"  bound, {key:<15} {med[key] * 1e6:9.0f} us ({med[key] / poses * 1e6:.2f} us a pose)"
              + ("  <- the bound" if key == label else ""))
    print(f"  one evaluation          {med['evaluate'] * 1e6:9.0f} us  {med['evaluate'] / bound:6.2f} x the bound")
    print(f"  one fit iteration       {med['iteration'] * 1e6:9.0f} us  {med['iteration'] / bound:6.2f} x the bound "
          "(the last fit's time over its evaluations)")
    per = med["solve"] / evaluations
    print(f"  solve / evaluations     {per * 1e6:9.0f} us  {per / bound:6.2f} x the bound "
          f"(solve {med['solve'] * 1e3:.2f} ms over the solver's {evaluations}; "
          f"{med['solve'] / every / bound:.2f} x over all {every})")
    if profile:
        profiler = cProfile.Profile()
        profiler.enable()
        for _ in range(repeat):
            problem.solve(drop_unobservable=True)
        profiler.disable()
        out = io.StringIO()
        pstats.Stats(profiler, stream=out).sort_stats("tottime").print_stats(15)
        print("\n".join(line for line in out.getvalue().splitlines()[6:] if line.strip()))
    return {"evaluate": med["evaluate"] / bound, "iteration": med["iteration"] / bound, "solve": per / bound,
            "poses": poses, "bound_s": bound, "iteration_s": med["iteration"]}


def fixed_part(cases: list[dict[str, float]]) -> None:
    """Print a fit iteration's time as a fixed part plus a part per pose (least squares over the
    cases), the bound's per pose, and from how many poses the iteration can be within 3x the bound."""
    poses = np.array([c["poses"] for c in cases], dtype=float)
    slope, fixed = np.polyfit(poses, [c["iteration_s"] for c in cases], 1)
    bound = float(np.median([c["bound_s"] / c["poses"] for c in cases]))
    print(f"UR10 fit iteration over {len(cases)} sizes: {fixed * 1e6:.0f} us whatever the poses + "
          f"{slope * 1e6:.2f} us a pose; the bound {bound * 1e6:.2f} us a pose")
    smallest = poses.min()
    print(f"  the fixed part alone is {fixed / (bound * smallest):.2f} x the bound at {smallest:.0f} poses, "
          f"{fixed / (bound * 80):.2f} x at 80; " + (
              f"within 3x the bound from {fixed / (3 * bound - slope):.0f} poses on" if 3 * bound > slope
              else "the part per pose alone is above 3x the bound"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15, help="rounds of each figure, median (default %(default)s)")
    parser.add_argument("--poses", type=int, nargs="+", default=[80, 1000],
                        help="UR10 marker poses, one case each (default %(default)s)")
    parser.add_argument("--profile", action="store_true", help="where a solve's time goes (cProfile)")
    parser.add_argument("--no-delta", action="store_true", help="the UR10 only")
    parser.add_argument("--no-ur10", action="store_true", help="the Delta 4 only")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    ur10 = [measure("UR10 full geometric model", ur10_problem(poses), args.repeat, args.profile)
            for poses in (() if args.no_ur10 else args.poses)]
    if len(ur10) > 1:
        fixed_part(ur10)
    if not args.no_delta:
        with tempfile.TemporaryDirectory() as folder:
            measure("Delta 4, plane and rims (examples/delta4_laser)", delta4_problem(Path(folder)), args.repeat,
                    args.profile)


if __name__ == "__main__":
    main()
