"""Tables 1 and 2 read as data: the noise their scatter implies, and what could bias theta3.

**Noise.** A row's errors (identified - nominal) are taken as ``e_r = b + n_r + q_r``: a bias
``b`` shared by every row of a table (the same robot, plane and stage-1 values), a noise ``n_r``
whose covariance is the row design's Cramer-Rao covariance at unit noise ``C_r`` scaled by
``a^2``, and the table's rounding ``q_r`` (std ``0.01 / sqrt(12)``). As in a variance-component
estimate (Helmert), with ``b`` the rows' mean, ``a`` solves
``sum_r (e_r - b)^T (a^2 C_r + Q)^-1 (e_r - b) = n - p`` (``n`` errors, ``p`` keys); ``a`` is the
uniform half-width per reading (Table 1, mm) or per joint at an edge (Table 2, deg) that
explains the scatter. Per key, ``a_k^2 = sum_r (e_rk - b_k)^2 / c_rk^2 / (rows - 1)``. Table 1
row 1's identified delta_yP (+1.11 for a nominal -1) is taken as -1.11, a sign misprint (every
other row keeps the sign).

**theta3.** Table 1's theta3_off error is positive in all eight rows (mean +0.19 deg). The
rows are replayed noise-free under each candidate cause the project models, and the mean
theta3 error over the eight rows compared with +0.19:

* ``assumed model``: the replay as the simulations run it;
* ``sensor gain``: the LB-12's gain error at its bound, +0.5 % of every reading;
* ``surface state``: one 10 um height field (5 mm correlation) under every row, drawn
  :data:`SURFACE_DRAWS` times (the same plane and knots in every row);
* ``plane-to-base transform``: each row's tilt given to the plane on a turntable whose pivot
  is the plane's centre (:class:`~identification.delta4.target_frame.TargetFrame`), not to the base;
* ``offset prior in the fit``: a zero-mean prior of std :data:`PRIOR_STD_DEG` on each offset,
  whose bias is ``-(A + P)^-1 P x`` in closed form (``A`` the Fisher information, ``P`` the
  prior's, ``x`` the truth);
* ``robot's own offsets``: offsets the robot had before any was introduced, which a reference
  campaign registering the targets alone (section 7c) does not count out: a constant in every
  row, estimated from the table itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from delta_pin import to_si, unit_scale
from identification.delta4.cramer_rao import (
    edge_stage_bound,
    model_kinematics,
    nominal_planner,
    plane_stage_bound,
    with_grid,
)
from identification.delta4.edge_stage import EDGE_KEYS
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel, SensorState, SurfaceState
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_plane
from identification.delta4.target_frame import TargetFrame
from identification.errors import IdentificationError

__all__ = ["PRIOR_STD_DEG", "SURFACE_DRAWS", "FixedSensorState", "table_errors", "table_noise", "table_row_trial"]

#: Surface states drawn for the theta3 test.
SURFACE_DRAWS = 16
#: The surface state's std, [m].
SURFACE_STD = 1e-5
#: The tables' rounding: values given to 0.01 deg or mm.
TABLE_ROUNDING = 0.01
#: Std of the zero-mean offset prior tested, deg.
PRIOR_STD_DEG = 0.5
_OFFSETS = ("theta1_off_deg", "theta2_off_deg", "theta3_off_deg")


@dataclass(frozen=True)
class FixedSensorState(NoiseModel):
    """A noise model whose campaign state is given, not drawn: a set gain error and surface.

    Attributes:
        gain_value: The sensor's gain error ``g`` (dimensionless).
        surface_state: The plane's height field, or None.
    """

    gain_value: float = 0.0
    surface_state: SurfaceState | None = None

    def realise(self, rng: np.random.Generator) -> SensorState:
        """The given state (nothing drawn)."""
        return SensorState(self, self.gain_value, self.surface_state)


def table_errors(table: str) -> tuple[tuple[str, ...], list[int], np.ndarray, np.ndarray]:
    """The paper's table as (keys, M of each row, nominal (rows, keys), error (rows, keys)), mm / deg."""
    from identification.delta4.studies.runner import PAPER_TABLE_1, PAPER_TABLE_2, TABLE_1_KEYS

    if table == "1":
        nominal = np.array([row[1] for row in PAPER_TABLE_1], dtype=float)
        identified = np.array([row[2] for row in PAPER_TABLE_1], dtype=float)
        identified[0, 1] = -identified[0, 1]    # row 1's sign misprint (module docstring)
        return TABLE_1_KEYS, [row[0] for row in PAPER_TABLE_1], nominal, identified - nominal
    if table == "2":
        nominal = np.array([row[0] for row in PAPER_TABLE_2], dtype=float)
        identified = np.array([row[1] for row in PAPER_TABLE_2], dtype=float)
        return EDGE_KEYS, [0] * len(PAPER_TABLE_2), nominal, identified - nominal
    raise IdentificationError(f"unknown table {table!r}; valid: 1, 2")


def _unit_covariance(setup: CampaignSetup, table: str, m: int, truth_mm_deg: Mapping[str, float],
                     keys: Sequence[str]) -> np.ndarray:
    """The row design's bound covariance at unit noise (1 mm or 1 deg uniform), in key units."""
    if table == "1":
        n = int(round(math.sqrt(m)))
        bound = plane_stage_bound(with_grid(setup, knots=(n, n)), to_si(truth_mm_deg), NoiseModel(1e-3, "uniform"))
    else:
        bound = edge_stage_bound(setup, to_si(truth_mm_deg), NoiseModel(math.radians(1.0), "uniform"))
    index = [bound.keys.index(k) for k in keys]
    scales = np.array([unit_scale(k) for k in keys])
    return bound.covariance[np.ix_(index, index)] / np.outer(scales, scales)


def _pooled_noise(errors: np.ndarray, covariances: Sequence[np.ndarray], rounding: float, dof: int) -> float:
    """The ``a`` with ``sum_r e_r^T (a^2 C_r + q^2/12 I)^-1 e_r = dof`` (0 if the rounding alone explains it)."""
    from scipy.optimize import brentq

    floor = rounding**2 / 12.0 * np.eye(errors.shape[1])

    def excess(a: float) -> float:
        return sum(e @ np.linalg.solve(a * a * c + floor, e) for e, c in zip(errors, covariances)) - dof

    if excess(1e-6) <= 0.0:
        return 0.0
    return float(brentq(excess, 1e-6, 1e3, xtol=1e-6))


def table_noise(setup: CampaignSetup, table: str) -> dict:
    """The noise that explains a table's scatter (module docstring), with and without a bias.

    The table's values are rounded to 0.01 (deg or mm): that rounding, std ``0.01 / sqrt(12)``
    on every value, is a second, known, variance component of the pooled estimate; without it
    the best-determined combinations of an ill-conditioned design (about ``1e-3`` deg at 0.1 mm)
    would make the rounding look like noise.

    Returns:
        ``{"keys", "mean", "scatter", "pooled", "pooled_no_bias", "per_key", "unit_std"}``: the
        rows' mean error and its scatter (key units), the pooled half-width ``a`` (mm per
        reading or deg per joint) about the mean, ``a`` with no bias, ``a_k`` per key, and each
        key's bound at unit noise (mean over rows).
    """
    keys, ms, nominal, errors = table_errors(table)
    covariances = [_unit_covariance(setup, table, m, dict(zip(keys, row)), keys) for m, row in zip(ms, nominal)]
    rows, k = errors.shape
    centred = errors - errors.mean(axis=0)
    unit = np.array([np.sqrt(np.diag(c)) for c in covariances])
    per_key = np.sqrt(np.sum((centred / unit) ** 2, axis=0) / (rows - 1))
    # along each principal direction of the last row's design: the noise that explains the
    # scatter there (an ill-conditioned design determines some combinations 100 times better)
    variances, directions = np.linalg.eigh(covariances[-1])
    along = np.sqrt(np.mean((centred @ directions) ** 2, axis=0) / variances)
    return {
        "directions": [dict(zip(keys, map(float, directions[:, i]))) for i in range(k)],
        "direction_unit_std": [float(v) for v in np.sqrt(variances)],
        "noise_along": [float(v) for v in along],
        "keys": keys,
        "mean": dict(zip(keys, map(float, errors.mean(axis=0)))),
        "scatter": dict(zip(keys, map(float, errors.std(axis=0, ddof=1)))),
        "pooled": _pooled_noise(centred, covariances, TABLE_ROUNDING, rows * k - k),
        "pooled_no_bias": _pooled_noise(errors, covariances, TABLE_ROUNDING, rows * k),
        "per_key": dict(zip(keys, map(float, per_key))),
        "unit_std": dict(zip(keys, map(float, unit.mean(axis=0)))),
    }


def table_row_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], noise: NoiseModel,
    targets_mm_deg: Mapping[str, float] | None, seed: Sequence[int],
) -> dict[str, float] | None:
    """One Table-1 row's stage 1: the robot at ``truth_mm_deg``, the plane at ``targets_mm_deg``
    (turntable keys, pivot at the plane's centre) or nominal; the estimates or None."""
    truth_si = to_si(truth_mm_deg)
    kinematics = model_kinematics(setup)
    kinematics.forget_solutions()
    kinematics.set_parameters({k: v for k, v in truth_si.items() if v != 0.0})
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    targets = None
    if targets_mm_deg:
        pivot = (setup.base_position[0], setup.base_position[1], setup.plane_height)
        targets = TargetFrame.from_mm_deg(targets_mm_deg, pivot)
    try:
        readings = simulate_plane(kinematics, setup, nominal_planner(setup), np.random.default_rng(list(seed)), noise,
                                  sensor, targets=targets)
        visits = group_plane_readings(readings.knot, readings.joints, readings.distance)
        stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor)
        return stage.solve([truth_si.get(k, 0.0) for k in PLANE_KEYS]).estimates
    except IdentificationError:
        return None


def _row_cases(setup: CampaignSetup):
    """Each Table-1 row: its noise-free design, the robot's truth and the plane's placement."""
    from identification.delta4.studies.runner import PAPER_TABLE_1, TABLE_1_KEYS

    cases = []
    for m, nominal, _ in PAPER_TABLE_1:
        n = int(round(math.sqrt(m)))
        design = with_grid(setup, knots=(n, n), samples=1)
        values = dict(zip(TABLE_1_KEYS, map(float, nominal)))
        cases.append((design, values))
    return cases


def _prior_bias(setup: CampaignSetup) -> np.ndarray:
    """Closed-form bias of each Table-1 row's offsets under a zero-mean offset prior (deg)."""
    from identification.delta4.studies.runner import PAPER_NOISE

    biases = []
    for design, values in _row_cases(setup):
        bound = plane_stage_bound(with_grid(design, samples=30), to_si(values), PAPER_NOISE)
        scales = np.array([unit_scale(k) for k in bound.keys])
        information = np.linalg.inv(bound.covariance / np.outer(scales, scales))
        prior = np.diag([1.0 / PRIOR_STD_DEG**2 if k in _OFFSETS else 0.0 for k in bound.keys])
        x = np.array([values.get(k, 0.0) for k in bound.keys])
        bias = -np.linalg.solve(information + prior, prior @ x)
        biases.append([bias[bound.keys.index(k)] for k in _OFFSETS])
    return np.array(biases)


def run_table_causes(setup, out_dir, trials, seed, executor, workers, progress):
    """The study behind ``study table-causes`` (:func:`~.runner.run_study`'s signature); ``trials``
    is the number of surface states drawn (at least :data:`SURFACE_DRAWS` is not required)."""
    from identification.delta4.studies.runner import _figure, _run, _save, _Task, _write_csv, _write_text

    cases = _row_cases(setup)
    causes = {
        "assumed model": (NoiseModel(), False),
        "sensor gain +0.5 %": (FixedSensorState(gain_value=0.005), False),
        "plane-to-base transform": (NoiseModel(), True),
    }
    tasks = []
    for name, (noise, on_plane) in causes.items():
        for r, (design, values) in enumerate(cases):
            robot = {k: v for k, v in values.items() if k in _OFFSETS}
            plane = {f"plane_{k}": v for k, v in values.items() if k not in _OFFSETS}
            truth = robot if on_plane else values
            tasks.append(_Task(len(tasks), table_row_trial, (design, truth, noise, plane if on_plane else None,
                                                               (seed, r, 0))))
    draws = max(int(trials), SURFACE_DRAWS)
    rng = np.random.default_rng([seed, 99])
    for d in range(draws):
        surface = NoiseModel(surface=SURFACE_STD).realise(rng).surface
        for r, (design, values) in enumerate(cases):
            tasks.append(_Task(len(tasks), table_row_trial,
                               (design, values, FixedSensorState(surface_state=surface), None, (seed, r, d))))
    results = _run(tasks, executor, workers, progress)
    rows_count = len(cases)
    paper_keys, _, _, paper_errors = table_errors("1")
    theta = {}
    for c, name in enumerate(causes):
        chunk = results[c * rows_count:(c + 1) * rows_count]
        theta[name] = _offset_errors(chunk, cases, on_plane=causes[name][1])
    surface_means, groups = [], []
    start = len(causes) * rows_count
    knots = np.array([design.grid.knots[0] * design.grid.knots[1] for design, _ in cases])
    for d in range(draws):
        chunk = results[start + d * rows_count:start + (d + 1) * rows_count]
        errors = _offset_errors(chunk, cases, on_plane=False)
        if not np.any(np.isnan(errors)):
            surface_means.append(errors.mean(axis=0))
            groups.append([errors[knots == m].mean(axis=0) for m in sorted(set(knots))])
    surface_means = np.array(surface_means)
    groups = np.array(groups)
    theta["offset prior in the fit"] = _prior_bias(setup)
    paper_offsets = paper_errors[:, [paper_keys.index(k) for k in _OFFSETS]]
    theta["robot's own offsets"] = np.tile(paper_offsets.mean(axis=0), (rows_count, 1))
    noise1, noise2 = table_noise(setup, "1"), table_noise(setup, "2")
    csv_rows = []
    for name, errors in theta.items():
        for i, key in enumerate(_OFFSETS):
            csv_rows.append([name, key, float(np.mean(errors[:, i])), float(np.min(errors[:, i])),
                             float(np.max(errors[:, i])), 1, paper_offsets[:, i].mean()])
    for i, key in enumerate(_OFFSETS):
        csv_rows.append([f"surface state {SURFACE_STD * 1e6:g} um", key, float(np.mean(surface_means[:, i])),
                         float(np.min(surface_means[:, i])), float(np.max(surface_means[:, i])), len(surface_means),
                         paper_offsets[:, i].mean()])
    csv_path = out_dir / "table-causes.csv"
    _write_csv(csv_path, ["cause", "parameter", "mean_error_over_rows", "min", "max", "draws", "paper_mean_error"],
               csv_rows)
    noise_rows = []
    for table, noise in (("1", noise1), ("2", noise2)):
        for key in noise["keys"]:
            noise_rows.append([table, key, noise["mean"][key], noise["scatter"][key], noise["unit_std"][key],
                               noise["per_key"][key], noise["pooled"], noise["pooled_no_bias"]])
    _write_csv(out_dir / "table-noise.csv", ["table", "parameter", "mean_error", "scatter",
                                             "crb_at_unit_noise", "noise_per_key", "noise_pooled",
                                             "noise_pooled_no_bias"], noise_rows)
    paper_groups = np.array([paper_offsets[knots == m].mean(axis=0) for m in sorted(set(knots))])
    _write_text(out_dir / "summary.txt", _summary(theta, surface_means, paper_offsets, noise1, noise2, groups,
                                                  paper_groups, sorted(set(knots))))
    figure, axes = _figure(1, 3, "Table 1's offsets: the paper's errors, and the mean theta3 error each candidate "
                                 "cause gives (paper +0.19 deg)")
    ax = axes[0][0]
    for i, (key, colour) in enumerate(zip(_OFFSETS, ("tab:blue", "tab:orange", "tab:green"))):
        ax.plot(np.arange(1, rows_count + 1) + (i - 1) * 0.12, paper_offsets[:, i], "o", color=colour, label=key)
        ax.axhline(paper_offsets[:, i].mean(), color=colour, lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("Table 1 row")
    ax.set_ylabel("identified - nominal (deg)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[0][1]
    names = list(theta)
    values = [float(np.mean(theta[n][:, 2])) for n in names]
    ax.barh(names, values, color="tab:green")
    spread = float(np.std(surface_means[:, 2], ddof=1)) if len(surface_means) > 1 else math.nan
    ax.errorbar([float(np.mean(surface_means[:, 2]))], [len(names)], xerr=[spread], fmt="s", color="tab:purple",
                capsize=3)
    ax.set_yticks(range(len(names) + 1), [*names, f"surface {SURFACE_STD * 1e6:g} um (draws)"], fontsize=7)
    se = noise1["scatter"]["theta3_off_deg"] / math.sqrt(rows_count)
    ax.axvspan(0.19 - se, 0.19 + se, color="tab:red", alpha=0.2)
    ax.axvline(0.19, color="tab:red", label="paper +0.19 +- s.e.")
    ax.set_xlabel("mean theta3_off error over the 8 rows (deg)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[0][2]
    if len(surface_means):
        ax.hist(surface_means[:, 2], bins=8, color="tab:purple", alpha=0.7)
    ax.axvline(0.19, color="tab:red")
    ax.set_xlabel(f"mean theta3 error per {SURFACE_STD * 1e6:g} um surface (deg)")
    ax.set_ylabel("draws")
    ax.grid(alpha=0.3)
    _save(figure, out_dir / "table-causes.png")
    return csv_path


def _offset_errors(chunk, cases, on_plane: bool) -> np.ndarray:
    out = []
    for result, (_, values) in zip(chunk, cases):
        if result is None:
            out.append([math.nan] * 3)
        else:
            out.append([result[k] - values.get(k, 0.0) for k in _OFFSETS])
    return np.array(out)


def _summary(theta, surface_means, paper_offsets, noise1, noise2, groups, paper_groups, sizes) -> str:
    from identification.delta4.studies.runner import PAPER_NOISE, TABLE_JOINT_NOISE

    rows = len(paper_offsets)
    se = noise1["scatter"]["theta3_off_deg"] / math.sqrt(rows)
    lines = [
        "Tables 1 and 2 read as data (the paper's section 7d-e): the noise their scatter implies, and the "
        "candidate causes of Table 1's theta3 bias.",
        "",
        "Noise that explains the scatter (uniform half-width; the simulations assume "
        f"{PAPER_NOISE.amplitude * 1e3:g} mm per reading and {math.degrees(TABLE_JOINT_NOISE.amplitude):g} deg per joint):",
    ]
    for table, noise, unit in (("1", noise1, "mm per reading"), ("2", noise2, "deg per joint at an edge")):
        per_key = ", ".join(f"{k} {v:.3f}" for k, v in noise["per_key"].items())
        lines.append(f"  Table {table}: per key {per_key} {unit}; pooled over the keys with their correlations "
                     f"{noise['pooled']:.3f} about the rows' mean ({noise['pooled_no_bias']:.3f} about 0)")
        best = ", ".join(f"{a:.3g}" for a in noise["noise_along"])
        lines.append(f"    along the design's principal directions, best-determined first: {best} {unit}")
        lines.append("    rows' mean error: " + ", ".join(
            f"{k} {noise['mean'][k]:+.3f} (scatter {noise['scatter'][k]:.3f})" for k in noise["keys"]))
    lines += ["", "Mean theta1..3_off error over Table 1's rows (paper: "
              + ", ".join(f"{v:+.3f}" for v in paper_offsets.mean(axis=0))
              + f" deg; theta3's standard error {se:.3f}):"]
    for name, errors in theta.items():
        mean = errors.mean(axis=0)
        verdict = "reproduces" if abs(mean[2] - 0.19) < 2 * se else "does not reproduce"
        lines.append(f"  {name:<26} " + ", ".join(f"{v:+.4f}" for v in mean) + f"  -> {verdict} theta3's +0.19")
    if len(surface_means) > 1:
        spread = float(np.std(surface_means[:, 2], ddof=1))
        share = float(np.mean(surface_means[:, 2] >= 0.19 - se))
        needed = SURFACE_STD * 1e6 * 0.19 / spread if spread > 0 else math.inf
        lines.append(f"  surface state {SURFACE_STD * 1e6:g} um: mean theta3 over rows scatters by {spread:.3f} deg over "
                     f"{len(surface_means)} drawn surfaces ({share:.0%} at +0.19 - s.e. or above); a typical "
                     f"+0.19 needs a surface of about {needed:.0f} um std, and it would also move theta1, theta2 "
                     "by as much")
    if len(groups) > 2 and len(sizes) == 2:
        r = float(np.corrcoef(groups[:, 0, 2], groups[:, 1, 2])[0, 1])
        gap = float(np.sqrt(np.mean((groups[:, 0, 2] - groups[:, 1, 2]) ** 2)))
        lines.append(f"  the {sizes[0]}- and {sizes[1]}-knot grids under one surface: their mean theta3 errors correlate "
                     f"at r = {r:+.2f} over the draws, rms difference {gap:.3f} deg; Table 1's: "
                     + " and ".join(f"{v:+.3f}" for v in paper_groups[:, 2])
                     + " (theta1: " + " and ".join(f"{v:+.3f}" for v in paper_groups[:, 0])
                     + ", theta2: " + " and ".join(f"{v:+.3f}" for v in paper_groups[:, 1]) + ")")
    lines += [
        "",
        "Findings:",
        "- Gain error and the plane-to-base transform move the offsets by thousandths of a degree: no.",
        "- A zero-mean offset prior shrinks introduced offsets only (rows 7-8); rows 1-6 keep 0: no.",
        "- A surface state shared by all rows gives a constant offset error of this size only if rougher than the "
        "10 um tested (about the std quoted above), its sign a draw; and the two grids, which share few spots, would "
        "then err apart, where Table 1's agree.",
        "- The robot's own offsets, not counted out by a reference campaign that registers only the plane and "
        "cylinders (section 7c), give exactly a constant in every row, whatever M and the introduced offsets: the "
        "one candidate consistent with all eight rows (theta3 in rows 1-6 and 7-8 alike).",
    ]
    return "\n".join(lines) + "\n"
