"""Section 6b (grid size) and Fig. 6 (noise) under both readings of the paper's noise.

Section 6 puts "a randomly distributed and non biased noise which range is +-0.1 mm" on "each
computation of d_i". Two readings of that sentence:

* ``per reading``: every one of a knot's 2 x 30 readings carries +-a and ``d_i`` is their
  weighted mean (section 7d's protocol), so ``d_i``'s error has std ``a / sqrt(3 * 60)``;
* ``per distance``: ``d_i`` itself carries +-a, std ``a / sqrt(3)``, ``sqrt(60)`` times more.
  Simulated as one reading per visit of +-a sqrt(2), equal weights (the same variance of
  ``d_i``: a least-squares spread depends on the variances only).

Both are run on the grid sweep (M = 9 ... 256) and the noise sweep (0.1 ... 0.5 mm), beside
their Cramer-Rao bounds. The grid sweep's trials are also read as the paper's runs may have
been, one run per M: how often a single run finds M = 256 no better than M = 9, and how often
its best M is 64 or 100.
"""

from __future__ import annotations

import math

import numpy as np

from delta_pin import to_si
from identification.delta4.cramer_rao import plane_stage_bound, with_grid
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS

__all__ = ["GRID_SIDES", "NOISE_LEVELS_MM", "READINGS", "reading_design"]

#: The two readings of the paper's noise.
READINGS = ("per reading", "per distance")
#: Knots per side of the grid sweep (M = 9 ... 256).
GRID_SIDES = (3, 5, 7, 8, 10, 13, 16)
#: Noise half-widths of the noise sweep, mm.
NOISE_LEVELS_MM = (0.1, 0.2, 0.3, 0.4, 0.5)
_SHOWN = ("delta_x_deg", "d_z_mm", "theta1_off_deg")


def reading_design(setup, reading: str, amplitude: float):
    """The set-up and per-reading noise amplitude [m] that simulate ``reading`` at ``amplitude`` [m]."""
    if reading == "per reading":
        return setup, amplitude
    visits = len(setup.grid.theta4)
    return with_grid(setup, samples=1), amplitude * math.sqrt(visits)


def run_noise_readings(setup, out_dir, trials, seed, executor, workers, progress):
    """The study behind ``study noise-readings`` (:func:`~.runner.run_study`'s signature)."""
    from identification.delta4.studies.runner import (
        PAPER_TRUTH_MM_DEG,
        _figure,
        _plane_truth,
        _run,
        _save,
        _statistics,
        _Task,
        _write_csv,
        _write_text,
        plane_trial,
    )

    truth = _plane_truth(PAPER_TRUTH_MM_DEG)
    points, tasks = [], []
    for reading in READINGS:
        for n in GRID_SIDES:
            design, amplitude = reading_design(with_grid(setup, knots=(n, n)), reading, 1e-4)
            points.append(("grid-size", reading, n * n, 0.1, design, amplitude))
        for a_mm in NOISE_LEVELS_MM:
            design, amplitude = reading_design(setup, reading, a_mm * 1e-3)
            points.append(("noise", reading, setup.grid.knots[0] * setup.grid.knots[1], a_mm, design, amplitude))
    for p, (_, _, _, _, design, amplitude) in enumerate(points):
        tasks += [_Task(p, plane_trial, (design, truth, amplitude, "uniform", (seed, p, t))) for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    rows, stats, per_trial = [], {}, {}
    for p, (sweep, reading, m, a_mm, design, amplitude) in enumerate(points):
        mine = [r for t, r in zip(tasks, results) if t.point == p]
        mean, std, failed = _statistics(mine, PLANE_KEYS)
        bound = plane_stage_bound(design, to_si(truth), NoiseModel(amplitude, "uniform"))
        for key in PLANE_KEYS:
            rows.append([sweep, reading, m, a_mm, key, truth[key], mean[key], std[key], bound.std[key],
                         std[key] / bound.std[key], trials - failed, failed])
            stats[(sweep, reading, m, a_mm, key)] = (mean[key] - truth[key], std[key], bound.std[key])
        if sweep == "grid-size":
            per_trial[(reading, m)] = [None if r is None else {k: r[k] - truth[k] for k in PLANE_KEYS} for r in mine]
    csv_path = out_dir / "noise-readings.csv"
    _write_csv(csv_path, ["sweep", "reading", "M", "noise_mm", "parameter", "truth", "mean", "std", "crb_std",
                          "std_over_crb", "trials", "failed"], rows)
    single = _single_runs(per_trial)
    _write_text(out_dir / "summary.txt", _summary(stats, single, trials, setup))
    figure, axes = _figure(2, 3, f"Both readings of the paper's noise, {trials} trials: MC std (dots), CRB (lines); "
                                 "paper: ~0.1 mm / 0.1 deg below 0.3 mm, 'not really sensitive' to M")
    ms = [n * n for n in GRID_SIDES]
    level_m = setup.grid.knots[0] * setup.grid.knots[1]
    for col, key in enumerate(_SHOWN):
        for reading, colour in zip(READINGS, ("tab:blue", "tab:red")):
            ax = axes[0][col]
            ax.plot(ms, [stats[("grid-size", reading, m, 0.1, key)][1] for m in ms], "o", color=colour, label=reading)
            ax.plot(ms, [stats[("grid-size", reading, m, 0.1, key)][2] for m in ms], "-", color=colour, lw=0.8)
            ax = axes[1][col]
            ax.plot(NOISE_LEVELS_MM, [stats[("noise", reading, level_m, a, key)][1] for a in NOISE_LEVELS_MM], "o",
                    color=colour, label=reading)
            ax.plot(NOISE_LEVELS_MM, [stats[("noise", reading, level_m, a, key)][2] for a in NOISE_LEVELS_MM], "-",
                    color=colour, lw=0.8)
        axes[0][col].set_xscale("log")
        axes[0][col].set_yscale("log")
        axes[0][col].set_xlabel("M (section 6b), noise +-0.1 mm")
        axes[1][col].set_yscale("log")
        axes[1][col].set_xlabel(f"noise half-width a [mm] (Fig. 6), M = {level_m}")
        axes[1][col].axhline(0.1, color="k", ls=":", lw=1.0, label="paper: 0.1 below 0.3 mm")
        axes[1][col].axvline(0.3, color="k", ls=":", lw=0.6)
        for row in (0, 1):
            axes[row][col].set_ylabel(f"std {key}")
            axes[row][col].grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7)
    axes[1][0].legend(fontsize=7)
    _save(figure, out_dir / "noise-readings.png")
    return csv_path


def _single_runs(per_trial) -> dict:
    """Single-run statistics of the grid sweep: per reading and key, the fraction of runs with
    ``|e(M=256)| >= |e(M=9)|`` and the fraction whose best M is 64 or 100."""
    out = {}
    ms = [n * n for n in GRID_SIDES]
    for reading in READINGS:
        count = min(len(per_trial[(reading, m)]) for m in ms)
        for key in PLANE_KEYS:
            worse, best, runs = 0, 0, 0
            for t in range(count):
                errors = [per_trial[(reading, m)][t] for m in ms]
                if any(e is None for e in errors):
                    continue
                size = [abs(e[key]) for e in errors]
                runs += 1
                worse += size[-1] >= size[0]
                best += ms[int(np.argmin(size))] in (64, 100)
            out[(reading, key)] = (worse / runs if runs else math.nan, best / runs if runs else math.nan, runs)
    return out


def _slope(values_m: list[float], values: list[float]) -> float:
    if len(set(values_m)) < 2:
        return math.nan
    return float(np.polyfit(np.log(values_m), np.log(values), 1)[0])


def _summary(stats, single, trials: int, setup) -> str:
    ms = [n * n for n in GRID_SIDES]
    level_m = setup.grid.knots[0] * setup.grid.knots[1]
    ratios = [s[1] / s[2] for s in stats.values() if s[2] > 0 and math.isfinite(s[1])]
    lines = [
        "Noise-readings study (the paper's section 6b, grid size, and Fig. 6 / section 6c, noise) under both "
        f"readings of the noise; grid at h_u = {setup.grid.height * 1e3:g} mm, {trials} trials a point.",
        "",
        f"Monte Carlo std / Cramer-Rao bound over {len(ratios)} rows: {min(ratios):.2f} to {max(ratios):.2f}, mean "
        f"{float(np.mean(ratios)):.2f} (Monte Carlo error of one ratio {1 / math.sqrt(2 * (trials - 1)):.2f})",
        "",
        "Section 6b, std from M = 9 to M = 256 (log-log slope of the bound; -0.5 would be 1/sqrt(M)):",
    ]
    for reading in READINGS:
        for key in _SHOWN:
            crb = [stats[("grid-size", reading, m, 0.1, key)][2] for m in ms]
            mc = [stats[("grid-size", reading, m, 0.1, key)][1] for m in ms]
            lines.append(f"  {reading:<12} {key:<15} MC {mc[0]:.3f} -> {mc[-1]:.3f}, CRB {crb[0]:.3f} -> {crb[-1]:.3f}, "
                         f"slope {_slope(ms, crb):+.2f}")
    lines.append("Single runs (one trial per M, as a paper's figure of one run would show): fraction of runs with "
                 "|error(M=256)| >= |error(M=9)|, and with the best M at 64 or 100 (2/7 = 0.29 by chance):")
    for reading in READINGS:
        for key in _SHOWN:
            worse, best, runs = single[(reading, key)]
            lines.append(f"  {reading:<12} {key:<15} {worse:.2f}, {best:.2f} ({runs} runs)")
    lines.append(f"Fig. 6, std at a = 0.3 mm (M = {level_m}); paper: about 0.1 mm / 0.1 deg:")
    for reading in READINGS:
        cells = ", ".join(f"{key} {stats[('noise', reading, level_m, 0.3, key)][1]:.3f} "
                          f"(CRB {stats[('noise', reading, level_m, 0.3, key)][2]:.3f})" for key in _SHOWN)
        lines.append(f"  {reading:<12} {cells}")
    readings = setup.grid.samples * len(setup.grid.theta4)
    bounds = [stats[("noise", "per reading", level_m, 0.3, key)][2] / 0.1 for key in _SHOWN]
    lines += [
        "",
        "Findings:",
        "- Under either reading the spread falls steadily with M: independent errors on the M knots of a grid of "
        "fixed extent +-L add up their information, a tilt's as sum x^2 = M L^2 (n + 1) / (3 (n - 1)) for n x n "
        "knots, so the std falls as M^-0.4 here (4.0 times from 3 x 3 to 16 x 16 by this sum, 3.9 by the bound; "
        "a coarse grid has its knots at the edges). No reading of the noise gives the paper's insensitivity to M; "
        "a single run per M often hides the trend.",
        f"- Per distance, every spread is sqrt({readings}) = {math.sqrt(readings):.1f} times the per-reading one: "
        f"the paper's 0.1 at 0.3 mm is far out of reach; per reading the bound is {min(bounds):.1f}-"
        f"{max(bounds):.1f} times the paper's figure.",
    ]
    return "\n".join(lines) + "\n"
