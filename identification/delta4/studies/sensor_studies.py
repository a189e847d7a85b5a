"""The paper's stage-1 studies rerun with the sensor as specified (Keyence LB-12).

:mod:`.studies` draws the paper's uniform +-a noise alone. Here each campaign also draws the
sensor's gain error within its 0.5 % linearity, rounds every reading to its 2 um resolution, and
(optionally) lays the plane's surface state under the spot (:class:`NoiseModel`). Four sweeps,
each point a Monte Carlo of ``trials`` campaigns beside the Cramer-Rao bound of the reading
noise alone:

* ``noise`` (Fig. 6): reading noise 0 ... 0.5 mm, LB-12 terms and a 10 um surface state;
* ``grid`` (the M sweep): 3 x 3 ... 16 x 16 knots at +-0.1 mm;
* ``location`` (Fig. 5): the sensor's lateral mounting error ``d_xc`` and ``delta_xc``;
* ``surface``: the surface state's std 0 ... 50 um, the paper's "has to be carefully checked".

Two first-principles predictions go with them. The gain error ``g`` scales every reading,
``(1 + g) t``: with the readings near the stand-off ``t0`` the fit takes it up as
``d_z -> d_z + g t0`` (and scales the tilts and offsets by ``1 + g``), so the spread of d_z
grows to ``sqrt(crb^2 + (t0 linearity)^2 / 3)``. The surface state, shared by the readings of a
knot (the theta4 pair hits the same spot), is a per-knot noise that ``K`` readings do not
average: the bound of a per-reading noise ``sqrt(s^2 + n K sigma_s^2)`` (``n`` theta4 per knot)
predicts its spread.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from os import PathLike
from pathlib import Path

import numpy as np

from delta_pin import to_si
from identification.delta4.cramer_rao import model_kinematics, nominal_planner, plane_stage_bound, with_grid
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_plane
from identification.delta4.studies.runner import run_trials
from identification.errors import IdentificationError
from identification.outputs.text_files import write_bytes_atomic, write_text_atomic

__all__ = ["SENSOR_STUDY_TRUTH", "run_sensor_studies", "sensor_plane_trial"]

#: The paper's section-6 errors of stage 1.
SENSOR_STUDY_TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
}
#: The surface state of the Fig. 6, grid and location sweeps: 10 um, 5 mm correlation.
STUDY_SURFACE = 1e-5
_SHOWN = ("delta_x_deg", "d_z_mm", "theta1_off_deg")


def sensor_plane_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], noise: NoiseModel, seed: Sequence[int],
    combine: str = "paper",
) -> dict[str, float] | None:
    """One stage-1 campaign read through ``noise``: the estimates (mm, deg), or None if it failed."""
    truth_si = to_si(truth_mm_deg)
    try:
        kinematics = model_kinematics(setup)
        # no warm start from the worker's previous trial: the numbers do not depend on the pool
        kinematics.forget_solutions()
        kinematics.set_parameters({k: v for k, v in truth_si.items() if v != 0.0})
        sensor = LaserSensor(range=tuple(setup.sensor_range))
        readings = simulate_plane(kinematics, setup, nominal_planner(setup),
                                  np.random.default_rng(list(seed)), noise, sensor)
        visits = group_plane_readings(readings.knot, readings.joints, readings.distance)
        stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor, combine)
        return stage.solve([truth_si.get(k, 0.0) for k in PLANE_KEYS]).estimates
    except IdentificationError:
        return None


def _points(setup: CampaignSetup) -> list[tuple[str, float, CampaignSetup, dict, NoiseModel]]:
    truth = dict(SENSOR_STUDY_TRUTH)
    points = []
    for a_mm in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5):
        points.append(("noise", a_mm, setup, truth, NoiseModel.lb12(a_mm * 1e-3, surface=STUDY_SURFACE)))
    for n in (3, 5, 7, 10, 13, 16):
        points.append(("grid", n * n, with_grid(setup, knots=(n, n)), truth,
                       NoiseModel.lb12(1e-4, surface=STUDY_SURFACE)))
    for d_mm in (0.0, 1.0, 2.0):
        points.append(("location d_xc_mm", d_mm, setup, {**truth, "sensor_d_x_mm": d_mm},
                       NoiseModel.lb12(1e-4, surface=STUDY_SURFACE)))
    for a_deg in (0.5, 1.0):
        points.append(("location delta_xc_deg", a_deg, setup, {**truth, "sensor_delta_x_deg": a_deg},
                       NoiseModel.lb12(1e-4, surface=STUDY_SURFACE)))
    for s_um in (0.0, 5.0, 10.0, 20.0, 50.0):
        points.append(("surface", s_um, setup, truth, NoiseModel.lb12(1e-4, surface=s_um * 1e-6)))
    return points


def _prediction(setup: CampaignSetup, truth: Mapping[str, float], noise: NoiseModel) -> tuple[dict, dict]:
    """The bound of the reading noise alone, and with the surface and gain terms added."""
    alone = plane_stage_bound(setup, to_si(truth), NoiseModel(noise.reading_std * math.sqrt(3.0)))
    per_knot = len(setup.grid.theta4) * setup.grid.samples
    combined = math.sqrt(noise.reading_std**2 + per_knot * noise.surface**2)
    with_surface = plane_stage_bound(setup, to_si(truth), NoiseModel(combined * math.sqrt(3.0)))
    stand_off = setup.grid.height + setup.sensor_offset[2] - setup.plane_height
    predicted = dict(with_surface.std)
    predicted["d_z_mm"] = math.hypot(predicted["d_z_mm"], stand_off * 1e3 * noise.gain_std)
    return alone.std, predicted


def run_sensor_studies(
    setup: CampaignSetup,
    out_dir: str | PathLike[str],
    trials: int = 20,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    executor: Executor | None = None,
) -> Path:
    """Run the four sweeps; write ``sensor_study.csv``, ``.png`` and ``.md`` in ``out_dir``.

    Returns:
        The CSV's path.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text, png, summary = _study(setup, trials, seed, workers, progress, executor)
    csv_path = out / "sensor_study.csv"
    write_text_atomic(csv_path, text)
    write_bytes_atomic(out / "sensor_study.png", png)
    write_text_atomic(out / "sensor_study.md", summary)
    return csv_path


def _study(setup, trials, seed, workers, progress, executor) -> tuple[str, bytes, str]:
    """The four sweeps: the CSV's text, the PNG's bytes and the Markdown summary."""
    points = _points(setup)
    args = [(design, truth, noise, (seed, p, t)) for p, (_, _, design, truth, noise) in enumerate(points)
            for t in range(trials)]
    results = run_trials(sensor_plane_trial, args, executor, workers, progress)
    rows = []
    for p, (study, value, design, truth, noise) in enumerate(points):
        good = [r for r in results[p * trials:(p + 1) * trials] if r is not None]
        bound, predicted = _prediction(design, truth, noise)
        for key in PLANE_KEYS:
            values = np.array([r[key] for r in good])
            rows.append({
                "study": study, "value": value, "parameter": key, "truth": truth[key],
                "mean_error": float(values.mean() - truth[key]) if good else math.nan,
                "std": float(values.std(ddof=1)) if len(good) > 1 else math.nan,
                "crb_std": bound[key], "predicted_std": predicted[key],
                "trials": len(good), "failed": trials - len(good),
            })
    header = list(rows[0])
    text = ",".join(header) + "\n" + "".join(
        ",".join(f"{row[h]:.6g}" if isinstance(row[h], float) else str(row[h]) for h in header) + "\n"
        for row in rows
    )
    return text, _plot(rows, trials), _summary(rows, trials)


def sensor_study_outputs(setup, out_dir, trials, seed, executor, workers, progress):
    """``study sensor``: ``sensor_study.csv``, ``.png`` and ``summary.txt``, written with the other
    outputs of :func:`~identification.delta4.studies.runner.run_study`."""
    from identification.delta4.studies.runner import _OUTPUTS, _write_text

    text, png, summary = _study(setup, trials, seed, workers, progress, executor)
    csv_path = out_dir / "sensor_study.csv"
    _write_text(csv_path, text)
    _OUTPUTS.get().add_bytes(out_dir / "sensor_study.png", png)
    _write_text(out_dir / "summary.txt", summary.replace("![Stage 1 read by the LB-12 as specified]"
                                                               "(sensor_study.png)", ""))
    return csv_path


def _summary(rows: list[dict], trials: int) -> str:
    def row(study, value, key):
        return next(r for r in rows if r["study"] == study and r["value"] == value and r["parameter"] == key)

    gain_only = row("surface", 0.0, "d_z_mm")
    surface = row("surface", 10.0, "theta1_off_deg")
    lines = [
        "# Stage 1 with the sensor as specified",
        "",
        "The paper's sections 6c ('the surface state on the plane P has to be carefully checked') and 7a "
        "(the Keyence LB-12: resolution 2 um, linearity 0.5 %).",
        "",
        "Generated by `identification.delta4.studies.sensor_studies.run_sensor_studies` on the paper's set-up "
        "(section-6 truth, 10 x 10 knots unless swept, theta4 and theta4 + 180 deg, 30 readings "
        f"each), {trials} Monte Carlo trials per point. Every campaign draws the LB-12's gain error "
        "uniformly within its 0.5 % linearity and rounds every reading to 2 um (`NoiseModel.lb12`); "
        "the noise, grid and location sweeps also lay a 10 um surface state (5 mm correlation) "
        "under the spot. `crb`: the bound of the reading noise alone; `predicted`: the bound with "
        "the surface state as per-knot noise, and d_z's gain term `t0 linearity / sqrt(3)`.",
        "",
        "## Findings",
        "",
        f"* The gain error is a bias of the whole campaign that goes into d_z: {gain_only['std']:.3f} mm "
        f"spread over sensors (predicted {gain_only['predicted_std']:.3f}) against {gain_only['crb_std']:.3f} mm "
        "for the +-0.1 mm noise alone; the tilts and offsets only scale by `1 + g`.",
        "* The 2 um resolution is invisible beside +-0.1 mm of noise (std `q / sqrt(12)` = 0.6 um).",
        f"* A 10 um surface state, shared by a knot's 60 readings, spreads theta1_off by {surface['std']:.3f} deg "
        f"(predicted {surface['predicted_std']:.3f}) against {surface['crb_std']:.3f} deg for the noise alone: "
        "the readings do not average it, which is the paper's 'surface state ... has to be carefully "
        "checked'. Above ~7 um (the noise's per-knot `0.058 mm / sqrt(60)`) it dominates.",
        "",
        "![Stage 1 read by the LB-12 as specified](sensor_study.png)",
        "",
        "| study | value | parameter | mean error | std | crb | predicted |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["parameter"] in _SHOWN:
            lines.append(
                f"| {r['study']} | {r['value']:g} | `{r['parameter']}` | {r['mean_error']:+.4f} | "
                f"{r['std']:.4f} | {r['crb_std']:.4f} | {r['predicted_std']:.4f} |"
            )
    return "\n".join(lines) + "\n"


def _plot(rows: list[dict], trials: int) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    studies = ("noise", "grid", "surface")
    labels = {"noise": "reading noise half-width (mm)", "grid": "M (knots)", "surface": "surface state std (um)"}
    figure, axes = plt.subplots(len(_SHOWN), len(studies), figsize=(12.6, 9.0), squeeze=False)
    figure.suptitle(f"Stage 1 read by the LB-12 as specified, {trials} trials: Monte Carlo std (dots), "
                    "bound of the noise alone (line), prediction with surface and gain (dashed)", fontsize=10)
    for c, study in enumerate(studies):
        for r, key in enumerate(_SHOWN):
            ax = axes[r][c]
            sel = [row for row in rows if row["study"] == study and row["parameter"] == key]
            x = [row["value"] for row in sel]
            ax.plot(x, [row["std"] for row in sel], "o", label="Monte Carlo std")
            ax.plot(x, [row["crb_std"] for row in sel], "-", label="CRB, noise alone")
            ax.plot(x, [row["predicted_std"] for row in sel], "--", label="predicted")
            ax.plot(x, [abs(row["mean_error"]) for row in sel], "x", label="|mean error|")
            if study == "grid":
                ax.set_xscale("log")
            ax.set_xlabel(labels[study])
            ax.set_ylabel(key)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    figure.tight_layout()
    png = io.BytesIO()
    figure.savefig(png, dpi=100, format="png")
    plt.close(figure)
    return png.getvalue()
