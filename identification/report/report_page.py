"""One self-contained HTML page that reports a calibration: send it to a colleague as it is.

The page holds everything inline (CSS, the figures as base64 PNG, the 3D scene as an iframe
``srcdoc``), so it renders offline and from a mail attachment. Its input is a plain
:class:`ReportData` (or the same as a dict), which any calibration can fill:

    render_report(data: ReportData | Mapping) -> str
    write_report(data: ReportData | Mapping, path) -> Path

``ReportData`` fields (units at the boundary: mm, deg, with the unit in the key):

- ``title``: the page's title.
- ``parameters``: rows ``{key, value, std, bound, truth}``: the estimate, its standard
  deviation, the Cramer-Rao bound (or None) and the true value of a simulation (or None), in the
  key's unit.
- ``correlation_keys`` / ``correlation``: the estimates' correlation matrix, drawn as a heat map.
- ``residuals``: sets ``{name, unit, before, after}``: each measurement's residuals under the
  nominal model and under the identified one.
- ``singular_values``: ``{stage name: [s_1, ..., s_n]}`` of the unit-scaled Jacobian.
- ``misfit``: tests ``{name, statistic, dof, p_value, passed, detail}``: the residuals against
  the stated noise (chi-square).
- ``unobservable``: sentences naming what the data cannot separate.
- ``positioning``: ``{x_mm, y_mm, before_mm, after_mm, after_label}``: the positioning error
  over workspace targets before and after calibration (``after_label`` says what "after" is).
- ``scene_html``: a standalone 3D page (``viz``'s static meshcat page), embedded, or None;
  ``scene_view_js``: a script run once it has loaded (a camera that frames the robot), or empty.
- ``warnings``: sentences; ``facts``: ``{label: text}`` shown at the top (robot, files, ...).

:func:`project_report_data` fills it for a ``calibration.toml`` project of any robot
(``calibrate``); the clients fill it for their own procedures.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from identification.fit.statistics import ChiSquareTest

__all__ = [
    "MisfitTest",
    "NoiseRow",
    "ParameterRow",
    "PositioningMap",
    "ReportData",
    "ResidualSet",
    "project_report",
    "project_report_data",
    "render_report",
    "write_report",
]

@dataclass(frozen=True)
class ParameterRow:
    """One parameter: estimate, std, bound and truth in the key's unit (mm or deg)."""

    key: str
    value: float
    std: float | None = None
    bound: float | None = None
    truth: float | None = None


@dataclass(frozen=True)
class ResidualSet:
    """One measurement's residuals before (nominal model) and after calibration, in ``unit``."""

    name: str
    unit: str
    before: tuple[float, ...]
    after: tuple[float, ...]


@dataclass(frozen=True)
class MisfitTest:
    """A chi-square test of residuals against the stated noise.

    Attributes:
        name: What was tested.
        statistic: ``sum (r_i / sigma_i)^2``.
        dof: Degrees of freedom (residuals minus identified parameters).
        p_value: Probability of a statistic at least as large under the stated noise.
        passed: Whether the residuals fit the stated noise (neither tail of
            :func:`~identification.fit.statistics.chi_square_test` rejects).
        detail: One sentence (the noise assumed, what a failure means).
    """

    name: str
    statistic: float
    dof: int
    p_value: float
    passed: bool
    detail: str = ""

    @classmethod
    def of(cls, name: str, test: ChiSquareTest, detail: str = "") -> MisfitTest:
        """The row of a :class:`~identification.fit.statistics.ChiSquareTest`: its verdict, not a rule of its own."""
        return cls(name, test.statistic, test.dof, test.p_value, test.passed, detail)


@dataclass(frozen=True)
class NoiseRow:
    """One noise of one measurement table: stated, estimated from the residuals, and in use.

    Attributes:
        name: The table and what one std is of (``marker1 (mm per coordinate)``).
        stated: The stated std, or None.
        estimated: What the residuals say.
        used: What the fit weighed by and the std come from.
        dof: Degrees of freedom of the estimate.
        source: ``stated``, ``estimated`` or ``estimate (stated rejected)``.
    """

    name: str
    stated: float | None
    estimated: float
    used: float
    dof: float
    source: str


@dataclass(frozen=True)
class PositioningMap:
    """Positioning error at workspace targets, in [mm], before and after calibration."""

    x_mm: tuple[float, ...]
    y_mm: tuple[float, ...]
    before_mm: tuple[float, ...]
    after_mm: tuple[float, ...]
    after_label: str = "after calibration"


@dataclass(frozen=True)
class ReportData:
    """Everything the page shows; see the module docstring."""

    title: str
    parameters: tuple[ParameterRow, ...]
    correlation_keys: tuple[str, ...] = ()
    correlation: tuple[tuple[float, ...], ...] = ()
    residuals: tuple[ResidualSet, ...] = ()
    singular_values: Mapping[str, Sequence[float]] = field(default_factory=dict)
    misfit: tuple[MisfitTest, ...] = ()
    unobservable: tuple[str, ...] = ()
    positioning: PositioningMap | None = None
    scene_html: str | None = None
    scene_view_js: str = ""
    warnings: tuple[str, ...] = ()
    facts: Mapping[str, str] = field(default_factory=dict)
    noise: tuple[NoiseRow, ...] = ()
    held_out: tuple[str, ...] = ()
    selection: Mapping | None = None

    @classmethod
    def from_dict(cls, data: Mapping) -> ReportData:
        """Build from plain dicts and lists (the JSON-like form)."""
        valid = {f.name for f in fields(cls)}
        unknown = set(data) - valid
        if unknown:
            raise ValueError(f"unknown report fields {sorted(unknown)}; valid: {sorted(valid)}")
        values = dict(data)
        values["parameters"] = tuple(
            p if isinstance(p, ParameterRow) else ParameterRow(**p) for p in data.get("parameters", ())
        )
        values["residuals"] = tuple(
            r if isinstance(r, ResidualSet) else ResidualSet(
                r["name"], r["unit"], tuple(map(float, r["before"])), tuple(map(float, r["after"])))
            for r in data.get("residuals", ())
        )
        values["misfit"] = tuple(m if isinstance(m, MisfitTest) else MisfitTest(**m) for m in data.get("misfit", ()))
        positioning = data.get("positioning")
        if positioning is not None and not isinstance(positioning, PositioningMap):
            values["positioning"] = PositioningMap(
                **{k: (tuple(map(float, v)) if k != "after_label" else v) for k, v in positioning.items()})
        values["correlation_keys"] = tuple(data.get("correlation_keys", ()))
        values["correlation"] = tuple(tuple(map(float, row)) for row in data.get("correlation", ()))
        values["unobservable"] = tuple(data.get("unobservable", ()))
        values["warnings"] = tuple(data.get("warnings", ()))
        values["noise"] = tuple(n if isinstance(n, NoiseRow) else NoiseRow(**n) for n in data.get("noise", ()))
        values["held_out"] = tuple(data.get("held_out", ()))
        return cls(**values)


# ---- figures ---------------------------------------------------------------------------------


def _png(figure) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    import matplotlib.pyplot as plt

    plt.close(figure)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 11})
    return plt


def _residual_figure(sets: Sequence[ResidualSet]) -> str:
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(sets), figsize=(5.2 * len(sets), 3.6), squeeze=False)
    for ax, item in zip(axes[0], sets):
        before, after = np.asarray(item.before), np.asarray(item.after)
        top = float(np.max(np.abs(np.concatenate([before, after])))) if before.size + after.size else 1.0
        bins = np.linspace(-top, top, 41) if top > 0 else 10
        ax.hist(before, bins=bins, alpha=0.6, color="#d62728", label=f"before (rms {_rms(before):.3g})")
        ax.hist(after, bins=bins, alpha=0.8, color="#1f77b4", label=f"after (rms {_rms(after):.3g})")
        ax.set_title(item.name)
        ax.set_xlabel(f"residual, {item.unit}")
        ax.set_ylabel("count")
        ax.legend(fontsize=9)
    figure.tight_layout()
    return _png(figure)


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2))) if values.size else 0.0


def _singular_figure(singular: Mapping[str, Sequence[float]]) -> str:
    plt = _pyplot()
    figure, ax = plt.subplots(figsize=(6.0, 3.4))
    for name, values in singular.items():
        values = np.asarray(values, dtype=float)
        ax.semilogy(np.arange(1, values.size + 1), values, "o-", label=f"{name} (cond {values[0] / values[-1]:.3g})")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value (per mm, per deg)")
    ax.set_xticks(range(1, max(len(v) for v in singular.values()) + 1))
    ax.legend(fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    return _png(figure)


def _positioning_figure(m: PositioningMap) -> str:
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(10.0, 4.2))
    before, after = np.asarray(m.before_mm), np.asarray(m.after_mm)
    for ax, values, label in ((axes[0], before, "before calibration"), (axes[1], after, m.after_label)):
        points = ax.scatter(m.x_mm, m.y_mm, c=values, cmap="viridis", s=90, vmin=0.0, vmax=float(values.max()) or 1.0)
        ax.set_title(f"{label}\nmax {values.max():.3g} mm, rms {_rms(values):.3g} mm", fontsize=10)
        ax.set_xlabel("x, mm")
        ax.set_ylabel("y, mm")
        ax.set_aspect("equal")
        figure.colorbar(points, ax=ax, label="error, mm")
    figure.tight_layout()
    return _png(figure)


# ---- the page --------------------------------------------------------------------------------

_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; }
td, th { padding: 3px 9px; border: 1px solid #ddd; text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f3f3f3; } td.key, th.key { text-align: left; font-family: monospace; }
table.heat td { width: 3.2em; font-size: 12px; }
.ok { color: #1a7f37; } .fail { color: #b42318; font-weight: bold; }
tr.recommended td { font-weight: bold; background: #eef6ee; }
.warn { background: #fff4e5; border-left: 4px solid #f59e0b; padding: 4px 8px; margin: 4px 0; }
img { max-width: 100%; } iframe { width: 100%; height: 600px; border: 1px solid #ccc; }
dl { display: grid; grid-template-columns: max-content auto; gap: 2px 14px; } dt { font-weight: bold; }
"""


def _number(value: float | None, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _heat_color(c: float) -> str:
    # blue for -1, white for 0, red for +1
    c = max(-1.0, min(1.0, c))
    if c >= 0:
        g = int(255 * (1 - c))
        return f"rgb(255,{g},{g})"
    g = int(255 * (1 + c))
    return f"rgb({g},{g},255)"


def _section_parameters(data: ReportData) -> str:
    truth = any(p.truth is not None for p in data.parameters)
    head = "<tr><th class='key'>parameter</th>" + ("<th>true</th>" if truth else "")
    head += "<th>identified</th><th>std</th><th>Cramer-Rao bound</th>" + ("<th>error</th>" if truth else "") + "</tr>"
    rows = []
    for p in data.parameters:
        cells = [f"<td class='key'>{html.escape(p.key)}</td>"]
        if truth:
            cells.append(f"<td>{_number(p.truth, 3)}</td>")
        cells += [f"<td>{_number(p.value)}</td>", f"<td>{_number(p.std)}</td>", f"<td>{_number(p.bound)}</td>"]
        if truth:
            error = None if p.truth is None else p.value - p.truth
            cells.append(f"<td>{'-' if error is None else f'{error:+.4f}'}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return ("<h2 id='parameters'>Parameters</h2><p>Values in the key's unit (mm or deg); std from the fit, "
            "the bound from the noise the set-up states.</p><table id='parameter-table'>" + head + "".join(rows)
            + "</table>")


def _section_correlation(data: ReportData) -> str:
    if not data.correlation_keys:
        return ""
    keys = data.correlation_keys
    head = "<tr><th></th>" + "".join(f"<th class='key' title='{html.escape(k)}'>{i + 1}</th>"
                                      for i, k in enumerate(keys)) + "</tr>"
    rows = []
    for i, (key, row) in enumerate(zip(keys, data.correlation)):
        cells = "".join(
            f"<td style='background:{_heat_color(c)};color:{'#fff' if abs(c) > 0.6 else '#222'}' "
            f"title='{html.escape(key)} / {html.escape(keys[j])}'>{c:+.2f}</td>"
            for j, c in enumerate(row)
        )
        rows.append(f"<tr><th class='key'>{i + 1} {html.escape(key)}</th>{cells}</tr>")
    return ("<h2 id='correlations'>Correlations</h2><p>Red +1, white 0, blue -1; |c| above 0.95 means the "
            "data barely separate the two.</p><table class='heat' id='correlation-heatmap'>" + head
            + "".join(rows) + "</table>")


def _section_misfit(data: ReportData) -> str:
    if not data.misfit:
        return ("<h2 id='misfit'>Misfit test</h2><p>No noise was stated, so the residuals could not be "
                "tested against it.</p>")
    rows = "".join(
        f"<tr><td class='key'>{html.escape(m.name)}</td><td>{m.statistic:.4g}</td><td>{m.dof}</td>"
        f"<td>{m.p_value:.3g}</td><td class='{'ok' if m.passed else 'fail'}'>{'passes' if m.passed else 'FAILS'}</td>"
        f"<td style='text-align:left'>{html.escape(m.detail)}</td></tr>"
        for m in data.misfit
    )
    return ("<h2 id='misfit'>Misfit test</h2><table id='misfit-table'><tr><th class='key'>residuals</th>"
            "<th>chi-square</th><th>dof</th><th>p-value</th><th>verdict</th><th>noise assumed</th></tr>"
            + rows + "</table>")


def _section_noise(data: ReportData) -> str:
    if not data.noise:
        return ""
    rows = "".join(
        f"<tr><td class='key'>{html.escape(n.name)}</td><td>{_number(n.stated)}</td><td>{n.estimated:.4g}</td>"
        f"<td>{n.used:.4g}</td><td>{n.dof:.1f}</td><td class='{'fail' if 'rejected' in n.source else 'ok'}'>"
        f"{html.escape(n.source)}</td></tr>"
        for n in data.noise
    )
    return ("<h2 id='noise'>Noise</h2><p>Per measurement table and unit: the stated noise, what the residuals "
            "say (variance components), and the noise in use, which weighs the files and gives every std, "
            "bound and outlier test.</p><table id='noise-table'><tr><th class='key'>noise</th><th>stated</th>"
            "<th>estimated</th><th>used</th><th>dof</th><th>source</th></tr>" + rows + "</table>")


def _section_held_out(data: ReportData) -> str:
    if not data.held_out:
        return ""
    return ("<h2 id='held-out'>Held-out poses</h2><p>Whole poses (their rows in every file) kept out of the "
            "fit and predicted.</p><ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in data.held_out) + "</ul>")


def _section_selection(data: ReportData) -> str:
    """Model selection (``result.json``'s ``selection``): one row per candidate, the recommended one marked."""
    if not data.selection:
        return ""
    chosen = data.selection["recommended"]
    rows = "".join(
        f"<tr class='{'recommended' if c['name'] == chosen else ''}'><td class='key'>{html.escape(c['name'])}"
        f"{' (recommended)' if c['name'] == chosen else ''}</td><td>{c['n_parameters']}</td>"
        f"<td>{_number(c['fit_rms_mm'])}</td><td>{_number(c['cv_rms_mm'])} &plusmn; {_number(c['cv_se_mm'], 2)}</td>"
        f"<td style='text-align:left'>{html.escape(', '.join(c['identify']))}</td></tr>"
        for c in data.selection["candidates"]
    )
    return (f"<h2 id='selection'>Model selection</h2><p>{data.selection['folds']}-fold cross-validation over poses: "
            "each candidate fitted on all poses but one fold and scored on that fold. Recommended: "
            f"<b>{html.escape(chosen)}</b>, the fewest parameters whose held-out rms is within one standard error "
            "of the best.</p><table id='selection-table'><tr><th class='key'>candidate</th><th>parameters</th>"
            "<th>fit rms mm</th><th>held-out rms mm</th><th>keys and groups</th></tr>" + rows + "</table>")


def _figure_section(anchor: str, title: str, text: str, png: str) -> str:
    return (f"<h2 id='{anchor}'>{html.escape(title)}</h2><p>{text}</p>"
            f"<img alt='{html.escape(title)}' src='data:image/png;base64,{png}'>")


def render_report(data: ReportData | Mapping) -> str:
    """The report page, one self-contained HTML document (no network access needed)."""
    if not isinstance(data, ReportData):
        data = ReportData.from_dict(data)
    parts = [f"<h1>{html.escape(data.title)}</h1>"]
    if data.facts:
        parts.append("<dl>" + "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(str(v))}</dd>"
                                      for k, v in data.facts.items()) + "</dl>")
    for text in data.warnings:
        parts.append(f"<div class='warn'>{html.escape(text)}</div>")
    parts.append(_section_parameters(data))
    parts.append(_section_correlation(data))
    if data.residuals:
        parts.append(_figure_section(
            "residuals", "Residuals per measurement",
            "Each measurement's residuals under the nominal model (before) and the identified one (after).",
            _residual_figure(data.residuals)))
        rows = "".join(
            f"<tr><td class='key'>{html.escape(r.name)}</td><td>{len(r.after)}</td>"
            f"<td>{_rms(np.asarray(r.before)):.4g}</td><td>{_rms(np.asarray(r.after)):.4g}</td>"
            f"<td>{html.escape(r.unit)}</td></tr>" for r in data.residuals)
        parts.append("<table id='residual-table'><tr><th class='key'>measurement</th><th>rows</th>"
                     f"<th>rms before</th><th>rms after</th><th>unit</th></tr>{rows}</table>")
    if data.singular_values:
        parts.append(_figure_section(
            "singular-values", "Singular values",
            "Of each stage's Jacobian, columns per mm and per deg; a small one is a direction the data "
            "barely see.", _singular_figure(data.singular_values)))
    parts.append(_section_misfit(data))
    parts.append(_section_noise(data))
    parts.append(_section_held_out(data))
    parts.append(_section_selection(data))
    parts.append("<h2 id='unobservable'>What the data cannot separate</h2>")
    parts.append("<ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in data.unobservable) + "</ul>"
                 if data.unobservable else "<p>Nothing: every identified parameter is observable.</p>")
    if data.positioning is not None:
        parts.append(_figure_section(
            "positioning", "Positioning error over the workspace",
            "Distance between the commanded and the reached position at each target.",
            _positioning_figure(data.positioning)))
    if data.scene_html:
        scene = data.scene_html
        if data.scene_view_js:
            # the page's own commands set a close camera once loaded; frame the robot after them
            frame = f"window.addEventListener('load', () => setTimeout(() => {{ {data.scene_view_js} }}, 200));"
            scene = scene.replace("</body>", f"<script>{frame}</script></body>", 1)
        parts.append("<h2 id='scene'>3D scene</h2><p>Drag to orbit, scroll to zoom.</p>"
                     f"<iframe id='scene-frame' title='3D scene' srcdoc=\"{html.escape(scene, quote=True)}\">"
                     "</iframe>")
    body = "\n".join(p for p in parts if p)
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(data.title)}</title><style>{_CSS}</style></head>\n<body>\n{body}\n</body></html>\n")


def write_report(data: ReportData | Mapping, path: str | PathLike[str]) -> Path:
    """Write :func:`render_report`'s page atomically; returns the absolute path."""
    from identification.outputs.text_files import write_text_atomic

    write_text_atomic(path, render_report(data))
    return Path(path).resolve()


def project_report_data(solution, project=None, *, title: str | None = None, selection=None) -> ReportData:
    """Fill :class:`ReportData` from a :class:`~identification.project.problem.CalibrationSolution`.

    Residuals are shown per measurement file and per unit (mm, deg); with every file's noise
    stated the chi-square misfit is the fit's, and the std are then the Cramer-Rao bound at the
    estimate (the covariance comes from the stated noise), so the bound column repeats them.
    ``selection`` (a :class:`~identification.project.selection.ModelSelection`) adds its table.
    """
    from delta_pin import unit_scale

    fit = solution.fit
    parameters = tuple(
        ParameterRow(k, float(fit.estimates[k]), float(fit.std[k]), float(fit.std[k]) if fit.noise_known else None)
        for k in fit.keys
    ) + tuple(ParameterRow(k, v / unit_scale(k)) for k, v in solution.problem.known.items() if k not in fit.keys)
    residuals = []
    for data, before, after in zip(solution.problem.data, solution.before, solution.after):
        units = np.array(data.measurement.units)
        for unit, scale in (("mm", 1e-3), ("deg", math.pi / 180.0)):
            columns = units == unit
            if columns.any():
                residuals.append(ResidualSet(
                    f"{data.measurement.name} ({data.measurement.kind})", unit,
                    tuple((np.asarray(before)[:, columns] / scale).ravel()),
                    tuple((np.asarray(after)[:, columns] / scale).ravel()),
                ))
    test = fit.chi_square_test
    misfit = () if test is None else (
        MisfitTest.of("all files, weighted by their stated noise", test,
                      "noise_mm / noise_deg of each [[measurements]] table"),
    )
    noise = []
    for e in getattr(solution, "noise", ()):
        c = e.component
        label = f"{c.name} ({c.unit} {c.per})"
        noise.append(NoiseRow(label, c.stated, e.estimated, e.used, e.dof, e.source))
        if c.stated is not None and test is None:
            # each stated noise's own test, against the residuals (the whole fit's is not made)
            misfit += (MisfitTest(
                label, (e.estimated / c.stated) ** 2 * e.dof, int(round(e.dof)), e.p_above, not e.rejected,
                f"stated {c.stated:g} {c.unit}; the residuals say {e.estimated:.3g} {c.unit}"),)
    held_out = []
    if getattr(solution, "validation", None) is not None:
        v = solution.validation
        held_out.append(f"{v.poses} poses held out ({sum(v.rows.values())} rows), {v.fitted_poses} fitted: {v.verdict()}")
    if getattr(solution, "cross_validation", None) is not None:
        cv = solution.cross_validation
        held_out.append(
            f"{cv['folds']}-fold cross-validation over {cv['poses']} poses ({cv['rows']} rows): held-out rms "
            f"{cv['rms_noise_units']:.3g} +- {cv['se_noise_units']:.2g} times the noise in use")
    unobservable = tuple(c.describe() + " (dropped)" for c in solution.dropped) + tuple(
        w for w in solution.warnings if "separate" in w or "correlated" in w)
    robot = getattr(getattr(solution.problem, "kinematics", None), "robot", None)
    facts = {"project": str(getattr(project, "path", "") or getattr(solution.problem, "source", "-")),
             "robot": str(getattr(robot, "source", "-")),
             "measurements": ", ".join(f"{d.measurement.name}: {len(d)} rows" for d in solution.problem.data),
             "poses": str(len(solution.problem.poses))}
    return ReportData(
        title=title or "Calibration report", parameters=parameters, correlation_keys=tuple(fit.keys),
        correlation=tuple(tuple(float(c) for c in row) for row in fit.correlation),
        residuals=tuple(residuals), singular_values={"all measurements": fit.singular_values.tolist()},
        misfit=misfit, unobservable=unobservable,
        warnings=tuple(w for w in solution.warnings if w not in unobservable), facts=facts,
        noise=tuple(noise), held_out=tuple(held_out),
        selection=None if selection is None else selection.to_dict(),
        scene_html=_project_scene(solution),
    )


def _project_scene(solution) -> str | None:
    """The solution's 3D scene page (:func:`identification.view.drawing.solution_scene_html`), or None
    without the viewer's optional dependency (meshcat)."""
    try:
        from identification.view.drawing import solution_scene_html

        return solution_scene_html(solution)
    except ImportError:  # viz.MissingDependencyError is one
        return None


def project_report(solution, project=None, selection=None) -> str:
    """The report page of a ``calibration.toml`` project's solution (``delta-calib calibrate --report``)."""
    return render_report(project_report_data(solution, project, selection=selection))
