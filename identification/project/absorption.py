"""Set-up values the identified keys absorb: what no misfit test can see.

A plane 20 mm lower than stated, a probe tip 5 mm off, a tracker's placement guessed wrong: if an
identified key can move the model exactly as that error moves it, the fit takes the error into
the key and the residuals stay at the noise, so no misfit test can tell. This module says which.

For every set-up value ``s`` a measurement entry holds as stated (its kind's
:meth:`~identification.measurements.Measurement.setup_values`: a plane's offset and tilts, a
cylinder's centre and radius, a point on the frame; and the placement keys of the instrument's
frame and of its observer that are not identified), the column ``c = dr/ds`` of the weighted
residuals per unit of ``s`` is compared with the solution's weighted Jacobian ``J``:
``a = argmin |J a - c|`` is how the estimates move when the true ``s`` is one unit more than the
stated one (to first order: the fit then matches ``J dx = c``),
and ``|c - J a| / |c|`` the part of its effect no key can mimic. A value whose leftover is below
:data:`ABSORBED` and which moves some key by more than its standard deviation per unit is
reported. The columns of the kind's own values are central differences of its residuals (the
chain is not solved again: the robot does not move); those of placement keys are the kinematics'
exact derivatives.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from delta_pin import ClosedChainKinematics, DeltaPinError, robot_parameter, robot_parameters, unit_scale
from delta_pin.calibration_parameters import PLACEMENT_SUFFIXES
from identification.fit.large_jacobians import is_large, least_squares_via_factor, triangular_factor
from identification.measurements.measurement import WORLD

if TYPE_CHECKING:
    from identification.project.problem import CalibrationProblem, CalibrationSolution

__all__ = ["ABSORBED", "SWAP_TOLERANCE", "Absorption", "absorbed_setup_values", "swapped_columns"]

#: A set-up value is absorbed when the identified keys mimic all but this fraction of its effect
#: on the weighted residuals (99 % of its squared effect).
ABSORBED = 0.1
#: Central-difference step of a kind's own set-up values, SI (m or rad).
_STEP = 1e-6
#: Keys named per absorbed value, the ones it moves most (in their standard deviations) first.
_SHOWN = 3


@dataclass(frozen=True)
class Absorption:
    """A set-up value the identified keys absorb.

    Attributes:
        entry: The measurement entry's name.
        value: The set-up value (``plane_point_mm along the normal``, ``tracker_px_mm``).
        unit: Its unit, ``mm`` or ``deg``.
        leftover: The fraction of its effect on the weighted residuals no identified key mimics.
        shifts: ``{key: how much the estimate moves when the true value is one unit more than the
            stated one}``, in the key's unit, the keys it moves most first.
        stds: The identified keys' standard deviations, in their units.
    """

    entry: str
    value: str
    unit: str
    leftover: float
    shifts: dict[str, float]
    stds: dict[str, float]

    def message(self) -> str:
        """One line: the value, the keys that take it, and by how much."""
        keys = list(self.shifts)[:_SHOWN]
        moves = ", ".join(f"{k} by {self.shifts[k]:+.3g} {_unit(k)}".rstrip() for k in keys)
        return (
            f"{self.entry}: {self.value} and {', '.join(keys)} cannot be told apart: a {self.value} truly 1 "
            f"{self.unit} more than stated moves {moves} ({1.0 - self.leftover**2:.1%} of its effect absorbed, so no "
            "misfit test sees it); check the set-up value, the fit cannot"
        )

    def to_json(self) -> dict:
        return {"measurement": self.entry, "value": self.value, "unit": self.unit, "leftover": self.leftover,
                "shifts": dict(self.shifts), "message": self.message()}


def _unit(key: str) -> str:
    return key.rsplit("_", 1)[-1] if key.endswith(("_mm", "_deg")) else ""


def _frame_keys(problem: CalibrationProblem) -> list[tuple[int, str]]:
    """``(entry, key)``: the placement keys of each entry's observer and, for a kind without a point
    of its own, of its measured frame (the sensor's mounting), that the fit holds."""
    robot = problem.kinematics.robot
    fitted = set(problem.keys)
    out: list[tuple[int, str]] = []
    seen: set[str] = set()
    for index, data in enumerate(problem.data):
        measurement = data.measurement
        frames = [] if measurement.reads_point else [measurement.frame]
        if measurement.observer != WORLD:
            frames.append(measurement.observer)
        for frame in frames:
            for suffix in PLACEMENT_SUFFIXES:
                key = f"{frame}_{suffix}"
                if key in fitted or key in seen:
                    continue
                try:
                    if robot_parameter(robot, key).target_kind != "frame":
                        continue
                except DeltaPinError:
                    continue
                seen.add(key)
                out.append((index, key))
    return out


def _columns(problem: CalibrationProblem, x: np.ndarray) -> tuple[np.ndarray, list[tuple[str, str, str, np.ndarray]]]:
    """The weighted Jacobian of the fitted keys at ``x`` and ``(entry, value, unit, column)`` of
    every set-up value, per unit of the value (mm or deg)."""
    frame_keys = _frame_keys(problem)
    extra = [k for _, k in frame_keys]
    if extra:
        robot = problem.kinematics.robot
        own = problem.measurement_keys | set(problem.compliance_keys)
        every = [k for k in (*problem.keys, *problem.known, *extra) if k not in own]
        kinematics = ClosedChainKinematics(robot, robot_parameters(robot, every),
                                           base_position=problem.kinematics.base_position)
        # the same robot at the same readings: its rows start from the fit's last solutions (a
        # Newton step or two) rather than following the assembly from home again
        kinematics.warm_starts_from(problem.kinematics)
        wider = type(problem)(
            kinematics, problem.data, (*problem.keys, *extra), {k: v for k, v in problem.known.items() if k not in extra},
            problem.prior, problem.bounds, problem.source, noise_scale=problem.noise_scale, threads=None,
            base_sigma=problem._base_sigma,
        )
        at = np.concatenate([x, [problem.known.get(k, 0.0) for k in extra]])
        _, jacobian = wider.evaluate(at)
        problem.kinematics.set_parameters(problem._robot_values(x))
    else:
        _, jacobian = problem.evaluate(x)
    n = len(problem.keys)
    columns = [(problem.data[i].measurement.name, k, _unit(k), jacobian[:, n + j] * unit_scale(k))
               for j, (i, k) in enumerate(frame_keys)]
    offsets = np.cumsum([0] + [len(d) * d.measurement.rows for d in problem.data])
    values = problem.values(x)
    for index, data in enumerate(problem.data):
        setup = data.measurement.setup_values()
        if not setup:
            continue
        frames = problem._placements(problem._sagged(index, values))
        sigma = problem._sigma[index]
        for value in setup:
            up = value.moved(_STEP).residuals(frames, data.observed).value
            down = value.moved(-_STEP).residuals(frames, data.observed).value
            column = np.zeros(jacobian.shape[0])
            scale = 1e-3 if value.unit == "mm" else math.pi / 180.0
            column[offsets[index]:offsets[index + 1]] = ((up - down) / (2 * _STEP) / sigma).reshape(-1) * scale
            columns.append((data.measurement.name, value.label, value.unit, column))
    return jacobian[:, :n], columns


def absorbed_setup_values(solution: CalibrationSolution) -> tuple[Absorption, ...]:
    """The set-up values the solution's identified keys absorb (see the module's docstring)."""
    problem = solution.problem
    keys: Sequence[str] = problem.keys
    if not keys:
        return ()
    x = solution.fit.x()
    jacobian, columns = _columns(problem, x)
    stds = {k: solution.fit.std[k] for k in keys}
    scales = np.array([unit_scale(k) for k in keys])
    sized = [(c, float(np.linalg.norm(c[-1]))) for c in columns]
    sized = [(c, size) for c, size in sized if size > 0.0 and math.isfinite(size)]
    if not sized:
        return ()
    if is_large(jacobian):
        factor = triangular_factor(jacobian)
        solved = [least_squares_via_factor(jacobian, factor, c[-1]) for c, _ in sized]
    else:  # one factorisation for every column
        solved, *_ = np.linalg.lstsq(jacobian, np.column_stack([c[-1] for c, _ in sized]), rcond=None)
        solved = solved.T
    out = []
    for ((entry, label, unit, column), size), shift in zip(sized, solved):
        leftover = float(np.linalg.norm(column - jacobian @ shift)) / size
        if leftover >= ABSORBED:
            continue
        in_units = shift / scales
        weight = {k: abs(v) / stds[k] for k, v in zip(keys, in_units) if stds[k] and stds[k] > 0.0}
        if not weight or max(weight.values()) < 1.0:
            continue  # a unit's error moves no estimate beyond its std: harmless
        order = sorted(weight, key=weight.get, reverse=True)
        shown = [k for k in order if weight[k] >= 0.1 * weight[order[0]]]
        shifts = {k: float(in_units[list(keys).index(k)]) for k in shown}
        out.append(Absorption(entry, label, unit, leftover, shifts, {k: stds[k] for k in shown}))
    return tuple(out)


#: Two joint columns swapped "fit as well" when the refit's weighted cost is at most this much above
#: the solution's (relative), plus one (a unit of chi-square: what one residual of noise adds).
SWAP_TOLERANCE = 0.05
#: Files with more rows than this are not refitted swapped (the check costs one fit per pair).
_SWAP_ROWS = 5000
#: A swapped refit first gets this many evaluations, or two more than the solution's last fit took
#: if that is more (a swap the data cannot tell from the solution converges as the solution did,
#: from the same start: a mirrored printer's refit takes the very same steps); if its cost is then
#: still more than :data:`_SWAP_HOPELESS` times the bound it must reach, the pair is not followed
#: further (a wrong order the data can tell converges nowhere near the solution's cost: on a
#: tracked UR5 it stays at 1e8 times it for the 60 to 100 evaluations a full refit spends).
_SWAP_SCREEN = 6
_SWAP_HOPELESS = 10.0


def swapped_columns(solution: CalibrationSolution) -> tuple[str, ...]:
    """Joint columns of one file that, swapped in pairs, fit as well as in their order.

    Each pair of read joints of the same unit is swapped in one file at a time and the keys fitted
    again from their nominal start with the noise in use; a pair whose weighted cost comes within
    :data:`SWAP_TOLERANCE` of the solution's cannot be told apart by the data (a delta printer's
    towers seen by bed probes only: the mirrored printer fits the same heights), so a file written
    in the wrong order would calibrate to a wrong robot without a misfit. One line per file.
    """
    from identification.project.measurement_files import joint_units

    problem = solution.problem
    robot = problem.kinematics.robot
    if not problem.keys:
        return ()
    units = dict(zip(robot.actuated_joints, joint_units(robot)))
    columns = [robot.actuated_joints.index(j) for j in robot.read_joints]
    cost = float(solution.fit.residuals @ solution.fit.residuals)
    bound = cost * (1.0 + SWAP_TOLERANCE) + 1.0
    # a swap that fits as well needs about as many evaluations from the nominal start as the solution did
    screen = max(_SWAP_SCREEN, int(solution.fit.evaluations) + 2)
    # a kinematics of its own: the swapped rows' solutions must not warm-start the solution's
    kinematics = ClosedChainKinematics(robot, problem.kinematics.parameters,
                                       base_position=problem.kinematics.base_position)
    out = []
    for index, data in enumerate(problem.data):
        if len(data) > _SWAP_ROWS or len(data) < 2:
            continue
        pairs, worst = [], 0.0
        for i, a in enumerate(columns):
            for b in columns[i + 1:]:
                first, second = robot.actuated_joints[a], robot.actuated_joints[b]
                if units[first] != units[second]:
                    continue
                actuated = data.actuated.copy()
                actuated[:, [a, b]] = actuated[:, [b, a]]
                actuated.setflags(write=False)
                swapped = [*problem.data]
                swapped[index] = replace(data, actuated=actuated)
                other = _swapped_cost(problem, kinematics, swapped, bound, screen)
                if other is not None and other <= bound:
                    pairs.append(f"{first}_{units[first]} and {second}_{units[second]}")
                    worst = max(worst, other)
        if pairs:
            out.append(
                f"{data.source}: the data cannot tell columns apart: {'; '.join(pairs)} swapped fit as well as "
                f"in their order (weighted cost up to {worst:.6g} against {cost:.6g}); check that the header "
                "names each column as the robot's controller does"
            )
    return tuple(out)


def _swapped_cost(problem, kinematics: ClosedChainKinematics, data: list, bound: float,
                  screen: int) -> float | None:
    """The weighted cost of ``problem``'s keys fitted again on ``data`` from their nominal start.

    None when the refit fails, or when after ``screen`` evaluations its cost is still above
    :data:`_SWAP_HOPELESS` times ``bound`` (it will not come within it). A cost already within
    ``bound`` when the screen's budget runs out is returned as it stands.
    """
    from identification.errors import SolverError, UnobservableError

    full = min(problem.budget, 30 * len(problem.keys) + 60)
    best = [math.inf]

    def evaluate(x, keys=None):
        r, j = trial.evaluate(x, keys, trial=True)
        if keys is None:
            best[0] = min(best[0], float(r @ r))
        return r, j

    for budget in (min(full, screen), full):
        kinematics.forget_solutions()
        try:
            trial = type(problem)(
                kinematics, data, problem.keys, problem.known, problem.prior, problem.bounds, problem.source,
                noise_scale=problem.noise_scale, max_evaluations=budget, threads=None,
            )
            result = trial._fit(np.zeros(len(problem.keys)), "linear", evaluate=evaluate)
        except SolverError as err:
            if budget == full or "budget" not in str(err):
                return None
            if best[0] <= bound:
                return best[0]
            if not math.isfinite(best[0]) or best[0] > _SWAP_HOPELESS * bound:
                return None
            best[0] = math.inf
            continue
        except (UnobservableError, DeltaPinError):
            return None
        other = float(result.residuals @ result.residuals)
        return other if math.isfinite(other) else None
    return None
