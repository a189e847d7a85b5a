"""One self-contained HTML page that reports a calibration: send it to a colleague as it is.

The page holds everything inline (CSS, the figures as base64 PNG, the 3D scene as an iframe
``srcdoc``), so it renders offline and from a mail attachment. Its input is a plain
:class:`ReportData` (or the same as a dict), which any calibration can fill:

    render_report(data: ReportData | Mapping) -> str
    write_report(data: ReportData | Mapping, path) -> Path

``ReportData`` fields (units at the boundary: mm, deg, with the unit in the key):

- ``title``: the page's title.
- ``parameters``: rows ``{key, value, std, bound, truth, bootstrap, bootstrap_std, dropped,
  note}`` (:class:`ParameterRow`): the estimate, its linearised std (the page adds the 95 %
  interval, value +- 1.96 std), a Cramer-Rao bound computed apart from the fit (or None), the
  true value of a simulation (or None), the bootstrap's interval and std (or None), and for a
  key the data cannot separate what absorbed it; in the key's unit. A column shows only when
  some row fills it.
- ``correlation_keys`` / ``correlation``: the estimates' correlation matrix, drawn as a heat map.
- ``residuals``: sets ``{name, unit, before, after, poses, rows}``: each file's residuals in one
  unit under the nominal model and under the identified one, with the poses and rows they come
  from; the page counts the residuals and draws each histogram on its own scale.
- ``singular_values``: ``{stage name: [s_1, ..., s_n]}`` of the unit-scaled Jacobian.
- ``misfit``: tests ``{name, statistic, dof, p_value, passed, detail}``: the residuals against
  the stated noise (chi-square); ``detail`` names the noise assumed.
- ``noise``: :class:`NoiseRow` per noise, stated, estimated and in use.
- ``validation``, ``cross_validation``, ``bootstrap``, ``selection``: ``result.json``'s entries
  of the same names (a hold-out, K folds, the bootstrap's counts, a model selection), or None;
  ``held_out``: further sentences for the held-out section.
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
    "Z_95",
    "histogram_bins",
    "project_report",
    "project_report_data",
    "render_report",
    "write_report",
]

#: The two-sided 95 % quantile of the standard normal: the linearised interval is ``value +- Z_95 std``.
Z_95 = 1.959963984540054


@dataclass(frozen=True)
class ParameterRow:
    """One parameter, every number in the key's unit (mm or deg).

    Attributes:
        key: The parameter's key.
        value: The estimate (a dropped or known key: the value it is held at).
        std: The linearised standard deviation of the estimate, or None (not identified).
        bound: The Cramer-Rao bound from the noise the set-up states, computed apart from the
            fit (a std of its own, not the fit's), or None.
        truth: The true value of a simulation, or None.
        bootstrap: The bootstrap's 95 % interval ``(low, high)`` (2.5 and 97.5 percentiles of
            the refits), or None when it was not run.
        bootstrap_std: The std of the bootstrap's refits, or None.
        dropped: For a key the data cannot separate from others: what absorbed it, in words
            (the page says "dropped", not a value); None for any other key.
        note: A word on the row: a prior, a bound the estimate ended on, a known value.
    """

    key: str
    value: float
    std: float | None = None
    bound: float | None = None
    truth: float | None = None
    bootstrap: tuple[float, float] | None = None
    bootstrap_std: float | None = None
    dropped: str | None = None
    note: str = ""

    @property
    def interval_95(self) -> tuple[float, float] | None:
        """The linearised 95 % interval ``value +- Z_95 std``, or None without a std."""
        if self.std is None or self.dropped is not None or not math.isfinite(self.std):
            return None
        return (self.value - Z_95 * self.std, self.value + Z_95 * self.std)


@dataclass(frozen=True)
class ResidualSet:
    """One measurement file's residuals in one unit, before (nominal model) and after calibration.

    Attributes:
        name: The file's name as the page shows it (with its kind).
        unit: The residuals' unit.
        before: The residuals under the nominal model, in ``unit``.
        after: The same under the identified model (as many as ``before``).
        poses: Poses (robot configurations) the file's rows were read at, or None.
        rows: Rows of the file (readings), or None; a row gives one residual per component of
            this unit (3 for a point's mm, 3 for a pose's mm and 3 for its deg), or several rows
            one residual (a Delta 4 knot's readings).
    """

    name: str
    unit: str
    before: tuple[float, ...]
    after: tuple[float, ...]
    poses: int | None = None
    rows: int | None = None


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
    validation: Mapping | None = None
    cross_validation: Mapping | None = None
    bootstrap: Mapping | None = None

    @classmethod
    def from_dict(cls, data: Mapping) -> ReportData:
        """Build from plain dicts and lists (the JSON-like form)."""
        valid = {f.name for f in fields(cls)}
        unknown = set(data) - valid
        if unknown:
            raise ValueError(f"unknown report fields {sorted(unknown)}; valid: {sorted(valid)}")
        values = dict(data)
        values["parameters"] = tuple(
            p if isinstance(p, ParameterRow) else ParameterRow(**{
                **p, **({"bootstrap": tuple(map(float, p["bootstrap"]))} if p.get("bootstrap") is not None else {}),
            }) for p in data.get("parameters", ())
        )
        values["residuals"] = tuple(
            r if isinstance(r, ResidualSet) else ResidualSet(
                r["name"], r["unit"], tuple(map(float, r["before"])), tuple(map(float, r["after"])),
                r.get("poses"), r.get("rows"))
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


#: Histogram bins: the Rice rule (``2 n^(1/3)``) within these limits, so that a narrow
#: after-calibration spread still shows its shape.
_MIN_BINS, _MAX_BINS = 10, 50


def histogram_bins(count: int) -> int:
    """Bins of a residual histogram of ``count`` values (the Rice rule, 10 to 50)."""
    return min(_MAX_BINS, max(_MIN_BINS, math.ceil(2.0 * count ** (1.0 / 3.0)))) if count else 0


def _histogram_svg(values: np.ndarray, title: str, unit: str, color: str) -> str:
    """An inline SVG histogram of ``values`` on its own symmetric scale, each bar carrying its count.

    The residuals before and after calibration differ by orders of magnitude: each gets its own
    scale, which the axis states, so the after-histogram shows its shape instead of one bar.
    """
    values = values[np.isfinite(values)]
    bins = histogram_bins(values.size) or _MIN_BINS  # no finite value: an empty plot, not a numpy error
    top = float(np.max(np.abs(values))) if values.size else 0.0
    top = top if top > 0.0 else 1.0
    counts, edges = np.histogram(values, bins=bins, range=(-top, top))
    width, height, left, bottom, right, head = 340, 190, 34, 30, 24, 22
    plot_w, plot_h = width - left - right, height - bottom - head
    tallest = int(counts.max()) if counts.size else 1
    bar = plot_w / bins
    parts = [
        f"<svg class='histogram' xmlns='http://www.w3.org/2000/svg' width='{width}' height='{height}' "
        f"viewBox='0 0 {width} {height}' role='img' aria-label='{html.escape(title)}' "
        f"data-residuals='{values.size}' data-bins='{bins}'>",
        f"<title>{html.escape(title)}</title>",
        f"<text x='{left}' y='14' font-size='12'>{html.escape(title)}</text>",
    ]
    for i, c in enumerate(counts):
        h = plot_h * c / tallest if tallest else 0.0
        parts.append(
            f"<rect class='bin' x='{left + i * bar:.2f}' y='{head + plot_h - h:.2f}' width='{max(bar - 1.0, 0.5):.2f}' "
            f"height='{h:.2f}' fill='{color}' data-count='{int(c)}' data-low='{edges[i]:.6g}' "
            f"data-high='{edges[i + 1]:.6g}'><title>{int(c)} in [{edges[i]:.4g}, {edges[i + 1]:.4g}) {unit}</title>"
            "</rect>"
        )
    axis_y = head + plot_h
    parts.append(f"<line x1='{left}' y1='{axis_y}' x2='{left + plot_w}' y2='{axis_y}' stroke='#444'/>")
    for x, text, anchor in ((left, f"{-top:.3g}", "start"), (left + plot_w / 2, "0", "middle"),
                            (left + plot_w, f"{top:.3g}", "end")):
        parts.append(f"<text x='{x:.1f}' y='{axis_y + 14}' font-size='10' text-anchor='{anchor}'>{text}</text>")
    parts.append(f"<text x='{left + plot_w / 2:.1f}' y='{height - 2}' font-size='10' text-anchor='middle'>"
                 f"residual, {html.escape(unit)}</text>")
    parts.append(f"<text x='{left - 4}' y='{head + 8}' font-size='10' text-anchor='end'>{tallest}</text>")
    parts.append("</svg>")
    return "".join(parts)


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2))) if values.size else 0.0


def _max_abs(values: np.ndarray) -> float:
    return float(np.max(np.abs(values))) if values.size else 0.0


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
td, th { padding: 3px 9px; border: 1px solid #ddd; text-align: right; font-variant-numeric: tabular-nums;
         white-space: nowrap; }
td.note, th.note, td.text { white-space: normal; }
th { background: #f3f3f3; } td.key, th.key { text-align: left; font-family: monospace; }
table.heat td { width: 3.2em; font-size: 12px; }
.ok { color: #1a7f37; } .fail { color: #b42318; font-weight: bold; }
tr.recommended td { font-weight: bold; background: #eef6ee; }
.warn { background: #fff4e5; border-left: 4px solid #f59e0b; padding: 4px 8px; margin: 4px 0; }
img { max-width: 100%; } .histogram-pair { display: flex; flex-wrap: wrap; gap: 8px; margin: 6px 0; }
td.dropped { color: #b42318; } td.note, th.note { text-align: left; } iframe { width: 100%; height: 600px; border: 1px solid #ccc; }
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


def _decimals(std: float | None) -> int:
    """Decimals that show a value to a tenth of its std's first digit (at least 4, at most 10)."""
    if std is None or not math.isfinite(std) or std <= 0.0:
        return 4
    return min(10, max(4, 1 - math.floor(math.log10(std))))


def _interval(interval: tuple[float, float] | None, digits: int) -> str:
    return "-" if interval is None else f"[{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"


def _section_parameters(data: ReportData) -> str:
    """The fit table: estimate, std, 95 % interval, and the bootstrap, bound and truth where given."""
    rows_of = data.parameters
    truth = any(p.truth is not None for p in rows_of)
    bound = any(p.bound is not None for p in rows_of)
    boot = any(p.bootstrap is not None for p in rows_of)
    notes = any(p.note or p.dropped for p in rows_of)
    head = ["<th class='key'>parameter</th>"] + (["<th>true</th>"] if truth else [])
    head += ["<th>value</th>", "<th>std</th>", "<th>95 % interval</th>"]
    head += ["<th>bootstrap 95 % interval</th>", "<th>bootstrap std</th>"] if boot else []
    head += ["<th>Cramer-Rao bound</th>"] if bound else []
    head += ["<th>error</th>"] if truth else []
    head += ["<th class='note'>note</th>"] if notes else []
    rows = []
    for p in rows_of:
        digits = _decimals(p.std)
        cells = [f"<td class='key'>{html.escape(p.key)}</td>"]
        if truth:
            cells.append(f"<td>{_number(p.truth, 3)}</td>")
        if p.dropped is not None:
            cells += ["<td class='dropped'>dropped</td>", "<td>-</td>", "<td>-</td>"]
        else:
            std = "-" if p.std is None else f"{p.std:.3g}"
            cells += [f"<td>{p.value:.{digits}f}</td>", f"<td>{std}</td>", f"<td>{_interval(p.interval_95, digits)}</td>"]
        if boot:
            spread = "-" if p.bootstrap_std is None else f"{p.bootstrap_std:.3g}"
            cells += [f"<td>{_interval(p.bootstrap, digits)}</td>", f"<td>{spread}</td>"]
        if bound:
            cells.append(f"<td>{'-' if p.bound is None else f'{p.bound:.3g}'}</td>")
        if truth:
            error = None if p.truth is None or p.dropped is not None else p.value - p.truth
            cells.append(f"<td>{'-' if error is None else f'{error:+.4f}'}</td>")
        if notes:
            note = "; ".join(n for n in (p.dropped and f"absorbed by {p.dropped}", p.note) if n)
            cells.append(f"<td class='note'>{html.escape(note)}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    text = ["Values in the key's unit (mm or deg). std: the linearised standard deviation of the fit, from the "
            f"noise in use; 95 % interval: value &plusmn; {Z_95:.2f} std."]
    if boot:
        b = data.bootstrap or {}
        counts = (f" {b['resamples']} refits on {b['poses']} poses drawn with replacement"
                  f" ({b.get('failed', 0)} failed)" if "resamples" in b else " refits on poses drawn with replacement")
        text.append(f"Bootstrap:{counts}; its interval is their 2.5 and 97.5 percentiles.")
    if bound:
        text.append("Cramer-Rao bound: the std the noise the set-up states allows, computed apart from the fit.")
    if any(p.dropped for p in rows_of):
        text.append("A dropped key is one the data cannot separate from others: it is held at its nominal value "
                    "and the keys named absorb it (one unit of it acts as the units shown of each).")
    return ("<h2 id='parameters'>Parameters</h2><p>" + " ".join(text) + "</p><table id='parameter-table'><tr>"
            + "".join(head) + "</tr>" + "".join(rows) + "</table>")


def _section_residuals(data: ReportData) -> str:
    """Per file and unit: the counts, the rms before and after, and both histograms."""
    if not data.residuals:
        return ""
    rows, figures, titles = [], [], set()
    for r in data.residuals:
        before, after = np.asarray(r.before, dtype=float), np.asarray(r.after, dtype=float)
        rows.append(
            f"<tr><td class='key'>{html.escape(r.name)}</td><td>{html.escape(r.unit)}</td>"
            f"<td>{'-' if r.poses is None else r.poses}</td><td>{'-' if r.rows is None else r.rows}</td>"
            f"<td>{after.size}</td><td>{_rms(before):.4g}</td><td>{_rms(after):.4g}</td>"
            f"<td>{_max_abs(after):.4g}</td></tr>")
        pair = []
        for label, values, color in (("before", before, "#d62728"), ("after", after, "#1f77b4")):
            title = f"{r.name}, {r.unit}: {label}"
            while title in titles:  # two sets of one name and unit still get titles of their own
                title += "'"
            titles.add(title)
            pair.append(_histogram_svg(values, title, r.unit, color))
        figures.append("<div class='histogram-pair'>" + "".join(pair) + "</div>")
    return ("<h2 id='residuals'>Residuals per file</h2><p>Each file's residuals under the nominal model (before) "
            "and the identified one (after), per unit. Poses: the robot configurations its rows were read at; rows: "
            "its readings; residuals: the numbers the fit squares (a point's row gives 3 in mm, a pose's row 3 in mm "
            "and 3 in deg). Each histogram has its own scale.</p><table id='residual-table'><tr><th class='key'>file"
            "</th><th>unit</th><th>poses</th><th>rows</th><th>residuals</th><th>rms before</th><th>rms after</th>"
            f"<th>max |after|</th></tr>{''.join(rows)}</table>" + "".join(figures))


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
        f"<td class='note'>{html.escape(m.detail)}</td></tr>"
        for m in data.misfit
    )
    return ("<h2 id='misfit'>Misfit test</h2><table id='misfit-table'><tr><th class='key'>residuals</th>"
            "<th>chi-square</th><th>dof</th><th>p-value</th><th>verdict</th><th class='note'>noise assumed</th></tr>"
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


def _unit_rows(stats: Mapping[str, Mapping[str, float]]) -> list[tuple[str, str]]:
    """``(file, unit)`` of every entry of a ``{file: {rms_mm, rms_deg, ...}}`` mapping, mm first."""
    return [(name, unit) for name, values in stats.items() for unit in ("mm", "deg") if f"rms_{unit}" in values]


def _section_held_out(data: ReportData) -> str:
    """``--validate``: the held-out poses predicted by the nominal and the calibrated model."""
    v = data.validation
    if not v and not data.held_out:
        return ""
    parts = ["<h2 id='held-out'>Held-out poses</h2>"]
    if v:
        parts.append(
            f"<p>{v['poses']} poses held out of the fit (their rows in every file) and predicted, "
            f"{v['fitted_poses']} fitted. {html.escape(v['verdict'][:1].upper() + v['verdict'][1:])}.</p>")
        rows = "".join(
            f"<tr><td class='key'>{html.escape(name)}</td><td>{unit}</td><td>{v['rows'][name]}</td>"
            f"<td>{v['nominal'][name][f'rms_{unit}']:.4g}</td><td>{v['calibrated'][name][f'rms_{unit}']:.4g}</td>"
            f"<td>{v['calibrated'][name][f'max_{unit}']:.4g}</td></tr>"
            for name, unit in _unit_rows(v["calibrated"]))
        parts.append("<table id='held-out-table'><tr><th class='key'>file</th><th>unit</th><th>held-out rows</th>"
                     "<th>rms nominal</th><th>rms calibrated</th><th>max calibrated</th></tr>" + rows + "</table>")
    if data.held_out:
        parts.append("<ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in data.held_out) + "</ul>")
    return "".join(parts)


def _section_cross_validation(data: ReportData) -> str:
    """``--folds K``: every pose predicted by a fit on the others."""
    cv = data.cross_validation
    if not cv:
        return ""
    rows = "".join(
        f"<tr><td class='key'>{html.escape(name)}</td><td>{unit}</td><td>{cv['rms'][name][f'rms_{unit}']:.4g}</td></tr>"
        for name, unit in _unit_rows(cv["rms"]))
    folds = ", ".join(f"{x:.3g}" for x in cv.get("fold_rms_noise_units", ()))
    return (f"<h2 id='cross-validation'>Cross-validation over poses</h2><p>{cv['folds']} folds of {cv['poses']} poses "
            f"({cv['rows']} rows): every pose held out once and predicted by a fit on the others. Held-out rms "
            f"{cv['rms_noise_units']:.3g} &plusmn; {cv['se_noise_units']:.2g} times the noise in use (1: as well as the "
            f"noise allows){f'; per fold: {folds}' if folds else ''}.</p><table id='cross-validation-table'><tr>"
            "<th class='key'>file</th><th>unit</th><th>held-out rms</th></tr>" + rows + "</table>")


def _section_selection(data: ReportData) -> str:
    """Model selection (``result.json``'s ``selection``): one row per candidate, the recommended one marked."""
    if not data.selection:
        return ""
    chosen = data.selection["recommended"]
    rows = "".join(
        f"<tr class='{'recommended' if c['name'] == chosen else ''}'><td class='key'>{html.escape(c['name'])}"
        f"{' (recommended)' if c['name'] == chosen else ''}</td><td>{c['n_parameters']}</td>"
        f"<td>{_number(c['fit_rms_mm'])}</td><td>{_number(c['cv_rms_mm'])} &plusmn; {_number(c['cv_se_mm'], 2)}</td>"
        f"<td class='note'>{html.escape(', '.join(c['identify']))}</td></tr>"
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
    parts.append(_section_residuals(data))
    if data.singular_values:
        parts.append(_figure_section(
            "singular-values", "Singular values",
            "Of each stage's Jacobian, columns per mm and per deg; a small one is a direction the data "
            "barely see.", _singular_figure(data.singular_values)))
    parts.append(_section_misfit(data))
    parts.append(_section_noise(data))
    parts.append(_section_held_out(data))
    parts.append(_section_cross_validation(data))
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


def _absorbed(absorbed_by: Mapping[str, float]) -> str:
    """A dropped key's combination in words: ``+1 delta_z_deg`` (largest first)."""
    if not absorbed_by:
        return "nothing: it has no effect on these data"
    return " ".join(f"{v:+.4g} {k}" for k, v in sorted(absorbed_by.items(), key=lambda kv: -abs(kv[1])))


def _noise_in_use(solution) -> str:
    """Every noise the fit weighed by, in words: ``tracker 0.01 mm per coordinate (stated)``."""
    return "; ".join(
        f"{e.component.name} {e.used:.3g} {e.component.unit} {e.component.per} ({e.source})"
        for e in getattr(solution, "noise", ()))


def project_report_data(solution, project=None, *, title: str | None = None, selection=None) -> ReportData:
    """Fill :class:`ReportData` from a :class:`~identification.project.problem.CalibrationSolution`.

    Residuals are shown per measurement file and per unit (mm, deg), with the file's poses and
    rows. The std come from the noise in use, so there is no separate bound column: a
    Cramer-Rao bound at the estimate would repeat them. ``selection`` (a
    :class:`~identification.project.selection.ModelSelection`) adds its table.
    """
    from delta_pin import unit_scale

    fit = solution.fit
    boot = solution.bootstrap or {}
    intervals, spreads = boot.get("interval_95", {}), boot.get("std", {})
    prior = solution.problem.prior
    on_bound = set(fit.on_bound)

    def note(key: str) -> str:
        words = []
        if key in prior:
            value, sigma = prior[key]
            words.append(f"prior {value / unit_scale(key):.4g} +- {sigma / unit_scale(key):.3g}")
        if key in on_bound:
            words.append("on its bound: the std is not meaningful")
        return ", ".join(words)

    parameters = [
        ParameterRow(k, float(fit.estimates[k]), float(fit.std[k]),
                     bootstrap=tuple(intervals[k]) if k in intervals else None, bootstrap_std=spreads.get(k),
                     note=note(k))
        for k in fit.keys
    ]
    dropped = {c.key: c for c in solution.dropped}
    for k, v in solution.problem.known.items():
        if k in fit.keys:
            continue
        if k in dropped:
            parameters.append(ParameterRow(k, v / unit_scale(k), dropped=_absorbed(dropped[k].absorbed_by),
                                           note=f"held at {v / unit_scale(k):g}"))
        else:
            parameters.append(ParameterRow(k, v / unit_scale(k), note="known: held at this value"))
    poses = solution.problem.poses
    residuals = []
    for index, (data, before, after) in enumerate(zip(solution.problem.data, solution.before, solution.after)):
        units = np.array(data.measurement.units)
        file_poses = int(np.unique(poses.of_rows[index]).size)
        for unit, scale in (("mm", 1e-3), ("deg", math.pi / 180.0)):
            columns = units == unit
            if columns.any():
                residuals.append(ResidualSet(
                    f"{data.measurement.name} ({data.measurement.kind})", unit,
                    tuple((np.asarray(before)[:, columns] / scale).ravel()),
                    tuple((np.asarray(after)[:, columns] / scale).ravel()),
                    poses=file_poses, rows=len(data),
                ))
    test = fit.chi_square_test
    misfit = () if test is None else (
        MisfitTest.of("all files, weighted by their stated noise", test, _noise_in_use(solution)),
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
                f"stated {c.stated:g} {c.unit} {c.per}; the residuals say {e.estimated:.3g} {c.unit}"),)
    validation = solution.validation.to_dict() if getattr(solution, "validation", None) is not None else None
    unobservable = tuple(c.describe() + " (dropped)" for c in solution.dropped) + tuple(
        w for w in solution.warnings if "separate" in w or "correlated" in w)
    robot = getattr(getattr(solution.problem, "kinematics", None), "robot", None)
    fitted = f"{len(poses)} fitted" + (f", {validation['poses']} held out (--validate)" if validation else "")
    facts = {"project": str(getattr(project, "path", "") or getattr(solution.problem, "source", "-")),
             "robot": str(getattr(robot, "source", "-")),
             "measurements": ", ".join(f"{d.measurement.name}: {len(d)} rows" for d in solution.problem.data),
             "poses": fitted,
             "fit": f"{fit.n_observations} residuals, {len(fit.keys)} parameters, condition number "
                    f"{fit.condition_number:.3g}"}
    return ReportData(
        title=title or "Calibration report", parameters=tuple(parameters), correlation_keys=tuple(fit.keys),
        correlation=tuple(tuple(float(c) for c in row) for row in fit.correlation),
        residuals=tuple(residuals), singular_values={"all measurements": fit.singular_values.tolist()},
        misfit=misfit, unobservable=unobservable,
        warnings=tuple(w for w in solution.warnings if w not in unobservable), facts=facts,
        noise=tuple(noise), validation=validation, cross_validation=getattr(solution, "cross_validation", None),
        bootstrap=solution.bootstrap, selection=None if selection is None else selection.to_dict(),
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
