"""The reference campaign of section 7c, by Monte Carlo: what registering the targets buys.

Section 7c: the plane's orientation and the cylinders' places are not known in the world, so "a
first series of measurements is done in order to identify a reference orientation and position
of the plane and a reference location of the cylinders". Each trial here

1. misplaces the targets by :data:`REFERENCE_TARGETS` (unknown to the procedure) and gives the
   robot its own joint offsets :data:`REFERENCE_OFFSETS` (unknown too: the controller's zero is
   not the arm's);
2. runs the reference campaign (both stages, the base as installed) and registers the targets
   (:func:`~identification.delta4.reference_campaign.register_targets`);
3. runs a later campaign with the robot's errors changed by the section-6 truth, and turns its
   nine identified values into the robot's errors three ways: ``raw`` (the stages' values as
   they come), ``targets only`` (the registration's target placement applied, the offsets as
   identified: what the paper's text describes), ``registered`` (offsets also counted from the
   reference's).

Noise: +-0.1 mm on each distance, +-0.1 deg on the joints at each edge. The spread of a
registered stage-1 value is that of a difference of two independent campaigns: its bound is
``sqrt(2)`` times the stage's Cramer-Rao bound.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from delta_pin import to_si
from identification.delta4.cramer_rao import (
    compensating_planner,
    edge_stage_bound,
    model_kinematics,
    nominal_planner,
    plane_stage_bound,
)
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.procedure import calibration_kinematics, campaign_robot
from identification.delta4.reference_campaign import register_targets
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.delta4.target_frame import TargetFrame
from identification.errors import IdentificationError

__all__ = ["REFERENCE_MODES", "REFERENCE_OFFSETS", "REFERENCE_TARGETS", "reference_trial"]

NINE_KEYS = (*PLANE_KEYS, *EDGE_KEYS)
#: Where the targets really are (mm, deg), unknown to the procedure.
REFERENCE_TARGETS = {"plane_d_x_mm": 1.0, "plane_d_y_mm": -2.0, "plane_d_z_mm": 0.5, "plane_delta_x_deg": 0.3,
                     "plane_delta_y_deg": -0.4, "plane_delta_z_deg": 0.5}
#: The robot's own joint offsets at the reference (deg): Table 1's mean errors, for the record.
REFERENCE_OFFSETS = {"theta1_off_deg": 0.09, "theta2_off_deg": -0.10, "theta3_off_deg": 0.19}
REFERENCE_MODES = ("raw", "targets only", "registered")


def _pivot(setup: CampaignSetup) -> tuple[float, float, float]:
    return (setup.base_position[0], setup.base_position[1], setup.plane_height)


def _two_stages(setup, robot_si, targets, plane_noise, joint_noise, rng) -> dict[str, float]:
    true = calibration_kinematics(campaign_robot(setup), setup)
    true.set_parameters({k: v for k, v in robot_si.items() if v != 0.0})
    fitted = model_kinematics(setup)
    fitted.forget_solutions()
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    plane = simulate_plane(true, setup, nominal_planner(setup), rng, plane_noise, sensor, targets=targets)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    stage1 = PlaneStage(fitted, visits, setup.plane_height, PLANE_KEYS, {}, sensor).solve()
    stage1_si = to_si(stage1.estimates)
    edges = simulate_edges(true, setup, compensating_planner(setup, stage1_si), rng, joint_noise, sensor,
                           targets=targets)
    stage2 = EdgeStage(fitted, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, stage1_si, sensor).solve()
    return {**stage1.estimates, **stage2.estimates}


def reference_trial(
    setup: CampaignSetup, change_mm_deg: Mapping[str, float], plane_noise_amplitude: float,
    joint_noise_amplitude: float, seed: Sequence[int],
) -> dict[str, dict[str, float]] | None:
    """One reference campaign and one later campaign: each mode's errors (mm, deg), or None.

    Args:
        setup: The campaign (the same grid and sweep for both).
        change_mm_deg: The robot's errors after the reference (mm, deg), offsets counted from
            the reference's.
        plane_noise_amplitude: Half-width of the uniform noise on each distance, [m].
        joint_noise_amplitude: Half-width of the uniform noise on theta1..3 at an edge, [rad].
        seed: Entropy of this trial's generator.

    Returns:
        ``{mode: {key: recovered - true change}}`` for :data:`REFERENCE_MODES`.
    """
    rng = np.random.default_rng(list(seed))
    pivot = _pivot(setup)
    targets = TargetFrame.from_mm_deg(REFERENCE_TARGETS, pivot)
    plane_noise = NoiseModel(plane_noise_amplitude, "uniform")
    joint_noise = NoiseModel(joint_noise_amplitude, "uniform")
    later = {k: change_mm_deg.get(k, 0.0) + REFERENCE_OFFSETS.get(k, 0.0) for k in NINE_KEYS}
    try:
        reference = _two_stages(setup, to_si(REFERENCE_OFFSETS), targets, plane_noise, joint_noise, rng)
        identified = _two_stages(setup, to_si(later), targets, plane_noise, joint_noise, rng)
    except IdentificationError:
        return None
    registration = register_targets(reference, setup.base_position, pivot)
    registered = registration.robot_errors(identified)
    targets_only = {**registered, **{k: identified[k] for k in REFERENCE_OFFSETS}}
    truth = {k: change_mm_deg.get(k, 0.0) for k in NINE_KEYS}
    return {mode: {k: values[k] - truth[k] for k in NINE_KEYS}
            for mode, values in zip(REFERENCE_MODES, (identified, targets_only, registered))}


def run_reference_campaign(setup, out_dir, trials, seed, executor, workers, progress):
    """The study behind ``study reference-campaign`` (:func:`~.runner.run_study`'s signature)."""
    from identification.delta4.studies.runner import (
        PAPER_NOISE,
        PAPER_TRUTH_MM_DEG,
        TABLE_JOINT_NOISE,
        _figure,
        _run,
        _save,
        _Task,
        _write_csv,
        _write_text,
    )

    change = dict(PAPER_TRUTH_MM_DEG)
    tasks = [_Task(0, reference_trial, (setup, change, 0.0, 0.0, (seed, 0, 0)))]
    tasks += [_Task(1, reference_trial, (setup, change, PAPER_NOISE.amplitude, TABLE_JOINT_NOISE.amplitude,
                                         (seed, 1, t))) for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    exact, noisy = results[0], [r for r in results[1:] if r is not None]
    failed = trials - len(noisy)
    truth_si = to_si({**change, **REFERENCE_OFFSETS})
    bound = {**plane_stage_bound(setup, truth_si, PAPER_NOISE).std, **edge_stage_bound(setup, truth_si,
                                                                                        TABLE_JOINT_NOISE).std}
    rows, table = [], {}
    for mode in REFERENCE_MODES:
        for key in NINE_KEYS:
            values = np.array([r[mode][key] for r in noisy])
            mean = float(values.mean()) if len(values) else math.nan
            std = float(values.std(ddof=1)) if len(values) > 1 else math.nan
            crb = math.sqrt(2.0) * bound[key]
            noise_free = exact[mode][key] if exact is not None else math.nan
            rows.append([mode, key, change[key], noise_free, mean, std, crb, len(noisy), failed])
            table[(mode, key)] = (noise_free, mean, std, crb)
    csv_path = out_dir / "reference-campaign.csv"
    _write_csv(csv_path, ["mode", "parameter", "true_change", "noise_free_error", "mean_error", "std", "crb_std",
                          "trials", "failed"], rows)
    _write_text(out_dir / "summary.txt", _summary(table, len(noisy)))
    figure, axes = _figure(1, 1, f"Reference campaign (paper section 7c): recovered - true robot errors, "
                                 f"{len(noisy)} trials, MC mean +- std; registered band: sqrt(2) x CRB")
    figure.set_size_inches(10.0, 4.8)
    ax = axes[0][0]
    x = np.arange(len(NINE_KEYS))
    for m, (mode, colour) in enumerate(zip(REFERENCE_MODES, ("tab:red", "tab:orange", "tab:blue"))):
        ax.errorbar(x + (m - 1) * 0.22, [table[(mode, k)][1] for k in NINE_KEYS],
                    yerr=[table[(mode, k)][2] for k in NINE_KEYS], fmt="o", color=colour, capsize=2, label=mode)
    ax.fill_between(x, [-table[("registered", k)][3] for k in NINE_KEYS],
                    [table[("registered", k)][3] for k in NINE_KEYS], alpha=0.15, color="tab:blue")
    ax.set_xticks(x, NINE_KEYS, rotation=30, fontsize=8)
    ax.set_ylabel("error (mm or deg)")
    ax.set_yscale("symlog", linthresh=0.2)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(figure, out_dir / "reference-campaign.png")
    return csv_path


def _summary(table, trials: int) -> str:
    def largest(mode, column):
        return max(abs(table[(mode, k)][column]) for k in NINE_KEYS)

    stage1 = [table[("registered", k)][2] / table[("registered", k)][3] for k in PLANE_KEYS]
    lines = [
        "Reference-campaign study (the paper's section 7c): targets misplaced by "
        + ", ".join(f"{k} {v:g}" for k, v in REFERENCE_TARGETS.items())
        + "; the robot's own offsets at the reference " + ", ".join(f"{k} {v:+g}" for k, v in REFERENCE_OFFSETS.items())
        + "; later campaign: the section-6 errors.",
        "",
        f"raw (no reference): largest noise-free error {largest('raw', 0):.3f} (mm or deg): the targets' "
        "misplacement and the robot's own offsets sit in the identified values.",
        f"targets only (the plane and cylinders registered, offsets as identified): largest noise-free error "
        f"{largest('targets only', 0):.3f}: the base is right, the offsets carry the reference's "
        + ", ".join(f"{table[('targets only', k)][0]:+.3f}" for k in REFERENCE_OFFSETS) + " deg.",
        f"registered (offsets counted from the reference's too): largest noise-free error "
        f"{largest('registered', 0):.1e}.",
        f"Monte Carlo std / (sqrt(2) x Cramer-Rao bound), registered stage-1 keys: {min(stage1):.2f} to "
        f"{max(stage1):.2f} ({trials} trials: Monte Carlo error of one ratio {1 / math.sqrt(2 * (trials - 1)):.2f}); "
        "stage-2 keys also carry stage 1's error, above their bound with stage 1 known.",
        "",
        "Findings:",
        "- The registration takes out the targets' misplacement exactly (noise-free), at the price of a second "
        "campaign's noise (sqrt(2) on the spread).",
        "- Registering the targets alone, as section 7c describes, leaves the robot's own joint offsets at the "
        "reference in every later campaign's offsets: a constant bias in every row of a table.",
    ]
    return "\n".join(lines) + "\n"
