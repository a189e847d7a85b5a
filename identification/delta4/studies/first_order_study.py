"""What the paper's first-order model costs against the exact one, noise-free.

Each trial simulates one campaign of a known truth with the exact model (no noise, one reading
per visit), then runs the two-stage procedure twice: exact (:class:`PlaneStage` then
:class:`EdgeStage`) and first-order (:class:`FirstOrderPlaneStage` then
:class:`FirstOrderEdgeStage`, stage 2 holding the first-order stage 1), and returns the errors
of both against the truth. Whatever error the exact chain leaves is round-off; the first-order
chain's is the cost of the model.

Two sweeps: random truths over the paper's error ranges (angles and offsets uniform in +-3 deg,
lengths in +-5 mm), and the paper's section-6 truth scaled by 1/8 ... 2, whose log-log slopes
show the order of each error (2: a second-order term; 1: stage 2's stand-off times the tilt).
The sensor's range is widened for the study (offsets of 3 deg move the plate by ~16 mm), since
the question is the model, not the stand-off.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from os import PathLike
from pathlib import Path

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
from identification.delta4.first_order_model import FirstOrderEdgeStage, FirstOrderPlaneStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.delta4.studies.runner import run_trials
from identification.outputs.text_files import write_bytes_atomic, write_text_atomic

__all__ = ["NINE_KEYS", "PAPER_RANGES", "first_order_trial", "random_truth", "run_first_order_study"]

NINE_KEYS = (*PLANE_KEYS, *EDGE_KEYS)
#: The paper's error ranges: +-3 deg for angles and offsets, +-5 mm for lengths.
PAPER_RANGES = {key: (5.0 if key.endswith("_mm") else 3.0) for key in NINE_KEYS}
#: The section-6 truth (stage 1) and Table 2's fourth row (stage 2), scaled in the second sweep.
SCALED_TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
SCALES = (0.125, 0.25, 0.5, 1.0, 2.0)


def study_setup(setup: CampaignSetup) -> CampaignSetup:
    """The set-up with one reading per visit and a sensor range wide enough for any truth."""
    return dataclasses.replace(setup, sensor_range=(0.0, 0.2),
                               grid=dataclasses.replace(setup.grid, samples=1))


def random_truth(rng: np.random.Generator, ranges: Mapping[str, float] = PAPER_RANGES) -> dict[str, float]:
    """A truth (mm, deg) uniform in ``+-ranges`` for each of the nine keys."""
    return {key: float(rng.uniform(-bound, bound)) for key, bound in ranges.items()}


def first_order_trial(setup: CampaignSetup, truth_mm_deg: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """Errors (identified - true, mm and deg) of the exact and the first-order two-stage chains.

    Returns:
        ``{"exact": {key: error}, "first_order": {key: error}}`` over the nine keys.
    """
    truth = to_si(truth_mm_deg)
    kinematics = model_kinematics(setup)
    kinematics.forget_solutions()       # no warm start from the worker's previous trial
    kinematics.set_parameters(truth)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    rng = np.random.default_rng(0)
    plane = simulate_plane(kinematics, setup, nominal_planner(setup), rng, NoiseModel(), sensor)
    edges = simulate_edges(kinematics, setup, compensating_planner(setup, truth), rng, NoiseModel(), sensor)
    visits = group_plane_readings(plane.knot, plane.joints, plane.distance)
    out = {}
    for name, plane_kind, edge_kind in (("exact", None, None),
                                        ("first_order", FirstOrderPlaneStage, FirstOrderEdgeStage)):
        stage1 = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor)
        fit1 = (stage1 if plane_kind is None else plane_kind(stage1)).solve()
        stage2 = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS,
                           to_si(fit1.estimates), sensor)
        fit2 = (stage2 if edge_kind is None else edge_kind(stage2)).solve()
        estimates = {**fit1.estimates, **fit2.estimates}
        out[name] = {key: estimates[key] - truth_mm_deg.get(key, 0.0) for key in NINE_KEYS}
    return out


def run_first_order_study(
    setup: CampaignSetup,
    out_dir: str | PathLike[str],
    draws: int = 20,
    seed: int = 0,
    workers: int | None = 2,
    executor: Executor | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Path, Path]:
    """Run both sweeps; write ``first_order_study.md`` and ``first_order_study.png``.

    Returns:
        The Markdown and PNG paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    markdown, png, _ = _study(setup, draws, seed, workers, executor, progress)
    md_path = out / "first_order_study.md"
    png_path = out / "first_order_study.png"
    write_bytes_atomic(png_path, png)
    write_text_atomic(md_path, markdown)
    return md_path, png_path


def _study(setup, draws, seed, workers, executor, progress) -> tuple[str, bytes, list[list]]:
    """Both sweeps: the Markdown page, the PNG's bytes and the CSV's rows."""
    design = study_setup(setup)
    rng = np.random.default_rng(seed)
    truths = [random_truth(rng) for _ in range(draws)]
    scaled = [{k: s * v for k, v in SCALED_TRUTH.items()} for s in SCALES]
    jobs = truths + scaled
    results = run_trials(first_order_trial, [(design, truth) for truth in jobs], executor, workers, progress)
    bound = {
        **plane_stage_bound(setup, to_si(SCALED_TRUTH), NoiseModel(1e-4)).std,
        **edge_stage_bound(setup, to_si(SCALED_TRUTH), NoiseModel(math.radians(0.1))).std,
    }
    predictions = [_predicted(setup, truth) for truth in truths]
    markdown = _markdown(setup, results[:draws], results[draws:], bound, draws, predictions)
    rows = []
    for i, (truth, result) in enumerate(zip(jobs, results)):
        sweep, point = ("random", i) if i < draws else ("scaled", SCALES[i - draws])
        predicted = predictions[i] if i < draws else _predicted(setup, truth)
        for key in NINE_KEYS:
            rows.append([sweep, point, key, truth[key], result["exact"][key], result["first_order"][key],
                         predicted.get(key, math.nan), bound[key]])
    return markdown, _plot(results[draws:], bound), rows


def first_order_outputs(setup, out_dir, trials, seed, executor, workers, progress):
    """``study first-order``: ``first_order_study.csv``, ``.png`` and ``summary.txt`` (the page's text),
    written with the other outputs of :func:`~identification.delta4.studies.runner.run_study`;
    ``trials`` is the number of random truths."""
    from identification.delta4.studies.runner import _OUTPUTS, _write_csv, _write_text

    markdown, png, rows = _study(setup, trials, seed, workers, executor, progress)
    csv_path = out_dir / "first_order_study.csv"
    _write_csv(csv_path, ["sweep", "point", "parameter", "truth", "exact_error", "first_order_error",
                          "closed_form_error", "crb_std"], rows)
    _write_text(out_dir / "summary.txt", markdown.replace("![first-order errors against the scale of the truth]"
                                                                "(first_order_study.png)", ""))
    _OUTPUTS.get().add_bytes(out_dir / "first_order_study.png", png)
    return csv_path


def _predicted(setup: CampaignSetup, truth_mm_deg: Mapping[str, float]) -> dict[str, float]:
    """The first-order chain's errors in closed form (mm).

    d_z takes up the dropped cosine, ``(Z0 - h_P) (delta_x^2 + delta_y^2) / 2``. d_x, d_y take up
    the stand-off ``tau`` times the tilt (the spot is ``tau (-delta_y, delta_x)`` from below
    ``O_c``) and the yaw-tilt products of ``Rz Ry Rx`` on the lever ``L = z_sweep + Z_c - Z0``
    from the base to ``O_c``: ``(delta_x delta_z, delta_y delta_z) L``.
    """
    ax, ay, az = (math.radians(truth_mm_deg[k]) for k in ("delta_x_deg", "delta_y_deg", "delta_z_deg"))
    height = (setup.base_position[2] - setup.plane_height) * 1e3
    stand_off = (setup.sweep.height + setup.sensor_offset[2] - setup.cylinders[0].top) * 1e3
    lever = (setup.sweep.height + setup.sensor_offset[2] - setup.base_position[2]) * 1e3
    return {
        "d_z_mm": height * (ax * ax + ay * ay) / 2,
        "d_x_mm": -stand_off * ay + lever * ax * az,
        "d_y_mm": stand_off * ax + lever * ay * az,
    }


def _unit(key: str) -> str:
    return "mm" if key.endswith("_mm") else "deg"


def _markdown(setup, random_results, scaled_results, bound, draws, predictions) -> str:
    lines = [
        "# The paper's first-order model against the exact one",
        "",
        "The paper's sections 4.1 and 6: its simulations 'validate modeling approximations', d_i = Z - h_P with "
        "the small-angle base matrix.",
        "",
        "Generated by `identification.delta4.studies.first_order_study.run_first_order_study` (noise-free "
        "campaigns simulated with the exact model on the paper's set-up: plane at "
        f"{setup.plane_height * 1e3:g} mm, {setup.grid.knots[0]} x {setup.grid.knots[1]} knots at theta4 and "
        f"theta4 + 180 deg, {len(setup.cylinders)} cylinders on a {setup.sweep.radius * 1e3:g} mm circle, "
        "stand-off 40 mm). Each campaign is identified by the two-stage chain twice: with the "
        "exact model (`PlaneStage`, `EdgeStage`) and with the paper's first-order model "
        "(`FirstOrderPlaneStage`: `d_i ~ Z - h_P` with the small-angle base matrix; "
        "`FirstOrderEdgeStage`: the edge at the sensor origin's first-order coordinates), stage 2 "
        "holding its own chain's stage 1.",
        "",
        f"## Cost over the paper's error ranges ({draws} random truths, angles and offsets in "
        "+-3 deg, lengths in +-5 mm)",
        "",
        "| parameter | first-order max abs error | first-order rms error | max abs error left by the "
        "closed form | exact max abs error | bound (0.1 mm, 0.1 deg joint noise) |",
        "|---|---|---|---|---|---|",
    ]
    for key in NINE_KEYS:
        fo = np.array([r["first_order"][key] for r in random_results])
        ex = np.array([r["exact"][key] for r in random_results])
        if key in predictions[0]:
            left = np.array([r["first_order"][key] - p[key] for r, p in zip(random_results, predictions)])
            closed = f"{np.max(np.abs(left)):.4f} {_unit(key)}"
        else:
            closed = "-"
        lines.append(
            f"| `{key}` | {np.max(np.abs(fo)):.4f} {_unit(key)} | {math.sqrt(np.mean(fo**2)):.4f} {_unit(key)} | "
            f"{closed} | {np.max(np.abs(ex)):.1e} | {bound[key]:.3f} {_unit(key)} |"
        )
    lines += [
        "",
        "## Order of the errors (the section-6 truth scaled by s)",
        "",
        "| s | " + " | ".join(f"`{k}`" for k in NINE_KEYS) + " |",
        "|---|" + "---|" * len(NINE_KEYS),
    ]
    for s, r in zip(SCALES, scaled_results):
        lines.append(f"| {s:g} | " + " | ".join(f"{r['first_order'][k]:+.2e}" for k in NINE_KEYS) + " |")
    slopes = _slopes(scaled_results)
    cells = ("-" if math.isnan(slopes[k]) else f"{slopes[k]:.2f}" for k in NINE_KEYS)
    lines.append("| slope | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Slope: log-log slope of |error| between s = 0.25 and s = 1 (2 for a second-order term, 1 "
        "for a first-order one).",
        "",
        "## Findings",
        "",
        "* The offsets cost nothing: both models use the exact direct kinematics, and the dropped "
        "terms are (nearly) the same at every knot, so a constant takes them up.",
        "* That constant is d_z's: the exact reading is longer by `(Z0 - h_P) (delta_x^2 + "
        "delta_y^2) / 2` (0.65 m times the dropped cosine), which the closed form predicts to the "
        "column above; over +-3 deg it reaches "
        f"{max(abs(r['first_order']['d_z_mm']) for r in random_results):.2f} mm, "
        f"{max(abs(r['first_order']['d_z_mm']) for r in random_results) / bound['d_z_mm']:.0f} times "
        "the noise bound; it passes the bound once the tilt exceeds 0.8 deg "
        "(`sqrt(delta_x^2 + delta_y^2)`).",
        "* Stage 2 is first order only in name: putting the edge below `O_c` drops the stand-off "
        "`tau = 40 mm` times the tilt, a first-order term (0.7 mm per degree), and the yaw-tilt "
        "products of `Rz Ry Rx` on the 0.57 m lever add a second-order one; together they reach "
        f"{max(abs(r['first_order']['d_x_mm']) for r in random_results):.1f} mm on d_x over the "
        "ranges, tens of times the bound. Whatever the closed form leaves is the tilt's and the "
        "yaw's second-order terms on the 200 mm circle.",
        "* delta_x, delta_y: third order, below 0.01 deg; delta_z: second order, up to "
        f"{max(abs(r['first_order']['delta_z_deg']) for r in random_results):.3f} deg "
        f"({max(abs(r['first_order']['delta_z_deg']) for r in random_results) / bound['delta_z_deg']:.0f} "
        "times its bound).",
        "",
        "![first-order errors against the scale of the truth](first_order_study.png)",
        "",
    ]
    return "\n".join(lines)


def _slopes(scaled_results) -> dict[str, float]:
    i, j = SCALES.index(0.25), SCALES.index(1.0)
    out = {}
    for key in NINE_KEYS:
        a, b = abs(scaled_results[i]["first_order"][key]), abs(scaled_results[j]["first_order"][key])
        # below 1e-9 an error is round-off: no order to read
        out[key] = math.log(b / a) / math.log(SCALES[j] / SCALES[i]) if min(a, b) > 1e-9 else math.nan
    return out


def _plot(scaled_results: Sequence[dict], bound: Mapping[str, float]) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12.0, 5.0))
    scales = np.array(SCALES)
    panels = ((axes[0], PLANE_KEYS, "stage 1 (plane)", "d_z_mm"), (axes[1], EDGE_KEYS, "stage 2 (edges)", "d_x_mm"))
    for ax, keys, title, reference in panels:
        for key in keys:
            errors = np.abs([r["first_order"][key] for r in scaled_results])
            if np.max(errors) < 1e-9:
                continue  # the offsets: round-off only, the first-order model costs them nothing
            ax.loglog(scales, errors, "o-", label=f"{key} ({_unit(key)})")
        ref = abs(scaled_results[SCALES.index(1.0)]["first_order"][reference])
        ax.loglog(scales, ref * scales**2, "k:", label=f"slope 2 through {reference}")
        ax.loglog(scales, ref * scales, "k--", label=f"slope 1 through {reference}")
        ax.axhline(bound[reference], color="grey", lw=1.0, label=f"noise bound of {reference}")
        ax.set_xticks(scales, ["1/8", "1/4", "1/2", "1", "2"])
        ax.minorticks_off()
        ax.set_xlabel("scale s of the section-6 truth (s = 1: 1-1.5 deg, 1-5 mm)")
        ax.set_ylabel("|first-order error| (mm or deg)")
        ax.set_title(f"Paper's first-order model, {title}", fontsize=11)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    axes[0].text(0.02, 0.97, "theta1..3_off: no error (round-off)", transform=axes[0].transAxes,
                 fontsize=8, va="top")
    figure.tight_layout()
    png = io.BytesIO()
    figure.savefig(png, dpi=100, format="png")
    plt.close(figure)
    return png.getvalue()
