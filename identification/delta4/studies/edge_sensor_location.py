"""Stage 2 against the sensor's mounting errors: the paper's section 6d, by Monte Carlo.

Section 6d says only that "similar simulations" to Fig. 5 were run for ``d_x, d_y, delta_z`` and
that "the procedure is robust as well". Here the sensor is mounted off the plate axis by
``d_xc`` or tilted by ``delta_xc``, stage 1's values are held at the truth, and the sweep is run

* at theta4 alone (one detection per rim crossing),
* at theta4 and theta4 + pi, every detection a row of the fit (:class:`EdgeStage`),
* at theta4 and theta4 + pi, each pair's mean joint vector a row (section 5's averaging,
  :mod:`identification.delta4.edge_averaging`),

with joint noise +-0.1 deg on theta1..3 at each detection. A noise-free fit of each point gives
the exact shift; the Monte Carlo spread is compared with each design's Cramer-Rao bound.

The first-order prediction: a lateral offset ``e`` of the spot in the plate frame moves every
detection by ``Rz(theta4) e``: at one theta4 that is a constant shift of the circle the fit
reads as ``(d_x, d_y) -> (d_x, d_y) + e`` turned by the base's yaw (and no ``delta_z``); at theta4
and theta4 + pi the two shifts are opposite and cancel. A tilt ``delta_xc`` moves the spot by the
stand-off times the tilt, ``tau delta_xc`` along y, and behaves the same way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from delta_pin import to_si
from identification.delta4.cramer_rao import compensating_planner, edge_stage_bound, model_kinematics
from identification.delta4.edge_averaging import averaged_edge_bound, averaged_edge_stage
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_edges
from identification.errors import IdentificationError

__all__ = ["EDGE_JOINT_NOISE", "EDGE_MODES", "EDGE_SENSOR_ERRORS", "edge_location_trial", "predicted_edge_shift",
           "with_sweep"]

#: Joint noise at each detection: uniform +-0.1 deg (the paper's bound of robustness is +-0.25).
EDGE_JOINT_NOISE = NoiseModel(math.radians(0.1), "uniform")
#: The sensor errors swept (mm, deg).
EDGE_SENSOR_ERRORS = (
    ("sensor_d_x_mm", (-2.0, -1.0, 0.0, 1.0, 2.0)),
    ("sensor_delta_x_deg", (-1.0, -0.5, 0.0, 0.5, 1.0)),
)
#: The three ways of running the sweep: name, theta4 values, averaged pairs.
EDGE_MODES = (("theta4", (0.0,), False), ("theta4+pi", (0.0, math.pi), False),
              ("theta4+pi averaged", (0.0, math.pi), True))


def with_sweep(setup: CampaignSetup, **changes) -> CampaignSetup:
    """The setup with its sweep plan changed (``theta4``, ``radius``, ``height``)."""
    import dataclasses

    if setup.sweep is None:
        raise IdentificationError(f"{setup.source}: no [sweep] section to change")
    return dataclasses.replace(setup, sweep=dataclasses.replace(setup.sweep, **changes))


def edge_location_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], joint_noise_amplitude: float,
    seed: Sequence[int], average: bool,
) -> dict[str, float] | None:
    """One stage-2 campaign with stage 1 held at the truth; the estimates (mm, deg) or None.

    Args:
        setup: The campaign; its sweep's theta4 values are the ones run.
        truth_mm_deg: True parameters, the sensor's mounting errors included (mm, deg).
        joint_noise_amplitude: Half-width of the uniform noise on theta1..3, [rad].
        seed: Entropy of this trial's generator.
        average: Feed the fit each theta4 / theta4 + pi pair's mean (section 5).
    """
    truth_si = to_si(truth_mm_deg)
    kinematics = model_kinematics(setup)
    kinematics.forget_solutions()
    kinematics.set_parameters({k: v for k, v in truth_si.items() if v != 0.0})
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    stage1 = {k: truth_si.get(k, 0.0) for k in PLANE_KEYS}
    try:
        edges = simulate_edges(kinematics, setup, compensating_planner(setup, truth_si),
                               np.random.default_rng(list(seed)), NoiseModel(joint_noise_amplitude, "uniform"), sensor)
        if average:
            stage = averaged_edge_stage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS,
                                        stage1, sensor)
        else:
            stage = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, stage1, sensor)
        return stage.solve([truth_si.get(k, 0.0) for k in EDGE_KEYS]).estimates
    except IdentificationError:
        return None


def predicted_edge_shift(setup: CampaignSetup, truth_mm_deg: Mapping[str, float], error_key: str, value: float,
                         theta4: Sequence[float]) -> dict[str, float]:
    """First-order shift (mm, deg) of ``d_x, d_y, delta_z`` caused by one sensor error.

    The spot's offset in the plate frame is ``e = (d_xc, 0)`` for a lateral error and
    ``e = (0, tau tan delta_xc)`` for a tilt about x (the ray ``Rx(delta_xc) (0, 0, -1)`` turns
    towards +y), ``tau`` the sweep's stand-off above the cylinder tops. Every detection is then
    made with the plate at ``rim - R Rz(theta4) e`` where the model puts the spot at the plate:
    the fit reads the mean of ``+R Rz(theta4) e`` over the theta4 values as a base shift, ``R``
    the yaw of the base; ``delta_z`` does not move.
    """
    tau = setup.sweep.height + setup.sensor_offset[2] - setup.cylinders[0].top
    if error_key == "sensor_d_x_mm":
        e = np.array([value * 1e-3, 0.0])
    elif error_key == "sensor_delta_x_deg":
        e = np.array([0.0, tau * math.tan(math.radians(value))])
    else:
        raise IdentificationError(f"no prediction for {error_key!r}; valid: sensor_d_x_mm, sensor_delta_x_deg")
    yaw = math.radians(truth_mm_deg.get("delta_z_deg", 0.0))
    shifts = []
    for angle in theta4:
        turn = angle + yaw
        rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
        shifts.append(rotation @ e)
    mean = np.mean(shifts, axis=0) * 1e3
    return {"d_x_mm": float(mean[0]), "d_y_mm": float(mean[1]), "delta_z_deg": 0.0}


def run_edge_sensor_location(setup, out_dir, trials, seed, executor, workers, progress):
    """The study behind ``study edge-sensor-location`` (:func:`~.runner.run_study`'s signature)."""
    from identification.delta4.studies.runner import (
        PAPER_TRUTH_MM_DEG,
        _figure,
        _run,
        _save,
        _statistics,
        _Task,
        _write_csv,
        _write_text,
    )

    truth = dict(PAPER_TRUTH_MM_DEG)
    points, tasks = [], []
    for error_key, values in EDGE_SENSOR_ERRORS:
        for mode, theta4, average in EDGE_MODES:
            design = with_sweep(setup, theta4=theta4)
            for value in values:
                p = len(points)
                points.append((error_key, value, mode, design, theta4, average))
                case = {**truth, error_key: value}
                tasks.append(_Task(p, edge_location_trial, (design, case, 0.0, (seed, p, 0), average)))
                tasks += [_Task(p, edge_location_trial, (design, case, EDGE_JOINT_NOISE.amplitude, (seed, p, t + 1),
                                                         average)) for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    by_point: dict[int, list] = {}
    exact: dict[int, dict | None] = {}
    for task, result in zip(tasks, results):
        if task.args[2] == 0.0:
            exact[task.point] = result
        else:
            by_point.setdefault(task.point, []).append(result)
    bounds = {}
    for mode, theta4, average in EDGE_MODES:
        design = with_sweep(setup, theta4=theta4)
        bound = (averaged_edge_bound if average else edge_stage_bound)(design, to_si(truth), EDGE_JOINT_NOISE)
        bounds[mode] = bound.std
    rows, table = [], {}
    for p, (error_key, value, mode, design, theta4, average) in enumerate(points):
        mean, std, failed = _statistics(by_point.get(p, []), EDGE_KEYS)
        predicted = predicted_edge_shift(design, truth, error_key, value, theta4)
        for key in EDGE_KEYS:
            noise_free = exact[p][key] - truth[key] if exact.get(p) else math.nan
            rows.append([error_key, value, mode, key, truth[key], mean[key], std[key], bounds[mode][key], noise_free,
                         predicted[key], trials - failed, failed])
            table[(error_key, value, mode, key)] = (mean[key] - truth[key], std[key], bounds[mode][key], noise_free,
                                                   predicted[key])
    csv_path = out_dir / "edge-sensor-location.csv"
    _write_csv(csv_path, ["error_key", "error_value", "theta4_mode", "parameter", "truth", "mean", "std", "crb_std",
                          "noise_free_shift", "predicted_shift", "trials", "failed"], rows)
    _write_text(out_dir / "summary.txt", _summary(table, trials))
    figure, axes = _figure(len(EDGE_SENSOR_ERRORS), len(EDGE_KEYS),
                           f"Sensor mounting errors vs stage-2 estimates (paper section 6d), joint noise +-0.1 deg, "
                           f"{trials} trials: MC mean +- std; line: first-order prediction")
    colours = {"theta4": "tab:red", "theta4+pi": "tab:blue", "theta4+pi averaged": "tab:green"}
    for row, (error_key, values) in enumerate(EDGE_SENSOR_ERRORS):
        for col, key in enumerate(EDGE_KEYS):
            ax = axes[row][col]
            for m, (mode, _, _) in enumerate(EDGE_MODES):
                x = np.array(values) + (m - 1) * 0.04 * (values[-1] - values[0])
                shift = [table[(error_key, v, mode, key)][0] for v in values]
                spread = [table[(error_key, v, mode, key)][1] for v in values]
                ax.errorbar(x, shift, yerr=spread, fmt="o", color=colours[mode], capsize=2, label=mode)
                ax.plot(values, [table[(error_key, v, mode, key)][4] for v in values], "-", color=colours[mode], lw=0.8)
            ax.set_xlabel(error_key)
            ax.set_ylabel(f"identified - true {key}")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    _save(figure, out_dir / "edge-sensor-location.png")
    return csv_path


def _summary(table, trials: int) -> str:
    def worst(error_key, mode, column):
        return max(abs(c[column]) for (e, v, m, k), c in table.items() if e == error_key and m == mode)

    ratios = [c[1] / c[2] for c in table.values() if c[2] > 0 and math.isfinite(c[1])]
    lines = [
        "Stage-2 sensor-location study (the paper's section 6d, 'similar simulations ... robust as well'): "
        "shifts of d_x, d_y, delta_z with stage 1 held at the truth, joint noise +-0.1 deg.",
        "",
    ]
    for error_key, _ in EDGE_SENSOR_ERRORS:
        for mode, _, _ in EDGE_MODES:
            lines.append(f"{error_key}, {mode}: largest noise-free shift {worst(error_key, mode, 3):.3g} "
                         f"(first-order prediction {worst(error_key, mode, 4):.3g}) mm or deg")
    lines += [
        f"Monte Carlo std / Cramer-Rao bound over {len(ratios)} rows: {min(ratios):.2f} to {max(ratios):.2f}, "
        f"mean {float(np.mean(ratios)):.2f} ({trials} trials: Monte Carlo error of one ratio "
        f"{1 / math.sqrt(2 * (trials - 1)):.2f})",
        "",
        "Findings:",
        "- theta4 alone: the spot's lateral offset is read as a base shift, d_xc mm for mm and 40 mm "
        "stand-off x delta_xc (0.7 mm per degree); delta_z does not move. Not robust.",
        "- theta4 and theta4 + pi, fitted per detection or averaged (section 5): the two offsets are opposite "
        "and cancel; what is left is of second order. Robust, as the paper says, and only with the two sweeps.",
    ]
    return "\n".join(lines) + "\n"
